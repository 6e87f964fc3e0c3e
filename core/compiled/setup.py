"""The numba kernels of the compiled per-triangle set-up (imported by :mod:`core.compiled` with
:mod:`core.compiled.kernels`, only when numba is).

Each kernel gives exactly what its numpy counterpart gives, in the same order: the numpy code
sorts to group equal keys, the kernels hash them (open addressing, keys compared in full, so a
collision costs a probe, never a wrong group) into dense ids and group those by counting sorts,
which are stable like the numpy code's sorts where an output depends on the order (the numpy
code numbers vertex ids, :func:`core.weld.vertex_ids`, in order of first occurrence too).
:func:`near_roots` joins the points within a tolerance (:mod:`core.weld`).
"""

import numba
import numpy as np

from ..fixed import HALF, MAX_TEXEL_COORD, ONE

_JIT = {"nogil": True, "cache": True, "boundscheck": False, "error_model": "numpy"}
_NEXT = (1, 2, 0)
_PREV = (2, 0, 1)
_M1 = np.int64(-7046029254386353131)
_M2 = np.int64(-4417276706812531889)
_M3 = np.int64(1609587929392839161)


@numba.njit(inline="always")
def _slot(a, b, c, mask):
    h = a * _M1 ^ b * _M2 ^ c * _M3
    return (h ^ (h >> 29) ^ (h >> 47)) & mask


@numba.njit(**_JIT)
def _empty_table(size):
    """A hash table of ``size`` slots: rows (key, key, key, id), id -1 where empty."""
    table = np.empty((size, 4), np.int64)
    table[:, 3] = -1
    return table


@numba.njit(**_JIT)
def _grown(table, size):
    """The entries of ``table`` in an empty table of ``size`` slots."""
    mask = size - 1
    out = _empty_table(size)
    for old in range(table.shape[0]):
        if table[old, 3] >= 0:
            h = _slot(table[old, 0], table[old, 1], table[old, 2], mask)
            while out[h, 3] >= 0:
                h = (h + 1) & mask
            out[h] = table[old]
    return out


@numba.njit(**_JIT)
def _distinct(rows):
    """Distinct rows of an (n, 2) or (n, 3) int64 array: (the (n,) id of each row's distinct value,
    numbered in order of first occurrence; the (u,) row of each distinct value's first
    occurrence). The table of distinct values (each slot its key and id: one memory line per
    probe) grows as they come, kept at most half full, so that it stays small for a mesh's
    corners (each vertex's repeated)."""
    n = rows.shape[0]
    size = 1024
    table = _empty_table(size)
    ids = np.empty(n, np.int64)
    first = np.empty(n, np.int64)
    three = rows.shape[1] == 3
    u = 0
    for i in range(n):
        a, b, c = rows[i, 0], rows[i, 1], rows[i, 2] if three else 0
        mask = size - 1
        h = _slot(a, b, c, mask)
        while True:
            d = table[h, 3]
            if d < 0:
                table[h, 0], table[h, 1], table[h, 2], table[h, 3] = a, b, c, u
                first[u] = i
                ids[i] = u
                u += 1
                if 2 * u > size:
                    size *= 4
                    table = _grown(table, size)
                break
            if table[h, 0] == a and table[h, 1] == b and table[h, 2] == c:
                ids[i] = d
                break
            h = (h + 1) & mask
    return ids, first[:u]


@numba.njit(**_JIT)
def distinct_rows(bits):
    """Distinct rows of an (n, 3) int64 array (the float64 bits of positions): see
    :func:`_distinct`."""
    return _distinct(bits)


@numba.njit(**_JIT)
def vertex_rows(bits, index, count):
    """:func:`distinct_rows` of (n, 3) int64 rows whose equal ``index`` ((n,) int64 in
    [0, count), the corners' mesh vertices) mark equal rows: a row hashed per vertex, not per
    corner, the vertices taken in order of their first corner, so that the ids are
    distinct_rows' own. Empty when two rows of one index differ (the index does not describe
    the rows)."""
    n = bits.shape[0]
    first = np.full(count, -1, np.int64)
    order = np.empty(count, np.int64)  # the vertices by first corner
    u = 0
    for i in range(n):
        v = index[i]
        f = first[v]
        if f < 0:
            first[v] = i
            order[u] = v
            u += 1
        elif bits[i, 0] != bits[f, 0] or bits[i, 1] != bits[f, 1] or bits[i, 2] != bits[f, 2]:
            return np.empty(0, np.int64)
    rows = np.empty((u, 3), np.int64)
    for j in range(u):
        f = first[order[j]]
        rows[j, 0], rows[j, 1], rows[j, 2] = bits[f, 0], bits[f, 1], bits[f, 2]
    ids_of, _ = _distinct(rows)
    for j in range(u):
        first[order[j]] = ids_of[j]
    ids = np.empty(n, np.int64)
    for i in range(n):
        ids[i] = first[index[i]]
    return ids


