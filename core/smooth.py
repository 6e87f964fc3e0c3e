"""The smooth method: displace the smooth surface a low-poly mesh stands for, and take the
displaced surface's normal from its derivatives at each texel.

The base surface
----------------
Each triangle on its own (no neighbours needed), from its corners' positions ``P_i`` and unit
normals ``n_i``, stands for the surface

    S(b) = P(b) + t(b) n(b),   P(b) = sum b_i P_i,   N(b) = sum b_i n_i,   n(b) = N / |N|

over its barycentric coordinates ``b``: the point of the flat triangle moved along the
interpolated normal by a height ``t`` that is zero at the corners and makes ``S`` tangent to
the corners' planes. ``t`` is the cubic Hermite interpolant of those slopes along each edge,
with the centre coefficient that reproduces quadratics, plus a term that makes it exact on
spheres::

    t = sum_{i != j} A_ij b_i^2 b_j + c b_0 b_1 b_2 + q(b) (1 - |N|) / (1 + |N|)
    A_ij = -(P_j - P_i) . n_i,   k_ij = (A_ij + A_ji) / 2,   c = sum_{i<j} k_ij,
    q(b) = sum_{i<j} k_ij b_i b_j

(``A_ij`` is the slope of ``t`` at corner ``i`` toward corner ``j``; on an edge the cubic part
is ``b_i b_j (A_ij b_i + A_ji b_j)``, so neighbouring triangles agree along their shared edge.)
On a sphere with radial corner normals ``S(b)`` is the point of the sphere nearest to the flat
point ``P(b)``, and the base normal, the geometric normal of ``S``, is the sphere's.

The displacement sees, per texel, the base point ``S`` and the base normal ``n_S`` and the
texel's own UV. Its derivatives follow the texel's own triangle, so the displaced surface
``X = S + D`` has, along a step of the texel in x (and in y),

    X_x = S_x + D_x,   D_x = (dD/dP) S_x + (dD/dN) n_x + (dD/du) u_x

with ``S_x`` the cubic's exact tangent and ``n_x = W S_x`` the normal's turn from the vertex
shape operators of ``core/curvature.py`` (on a thin triangle the cubic's own curvature is
poorly determined by its corners; the operators averaged over each vertex's triangles are
not, and they vary continuously from one triangle to the next). ``D_x`` is exact for sources
that give derivatives (the expression language, by forward-mode derivatives). Any other source
is evaluated once per texel and differenced between the texels of its row (NEIGHBOURS: the
rows' steps of the base go with it, turned onto the texel's base normal), or, where that
difference does not hold, by the central difference of the source at points ``+- h`` along
the texel's own step (the stencil). The texel's normal is ``X_x x X_y``: no position map is
differentiated, so there are no facets to remove (the paper's step 4), no island or map border
where a fan would be one-sided, and no crease of the UV mapping straddled.

Arrays are SoA: a vector field over ``k`` points is a ``(3, k)`` float64 array.
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import numpy as np

from . import curvature as _curvature
from . import displacement as _displacement
from .fixed import ONE

# ordered corner pairs (i, j) of the slope coefficients A_ij, and the edges of k_ij
PAIRS = ((0, 1), (1, 0), (1, 2), (2, 1), (2, 0), (0, 2))
EDGES = ((0, 1), (1, 2), (2, 0))
# a triangle whose base normal turns more than this from its interpolated normal (cosine) at
# any sample point has corner normals the smooth model cannot follow: it is baked flat
FOLD_COS = 0.5
# barycentric sample points of that check: edge midpoints and centre (at the corners the base
# normal is the corner normal)
_SAMPLES = ((0.5, 0.5, 0), (0, 0.5, 0.5), (0.5, 0, 0.5), (1 / 3, 1 / 3, 1 / 3))
# cross products below this fraction of their factors' squared lengths are degenerate
DEGENERATE = 1e-9
# The stencil's half-width h, for sources differenced at points around the texel: the central
# difference errs by (k h)^2 / 6 for a wave of k radians per unit length, and by the source's
# rounding (its epsilon times the coordinates' size) over h. So h is a fraction of the mesh's
# largest coordinate (32-bit sources such as Blender's node evaluation: 1e-3, where their
# rounding costs 6e-5 of the slope; 64-bit: 1e-7), and at most a fraction of a texel (detail
# the map resolves keeps its slope). A source with exact derivatives needs no step.
STEPS = {"float32": (1e-3, 0.25), "float64": (1e-7, 1.0 / 64.0)}
# texels evaluated at a time: the temporaries of a chunk fit in a processor's cache
CHUNK = 4096
# texels whose moved points a differenced source is called on at a time (bounds the memory)
POINT_CHUNK = 16384
# where an exact derivative is not finite (a kink), the fraction of the stencil's direction
# (one texel) it is differenced over instead
KINK_STEP = 1.0 / 64.0
# Between neighbours (a source without derivatives, on a tile's texels: :func:`rates`): the
# source is evaluated once per texel and its rate in x (and y) is the sixth-order central
# difference of the values at the texels 1, 2 and 3 either way, which lie on the base along
# the texel's step; the fourth- and second-order differences estimate its error, and where
# that is more than NEIGHBOUR_ANGLE (radians: against the base's step over a texel),
# the texel is differenced on the stencil (+- h) after all: detail near the texel size, kinks
# and jumps of the source (a face attribute's step across an edge), and texels whose rows hold
# no three neighbours of the surface either way in x and in y (island and tile borders).
NEIGHBOURS = 3  # (the differences' weights below are for 3; 0: the stencil only, core.baker)
NEIGHBOUR_ANGLE = 1e-3
# a texel of the row is the surface's neighbour where its base point lies within this fraction
# of the step's length (times its distance in texels) of the line the step gives...
NEIGHBOUR_BEND = 0.25
# ... and its UV within this many texels per texel of distance (a sample across a seam carries
# its own face's UV: a source of the UVs may jump there)
NEIGHBOUR_UV = 2.0
# the source's rates in the normal and in the UVs (:func:`sensitivities`): probed at the centres
# of this many triangles, with the normal turned by PROBE_TURN radians and the UVs moved by
# PROBE_UV texels, the largest change times PROBE_MARGIN
PROBES = 64
PROBE_TURN = 1e-2
PROBE_UV = 0.1
PROBE_MARGIN = 2.0
# the sixth-, fourth- and second-order differences converge where each step of order cuts the
# difference to the next by at least this (:func:`_converged`: a wave of up to 1.6 radians per
# texel)
CONVERGENCE = 0.5
# the central differences' weights of D[+m] - D[-m], m = 1, 2, 3
FOURTH_ORDER = (8 / 12, -1 / 12, 0.0)
SIXTH_ORDER = (45 / 60, -9 / 60, 1 / 60)


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _monomials(x, y, degree):
    """The monomials x^m y^n, m + n <= degree, by degree then by falling m."""
    return [x ** (d - j) * y ** j for d in range(degree + 1) for j in range(d + 1)]


def _nodes(degree):
    """The interpolation nodes (x, y) of a polynomial of ``degree`` on the triangle."""
    return [(i / degree, j / degree) for i in range(degree + 1) for j in range(degree + 1 - i)]


def _vandermonde():
    """(inverse Vandermonde matrices of degree 3 and 2, their nodes (m, 2)): what the compiled
    twin of :func:`_height_coefficients` multiplies the nodes' values by."""
    out = []
    for degree in (3, 2):
        nodes = _nodes(degree)
        out.append(np.linalg.inv(np.array([_monomials(x, y, degree) for x, y in nodes])))
    return out[0], out[1], np.array(_nodes(3)), np.array(_nodes(2))


