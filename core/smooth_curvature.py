"""The curvature map of the smooth method for a source with exact second derivatives (the
expression language): the mean curvature of the displaced surface at each point, from its
second derivatives, without differencing any map.

The smooth method's displaced surface is ``X = S + D(S, n, uv)`` (``core/smooth.py``): the
smooth base ``S`` of the texel's triangle, its base normal ``n`` with the rates ``n_x = W S_x``
of the vertex shape operators, the texel's UV (linear in the texel: ``uv_x = (1 / width, 0)``).
Along the texel's axes x and y (linear in its triangle's barycentric coordinates) this module
evaluates, with the second-order forward-mode numbers of ``core/expression/jet.py``:

- ``S``, ``S_i`` and ``S_ij`` from the base's own formulas (``core.smooth.evaluate``): the
  cubic patch's exact second derivatives;
- ``n_ij``, the rates of the base normal's model rates ``W(b) S_j`` (``core.curvature.
  normal_rates``: the shape operators interpolated over the triangle, turned with the normal)
  along x and y, symmetrized (the model's rates are not exactly those of one field); on
  triangles without shape operators, the interpolated normal's second derivatives;
- ``D``, ``D_i`` and ``D_ij`` from the expression at ``(S, n, uv)`` by the chain rule through
  those (``Expression.second_derivatives``; a height ``h`` displaces along ``n``: ``D = h n``).

With ``X_i`` and ``X_ij`` and the unit normal ``N`` of ``X_x x X_y`` (on the base normal's side,
as the normal map's), the first and second fundamental forms are ``G_ij = X_i . X_j`` and
``B_ij = -X_ij . N``, and the mean curvature is

    H = (G_yy B_xx - 2 G_xy B_xy + G_xx B_yy) / (2 det G)

positive where the surface bulges toward its normal (the outside of a sphere of radius r holds
1 / r). It is exact for the model the normal map bakes; points whose second derivatives are not
finite (``sqrt`` at 0), whose metric is degenerate, or whose triangle has no area in 3D (a UV
sphere's pole row) get 0.

Arrays are SoA as in ``core/smooth.py``.
"""

import numpy as np

from . import curvature as _curvature
from . import smooth as _smooth
from .expression.jet import Jet, parts

# False: every source's curvature differenced (core.curvature_map), so that two sources' maps
# compare like with like (tests of a node group or a material against the same expression)
EXACT = True
# points evaluated at a time (the Jets' temporaries of a chunk stay in the processor's cache;
# the compiled base's fewer and larger arrays pay for larger chunks)
CHUNK = 2048
COMPILED_CHUNK = 16384
# the compiled base's rates are differenced over this fraction of a texel (see _compiled_base)
STEP = 1e-6
# a metric whose determinant is below this fraction of its squared trace is degenerate: 0
DEGENERATE = 1e-6


def has_second_derivatives(displacement):
    """Whether the source gives exact second derivatives (``second_derivatives``) and they are
    used (EXACT)."""
    return EXACT and callable(getattr(displacement, "second_derivatives", None))


def mean_curvature(surface, tri, bary, uv, size, displacement, scale):
    """The mean curvature of the displaced surface at ``k`` points of the smooth base.

    Parameters
    ----------
    surface : core.smooth.SmoothSurface
    tri : (k,) intp, the points' triangles
    bary : (k, 3) float64, their barycentric weights
    uv : (k, 2) float64, their UVs
    size : (width, height) of the map in texels (the texel's UV steps)
    displacement : a source with ``second_derivatives`` (the expression language)
    scale : float, the displacement's scale

    Returns
    -------
    curvature : (k,) float64, 1 / object units (0 where not defined)
    nonfinite : (k,) bool, the points whose second derivatives are not finite
    """
    k = tri.size
    out, bad = np.zeros(k), np.zeros(k, dtype=bool)
    steps = np.array([[1.0 / size[0], 0.0], [0.0, 1.0 / size[1]]])
    compiled = surface.kernels.bake is not None
    chunk = COMPILED_CHUNK if compiled else CHUNK
    with np.errstate(all="ignore"):
        for lo in range(0, k, chunk):
            part = slice(lo, min(lo + chunk, k))
            t, b = np.ascontiguousarray(tri[part], dtype=np.intp), np.ascontiguousarray(bary[part], dtype=np.float64)
            base = _compiled_base(surface, t, b) if compiled else _base(surface, t, b)
            out[part], bad[part] = _curvature_of(base, uv[part], steps, displacement, scale,
                                                 surface.kernels.bake)
    return out, bad


