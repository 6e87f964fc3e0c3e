"""The smooth method's numba kernels (``core/smooth.py`` and ``core/curvature.py`` are their
numpy twins): the base at the texels with its rates, the per-triangle set-up of the base (the
height's polynomials, the fold check) and of the vertex shape operators. Imported with
core.compiled.kernels, which re-exports them.

Each repeats its twin's operations in float64 in the same order, so both paths agree to the
rounding of a few operations.
"""

import numba
import numpy as np

from ..curvature import DEGENERATE as _FACE_DEGENERATE
from ..smooth import DEGENERATE, FOLD_COS
from ..smooth_curvature import DEGENERATE as _METRIC_DEGENERATE

_JIT = {"nogil": True, "cache": True, "boundscheck": False, "error_model": "numpy"}
# the columns of the per-triangle table (core.smooth.SmoothSurface.by_triangle, (t, ROWS)): a
# texel reads its triangle's coefficients from one run of memory
COLUMNS = {"P0": 0, "dP1": 3, "dP2": 6, "n0": 9, "dn1": 12, "dn2": 15, "cubic": 18, "quadratic": 28, "face": 34,
           "shape": 37, "u": 46, "w": 49, "f": 52, "jacobian": 55}
ROWS = 61
_P0, _DP1, _DP2, _N0, _DN1, _DN2 = 0, 3, 6, 9, 12, 15
_CUBIC, _QUAD, _FACE, _SHAPE, _U, _W, _F, _JAC = 18, 28, 34, 37, 46, 49, 52, 55
_EPS = np.finfo(np.float64).eps
_TINY = np.finfo(np.float64).tiny
# the fold check's barycentric samples (core.smooth._SAMPLES)
_SAMPLE_B1 = np.array([0.5, 0.5, 0.0, 1.0 / 3.0])
_SAMPLE_B2 = np.array([0.0, 0.5, 0.5, 1.0 / 3.0])


@numba.njit(inline="always")
def _dot(ax, ay, az, bx, by, bz):
    return ax * bx + ay * by + az * bz


@numba.njit(inline="always")
def _height(table, t, b1, b2, L, La0, La1):
    """core.smooth._height: the height t(b) and its derivatives along e1, e2 at (b1, b2)."""
    x, y = b1, b2
    xx, xy, yy = x * x, x * y, y * y
    c0, c1, c2, c3, c4 = (table[t, _CUBIC], table[t, _CUBIC + 1], table[t, _CUBIC + 2], table[t, _CUBIC + 3],
                          table[t, _CUBIC + 4])
    c5, c6, c7, c8, c9 = (table[t, _CUBIC + 5], table[t, _CUBIC + 6], table[t, _CUBIC + 7], table[t, _CUBIC + 8],
                          table[t, _CUBIC + 9])
    cub = (c0 + c1 * x + c2 * y + c3 * xx + c4 * xy + c5 * yy
           + (c6 * x + c7 * y) * xx + (c8 * x + c9 * y) * yy)
    cx = c1 + 2 * c3 * x + c4 * y + 3 * c6 * xx + 2 * c7 * xy + c8 * yy
    cy = c2 + c4 * x + 2 * c5 * y + c7 * xx + 2 * c8 * xy + 3 * c9 * yy
    d0, d1, d2 = table[t, _QUAD], table[t, _QUAD + 1], table[t, _QUAD + 2]
    d3, d4, d5 = table[t, _QUAD + 3], table[t, _QUAD + 4], table[t, _QUAD + 5]
    q = d0 + d1 * x + d2 * y + d3 * xx + d4 * xy + d5 * yy
    qx = d1 + 2 * d3 * x + d4 * y
    qy = d2 + d4 * x + 2 * d5 * y
    g = (1 - L) / (1 + L)
    g1 = -2 / ((1 + L) * (1 + L))
    height = cub + q * g
    ta0 = cx + qx * g + q * g1 * La0
    ta1 = cy + qy * g + q * g1 * La1
    return height, ta0, ta1


@numba.njit(inline="always")
def _base(table, t, smooth, b1, b2):
    """core.smooth.evaluate at one point (b1, b2) of triangle ``t`` (its row of ``table``, in
    COLUMNS; indexed in place, not as a row view: a view's reference count is an atomic
    operation the threads would contend for): the position S, the base normal, the unit
    interpolated normal, the tangents S_1, S_2 and the interpolated normal's rates n_1, n_2
    (tuples of 3 floats each)."""
    dn1 = (table[t, _DN1], table[t, _DN1 + 1], table[t, _DN1 + 2])
    dn2 = (table[t, _DN2], table[t, _DN2 + 1], table[t, _DN2 + 2])
    dP1 = (table[t, _DP1], table[t, _DP1 + 1], table[t, _DP1 + 2])
    dP2 = (table[t, _DP2], table[t, _DP2 + 1], table[t, _DP2 + 2])
    Nx = table[t, _N0] + b1 * dn1[0] + b2 * dn2[0]
    Ny = table[t, _N0 + 1] + b1 * dn1[1] + b2 * dn2[1]
    Nz = table[t, _N0 + 2] + b1 * dn1[2] + b2 * dn2[2]
    L = np.sqrt(Nx * Nx + Ny * Ny + Nz * Nz)
    if L <= _EPS:
        nx, ny, nz = table[t, _FACE], table[t, _FACE + 1], table[t, _FACE + 2]
        L = 1.0
    else:
        nx, ny, nz = Nx / L, Ny / L, Nz / L
    La0 = _dot(nx, ny, nz, dn1[0], dn1[1], dn1[2])
    La1 = _dot(nx, ny, nz, dn2[0], dn2[1], dn2[2])
    na0 = ((dn1[0] - nx * La0) / L, (dn1[1] - ny * La0) / L, (dn1[2] - nz * La0) / L)
    na1 = ((dn2[0] - nx * La1) / L, (dn2[1] - ny * La1) / L, (dn2[2] - nz * La1) / L)
    height, ta0, ta1 = _height(table, t, b1, b2, L, La0, La1)
    if not smooth:
        height = 0.0
    px = table[t, _P0] + b1 * dP1[0] + b2 * dP2[0] + height * nx
    py = table[t, _P0 + 1] + b1 * dP1[1] + b2 * dP2[1] + height * ny
    pz = table[t, _P0 + 2] + b1 * dP1[2] + b2 * dP2[2] + height * nz
    if smooth:
        T0 = (dP1[0] + ta0 * nx + height * na0[0], dP1[1] + ta0 * ny + height * na0[1],
              dP1[2] + ta0 * nz + height * na0[2])
        T1 = (dP2[0] + ta1 * nx + height * na1[0], dP2[1] + ta1 * ny + height * na1[1],
              dP2[2] + ta1 * nz + height * na1[2])
    else:
        s0 = _dot(nx, ny, nz, dP1[0], dP1[1], dP1[2])
        s1 = _dot(nx, ny, nz, dP2[0], dP2[1], dP2[2])
        T0 = (dP1[0] - nx * s0, dP1[1] - ny * s0, dP1[2] - nz * s0)
        T1 = (dP2[0] - nx * s1, dP2[1] - ny * s1, dP2[2] - nz * s1)
    gx = T0[1] * T1[2] - T0[2] * T1[1]
    gy = T0[2] * T1[0] - T0[0] * T1[2]
    gz = T0[0] * T1[1] - T0[1] * T1[0]
    length = np.sqrt(gx * gx + gy * gy + gz * gz)
    scale = (_dot(dP1[0], dP1[1], dP1[2], dP1[0], dP1[1], dP1[2])
             + _dot(dP2[0], dP2[1], dP2[2], dP2[0], dP2[1], dP2[2]))
    side = gx * nx + gy * ny + gz * nz
    if smooth and length > DEGENERATE * scale and side != 0:
        s = (1.0 if side > 0 else -1.0) / length
        normal = (gx * s, gy * s, gz * s)
    else:
        normal = (nx, ny, nz)
    return (px, py, pz), normal, (nx, ny, nz), T0, T1, na0, na1