def _height_coefficients(P, n):
    """The cubic part and the quadratic q of the height t (module docstring) as polynomials in
    (x, y) = (b_1, b_2): coefficients of :func:`_monomials`, (10, t) and (6, t) float64."""
    A = {(i, j): -np.einsum("td,td->t", P[:, j] - P[:, i], n[:, i]) for i, j in PAIRS}
    k = {(i, j): 0.5 * (A[i, j] + A[j, i]) for i, j in EDGES}
    c = sum(k.values())
    out = []
    for degree in (3, 2):
        nodes = _nodes(degree)
        vander = np.array([_monomials(x, y, degree) for x, y in nodes])
        values = []
        for x, y in nodes:
            b = (1 - x - y, x, y)
            if degree == 3:
                values.append(sum(A[i, j] * b[i] * b[i] * b[j] for i, j in PAIRS) + c * b[0] * b[1] * b[2])
            else:
                values.append(sum(k[i, j] * b[i] * b[j] for i, j in EDGES))
        out.append(np.linalg.solve(vander, np.array(values)))
    return out


_VANDERMONDE = _vandermonde()
# the per-triangle tables, in the order of their rows (core.compiled.surface.COLUMNS)
_SHAPES = (("P0", (3,)), ("dP1", (3,)), ("dP2", (3,)), ("n0", (3,)), ("dn1", (3,)), ("dn2", (3,)), ("cubic", (10,)),
           ("quadratic", (6,)), ("face", (3,)), ("shape", (3, 3)), ("u", (3,)), ("w", (3,)), ("f", (3,)),
           ("jacobian", (3, 2)))


def _face_normals(P, winding):
    """(t, 3) unit face normals on the side the UVs wind (tiny for triangles without area)."""
    face = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]) * winding[:, None]
    return face / np.maximum(np.linalg.norm(face, axis=1), np.finfo(np.float64).tiny)[:, None]


