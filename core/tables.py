"""Corner tables: the mesh's per-corner data (positions, normals, tangents) in the layout each
path's interpolation reads, and the interpolation at texels. The compiled path's tables hold a
triangle's corners together (:func:`triangle_tables`: core.compiled.kernels reads a triangle's
corners in one or two memory lines), numpy's a channel of a corner for all triangles
(:func:`channel_tables`, for ``np.take``).
"""

import numpy as np


def channel_tables(corners, dtype):
    """(t, 3, c) corner data -> (3, c, t) contiguous ``dtype`` (the numpy path's tables: each
    corner's channel a contiguous row for ``np.take``; the compiled path's are
    :func:`triangle_tables`)."""
    return np.ascontiguousarray(np.transpose(corners, (1, 2, 0)), dtype=dtype)


def triangle_tables(corners, dtype):
    """(t, 3, c) corner data as a contiguous ``dtype`` array of that shape (the compiled path's
    tables: a triangle's corners in one or two memory lines, where a texel reads them all)."""
    return np.ascontiguousarray(corners, dtype=dtype)


def corner_views(table):
    """(3, c, t) corner table (:func:`channel_tables`) -> [[(t,) array per channel] per corner],
    contiguous views of it."""
    return [[table[k, c] for c in range(table.shape[1])] for k in range(table.shape[0])]


def interpolate(tables, tri, weights):
    """Interpolate corner tables at texels: tri (h, w) intp, weights 3 arrays (h, w); ``tables``
    a list per corner of (t,) arrays per channel (:func:`corner_views`), or a (t, 3, c) table
    (:func:`triangle_tables`). Returns one (h, w) array per channel."""
    if isinstance(tables, np.ndarray):
        # the texels' triangles gathered at once, their corners together
        rows = tables[tri]
        corners = [[rows[..., k, c] for c in range(rows.shape[-1])] for k in range(3)]
    else:
        corners = [[np.take(channel, tri) for channel in corner] for corner in tables]
    out = []
    for c in range(len(corners[0])):
        v = corners[0][c] * weights[0]
        v += corners[1][c] * weights[1]
        v += corners[2][c] * weights[2]
        out.append(v)
    return out
