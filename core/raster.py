"""UV-space rasterizer.

Texel ``(x, y)`` of a ``w`` by ``h`` map is centred at ``((x + 0.5) / w, (y + 0.5) / h)``;
row 0 is v = 0. UVs are snapped to a fixed-point grid of ``2**SUBPIXEL_BITS`` steps per
texel and every edge function is evaluated exactly in int64, so a texel on an edge shared
by two triangles belongs to exactly one of them (the top-left rule), whatever the float
rounding of the UVs. Triangles with zero UV area after snapping are skipped.

The work is vectorized over (triangle, candidate texel) pairs, generated from the clipped
bounding boxes of the triangles that touch a region, in chunks of at most
``CANDIDATE_BUDGET`` pairs so that memory stays bounded.
"""

import threading

import numpy as np

from .compiled import NUMPY
from .fixed import HALF, MAX_TEXEL_COORD, ONE, SUBPIXEL_BITS  # noqa: F401 - SUBPIXEL_BITS: part of the rasterizer's API

# the islands and UV points are computed on first use, by whichever of a bake's threads needs
# them first (the seams' helper, or the bake's own): once
_LAZY = threading.RLock()

# triangles are binned on a grid of square bins of at least BIN_TEXELS texels, and at most
# MAX_BINS bins along each side, so that a region finds its candidates without a pass over
# every triangle of the mesh
BIN_TEXELS = 128
MAX_BINS = 64
CANDIDATE_BUDGET = 1 << 20