class SmoothSurface:
    """The per-triangle coefficients of the smooth base of one triangle soup.

    Parameters
    ----------
    soup : TriangleSoup
    setup : RasterSetup of the map (its snapped UVs give each triangle's texel-to-barycentric
        Jacobian, consistent with the rasterizer's weights)
    positions_welded : None, or a callable giving core.weld.vertex_ids of the soup's positions
        (made by the seams' matching of the same bake: core.curvature.weld)
    threads : the threads the compiled set-up may use (2 or more: two)

    Attributes
    ----------
    packed : (rows, t) float64, every per-triangle coefficient (``tables`` names its rows)
    by_triangle : (t, rows) float64, the same with compiled kernels (``packed`` is its
        transpose): a texel reads its triangle's coefficients from one run of memory, in the
        columns core.compiled.surface.COLUMNS names
    jacobian : (3, 2, t) float64, d b_i / d x and d b_i / d y in texels
    smooth : (t,) bool, triangles baked on the smooth base (False: flat, see FOLD_COS)
    extent : float, the largest absolute coordinate of the mesh (the scale of its rounding)
    curved : (t,) bool, triangles with area, whose normal turns by the vertex shape operators
        (``core/curvature.py``; on the others, as the interpolated normal does)
    kernels : the bake's core.compiled.Kernels (the set-up's): with compiled kernels the base
        at the texels and the set-up run in core.compiled.surface
    """

    def __init__(self, soup, setup, positions_welded=None, threads=1):
        P = soup.positions
        self._positions_welded, self._threads = positions_welded, threads
        length = np.linalg.norm(soup.normals, axis=2, keepdims=True)
        n = soup.normals / np.where(length > 0, length, 1.0)
        self.kernels = setup.kernels
        self.layout, start = {}, 0
        for name, shape in _SHAPES:
            self.layout[name] = (slice(start, start + int(np.prod(shape))), shape)
            start += int(np.prod(shape))
        if self.kernels.bake is None:
            self.packed = self._numpy_tables(soup, setup, P, n, start)
        else:
            # the compiled kernels read a triangle's coefficients from one row (t, rows)
            self.by_triangle, self.smooth = self._compiled_tables(soup, setup, P, n, start)
            self.packed = self.by_triangle.T
        self.jacobian = self.tables["jacobian"]
        self.extent = max(float(np.abs(P).max()), np.finfo(np.float64).tiny)
        if self.kernels.bake is None:
            self.smooth = np.ones(len(soup), dtype=bool)
            self.smooth = self._followable()

    def _numpy_tables(self, soup, setup, P, n, rows):
        """The (rows, t) table, array by array (sets ``curved``)."""
        tables = {"P0": P[:, 0].T, "dP1": (P[:, 1] - P[:, 0]).T, "dP2": (P[:, 2] - P[:, 0]).T,
                  "n0": n[:, 0].T, "dn1": (n[:, 1] - n[:, 0]).T, "dn2": (n[:, 2] - n[:, 0]).T}
        tables["cubic"], tables["quadratic"] = _height_coefficients(P, n)
        tables["face"] = _face_normals(P, setup.winding).T
        shape, u, w, f, area = _curvature.corner_operators(P, n, self.kernels, soup.vertex_index,
                                                           self._positions_welded)
        tables.update(shape=np.transpose(shape, (1, 2, 0)), u=u.T, w=w.T, f=f.T, jacobian=_texel_jacobian(setup))
        self.curved = area
        # one (rows, t) array, so that a gather is one take
        packed = np.empty((rows, len(soup)))
        for name, (where, _) in self.layout.items():
            packed[where] = tables[name].reshape(-1, len(soup))
        return packed

    def _compiled_tables(self, soup, setup, P, n, rows):
        """The (t, rows) table, a triangle's row at a time, each kernel writing its columns (the
        compiled height coefficients, shape operators and frames; core.compiled.surface's
        triangle_table the others; :meth:`_numpy_tables` their numpy twin), and the fold check
        (:meth:`_followable`); sets ``curved``."""
        t = len(soup)
        P, n = np.ascontiguousarray(P), np.ascontiguousarray(n)
        table = np.empty((t, rows))
        column = {name: table[:, where] for name, (where, _) in self.layout.items()}
        shape = column["shape"].reshape(t, 3, 3)
        if not np.may_share_memory(shape, table):  # (a row's 9 columns are contiguous: a view)
            raise RuntimeError("the corner operators' columns are not a view of the table")
        bake = self.kernels.bake
        followable = np.ones(t, dtype=bool)

        def per_triangle():
            bake.height_coefficients(P, n, *_VANDERMONDE, column["cubic"].T, column["quadratic"].T)
            bake.triangle_table(P, n, np.ascontiguousarray(setup.winding, dtype=np.float64),
                                np.ascontiguousarray(setup.coef), np.ascontiguousarray(setup.oriented_area2),
                                float(ONE), table)
            bake.followable(table, followable)  # (it reads the columns above)

        def operators():
            return _curvature.corner_operators(P, n, self.kernels, soup.vertex_index, self._positions_welded,
                                               (shape, column["u"], column["w"], column["f"]))[-1]
        if self._threads > 1:
            # the per-triangle columns on a second thread while this one welds and sharpens (the
            # kernels release the GIL; each writes its own columns)
            with ThreadPoolExecutor(max_workers=1) as beside:
                done = beside.submit(per_triangle)
                self.curved = operators()
                done.result()
        else:
            per_triangle()
            self.curved = operators()
        return table, followable

    @property
    def tables(self):
        """dict of name -> (..., t) float64 per-triangle arrays (views of ``packed``)."""
        return {name: self.packed[rows].reshape(*shape, -1) for name, (rows, shape) in self.layout.items()}

    def gather(self, tri):
        """The coefficients of the triangles ``tri`` ((k,) intp): dict of name -> (..., k) arrays
        (positions, normals, the height's polynomials, the frames and corner shape operators,
        ``smooth`` and ``curved``)."""
        taken = np.take(self.packed, tri, axis=1)
        out = {name: taken[rows].reshape(*shape, -1) for name, (rows, shape) in self.layout.items()}
        out["smooth"], out["curved"] = np.take(self.smooth, tri), np.take(self.curved, tri)
        return out

    def _followable(self):
        """Triangles whose base normal stays within FOLD_COS of the interpolated normal (CHUNK
        triangles at a time: the gathered coefficients of a chunk stay small; compiled twin:
        core.compiled.surface.followable)."""
        t = self.smooth.size
        ok = np.ones(t, dtype=bool)
        for lo in range(0, t, CHUNK):
            part = np.arange(lo, min(lo + CHUNK, t))
            coeffs = self.gather(part)
            for sample in _SAMPLES:
                frame = evaluate(coeffs, [np.full(part.size, w) for w in sample])
                ok[part] &= _dot(frame.normal, frame.interpolated) > FOLD_COS
        return ok


def _texel_jacobian(setup):
    """(3, 2, t): d b_i / d x and d b_i / d y per texel, from the rasterizer's edge functions
    (zero for triangles it skips)."""
    area = setup.oriented_area2.astype(np.float64)
    inv = np.where(area != 0, ONE / np.where(area != 0, area, 1), 0.0)
    jac = np.empty((3, 2, area.size))
    for i in (0, 1):
        for axis in (0, 1):
            jac[i, axis] = setup.coef[i, :, axis] * inv
    jac[2] = -jac[0] - jac[1]
    return jac


@dataclass
class BaseFrame:
    """The smooth base at ``k`` points and its derivatives along the barycentric directions
    ``e1 = (-1, 1, 0)`` and ``e2 = (-1, 0, 1)`` of their triangles; (3, k) float64 arrays.

    Attributes
    ----------
    position : S(b)
    normal : the base normal (the geometric normal of S on smooth triangles, the interpolated
        normal on flat ones and where S is degenerate)
    interpolated : the unit interpolated corner normal n(b), the normal the displacement sees
    tangents : [S_1, S_2] (on flat triangles, the flat edges projected normal to n(b))
    interpolated_rates : [n_1, n_2], the derivatives of n(b)
    """

    position: np.ndarray
    normal: np.ndarray
    interpolated: np.ndarray
    tangents: list
    interpolated_rates: list


def evaluate(coeffs, b):
    """The smooth base at barycentric points of their triangles.

    Parameters
    ----------
    coeffs : dict from :meth:`SmoothSurface.gather`, for ``k`` points
    b : 3 arrays (k,) float64, barycentric weights (they may leave the triangle a little)

    Returns
    -------
    BaseFrame
    """
    b0, b1, b2 = b
    dN = (coeffs["dn1"], coeffs["dn2"])
    N = coeffs["n0"] + b1 * dN[0] + b2 * dN[1]
    L = np.sqrt(_dot(N, N))
    tiny = L <= np.finfo(np.float64).eps
    if tiny.any():
        n = np.where(tiny, coeffs["face"], N / np.where(tiny, 1.0, L))
        L = np.where(tiny, 1.0, L)
    else:
        n = N / L
    La = [_dot(n, d) for d in dN]
    na = [(d - n * la) / L for d, la in zip(dN, La)]
    smooth = coeffs["smooth"]
    t, ta = _height(coeffs, b, L, La)
    t = _pick(smooth, t, 0.0)
    position = coeffs["P0"] + b1 * coeffs["dP1"] + b2 * coeffs["dP2"] + t * n
    tangents = [_pick(smooth, lambda dP=dP, a=a: dP + ta[a] * n + t * na[a], lambda dP=dP: dP - n * _dot(n, dP))
                for a, dP in enumerate((coeffs["dP1"], coeffs["dP2"]))]
    g = _cross(*tangents)
    length = np.sqrt(_dot(g, g))
    # degenerate against the triangle's own size (a collapsed triangle's tangent is rounding)
    scale = _dot(coeffs["dP1"], coeffs["dP1"]) + _dot(coeffs["dP2"], coeffs["dP2"])
    side = _dot(g, n)
    ok = smooth & (length > DEGENERATE * scale) & (side != 0)
    normal = _pick(ok, lambda: g * (np.sign(side) / np.where(ok, length, 1.0)), n)
    return BaseFrame(position, normal, n, tangents, na)