@numba.njit(inline="always")
def _shape_turn(table, t, b0, b1, b2, nx, ny, nz, sx, sy, sz):
    """core.curvature.normal_rates for one step (sx, sy, sz) at one point of triangle ``t``."""
    w11 = b0 * table[t, _SHAPE] + b1 * table[t, _SHAPE + 3] + b2 * table[t, _SHAPE + 6]
    w12 = b0 * table[t, _SHAPE + 1] + b1 * table[t, _SHAPE + 4] + b2 * table[t, _SHAPE + 7]
    w22 = b0 * table[t, _SHAPE + 2] + b1 * table[t, _SHAPE + 5] + b2 * table[t, _SHAPE + 8]
    fx, fy, fz = table[t, _F], table[t, _F + 1], table[t, _F + 2]
    inv = 1 / (1 + _dot(nx, ny, nz, fx, fy, fz))
    bx, by, bz = nx + fx, ny + fy, nz + fz
    k = _dot(fx, fy, fz, sx, sy, sz) * inv
    xx, xy, xz = sx - k * bx, sy - k * by, sz - k * bz
    ux, uy, uz = table[t, _U], table[t, _U + 1], table[t, _U + 2]
    wx, wy, wz = table[t, _W], table[t, _W + 1], table[t, _W + 2]
    xu, xw = _dot(xx, xy, xz, ux, uy, uz), _dot(xx, xy, xz, wx, wy, wz)
    a, c = w11 * xu + w12 * xw, w12 * xu + w22 * xw
    yx, yy, yz = a * ux + c * wx, a * uy + c * wy, a * uz + c * wz
    k = _dot(nx, ny, nz, yx, yy, yz) * inv
    return yx - k * bx, yy - k * by, yz - k * bz


@numba.njit(**_JIT)
def smooth_frames(table, smooth, curved, tri, bary, position, normal, rates, normal_rates):
    """core.smooth._frames: the base at texels ``tri`` (k,) with weights ``bary`` (k, 3) into
    ``position``, ``normal`` (3, k) and their rates in x and y, ``rates`` and ``normal_rates``
    (2, 3, k); ``table`` (t, ROWS) the per-triangle coefficients (COLUMNS)."""
    for i in range(tri.size):
        t = tri[i]
        b0, b1, b2 = bary[i, 0], bary[i, 1], bary[i, 2]
        sm = smooth[t]
        p, nb, n, T0, T1, na0, na1 = _base(table, t, sm, b1, b2)
        for c in range(3):
            position[c, i] = p[c]
            normal[c, i] = nb[c]
        for axis in range(2):
            j1, j2 = table[t, _JAC + 2 + axis], table[t, _JAC + 4 + axis]
            sx, sy, sz = j1 * T0[0] + j2 * T1[0], j1 * T0[1] + j2 * T1[1], j1 * T0[2] + j2 * T1[2]
            rates[axis, 0, i], rates[axis, 1, i], rates[axis, 2, i] = sx, sy, sz
            if curved[t] and sm:
                rx, ry, rz = _shape_turn(table, t, b0, b1, b2, nb[0], nb[1], nb[2], sx, sy, sz)
            else:
                rx, ry, rz = (j1 * na0[0] + j2 * na1[0], j1 * na0[1] + j2 * na1[1], j1 * na0[2] + j2 * na1[2])
            normal_rates[axis, 0, i], normal_rates[axis, 1, i], normal_rates[axis, 2, i] = rx, ry, rz


