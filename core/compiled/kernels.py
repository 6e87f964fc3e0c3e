"""The numba kernels of the compiled path (imported by :mod:`core.compiled` only when numba is).

Each kernel repeats its numpy counterpart's operations in the same order and precision
(float32 where the numpy path works in float32; every constant cast), so that both paths
agree to the rounding of a few operations: the rasterizer exactly
(:func:`core.raster.rasterize`), the interpolation (``core.tables.interpolate`` and
:func:`core.normals.normalize_soa`), the fans with step 4 (:func:`core.normals.fan_normals_soa`,
:func:`core.normals.displaced_normals_soa`) and the tangent-space encoding
(:class:`core.tangent.TangentFrame`) into colours.
"""

import numba
import numpy as np

from ..fixed import HALF, ONE
from ..normals import DEGENERATE_FAN
from ..tangent import DEGENERATE_FRAME

_F32 = np.float32
_DEGENERATE_FAN = np.float32(DEGENERATE_FAN)
_DEGENERATE_FRAME = np.float32(DEGENERATE_FRAME)
_TINY32 = np.float32(np.finfo(np.float32).tiny)
_JIT = {"nogil": True, "cache": True, "boundscheck": False, "error_model": "numpy"}


@numba.njit(inline="always")
def _clipped_box(box, t, x0, y0, x1, y1):
    """Triangle ``t``'s texel box within the region: (bx0, bx1, by0, by1), inclusive."""
    return max(box[t, 0], x0), min(box[t, 1], x1 - 1), max(box[t, 2], y0), min(box[t, 3], y1 - 1)