def _pick(mask, a, b):
    """np.where(mask, a, b) for (k,) masks and (k,) or (3, k) values, without the work when the
    mask is all one way; ``a`` and ``b`` may be callables computing their value."""
    if mask.all():
        return a() if callable(a) else a
    value_b = b() if callable(b) else b
    if not mask.any():
        return value_b
    return np.where(mask, a() if callable(a) else a, value_b)


def _height(coeffs, b, L, La):
    """t(b) and its derivatives [t_1, t_2] along the barycentric directions e1, e2 (the partial
    derivatives in x = b_1, y = b_2)."""
    x, y = b[1], b[2]
    c = coeffs["cubic"]
    xx, xy, yy = x * x, x * y, y * y
    cubic = (c[0] + c[1] * x + c[2] * y + c[3] * xx + c[4] * xy + c[5] * yy
             + (c[6] * x + c[7] * y) * xx + (c[8] * x + c[9] * y) * yy)
    cx = c[1] + 2 * c[3] * x + c[4] * y + 3 * c[6] * xx + 2 * c[7] * xy + c[8] * yy
    cy = c[2] + c[4] * x + 2 * c[5] * y + c[7] * xx + 2 * c[8] * xy + 3 * c[9] * yy
    d = coeffs["quadratic"]
    q = d[0] + d[1] * x + d[2] * y + d[3] * xx + d[4] * xy + d[5] * yy
    qx = d[1] + 2 * d[3] * x + d[4] * y
    qy = d[2] + d[4] * x + 2 * d[5] * y
    # q (1 - |N|) / (1 + |N|), with d|N| along e_a = n . (n_a - n_0)
    g = (1 - L) / (1 + L)
    g1 = -2 / ((1 + L) * (1 + L))
    return cubic + q * g, [cx + qx * g + q * g1 * La[0], cy + qy * g + q * g1 * La[1]]


@dataclass
class Stencil:
    """The texels of a tile, the base there, and the directions along which the bake takes the
    displacement's derivatives.

    Attributes
    ----------
    centre : SurfacePoints of the ``k`` texels on the base (position S, normal: the base normal)
    step : list of 2 (k,) float64, the stencil's half-width ``h`` in texels, in x and in y
    base : (3, k) float64, S at the texels
    base_normal : (3, k) float64, the base normal at the texels
    base_differences : list of 2 (3, k) float64, ``2 h`` times the base's derivatives in x and
        y (per texel)
    directions : list of 2 SurfaceDirection, the motion of the texels' position, normal, UV
        and weights over ``2 h`` texels in x and in y (a differenced source is called at the
        texels moved by half of it either way: along the base's tangent plane, with the normal,
        UV and weights moved to first order)
    cell : (k,) intp, each point's texel in its tile (flat index into ``shape``), or None: a
        source without derivatives is then differenced at the points +- h, not between
        neighbouring texels (:func:`rates`)
    shape : (H, W) of the tile, or None
    size : (width, height) of the map in texels
    wanted : (k,) bool, the points whose rates are wanted (the others' values only serve their
        neighbours: a tile's halo), or None: all
    sensitivity : the source's (by_normal, by_uv) from :func:`sensitivities`, or None (then
        probed with ``surface``, the SmoothSurface, when needed)
    ghosts : int, the points from this index on are samples across seams (their directions
        follow their own faces' texels, not the tile's)
    """

    centre: object
    step: list
    base: np.ndarray
    base_normal: np.ndarray
    base_differences: list
    directions: list
    cell: np.ndarray = None
    shape: tuple = None
    ghosts: int = None
    size: tuple = None
    wanted: np.ndarray = None
    sensitivity: tuple = None
    surface: object = None


def step_for(displacement):
    """(relative, most texels) of the stencil's half-width for a source (see STEPS), or None for
    a source with exact derivatives."""
    if _displacement.has_derivatives(displacement):
        return None
    return STEPS["float64" if getattr(displacement, "precision", "float32") == "float64" else "float32"]


def make_stencil(surface, soup, tri, bary, uv, size, step):
    """The stencil of ``k`` texels.

    Parameters
    ----------
    surface : SmoothSurface
    soup : TriangleSoup (for the SurfacePoints records)
    tri : (k,) intp, triangles of the texels
    bary : (k, 3) float64, their barycentric weights
    uv : (k, 2) float64, their texel-centre UVs
    size : (width, height) of the map in texels
    step : (relative, most texels) from :func:`step_for`, or None for a source with exact
        derivatives (the directions then span one texel)

    Returns
    -------
    Stencil
    """
    if surface.kernels.bake is not None:
        return _compiled_stencil(surface, soup, tri, bary, uv, size, step)
    position, normal, rates, normal_rates = _frames(surface, tri, bary)
    centre = _points(tri, bary, position, normal, uv, soup)
    jac = np.take(surface.jacobian, tri, axis=-1)  # (3, 2, k)
    steps, differences, directions = [], [], []
    for axis in (0, 1):
        if step is None:
            h = np.full(tri.size, 0.5)
        else:
            relative, most = step
            # a tangent of (next to) no length (a pole's): no step (its normal is degenerate anyway)
            length = np.sqrt(_dot(rates[axis], rates[axis]))
            real = length > DEGENERATE * surface.extent
            h = np.minimum(most, relative * surface.extent / np.where(real, length, np.inf))
        dS, dn = 2 * h * rates[axis], 2 * h * normal_rates[axis]
        duv = np.zeros_like(uv)
        duv[:, axis] = 2 * h / size[axis]
        db = (2 * h * jac[:, axis]).T
        steps.append(h)
        differences.append(dS)
        directions.append(_displacement.SurfaceDirection(position=dS.T, normal=dn.T, uv=duv, barycentric=db))
    return Stencil(centre, steps, position, normal, differences, directions, size=tuple(size), surface=surface)