@numba.njit(**_JIT)
def triangle_table(P, n, winding, coef, oriented, one, table):
    """core.smooth.SmoothSurface's (t, ROWS) table (COLUMNS), a triangle's row at a time, but for
    the columns other kernels write there (the height's polynomials, the corner operators and
    frames): the corners' positions and normals and their edges, the face normal on the side
    the UVs wind (core.smooth._face_normals) and the texel-to-barycentric Jacobian from the
    rasterizer's edge coefficients (core.smooth._texel_jacobian)."""
    for t in range(P.shape[0]):
        for d in range(3):
            table[t, _P0 + d] = P[t, 0, d]
            table[t, _DP1 + d] = P[t, 1, d] - P[t, 0, d]
            table[t, _DP2 + d] = P[t, 2, d] - P[t, 0, d]
            table[t, _N0 + d] = n[t, 0, d]
            table[t, _DN1 + d] = n[t, 1, d] - n[t, 0, d]
            table[t, _DN2 + d] = n[t, 2, d] - n[t, 0, d]
        e1 = (table[t, _DP1], table[t, _DP1 + 1], table[t, _DP1 + 2])
        e2 = (table[t, _DP2], table[t, _DP2 + 1], table[t, _DP2 + 2])
        fx = (e1[1] * e2[2] - e1[2] * e2[1]) * winding[t]
        fy = (e1[2] * e2[0] - e1[0] * e2[2]) * winding[t]
        fz = (e1[0] * e2[1] - e1[1] * e2[0]) * winding[t]
        length = max(np.sqrt(fx * fx + fy * fy + fz * fz), _TINY)
        table[t, _FACE], table[t, _FACE + 1], table[t, _FACE + 2] = fx / length, fy / length, fz / length
        area = np.float64(oriented[t])
        inv = one / area if area != 0 else 0.0
        for axis in range(2):
            j0, j1 = coef[0, t, axis] * inv, coef[1, t, axis] * inv
            table[t, _JAC + axis], table[t, _JAC + 2 + axis], table[t, _JAC + 4 + axis] = j0, j1, -j0 - j1


@numba.njit(**_JIT)
def followable(table, ok):
    """core.smooth.SmoothSurface._followable: ``ok`` (t,) False where the base normal turns more
    than FOLD_COS from the interpolated normal at a sample point (triangles taken as smooth)."""
    for t in range(ok.size):
        for s in range(_SAMPLE_B1.size):
            _, nb, n, _, _, _, _ = _base(table, t, True, _SAMPLE_B1[s], _SAMPLE_B2[s])
            if not nb[0] * n[0] + nb[1] * n[1] + nb[2] * n[2] > FOLD_COS:
                ok[t] = False


@numba.njit(**_JIT)
def height_coefficients(P, n, inverse3, inverse2, nodes3, nodes2, cubic, quad):
    """core.smooth._height_coefficients: the cubic (10, t) and quadratic (6, t) coefficients of
    the height, from the values at the nodes times the inverse Vandermonde matrices."""
    pairs = ((0, 1), (1, 0), (1, 2), (2, 1), (2, 0), (0, 2))
    A = np.empty((3, 3))
    values3 = np.empty(nodes3.shape[0])
    values2 = np.empty(nodes2.shape[0])
    for t in range(P.shape[0]):
        for i, j in pairs:
            A[i, j] = -((P[t, j, 0] - P[t, i, 0]) * n[t, i, 0] + (P[t, j, 1] - P[t, i, 1]) * n[t, i, 1]
                        + (P[t, j, 2] - P[t, i, 2]) * n[t, i, 2])
        k01, k12, k20 = 0.5 * (A[0, 1] + A[1, 0]), 0.5 * (A[1, 2] + A[2, 1]), 0.5 * (A[2, 0] + A[0, 2])
        c = k01 + k12 + k20
        for m in range(nodes3.shape[0]):
            b = (1 - nodes3[m, 0] - nodes3[m, 1], nodes3[m, 0], nodes3[m, 1])
            v = 0.0
            for i, j in pairs:
                v += A[i, j] * b[i] * b[i] * b[j]
            values3[m] = v + c * b[0] * b[1] * b[2]
        for m in range(nodes2.shape[0]):
            b = (1 - nodes2[m, 0] - nodes2[m, 1], nodes2[m, 0], nodes2[m, 1])
            values2[m] = k01 * b[0] * b[1] + k12 * b[1] * b[2] + k20 * b[2] * b[0]
        for r in range(cubic.shape[0]):
            v = 0.0
            for m in range(nodes3.shape[0]):
                v += inverse3[r, m] * values3[m]
            cubic[r, t] = v
        for r in range(quad.shape[0]):
            v = 0.0
            for m in range(nodes2.shape[0]):
                v += inverse2[r, m] * values2[m]
            quad[r, t] = v


