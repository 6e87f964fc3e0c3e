"""Analytic surfaces and meshes with known normals, shared by the tests (and tools/accuracy.py):
meshes built from exact parametric surfaces (a plane, a sphere, a torus, an ellipsoid, and a
sphere cut into islands and a torus closed across their UV seams), exact normals of displaced
surfaces obtained by differentiation, and the nearest-point references the two methods are
measured against. numpy and the package's core only: no bpy.

Conventions follow ``core/__init__.py``: a map is ``(h, w, k)`` with row 0 at v = 0 and
texel ``(x, y)`` centred at ``((x + 0.5) / w, (y + 0.5) / h)``.
"""

import numpy as np

from displaced_normals.core.raster import RasterSetup, rasterize
from displaced_normals.core.soup import TriangleSoup

from helpers import angle_deg, decode_colours


def texel_centres(width, height):
    """(u, v) of every texel centre, each (height, width): u[y, x] = (x + .5) / width."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    return np.meshgrid(u, v)


def grid_triangles(nu, nv):
    """Triangles of an (nu + 1) x (nv + 1) vertex grid, index ``j * (nu + 1) + i``,
    counter-clockwise when i grows with u and j with v."""
    tris = []
    for j in range(nv):
        for i in range(nu):
            a = j * (nu + 1) + i
            b, c = a + 1, a + nu + 1
            tris += [(a, b, c + 1), (a, c + 1, c)]
    return np.array(tris, dtype=np.int64)


def grid_params(nu, nv):
    """(n, 2) parameters (s, t) in [0, 1]^2 of the grid vertices, s fastest."""
    s, t = np.meshgrid(np.linspace(0.0, 1.0, nu + 1), np.linspace(0.0, 1.0, nv + 1))
    return np.stack([s.ravel(), t.ravel()], axis=1)


def plane_mesh(n=8, mirrored=False, rotation=None, normals=None):
    """The unit square z = 0 as an n x n grid mesh, UV = (x, y).

    mirrored : UV = (1 - x, y), so every UV triangle is clockwise; the tangent is then -x
        with bitangent sign -1 (MikkTSpace keeps the bitangent along +y = dP/dv).
    rotation : optional (3, 3) matrix applied to positions, normals and tangents.
    normals : optional callable (x, y) -> (n, 3) corner normals, else +z.
    """
    st = grid_params(n, n)
    pos = np.column_stack([st, np.zeros(len(st))])
    uv = st.copy()
    tan = np.tile([1.0, 0.0, 0.0, 1.0], (len(st), 1))
    if mirrored:
        uv[:, 0] = 1.0 - uv[:, 0]
        tan = np.tile([-1.0, 0.0, 0.0, -1.0], (len(st), 1))
    nor = np.tile([0.0, 0.0, 1.0], (len(st), 1)) if normals is None else normals(st[:, 0], st[:, 1])
    if rotation is not None:
        pos = pos @ rotation.T
        nor = nor @ rotation.T
        tan = np.column_stack([tan[:, :3] @ rotation.T, tan[:, 3]])
    return TriangleSoup.from_indexed(pos, grid_triangles(n, n), uv, nor, tan)


def rotation_matrix(axis, angle):
    """Rotation by ``angle`` radians about ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def sphere_point(u, v):
    """Unit sphere, phi = 2 pi u, theta = pi v the polar angle measured from the SOUTH pole.

    With theta from the south pole, dS/du x dS/dv points outward, so a counter-clockwise UV
    triangle is outward facing (as on Blender's UV sphere, where v grows upward).
    """
    phi = 2.0 * np.pi * np.asarray(u, dtype=np.float64)
    theta = np.pi * np.asarray(v, dtype=np.float64)
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), -np.cos(theta)], axis=-1)


def sphere_tangent(u):
    """Unit d/du direction of :func:`sphere_point`: (-sin phi, cos phi, 0)."""
    phi = 2.0 * np.pi * np.asarray(u, dtype=np.float64)
    return np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], axis=-1)