def _compiled_stencil(surface, soup, tri, bary, uv, size, step):
    """:func:`make_stencil` by its compiled twin (core.compiled.surface.smooth_stencil), the base
    and its moves in one pass over the texels."""
    k = tri.size
    position, normal = np.empty((3, k)), np.empty((3, k))
    differences, turns = np.empty((2, 3, k)), np.empty((2, 3, k))
    steps, uv_moves, bary_moves = np.empty((2, k)), np.empty((2, k, 2)), np.empty((2, k, 3))
    relative, most = step if step is not None else (0.0, 0.0)
    surface.kernels.bake.smooth_stencil(
        surface.by_triangle, surface.smooth, surface.curved, np.ascontiguousarray(tri, dtype=np.intp),
        np.ascontiguousarray(bary, dtype=np.float64), float(size[0]), float(size[1]), float(relative), float(most),
        float(surface.extent), step is None, position, normal, differences, turns, steps, uv_moves, bary_moves)
    centre = _points(tri, bary, position, normal, uv, soup)
    directions = [_displacement.SurfaceDirection(position=differences[a].T, normal=turns[a].T, uv=uv_moves[a],
                                                 barycentric=bary_moves[a]) for a in (0, 1)]
    return Stencil(centre, [steps[0], steps[1]], position, normal, [differences[0], differences[1]], directions,
                   size=tuple(size), surface=surface)


def _pair(centre, direction, part, fraction=0.5):
    """The points ``part`` of ``centre`` moved by ``+ fraction`` then ``- fraction`` of
    ``direction``, as one SurfacePoints record of twice as many points (the normal moved to
    first order and made unit again)."""
    k = part.stop - part.start
    out = {name: np.empty((2 * k, width)) for name, width in (("position", 3), ("normal", 3), ("uv", 2),
                                                                 ("barycentric", 3))}
    for half, sign in ((slice(0, k), fraction), (slice(k, 2 * k), -fraction)):
        for name in ("position", "uv", "barycentric"):
            out[name][half] = getattr(centre, name)[part] + sign * getattr(direction, name)[part]
        moved = centre.normal[part] + sign * direction.normal[part]
        out["normal"][half] = moved / np.sqrt(np.einsum("kd,kd->k", moved, moved))[:, None]
    tri = centre.triangle[part]
    return _displacement.SurfacePoints(triangle=np.concatenate([tri, tri]), soup=centre.soup, **out)


def _frames(surface, tri, bary):
    """The base at ``k`` texels and its derivatives per texel in x and y, chunk by chunk (the
    temporaries of a chunk stay in the processor's cache).

    Returns
    -------
    position, normal : (3, k) float64, S and the base normal
    rates : [S_x, S_y], (3, k) float64 each
    normal_rates : [n_x, n_y], the base normal's rates, (3, k) float64 each: by the vertex shape
        operators on smooth triangles with area, as the interpolated normal's elsewhere
    """
    k = tri.size
    position, normal = np.empty((3, k)), np.empty((3, k))
    compiled = surface.kernels.bake
    if compiled is not None:
        # core.compiled.surface.smooth_frames, its compiled twin
        both, turns = np.empty((2, 3, k)), np.empty((2, 3, k))
        compiled.smooth_frames(surface.by_triangle, surface.smooth, surface.curved,
                               np.ascontiguousarray(tri, dtype=np.intp), np.ascontiguousarray(bary, dtype=np.float64),
                               position, normal, both, turns)
        return position, normal, [both[0], both[1]], [turns[0], turns[1]]
    rates = [np.empty((3, k)), np.empty((3, k))]
    normal_rates = [np.empty((3, k)), np.empty((3, k))]
    for lo in range(0, k, CHUNK):
        part = slice(lo, min(lo + CHUNK, k))
        coeffs = surface.gather(tri[part])
        jac = coeffs["jacobian"]
        b = [np.ascontiguousarray(bary[part, i]) for i in range(3)]
        frame = evaluate(coeffs, b)
        position[:, part], normal[:, part] = frame.position, frame.normal
        # d/dx = (d b_1 / dx) d/de1 + (d b_2 / dx) d/de2
        steps = [jac[1, axis] * frame.tangents[0] + jac[2, axis] * frame.tangents[1] for axis in (0, 1)]
        turns = _pick(coeffs["curved"] & coeffs["smooth"],
                      partial(_shape_turns, coeffs, b, frame, steps), partial(_interpolated_turns, jac, frame))
        for axis in (0, 1):
            rates[axis][:, part] = steps[axis]
            normal_rates[axis][:, part] = turns[axis]
    return position, normal, rates, normal_rates


def _shape_turns(coeffs, b, frame, steps):
    """(2, 3, k): the base normal's rates in x and y by the vertex shape operators."""
    return np.stack(_curvature.normal_rates(coeffs, b, frame.normal, steps))


def _interpolated_turns(jac, frame):
    """(2, 3, k): the interpolated normal's rates in x and y."""
    return np.stack([jac[1, axis] * frame.interpolated_rates[0] + jac[2, axis] * frame.interpolated_rates[1]
                     for axis in (0, 1)])


def _points(tri, bary, position, normal, uv, soup):
    return _displacement.SurfacePoints(triangle=tri, barycentric=bary, position=position.T, normal=normal.T,
                                       uv=uv, soup=soup)


def rates(stencil, displacement, scale, want_offsets):
    """Call the source for the stencil (the only step that runs user code).

    Parameters
    ----------
    stencil : Stencil
    displacement : the source (core.displacement protocol)
    scale : float, the displacement's scale
    want_offsets : bool, also return the displacement at the texels themselves

    A source without derivatives is differenced between neighbouring texels where the stencil
    knows the texels' places in their tile (``cell``; NEIGHBOURS), at the points +- h elsewhere;
    a sample across a seam differenced between neighbours gets its tile's steps in
    ``base_differences`` (its own are along its face's texels).

    Returns
    -------
    offsets : (3, k) float64 offsets D at the texels, or None (always given by sources with
        exact derivatives)
    rates : list of 2 (3, k) float64, D(+h) - D(-h) in x and in y (or 2 h times the exact
        derivatives), to add to the stencil's ``base_differences``
    """
    if _displacement.has_derivatives(displacement):
        return _exact_rates(stencil, displacement, scale)
    if stencil.cell is not None:
        return _neighbour_rates(stencil, displacement, scale, want_offsets)
    return _differenced_rates(stencil, displacement, scale, want_offsets)


