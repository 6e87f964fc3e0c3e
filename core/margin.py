"""Margins: extend the covered texels of a map outward so that filtering and mip-mapping
do not bleed the background into the surface.

Each uncovered texel within ``margin`` texels (Euclidean) of a covered one takes the value
of its nearest covered texel, found with the jump flooding algorithm; copying keeps normal
maps unit length. Work is done per tile with a halo of ``margin`` texels, so any tile can be
processed alone and tiles never write what another tile reads.
"""

import numpy as np

_NEIGHBOURS = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))


def _shift(a, dx, dy, fill):
    out = np.full_like(a, fill)
    h, w = a.shape
    if abs(dx) >= w or abs(dy) >= h:
        return out
    ys, yd = (slice(dy, h), slice(0, h - dy)) if dy >= 0 else (slice(0, h + dy), slice(-dy, h))
    xs, xd = (slice(dx, w), slice(0, w - dx)) if dx >= 0 else (slice(0, w + dx), slice(-dx, w))
    out[yd, xd] = a[ys, xs]
    return out


def nearest_covered(covered, reach):
    """Nearest covered texel of every texel, by jump flooding.

    Parameters
    ----------
    covered : (h, w) bool
    reach : int, largest distance of interest in texels

    Returns
    -------
    sy, sx : (h, w) int32, row and column of the nearest covered texel (-1: none found)
    d2 : (h, w) int64, squared distance to it (large where none)
    """
    h, w = covered.shape
    yy, xx = np.mgrid[0:h, 0:w]
    none = np.int64(1) << 40
    sy = np.where(covered, yy, -1).astype(np.int32)
    sx = np.where(covered, xx, -1).astype(np.int32)
    d2 = np.where(covered, 0, none).astype(np.int64)
    step = 1
    while step * 2 <= max(reach, 1):
        step *= 2
    steps = []
    while step >= 1:
        steps.append(step)
        step //= 2
    steps.append(1)
    for s in steps:
        for dx, dy in _NEIGHBOURS:
            cy = _shift(sy, dx * s, dy * s, -1)
            cx = _shift(sx, dx * s, dy * s, -1)
            cd = np.where(cy >= 0, (cy - yy).astype(np.int64) ** 2 + (cx - xx).astype(np.int64) ** 2, none)
            better = cd < d2
            sy = np.where(better, cy, sy)
            sx = np.where(better, cx, sx)
            d2 = np.where(better, cd, d2)
    return sy, sx, d2


def extend_tile(maps, coverage, margin, x0, y0, x1, y1, backgrounds):
    """Fill the uncovered texels of one tile, in place.

    Parameters
    ----------
    maps : list of (H, W, 3) float32 arrays, modified in place inside the tile
    coverage : (H, W) bool, for the whole map
    margin : int, texels
    x0, y0, x1, y1 : int, the tile
    backgrounds : list of (3,) colours beyond the margin, one per map
    """
    H, W = coverage.shape
    tile_cov = coverage[y0:y1, x0:x1]
    if tile_cov.all():
        return
    empty = ~tile_cov
    fill = np.zeros_like(empty)
    src_y = src_x = None
    if margin > 0:
        # only the uncovered part of the tile, plus the margin around it, matters
        rows = np.flatnonzero(empty.any(axis=1))
        cols = np.flatnonzero(empty.any(axis=0))
        ey0, ey1 = y0 + rows[0], y0 + rows[-1] + 1
        ex0, ex1 = x0 + cols[0], x0 + cols[-1] + 1
        hx0, hy0 = max(ex0 - margin, 0), max(ey0 - margin, 0)
        hx1, hy1 = min(ex1 + margin, W), min(ey1 + margin, H)
        region = coverage[hy0:hy1, hx0:hx1]
        if region.any():
            sy, sx, d2 = nearest_covered(region, margin)
            ty, tx = slice(ey0 - hy0, ey1 - hy0), slice(ex0 - hx0, ex1 - hx0)
            sub = (slice(ey0 - y0, ey1 - y0), slice(ex0 - x0, ex1 - x0))
            fill[sub] = empty[sub] & (d2[ty, tx] <= margin * margin)
            src_y = sy[ty, tx][fill[sub]] + hy0
            src_x = sx[ty, tx][fill[sub]] + hx0
    rest = empty & ~fill
    for m, bg in zip(maps, backgrounds):
        view = m[y0:y1, x0:x1]
        if src_y is not None and src_y.size:
            view[fill] = m[src_y, src_x]
        view[rest] = bg