def sphere_mesh(n_lon, n_lat):
    """Latitude/longitude sphere: vertices exactly on the unit sphere, UV = (phi/2pi, theta/pi),
    vertex normals = exact sphere normals, tangents = unit d/du with sign +1. The seam and
    pole vertices are duplicated per column, so the UV map is one rectangle."""
    uv = grid_params(n_lon, n_lat)
    pos = sphere_point(uv[:, 0], uv[:, 1])
    tan = np.column_stack([sphere_tangent(uv[:, 0]), np.ones(len(uv))])
    return TriangleSoup.from_indexed(pos, grid_triangles(n_lon, n_lat), uv, pos.copy(), tan)


def normal_from_partials(xu, xv):
    """normalize(dX/du x dX/dv)."""
    n = np.cross(xu, xv)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def central_difference_normal(surface, u, v, step=1e-5):
    """Normal of the exact parametric surface ``surface(u, v) -> (..., 3)`` by central
    differences (truncation error ~ step^2, rounding ~ 1e-16 / step: both far below the
    tolerances of the tests)."""
    xu = (surface(u + step, v) - surface(u - step, v)) / (2 * step)
    xv = (surface(u, v + step) - surface(u, v - step)) / (2 * step)
    return normal_from_partials(xu, xv)


def boundary_mask(covered):
    """Covered texels with an uncovered (or off-map) 8-neighbour: where the fan is one-sided."""
    h, w = covered.shape
    padded = np.zeros((h + 2, w + 2), dtype=bool)
    padded[1:-1, 1:-1] = covered
    full = np.ones_like(covered)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            full &= padded[1 + dy:h + 1 + dy, 1 + dx:w + 1 + dx]
    return covered & ~full


# ------------------------------------------------------------ meshes closed across their UV seams
# (test_seams.py, the compiled path's tests): one position on both sides of every seam, so that
# the surface continues where the UV map is cut

def rotation2(degrees):
    """(2, 2) rotation by ``degrees``, counter-clockwise."""
    a = np.radians(degrees)
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


MIRROR = np.diag([-1.0, 1.0])
# island k holds the quarter u in [k/4, (k+1)/4] of the sphere; chart = A (u - k/4, v) + c
LAYOUTS = [(0.42 * np.eye(2), np.array([0.06, 0.06])),
           (0.42 * rotation2(90), np.array([0.96, 0.58])),
           (0.42 * MIRROR, np.array([0.40, 0.06])),
           (0.30 * rotation2(180), np.array([0.78, 0.50]))]


def sphere_frame(u, v):
    """Unit dS/du, dS/dv and the outward normal of :func:`sphere_point`."""
    phi, theta = 2 * np.pi * np.asarray(u), np.pi * np.asarray(v)
    xu = np.stack([-np.sin(phi), np.cos(phi), 0 * phi], -1)
    xv = np.stack([np.cos(theta) * np.cos(phi), np.cos(theta) * np.sin(phi), np.sin(theta)], -1)
    return xu, xv, sphere_point(u, v)


def chart_frame(u, v, layout):
    """The tangent frame of an island's chart at (u, v): T along the chart's u on the sphere, the
    sign of the chart's orientation, N the normal."""
    xu, xv, n = sphere_frame(u, v)
    inverse = np.linalg.inv(layout[0])
    t = inverse[0, 0] * xu + inverse[1, 0] * xv
    return t / np.linalg.norm(t, axis=-1, keepdims=True), np.sign(np.linalg.det(layout[0])), n