def displaced_normals(stencil, offsets, rates, compiled=None):
    """The displaced surface's unit normals at the stencil's texels.

    Parameters
    ----------
    stencil : Stencil
    offsets, rates : as :func:`rates` returns them
    compiled : the bake kernels (core.compiled.surface.smooth_normals runs), or None

    Returns
    -------
    normals : (3, k) float64, unit normals of X = S + D, on the side of the base normal for a
        displacement that does not fold the surface (the base normal where X is degenerate)
    offsets : (3, k) float64 (zero where not finite), or None
    nonfinite : (k,) bool, texels where the displacement or its derivative is not finite
    """
    if compiled is not None:
        # core.compiled.surface.smooth_normals, its compiled twin
        k = stencil.base_normal.shape[1]
        normals, bad = np.empty((3, k)), np.empty(k, dtype=bool)
        given = offsets is not None
        if given:
            offsets = np.array(offsets, dtype=np.float64, order="C")
        compiled.smooth_normals(np.ascontiguousarray(stencil.base_differences), np.ascontiguousarray(rates),
                                np.ascontiguousarray(stencil.base_normal), offsets if given else np.zeros((0, 0)),
                                normals, bad)
        return normals, offsets, bad
    tangents = [d + r for d, r in zip(stencil.base_differences, rates)]
    nonfinite = ~np.isfinite(tangents[0] + tangents[1]).all(axis=0)
    if offsets is not None:
        nonfinite |= ~np.isfinite(offsets).all(axis=0)
        offsets = np.where(nonfinite, 0.0, offsets)
    tangents = [np.where(nonfinite, d, x) for d, x in zip(stencil.base_differences, tangents)]
    base_side = _dot(_cross(*stencil.base_differences), stencil.base_normal)
    g = _cross(*tangents)
    length = np.sqrt(_dot(g, g))
    # degenerate: the base or the displaced surface has (next to) no area over the stencil
    base_scale = sum(_dot(d, d) for d in stencil.base_differences)
    scale = _dot(tangents[0], tangents[0]) + _dot(tangents[1], tangents[1])
    ok = (length > DEGENERATE * scale) & (np.abs(base_side) > DEGENERATE * base_scale)
    normals = np.where(ok, g * (np.sign(base_side) / np.where(ok, length, 1.0)), stencil.base_normal)
    return normals, offsets, nonfinite


def _differenced_rates(stencil, displacement, scale, want_offsets):
    """Offsets at the texels (or None) and D(+h) - D(-h) in x and y, from the source at the
    texels moved by +- h, POINT_CHUNK texels per call (the moved points of a chunk at a time)."""
    k = len(stencil.centre)
    rates = [np.empty((3, k)), np.empty((3, k))]
    for axis, direction in enumerate(stencil.directions):
        for lo in range(0, k, POINT_CHUNK):
            part = slice(lo, min(lo + POINT_CHUNK, k))
            both = _displacement.evaluate(displacement, _pair(stencil.centre, direction, part), scale)
            n = part.stop - lo
            rates[axis][:, part] = (both[:n] - both[n:]).T
    offsets = None
    if want_offsets:
        offsets = _displacement.evaluate(displacement, stencil.centre, scale).T
    return offsets, rates


def _exact_rates(stencil, displacement, scale):
    """Offsets at the texels and their exact rates over the stencil's differences (2 h times the
    derivative in x and y), from a source that gives derivatives. Where a derivative is not
    finite but the value is (a kink: ``sqrt`` or ``abs`` at 0), it is differenced over
    KINK_STEP of the direction instead."""
    offsets, rates = _displacement.evaluate_derivatives(displacement, stencil.centre, stencil.directions, scale)
    finite = np.isfinite(offsets).all(axis=1)
    for axis, rate in enumerate(rates):
        kink = finite & ~np.isfinite(rate).all(axis=1)
        if kink.any():
            rate[kink] = _kink_rate(stencil, displacement, scale, axis, np.nonzero(kink)[0])
    return offsets.T, [r.T for r in rates]


def _kink_rate(stencil, displacement, scale, axis, ids):
    """The rate over the direction ``axis`` at the texels ``ids``, by the central difference of
    the source at +- KINK_STEP of the direction: (len(ids), 3) float64."""
    return _subset_difference(stencil, displacement, scale, axis, ids, KINK_STEP) / (2 * KINK_STEP)


def _subset_difference(stencil, displacement, scale, axis, ids, fraction):
    """D(+ fraction) - D(- fraction) of the direction ``axis`` at the points ``ids`` of the
    stencil: (len(ids), 3) float64 (POINT_CHUNK points per call)."""
    c, d = stencil.centre, stencil.directions[axis]
    out = np.empty((ids.size, 3))
    for lo in range(0, ids.size, POINT_CHUNK):
        part = ids[lo:lo + POINT_CHUNK]
        subset = _displacement.SurfacePoints(triangle=c.triangle[part], barycentric=c.barycentric[part],
                                             position=c.position[part], normal=c.normal[part], uv=c.uv[part],
                                             soup=c.soup)
        moves = _displacement.SurfaceDirection(position=d.position[part], normal=d.normal[part], uv=d.uv[part],
                                               barycentric=d.barycentric[part])
        both = _displacement.evaluate(displacement, _pair(subset, moves, slice(0, part.size), fraction), scale)
        out[lo:lo + part.size] = both[:part.size] - both[part.size:]
    return out