@numba.njit(**_JIT)
def face_operators(P, n, u, w, f, ok, ops, area):
    """core.curvature.frames and face_operators per triangle: the frame ``u``, ``w``, ``f``
    (t, 3), ``ok`` (t,), the face's symmetric operator ``ops`` (t, 3) and half the area of its
    cross product times ``ok``, ``area`` (t,)."""
    for t in range(P.shape[0]):
        e1 = (P[t, 1, 0] - P[t, 0, 0], P[t, 1, 1] - P[t, 0, 1], P[t, 1, 2] - P[t, 0, 2])
        e2 = (P[t, 2, 0] - P[t, 0, 0], P[t, 2, 1] - P[t, 0, 1], P[t, 2, 2] - P[t, 0, 2])
        fx = e1[1] * e2[2] - e1[2] * e2[1]
        fy = e1[2] * e2[0] - e1[0] * e2[2]
        fz = e1[0] * e2[1] - e1[1] * e2[0]
        area2 = fx * fx + fy * fy + fz * fz
        l1 = e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]
        scale = l1 + (e2[0] * e2[0] + e2[1] * e2[1] + e2[2] * e2[2])
        good = area2 > _FACE_DEGENERATE * scale * scale
        ok[t] = good
        if not good:
            for c in range(3):
                u[t, c] = w[t, c] = f[t, c] = ops[t, c] = 0.0
            area[t] = 0.0
            continue
        r = np.sqrt(area2)
        fx, fy, fz = fx / r, fy / r, fz / r
        sx = n[t, 0, 0] + n[t, 1, 0] + n[t, 2, 0]
        sy = n[t, 0, 1] + n[t, 1, 1] + n[t, 2, 1]
        sz = n[t, 0, 2] + n[t, 1, 2] + n[t, 2, 2]
        if fx * sx + fy * sy + fz * sz < 0:
            fx, fy, fz = -fx, -fy, -fz
        r1 = np.sqrt(l1)
        ux, uy, uz = e1[0] / r1, e1[1] / r1, e1[2] / r1
        wx, wy, wz = fy * uz - fz * uy, fz * ux - fx * uz, fx * uy - fy * ux
        u[t, 0], u[t, 1], u[t, 2] = ux, uy, uz
        w[t, 0], w[t, 1], w[t, 2] = wx, wy, wz
        f[t, 0], f[t, 1], f[t, 2] = fx, fy, fz
        # E = [e1 e2] and D = [n1 - n0, n2 - n0] in (u, w); M = D E^-1
        E00, E10 = _dot(e1[0], e1[1], e1[2], ux, uy, uz), _dot(e1[0], e1[1], e1[2], wx, wy, wz)
        E01, E11 = _dot(e2[0], e2[1], e2[2], ux, uy, uz), _dot(e2[0], e2[1], e2[2], wx, wy, wz)
        d1 = (n[t, 1, 0] - n[t, 0, 0], n[t, 1, 1] - n[t, 0, 1], n[t, 1, 2] - n[t, 0, 2])
        d2 = (n[t, 2, 0] - n[t, 0, 0], n[t, 2, 1] - n[t, 0, 1], n[t, 2, 2] - n[t, 0, 2])
        D00, D10 = _dot(d1[0], d1[1], d1[2], ux, uy, uz), _dot(d1[0], d1[1], d1[2], wx, wy, wz)
        D01, D11 = _dot(d2[0], d2[1], d2[2], ux, uy, uz), _dot(d2[0], d2[1], d2[2], wx, wy, wz)
        det = E00 * E11 - E01 * E10
        i00, i01, i10, i11 = E11 / det, -E01 / det, -E10 / det, E00 / det
        M00 = D00 * i00 + D01 * i10
        M01 = D00 * i01 + D01 * i11
        M10 = D10 * i00 + D11 * i10
        M11 = D10 * i01 + D11 * i11
        ops[t, 0], ops[t, 1], ops[t, 2] = M00, 0.5 * (M01 + M10), M11
        area[t] = 0.5 * r


@numba.njit(inline="always")
def _turn(x, a, b):
    """core.curvature.turn of one vector (tuples of 3)."""
    c = 1 + a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    k = (b[0] * x[0] + b[1] * x[1] + b[2] * x[2]) / (c if c > 1e-12 else 1e-12)
    return x[0] - k * (a[0] + b[0]), x[1] - k * (a[1] + b[1]), x[2] - k * (a[2] + b[2])


@numba.njit(inline="always")
def _basis(n):
    """core.curvature.tangent_basis of one unit vector."""
    if abs(n[0]) < 0.6:
        h = (1.0, 0.0, 0.0)
    else:
        h = (0.0, 1.0, 0.0)
    px = n[1] * h[2] - n[2] * h[1]
    py = n[2] * h[0] - n[0] * h[2]
    pz = n[0] * h[1] - n[1] * h[0]
    r = np.sqrt(px * px + py * py + pz * pz)
    px, py, pz = px / r, py / r, pz / r
    return (px, py, pz), (n[1] * pz - n[2] * py, n[2] * px - n[0] * pz, n[0] * py - n[1] * px)


@numba.njit(inline="always")
def _in_basis(w11, w12, w22, a, b, p, q):
    """core.curvature.in_basis of one operator."""
    pa, pb = _dot(p[0], p[1], p[2], a[0], a[1], a[2]), _dot(p[0], p[1], p[2], b[0], b[1], b[2])
    qa, qb = _dot(q[0], q[1], q[2], a[0], a[1], a[2]), _dot(q[0], q[1], q[2], b[0], b[1], b[2])
    return (w11 * pa * pa + 2 * w12 * pa * pb + w22 * pb * pb,
            w11 * pa * qa + w12 * (pa * qb + pb * qa) + w22 * pb * qb,
            w11 * qa * qa + 2 * w12 * qa * qb + w22 * qb * qb)


@numba.njit(inline="always")
def _corner_bases(vertex_normal, u, w, f, t, v):
    """A corner's two bases (core.curvature.corner_operators): its vertex's tangent basis (p, q)
    and its triangle's frame (u, w) turned into the vertex's tangent plane (a, b)."""
    nv = (vertex_normal[v, 0], vertex_normal[v, 1], vertex_normal[v, 2])
    fv = (f[t, 0], f[t, 1], f[t, 2])
    p, q = _basis(nv)
    return p, q, _turn((u[t, 0], u[t, 1], u[t, 2]), fv, nv), _turn((w[t, 0], w[t, 1], w[t, 2]), fv, nv)


@numba.njit(**_JIT)
def vertex_means(ids, vertex_normal, u, w, f, faces, area, vertices):
    """core.curvature.corner_operators' vertex means: each corner's face operator turned into
    its vertex's tangent plane, in the vertex's basis, area-weighted per vertex. ``ids`` (t, 3)
    vertex ids, ``vertex_normal`` (v, 3); returns the means (v, 3) and the weights (v,)."""
    total = np.zeros((vertices, 3))
    weight = np.zeros(vertices)
    for t in range(ids.shape[0]):
        for j in range(3):
            v = ids[t, j]
            p, q, a, b = _corner_bases(vertex_normal, u, w, f, t, v)
            o = _in_basis(faces[t, 0], faces[t, 1], faces[t, 2], a, b, p, q)
            for c in range(3):
                total[v, c] += o[c] * area[t]
            weight[v] += area[t]
    for v in range(vertices):
        s = weight[v] if weight[v] > 0 else 1.0
        for c in range(3):
            total[v, c] /= s
    return total, weight


