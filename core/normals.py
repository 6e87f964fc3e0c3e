"""Normal maps from position maps: the triangle-fan kernel of the paper's Figure 1.

Each covered texel ``c`` and its eight neighbours ``P_0 .. P_7`` (counter-clockwise in UV
space) form a fan of eight triangles; the texel's geometric normal is the area-weighted sum

    N_c = sum_i M_i M_{i+1} (P_i - P_c) x (P_{i+1} - P_c),   indices mod 8,

with ``M_i`` the coverage of neighbour ``i``. Counter-clockwise order gives the outward
normal for triangles whose UVs wind counter-clockwise; mirrored (clockwise) UV islands are
corrected with the per-texel UV winding.
"""

import numpy as np

# neighbours (dx, dy) counter-clockwise, starting east; y grows with the row index (v up)
FAN_OFFSETS = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))
# a fan whose summed area is below this fraction of its squared arm lengths is degenerate
DEGENERATE_FAN = 1e-12


def fan_normals(positions, covered, winding, fallback):
    """Geometric normals with the Figure 1 kernel.

    Parameters
    ----------
    positions : (h, w, 3) float64, position map
    covered : (h, w) bool, coverage mask (texels outside the array count as uncovered)
    winding : (h, w) float64, +1 or -1, UV winding of the texel's triangle
    fallback : (h, w, 3) float64, unit normals used where the fan has no covered pair

    Returns
    -------
    normals : (h, w, 3) float64, unit normals (zero where not covered)
    valid : (h, w) bool, texels whose fan gave a normal
    """
    positions = np.pad(np.asarray(positions, dtype=np.float64), ((1, 1), (1, 1), (0, 0)))
    covered = np.pad(np.asarray(covered, dtype=bool), 1)
    return fan_normals_padded(positions, covered, winding, fallback)


def fan_normals_padded(positions, covered, winding, fallback):
    """:func:`fan_normals` of the inner texels of maps carrying a one-texel border.

    Parameters
    ----------
    positions : (h + 2, w + 2, 3) float64
    covered : (h + 2, w + 2) bool
    winding : (h, w) float64
    fallback : (h, w, 3) float64

    Returns
    -------
    normals : (h, w, 3) float64, valid : (h, w) bool, for the inner texels
    """
    H, W = covered.shape
    h, w = H - 2, W - 2
    chans = [np.ascontiguousarray(positions[..., i]) for i in range(3)]
    weight = covered.astype(np.float64)
    centre = [c[1:-1, 1:-1] for c in chans]
    arms = []
    scale = np.zeros((h, w))
    for dx, dy in FAN_OFFSETS:
        ys, xs = slice(1 + dy, 1 + dy + h), slice(1 + dx, 1 + dx + w)
        m = weight[ys, xs]
        arm = [(c[ys, xs] - cc) * m for c, cc in zip(chans, centre)]
        scale += arm[0] * arm[0] + arm[1] * arm[1] + arm[2] * arm[2]
        arms.append(arm)
    nx = np.zeros((h, w))
    ny = np.zeros((h, w))
    nz = np.zeros((h, w))
    for i in range(8):
        (ax, ay, az), (bx, by, bz) = arms[i], arms[(i + 1) % 8]
        nx += ay * bz - az * by
        ny += az * bx - ax * bz
        nz += ax * by - ay * bx
    length = np.sqrt(nx * nx + ny * ny + nz * nz)
    inner = covered[1:-1, 1:-1]
    valid = inner & (length > DEGENERATE_FAN * scale) & (length > 0)
    factor = np.where(valid, winding / np.where(valid, length, 1.0), 0.0)
    normals = np.stack([nx * factor, ny * factor, nz * factor], axis=-1)
    fill = inner & ~valid
    normals[fill] = fallback[fill]
    return normals, valid


def normalize(v, fallback=None):
    """Unit vectors along the last axis; zero-length ones become ``fallback`` (or stay zero)."""
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = length > 0
    out = v / np.where(ok, length, 1.0)
    if fallback is not None:
        out = np.where(ok, out, fallback)
    return out


def displaced_normals(shading, geometric, geometric_displaced):
    """Step 4 of the paper: normalize(shading + geometric_displaced - geometric).

    All arrays (..., 3) float64 unit vectors. Where the sum vanishes (a fold turning the
    surface around) the geometric displaced normal is used.
    """
    return normalize(shading + geometric_displaced - geometric, geometric_displaced)


def blur_positions(positions, covered, radius):
    """Blur a position map over covered texels only (a masked box filter applied twice).

    Parameters
    ----------
    positions : (h, w, 3) float64
    covered : (h, w) bool
    radius : int, box half-width in texels; the result at a texel depends on texels up to
        ``2 * radius`` away

    Returns
    -------
    (h, w, 3) float64, blurred at covered texels, unchanged elsewhere
    """
    if radius <= 0:
        return positions
    weight = covered.astype(np.float64)
    acc = positions * weight[..., None]
    for _ in range(2):
        for axis in (0, 1):
            acc = _box(acc, radius, axis)
            weight = _box(weight, radius, axis)
    out = positions.copy()
    w = weight[covered]
    out[covered] = acc[covered] / w[:, None]
    return out


def _box(a, r, axis):
    """Sum over a window of half-width r along axis (zero outside)."""
    n = a.shape[axis]
    pad = [(0, 0)] * a.ndim
    pad[axis] = (r + 1, r)
    c = np.cumsum(np.pad(a, pad), axis=axis)
    hi = np.take(c, np.arange(2 * r + 1, 2 * r + 1 + n), axis=axis)
    lo = np.take(c, np.arange(0, n), axis=axis)
    return hi - lo