def island_sphere(nu=64, nv=32, layouts=LAYOUTS):
    """A closed UV sphere (the seam column and each pole one position) whose longitude is cut
    into len(layouts) islands. Returns the soup and each triangle's island index."""
    count = len(layouts)
    st = grid_params(nu, nv)
    grid = sphere_point(st[:, 0], st[:, 1]).reshape(nv + 1, nu + 1, 3)
    grid[:, -1] = grid[:, 0]
    grid[0, :], grid[-1, :] = grid[0, 0], grid[-1, 0]
    tris = grid_triangles(nu, nv)
    i, j = tris % (nu + 1), tris // (nu + 1)
    column = i.min(axis=1)
    parts = []
    for k, layout in enumerate(layouts):
        mine = (column >= k * nu // count) & (column < (k + 1) * nu // count)
        u, v = i[mine] / nu, j[mine] / nv
        t, sign, n = chart_frame(u, v, layout)
        uv = np.stack([u - k / count, v], -1) @ layout[0].T + layout[1]
        parts.append((grid[j[mine], i[mine]], n, uv, np.concatenate([t, np.full(u.shape + (1,), sign)], -1),
                      np.full(mine.sum(), k)))
    pos, nor, uv, tan, owner = (np.concatenate(p) for p in zip(*parts))
    return TriangleSoup(pos, nor, uv, tan), owner


def chart_to_sphere(x, k, layouts=LAYOUTS):
    """The sphere's (u, v) of chart points x (..., 2) of island k, continued beyond the island."""
    d = (x - layouts[k][1]) @ np.linalg.inv(layouts[k][0]).T
    return d[..., 0] + k / len(layouts), d[..., 1]


def torus(nu=48, nv=24):
    """A torus whose UV square is one island wrapping around in u and in v (identical positions on
    both sides of each seam); exact normals, tangents along u."""
    st = grid_params(nu, nv)
    grid = torus_point(st[:, 0], st[:, 1]).reshape(nv + 1, nu + 1, 3)
    grid[:, -1] = grid[:, 0]
    grid[-1, :] = grid[0, :]
    a, b = 2 * np.pi * st[:, 0], 2 * np.pi * st[:, 1]
    normal = np.stack([np.cos(a) * np.cos(b), np.sin(a) * np.cos(b), np.sin(b)], -1)
    tangent = np.stack([-np.sin(a), np.cos(a), 0 * a, np.ones_like(a)], -1)
    return TriangleSoup.from_indexed(grid.reshape(-1, 3), grid_triangles(nu, nv), st, normal, tangent)


# ------------------------------------------------------------ nearest-point references

TORUS_R, TORUS_r = 1.0, 0.4  # major and minor radius of the test torus


def torus_point(u, v, R=TORUS_R, r=TORUS_r):
    """Torus about z: phi = 2 pi u around the axis, theta = 2 pi v around the tube (theta = 0
    on the outer equator, increasing upward), so dS/du x dS/dv points outward."""
    phi, theta = 2.0 * np.pi * np.asarray(u, dtype=np.float64), 2.0 * np.pi * np.asarray(v, dtype=np.float64)
    rho = R + r * np.cos(theta)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), r * np.sin(theta)], axis=-1)


def torus_normal(u, v):
    phi, theta = 2.0 * np.pi * np.asarray(u, dtype=np.float64), 2.0 * np.pi * np.asarray(v, dtype=np.float64)
    return np.stack([np.cos(theta) * np.cos(phi), np.cos(theta) * np.sin(phi), np.sin(theta)], axis=-1)


def torus_mesh(n_major, n_minor, R=TORUS_R, r=TORUS_r):
    """Torus grid mesh: vertices exactly on the torus, UV = (phi / 2 pi, theta / 2 pi), exact
    vertex normals, tangents = unit d/du with sign +1; the seams are duplicated, so the UV map
    is the whole unit square."""
    uv = grid_params(n_major, n_minor)
    pos = torus_point(uv[:, 0], uv[:, 1], R, r)
    tan = np.column_stack([sphere_tangent(uv[:, 0]), np.ones(len(uv))])
    return TriangleSoup.from_indexed(pos, grid_triangles(n_major, n_minor), uv, torus_normal(uv[:, 0], uv[:, 1]), tan)


def sphere_nearest(points):
    """Nearest points of the unit sphere and their normals: (k, 3) -> (k, 3), (k, 3)."""
    n = points / np.linalg.norm(points, axis=-1, keepdims=True)
    return n, n


def torus_nearest(points, R=TORUS_R, r=TORUS_r):
    """Nearest points of the torus and their outward normals: through the nearest point of the
    core circle."""
    rho = np.linalg.norm(points[..., :2], axis=-1, keepdims=True)
    core = np.concatenate([R * points[..., :2] / rho, np.zeros_like(rho)], axis=-1)
    n = points - core
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    return core + r * n, n


