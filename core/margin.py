"""Margins: extend the covered texels of a map outward so that filtering and mip-mapping
do not bleed the background into the surface (Extend; where margins are baked from the surface
continued across the seams, for the texels the continuation does not reach).

Each uncovered texel within ``margin`` texels (Euclidean) of a covered one takes the value
of its nearest covered texel, found by an exact separable distance transform; copying keeps
normal maps unit length. Work is done per tile with a halo of ``margin`` texels, so any tile can be
processed alone and tiles never write what another tile reads.
"""

import numpy as np


def nearest_covered(covered, reach, wanted=None):
    """Nearest covered texel of every texel within ``reach``, exactly (Euclidean).

    Separable, as exact distance transforms are: a column pass finds each texel's nearest
    covered texel in its own column (running maxima and minima of row indices); a row pass
    then takes, for every texel, the best of ``dy(x')**2 + (x - x')**2`` over the columns
    ``|x - x'| <= reach``, trying the nearest columns first and dropping each texel as soon as
    no farther column can beat what it has (so texels near the coverage cost a few steps).

    Parameters
    ----------
    covered : (h, w) bool
    reach : int, largest distance of interest in texels
    wanted : (h, w) bool or None, the texels whose answer is needed (default: all); the
        others may report none

    Returns
    -------
    sy, sx : (h, w) int32, row and column of a nearest covered texel (-1: none within reach)
    d2 : (h, w) int64, squared distance to it (``NONE`` where none is within reach)
    """
    h, w = covered.shape
    reach = max(int(reach), 0)
    column_source, dy2 = _column_pass(covered, reach)
    best, offset = _row_pass(dy2, reach, wanted)
    found = best <= reach * reach
    source_x = np.arange(w, dtype=np.int32) + offset
    sx = np.where(found, source_x, -1).astype(np.int32)
    sy = np.where(found, np.take_along_axis(column_source, np.where(found, source_x, 0), axis=1), -1)
    d2 = np.where(found, best, NONE).astype(np.int64)
    return sy.astype(np.int32), sx, d2


# squared distance standing for "no covered texel within reach"
NONE = np.int64(1) << 40


def _column_pass(covered, reach):
    """Per texel, the row of the nearest covered texel in its column and the squared distance
    to it, capped at (reach + 1)**2. Returns (h, w) int32 rows and (h, w) int32 squares."""
    h = covered.shape[0]
    far = np.int32(1 << 30)
    rows = np.arange(h, dtype=np.int32)[:, None]
    above = np.where(covered, rows, -far)
    np.maximum.accumulate(above, axis=0, out=above)
    below = np.where(covered, rows, far)[::-1]
    below = np.minimum.accumulate(below, axis=0)[::-1]
    up, down = rows - above, below - rows
    source = np.where(up <= down, above, below)
    dy = np.minimum(np.minimum(up, down), reach + 1)
    return np.clip(source, 0, h - 1), dy * dy


def _near_any(dy2, reach):
    """(h, w) bool: texels with a column within ``reach`` whose nearest covered texel is within
    ``reach`` rows (the others have nothing within reach: the row pass leaves them out)."""
    w = dy2.shape[1]
    near = (dy2 <= reach * reach).astype(np.int32)
    count = np.zeros((near.shape[0], w + 1), dtype=np.int32)
    np.cumsum(near, axis=1, out=count[:, 1:])
    lo = np.clip(np.arange(w) - reach, 0, w)
    hi = np.clip(np.arange(w) + reach + 1, 0, w)
    return count[:, hi] > count[:, lo]


def _row_pass(dy2, reach, wanted=None):
    """min over |d| <= reach of dy2[y, x + d] + d**2 for every texel, and the d that gives it.

    The columns are tried in order of |d|; a texel leaves the work once its best is below
    (|d| + 1)**2. Returns (h, w) int32 squared distances and (h, w) int32 column offsets."""
    h, w = dy2.shape
    cap = np.int32((reach + 1) * (reach + 1))
    # columns beyond the region count as holding nothing within reach
    padded = np.full((h, w + 2 * reach), cap, dtype=np.int32)
    padded[:, reach:reach + w] = dy2
    padded = padded.ravel()
    best = dy2.ravel().copy()
    offset = np.zeros(h * w, dtype=np.int32)
    todo = (best >= 1) & _near_any(dy2, reach).ravel()
    if wanted is not None:
        todo &= wanted.ravel()
    todo = np.flatnonzero(todo)
    best[best >= 1] = cap  # texels left out have nothing within reach
    b = dy2.ravel()[todo]
    at = (todo // w) * (w + 2 * reach) + todo % w + reach  # the same texels in ``padded``
    o = offset[todo]
    for r in range(1, reach + 1):
        left, right = padded[at - r], padded[at + r]
        nearer = np.minimum(left, right) + np.int32(r * r)
        better = nearer < b
        np.copyto(o, np.where(left <= right, np.int32(-r), np.int32(r)), where=better)
        np.minimum(b, nearer, out=b)
        done = b < (r + 1) * (r + 1)
        if done.any():
            best[todo[done]], offset[todo[done]] = b[done], o[done]
            keep = ~done
            todo, at, b, o = todo[keep], at[keep], b[keep], o[keep]
        if todo.size == 0:
            break
    best[todo], offset[todo] = b, o
    return best.reshape(h, w), offset.reshape(h, w)


def extend_tile(maps, coverage, margin, x0, y0, x1, y1, backgrounds, baked=None):
    """Fill the uncovered texels of one tile, in place.

    Parameters
    ----------
    maps : list of (H, W, 3) float32 arrays, modified in place inside the tile
    coverage : (H, W) bool, for the whole map
    margin : int, texels
    x0, y0, x1, y1 : int, the tile
    backgrounds : list of (3,) colours beyond the margin, one per map
    baked : (H, W) bool or None, uncovered texels that already hold a value (margins baked
        from the surface across a seam): kept within the margin, the background beyond it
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
            ty, tx = slice(ey0 - hy0, ey1 - hy0), slice(ex0 - hx0, ex1 - hx0)
            wanted = np.zeros(region.shape, dtype=bool)
            wanted[ty, tx] = True
            sy, sx, d2 = nearest_covered(region, margin, wanted)
            sub = (slice(ey0 - y0, ey1 - y0), slice(ex0 - x0, ex1 - x0))
            fill[sub] = empty[sub] & (d2[ty, tx] <= margin * margin)
            src_y = sy[ty, tx][fill[sub]] + hy0
            src_x = sx[ty, tx][fill[sub]] + hx0
    rest = empty & ~fill
    if baked is not None and src_y is not None:
        keep = baked[y0:y1, x0:x1] & fill
        copy = ~keep[fill]
        fill &= ~keep
        src_y, src_x = src_y[copy], src_x[copy]
    for m, bg in zip(maps, backgrounds):
        view = m[y0:y1, x0:x1]
        if src_y is not None and src_y.size:
            view[fill] = m[src_y, src_x]
        view[rest] = bg