def _base(surface, tri, bary):
    """The base at the points and its first and second derivatives along x and y, by forward
    mode through core.smooth.evaluate and core.curvature.normal_rates: (position, normal (3, k),
    tangents S_x, S_y (2, 3, k), their rates S_xx, S_xy, S_yy (3, 3, k), the normal's model
    rates n_x, n_y (2, 3, k) and their rates n_xx, n_xy, n_yy (3, 3, k), ``curved`` (k,) bool:
    the triangles with area)."""
    coeffs = surface.gather(tri)
    jac = coeffs["jacobian"]  # (3, 2, k): d b_i / dx, d b_i / dy
    # the base and its normal's model need first rates only (of the tangents: S_ij)
    b = [Jet(np.ascontiguousarray(bary[:, i]), np.ascontiguousarray(jac[i].T), order=1) for i in range(3)]
    frame = _smooth.evaluate(coeffs, b)
    # the texel's tangents S_x, S_y (as core.smooth._frames), with their rates along x and y
    tangents = [jac[1, axis] * frame.tangents[0] + jac[2, axis] * frame.tangents[1] for axis in (0, 1)]
    tangents = [Jet(t.value, t.first, order=1) for t in tangents]
    plain = [t.value for t in tangents]
    normal = np.asarray(frame.normal.value)
    curved = coeffs["curved"] & coeffs["smooth"]  # (as core.smooth._frames)
    interpolated = np.stack([jac[1, a] * frame.interpolated_rates[0] + jac[2, a] * frame.interpolated_rates[1]
                             for a in (0, 1)])
    # the base normal's rates n_x, n_y by the model the normal map uses (the shape operators,
    # or the interpolated normal's rates on triangles without them), then their own rates along
    # x and y: the model's formula differentiated as the point moves (its weights, its tangents,
    # and the base normal it turns with)
    turned = _smooth._pick(curved, lambda: np.stack(_curvature.normal_rates(coeffs, b, frame.normal, tangents)),
                           interpolated)
    turns = np.asarray(turned.value)
    return (np.asarray(frame.position.value), normal, np.stack(plain), np.moveaxis(_symmetric(tangents), -1, 0),
            turns, np.moveaxis(_symmetric([turned[0], turned[1]]), -1, 0), coeffs["curved"])


def _compiled_base(surface, tri, bary):
    """:func:`_base` by the compiled frames (core.compiled.surface.smooth_frames, exact first
    derivatives): their rates by forward differences over STEP of a texel. The frames are
    polynomial and rational in the weights over a triangle: the differences err by about STEP
    / 2 of the next derivative (a rate's change over a texel, against its own: below 1e-6), and
    by rounding of about 1e-16 / STEP of the frames' size (1e-7 of a rate on a 1024 map where
    the base turns by a thousandth of its tangent per texel, 1e-6 at 8192)."""
    k = tri.size
    jac = np.take(surface.jacobian, tri, axis=-1)  # (3, 2, k)

    def frames(weights):
        position, normal = np.empty((3, k)), np.empty((3, k))
        both, turns = np.empty((2, 3, k)), np.empty((2, 3, k))
        surface.kernels.bake.smooth_frames(surface.by_triangle, surface.smooth, surface.curved, tri,
                                           np.ascontiguousarray(weights), position, normal, both, turns)
        return position, normal, both, turns
    position, normal, tangents, turns = frames(bary)
    rates = []
    for axis in (0, 1):
        moved = frames(bary + STEP * jac[:, axis].T)
        rates.append([(moved[2] - tangents) / STEP, (moved[3] - turns) / STEP])
    # (S_x)_x, ((S_x)_y + (S_y)_x) / 2, (S_y)_y, likewise for the normal's rates
    second = [np.stack([rates[0][i][0], 0.5 * (rates[1][i][0] + rates[0][i][1]), rates[1][i][1]]) for i in (0, 1)]
    return position, normal, tangents, second[0], turns, second[1], np.take(surface.curved, tri)