def nearest_point_reference(soup, nearest, displacement, width, height, step=1e-6, every=1):
    """Exact normals of the displaced smooth surface as a mesh's UVs map onto it.

    Each texel's point on its flat triangle (the rasterizer's triangle and weights) goes to the
    nearest point Q of the smooth surface the mesh stands for (``nearest``), with that
    surface's normal n there; the displaced surface is X = Q + h(Q, n, u, v) n for a height or
    Q + D(Q, n, u, v) for an offset, the displacement seeing the texel's own (u, v). Its normal
    is normalize(X_u x X_v), by central differences of ``step`` in UV through the triangle's
    own affine UV map, oriented by the UV winding (CCW UV triangles face outward).

    Parameters
    ----------
    soup : TriangleSoup whose corners lie on the surface
    nearest : callable (k, 3) points -> (nearest points (k, 3), unit normals (k, 3))
    displacement : callable (P, N, u, v) -> (k,) heights or (k, 3) offsets
    width, height : map size
    every : int, compute the reference at every ``every``-th texel in x and in y only (a
        regular sample of the map, for statistics at a fraction of the cost)

    Returns
    -------
    covered : (height, width) bool, covered texels where the reference was computed
    normals : (height, width, 3) float64, unit (zero elsewhere)
    """
    setup = RasterSetup(soup.uvs, width, height)
    tri, bary = rasterize(setup, 0, 0, width, height)
    covered = tri >= 0
    sample = np.zeros_like(covered)
    sample[::every, ::every] = True
    covered &= sample
    t, b = tri[covered], bary[covered]
    ys, xs = np.nonzero(covered)
    u, v = (xs + 0.5) / width, (ys + 0.5) / height
    e = np.stack([soup.uvs[:, 1] - soup.uvs[:, 0], soup.uvs[:, 2] - soup.uvs[:, 0]], axis=-1)[t]  # (k, 2, 2)
    # d(b1, b2)/d(u, v) is the inverse of the UV edge matrix; b0 takes the rest
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.linalg.inv(e)
    dbdu = np.concatenate([-inv.sum(axis=1, keepdims=True), inv], axis=1)  # (k, 3, 2)

    def displaced(du, dv):
        weights = b + dbdu[:, :, 0] * du + dbdu[:, :, 1] * dv
        Q, n = nearest(np.einsum("kc,kcd->kd", weights, soup.positions[t]))
        d = np.asarray(displacement(Q, n, u + du, v + dv), dtype=np.float64)
        return Q + (d[:, None] * n if d.ndim == 1 else d)

    xu = (displaced(step, 0) - displaced(-step, 0)) / (2 * step)
    xv = (displaced(0, step) - displaced(0, -step)) / (2 * step)
    normals = np.zeros((height, width, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        normals[covered] = normal_from_partials(xu, xv) * setup.winding[t][:, None]
    return covered, normals


ELLIPSOID_AXES = (1.0, 0.8, 0.55)


def ellipsoid_mesh(n_lon, n_lat, axes=ELLIPSOID_AXES):
    """The latitude/longitude sphere mesh stretched to an ellipsoid: vertices on it, exact
    vertex normals (the gradient of its equation), tangents as the sphere's."""
    uv = grid_params(n_lon, n_lat)
    s = sphere_point(uv[:, 0], uv[:, 1])
    a = np.asarray(axes, dtype=np.float64)
    normal = s / a
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    tan = np.column_stack([sphere_tangent(uv[:, 0]), np.ones(len(uv))])
    return TriangleSoup.from_indexed(s * a, grid_triangles(n_lon, n_lat), uv, normal, tan)


def ellipsoid_nearest(points, axes=ELLIPSOID_AXES, iterations=30):
    """Nearest points of the ellipsoid and their normals, for points near it: q_i = p_i a_i^2 /
    (a_i^2 + l) with l the root of sum (p_i a_i / (a_i^2 + l))^2 = 1 (Newton from l = 0)."""
    a2 = np.asarray(axes, dtype=np.float64) ** 2
    lam = np.zeros(points.shape[:-1])
    for _ in range(iterations):
        d = a2 + lam[..., None]
        f = (points ** 2 * a2 / d ** 2).sum(-1) - 1
        lam = lam - f / (-2 * points ** 2 * a2 / d ** 3).sum(-1)
    q = points * a2 / (a2 + lam[..., None])
    n = q / a2
    return q, n / np.linalg.norm(n, axis=-1, keepdims=True)


# displacements of the nearest-point comparisons: a height of both the position and the normal,
# and an object-space offset that depends on the normal (and the position), like the paper's
COMPARISON_CASES = {
    "height": "0.02*sin(7*Px + 1)*sin(8*Py + 2)*sin(9*Pz + 3) + 0.01*sin(6*Nz + 1)",
    "offset(N)": "0.02*(sin(3*Ny + 1) + sin(2*Px)), 0.02*sin(4*Nz), 0.02*(sin(5*Nx) + sin(3*Pz))",
}
# surface -> (mesh builder, nearest-point map); latitude-longitude meshes have collapsed pole rows
COMPARISON_SURFACES = {"sphere": (sphere_mesh, sphere_nearest), "torus": (torus_mesh, torus_nearest),
                       "ellipsoid": (ellipsoid_mesh, ellipsoid_nearest)}
POLED = {"sphere", "ellipsoid"}


def method_errors(surface, segments, case, size, every=1, methods=("SMOOTH", "PAPER")):
    """Errors of each method's object-space displaced normal map against the nearest-point
    reference, in degrees.

    Parameters
    ----------
    surface : a key of COMPARISON_SURFACES; segments : (n1, n2) of its mesh builder
    case : a key of COMPARISON_CASES; size : map size; every : see :func:`nearest_point_reference`

    Returns
    -------
    triangles : int
    errors : dict of method -> (k,) float64, over the texels where the reference is defined
        (on the UV sphere, away from the pole rows, whose triangles have a corner twice)
    """
    from displaced_normals.core.expression import compile_expression
    from displaced_normals.core.pipeline import BakeSettings, bake
    mesh, nearest = COMPARISON_SURFACES[surface]
    soup = mesh(*segments)
    expression = compile_expression(COMPARISON_CASES[case])
    covered, ref = nearest_point_reference(soup, nearest, expression.evaluate, size, size, every=every)
    mask = covered & np.isfinite(ref).all(axis=-1)
    if surface in POLED:
        v = (np.arange(size) + 0.5) / size
        mask &= ((v > 1 / segments[1]) & (v < 1 - 1 / segments[1]))[:, None]
    out = {}
    for method in methods:
        r = bake(soup, expression, BakeSettings(width=size, height=size, space="OBJECT", margin=0, method=method))
        out[method] = angle_deg(decode_colours(r.maps["displaced_normal"]), ref)[mask]
    return len(soup), out


def displaced_mean_curvature(surface, expression, u, v, step=1e-4):
    """The mean curvature of X(u, v) = T(u, v) + D(T, n, u, v) (``surface``: "torus" or
    "sphere", their analytic points T and normals n at the UVs of their meshes here; D the
    expression's offset, or its height along n), by central differences of X in (u, v) over
    ``step``: positive where X bulges toward its normal (the outside of T's)."""
    def X(du, dv):
        uu, vv = u + du, v + dv
        if surface == "torus":
            T, n = torus_point(uu, vv), torus_normal(uu, vv)
        else:
            T = sphere_point(uu, vv)
            n = T
        value = expression.evaluate(T, n, uu, vv)
        return T + (value[:, None] * n if value.ndim == 1 else value), n
    h = step
    x0, n0 = X(0, 0)
    xu, xv = (X(h, 0)[0] - X(-h, 0)[0]) / (2 * h), (X(0, h)[0] - X(0, -h)[0]) / (2 * h)
    xuu = (X(h, 0)[0] - 2 * x0 + X(-h, 0)[0]) / h ** 2
    xvv = (X(0, h)[0] - 2 * x0 + X(0, -h)[0]) / h ** 2
    xuv = (X(h, h)[0] - X(h, -h)[0] - X(-h, h)[0] + X(-h, -h)[0]) / (4 * h * h)
    N = np.cross(xu, xv)
    N *= np.sign(np.einsum("kc,kc->k", N, n0))[:, None] / np.linalg.norm(N, axis=1, keepdims=True)
    E, F, G = (np.einsum("kc,kc->k", a, b) for a, b in ((xu, xu), (xu, xv), (xv, xv)))
    L, M, Q = (np.einsum("kc,kc->k", a, N) for a in (xuu, xuv, xvv))
    return -(G * L - 2 * F * M + E * Q) / (2 * (E * G - F * F))