@numba.njit(**_JIT)
def mesh_edges(ids, known, vertices):
    """core.curvature.mesh_edges: the distinct edges (lo, hi), lo < hi, between known vertices of
    the triangles ``ids`` (t, 3), in the order of ``lo * vertices + hi``, and the vertices on an
    edge of one triangle (``boundary``); by a counting sort on ``lo``, then each vertex's few
    edges sorted in place."""
    count = np.zeros(vertices + 1, dtype=np.int64)
    for t in range(ids.shape[0]):
        for k in range(3):
            a, b = ids[t, k], ids[t, (k + 1) % 3]
            if a != b and known[a] and known[b]:
                count[min(a, b) + 1] += 1
    for v in range(vertices):
        count[v + 1] += count[v]
    fill = count[:-1].copy()
    other = np.empty(count[vertices], dtype=np.int64)
    for t in range(ids.shape[0]):
        for k in range(3):
            a, b = ids[t, k], ids[t, (k + 1) % 3]
            if a != b and known[a] and known[b]:
                other[fill[min(a, b)]] = max(a, b)
                fill[min(a, b)] += 1
    lo, hi = np.empty(other.size, dtype=np.int64), np.empty(other.size, dtype=np.int64)
    boundary = np.zeros(vertices, dtype=np.bool_)
    n = 0
    for v in range(vertices):
        s, e = count[v], count[v + 1]
        for x in range(s + 1, e):  # insertion sort: a vertex has a few edges
            y, z = other[x], x
            while z > s and other[z - 1] > y:
                other[z] = other[z - 1]
                z -= 1
            other[z] = y
        x = s
        while x < e:
            z = x
            while z < e and other[z] == other[x]:
                z += 1
            lo[n], hi[n] = v, other[x]
            n += 1
            if z - x == 1:
                boundary[v] = True
                boundary[other[x]] = True
            x = z
    return lo[:n], hi[:n], boundary


@numba.njit(**_JIT)
def neighbour_means(i, j, means, normals, vertices):
    """core.curvature.sharpen's sums: per vertex the sum of its neighbours' means (each turned
    into its tangent plane) over the directed edges (i, j), and the count of neighbours."""
    total = np.zeros((vertices, 3))
    count = np.zeros(vertices, dtype=np.int64)
    for e in range(i.size):
        a, b = i[e], j[e]
        na = (normals[a, 0], normals[a, 1], normals[a, 2])
        nb = (normals[b, 0], normals[b, 1], normals[b, 2])
        pb, qb = _basis(nb)
        pa, qa = _basis(na)
        o = _in_basis(means[b, 0], means[b, 1], means[b, 2], _turn(pb, nb, na), _turn(qb, nb, na), pa, qa)
        for c in range(3):
            total[a, c] += o[c]
        count[a] += 1
    return total, count


@numba.njit(**_JIT)
def corner_operators(ids, vertex, vertex_normal, u, w, f, out):
    """core.curvature.corner_operators' last step: each corner's vertex operator ``vertex``
    (v, 3) turned back into its triangle's plane, in its frame (u, w): ``out`` (t, 3, 3)."""
    for t in range(ids.shape[0]):
        for j in range(3):
            v = ids[t, j]
            p, q, a, b = _corner_bases(vertex_normal, u, w, f, t, v)
            o = _in_basis(vertex[v, 0], vertex[v, 1], vertex[v, 2], p, q, a, b)
            out[t, j, 0], out[t, j, 1], out[t, j, 2] = o[0], o[1], o[2]


@numba.njit(**_JIT)
def smooth_stencil(table, smooth, curved, tri, bary, width, height, relative, most, extent, exact, position, normal,
                   differences, turns, steps, uv_moves, bary_moves):
    """core.smooth.make_stencil's arrays at texels ``tri`` (k,) with weights ``bary`` (k, 3): the
    base ``position`` and ``normal`` (3, k), per axis (x, y) the stencil's half-width ``steps``
    (2, k) and its moves over 2 h: ``differences`` of the position and ``turns`` of the normal
    (2, 3, k), ``uv_moves`` (2, k, 2) and ``bary_moves`` (2, k, 3). ``exact``: a source with
    exact derivatives (h is half a texel), else h = min(most, relative * extent / |S_axis|)."""
    size = (width, height)
    for i in range(tri.size):
        t = tri[i]
        b0, b1, b2 = bary[i, 0], bary[i, 1], bary[i, 2]
        sm = smooth[t]
        p, nb, n, T0, T1, na0, na1 = _base(table, t, sm, b1, b2)
        for c in range(3):
            position[c, i] = p[c]
            normal[c, i] = nb[c]
        for axis in range(2):
            j0, j1, j2 = table[t, _JAC + axis], table[t, _JAC + 2 + axis], table[t, _JAC + 4 + axis]
            sx, sy, sz = j1 * T0[0] + j2 * T1[0], j1 * T0[1] + j2 * T1[1], j1 * T0[2] + j2 * T1[2]
            if curved[t] and sm:
                rx, ry, rz = _shape_turn(table, t, b0, b1, b2, nb[0], nb[1], nb[2], sx, sy, sz)
            else:
                rx, ry, rz = (j1 * na0[0] + j2 * na1[0], j1 * na0[1] + j2 * na1[1], j1 * na0[2] + j2 * na1[2])
            if exact:
                h = 0.5
            else:
                length = np.sqrt(sx * sx + sy * sy + sz * sz)
                h = min(most, relative * extent / (length if length > DEGENERATE * extent else np.inf))
            hh = 2 * h
            steps[axis, i] = h
            differences[axis, 0, i], differences[axis, 1, i], differences[axis, 2, i] = hh * sx, hh * sy, hh * sz
            turns[axis, 0, i], turns[axis, 1, i], turns[axis, 2, i] = hh * rx, hh * ry, hh * rz
            uv_moves[axis, i, axis] = hh / size[axis]
            uv_moves[axis, i, 1 - axis] = 0.0
            bary_moves[axis, i, 0], bary_moves[axis, i, 1], bary_moves[axis, i, 2] = hh * j0, hh * j1, hh * j2