def _curvature_of(base, uv, steps, displacement, scale, compiled=None):
    """The mean curvature of the displaced surface over the base (:func:`_base`): (curvature,
    nonfinite); with ``compiled`` (the bake kernels), the displaced surface's algebra by
    core.compiled.surface.displaced_curvature, its twin."""
    dot, cross = _smooth._dot, _smooth._cross
    position, normal, plain, second, turns, turned, curved = base
    k = normal.shape[1]
    # the base's curvature along the normal by the model of the normal's rates: the normal part
    # of S_ij is -S_i . n_j (symmetrized), its tangential part the cubic's own
    along = [-dot(plain[0], turns[0]), -0.5 * (dot(plain[0], turns[1]) + dot(plain[1], turns[0])),
             -dot(plain[1], turns[1])]
    second = np.array(second)
    for i in range(3):
        second[i] += normal * (along[i] - dot(second[i], normal))
    P = Jet(position, np.moveaxis(plain, 0, -1), np.moveaxis(second, 0, -1))
    N = Jet(normal, np.moveaxis(turns, 0, -1), np.moveaxis(turned, 0, -1))
    UV = Jet(np.ascontiguousarray(uv.T), np.broadcast_to(steps.T[:, None, :], (2, k, 2)))
    # the displaced surface X = S + D and its unit normal on the base normal's side
    components = displacement.second_derivatives(P, N, UV)
    if compiled is not None:
        c = len(components)
        values, first, rates = np.empty((c, k)), np.empty((2, c, k)), np.empty((3, c, k))
        for i, x in enumerate(components):
            value, d, dd = parts(x, (k,))
            values[i], first[:, i], rates[:, i] = value, d.T, dd.T
        out, bad = np.empty(k), np.empty(k, dtype=bool)
        compiled.displaced_curvature(normal, np.ascontiguousarray(plain), second, np.ascontiguousarray(turns),
                                     np.ascontiguousarray(turned), np.ascontiguousarray(curved), values, first, rates,
                                     float(scale), out, bad)
        return out, bad
    D = components[0] * N if len(components) == 1 else np.stack(components)
    X = P + D * float(scale)
    first = np.broadcast_to(X.first, (3, k, 2))
    second = np.broadcast_to(X.second, (3, k, 3))
    xs, ys = first[..., 0], first[..., 1]
    g = cross(xs, ys)
    side = np.sign(dot(cross(*plain), normal))
    length = np.sqrt(dot(g, g))
    unit = g * (side / np.where(length > 0, length, 1.0))
    gxx, gxy, gyy = dot(xs, xs), dot(xs, ys), dot(ys, ys)
    bxx, bxy, byy = (-dot(second[..., i], unit) for i in range(3))
    det = gxx * gyy - gxy * gxy
    curvature = (gyy * bxx - 2 * gxy * bxy + gxx * byy) / (2 * det)
    finite = np.isfinite(curvature)
    # a triangle of no area in 3D (a UV sphere's pole row) has no orientation to speak of: 0
    good = finite & curved & (det > DEGENERATE * (gxx + gyy) ** 2) & (length > 0) & (side != 0)
    return np.where(good, curvature, 0.0), ~finite


def _symmetric(rates):
    """(..., 3) second derivatives xx, xy, yy from the Jets of the first ones along x and y
    (their first rates), the mixed one symmetrized."""
    x, y = (np.broadcast_to(r.first, np.shape(r.value) + (2,)) for r in rates)
    return np.stack([x[..., 0], 0.5 * (x[..., 1] + y[..., 0]), y[..., 1]], axis=-1)
