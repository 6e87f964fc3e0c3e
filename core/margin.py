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
    hx0, hy0 = max(x0 - margin, 0), max(y0 - margin, 0)
    hx1, hy1 = min(x1 + margin, W), min(y1 + margin, H)
    tile_cov = coverage[y0:y1, x0:x1]
    if tile_cov.all():
        return
    empty = ~tile_cov
    region = coverage[hy0:hy1, hx0:hx1]
    if margin > 0 and region.any():
        sy, sx, d2 = nearest_covered(region, margin)
        ty, tx = slice(y0 - hy0, y1 - hy0), slice(x0 - hx0, x1 - hx0)
        fill = empty & (d2[ty, tx] <= margin * margin)
        src_y = sy[ty, tx][fill] + hy0
        src_x = sx[ty, tx][fill] + hx0
    else:
        fill = np.zeros_like(empty)
        src_y = src_x = None
    rest = empty & ~fill
    for m, bg in zip(maps, backgrounds):
        view = m[y0:y1, x0:x1]
        if src_y is not None and src_y.size:
            view[fill] = m[src_y, src_x]
        view[rest] = bg