@numba.njit(**_JIT)
def _sort_by(key, count, order):
    """``order`` (entries) stably sorted by ``key[entry]`` (ints in [0, count)): a counting
    sort."""
    start = np.zeros(count + 1, np.int64)
    for e in order:
        start[key[e] + 1] += 1
    for b in range(count):
        start[b + 1] += start[b]
    out = np.empty(order.size, np.int64)
    for e in order:
        out[start[key[e]]] = e
        start[key[e]] += 1
    return out


@numba.njit(**_JIT)
def _grouped(entries, lo, hi, count):
    """The entries sorted by (lo, hi) (``lo`` ints in [0, count), ``hi`` any int64), equal pairs
    in the order they had: a counting sort by lo, then each bucket sorted by hi (insertion sort
    for the few entries a bucket has on any sane mesh, merge sort for more). Returns the sorted
    entries, their hi keys and where each bucket of lo starts ((count + 1,))."""
    n = entries.size
    start = np.zeros(count + 1, np.int64)
    for e in entries:
        start[lo[e] + 1] += 1
    for b in range(count):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    key = np.empty(n, np.int64)
    for e in entries:
        at = fill[lo[e]]
        order[at], key[at] = e, hi[e]
        fill[lo[e]] = at + 1
    for b in range(count):
        s0, s1 = start[b], start[b + 1]
        if s1 - s0 > 32:
            idx = np.argsort(key[s0:s1], kind="mergesort")
            order[s0:s1], key[s0:s1] = order[s0:s1][idx], key[s0:s1][idx]
        else:
            for x in range(s0 + 1, s1):
                e, k = order[x], key[x]
                y = x - 1
                while y >= s0 and key[y] > k:
                    order[y + 1], key[y + 1] = order[y], key[y]
                    y -= 1
                order[y + 1], key[y + 1] = e, k
    return order, key, start