@numba.njit(**_JIT)
def smooth_normals(differences, rates, base_normal, offsets, normals, bad):
    """core.smooth.displaced_normals: the unit normals (3, k) of X = S + D from the base's
    ``differences`` and the displacement's ``rates`` (2, 3, k) over the stencil, into
    ``normals``; ``bad`` (k,) where the displacement (``offsets`` (3, k), or (0, 0) when not
    given) or its rates are not finite (those offsets are set to zero, their rates left out)."""
    given = offsets.shape[0] > 0
    for i in range(base_normal.shape[1]):
        d0 = (differences[0, 0, i], differences[0, 1, i], differences[0, 2, i])
        d1 = (differences[1, 0, i], differences[1, 1, i], differences[1, 2, i])
        t0 = (d0[0] + rates[0, 0, i], d0[1] + rates[0, 1, i], d0[2] + rates[0, 2, i])
        t1 = (d1[0] + rates[1, 0, i], d1[1] + rates[1, 1, i], d1[2] + rates[1, 2, i])
        nonfinite = not (np.isfinite(t0[0] + t1[0]) and np.isfinite(t0[1] + t1[1]) and np.isfinite(t0[2] + t1[2]))
        if given:
            if not (np.isfinite(offsets[0, i]) and np.isfinite(offsets[1, i]) and np.isfinite(offsets[2, i])):
                nonfinite = True
            if nonfinite:
                offsets[0, i] = offsets[1, i] = offsets[2, i] = 0.0
        if nonfinite:
            t0, t1 = d0, d1
        bad[i] = nonfinite
        bx = d0[1] * d1[2] - d0[2] * d1[1]
        by = d0[2] * d1[0] - d0[0] * d1[2]
        bz = d0[0] * d1[1] - d0[1] * d1[0]
        n = (base_normal[0, i], base_normal[1, i], base_normal[2, i])
        base_side = bx * n[0] + by * n[1] + bz * n[2]
        gx = t0[1] * t1[2] - t0[2] * t1[1]
        gy = t0[2] * t1[0] - t0[0] * t1[2]
        gz = t0[0] * t1[1] - t0[1] * t1[0]
        length = np.sqrt(gx * gx + gy * gy + gz * gz)
        base_scale = _dot(d0[0], d0[1], d0[2], d0[0], d0[1], d0[2]) + _dot(d1[0], d1[1], d1[2], d1[0], d1[1], d1[2])
        scale = _dot(t0[0], t0[1], t0[2], t0[0], t0[1], t0[2]) + _dot(t1[0], t1[1], t1[2], t1[0], t1[1], t1[2])
        if length > DEGENERATE * scale and abs(base_side) > DEGENERATE * base_scale:
            s = (1.0 if base_side > 0 else -1.0) / length
            normals[0, i], normals[1, i], normals[2, i] = gx * s, gy * s, gz * s
        else:
            normals[0, i], normals[1, i], normals[2, i] = n[0], n[1], n[2]


@numba.njit(**_JIT)
def displaced_curvature(normal, tangents, second, turns, turned, curved, values, first, rates, scale, out, bad):
    """core.smooth_curvature._curvature_of after the source: the mean curvature ``out`` (k,) of
    X = S + scale D from the base (its normal (3, k), tangents S_x, S_y (2, 3, k), their rates
    S_xx, S_xy, S_yy (3, 3, k), the normal's rates (2, 3, k) and theirs (3, 3, k), ``curved``
    (k,) the triangles with area) and the source's ``values`` (c, k), ``first`` (2, c, k) and
    second ``rates`` (3, c, k) (a height along the normal for c = 1, an offset for c = 3); 0
    where not defined, ``bad`` where not finite."""
    height = values.shape[0] == 1
    for i in range(normal.shape[1]):
        n = (normal[0, i], normal[1, i], normal[2, i])
        xa = np.empty((2, 3))
        xj = np.empty((3, 3))
        for c in range(3):
            if height:
                h, hx, hy = values[0, i], first[0, 0, i], first[1, 0, i]
                hxx, hxy, hyy = rates[0, 0, i], rates[1, 0, i], rates[2, 0, i]
                nx, ny = turns[0, c, i], turns[1, c, i]
                dx, dy = hx * n[c] + h * nx, hy * n[c] + h * ny
                dxx = hxx * n[c] + h * turned[0, c, i] + 2 * hx * nx
                dxy = hxy * n[c] + h * turned[1, c, i] + (hx * ny + hy * nx)
                dyy = hyy * n[c] + h * turned[2, c, i] + 2 * hy * ny
            else:
                dx, dy = first[0, c, i], first[1, c, i]
                dxx, dxy, dyy = rates[0, c, i], rates[1, c, i], rates[2, c, i]
            xa[0, c] = tangents[0, c, i] + dx * scale
            xa[1, c] = tangents[1, c, i] + dy * scale
            xj[0, c] = second[0, c, i] + dxx * scale
            xj[1, c] = second[1, c, i] + dxy * scale
            xj[2, c] = second[2, c, i] + dyy * scale
        gx = xa[0, 1] * xa[1, 2] - xa[0, 2] * xa[1, 1]
        gy = xa[0, 2] * xa[1, 0] - xa[0, 0] * xa[1, 2]
        gz = xa[0, 0] * xa[1, 1] - xa[0, 1] * xa[1, 0]
        bx = tangents[0, 1, i] * tangents[1, 2, i] - tangents[0, 2, i] * tangents[1, 1, i]
        by = tangents[0, 2, i] * tangents[1, 0, i] - tangents[0, 0, i] * tangents[1, 2, i]
        bz = tangents[0, 0, i] * tangents[1, 1, i] - tangents[0, 1, i] * tangents[1, 0, i]
        base_side = bx * n[0] + by * n[1] + bz * n[2]
        side = 1.0 if base_side > 0 else -1.0 if base_side < 0 else 0.0
        length = np.sqrt(gx * gx + gy * gy + gz * gz)
        s = side / (length if length > 0 else 1.0)
        ux, uy, uz = gx * s, gy * s, gz * s
        gxx = _dot(xa[0, 0], xa[0, 1], xa[0, 2], xa[0, 0], xa[0, 1], xa[0, 2])
        gxy = _dot(xa[0, 0], xa[0, 1], xa[0, 2], xa[1, 0], xa[1, 1], xa[1, 2])
        gyy = _dot(xa[1, 0], xa[1, 1], xa[1, 2], xa[1, 0], xa[1, 1], xa[1, 2])
        bxx = -_dot(xj[0, 0], xj[0, 1], xj[0, 2], ux, uy, uz)
        bxy = -_dot(xj[1, 0], xj[1, 1], xj[1, 2], ux, uy, uz)
        byy = -_dot(xj[2, 0], xj[2, 1], xj[2, 2], ux, uy, uz)
        det = gxx * gyy - gxy * gxy
        curvature = (gyy * bxx - 2 * gxy * bxy + gxx * byy) / (2 * det)
        finite = np.isfinite(curvature)
        bad[i] = not finite
        good = (finite and curved[i] and det > _METRIC_DEGENERATE * (gxx + gyy) ** 2 and length > 0
                and side != 0)
        out[i] = curvature if good else 0.0