@numba.njit(inline="always")
def _span(coef, t, ry, bx0, bx1):
    """The columns lo..hi of row ``ry`` whose texel centres triangle ``t`` covers, solved in
    integers as core.raster does; hi < lo for none."""
    fy = ry * ONE + HALF
    lo, hi = bx0, bx1
    for i in range(3):
        a = coef[i, t, 0]
        rb = coef[i, t, 1] * fy + coef[i, t, 2]
        r = -rb - a * HALF
        if a > 0:
            lo = max(lo, -((-r) // (a * ONE)))
        elif a < 0:
            hi = min(hi, r // (a * ONE))
        elif rb < 0:
            hi = lo - 1
    return lo, hi


@numba.njit(inline="always")
def _weights(coef, unbias, t, ry, px, area):
    """Triangle ``t``'s float64 barycentric weights at the centre of texel (px, ry)."""
    fy, fx = ry * ONE + HALF, px * ONE + HALF
    w0 = np.float64(coef[0, t, 0] * fx + (coef[0, t, 1] * fy + coef[0, t, 2]) + unbias[0, t]) / area
    w1 = np.float64(coef[1, t, 0] * fx + (coef[1, t, 1] * fy + coef[1, t, 2]) + unbias[1, t]) / area
    return w0, w1, 1.0 - w0 - w1


@numba.njit(**_JIT)
def raster_tile(coef, unbias, area2, box, ids, x0, y0, x1, y1, ox, oy, normals, positions, tangents, bitangents,
                islands, winding, tri, bary, bary32, n_raw, normal, position, label, wind, tangent, bitangent):
    """:func:`core.raster.rasterize` of texels ``x0 <= x < x1``, ``y0 <= y < y1`` into ``tri``
    (int32, -1 filled), ``bary`` (3, H, W) (zero filled) at ``[y - oy, x - ox]``, interpolating
    as each triangle covers a texel (its corner tables read once, not texel after texel: a
    mesh's faces are seldom in UV order): float32 weights, corner normal (float32 weights) and
    unit normal, float64 position, island, winding, tangent and bitangent, into bary32 .. bitangent
    ((C, H, W) or (H, W)). Tables are (t, 3 corners, c), (0, 0, 0) when not wanted. ``ids`` in any
    order: the highest index wins a texel (core.raster's last, ascending). Uncovered texels read
    triangle 0 with zero weights, as the numpy path, in a last pass (one loop body, written out:
    a call per texel with this many arrays costs ten times the texel's work)."""
    H, W = tri.shape
    zero = np.float64(0)
    for k in range(ids.size + 1):
        rest = k == ids.size
        t = 0 if rest else ids[k]
        bx0, bx1, by0, by1 = (ox, ox + W - 1, oy, oy + H - 1) if rest else _clipped_box(box, t, x0, y0, x1, y1)
        if bx1 < bx0:
            continue
        area = np.float64(area2[t])
        for ry in range(by0, by1 + 1):
            lo, hi = (bx0, bx1) if rest else _span(coef, t, ry, bx0, bx1)
            for px in range(lo, hi + 1):
                y, x = ry - oy, px - ox
                if rest:
                    if tri[y, x] >= 0:
                        continue
                    w0 = w1 = w2 = zero
                else:
                    if t < tri[y, x]:
                        continue
                    tri[y, x] = t
                    w0, w1, w2 = _weights(coef, unbias, t, ry, px, area)
                    bary[0, y, x], bary[1, y, x], bary[2, y, x] = w0, w1, w2
                # core.tables.interpolate's and core.normals.normalize_soa's operations
                f0, f1, f2 = _F32(w0), _F32(w1), _F32(w2)
                bary32[0, y, x], bary32[1, y, x], bary32[2, y, x] = f0, f1, f2
                v0 = _interp32(normals, t, f0, f1, f2, 0)
                v1 = _interp32(normals, t, f0, f1, f2, 1)
                v2 = _interp32(normals, t, f0, f1, f2, 2)
                n_raw[0, y, x], n_raw[1, y, x], n_raw[2, y, x] = v0, v1, v2
                length = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
                inv = _F32(1) / (length if length > 0 else _F32(1))
                normal[0, y, x], normal[1, y, x], normal[2, y, x] = v0 * inv, v1 * inv, v2 * inv
                if positions.shape[0] > 0:
                    for c in range(3):
                        p = positions[t, 0, c] * w0
                        p += positions[t, 1, c] * w1
                        p += positions[t, 2, c] * w2
                        position[c, y, x] = p
                label[y, x] = islands[t]
                wind[y, x] = winding[t]
                if tangents.shape[0] > 0:
                    for c in range(4):
                        tangent[c, y, x] = _interp32(tangents, t, f0, f1, f2, c)
                if bitangents.shape[0] > 0:
                    for c in range(3):
                        bitangent[c, y, x] = _interp32(bitangents, t, f0, f1, f2, c)


@numba.njit(**_JIT)
def rasterize_pairs(coef, unbias, area2, box, ids, x0, y0, x1, y1):
    """:func:`core.raster.rasterize_pairs`: every (texel, triangle) pair of the region whose
    texel centre the triangle covers, in the numpy code's order (triangle, row, column):
    (row, col, tri) int64 relative to (x0, y0) and (k, 3) float64 weights."""
    count = 0
    for k in range(ids.size):
        t = ids[k]
        bx0, bx1, by0, by1 = _clipped_box(box, t, x0, y0, x1, y1)
        if bx1 < bx0:
            continue
        for ry in range(by0, by1 + 1):
            lo, hi = _span(coef, t, ry, bx0, bx1)
            count += max(hi - lo + 1, 0)
    rows = np.empty(count, dtype=np.int64)
    cols = np.empty(count, dtype=np.int64)
    tris = np.empty(count, dtype=np.int64)
    weights = np.empty((count, 3), dtype=np.float64)
    n = 0
    for k in range(ids.size):
        t = ids[k]
        bx0, bx1, by0, by1 = _clipped_box(box, t, x0, y0, x1, y1)
        if bx1 < bx0:
            continue
        area = np.float64(area2[t])
        for ry in range(by0, by1 + 1):
            lo, hi = _span(coef, t, ry, bx0, bx1)
            for px in range(lo, hi + 1):
                rows[n], cols[n], tris[n] = ry - y0, px - x0, t
                weights[n, 0], weights[n, 1], weights[n, 2] = _weights(coef, unbias, t, ry, px, area)
                n += 1
    return rows, cols, tris, weights


@numba.njit(inline="always")
def _arm(P, Y, X, dy, dx, m):
    """float32(P[(Y + dy, X + dx)] - P[(Y, X)]) * m, per channel."""
    return (_F32(P[0, Y + dy, X + dx] - P[0, Y, X]) * m, _F32(P[1, Y + dy, X + dx] - P[1, Y, X]) * m,
            _F32(P[2, Y + dy, X + dx] - P[2, Y, X]) * m)


@numba.njit(inline="always")
def _relative(pos, off, origin):
    """The positions relative to the origin and the displaced ones, in float64 (as
    ``core.baker.Baker._kernels`` has them)."""
    base = np.empty_like(pos)
    displaced = np.empty_like(pos)
    for c in range(3):
        for Y in range(pos.shape[1]):
            for X in range(pos.shape[2]):
                b = pos[c, Y, X] - origin[c]
                base[c, Y, X] = b
                displaced[c, Y, X] = b + off[c, Y, X]
    return base, displaced


@numba.njit(inline="always")
def _fan(P, Y, X, m0, m1, m2, m3, m4, m5, m6, m7, winding, s0, s1, s2):
    """:func:`core.normals.fan_normals_soa` at one covered texel (Y, X) of the positions ``P``
    (3, H, W) float64, with the masks of its neighbours E NE N NW W SW S SE: its unit normal,
    or the fallback ``s``. The arms (W, SW, S, SE negated, as core.normals.fan_arms keeps
    them) are float64 differences cast to float32; sums in float32, in fan_sum's order."""
    return _fan_sum(_arm(P, Y, X, 0, 1, m0), _arm(P, Y, X, 1, 1, m1), _arm(P, Y, X, 1, 0, m2), _arm(P, Y, X, 1, -1, m3),
                    _arm(P, Y, X - 1, 0, 1, m4), _arm(P, Y - 1, X - 1, 1, 1, m5), _arm(P, Y - 1, X, 1, 0, m6),
                    _arm(P, Y - 1, X + 1, 1, -1, m7), winding, s0, s1, s2)


@numba.njit(inline="always")
def _fan_sum(e, ne, n, nw, w, sw, s, se, winding, s0, s1, s2):
    """The fan's normal from its eight (masked) arms, in fan_sum's order (float32)."""
    ex, ey, ez = e
    nex, ney, nez = ne
    nx, ny, nz = n
    nwx, nwy, nwz = nw
    wx, wy, wz = w
    swx, swy, swz = sw
    sx, sy, sz = s
    sex, sey, sez = se
    # NE x (N - E) - NW x (W + N) + SW x (S - W) - SE x (E + S)
    b0, b1, b2 = nx - ex, ny - ey, nz - ez
    ax, ay, az = (ney * b2) - nez * b1, (nez * b0) - nex * b2, (nex * b1) - ney * b0
    b0, b1, b2 = wx + nx, wy + ny, wz + nz
    ax, ay, az = (ax - nwy * b2) + nwz * b1, (ay - nwz * b0) + nwx * b2, (az - nwx * b1) + nwy * b0
    b0, b1, b2 = sx - wx, sy - wy, sz - wz
    ax, ay, az = (ax + swy * b2) - swz * b1, (ay + swz * b0) - swx * b2, (az + swx * b1) - swy * b0
    b0, b1, b2 = ex + sx, ey + sy, ez + sz
    ax, ay, az = (ax - sey * b2) + sez * b1, (ay - sez * b0) + sex * b2, (az - sex * b1) + sey * b0
    scale = (ex * ex + ey * ey + ez * ez + nx * nx + ny * ny + nz * nz + wx * wx + wy * wy + wz * wz
             + sx * sx + sy * sy + sz * sz)
    length = np.sqrt(ax * ax + ay * ay + az * az)
    if length > _DEGENERATE_FAN * scale and length > 0:
        f = winding / length
        return ax * f, ay * f, az * f
    return s0, s1, s2


@numba.njit(inline="always")
def _normalize(x, y, z, fx, fy, fz):
    length = np.sqrt(x * x + y * y + z * z)
    if length > 0:
        inv = _F32(1) / length
        return x * inv, y * inv, z * inv
    return fx, fy, fz


@numba.njit(inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@numba.njit(inline="always")
def _interp32(table, tri, f0, f1, f2, c):
    """Channel ``c`` of corner table ``table`` ((t, 3 corners, c) float32: a triangle's corners
    in one or two memory lines) at triangle ``tri`` with weights f0, f1, f2."""
    s = table[tri, 0, c] * f0
    s += table[tri, 1, c] * f1
    s += table[tri, 2, c] * f2
    return s


@numba.njit(inline="always")
def _to_tangent(v0, v1, v2, n0, n1, n2, t0, t1, t2, b0, b1, b2):
    """:meth:`core.tangent.TangentFrame.to_tangent` of one vector in one frame."""
    r00, r01, r02 = _cross(b0, b1, b2, n0, n1, n2)
    r10, r11, r12 = _cross(n0, n1, n2, t0, t1, t2)
    r20, r21, r22 = _cross(t0, t1, t2, b0, b1, b2)
    det = t0 * r00 + t1 * r01 + t2 * r02
    scale = (t0 * t0 + t1 * t1 + t2 * t2) * (n0 * n0 + n1 * n1 + n2 * n2)
    if not abs(det) > _DEGENERATE_FRAME * max(scale, _TINY32):
        return _F32(0), _F32(0), _F32(1)
    inv_det = _F32(1) / det
    s0 = (r00 * v0 + r01 * v1 + r02 * v2) * inv_det
    s1 = (r10 * v0 + r11 * v1 + r12 * v2) * inv_det
    s2 = (r20 * v0 + r21 * v1 + r22 * v2) * inv_det
    length = np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    if not length > 0:
        return _F32(0), _F32(0), _F32(1)
    inv = _F32(1) / length
    return s0 * inv, s1 * inv, s2 * inv


@numba.njit(inline="always")
def _in_frame(vx, vy, vz, n_raw, tangent, bitangent, Y, X):
    """A texel's object-space vector in its tangent frame (``core.baker.Baker._to_tangent_space``), from
    the texel's interpolated normal, tangent (with its sign) and bitangent ((0, 0, 0): from the
    sign and the cross product)."""
    t0, t1, t2 = tangent[0, Y, X], tangent[1, Y, X], tangent[2, Y, X]
    sign = _F32(-1) if tangent[3, Y, X] < 0 else _F32(1)
    n0, n1, n2 = n_raw[0, Y, X], n_raw[1, Y, X], n_raw[2, Y, X]
    if bitangent.shape[0] > 0:
        b0, b1, b2 = bitangent[0, Y, X], bitangent[1, Y, X], bitangent[2, Y, X]
    else:
        c0, c1, c2 = _cross(n0, n1, n2, t0, t1, t2)
        b0, b1, b2 = sign * c0, sign * c1, sign * c2
    return _to_tangent(vx, vy, vz, n0, n1, n2, t0, t1, t2, b0, b1, b2)


@numba.njit(inline="always")
def _same(labels, label, Y, X):
    """1 where texel (Y, X) has the label (:func:`_row_fans`), else 0 (float32)."""
    return _F32(1) if labels[Y, X] == label else _F32(0)


@numba.njit(inline="always")
def _arm_to(P, Y, X, Yn, Xn, m):
    """float32(P[Yn, Xn] - P[Y, X]) * m, per channel (:func:`_arm` with unsigned indices)."""
    return (_F32(P[0, Yn, Xn] - P[0, Y, X]) * m, _F32(P[1, Yn, Xn] - P[1, Y, X]) * m,
            _F32(P[2, Yn, Xn] - P[2, Y, X]) * m)


@numba.njit(inline="always")
def _row_fans(P, labels, Y, halo, w, fan):
    """The fans of texels (Y, halo .. halo + w - 1) of positions ``P`` (3, H, W) into ``fan``
    (3, w): unit and unwound (winding 1), or zero where degenerate (the caller applies the
    winding and the fallback); ``labels`` (H, W) float64: the texel's island + 1 where covered,
    0 elsewhere, so that one comparison masks a neighbour (its coverage times the sameness of
    its island, as core.normals.fan_normals_soa's labels do).

    The indices are unsigned, so that numba adds no negative-index wraparound: the loop then
    vectorizes (8 texels at a time), about 6 ns a fan against 25."""
    one, zero, k = _F32(1), _F32(0), np.uint64(1)
    Yc = np.uint64(Y)
    Ym, Yp = Yc - k, Yc + k
    first = np.uint64(halo)
    for x in range(np.uint64(w)):
        X = x + first
        Xm, Xp = X - k, X + k
        lc = labels[Yc, X]
        m0, m1 = _same(labels, lc, Yc, Xp), _same(labels, lc, Yp, Xp)
        m2, m3 = _same(labels, lc, Yp, X), _same(labels, lc, Yp, Xm)
        m4, m5 = _same(labels, lc, Yc, Xm), _same(labels, lc, Ym, Xm)
        m6, m7 = _same(labels, lc, Ym, X), _same(labels, lc, Ym, Xp)
        # the arms as _fan takes them: E NE N NW, then W SW S SE negated (from the neighbour)
        f0, f1, f2 = _fan_sum(_arm_to(P, Yc, X, Yc, Xp, m0), _arm_to(P, Yc, X, Yp, Xp, m1),
                              _arm_to(P, Yc, X, Yp, X, m2), _arm_to(P, Yc, X, Yp, Xm, m3),
                              _arm_to(P, Yc, Xm, Yc, X, m4), _arm_to(P, Ym, Xm, Yc, X, m5),
                              _arm_to(P, Ym, X, Yc, X, m6), _arm_to(P, Ym, Xp, Yc, X, m7), one, zero, zero, zero)
        fan[0, x] = f0
        fan[1, x] = f1
        fan[2, x] = f2


@numba.njit(inline="always")
def _wound(fan, x, wind, s0, s1, s2):
    """A fan of :func:`_row_fans` with its winding, or the fallback where it was degenerate
    (``_fan_sum``'s ``ax * (winding / length)``: the same float32 for a winding of +-1)."""
    f0, f1, f2 = fan[0, x], fan[1, x], fan[2, x]
    if f0 == 0 and f1 == 0 and f2 == 0:
        return s0, s1, s2
    return f0 * wind, f1 * wind, f2 * wind


@numba.njit(**_JIT)
def paper_tile(pos, off, origin, weight, labels, halo, wind, normal, n_raw, tangent, bitangent, tangent_space,
               directx, out, x0, y0, x1, y1):
    """Steps 2 to 4 of a tile that reads no ghost samples (``core.baker.Baker._kernels`` and
    ``_vectors``), then tangent space (``_to_tangent_space``) and the colours into ``out``.

    pos, off : (3, H, W) float64 positions and displacements; origin : (3,) float64
    weight : (H, W) float32 coverage; labels : (H, W) int32 islands (a neighbour of another
        island than the texel's counts as uncovered)
    wind : (H, W) float32 windings; normal, n_raw : (3, H, W) float32 unit and interpolated
        normals; tangent : (4, H, W) float32, bitangent : (3, H, W) float32 or (0, 0, 0), the
        texels' interpolated frames (:func:`raster_tile`; unused in object space)
    out : (height, width, 3) float32, the map; the tile is ``x0 <= x < x1``, ``y0 <= y < y1``
    (written at its covered texels only; always the RGB view of an RGBA map, one layout)

    Row by row: both fans of the row's texels in vectorized loops (:func:`_row_fans`), then each
    covered texel's winding and fallback, step 4, frame and colour.
    """
    H, W = weight.shape
    h, w = y1 - y0, x1 - x0
    half = _F32(0.5)
    base, displaced = _relative(pos, off, origin)
    # island + 1 where covered, 0 elsewhere (exact in float64 for any island count)
    covered_label = np.empty((H, W))
    for Y in range(H):
        for X in range(W):
            covered_label[Y, X] = np.float64(labels[Y, X]) + 1.0 if weight[Y, X] > 0 else 0.0
    geometric = np.empty((3, w), dtype=np.float32)
    geometric_displaced = np.empty((3, w), dtype=np.float32)
    for y in range(h):
        Y = y + halo
        _row_fans(base, covered_label, Y, halo, w, geometric)
        _row_fans(displaced, covered_label, Y, halo, w, geometric_displaced)
        for x in range(w):
            X = x + halo
            if not weight[Y, X] > 0:
                continue
            winding = wind[Y, X]
            sx, sy, sz = normal[0, Y, X], normal[1, Y, X], normal[2, Y, X]
            gx, gy, gz = _wound(geometric, x, winding, sx, sy, sz)
            dx, dy, dz = _wound(geometric_displaced, x, winding, sx, sy, sz)
            vx, vy, vz = _normalize((sx + dx) - gx, (sy + dy) - gy, (sz + dz) - gz, dx, dy, dz)
            if tangent_space:
                vx, vy, vz = _in_frame(vx, vy, vz, n_raw, tangent, bitangent, Y, X)
                if directx:
                    vy = -vy
            out[y0 + y, x0 + x, 0] = vx * half + half
            out[y0 + y, x0 + x, 1] = vy * half + half
            out[y0 + y, x0 + x, 2] = vz * half + half


@numba.njit(**_JIT)
def gather(covered, triangle, bary, position, normal, x0, y0, width, height, tri, weights, points, normals, uv):
    """The covered texels of a tile, row after row, as ``core.baker.Baker.points`` lists them:
    triangles (k,), weights (k, 3), positions (k, 3), float64 normals (k, 3) and texel-centre UVs
    (k, 2); (x0, y0) is the region's first texel, ``width`` x ``height`` the map."""
    H, W = covered.shape
    k = 0
    for Y in range(H):
        for X in range(W):
            if covered[Y, X]:
                tri[k] = triangle[Y, X]
                for c in range(3):
                    weights[k, c] = bary[c, Y, X]
                    points[k, c] = position[c, Y, X]
                    normals[k, c] = np.float64(normal[c, Y, X])
                uv[k, 0] = (x0 + X + 0.5) / width
                uv[k, 1] = (y0 + Y + 0.5) / height
                k += 1


@numba.njit(**_JIT)
def fans(base, displaced, weight, winding, shading, geometric, geometric_displaced):
    """:func:`core.normals.fan_normals_soa` of two position maps at once (the undisplaced and the
    displaced one, one island's texels: no labels), as ``core.seams._island_fans`` calls it.

    base, displaced : (3, H, W) float64; weight : (H, W) float32 coverage
    winding : (H - 2, W - 2) float32; shading : (3, H - 2, W - 2) float32 fallbacks
    geometric, geometric_displaced : (3, H - 2, W - 2) float32 out (fallback where invalid)
    """
    H, W = weight.shape
    for y in range(H - 2):
        Y = y + 1
        for x in range(W - 2):
            X = x + 1
            s0, s1, s2 = shading[0, y, x], shading[1, y, x], shading[2, y, x]
            if not weight[Y, X] > 0:
                geometric[0, y, x], geometric[1, y, x], geometric[2, y, x] = s0, s1, s2
                geometric_displaced[0, y, x], geometric_displaced[1, y, x], geometric_displaced[2, y, x] = s0, s1, s2
                continue
            m0, m1, m2, m3 = weight[Y, X + 1], weight[Y + 1, X + 1], weight[Y + 1, X], weight[Y + 1, X - 1]
            m4, m5, m6, m7 = weight[Y, X - 1], weight[Y - 1, X - 1], weight[Y - 1, X], weight[Y - 1, X + 1]
            w = winding[y, x]
            g = _fan(base, Y, X, m0, m1, m2, m3, m4, m5, m6, m7, w, s0, s1, s2)
            d = _fan(displaced, Y, X, m0, m1, m2, m3, m4, m5, m6, m7, w, s0, s1, s2)
            geometric[0, y, x], geometric[1, y, x], geometric[2, y, x] = g
            geometric_displaced[0, y, x], geometric_displaced[1, y, x], geometric_displaced[2, y, x] = d


@numba.njit(**_JIT)
def encode(shading, geometric, geometric_displaced, written, frame_n, frame_t, frame_b, tangent_space, directx,
           out, x0, y0):
    """Step 4, tangent space and colours of a tile's texel values (``core.baker.Baker``'s
    _vectors, _to_tangent_space and _store, for tiles with ghost samples): ``out[y0 + y, x0 + x]``
    at the ``written`` texels.

    shading, geometric, geometric_displaced : (3, h, w) float32; written : (h, w) bool
    frame_n : (3, h, w) float32 interpolated normals; frame_t : (4, h, w) float32 tangents and
    signs; frame_b : (3, h, w) float32 bitangents or (0, 0, 0) (then sign * cross(N, T))
    """
    h, w = written.shape
    per_vertex = frame_b.shape[0] > 0
    half = _F32(0.5)
    for y in range(h):
        for x in range(w):
            if not written[y, x]:
                continue
            dx, dy, dz = geometric_displaced[0, y, x], geometric_displaced[1, y, x], geometric_displaced[2, y, x]
            vx, vy, vz = _normalize((shading[0, y, x] + dx) - geometric[0, y, x],
                                    (shading[1, y, x] + dy) - geometric[1, y, x],
                                    (shading[2, y, x] + dz) - geometric[2, y, x], dx, dy, dz)
            if tangent_space:
                n0, n1, n2 = frame_n[0, y, x], frame_n[1, y, x], frame_n[2, y, x]
                t0, t1, t2 = frame_t[0, y, x], frame_t[1, y, x], frame_t[2, y, x]
                sign = _F32(-1) if frame_t[3, y, x] < 0 else _F32(1)
                if per_vertex:
                    b0, b1, b2 = frame_b[0, y, x], frame_b[1, y, x], frame_b[2, y, x]
                else:
                    c0, c1, c2 = _cross(n0, n1, n2, t0, t1, t2)
                    b0, b1, b2 = sign * c0, sign * c1, sign * c2
                vx, vy, vz = _to_tangent(vx, vy, vz, n0, n1, n2, t0, t1, t2, b0, b1, b2)
                if directx:
                    vy = -vy
            out[y0 + y, x0 + x, 0] = vx * half + half
            out[y0 + y, x0 + x, 1] = vy * half + half
            out[y0 + y, x0 + x, 2] = vz * half + half


@numba.njit(**_JIT)
def composite(mine, dense, r0, c0, position, offset, normal, triangle, winding, g_position, g_offset, g_normal,
              g_winding, origin, base, displaced, weight, wind, shading):
    """One island's box of a tile with ghost samples, as ``core.seams._island_fans`` builds it:
    its real texels (``mine``) and its ghost samples (``dense``: sample index or -1), positions
    relative to ``origin``, the displaced ones, coverage, windings and shading normals.

    mine, dense : (h, w) of the box at (r0, c0) of the tile's region; position, offset :
    (3, H, W) float64, normal : (3, H, W) float32, triangle : (H, W) intp (region arrays);
    winding : (t,) float32; g_* : the layer's samples ((k, 3) float64 / float32, (k,) float32)
    out: base, displaced (3, h, w) float64, weight (h, w) float32, wind (h - 2, w - 2) float32,
    shading (3, h - 2, w - 2) float32
    """
    h, w = mine.shape
    for y in range(h):
        for x in range(w):
            Y, X = y + r0, x + c0
            s = dense[y, x]
            inner = 0 < y < h - 1 and 0 < x < w - 1
            if mine[y, x]:
                weight[y, x] = 1
                for c in range(3):
                    b = position[c, Y, X] - origin[c]
                    base[c, y, x] = b
                    displaced[c, y, x] = b + offset[c, Y, X]
                    if inner:
                        shading[c, y - 1, x - 1] = normal[c, Y, X]
                if inner:
                    wind[y - 1, x - 1] = winding[triangle[Y, X]]
            elif s >= 0:
                weight[y, x] = 1
                for c in range(3):
                    b = g_position[s, c] - origin[c]
                    base[c, y, x] = b
                    displaced[c, y, x] = b + g_offset[s, c]
                    if inner:
                        shading[c, y - 1, x - 1] = g_normal[s, c]
                if inner:
                    wind[y - 1, x - 1] = g_winding[s]
            else:
                weight[y, x] = 0
                for c in range(3):
                    base[c, y, x] = 0.0 - origin[c]
                    displaced[c, y, x] = base[c, y, x] + 0.0
                    if inner:
                        shading[c, y - 1, x - 1] = 0
                if inner:
                    wind[y - 1, x - 1] = 0


@numba.njit(**_JIT)
def margin_sources(dy2, above, below, reach, wanted, index, sy, sx, d2):
    """``core.margin.nearest_sources`` after its column pass: for every uncovered texel (dy2 >= 1)
    that is ``wanted``, the nearest covered texel within ``reach``, with its ties broken as
    there (the nearer column, the left of two equally near, the row above); returns how many
    were found, written to the front of ``index`` (flat, ascending), ``sy``, ``sx`` and ``d2``."""
    h, w = dy2.shape
    cap = (reach + 1) * (reach + 1)
    count = 0
    # per row, how far each texel is from the nearest column with a covered texel within reach
    # (dy2 < cap): nearer columns cannot give a source, so the search starts there, and a texel
    # with none within reach (the map's empty space) is skipped at once
    near = np.empty(w, dtype=np.int64)
    far = np.int64(1) << 40
    for y in range(h):
        last = -far
        for x in range(w):
            if dy2[y, x] < cap:
                last = x
            near[x] = x - last
        last = far
        for x in range(w - 1, -1, -1):
            if dy2[y, x] < cap:
                last = x
            near[x] = min(near[x], last - x)
        for x in range(w):
            if dy2[y, x] < 1 or not wanted[y, x] or near[x] > reach:
                continue
            best = dy2[y, x]
            offset = 0
            for r in range(max(near[x], 1), reach + 1):
                if best <= r * r:
                    break  # no farther column can be nearer, and a tie keeps the nearer column
                for d in (-r, r):
                    column = x + d
                    value = (dy2[y, column] if 0 <= column < w else cap) + r * r
                    if value < best:
                        best, offset = value, d
            if best <= reach * reach:
                column = x + offset
                over, under = above[y, column], below[y, column]
                index[count] = y * w + x
                sy[count] = over if y - over <= under - y else under
                sx[count] = column
                d2[count] = best
                count += 1
    return count


@numba.njit(**_JIT)
def column_pass(covered, reach, above, below, dy2):
    """``core.margin._column_pass`` into (h, w) int32 ``above``, ``below`` and ``dy2``."""
    h, w = covered.shape
    far = np.int32(1 << 30)
    cap = np.int32(reach + 1)
    for x in range(w):
        last = -far
        for y in range(h):
            if covered[y, x]:
                last = np.int32(y)
            above[y, x] = last
        last = far
        for y in range(h - 1, -1, -1):
            if covered[y, x]:
                last = np.int32(y)
            below[y, x] = last
        for y in range(h):
            d = min(np.int32(y) - above[y, x], below[y, x] - np.int32(y), cap)
            dy2[y, x] = d * d


@numba.njit(**_JIT)
def copy_texels(target_y, target_x, source_y, source_x, m):
    """``m[target] = m[source]`` for (k,) texel lists of an (H, W, c) map (sources covered,
    targets not: no texel is both)."""
    for i in range(target_y.size):
        for c in range(m.shape[2]):
            m[target_y[i], target_x[i], c] = m[source_y[i], source_x[i], c]


# the smooth method's kernels live beside these, in their own module
from .surface import (  # noqa: E402, F401 - re-exported: the bake's kernels are this module
    corner_operators,
    displaced_curvature,
    face_operators,
    first_corners,
    followable,
    height_coefficients,
    mesh_edges,
    neighbour_differences,
    neighbour_means,
    neighbour_rates,
    normal_pairs,
    smooth_frames,
    smooth_normals,
    smooth_stencil,
    triangle_table,
    vertex_means,
)