def _neighbour_rates(stencil, displacement, scale, want_offsets):
    """Offsets at the points (or None) and their rates over the stencil's differences in x and
    y, from the source evaluated once at every point and differenced between neighbouring
    texels where that holds in both axes (NEIGHBOURS), on the stencil (+- h) elsewhere.

    A point differenced between neighbours takes the steps of its rows (the base points'
    differences, with the offsets' differences as its rates), turned so that the base normal
    is its own again (:func:`_turned`): ``stencil.base_differences`` is updated there."""
    k = len(stencil.centre)
    offsets, heights = _displacement.evaluate(displacement, stencil.centre, scale, heights=True)
    offsets = offsets.T
    finite = np.isfinite(offsets).all(axis=0)
    compiled = None if stencil.surface is None else stencil.surface.kernels.bake
    if compiled is not None:
        # core.compiled.surface.neighbour_rates: _rows_kept, _turned and the rates below in one pass
        raw, found = _compiled_differences(stencil, offsets, compiled)
        good = found[0] & found[1]
        by_normal, by_uv = stencil.sensitivity or sensitivities(stencil.surface, stencil.centre.soup, displacement,
                                                                scale, stencil.size)
        rates = [np.zeros((3, k)), np.zeros((3, k))]
        keep = np.empty(k, dtype=bool)
        compiled.neighbour_rates(raw, good, np.ascontiguousarray(stencil.base_normal),
                                 *stencil.base_differences,
                                 *(np.ascontiguousarray(d.normal) for d in stencil.directions),
                                 np.ascontiguousarray(np.broadcast_to(stencil.step, (2, k)), dtype=np.float64),
                                 np.empty(0) if heights is None else np.ascontiguousarray(heights, dtype=np.float64),
                                 k if stencil.ghosts is None else stencil.ghosts, float(by_normal), float(by_uv),
                                 NEIGHBOUR_ANGLE, DEGENERATE, *rates, *stencil.base_differences, keep)
        rest = np.flatnonzero(~keep if stencil.wanted is None else ~keep & stencil.wanted)
        for axis in (0, 1):
            if rest.size:
                rates[axis][:, rest] = _subset_difference(stencil, displacement, scale, axis, rest, 0.5).T
            rates[axis][:, ~finite] = np.nan
        return (offsets if want_offsets else None), rates
    found = _neighbour_differences(stencil, offsets)
    good = found[0][1] & found[1][1]
    if good.any():
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            good, differences = _rows_kept(stencil, displacement, scale, good, found, heights)
            steps, differences = _turned(stencil.base_normal, [f[2] for f in found], differences)
    rest = np.flatnonzero(~good if stencil.wanted is None else ~good & stencil.wanted)
    rates = []
    for axis in (0, 1):
        twice = 2 * stencil.step[axis]
        rate = np.zeros((3, k))
        if good.any():
            np.copyto(rate, twice * differences[axis], where=good)
            np.copyto(stencil.base_differences[axis], twice * steps[axis], where=good)
        if rest.size:
            rate[:, rest] = _subset_difference(stencil, displacement, scale, axis, rest, 0.5).T
        rate[:, ~finite] = np.nan
        rates.append(rate)
    return (offsets if want_offsets else None), rates


def _rows_kept(stencil, displacement, scale, good, found, heights):
    """Of the points ``good`` ((k,) bool) whose rows are complete, those whose rows' differences
    stand for their own steps' ((k,) bool), with those differences ((3, k) each, x and y).

    A row's step ``t`` is written in the texel's own steps ``t = a S_x + b S_y``: its normal turn
    by the vertex shape operators is then ``a n_x + b n_y``; the base normals' own turn along the
    row differs from it by a gap, and the texel-centre UVs move by ``e - (a, b)`` texels off
    the surface's UVs where the row crosses an edge at which the texels' steps turn. A height's
    offsets ``h n`` are corrected for the gap of their ``n``; what remains (the source's own
    rate in the normal, and its rate in the UVs, probed on the mesh: :func:`sensitivities`)
    times the gap and the UVs' lag must stay within NEIGHBOUR_ANGLE of the step."""
    own = [d / (2 * h) for d, h in zip(stencil.base_differences, stencil.step)]
    turns = [d.normal.T / (2 * h) for d, h in zip(stencil.directions, stencil.step)]
    g00, g01, g11 = _dot(own[0], own[0]), _dot(own[0], own[1]), _dot(own[1], own[1])
    det = g00 * g11 - g01 * g01
    keep = good & (np.abs(det) > DEGENERATE * (g00 * g11))
    inv = 1.0 / np.where(keep, det, 1.0)
    by_normal, by_uv = stencil.sensitivity or sensitivities(stencil.surface, stencil.centre.soup, displacement,
                                                            scale, stencil.size)
    ghost = np.arange(good.size) >= (good.size if stencil.ghosts is None else stencil.ghosts)
    out = []
    for axis, (difference, _, step, turn) in enumerate(found):
        r0, r1 = _dot(own[0], step), _dot(own[1], step)
        a, b = (g11 * r0 - g01 * r1) * inv, (g00 * r1 - g01 * r0) * inv
        gap = a * turns[0] + b * turns[1] - turn
        if heights is not None:
            difference = difference + heights * gap
        # a sample across a seam carries its own face's UVs, which follow the surface
        lag = np.where(ghost, 0.0, np.hypot(a - (axis == 0), b - (axis == 1)))
        length = np.sqrt(_dot(step, step))
        keep &= by_normal * np.sqrt(_dot(gap, gap)) + by_uv * lag <= NEIGHBOUR_ANGLE * length
        out.append(difference)
    return keep, out


def sensitivities(surface, soup, displacement, scale, size):
    """The source's largest rates in the normal (per radian; a height's own, without the turn
    of its ``h n``) and in the UVs (per texel of a map of ``size``), probed at the base's points
    at the centres of PROBES triangles spread over the mesh, times PROBE_MARGIN: (by_normal,
    by_uv) floats, the same whatever the tiles (core.baker probes once per bake)."""
    tri = np.unique(np.linspace(0, len(soup) - 1, min(PROBES, len(soup))).astype(np.intp))
    bary = np.full((tri.size, 3), 1.0 / 3.0)
    position, normal, _, _ = _frames(surface, tri, bary)
    n = normal.T
    side = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    uv = soup.uvs[tri].mean(axis=1)
    texel = 1.0 / np.asarray(size, dtype=np.float64)
    moved = [(n, uv)]
    for tilt in (side, np.cross(n, side)):
        turned = n + PROBE_TURN * tilt
        moved.append((turned / np.linalg.norm(turned, axis=1, keepdims=True), uv))
    for axis in (0, 1):
        moved.append((n, uv + PROBE_UV * texel * np.eye(2)[axis]))
    points = _displacement.SurfacePoints(
        triangle=np.tile(tri, 5), barycentric=np.tile(bary, (5, 1)), position=np.tile(position.T, (5, 1)),
        normal=np.concatenate([m[0] for m in moved]), uv=np.concatenate([m[1] for m in moved]), soup=soup)
    values, heights = _displacement.evaluate(displacement, points, scale, heights=True)
    values = (values if heights is None else heights[:, None]).reshape(5, tri.size, -1)
    with np.errstate(invalid="ignore"):
        change = np.linalg.norm(values[1:] - values[0], axis=2)
    change = np.where(np.isfinite(change), change, 0.0)
    return (PROBE_MARGIN * float(change[:2].max()) / PROBE_TURN,
            PROBE_MARGIN * float(change[2:].max()) / PROBE_UV)