@numba.njit(**_JIT)
def edge_pairs(vertex, neighbour, edge):
    """:func:`core.seams.mesh_adjacency`'s matching: edges of triangles with three distinct
    vertex ids ((t, 3) int64, dense from 0) met by exactly two such edges are paired; fills
    ``neighbour`` and ``edge`` ((t, 3) int64, -1 filled)."""
    t = vertex.shape[0]
    lo = np.empty(3 * t, np.int64)
    hi = np.empty(3 * t, np.int64)
    proper = np.empty(3 * t, np.int64)
    n = count = 0
    for i in range(t):
        v0, v1, v2 = vertex[i, 0], vertex[i, 1], vertex[i, 2]
        count = max(count, v0 + 1, v1 + 1, v2 + 1)
        if v0 == v1 or v1 == v2 or v0 == v2:
            continue
        for k in range(3):
            a, b = vertex[i, _NEXT[k]], vertex[i, _PREV[k]]
            lo[3 * i + k], hi[3 * i + k] = min(a, b), max(a, b)
            proper[n] = 3 * i + k
            n += 1
    order, key, start = _grouped(proper[:n], lo, hi, count)
    for b in range(count):
        x = start[b]
        while x < start[b + 1]:
            y = x + 1
            while y < start[b + 1] and key[y] == key[x]:
                y += 1
            if y - x == 2:
                e1, e2 = order[x], order[x + 1]
                neighbour[e1 // 3, e1 % 3], edge[e1 // 3, e1 % 3] = e2 // 3, e2 % 3
                neighbour[e2 // 3, e2 % 3], edge[e2 // 3, e2 % 3] = e1 // 3, e1 % 3
            x = y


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
def point_ids(fixed):
    """Dense ids of the snapped UV points of (t, 3, 2) int64 corners: ((3 t,) int64 per corner,
    the number of distinct points); equal points, equal ids."""
    ids, first = _distinct(fixed.reshape(-1, 2))
    return ids, first.size


@numba.njit(inline="always")
def _root(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@numba.njit(**_JIT)
def island_labels(point, count, area2):
    """:func:`core.raster.uv_islands` of the corners' UV point ids (``point_ids``): (t,) int32,
    the smallest triangle of each set of triangles connected by shared UV edges; and the (3 t,)
    bool UV-border edges (3 triangle + edge, edge k between corners k + 1 and k + 2) of
    :func:`core.seams._border_neighbours`: the edges of triangles with UV area (``area2``) whose
    two snapped points no other such edge of the island has."""
    t = point.size // 3
    parent = np.arange(t)
    lo = np.empty(3 * t, np.int64)
    hi = np.empty(3 * t, np.int64)
    for i in range(t):
        for k in range(3):
            a, b = point[3 * i + _NEXT[k]], point[3 * i + _PREV[k]]
            lo[3 * i + k], hi[3 * i + k] = min(a, b), max(a, b)
    order, key, start = _grouped(np.arange(3 * t), lo, hi, count)
    for g in range(count):
        x = start[g]
        while x < start[g + 1]:
            first = order[x]
            y = x + 1
            while y < start[g + 1] and key[y] == key[x]:
                # union, the smaller root the root: a root is its set's smallest triangle
                ra, rb = _root(parent, first // 3), _root(parent, order[y] // 3)
                if ra < rb:
                    parent[rb] = ra
                elif rb < ra:
                    parent[ra] = rb
                y += 1
            x = y
    labels = np.empty(t, np.int32)
    for i in range(t):
        labels[i] = _root(parent, i)
    return labels, _borders(order, key, start, labels, area2)


@numba.njit(**_JIT)
def _borders(order, key, start, labels, area2):
    """:func:`island_labels`' border edges, from its edges grouped by UV edge."""
    border = np.zeros(order.size, np.bool_)
    for g in range(start.size - 1):
        x = start[g]
        while x < start[g + 1]:
            y = x + 1
            while y < start[g + 1] and key[y] == key[x]:
                y += 1
            # the run's edges of faces with UV area, by island: those alone in theirs are borders
            if y - x == 1:
                border[order[x]] = area2[order[x] // 3] != 0
            elif y - x == 2:
                e1, e2 = order[x], order[x + 1]
                a1, a2 = area2[e1 // 3] != 0, area2[e2 // 3] != 0
                other_island = labels[e1 // 3] != labels[e2 // 3]
                border[e1] = a1 and (not a2 or other_island)
                border[e2] = a2 and (not a1 or other_island)
            else:
                own = np.empty(y - x, np.int64)
                m = 0
                for z in range(x, y):
                    if area2[order[z] // 3] != 0:
                        own[m] = labels[order[z] // 3]
                        m += 1
                ranked = np.sort(own[:m])
                for z in range(x, y):
                    e = order[z]
                    if area2[e // 3] != 0:
                        at = np.searchsorted(ranked, labels[e // 3])
                        border[e] = at + 1 >= m or ranked[at + 1] != ranked[at]
            x = y
    return border


@numba.njit(**_JIT)
def end_partners(edges, point, count, islands):
    """:func:`core.seams._border_neighbours`' grouping of the ends of the m UV-border edges
    (flat indices, ascending; :func:`island_labels`) by the corners' UV point ids: the (2m,)
    partner of each end (first ends then second ends: the next end, in that order, at the same
    point of the same island, cyclically; -1 when it is the only one)."""
    m, t = edges.size, islands.size
    end_point = np.empty(2 * m, np.int64)
    end_label = np.empty(2 * m, np.int64)
    for j in range(m):
        e = edges[j]
        i, k = e // 3, e % 3
        end_point[j], end_point[m + j] = point[3 * i + _NEXT[k]], point[3 * i + _PREV[k]]
        end_label[j] = end_label[m + j] = islands[i]
    order = _sort_by(end_label, t, _sort_by(end_point, count, np.arange(2 * m)))
    other = np.full(2 * m, -1, np.int64)
    x = 0
    while x < 2 * m:
        j = order[x]
        y = x + 1
        while y < 2 * m and end_point[order[y]] == end_point[j] and end_label[order[y]] == end_label[j]:
            other[order[y - 1]] = order[y]
            y += 1
        if y - x > 1:
            other[order[y - 1]] = j
        x = y
    return other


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
                fixed[i, c, d] = np.int64(np.rint((s[c, d] if sane else 0.0) * ONE))
        ax, ay = fixed[i, 0, 0], fixed[i, 0, 1]
        bx, by = fixed[i, 1, 0], fixed[i, 1, 1]
        cx, cy = fixed[i, 2, 0], fixed[i, 2, 1]
        a2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax) if sane else 0
        area2[i] = a2
        winding[i] = -1.0 if a2 < 0 else 1.0
        lox, hix = min(ax, bx, cx), max(ax, bx, cx)
        loy, hiy = min(ay, by, cy), max(ay, by, cy)
        x0 = -((-(lox - HALF)) // ONE)
        x1 = (hix - HALF) // ONE
        y0 = -((-(loy - HALF)) // ONE)
        y1 = (hiy - HALF) // ONE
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
def box_spans(box, ids):
    """(the (n,) int64 larger side in texels of the boxes of triangles ``ids``, the smallest
    first column or row of them)."""
    span = np.empty(ids.size, np.int64)
    lowest = 0
    for j in range(ids.size):
        t = ids[j]
        span[j] = max(box[t, 1] - box[t, 0], box[t, 3] - box[t, 2]) + 1
        lowest = min(lowest, box[t, 0], box[t, 2])
    return span, lowest


@numba.njit(**_JIT)
def cell_triangles(box, ids, cell):
    """:class:`core.seams.CoverageLocator`'s tables: (cells, triangles, columns), every (grid
    cell of ``cell`` texels, triangle) pair of the boxes of ``ids`` sorted by cell (stable:
    triangles in the order of ``ids`` within a cell), and the grid's columns (the last box's
    column + 1). Boxes must not be left of or below texel 0."""
    n = ids.size
    cells_of = np.empty((n, 4), np.int64)  # the first and last cell column and row
    columns = 1
    for j in range(n):
        t = ids[j]
        for d in range(4):
            cells_of[j, d] = box[t, d] // cell
        columns = max(columns, cells_of[j, 1] + 1)
    top = 0
    total = 0
    for j in range(n):
        top = max(top, cells_of[j, 3] * columns + cells_of[j, 1])
        total += (cells_of[j, 1] - cells_of[j, 0] + 1) * (cells_of[j, 3] - cells_of[j, 2] + 1)
    start = np.zeros(top + 2, np.int64)
    for j in range(n):
        for r in range(cells_of[j, 2], cells_of[j, 3] + 1):
            for c in range(cells_of[j, 0], cells_of[j, 1] + 1):
                start[r * columns + c + 1] += 1
    for i in range(top + 1):
        start[i + 1] += start[i]
    cells = np.empty(total, np.int64)
    triangles = np.empty(total, np.int64)
    for j in range(n):
        for r in range(cells_of[j, 2], cells_of[j, 3] + 1):
            for c in range(cells_of[j, 0], cells_of[j, 1] + 1):
                k = r * columns + c
                at = start[k]
                cells[at], triangles[at] = k, ids[j]
                start[k] = at + 1
    return cells, triangles, columns


@numba.njit(inline="always")
def _bin(v, size, top):
    return min(max(v // size, 0), top)


@numba.njit(**_JIT)
def region_triangles(start, triangles, column, box, size, columns, rows, x0, y0, x1, y1, ordered):
    """:func:`core.raster.region_triangles` from :class:`core.raster.TriangleBins`' tables
    (``start``, ``triangles``, ``column``, of bins of ``size`` texels): (k,) int64, the
    triangles whose texel box meets the texels ``x0 <= x < x1``, ``y0 <= y < y1`` (a
    non-empty region), each counted in the first of its bins the region meets; ascending if
    ``ordered``, else bin after bin (ascending within each)."""
    cx0, cx1 = _bin(x0, size, columns - 1), _bin(x1 - 1, size, columns - 1)
    cy0, cy1 = _bin(y0, size, rows - 1), _bin(y1 - 1, size, rows - 1)
    total = 0
    for by in range(cy0, cy1 + 1):
        total += start[by * columns + cx1 + 1] - start[by * columns + cx0]
    out = np.empty(total, np.int64)
    n = 0
    for by in range(cy0, cy1 + 1):
        for at in range(start[by * columns + cx0], start[by * columns + cx1 + 1]):
            t = triangles[at]
            if (max(_bin(box[t, 0], size, columns - 1), cx0) == column[at]
                    and max(_bin(box[t, 2], size, rows - 1), cy0) == by
                    and box[t, 0] < x1 and box[t, 1] >= x0 and box[t, 2] < y1 and box[t, 3] >= y0):
                out[n] = t
                n += 1
    out = out[:n]
    if ordered and (cy0 != cy1 or cx0 != cx1):
        out.sort()
    return out


@numba.njit(**_JIT)
def surface_areas(positions):
    """:func:`core.seams.surface_areas` of (t, 3, 3) float64 positions, in its operations'
    order."""
    t = positions.shape[0]
    out = np.empty(t)
    for i in range(t):
        ax, ay, az = positions[i, 1, 0] - positions[i, 0, 0], positions[i, 1, 1] - positions[i, 0, 1], \
            positions[i, 1, 2] - positions[i, 0, 2]
        bx, by, bz = positions[i, 2, 0] - positions[i, 0, 0], positions[i, 2, 1] - positions[i, 0, 1], \
            positions[i, 2, 2] - positions[i, 0, 2]
        cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        out[i] = 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)
    return out


_M4 = np.int64(-8796714831421723037)


@numba.njit(inline="always")
def _cell_slot(g, a, b, c, mask):
    h = g * _M1 ^ a * _M2 ^ b * _M3 ^ c * _M4
    return (h ^ (h >> 29) ^ (h >> 47)) & mask


@numba.njit(**_JIT)
def _near_cells(values, lo, cell, tol):
    """Each row's cell ((n, 3) int64) and the neighbouring cell to search along each axis ((n, 3)
    int8: -1 within ``tol`` of the lower border, +1 of the upper one, 0 none):
    :func:`core.weld._cells`."""
    n = values.shape[0]
    q = np.empty((n, 3), np.int64)
    step = np.empty((n, 3), np.int8)
    edge = tol / cell
    for i in range(n):
        for k in range(3):
            r = (values[i, k] - lo[k]) / cell
            f = np.floor(r)
            q[i, k] = np.int64(f)
            frac = r - f
            step[i, k] = -1 if frac <= edge else (1 if frac >= 1.0 - edge else 0)
    return q, step


@numba.njit(inline="always")
def _cell_head(table, q, group, g, a, b, c, mask):
    """The slot of cell (g, a, b, c) in ``table`` (its last row), or the empty slot it would take."""
    h = _cell_slot(g, a, b, c, mask)
    while True:
        j = table[h]
        if j < 0 or (group[j] == g and q[j, 0] == a and q[j, 1] == b and q[j, 2] == c):
            return h
        h = (h + 1) & mask


@numba.njit(**_JIT)
def _cell_lists(q, group):
    """The rows by cell: a hash table (a slot per cell, its last row, -1 where empty; size a
    power of two at least twice the rows) and, per row, the row of its cell before it (-1)."""
    n = q.shape[0]
    size = 1024
    while size < 2 * n:
        size *= 2
    table = np.full(size, -1, np.int32)
    following = np.full(n, -1, np.int32)
    for i in range(n):
        h = _cell_head(table, q, group, group[i], q[i, 0], q[i, 1], q[i, 2], size - 1)
        following[i] = table[h]
        table[h] = i
    return table, following


@numba.njit(**_JIT)
def near_roots(values, group, lo, cell, tol):
    """:func:`core.weld.near_roots_numpy`, the same (n,) int64 array: for each row of ``values``
    ((n, 3) float64) the smallest index of the rows joined to it by chains of near pairs (the
    same ``group``, every coordinate within ``tol``), found in the row's own cell (of width
    ``cell`` from ``lo``) and the neighbouring cells across the borders it lies within ``tol``
    of. The cells are hashed (:func:`_cell_lists`), the components joined by union, the smaller
    root the root."""
    n = values.shape[0]
    q, step = _near_cells(values, lo, cell, tol)
    table, following = _cell_lists(q, group)
    mask = table.size - 1
    parent = np.arange(n)
    for i in range(n):
        for d in range(8):
            if (d & 1 and step[i, 0] == 0) or (d & 2 and step[i, 1] == 0) or (d & 4 and step[i, 2] == 0):
                continue  # not near that border
            if d == 0:
                j = following[i]  # the rows of its cell before it (each pair once)
            else:
                a = q[i, 0] + (step[i, 0] if d & 1 else 0)
                b = q[i, 1] + (step[i, 1] if d & 2 else 0)
                c = q[i, 2] + (step[i, 2] if d & 4 else 0)
                j = table[_cell_head(table, q, group, group[i], a, b, c, mask)]
            while j >= 0:
                if (abs(values[i, 0] - values[j, 0]) <= tol and abs(values[i, 1] - values[j, 1]) <= tol
                        and abs(values[i, 2] - values[j, 2]) <= tol):
                    ra, rb = _root(parent, i), _root(parent, j)
                    if ra < rb:
                        parent[rb] = ra
                    elif rb < ra:
                        parent[ra] = rb
                j = following[j]
    roots = np.empty(n, np.int64)
    for i in range(n):
        roots[i] = _root(parent, i)
    return roots
