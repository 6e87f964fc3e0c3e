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
# the arms in the order of FAN_OFFSETS
_RING = ("E", "NE", "N", "NW", "W", "SW", "S", "SE")
# a fan whose summed area is below this fraction of its squared arm lengths is degenerate
DEGENERATE_FAN = 1e-12


def fan_normals(positions, covered, winding, fallback):
    """Geometric normals with the Figure 1 kernel.

    Parameters
    ----------
    positions : (h, w, 3) float, position map
    covered : (h, w) bool, coverage mask (texels outside the array count as uncovered)
    winding : (h, w) float, +1 or -1, UV winding of the texel's triangle
    fallback : (h, w, 3) float, unit normals used where the fan has no covered pair

    Returns
    -------
    normals : (h, w, 3) float64, unit normals (zero where not covered)
    valid : (h, w) bool, texels whose fan gave a normal
    """
    positions = np.asarray(positions, dtype=np.float64)
    chans = [np.pad(positions[..., i], 1) for i in range(3)]
    weight = np.pad(np.asarray(covered, dtype=np.float64), 1)
    fb = [np.asarray(fallback, dtype=np.float64)[..., i] for i in range(3)]
    normals, valid = fan_normals_soa(chans, weight, np.asarray(winding, dtype=np.float64), fb)
    out = np.stack(normals, axis=-1)
    out[~np.asarray(covered, dtype=bool)] = 0.0
    return out, valid


def fan_normals_soa(chans, weight, winding, fallback, full=None, dtype=None, labels=None):
    """The Figure 1 kernel on channel arrays with a one-texel border (the numpy path; its compiled twin
    is core.compiled.kernels.fans, inside the paper tile kernel).

    Parameters
    ----------
    chans : 3 arrays (h + 2, w + 2), float32 or float64, the x, y and z of the position map
    weight : (h + 2, w + 2) same dtype, coverage as 1 or 0
    winding : (h, w), +1 or -1 (0 where uncovered)
    fallback : 3 arrays (h, w), unit normals where the fan has no covered pair
    full : bool or None, whether every texel is covered (skips the masking); None: test it
    dtype : dtype of the fan sums (default: that of ``weight``); the arms P_i - P_c are
        differenced in the dtype of ``chans`` first, so float64 positions with float32 sums
        keep the precision of the differences at float32 speed
    labels : (h + 2, w + 2) int array or None: UV island of each texel; a neighbour from
        another island than the centre's counts as uncovered (islands that touch in UV space
        are usually far apart on the surface)

    Returns
    -------
    normals : 3 arrays (h, w), unit normals of the inner texels (fallback where invalid,
        undefined where uncovered)
    valid : (h, w) bool
    """
    if full is None:
        full = bool(weight.min() > 0)
    dtype = np.dtype(dtype or weight.dtype)
    weight = weight.astype(dtype, copy=False)
    arms = fan_arms(chans, dtype)
    if labels is not None or not full:
        arms = mask_arms(arms, weight, labels)
    nx, ny, nz = fan_sum(arms)
    # degenerate when the fan's area is negligible against its (axis) arm lengths
    scale = sum(a * a for name in ("E", "N", "W", "S") for a in arms[name])
    length = np.sqrt(nx * nx + ny * ny + nz * nz)
    valid = (weight[1:-1, 1:-1] > 0) & (length > DEGENERATE_FAN * scale) & (length > 0)
    factor = winding / np.where(valid, length, 1)
    out = []
    for n, fb in zip((nx, ny, nz), fallback):
        n *= factor
        out.append(np.where(valid, n, fb))
    return out, valid


def fan_arms(chans, dtype):
    """The eight arms P_i - P_c of every inner texel, from four difference maps (horizontal,
    vertical and the two diagonals) shared by neighbouring texels: the west arm of a texel is
    minus the east arm of its west neighbour, and so on.

    Parameters
    ----------
    chans : 3 arrays (h + 2, w + 2), positions
    dtype : dtype of the arms (differences are taken in the dtype of ``chans`` first)

    Returns
    -------
    dict of arm name (E, NE, N, NW, W, SW, S, SE) -> 3 arrays (h, w); W, S, SW and SE hold
    minus their arm (views of the shared difference maps)
    """
    H, W = chans[0].shape
    h, w = H - 2, W - 2

    def cast(a):
        return a.astype(dtype, copy=False)
    dx = [cast(c[:, 1:] - c[:, :-1]) for c in chans]
    dy = [cast(c[1:, :] - c[:-1, :]) for c in chans]
    dne = [cast(c[1:, 1:] - c[:-1, :-1]) for c in chans]
    dnw = [cast(c[1:, :-1] - c[:-1, 1:]) for c in chans]
    return {"E": [d[1:-1, 1:w + 1] for d in dx], "W": [d[1:-1, 0:w] for d in dx],
            "N": [d[1:h + 1, 1:-1] for d in dy], "S": [d[0:h, 1:-1] for d in dy],
            "NE": [d[1:h + 1, 1:w + 1] for d in dne], "SW": [d[0:h, 0:w] for d in dne],
            "NW": [d[1:h + 1, 0:w] for d in dnw], "SE": [d[0:h, 1:w + 1] for d in dnw]}