def _turned(normal, steps, differences):
    """The rows' steps and the offsets' differences along them ([x, y], (3, k) each), turned by
    the least rotation that takes the normal of the steps (on the side of ``normal``) to the
    base normal ``normal``: the rows' steps are averages of the texels' steps across the edges
    they cross, whose plane may lean from the base's tangent plane there; the turn keeps the
    displaced normal's lean from the rows' plane and the base normal of the texel itself."""
    plane = _cross(*steps)
    with np.errstate(invalid="ignore", divide="ignore"):
        plane = plane * (np.sign(_dot(plane, normal)) / np.sqrt(_dot(plane, plane)))
    axis, c = _cross(plane, normal), _dot(plane, normal)
    # Rodrigues' formula for the rotation of ``plane`` onto ``normal``: v c + a x v + a (a . v) / (1 + c)
    factor = 1.0 / np.maximum(1.0 + c, DEGENERATE)

    def turn(v):
        return v * c + _cross(axis, v) + axis * (_dot(axis, v) * factor)
    return [turn(v) for v in steps], [turn(v) for v in differences]


def _neighbour_differences(stencil, offsets):
    """Per axis (x, y): the sixth-order difference of the offsets along the points' rows (per
    texel, (3, k)), where it holds ((k,) bool: the neighbours are the surface's and the
    difference's estimated error is within NEIGHBOUR_ANGLE of the step), and the same
    differences of the base points (the row's step) and of the base normals (the row's turn).
    The values are laid on the tile's grid (NaN where no finite point is), so that a row is a
    shifted view of it."""
    compiled = None if stencil.surface is None else stencil.surface.kernels.bake
    if compiled is not None:
        differences, good = _compiled_differences(stencil, offsets, compiled)
        return [(differences[a, 6:9], good[a], differences[a, :3], differences[a, 3:6]) for a in (0, 1)]
    P, (H, W) = NEIGHBOURS, stencil.shape
    rows, cols = np.divmod(stencil.cell, W)
    values = _row_values(stencil, offsets)
    seams = stencil.ghosts is not None and stencil.ghosts < len(stencil.centre)
    grid = np.full((values.shape[0], H + 2 * P, W + 2 * P), np.nan)
    grid.reshape(values.shape[0], -1)[:, (rows + P) * (W + 2 * P) + cols + P] = np.where(
        np.isfinite(values).all(axis=0), values, np.nan)
    centre = grid[:, P:P + H, P:P + W]
    out = []
    with np.errstate(invalid="ignore", over="ignore"):
        for axis in (0, 1):
            def shifted(m, axis=axis):
                return grid[:, P:P + H, P + m:P + m + W] if axis == 0 else grid[:, P + m:P + m + H, P:P + W]
            spans = [shifted(m)[:9] - shifted(-m)[:9] for m in range(1, P + 1)]
            step = 0.5 * spans[0][:3]
            length = np.sqrt(_dot(step, step))
            good = length > 0
            for m in (1, -1, P, -P):
                beside = shifted(m)
                bend = beside[:3] - centre[:3] - m * step
                good &= _dot(bend, bend) <= NEIGHBOUR_BEND * NEIGHBOUR_BEND * (m * m) * (length * length)
                if seams:
                    du, dv = beside[9:] - centre[9:]
                    good &= du * du + dv * dv <= NEIGHBOUR_UV * NEIGHBOUR_UV * (m * m)
            # (a texel between without a finite value leaves the differences NaN: not converged)
            sixth = sum(w * d for w, d in zip(SIXTH_ORDER, spans))
            fourth = sum(w * d[6:9] for w, d in zip(FOURTH_ORDER, spans))
            good &= _converged(sixth[6:9], fourth, 0.5 * spans[0][6:9], length)
            picked = np.take(good.reshape(-1), stencil.cell)
            sixth = np.take(sixth.reshape(9, -1), stencil.cell, axis=1)
            out.append((sixth[6:9], picked, sixth[:3], sixth[3:6]))
    return out


def _row_values(stencil, offsets):
    """(11, k): the points' base points, base normals, offsets and UVs in texels."""
    return np.concatenate([stencil.base, stencil.base_normal, offsets,
                           (stencil.centre.uv * np.asarray(stencil.size, dtype=np.float64)).T])


def _compiled_differences(stencil, offsets, compiled):
    """:func:`_neighbour_differences` by its compiled twin (core.compiled.surface.
    neighbour_differences, which lays the values on the tile's grid side by side): the
    differences (2, 9, k: x and y; the base points', the base normals', the offsets') and
    whether they hold (2, k)."""
    rows, cols = np.divmod(stencil.cell, stencil.shape[1])
    k = rows.size
    differences, good = np.empty((2, 9, k)), np.empty((2, k), dtype=bool)
    seams = stencil.ghosts is not None and stencil.ghosts < len(stencil.centre)
    compiled.neighbour_differences(_row_values(stencil, offsets), rows, cols, tuple(stencil.shape), NEIGHBOURS,
                                   seams, NEIGHBOUR_BEND, NEIGHBOUR_UV, NEIGHBOUR_ANGLE, CONVERGENCE,
                                   np.array(SIXTH_ORDER), np.array(FOURTH_ORDER), differences, good)
    return differences, good


def _converged(sixth, fourth, second, length):
    """(H, W) bool: the sixth-order difference's error is within NEIGHBOUR_ANGLE of the step:
    the fourth-order one's is (about |D6 - D4|), or, where the three converge (|D6 - D4| <=
    CONVERGENCE |D4 - D2|), the sixth's own estimate is (for a wave of k radians per texel the
    successive errors shrink by k^2 / 5 and k^2 / 4.7: the sixth's error is about
    |D6 - D4|^2 / |D4 - D2|). A jump J of the source beyond the next texel does not converge
    (3/5 and more); one between the texel and the next (D2, D4, D6 = J (1/2, 7/12, 37/60))
    passes up to 7.5 % of the step and shows as a slope over the texel, as on a mesh displaced
    at the texels."""
    a, b = sixth - fourth, fourth - second
    a, b = np.sqrt(_dot(a, a)), np.sqrt(_dot(b, b))
    bound = NEIGHBOUR_ANGLE * length
    return (a <= bound) | ((a * a <= bound * b) & (a <= CONVERGENCE * b))
