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

import numpy as np

SUBPIXEL_BITS = 8
CANDIDATE_BUDGET = 1 << 20
# UVs beyond this many texels from the origin are treated as broken and skipped: it keeps
# every edge-function product well inside int64.
MAX_TEXEL_COORD = 1 << 20

_ONE = 1 << SUBPIXEL_BITS
_HALF = _ONE >> 1


class RasterSetup:
    """Per-triangle data shared by every region of one map.

    Attributes
    ----------
    fixed : (t, 3, 2) int64, corner UVs in fixed-point texel units
    area2 : (t,) int64, twice the signed UV area in fixed-point units (0: skipped)
    winding : (t,) float64, +1 for counter-clockwise UV triangles, -1 for mirrored ones
    box : (t, 4) int64, inclusive texel bounds x0, x1, y0, y1 (x1 < x0 when empty)
    """

    def __init__(self, uvs, width, height):
        uvs = np.asarray(uvs, dtype=np.float64)
        if uvs.ndim != 3 or uvs.shape[1:] != (3, 2):
            raise ValueError(f"uvs must have shape (t, 3, 2), got {uvs.shape}")
        self.width = int(width)
        self.height = int(height)
        scaled = uvs * np.array([self.width, self.height], dtype=np.float64)
        sane = np.isfinite(scaled).all(axis=(1, 2)) & (np.abs(scaled) < MAX_TEXEL_COORD).all(axis=(1, 2))
        scaled = np.where(sane[:, None, None], scaled, 0.0)
        fixed = np.rint(scaled * _ONE).astype(np.int64)
        a, b, c = fixed[:, 0], fixed[:, 1], fixed[:, 2]
        area2 = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        area2 = np.where(sane, area2, 0)
        self.fixed = fixed
        self.area2 = area2
        self.winding = np.where(area2 < 0, -1.0, 1.0)
        lo = fixed.min(axis=1)
        hi = fixed.max(axis=1)
        # texel x is a candidate when its centre (2x + 1) * HALF lies within [lo, hi]
        x0 = -((-(lo[:, 0] - _HALF)) // _ONE)
        x1 = (hi[:, 0] - _HALF) // _ONE
        y0 = -((-(lo[:, 1] - _HALF)) // _ONE)
        y1 = (hi[:, 1] - _HALF) // _ONE
        x0 = np.maximum(x0, 0)
        y0 = np.maximum(y0, 0)
        x1 = np.minimum(x1, self.width - 1)
        y1 = np.minimum(y1, self.height - 1)
        empty = area2 == 0
        x1 = np.where(empty, x0 - 1, x1)
        self.box = np.stack([x0, x1, y0, y1], axis=1)
        self.active = np.nonzero((x1 >= x0) & (y1 >= y0))[0]

    @property
    def skipped(self):
        """Number of triangles with zero (or broken) UV area."""
        return int((self.area2 == 0).sum())


def _edge(ax, ay, bx, by, px, py):
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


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
    tri = np.full((rh, rw), -1, dtype=np.int32)
    bary = np.zeros((rh, rw, 3), dtype=np.float64)
    if rw <= 0 or rh <= 0:
        return tri, bary
    box = setup.box[setup.active]
    touch = (box[:, 0] < x1) & (box[:, 1] >= x0) & (box[:, 2] < y1) & (box[:, 3] >= y0)
    ids = setup.active[touch]
    if ids.size == 0:
        return tri, bary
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
        _rasterize_chunk(setup, ids[start:stop], bx0[start:stop], by0[start:stop], bw[start:stop],
                         counts[start:stop], x0, y0, tri, bary)
        start = stop
    return tri, bary


def _rasterize_chunk(setup, ids, bx0, by0, bw, counts, x0, y0, tri, bary):
    total = int(counts.sum())
    if total == 0:
        return
    owner = np.repeat(np.arange(ids.size), counts)
    offsets = np.cumsum(counts) - counts
    local = np.arange(total, dtype=np.int64) - offsets[owner]
    bwo = bw[owner]
    px = bx0[owner] + local % bwo
    py = by0[owner] + local // bwo
    t = ids[owner]
    fx = px * _ONE + _HALF
    fy = py * _ONE + _HALF
    f = setup.fixed[t]
    ax, ay = f[:, 0, 0], f[:, 0, 1]
    bxx, byy = f[:, 1, 0], f[:, 1, 1]
    cx, cy = f[:, 2, 0], f[:, 2, 1]
    sign = np.where(setup.area2[t] < 0, -1, 1)
    inside = np.ones(total, dtype=bool)
    weights = []
    # edge opposite corner a is b->c, and so on; its value is proportional to a's weight
    for (sx, sy, ex, ey) in ((bxx, byy, cx, cy), (cx, cy, ax, ay), (ax, ay, bxx, byy)):
        e = _edge(sx, sy, ex, ey, fx, fy) * sign
        dx = (ex - sx) * sign
        dy = (ey - sy) * sign
        # top-left rule on the counter-clockwise-oriented edge: exactly one of d and -d passes
        owns = (dy < 0) | ((dy == 0) & (dx > 0))
        inside &= (e > 0) | ((e == 0) & owns)
        weights.append(e)
    if not inside.any():
        return
    keep = np.nonzero(inside)[0]
    area = (setup.area2[t[keep]] * sign[keep]).astype(np.float64)
    w = np.stack([weights[0][keep], weights[1][keep], weights[2][keep]], axis=1).astype(np.float64)
    w /= area[:, None]
    ry = py[keep] - y0
    rx = px[keep] - x0
    tri[ry, rx] = t[keep]
    bary[ry, rx] = w
