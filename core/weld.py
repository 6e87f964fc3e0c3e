"""Points that are one within a tolerance: the vertex ids of the seam matching and the smooth
method's welding.

Two rows of an (n, 3) float64 array are *near* when they are in the same group and every
coordinate differs by at most the tolerance; the rows are one when a chain of near pairs joins
them (the connected components of the near pairs: a partition that does not depend on the
rows' order). Near pairs are found on a grid of cells ``CELL_WIDTH`` tolerances wide: a row's
near rows lie in its own cell or, along an axis on which it lies within the tolerance of its
cell's border, in the neighbouring cell across that border; so a row searches its own cell and
the (usually no) neighbours it is that close to. :func:`near_roots` gives, for each row, the
smallest index of its component; the compiled set-up (``core.compiled.setup.near_roots``, by
hashing the cells) gives the same array as the numpy code here (by sorting them): both test the
same candidates with the same arithmetic (a pair apart by the tolerance itself, to within a
rounding of the cell coordinates, may go unfound: alike on both paths).

The vertex ids of a soup's corners (:func:`vertex_ids`): exactly equal positions first (most
corners of a mesh share a vertex: those are many, and cheap to hash), then the distinct
positions within ``tolerances.POSITION`` of the mesh's bounding-box diagonal joined. Both paths
number the ids in order of first occurrence.
"""

import numpy as np

from . import tolerances

# the cells' width in tolerances: a row searches a neighbouring cell along an axis only within
# one tolerance of the border (2 in CELL_WIDTH of the rows), and no sane mesh has two vertices
# in one cell, so that most rows search nothing beyond the cell they are hashed into
CELL_WIDTH = 32.0
# the cells a row may search: 0 (own cell) or 1 (the neighbour) along each axis
_OFFSETS = np.array([[d & 1, (d >> 1) & 1, (d >> 2) & 1] for d in range(8)], dtype=np.int64)
# vertex_ids hashes positions per vertex while the vertex indices stay below this many per corner
VERTEX_INDEX_PER_CORNER = 4


def _cells(values, lo, cell, tol):
    """(q, step): each row's cell ((n, 3) int64) and the side of the neighbouring cell it must
    search along each axis ((n, 3) int64: -1 within ``tol`` of the cell's lower border, +1 of
    its upper one, 0 neither)."""
    r = (values - lo) / cell
    f = np.floor(r)
    frac, edge = r - f, tol / cell
    return f.astype(np.int64), np.where(frac <= edge, -1, np.where(frac >= 1.0 - edge, 1, 0)).astype(np.int64)


def _cell_keys(group, q):
    """One int64 per (group, cell), equal for equal cells (different cells may collide: the
    candidates are checked in full)."""
    h = (group * np.int64(-7046029254386353131)) ^ (q[:, 0] * np.int64(-4417276706812531889))
    h ^= q[:, 1] * np.int64(1609587929392839161)
    h ^= q[:, 2] * np.int64(-8796714831421723037)
    return h ^ (h >> 29)


def _components(i, j, n):
    """(n,) int64, the smallest index of each row's component of the pairs (i, j) ((m,) int64)."""
    label = np.arange(n, dtype=np.int64)
    while i.size:
        low = np.minimum(label[i], label[j])
        new = label.copy()
        np.minimum.at(new, i, low)
        np.minimum.at(new, j, low)
        new = new[new]
        if np.array_equal(new, label):
            break
        label = new
    return label


def near_roots_numpy(values, group, lo, cell, tol):
    """The numpy twin of ``core.compiled.setup.near_roots``: for each row of ``values`` ((n, 3)
    float64) the smallest index of its component (module docstring), ((n,) int64; rows with no
    near row their own index). ``group`` (n,) int64; ``lo`` (3,) float64, the grid's origin
    (at most the rows' least coordinates); ``cell`` the grid's spacing (``CELL_WIDTH`` ``tol``)."""
    n = values.shape[0]
    q, step = _cells(values, lo, cell, tol)
    own = _cell_keys(group, q)
    order = np.argsort(own, kind="stable")
    ranked = own[order]
    rows, found = [], []
    for offset in _OFFSETS:
        if offset.any():
            # the rows that search this neighbour: close to the border along each of its axes
            who = np.flatnonzero(((step != 0) | (offset == 0)).all(axis=1))
        else:
            # the own cell: the rows whose cell holds another row
            first = np.ones(n, dtype=bool)
            first[1:] = ranked[1:] != ranked[:-1]
            size = np.diff(np.append(np.flatnonzero(first), n))
            who = np.sort(order[np.repeat(size > 1, size)])
        target = q[who] + step[who] * offset
        key = _cell_keys(group[who], target)
        a, b = np.searchsorted(ranked, key, "left"), np.searchsorted(ranked, key, "right")
        count = b - a
        i = np.repeat(who, count)
        at = np.arange(i.size, dtype=np.int64) - np.repeat(np.cumsum(count) - count, count) + np.repeat(a, count)
        j = order[at]
        keep = ((i != j) & (group[i] == group[j]) & (q[j] == np.repeat(target, count, axis=0)).all(axis=1)
                & (np.abs(values[i] - values[j]) <= tol).all(axis=1))
        rows.append(i[keep])
        found.append(j[keep])
    return _components(np.concatenate(rows), np.concatenate(found), n)