class RasterSetup:
    """Per-triangle data shared by every region of one map (the numpy set-up; its compiled twin,
    with the ``kernels`` of a compiled set-up, is core.compiled.setup.raster_setup and
    active_triangles, and ``point_ids`` and ``island_labels`` for the islands).

    ``clip=False`` keeps the texels beyond the map's border rasterizable (regions may then
    extend past it): the ghost triangles that continue the surface across a seam use that.

    Attributes
    ----------
    fixed : (t, 3, 2) int64, corner UVs in fixed-point texel units
    area2 : (t,) int64, twice the signed UV area in fixed-point units (0: skipped)
    winding : (t,) float64, +1 for counter-clockwise UV triangles, -1 for mirrored ones
    box : (t, 4) int64, inclusive texel bounds x0, x1, y0, y1 (x1 < x0 when empty)
    """

    def __init__(self, uvs, width, height, clip=True, kernels=NUMPY):
        uvs = np.asarray(uvs, dtype=np.float64)
        if uvs.ndim != 3 or uvs.shape[1:] != (3, 2):
            raise ValueError(f"uvs must have shape (t, 3, 2), got {uvs.shape}")
        self.width = int(width)
        self.height = int(height)
        # the bake's core.compiled.Kernels: the set-up's kernels here, and every stage that
        # takes this set-up reads its path from it
        self.kernels = kernels
        fast = kernels.setup
        if fast is not None:
            self._compiled(fast, np.ascontiguousarray(uvs), clip)
            return
        scaled = uvs * np.array([self.width, self.height], dtype=np.float64)
        sane = np.isfinite(scaled).all(axis=(1, 2)) & (np.abs(scaled) < MAX_TEXEL_COORD).all(axis=(1, 2))
        scaled = np.where(sane[:, None, None], scaled, 0.0)
        fixed = np.rint(scaled * ONE).astype(np.int64)
        a, b, c = fixed[:, 0], fixed[:, 1], fixed[:, 2]
        area2 = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        area2 = np.where(sane, area2, 0)
        self.fixed = fixed
        self.area2 = area2
        self.winding = np.where(area2 < 0, -1.0, 1.0)
        lo = fixed.min(axis=1)
        hi = fixed.max(axis=1)
        # texel x is a candidate when its centre (2x + 1) * HALF lies within [lo, hi]
        x0 = -((-(lo[:, 0] - HALF)) // ONE)
        x1 = (hi[:, 0] - HALF) // ONE
        y0 = -((-(lo[:, 1] - HALF)) // ONE)
        y1 = (hi[:, 1] - HALF) // ONE
        if clip:
            x0 = np.maximum(x0, 0)
            y0 = np.maximum(y0, 0)
            x1 = np.minimum(x1, self.width - 1)
            y1 = np.minimum(y1, self.height - 1)
        empty = area2 == 0
        x1 = np.where(empty, x0 - 1, x1)
        self.box = np.stack([x0, x1, y0, y1], axis=1)
        # Edge functions of the counter-clockwise-oriented triangle, E(p) = A px + B py + C,
        # one per edge (opposite corner 0, 1, 2), each proportional to that corner's weight.
        # The top-left rule: a texel on an edge belongs to the triangle that owns the edge.
        # Integers make it a bias: C holds -1 on edges not owned, so inside is E' = E - bias >= 0.
        sign = np.where(area2 < 0, -1, 1)
        coef = np.empty((3, fixed.shape[0], 3), dtype=np.int64)
        unbias = np.empty((3, fixed.shape[0]), dtype=np.int64)
        for i, (s_, e_) in enumerate(((1, 2), (2, 0), (0, 1))):
            sx, sy = fixed[:, s_, 0], fixed[:, s_, 1]
            ex, ey = fixed[:, e_, 0], fixed[:, e_, 1]
            dx, dy = (ex - sx) * sign, (ey - sy) * sign
            own = (dy < 0) | ((dy == 0) & (dx > 0))
            coef[i, :, 0] = -dy
            coef[i, :, 1] = dx
            # E(p) = dx (py - sy) - dy (px - sx); owned edges accept E == 0
            unbias[i] = np.where(own, 0, 1)
            coef[i, :, 2] = dy * sx - dx * sy - unbias[i]
        self.coef = coef
        self.unbias = unbias
        self.oriented_area2 = area2 * sign
        self.active = np.nonzero((x1 >= x0) & (y1 >= y0))[0]
        self.bins = TriangleBins(self.box, self.active, self.width, self.height)

    def _compiled(self, fast, uvs, clip):
        """The attributes by the compiled set-up (core.compiled.setup), the same as the numpy code's."""
        t = uvs.shape[0]
        self.fixed = np.empty((t, 3, 2), dtype=np.int64)
        self.area2 = np.empty(t, dtype=np.int64)
        self.winding = np.empty(t, dtype=np.float64)
        self.box = np.empty((t, 4), dtype=np.int64)
        self.coef = np.empty((3, t, 3), dtype=np.int64)
        self.unbias = np.empty((3, t), dtype=np.int64)
        self.oriented_area2 = np.empty(t, dtype=np.int64)
        count = fast.raster_setup(uvs, self.width, self.height, bool(clip), self.fixed, self.area2, self.winding,
                                  self.box, self.coef, self.unbias, self.oriented_area2)
        self.active = fast.active_triangles(self.box, count)
        self.bins = TriangleBins(self.box, self.active, self.width, self.height, fast)

    @property
    def islands(self):
        """(t,) int32 UV island of each triangle: triangles sharing a UV edge (the same two
        snapped UV points) are in the same island. Computed on first use."""
        with _LAZY:
            if getattr(self, "_islands", None) is None:
                fast = self.kernels.setup
                if fast is None:
                    self._islands = uv_islands(self.fixed)
                else:
                    self._islands, self._uv_border = fast.island_labels(*self.uv_points(fast), self.area2)
            return self._islands

    def uv_border(self, fast):
        """The compiled set-up's UV-border edges (``fast.island_labels``), with the islands."""
        with _LAZY:
            if getattr(self, "_uv_border", None) is None:
                self._uv_border = fast.island_labels(*self.uv_points(fast), self.area2)[1]
            return self._uv_border

    def uv_points(self, fast):
        """The compiled set-up's ids of the snapped UV points (``fast.point_ids`` of ``fixed``:
        (3 t,) int64 per corner, and their number), computed on first use."""
        with _LAZY:
            if getattr(self, "_points", None) is None:
                self._points = fast.point_ids(np.ascontiguousarray(self.fixed, dtype=np.int64))
            return self._points

    @property
    def skipped(self):
        """Number of triangles with zero (or broken) UV area."""
        return int((self.area2 == 0).sum())


class TriangleBins:
    """The triangles whose texel box meets each bin of a coarse grid over the map.

    Attributes
    ----------
    size : int, bin side in texels
    columns, rows : int, bins along x and y
    start : (columns * rows + 1,) int64, where each bin's triangles begin in ``triangles``
    triangles : (n,) int64, triangle indices, bin after bin, ascending within a bin
    box : (t, 4) int64, the triangles' texel boxes (``RasterSetup.box``)

    ``fast``: the compiled set-up (core.compiled.setup.bin_triangles) or None.
    """

    def __init__(self, box, active, width, height, fast=None):
        self.size = max(BIN_TEXELS, -(-max(width, height) // MAX_BINS))
        self.columns = -(-width // self.size)
        self.rows = -(-height // self.size)
        self.box = box
        if fast is not None:
            self.start, self.triangles, self._column = fast.bin_triangles(
                np.ascontiguousarray(box, dtype=np.int64), np.ascontiguousarray(active, dtype=np.int64), self.size,
                self.columns, self.rows)
            return
        b = self._bin_of(box[active])  # bins of x0, x1, y0, y1 (inclusive)
        nx, ny = b[:, 1] - b[:, 0] + 1, b[:, 3] - b[:, 2] + 1
        owner, index = _segments(nx * ny)
        bx = b[owner, 0] + index % nx[owner]
        by = b[owner, 2] + index // nx[owner]
        key = by * self.columns + bx
        order = np.argsort(key, kind="stable")
        self.triangles = active[owner[order]]
        self._column = bx[order]  # the bin column of each entry
        self.start = np.searchsorted(key[order], np.arange(self.columns * self.rows + 1))

    def _bin_of(self, box):
        """Bins of texel boxes (t, 4): x0, x1, y0, y1 inclusive; boxes beyond the map (set-ups
        that do not clip) fall in the bins along its border."""
        b = box // self.size
        b[:, :2] = np.clip(b[:, :2], 0, self.columns - 1)
        b[:, 2:] = np.clip(b[:, 2:], 0, self.rows - 1)
        return b

    def candidates(self, x0, y0, x1, y1):
        """(k,) int64 ascending, without repeats: the triangles of the bins that meet the texels
        ``x0 <= x < x1``, ``y0 <= y < y1``."""
        (cx0, cx1, cy0, cy1), = self._bin_of(np.array([[x0, x1 - 1, y0, y1 - 1]], dtype=np.int64))
        rows = np.arange(cy0, cy1 + 1) * self.columns
        lo, hi = self.start[rows + cx0], self.start[rows + cx1 + 1]  # a row of bins is contiguous
        if rows.size == 1 and cx0 == cx1:
            return self.triangles[lo[0]:hi[0]]  # one bin: already ascending, no repeats
        found = np.concatenate([self.triangles[a:b] for a, b in zip(lo, hi)])
        # a triangle in several of these bins: keep it in the first one (lowest row, then column)
        row = np.repeat(np.arange(cy0, cy1 + 1), [self.start[r + cx1 + 1] - self.start[r + cx0] for r in rows])
        bins = self._bin_of(self.box[found])
        first_x = np.maximum(bins[:, 0], cx0)
        first_y = np.maximum(bins[:, 2], cy0)
        column = self._column[np.concatenate([np.arange(a, b) for a, b in zip(lo, hi)])]
        return np.sort(found[(first_x == column) & (first_y == row)])


def uv_islands(fixed):
    """Connected components of triangles over shared UV edges (the numpy set-up's; the compiled
    set-up's twin, core.compiled.setup.island_labels, runs in :attr:`RasterSetup.islands`).

    Parameters
    ----------
    fixed : (t, 3, 2) int64, snapped corner UVs

    Returns
    -------
    (t,) int32 labels, the smallest triangle index of each island
    """
    t = fixed.shape[0]
    labels = np.arange(t, dtype=np.int64)
    if t < 2:
        return labels.astype(np.int32)
    # every UV point as one integer (snapped coordinates are below 2**29 in magnitude)
    point = ((fixed[..., 0] + (1 << 29)) << 30) | (fixed[..., 1] + (1 << 29))
    a = point[:, [0, 1, 2]].ravel()
    b = point[:, [1, 2, 0]].ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    owner = np.repeat(np.arange(t), 3)
    order = np.lexsort((hi, lo))
    lo, hi, owner = lo[order], hi[order], owner[order]
    same = (lo[1:] == lo[:-1]) & (hi[1:] == hi[:-1])
    pa, pb = owner[:-1][same], owner[1:][same]
    if pa.size == 0:
        return labels.astype(np.int32)
    # union-find by hooking roots onto smaller roots, then full path compression: every
    # round at least halves the number of trees that still have to merge
    while True:
        ra, rb = labels[pa], labels[pb]
        differ = ra != rb
        if not differ.any():
            return labels.astype(np.int32)
        pa, pb, ra, rb = pa[differ], pb[differ], ra[differ], rb[differ]
        np.minimum.at(labels, np.maximum(ra, rb), np.minimum(ra, rb))
        while True:
            jumped = labels[labels]
            if np.array_equal(jumped, labels):
                break
            labels = jumped


def rasterize(setup, x0, y0, x1, y1):
    """Rasterize the texels ``x0 <= x < x1``, ``y0 <= y < y1`` of a map.

    Parameters
    ----------
    setup : RasterSetup
    x0, y0, x1, y1 : int, region bounds in texels (clipped to the map by the caller)

    Returns
    -------
    tri : (y1 - y0, x1 - x0) int32, covering triangle per texel, -1 where uncovered
    bary : (y1 - y0, x1 - x0, 3) float64, barycentric weights of the three corners
    """
    rw, rh = x1 - x0, y1 - y0
    tri = np.full((max(rh, 0), max(rw, 0)), -1, dtype=np.int32)
    bary = np.zeros(tri.shape + (3,), dtype=np.float64)
    for py, px, t, w in _region_chunks(setup, x0, y0, x1, y1):
        tri[py - y0, px - x0] = t
        bary[py - y0, px - x0] = w
    return tri, bary


def rasterize_pairs(setup, x0, y0, x1, y1):
    """Every (texel, triangle) pair of a region whose texel centre the triangle covers: where
    triangles overlap, a texel appears once per triangle (:func:`rasterize` keeps the last).

    Parameters
    ----------
    setup : RasterSetup
    x0, y0, x1, y1 : int, region bounds in texels

    Returns
    -------
    row, col : (k,) int64, the texel relative to (x0, y0)
    tri : (k,) int64, the triangle
    bary : (k, 3) float64, its barycentric weights at the texel centre

    Compiled twin: core.compiled.kernels.rasterize_pairs, on the set-up's compiled path.
    """
    fast = setup.kernels.bake
    if fast is not None and x1 > x0 and y1 > y0:
        ids = np.ascontiguousarray(region_triangles(setup, x0, y0, x1, y1), dtype=np.int64)
        return fast.rasterize_pairs(setup.coef, setup.unbias, setup.oriented_area2, setup.box, ids,
                                    int(x0), int(y0), int(x1), int(y1))
    parts = [(py - y0, px - x0, t, w) for py, px, t, w in _region_chunks(setup, x0, y0, x1, y1)]
    if not parts:
        return (np.zeros(0, dtype=np.int64),) * 3 + (np.zeros((0, 3)),)
    return tuple(np.concatenate(a) for a in zip(*parts))


def region_triangles(setup, x0, y0, x1, y1, ordered=True):
    """(k,) int64: the triangles whose texel box meets the texels ``x0 <= x < x1``,
    ``y0 <= y < y1`` (none for an empty region), ascending (``ordered`` False: in any order,
    for a rasterizer where the highest index wins a texel). Compiled twin:
    core.compiled.setup.region_triangles, where the set-up is compiled."""
    if x1 <= x0 or y1 <= y0:
        return np.zeros(0, dtype=np.int64)
    fast = setup.kernels.setup
    bins = setup.bins
    if fast is not None:
        return fast.region_triangles(bins.start, bins.triangles, bins._column, bins.box, bins.size, bins.columns,
                                     bins.rows, int(x0), int(y0), int(x1), int(y1), bool(ordered))
    near = setup.bins.candidates(x0, y0, x1, y1)
    box = setup.box[near]
    touch = (box[:, 0] < x1) & (box[:, 1] >= x0) & (box[:, 2] < y1) & (box[:, 3] >= y0)
    return near[touch]


def _region_chunks(setup, x0, y0, x1, y1):
    """Generator of (row, col, triangle, weights) arrays of the covered texels of a region, a
    chunk of at most about CANDIDATE_BUDGET candidates at a time, in triangle order."""
    ids = region_triangles(setup, x0, y0, x1, y1)
    if ids.size == 0:
        return
    bx0 = np.maximum(setup.box[ids, 0], x0)
    bx1 = np.minimum(setup.box[ids, 1], x1 - 1)
    by0 = np.maximum(setup.box[ids, 2], y0)
    by1 = np.minimum(setup.box[ids, 3], y1 - 1)
    bw = bx1 - bx0 + 1
    counts = bw * (by1 - by0 + 1)
    ends = np.cumsum(counts)
    start = 0
    while start < ids.size:
        base = ends[start - 1] if start else 0
        stop = int(np.searchsorted(ends, base + CANDIDATE_BUDGET, side="right"))
        stop = max(stop, start + 1)
        found = _rasterize_chunk(setup, ids[start:stop], bx0[start:stop], by0[start:stop], bw[start:stop],
                                 counts[start:stop])
        if found is not None:
            yield found
        start = stop


def _segments(counts):
    """For segments of the given lengths: (owner of each element, its index in its segment)."""
    total = int(counts.sum())
    owner = np.repeat(np.arange(counts.size), counts)
    index = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(counts) - counts, counts)
    return owner, index


def _rasterize_chunk(setup, ids, bx0, by0, bw, counts):
    """Scanline spans: for each (triangle, row) the exact range of texel columns whose centre
    passes all three edge tests, solved in integers, so only covered texels are generated.
    Returns (row, col, triangle, weights) of the covered texels, or None."""
    if int(counts.sum()) == 0:
        return None
    rows = counts // bw
    r_owner, r_index = _segments(rows)
    ry = by0[r_owner] + r_index
    fy = ry * ONE + HALF
    lo = bx0[r_owner].copy()
    hi = lo + bw[r_owner] - 1
    t_rows = ids[r_owner]
    a_rows, rb_rows = [], []
    for i in range(3):
        c = setup.coef[i]
        a = c[t_rows, 0]
        rb = c[t_rows, 1] * fy + c[t_rows, 2]
        # inside: a * (ONE x + HALF) + rb >= 0  <=>  a * ONE * x >= r
        r = -rb - a * HALF
        d = a * ONE
        pos, neg, flat = a > 0, a < 0, a == 0
        safe = np.where(a == 0, 1, d)
        lo = np.where(pos, np.maximum(lo, -((-r) // safe)), lo)
        hi = np.where(neg, np.minimum(hi, r // safe), hi)
        hi = np.where(flat & (rb < 0), lo - 1, hi)
        a_rows.append(a)
        rb_rows.append(rb)
    length = np.maximum(hi - lo + 1, 0)
    if not length.any():
        return None
    t_owner, t_index = _segments(length)
    px = lo[t_owner] + t_index
    py = ry[t_owner]
    t = t_rows[t_owner]
    fx = px * ONE + HALF
    area = setup.oriented_area2[t].astype(np.float64)
    w = np.empty((px.size, 3), dtype=np.float64)
    for i in (0, 1):
        e = a_rows[i][t_owner] * fx + rb_rows[i][t_owner] + setup.unbias[i, t]
        w[:, i] = e / area
    w[:, 2] = 1.0 - w[:, 0] - w[:, 1]
    return py, px, t, w