@numba.njit(**_JIT)
def neighbour_differences(values, rows, cols, shape, reach, seams, bend, uv_limit, angle, convergence, sixth_w,
                          fourth_w, differences, good):
    """core.smooth._neighbour_differences of the points' ``values`` (11, k: base points, base
    normals, offsets and texel UVs) laid on the tile's grid (``shape`` (H, W); the values side
    by side in a grid (H + 2 reach, W + 2 reach, 11), NaN where no finite point is):
    for each point i at (rows[i], cols[i]) of the tile and each axis (x, y), the sixth-order
    differences of the first 9 channels along its row into ``differences`` (2, 9, k), and
    whether they hold into ``good`` (2, k) (the neighbours the surface's, within ``bend`` of
    the row's step and ``uv_limit`` texels of UV per texel when ``seams``; the estimated error
    within ``angle`` of the step: core.smooth._converged)."""
    channels = values.shape[0]
    grid = np.full((shape[0] + 2 * reach, shape[1] + 2 * reach, channels), np.nan)
    for i in range(rows.size):
        finite = True
        for ch in range(channels):
            finite = finite and np.isfinite(values[ch, i])
        if finite:
            for ch in range(channels):
                grid[rows[i] + reach, cols[i] + reach, ch] = values[ch, i]
    spans = np.empty((3, 9))
    for i in range(rows.size):
        r, c = rows[i] + reach, cols[i] + reach
        for axis in range(2):
            dr, dc = (0, 1) if axis == 0 else (1, 0)
            for m in range(1, 4):
                for ch in range(9):
                    spans[m - 1, ch] = grid[r + m * dr, c + m * dc, ch] - grid[r - m * dr, c - m * dc, ch]
            sx, sy, sz = 0.5 * spans[0, 0], 0.5 * spans[0, 1], 0.5 * spans[0, 2]
            length2 = sx * sx + sy * sy + sz * sz
            length = np.sqrt(length2)
            ok = length > 0
            for m in (1, -1, reach, -reach):
                bx = grid[r + m * dr, c + m * dc, 0] - grid[r, c, 0] - m * sx
                by = grid[r + m * dr, c + m * dc, 1] - grid[r, c, 1] - m * sy
                bz = grid[r + m * dr, c + m * dc, 2] - grid[r, c, 2] - m * sz
                # (NaN, a neighbour without a value, fails the test)
                if not (bx * bx + by * by + bz * bz <= bend * bend * (m * m) * length2):
                    ok = False
                if seams:
                    du = grid[r + m * dr, c + m * dc, 9] - grid[r, c, 9]
                    dv = grid[r + m * dr, c + m * dc, 10] - grid[r, c, 10]
                    if not (du * du + dv * dv <= uv_limit * uv_limit * (m * m)):
                        ok = False
            for ch in range(9):
                differences[axis, ch, i] = (sixth_w[0] * spans[0, ch] + sixth_w[1] * spans[1, ch]
                                            + sixth_w[2] * spans[2, ch])
            a2 = b2 = 0.0
            for ch in range(6, 9):
                fourth = fourth_w[0] * spans[0, ch] + fourth_w[1] * spans[1, ch] + fourth_w[2] * spans[2, ch]
                da = differences[axis, ch, i] - fourth
                db = fourth - 0.5 * spans[0, ch]
                a2 += da * da
                b2 += db * db
            a, b = np.sqrt(a2), np.sqrt(b2)
            bound = angle * length
            converged = (a <= bound) or ((a * a <= bound * b) and (a <= convergence * b))
            good[axis, i] = ok and converged


@numba.njit(**_JIT)
def neighbour_rates(differences, good, normal, own_x, own_y, turn_x, turn_y, step, heights, ghosts, by_normal, by_uv,
                    angle, degenerate, rate_x, rate_y, base_x, base_y, keep):
    """core.smooth._rows_kept, _turned and the rates of _neighbour_rates, per point: of the
    points ``good`` (k,) whose rows are complete, those whose rows' differences stand for their
    own steps into ``keep`` (k,); for them, the offsets' differences and the rows' steps turned
    onto the base normal, times ``2 h`` of the axis, into ``rate_x``, ``rate_y`` and the base's
    differences ``base_x``, ``base_y`` (3, k each, in place). ``differences`` (2, 9, k): the
    rows' sixth-order differences (neighbour_differences: the base points', the base normals',
    the offsets'); ``normal`` (3, k) the base normals; ``own_x``, ``own_y`` the base's differences
    (3, k: 2 h times its derivatives, h = ``step``, (2, k)), ``turn_x``, ``turn_y`` (k, 3) the base
    normal's moves; ``heights`` (k,) the heights of a height source (empty otherwise); points
    from ``ghosts`` on are across a seam."""
    k = good.size
    o = np.empty((2, 3))
    t = np.empty((2, 3))
    steps = np.empty((2, 3))
    diffs = np.empty((2, 3))
    for i in range(k):
        keep[i] = False
        if not good[i]:
            continue
        for j in range(3):
            o[0, j] = own_x[j, i] / (2.0 * step[0, i])
            o[1, j] = own_y[j, i] / (2.0 * step[1, i])
            t[0, j] = turn_x[i, j] / (2.0 * step[0, i])
            t[1, j] = turn_y[i, j] / (2.0 * step[1, i])
        if _rows_stand(differences, i, o, t, heights, i >= ghosts, by_normal, by_uv, angle, degenerate, steps, diffs):
            keep[i] = True
            _turned_rates(steps, diffs, normal[0, i], normal[1, i], normal[2, i], 2.0 * step[0, i],
                          2.0 * step[1, i], degenerate, i, rate_x, rate_y, base_x, base_y)


