"""The curvature map: the mean curvature of the displaced surface at each texel, from the baked
texels' displaced positions and displaced normals (object space) by differences between
neighbouring texels of the same UV island.

With the displaced surface's tangents ``X_x``, ``X_y`` along the map's axes and its unit normal's
rates ``n_x``, ``n_y``, the shape operator in that basis is ``G^-1 B`` with ``G_ij = X_i . X_j``
and ``B_ij = X_i . n_j`` (symmetrized), and the mean curvature is half its trace:

    H = (G_yy B_xx - 2 G_xy B_xy + G_xx B_yy) / (2 det G)

positive where the surface bulges toward its normal (the outside of a sphere of radius r holds
1 / r). Rates are central differences over one texel where both neighbours belong to the texel's
island, one-sided where only one does; a texel with neither in x or in y, or whose rates are
degenerate (a triangle of no area in 3D, a pole of a UV sphere), gets 0. The error is
that of the differences: ``(k h)^2 / 6`` of a wave of ``k`` radians per unit length over a texel
of ``h``, and the discretisation of the displaced normal (exact per texel with the smooth method,
the paper's step 4 with the paper's).

Arrays: maps ``(h, w, 3)`` with row 0 at v = 0 (x along the columns), labels ``(h, w)`` int,
-1 where a texel holds no value.
"""

import numpy as np

# rows of the map differenced at a time (with one row of context above and below): the
# temporaries stay a few hundred bytes per texel of a band
BAND = 256
# texels whose metric's determinant is below this fraction of its squared trace (rates along the
# two axes next to parallel, or one of them next to zero) get 0
DEGENERATE = 1e-6


def _rates(a, same_minus, same_plus):
    """Differences of ``a`` (..., n, c) along axis -2 over one texel: central where both
    neighbours count, one-sided where one does; returns (rates, ok)."""
    out = np.zeros_like(a)
    both = same_minus & same_plus
    fwd = same_plus & ~same_minus
    bwd = same_minus & ~same_plus
    inner = (slice(None),) * (a.ndim - 2)
    centre = a[inner + (slice(1, -1),)]
    plus, minus = a[inner + (slice(2, None),)], a[inner + (slice(None, -2),)]
    o = out[inner + (slice(1, -1),)]
    o[...] = np.where(both[..., None], (plus - minus) / 2, 0)
    o[...] += np.where(fwd[..., None], plus - centre, 0)
    o[...] += np.where(bwd[..., None], centre - minus, 0)
    return out, np.pad(both | fwd | bwd, [(0, 0)] * (both.ndim - 1) + [(1, 1)])


def _neighbours(labels):
    """(same as the left neighbour, same as the right one) along the last axis, for the texels
    1..n-2 of each row."""
    centre = labels[..., 1:-1]
    valid = centre >= 0
    return valid & (labels[..., :-2] == centre), valid & (labels[..., 2:] == centre)


def mean_curvature(position, normal, labels):
    """The mean curvature (h, w) float32 of the texels of ``labels`` >= 0 (0 elsewhere).

    Parameters
    ----------
    position : (h, w, 3) float, displaced object-space positions
    normal : (h, w, 3) float, the displaced surface's unit normals (object space)
    labels : (h, w) int, each texel's UV island (-1: no value)
    """
    h, w = labels.shape
    out = np.zeros((h, w), dtype=np.float32)
    for r0 in range(0, h, BAND):
        r1 = min(r0 + BAND, h)
        a0, a1 = max(r0 - 1, 0), min(r1 + 1, h)
        out[r0:r1] = _band(position[a0:a1], normal[a0:a1], labels[a0:a1])[r0 - a0:r0 - a0 + r1 - r0]
    return out


def _band(position, normal, labels):
    """:func:`mean_curvature` of a band of rows (its first and last rows only as context)."""
    x = np.asarray(position, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    # pad one texel on every side (no value there), so that every texel has two neighbours
    pad = ((1, 1), (1, 1))
    lab = np.pad(labels, pad, constant_values=-1)
    x = np.pad(x, pad + ((0, 0),))
    n = np.pad(n, pad + ((0, 0),))
    rates = []
    for axis in (1, 0):  # along x (columns), then y (rows)
        xs, ns, ls = (np.swapaxes(a, 0, 1) if axis == 0 else a for a in (x, n, lab))
        minus, plus = _neighbours(ls)
        dx, ok = _rates(xs, minus, plus)
        dn, _ = _rates(ns, minus, plus)
        if axis == 0:
            dx, dn, ok = np.swapaxes(dx, 0, 1), np.swapaxes(dn, 0, 1), np.swapaxes(ok, 0, 1)
        rates.append((dx, dn, ok))
    (xx, nx, okx), (xy, ny, oky) = rates
    gxx, gxy, gyy = (np.einsum("...c,...c->...", a, b) for a, b in ((xx, xx), (xx, xy), (xy, xy)))
    bxx, byy = np.einsum("...c,...c->...", xx, nx), np.einsum("...c,...c->...", xy, ny)
    bxy = 0.5 * (np.einsum("...c,...c->...", xx, ny) + np.einsum("...c,...c->...", xy, nx))
    det = gxx * gyy - gxy * gxy
    # a degenerate metric (a triangle of no area, a pole) has no curvature to speak of: 0
    good = okx & oky & (lab >= 0) & (det > DEGENERATE * (gxx + gyy) ** 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        curvature = (gyy * bxx - 2 * gxy * bxy + gxx * byy) / (2 * det)
    curvature = np.where(good & np.isfinite(curvature), curvature, 0.0)
    return curvature[1:-1, 1:-1].astype(np.float32)
