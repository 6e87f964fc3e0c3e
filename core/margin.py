"""Margins: extend the covered texels of a map outward so that filtering and mip-mapping
do not bleed the background into the surface (Extend; where margins are baked from the surface
continued across the seams, for the texels the continuation does not reach).

Each uncovered texel within ``margin`` texels (Euclidean) of a covered one takes the value
of its nearest covered texel, found by an exact separable distance transform; copying keeps
normal maps unit length. Work is done per tile with a halo of ``margin`` texels, so any tile can be
processed alone and tiles never write what another tile reads. Only the margin's band is
worked on past the column pass: the texels with a covered texel within reach, as a list.
"""

import numpy as np

# squared distance standing for "no covered texel within reach"
NONE = np.int64(1) << 40


def nearest_covered(covered, reach, wanted=None):
    """Nearest covered texel of every texel within ``reach``, exactly (Euclidean).

    Separable, as exact distance transforms are: a column pass finds each texel's nearest
    covered texel in its own column (running maxima and minima of row indices); a row pass
    then takes, for every texel, the best of ``dy(x')**2 + (x - x')**2`` over the columns
    ``|x - x'| <= reach``, trying the nearest columns first (see :func:`nearest_sources`).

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
    index, ys, xs, best = nearest_sources(covered, reach, wanted)
    sy, sx = np.full(h * w, -1, dtype=np.int32), np.full(h * w, -1, dtype=np.int32)
    d2 = np.full(h * w, NONE, dtype=np.int64)
    own = np.flatnonzero(covered)
    sy[own], sx[own], d2[own] = own // w, own % w, 0
    sy[index], sx[index], d2[index] = ys, xs, best
    return sy.reshape(h, w), sx.reshape(h, w), d2.reshape(h, w)


def nearest_sources(covered, reach, wanted=None, fast=None):
    """The uncovered texels (of those ``wanted``) with a covered texel within ``reach``, and a
    nearest covered texel of each: columns tried in order of distance, the nearer column on
    ties, the left one of two equally near, the row above in a column on ties. Compiled twins
    (``fast``): core.compiled.kernels.column_pass and margin_sources.

    Returns
    -------
    index : (k,) intp, the texels as flat indices, ascending
    sy, sx : (k,) int32, row and column of a nearest covered texel
    d2 : (k,) int32, squared distance to it

    ``fast``: core.compiled.kernels (the compiled row pass, the same answers) or None.
    """
    h, w = covered.shape
    reach = max(int(reach), 0)
    if fast is not None:
        above, below, dy2 = (np.empty((h, w), dtype=np.int32) for _ in range(3))
        covered = np.ascontiguousarray(covered)  # one layout: the kernels compiled before the bake
        fast.column_pass(covered, reach, above, below, dy2)
        k = h * w
        out = (np.empty(k, dtype=np.intp), np.empty(k, dtype=np.int32), np.empty(k, dtype=np.int32),
               np.empty(k, dtype=np.int32))
        found = fast.margin_sources(dy2, above, below, reach,
                                    np.ones((h, w), bool) if wanted is None else np.ascontiguousarray(wanted),
                                    *out)
        return tuple(a[:found] for a in out)
    above, below, dy2 = _column_pass(covered, reach)
    todo = dy2 >= 1
    todo &= _near_any(dy2, reach)
    if wanted is not None:
        todo &= wanted
    todo = np.flatnonzero(todo)
    best, offset = _row_pass(dy2, reach, todo)
    found = best <= reach * reach
    index, best, offset = todo[found], best[found], offset[found]
    y, x = np.divmod(index, w)
    x = (x + offset).astype(np.int32)
    over, under = above[y, x], below[y, x]
    sy = np.where(y - over <= under - y, over, under)
    return index, sy, x, best


def _column_pass(covered, reach):
    """Per texel, the rows of the nearest covered texels above and below it in its column (or
    beyond the map: -2**30 and 2**30) and the squared distance to the nearer, capped at
    (reach + 1)**2. Returns three (h, w) int32 arrays."""
    h = covered.shape[0]
    far = np.int32(1 << 30)
    rows = np.arange(h, dtype=np.int32)[:, None]
    above = np.where(covered, rows, -far)
    np.maximum.accumulate(above, axis=0, out=above)
    below = np.where(covered, rows, far)
    flipped = below[::-1]
    np.minimum.accumulate(flipped, axis=0, out=flipped)
    dy = rows - above
    np.minimum(dy, below - rows, out=dy)
    np.minimum(dy, np.int32(reach + 1), out=dy)
    np.multiply(dy, dy, out=dy)
    return above, below, dy


def _near_any(dy2, reach):
    """(h, w) bool: texels with a column within ``reach`` whose nearest covered texel is within
    ``reach`` rows (the others have nothing within reach: the row pass leaves them out)."""
    h, w = dy2.shape
    count = np.zeros((h, w + 2 * reach + 1), dtype=np.int32)
    np.cumsum(dy2 <= reach * reach, axis=1, dtype=np.int32, out=count[:, reach + 1:reach + 1 + w])
    count[:, reach + 1 + w:] = count[:, reach + w:reach + w + 1]
    return count[:, 2 * reach + 1:] > count[:, :w]


def _row_pass(dy2, reach, todo):
    """min over |d| <= reach of dy2[y, x + d] + d**2 for the texels ``todo`` (flat indices),
    and the d that gives it (the smallest |d|, then the negative one, of those that do).

    A candidate is one integer, ``(dy2 + d**2) * K + rank(d)`` (rank 0 for d = 0, 2|d| - 1 for
    d < 0, 2|d| for d > 0), so that one minimum picks the distance and breaks ties. The columns
    are tried in order of |d|; a texel's best cannot change once it is below (|d| + 1)**2, and
    such texels leave the work now and then. Returns (k,) squared distances and (k,) int32
    column offsets."""
    h, w = dy2.shape
    k = 2 * reach + 1
    cap = (reach + 1) * (reach + 1)
    dtype = np.int32 if ((cap + reach * reach) * k + k) < 2 ** 31 else np.int64
    # columns beyond the region count as holding nothing within reach
    left = np.full((h, w + 2 * reach), cap * k, dtype=dtype)
    left[:, reach:reach + w] = dy2
    left[:, reach:reach + w] *= k
    left = left.ravel()
    right = left + 1
    at = todo + (todo // w) * (2 * reach)  # the texels in ``left``, less ``reach``
    b = np.take(left[reach:], at)
    best = np.empty_like(b)
    where = np.arange(todo.size)
    for r in range(1, reach + 1):
        nearer = np.minimum(np.take(left[reach - r:], at), np.take(right[reach + r:], at))
        nearer += dtype(r * r * k + 2 * r - 1)
        np.minimum(b, nearer, out=b)
        if r % 4 == 0 and r < reach:
            keep = b >= (r + 1) * (r + 1) * k
            done = ~keep
            best[where[done]] = b[done]
            where, at, b = where[keep], at[keep], b[keep]
            if where.size == 0:
                break
    best[where] = b
    distance, rank = np.divmod(best, k)
    offset = ((rank + 1) // 2).astype(np.int32)
    offset[rank % 2 == 1] *= -1
    return distance, offset


def extend_tile(maps, coverage, margin, x0, y0, x1, y1, backgrounds, baked=None, fast=None, prefilled=False):
    """Fill the uncovered texels of one tile, in place (the copy compiled with ``fast``:
    core.compiled.kernels.copy_texels).

    Parameters
    ----------
    maps : list of (H, W, 3) float32 arrays, modified in place inside the tile
    coverage : (H, W) bool, for the whole map
    margin : int, texels
    x0, y0, x1, y1 : int, the tile
    backgrounds : list of (3,) colours beyond the margin, one per map
    baked : (H, W) bool or None, uncovered texels that already hold a value (margins baked
        from the surface across a seam): kept within the margin, the background beyond it
    fast : core.compiled.kernels or None (see :func:`nearest_sources`)
    prefilled : the maps were made holding their backgrounds: only baked texels beyond the
        margin are set to it
    """
    tile_cov = coverage[y0:y1, x0:x1]
    if tile_cov.all():
        return
    empty = ~tile_cov
    fill = np.zeros_like(empty)
    fy, fx, src_y, src_x = _margin_sources(coverage, empty, margin, x0, y0, fast)
    fill[fy, fx] = True
    rest = empty & ~fill
    if baked is not None and fy.size:
        copy = ~baked[fy + y0, fx + x0]
        fy, fx, src_y, src_x = fy[copy], fx[copy], src_y[copy], src_x[copy]
    if prefilled:
        rest = rest & baked[y0:y1, x0:x1] if baked is not None else None
    beyond = rest is not None and rest.any()
    W = coverage.shape[1]
    target, source = (fy + y0) * W + fx + x0, src_y * W + src_x
    for m, bg in zip(maps, backgrounds):
        if beyond:
            np.copyto(m[y0:y1, x0:x1], bg, where=rest[..., None])
        if fast is not None:
            fast.copy_texels(fy + y0, fx + x0, src_y, src_x, m)
            continue
        flat = m.reshape(-1, m.shape[-1])
        if not np.may_share_memory(flat, m):  # not a view: the map's rows are not whole
            m[np.divmod(target, W)] = m[np.divmod(source, W)]
            continue
        for c in range(flat.shape[1]):  # a channel at a time: 1-D gathers are the fastest
            channel = flat[:, c]
            channel[target] = channel[source]


def _margin_sources(coverage, empty, margin, x0, y0, fast=None):
    """The uncovered texels of a tile (``empty``, (h, w) bool, at (x0, y0)) within ``margin``
    of a covered texel, in the tile, and their nearest covered texels, in the map: four (k,)
    int arrays (rows, columns, source rows, source columns)."""
    none = np.zeros(0, dtype=np.intp)
    if margin <= 0:
        return none, none, none, none
    H, W = coverage.shape
    # only the uncovered part of the tile, plus the margin around it, matters
    rows = np.flatnonzero(empty.any(axis=1))
    cols = np.flatnonzero(empty.any(axis=0))
    ey0, ey1 = y0 + rows[0], y0 + rows[-1] + 1
    ex0, ex1 = x0 + cols[0], x0 + cols[-1] + 1
    hx0, hy0 = max(ex0 - margin, 0), max(ey0 - margin, 0)
    hx1, hy1 = min(ex1 + margin, W), min(ey1 + margin, H)
    region = coverage[hy0:hy1, hx0:hx1]
    if not region.any():
        return none, none, none, none
    wanted = np.zeros(region.shape, dtype=bool)
    wanted[ey0 - hy0:ey1 - hy0, ex0 - hx0:ex1 - hx0] = True
    index, sy, sx, _ = nearest_sources(region, margin, wanted, fast)
    ry, rx = np.divmod(index, hx1 - hx0)
    return ry + (hy0 - y0), rx + (hx0 - x0), sy.astype(np.intp) + hy0, sx.astype(np.intp) + hx0