@numba.njit(**_JIT)
def _rows_stand(differences, i, o, t, heights, ghost, by_normal, by_uv, angle, degenerate, steps, diffs):
    """core.smooth._rows_kept at point i (``o``, ``t``: its own steps and normal turns per unit,
    (2, 3) each): whether its rows stand for its own steps; their steps and the offsets'
    differences (corrected for a height's normal turn) into ``steps`` and ``diffs`` (2, 3)."""
    g00 = o[0, 0] * o[0, 0] + o[0, 1] * o[0, 1] + o[0, 2] * o[0, 2]
    g01 = o[0, 0] * o[1, 0] + o[0, 1] * o[1, 1] + o[0, 2] * o[1, 2]
    g11 = o[1, 0] * o[1, 0] + o[1, 1] * o[1, 1] + o[1, 2] * o[1, 2]
    det = g00 * g11 - g01 * g01
    if not (abs(det) > degenerate * (g00 * g11)):
        return False
    inv = 1.0 / det
    ok = True
    for axis in range(2):
        r0 = r1 = 0.0
        for j in range(3):
            steps[axis, j] = differences[axis, j, i]
            r0 += o[0, j] * steps[axis, j]
            r1 += o[1, j] * steps[axis, j]
        a = (g11 * r0 - g01 * r1) * inv
        b = (g00 * r1 - g01 * r0) * inv
        gap2 = 0.0
        length2 = 0.0
        for j in range(3):
            gap = a * t[0, j] + b * t[1, j] - differences[axis, 3 + j, i]
            d = differences[axis, 6 + j, i]
            if heights.size > 0:
                d = d + heights[i] * gap
            diffs[axis, j] = d
            gap2 += gap * gap
            length2 += steps[axis, j] * steps[axis, j]
        lag = 0.0 if ghost else np.sqrt((a - (axis == 0)) ** 2 + (b - (axis == 1)) ** 2)
        if not (by_normal * np.sqrt(gap2) + by_uv * lag <= angle * np.sqrt(length2)):
            ok = False
    return ok


@numba.njit(**_JIT)
def _turned_rates(steps, diffs, nx, ny, nz, twice_x, twice_y, degenerate, i, rate_x, rate_y, base_x, base_y):
    """core.smooth._turned at point i: the rows' steps and differences turned by the least
    rotation taking the rows' plane (on the side of the base normal n) to n, times ``2 h``, into
    the point's column of the base's differences and of the rates."""
    px = steps[0, 1] * steps[1, 2] - steps[0, 2] * steps[1, 1]
    py = steps[0, 2] * steps[1, 0] - steps[0, 0] * steps[1, 2]
    pz = steps[0, 0] * steps[1, 1] - steps[0, 1] * steps[1, 0]
    side = px * nx + py * ny + pz * nz
    norm = np.sqrt(px * px + py * py + pz * pz)
    sign = 1.0 if side > 0 else (-1.0 if side < 0 else (0.0 if side == 0 else np.nan))
    px, py, pz = px * sign / norm, py * sign / norm, pz * sign / norm
    ax, ay, az = py * nz - pz * ny, pz * nx - px * nz, px * ny - py * nx
    c = px * nx + py * ny + pz * nz
    factor = 1.0 / max(1.0 + c, degenerate)
    for axis in range(2):
        twice = twice_x if axis == 0 else twice_y
        for which in range(2):
            vx, vy, vz = (steps[axis, 0], steps[axis, 1], steps[axis, 2]) if which == 0 else \
                (diffs[axis, 0], diffs[axis, 1], diffs[axis, 2])
            dot = ax * vx + ay * vy + az * vz
            wx = vx * c + (ay * vz - az * vy) + ax * dot * factor
            wy = vy * c + (az * vx - ax * vz) + ay * dot * factor
            wz = vz * c + (ax * vy - ay * vx) + az * dot * factor
            if which == 0:
                target = base_x if axis == 0 else base_y
            else:
                target = rate_x if axis == 0 else rate_y
            target[0, i], target[1, i], target[2, i] = twice * wx, twice * wy, twice * wz


@numba.njit(**_JIT)
def normal_pairs(vertex, bits, vertices):
    """core.curvature.weld's exact (vertex, normal) pairs of the corners: ``vertex`` (n,) ids in
    [0, vertices), ``bits`` (n, 3) int64 the float64 bits of their normals. Returns each pair's
    first corner (p,) and each corner's pair (n,), the pairs numbered in order of first corner
    (the numpy twin numbers them in sorted order: the same pairs)."""
    n = vertex.size
    head = np.full(vertices, -1, np.int64)
    following = np.empty(n, np.int64)
    first = np.empty(n, np.int64)
    pair = np.empty(n, np.int64)
    count = 0
    for i in range(n):
        v = vertex[i]
        p = head[v]
        while p >= 0:
            f = first[p]
            if bits[f, 0] == bits[i, 0] and bits[f, 1] == bits[i, 1] and bits[f, 2] == bits[i, 2]:
                break
            p = following[p]
        if p < 0:
            p = count
            first[p] = i
            following[p] = head[v]
            head[v] = p
            count += 1
        pair[i] = p
    return first[:count].copy(), pair


@numba.njit(**_JIT)
def first_corners(ids, count):
    """The first index of each id (``ids`` (n,) in [0, count), every id present): what
    ``np.unique(ids, return_index=True)[1]`` gives."""
    first = np.full(count, -1, np.int64)
    for i in range(ids.size):
        if first[ids[i]] < 0:
            first[ids[i]] = i
    return first