def mask_arms(arms, weight, labels=None):
    """Zero the arms to uncovered neighbours (and, with ``labels``, to neighbours of another UV
    island than the centre's). weight, labels : (h + 2, w + 2). Returns new arms."""
    h, w = weight.shape[0] - 2, weight.shape[1] - 2
    centre_label = None if labels is None else labels[1:-1, 1:-1]
    out = {}
    for name, (ddx, ddy) in zip(_RING, FAN_OFFSETS):
        ys, xs = slice(1 + ddy, 1 + ddy + h), slice(1 + ddx, 1 + ddx + w)
        m = weight[ys, xs]
        if centre_label is not None:
            m = m * (labels[ys, xs] == centre_label)
        out[name] = [a * m for a in arms[name]]
    return out


def fan_sum(arms):
    """sum_i a_i x a_(i+1) over the ring E NE N NW W SW S SE, regrouped (by antisymmetry alone,
    so it holds for masked arms too) as NE x (N - E) + NW x (W - N) + SW x (S - W) + SE x (E - S),
    written with the negated W, S, SW, SE of :func:`fan_arms`. Returns 3 arrays (h, w)."""
    E, N, W, S = arms["E"], arms["N"], arms["W"], arms["S"]
    nx, ny, nz = (np.zeros_like(E[0]) for _ in range(3))
    terms = ((True, arms["NE"], [n - e for n, e in zip(N, E)]),
             (False, arms["NW"], [a + n for a, n in zip(W, N)]),
             (True, arms["SW"], [a - b for a, b in zip(S, W)]),
             (False, arms["SE"], [e + a for e, a in zip(E, S)]))
    for positive, (ax, ay, az), (bx, by, bz) in terms:
        # nx += ay bz - az by, and so on; minus that for the negative terms
        add, sub = (np.add, np.subtract) if positive else (np.subtract, np.add)
        add(nx, ay * bz, out=nx)
        sub(nx, az * by, out=nx)
        add(ny, az * bx, out=ny)
        sub(ny, ax * bz, out=ny)
        add(nz, ax * by, out=nz)
        sub(nz, ay * bx, out=nz)
    return nx, ny, nz


def normalize_soa(v, fallback=None):
    """Unit vectors from 3 channel arrays; zero-length ones become ``fallback`` (or stay 0)."""
    length = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    ok = length > 0
    inv = 1 / np.where(ok, length, 1)
    out = [c * inv for c in v]
    if fallback is not None:
        out = [np.where(ok, c, f) for c, f in zip(out, fallback)]
    return out


def displaced_normals_soa(shading, geometric, geometric_displaced):
    """Step 4 on channel arrays: normalize(shading + geometric_displaced - geometric)."""
    return normalize_soa([s + gd - g for s, g, gd in zip(shading, geometric, geometric_displaced)],
                         geometric_displaced)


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

    All arrays (..., 3) unit vectors; :func:`displaced_normals_soa` on their channels.
    """
    split = [np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
             for a in (shading, geometric, geometric_displaced)]
    return np.stack(displaced_normals_soa(*split), axis=-1)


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
    (h, w, 3) float64, blurred at covered texels, unchanged elsewhere; :func:`blur_soa` on
    the channels
    """
    positions = np.asarray(positions, dtype=np.float64)
    if radius <= 0:
        return positions
    chans = [positions[..., i] for i in range(3)]
    return np.stack(blur_soa(chans, np.asarray(covered, dtype=np.float64), radius), axis=-1)


def blur_soa(chans, weight, radius):
    """The blur of :func:`blur_positions` on channel arrays (h, w), coverage ``weight`` 1 or 0
    (float64: the box filter's running sums need it). Returns new channel arrays, blurred
    where covered and unchanged elsewhere."""
    if radius <= 0:
        return chans
    wsum = weight
    acc = [c * weight for c in chans]
    for _ in range(2):
        for axis in (0, 1):
            acc = [_box(a, radius, axis) for a in acc]
            wsum = _box(wsum, radius, axis)
    covered = weight > 0
    inv = 1 / np.where(covered, wsum, 1)
    return [np.where(covered, a * inv, c) for a, c in zip(acc, chans)]


def _box(a, r, axis):
    """Sum over a window of half-width r along axis (zero outside)."""
    n = a.shape[axis]
    pad = [(0, 0)] * a.ndim
    pad[axis] = (r + 1, r)
    c = np.cumsum(np.pad(a, pad), axis=axis)
    hi = np.take(c, np.arange(2 * r + 1, 2 * r + 1 + n), axis=axis)
    lo = np.take(c, np.arange(0, n), axis=axis)
    return hi - lo
