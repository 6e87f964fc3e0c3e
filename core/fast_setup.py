"""The numba kernels of the compiled per-triangle set-up (imported by :mod:`core.accel` with
:mod:`core.fast_kernels`, only when numba is).

Each kernel gives exactly what its numpy counterpart gives, in the same order: the numpy code
sorts to group equal keys, the kernels hash them (open addressing, keys compared in full, so a
collision costs a probe, never a wrong group) and keep the sorted code's order where an output
depends on it (ranks by the numpy code's own sort of the few distinct keys, counting sorts for
stable sorts of small integers).
"""

import numba
import numpy as np

from .raster import _HALF, _ONE, MAX_TEXEL_COORD

_JIT = {"nogil": True, "cache": True, "boundscheck": False, "error_model": "numpy"}
_NEXT = (1, 2, 0)
_PREV = (2, 0, 1)
_M1 = np.int64(-7046029254386353131)
_M2 = np.int64(-4417276706812531889)
_M3 = np.int64(1609587929392839161)


@numba.njit(inline="always")
def _table_size(n):
    size = 16
    while size < 2 * n:
        size <<= 1
    return size


@numba.njit(inline="always")
def _slot(a, b, c, mask):
    h = a * _M1 ^ b * _M2 ^ c * _M3
    return (h ^ (h >> 29) ^ (h >> 47)) & mask


@numba.njit(**_JIT)
def distinct_rows(bits):
    """Distinct rows of an (n, 3) int64 array: (the (n,) index of each row's distinct value,
    numbered in order of first occurrence; the (u,) row of each distinct value's first
    occurrence)."""
    n = bits.shape[0]
    size = _table_size(n)
    mask = size - 1
    table = np.full(size, -1, np.int64)
    ids = np.empty(n, np.int64)
    first = np.empty(n, np.int64)
    u = 0
    for i in range(n):
        a, b, c = bits[i, 0], bits[i, 1], bits[i, 2]
        h = _slot(a, b, c, mask)
        while True:
            j = table[h]
            if j < 0:
                table[h] = i
                first[u] = i
                ids[i] = u
                u += 1
                break
            if bits[j, 0] == a and bits[j, 1] == b and bits[j, 2] == c:
                ids[i] = ids[j]
                break
            h = (h + 1) & mask
    return ids, first[:u]