def near_roots(values, tol, group=None, fast=None):
    """For each row of ``values`` ((n, 3) float, finite) the smallest index of the rows it is
    one with (module docstring): (n,) int64, ``arange(n)`` where no two rows are near. ``group``
    ((n,) ints or None: one group): rows of different groups are never near. ``tol`` <= 0 joins
    nothing (and so does an infinite one). By ``fast``, the compiled set-up (its ``near_roots``),
    where given, else by numpy (:func:`near_roots_numpy`): the same array."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    n = values.shape[0]
    if n < 2 or not (tol > 0 and np.isfinite(tol)):
        return np.arange(n, dtype=np.int64)
    group = np.zeros(n, dtype=np.int64) if group is None else np.ascontiguousarray(group, dtype=np.int64)
    lo = column_extremes(values)[0]
    cell = CELL_WIDTH * float(tol)
    if fast is not None:
        return fast.near_roots(values, group, lo, cell, float(tol))
    return near_roots_numpy(values, group, lo, cell, float(tol))


def column_extremes(values):
    """(lo, hi): each column's smallest and largest value of ``values`` ((n, c) float), one column
    at a time (a reduction over the rows of a C-ordered (n, 3) array takes six times as long)."""
    lo = np.array([values[:, c].min() for c in range(values.shape[1])], dtype=values.dtype)
    hi = np.array([values[:, c].max() for c in range(values.shape[1])], dtype=values.dtype)
    return lo, hi


def dense_ids(roots):
    """(n,) int64 ids of ``near_roots``' components, from 0 in order of first occurrence (a
    component's root is its first row)."""
    return np.unique(roots, return_inverse=True)[1].reshape(-1).astype(np.int64)


def _first_occurrence(ids):
    """Dense ids renumbered in order of first occurrence."""
    _, first = np.unique(ids, return_index=True)
    rank = np.empty(first.size, dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(first.size, dtype=np.int64)
    return rank[ids]


def exact_ids(flat, vertex_index=None, fast=None):
    """(n,) int64 ids of exactly equal rows of ``flat`` ((n, 3) float64, -0.0 made 0.0), from 0
    in order of first occurrence. ``vertex_index`` ((n,) int64 or None): the compiled set-up
    hashes a row per vertex instead of per corner (the same ids) unless two corners of a vertex
    differ. ``fast``: the compiled set-up (its ``vertex_rows`` and ``distinct_rows``), or None."""
    if fast is not None:
        bits = np.ascontiguousarray(flat).view(np.int64)
        # (the kernel's tables have a row per vertex index: not for indices far beyond the corners)
        count = int(vertex_index.max()) + 1 if vertex_index is not None and vertex_index.size else 0
        if 0 < count <= VERTEX_INDEX_PER_CORNER * vertex_index.size:
            ids = fast.vertex_rows(bits, vertex_index, count)
            if ids.size == bits.shape[0]:
                return ids
        return fast.distinct_rows(bits)[0]
    order = np.lexsort((flat[:, 2], flat[:, 1], flat[:, 0]))
    ordered = flat[order]
    new = np.ones(order.size, dtype=bool)
    new[1:] = (ordered[1:] != ordered[:-1]).any(axis=1)
    ids = np.empty(order.size, dtype=np.int64)
    ids[order] = np.cumsum(new) - 1
    return _first_occurrence(ids)


def position_tolerance(flat):
    """``tolerances.POSITION`` of the bounding-box diagonal of points ``flat`` ((n, 3))."""
    if flat.shape[0] == 0:
        return 0.0
    lo, hi = column_extremes(flat)
    return tolerances.POSITION * float(np.linalg.norm(hi - lo))


def vertex_ids(positions, vertex_index=None, fast=None):
    """(t, 3) int64 ids of the corners' positions ((t, 3, 3) float): positions within
    ``tolerances.POSITION`` of the mesh's bounding-box diagonal (every coordinate; chains of
    such pairs) share an id, exactly equal ones (-0.0 equals 0.0) always; from 0 up without
    gaps, in order of first occurrence, the same on the numpy and the compiled path.
    ``vertex_index`` ((t, 3) ints or None, the soup's): see :func:`exact_ids`; ``fast`` the
    compiled set-up or None."""
    flat = positions.reshape(-1, 3) + 0.0
    index = None if vertex_index is None else np.ascontiguousarray(vertex_index, dtype=np.int64).ravel()
    ids = exact_ids(flat, index, fast)
    if ids.size == 0:
        return ids.reshape(-1, 3)
    points = np.empty((int(ids.max()) + 1, 3), dtype=np.float64)
    points[ids] = flat
    roots = near_roots(points, position_tolerance(flat), fast=fast)
    if (roots != np.arange(roots.size)).any():
        ids = dense_ids(roots)[ids]
    return ids.reshape(-1, 3)