@numba.njit(**_JIT)
def edge_pairs(vertex, neighbour, edge):
    """:func:`core.seams.mesh_adjacency`'s matching: edges of triangles with three distinct
    vertex ids (t, 3) int64 met by exactly two such edges are paired; fills ``neighbour`` and
    ``edge`` ((t, 3) int64, -1 filled)."""
    t = vertex.shape[0]
    size = _table_size(3 * t)
    mask = size - 1
    lo_key = np.empty(size, np.int64)
    hi_key = np.empty(size, np.int64)
    one = np.full(size, -1, np.int64)
    two = np.full(size, -1, np.int64)
    count = np.zeros(size, np.int64)
    for i in range(t):
        v0, v1, v2 = vertex[i, 0], vertex[i, 1], vertex[i, 2]
        if v0 == v1 or v1 == v2 or v0 == v2:
            continue
        for k in range(3):
            a, b = vertex[i, _NEXT[k]], vertex[i, _PREV[k]]
            lo, hi = min(a, b), max(a, b)
            h = _slot(lo, hi, 0, mask)
            while True:
                if count[h] == 0:
                    lo_key[h], hi_key[h], one[h], count[h] = lo, hi, 3 * i + k, 1
                    break
                if lo_key[h] == lo and hi_key[h] == hi:
                    count[h] += 1
                    if count[h] == 2:
                        two[h] = 3 * i + k
                    break
                h = (h + 1) & mask
    for h in range(size):
        if count[h] == 2:
            e1, e2 = one[h], two[h]
            neighbour[e1 // 3, e1 % 3], edge[e1 // 3, e1 % 3] = e2 // 3, e2 % 3
            neighbour[e2 // 3, e2 % 3], edge[e2 // 3, e2 % 3] = e1 // 3, e1 % 3


@numba.njit(**_JIT)
def edge_flags(neighbour, edge, vertex, fixed, area2, islands, seam, half):
    """:func:`core.seams.seam_edges` and :func:`core.seams.half_seams` as (t, 3) bool arrays
    ``seam`` and ``half`` (filled here; edges without a face across stay False)."""
    t = neighbour.shape[0]
    for i in range(t):
        for k in range(3):
            seam[i, k] = False
            half[i, k] = False
            other = neighbour[i, k]
            if other < 0:
                continue
            oe = edge[i, k]
            first, second = _NEXT[oe], _PREV[oe]
            n, p = _NEXT[k], _PREV[k]
            if vertex[other, first] == vertex[i, n]:
                a, b = first, second
            else:
                a, b = second, first
            same_a = fixed[i, n, 0] == fixed[other, a, 0] and fixed[i, n, 1] == fixed[other, a, 1]
            same_b = fixed[i, p, 0] == fixed[other, b, 0] and fixed[i, p, 1] == fixed[other, b, 1]
            half[i, k] = same_a != same_b
            ok = area2[i] != 0 and area2[other] != 0
            seam[i, k] = ok and (islands[i] != islands[other] or not (same_a and same_b))


@numba.njit(inline="always")
def _point_key(fixed, i, c):
    return ((fixed[i, c, 0] + (1 << 29)) << 30) | (fixed[i, c, 1] + (1 << 29))


@numba.njit(**_JIT)
def island_labels(fixed):
    """:func:`core.raster.uv_islands`: (t,) int32, the smallest triangle of each set of
    triangles connected by shared UV edges (the same two snapped points)."""
    t = fixed.shape[0]
    parent = np.arange(t)
    size = _table_size(3 * t)
    mask = size - 1
    lo_key = np.empty(size, np.int64)
    hi_key = np.empty(size, np.int64)
    owner = np.full(size, -1, np.int64)
    for i in range(t):
        for k in range(3):
            a, b = _point_key(fixed, i, k), _point_key(fixed, i, _NEXT[k])
            lo, hi = min(a, b), max(a, b)
            h = _slot(lo, hi, 0, mask)
            while True:
                j = owner[h]
                if j < 0:
                    lo_key[h], hi_key[h], owner[h] = lo, hi, i
                    break
                if lo_key[h] == lo and hi_key[h] == hi:
                    # union, the smaller root the root: a root is its set's smallest triangle
                    ra = i
                    while parent[ra] != ra:
                        parent[ra] = parent[parent[ra]]
                        ra = parent[ra]
                    rb = j
                    while parent[rb] != rb:
                        parent[rb] = parent[parent[rb]]
                        rb = parent[rb]
                    if ra < rb:
                        parent[rb] = ra
                    elif rb < ra:
                        parent[ra] = rb
                    break
                h = (h + 1) & mask
    labels = np.empty(t, np.int32)
    for i in range(t):
        r = i
        while parent[r] != r:
            r = parent[r]
        labels[i] = r
    return labels


@numba.njit(**_JIT)
def border_partners(fixed, area2, islands):
    """:func:`core.seams._border_neighbours`' grouping. Returns the flat indices (3 triangle +
    edge, ascending) of the n UV-border edges (edges of triangles with UV area whose two snapped
    points no other such edge of the island has) and the (2n,) partner of each of their ends
    (first ends then second ends: the next end, in that order, at the same point of the same
    island, cyclically; -1 when it is the only one)."""
    t = fixed.shape[0]
    size = _table_size(3 * t)
    mask = size - 1
    k0 = np.empty(size, np.int64)
    k1 = np.empty(size, np.int64)
    k2 = np.empty(size, np.int64)
    count = np.zeros(size, np.int64)
    slot = np.full(3 * t, -1, np.int64)
    for i in range(t):
        if area2[i] == 0:
            continue
        label = np.int64(islands[i])
        for k in range(3):
            pa, pb = _point_key(fixed, i, _NEXT[k]), _point_key(fixed, i, _PREV[k])
            hi, lo = max(pa, pb), min(pa, pb)
            h = _slot(hi, lo, label, mask)
            while True:
                if count[h] == 0:
                    k0[h], k1[h], k2[h], count[h] = hi, lo, label, 1
                    break
                if k0[h] == hi and k1[h] == lo and k2[h] == label:
                    count[h] += 1
                    break
                h = (h + 1) & mask
            slot[3 * i + k] = h
    n = 0
    for e in range(3 * t):
        if slot[e] >= 0 and count[slot[e]] == 1:
            n += 1
    border = np.empty(n, np.int64)
    n = 0
    for e in range(3 * t):
        if slot[e] >= 0 and count[slot[e]] == 1:
            border[n] = e
            n += 1
    # the ends: (point, island) groups, each end linked to the next of its group
    size = _table_size(2 * n)
    mask = size - 1
    point = np.empty(size, np.int64)
    label_of = np.empty(size, np.int64)
    head = np.full(size, -1, np.int64)
    tail = np.full(size, -1, np.int64)
    other = np.full(2 * n, -1, np.int64)
    for j in range(2 * n):
        e = border[j % n]
        i, k = e // 3, e % 3
        p = _point_key(fixed, i, _NEXT[k]) if j < n else _point_key(fixed, i, _PREV[k])
        label = np.int64(islands[i])
        h = _slot(p, label, 0, mask)
        while True:
            if head[h] < 0:
                point[h], label_of[h], head[h], tail[h] = p, label, j, j
                break
            if point[h] == p and label_of[h] == label:
                other[tail[h]] = j
                tail[h] = j
                break
            h = (h + 1) & mask
    for h in range(size):
        if head[h] >= 0 and head[h] != tail[h]:
            other[tail[h]] = head[h]
    return border, other


@numba.njit(**_JIT)
def raster_setup(uvs, width, height, clip, fixed, area2, winding, box, coef, unbias, oriented):
    """:class:`core.raster.RasterSetup`'s per-triangle arrays of (t, 3, 2) float64 UVs, into
    the given outputs (shapes and dtypes as its attributes). Returns the number of triangles
    with a texel."""
    t = uvs.shape[0]
    w, h = np.float64(width), np.float64(height)
    active = 0
    s = np.empty((3, 2))
    for i in range(t):
        sane = True
        for c in range(3):
            s[c, 0] = uvs[i, c, 0] * w
            s[c, 1] = uvs[i, c, 1] * h
            for d in range(2):
                if not (np.isfinite(s[c, d]) and abs(s[c, d]) < MAX_TEXEL_COORD):
                    sane = False
        for c in range(3):
            for d in range(2):
                fixed[i, c, d] = np.int64(np.rint((s[c, d] if sane else 0.0) * _ONE))
        ax, ay = fixed[i, 0, 0], fixed[i, 0, 1]
        bx, by = fixed[i, 1, 0], fixed[i, 1, 1]
        cx, cy = fixed[i, 2, 0], fixed[i, 2, 1]
        a2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax) if sane else 0
        area2[i] = a2
        winding[i] = -1.0 if a2 < 0 else 1.0
        lox, hix = min(ax, bx, cx), max(ax, bx, cx)
        loy, hiy = min(ay, by, cy), max(ay, by, cy)
        x0 = -((-(lox - _HALF)) // _ONE)
        x1 = (hix - _HALF) // _ONE
        y0 = -((-(loy - _HALF)) // _ONE)
        y1 = (hiy - _HALF) // _ONE
        if clip:
            x0, y0 = max(x0, 0), max(y0, 0)
            x1, y1 = min(x1, width - 1), min(y1, height - 1)
        if a2 == 0:
            x1 = x0 - 1
        box[i, 0], box[i, 1], box[i, 2], box[i, 3] = x0, x1, y0, y1
        if x1 >= x0 and y1 >= y0:
            active += 1
        sign = -1 if a2 < 0 else 1
        for e in range(3):
            s_, e_ = _NEXT[e], _PREV[e]
            sx, sy = fixed[i, s_, 0], fixed[i, s_, 1]
            dx, dy = (fixed[i, e_, 0] - sx) * sign, (fixed[i, e_, 1] - sy) * sign
            own = dy < 0 or (dy == 0 and dx > 0)
            coef[e, i, 0] = -dy
            coef[e, i, 1] = dx
            unbias[e, i] = 0 if own else 1
            coef[e, i, 2] = dy * sx - dx * sy - unbias[e, i]
        oriented[i] = a2 * sign
    return active


@numba.njit(**_JIT)
def active_triangles(box, count):
    """(count,) int64: the triangles whose box (t, 4) holds a texel, ascending."""
    out = np.empty(count, np.int64)
    n = 0
    for i in range(box.shape[0]):
        if box[i, 1] >= box[i, 0] and box[i, 3] >= box[i, 2]:
            out[n] = i
            n += 1
    return out


@numba.njit(**_JIT)
def bin_triangles(box, active, size, columns, rows):
    """:class:`core.raster.TriangleBins`' tables: (start, triangles, column) of the bins of
    ``size`` texels the boxes of ``active`` triangles meet (boxes beyond the map in the
    border's bins), triangles ascending within a bin."""
    nbins = columns * rows
    start = np.zeros(nbins + 1, np.int64)
    b = np.empty((active.size, 4), np.int64)
    for j in range(active.size):
        t = active[j]
        for d in range(4):
            v = box[t, d] // size
            top = columns - 1 if d < 2 else rows - 1
            b[j, d] = min(max(v, 0), top)
        for by in range(b[j, 2], b[j, 3] + 1):
            for bx in range(b[j, 0], b[j, 1] + 1):
                start[by * columns + bx + 1] += 1
    for i in range(nbins):
        start[i + 1] += start[i]
    fill = start[:-1].copy()
    triangles = np.empty(start[nbins], np.int64)
    column = np.empty(start[nbins], np.int64)
    for j in range(active.size):
        for by in range(b[j, 2], b[j, 3] + 1):
            for bx in range(b[j, 0], b[j, 1] + 1):
                at = fill[by * columns + bx]
                triangles[at], column[at] = active[j], bx
                fill[by * columns + bx] = at + 1
    return start, triangles, column


@numba.njit(**_JIT)
def cell_triangles(box, ids, cell, columns):
    """:class:`core.seams.CoverageLocator`'s tables: (cells, triangles), every (grid cell of
    ``cell`` texels, triangle) pair of the boxes of ``ids`` sorted by cell (stable: triangles in
    the order of ``ids`` within a cell). Cells must be >= 0."""
    top = 0
    total = 0
    for j in range(ids.size):
        t = ids[j]
        c1, r1 = box[t, 1] // cell, box[t, 3] // cell
        top = max(top, r1 * columns + c1)
        total += (c1 - box[t, 0] // cell + 1) * (r1 - box[t, 2] // cell + 1)
    start = np.zeros(top + 2, np.int64)
    for j in range(ids.size):
        t = ids[j]
        for r in range(box[t, 2] // cell, box[t, 3] // cell + 1):
            for c in range(box[t, 0] // cell, box[t, 1] // cell + 1):
                start[r * columns + c + 1] += 1
    for i in range(top + 1):
        start[i + 1] += start[i]
    cells = np.empty(total, np.int64)
    triangles = np.empty(total, np.int64)
    for j in range(ids.size):
        t = ids[j]
        for r in range(box[t, 2] // cell, box[t, 3] // cell + 1):
            for c in range(box[t, 0] // cell, box[t, 1] // cell + 1):
                k = r * columns + c
                at = start[k]
                cells[at], triangles[at] = k, t
                start[k] = at + 1
    return cells, triangles


@numba.njit(**_JIT)
def transpose_corners(corners, out):
    """out[k, c, t] = corners[t, k, c] (cast to out's dtype)."""
    t, n, m = corners.shape
    for i in range(t):
        for k in range(n):
            for c in range(m):
                out[k, c, i] = corners[i, k, c]
