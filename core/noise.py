"""Blender's Perlin noise (the Noise Texture's fBM of a 3D vector, its Fac output), with its
gradient, in 64-bit floats: the expression language's ``noise()`` and the compiled twin of
Geometry Nodes groups whose nodes it covers (operators/bridge/node_twin.py).

The lattice, hash and gradients are Blender's (Jenkins' lookup3 hash of the cell's corner,
Perlin's 12 gradient directions, the quintic fade, the 0.982 scale of the signed noise, the
fBM's octaves with a fractional last one, the distortion's three noises at fixed offsets), so
the values agree with Blender's own evaluation to its 32-bit float rounding
(tests/blender/test_node_twin.py measures it). The gradient is the exact derivative of the
same formula (the noise is twice continuously differentiable: the fade's first and second
derivatives vanish at the cell faces).

Two implementations of one formula: ``SCALAR_SOURCE``, scalar code that the compiled path's
emitted kernels include (core.compiled.emit) and that :func:`scalar_noise` runs as plain
Python, and :func:`noise_gradient`, its numpy twin over arrays.
"""

import numpy as np

# the Noise Texture's inputs after its own clamping: detail in [0, 15], roughness >= 0
MAX_DETAIL = 15.0


# lookup3's final mix of three words: each step ``first ^= second; first -= rotate(second, k)``
_FINAL = (("c", "b", 14), ("a", "c", 11), ("b", "a", 25), ("c", "b", 16), ("a", "c", 4), ("b", "a", 14),
          ("c", "b", 24))


def _final_mix(words, mask, rot):
    """The final mix of the words a, b, c (Python ints or numpy uint64 arrays below 2**32); c."""
    for first, second, k in _FINAL:
        words[first] = ((words[first] ^ words[second]) - rot(words[second], k)) & mask
    return words["c"]


def _float32_offsets():
    """The distortion's three offsets (Blender's random_float3_offset(seed) for seeds 0, 1, 2:
    100 + 100 hash_float_to_float(seed, i)), in Blender's 32-bit floats."""
    mask = 0xFFFFFFFF

    def rot(x, k):
        return ((x << k) | (x >> (32 - k))) & mask

    def hash2(kx, ky):
        seed = (0xDEADBEEF + (2 << 2) + 13) & mask
        return _final_mix({"a": (seed + kx) & mask, "b": (seed + ky) & mask, "c": seed}, mask, rot)

    def bits(f):
        return int(np.array(f, dtype=np.float32).view(np.uint32))
    out = np.empty((3, 3))
    for seed in range(3):
        for i in range(3):
            h = np.float32(hash2(bits(float(seed)), bits(float(i)))) / np.float32(4294967295.0)
            out[seed, i] = float(np.float32(100.0) + np.float32(h) * np.float32(100.0))
    return out


OFFSETS = _float32_offsets()


def _gradient_table():
    """Perlin's 12 gradient directions by the last 4 bits of the hash (Blender's noise_grad):
    (16, 3), the coefficients of the corner's offset x, y, z."""
    table = np.zeros((16, 3))
    for h in range(16):
        table[h, 0 if h < 8 else 1] += -1.0 if h & 1 else 1.0
        table[h, 1 if h < 4 else 0 if h in (12, 14) else 2] += -1.0 if h & 2 else 1.0
    return table


GRADIENTS = _gradient_table()
SEED = 0xDEADBEEF + (3 << 2) + 13  # lookup3's initial words for three keys

# Scalar code (plain Python that numba compiles as it is): _noise_fbm(x, y, z, scale, detail,
# roughness, lacunarity, distortion) -> (value, d/dx, d/dy, d/dz). The emitted kernels paste it
# in (with ``math`` and ``np`` imported); scalar_noise() below runs it too.
SCALAR_SOURCE = '''
SEED = SEED_VALUE
GX = np.array(GX_VALUES)
GY = np.array(GY_VALUES)
GZ = np.array(GZ_VALUES)


def _noise_hash(kx, ky, kz):
    """Jenkins' lookup3 final mix of three words below 2**32 (Blender's hash), its last 4 bits."""
    m = 0xFFFFFFFF
    a = (SEED + kx) & m
    b = (SEED + ky) & m
    c = (SEED + kz) & m
HASH_STEPS
    return c & 15


def _noise_signed(x, y, z):
    """Blender's perlin_signed of a 3D point and its gradient (repeated every 100000 along each
    axis from 0, as C's fmod repeats it): the trilinear mix of the corners' gradient dots as a
    polynomial in the faded fractions (the same value as Blender's nested mix)."""
    if not -100000.0 < x < 100000.0:
        x -= 100000.0 * int(x / 100000.0)
    if not -100000.0 < y < 100000.0:
        y -= 100000.0 * int(y / 100000.0)
    if not -100000.0 < z < 100000.0:
        z -= 100000.0 * int(z / 100000.0)
    fx = math.floor(x)
    fy = math.floor(y)
    fz = math.floor(z)
    m = 0xFFFFFFFF
    X, Y, Z = int(fx) & m, int(fy) & m, int(fz) & m
    X1, Y1, Z1 = (X + 1) & m, (Y + 1) & m, (Z + 1) & m
    x, y, z = x - fx, y - fy, z - fz
    x1, y1, z1 = x - 1.0, y - 1.0, z - 1.0
    h0 = _noise_hash(X, Y, Z)
    h1 = _noise_hash(X1, Y, Z)
    h2 = _noise_hash(X, Y1, Z)
    h3 = _noise_hash(X1, Y1, Z)
    h4 = _noise_hash(X, Y, Z1)
    h5 = _noise_hash(X1, Y, Z1)
    h6 = _noise_hash(X, Y1, Z1)
    h7 = _noise_hash(X1, Y1, Z1)
    n0 = GX[h0] * x + GY[h0] * y + GZ[h0] * z
    n1 = GX[h1] * x1 + GY[h1] * y + GZ[h1] * z
    n2 = GX[h2] * x + GY[h2] * y1 + GZ[h2] * z
    n3 = GX[h3] * x1 + GY[h3] * y1 + GZ[h3] * z
    n4 = GX[h4] * x + GY[h4] * y + GZ[h4] * z1
    n5 = GX[h5] * x1 + GY[h5] * y + GZ[h5] * z1
    n6 = GX[h6] * x + GY[h6] * y1 + GZ[h6] * z1
    n7 = GX[h7] * x1 + GY[h7] * y1 + GZ[h7] * z1
    u = x * x * x * (x * (x * 6.0 - 15.0) + 10.0)
    v = y * y * y * (y * (y * 6.0 - 15.0) + 10.0)
    w = z * z * z * (z * (z * 6.0 - 15.0) + 10.0)
    du = 30.0 * x * x * x1 * x1
    dv = 30.0 * y * y * y1 * y1
    dw = 30.0 * z * z * z1 * z1
    k1 = n1 - n0
    k2 = n2 - n0
    k3 = n4 - n0
    k4 = n0 - n1 - n2 + n3
    k5 = n0 - n2 - n4 + n6
    k6 = n0 - n1 - n4 + n5
    k7 = n1 + n2 + n4 + n7 - n0 - n3 - n5 - n6
    value = n0 + k1 * u + k2 * v + k3 * w + k4 * u * v + k5 * v * w + k6 * w * u + k7 * u * v * w
    ou, ov, ow = 1.0 - u, 1.0 - v, 1.0 - w
    w0, w1, w2, w3 = ou * ov * ow, u * ov * ow, ou * v * ow, u * v * ow
    w4, w5, w6, w7 = ou * ov * w, u * ov * w, ou * v * w, u * v * w
    gx = (w0 * GX[h0] + w1 * GX[h1] + w2 * GX[h2] + w3 * GX[h3] + w4 * GX[h4] + w5 * GX[h5] + w6 * GX[h6]
          + w7 * GX[h7] + du * (k1 + k4 * v + k6 * w + k7 * v * w))
    gy = (w0 * GY[h0] + w1 * GY[h1] + w2 * GY[h2] + w3 * GY[h3] + w4 * GY[h4] + w5 * GY[h5] + w6 * GY[h6]
          + w7 * GY[h7] + dv * (k2 + k4 * u + k5 * w + k7 * u * w))
    gz = (w0 * GZ[h0] + w1 * GZ[h1] + w2 * GZ[h2] + w3 * GZ[h3] + w4 * GZ[h4] + w5 * GZ[h5] + w6 * GZ[h6]
          + w7 * GZ[h7] + dw * (k3 + k5 * v + k6 * u + k7 * u * v))
    return 0.982 * value, 0.982 * gx, 0.982 * gy, 0.982 * gz


def _noise_fbm(x, y, z, scale, detail, roughness, lacunarity, distortion):
    """The Noise Texture's Fac (3D, fBM, normalized) at vector (x, y, z) and its gradient."""
    px, py, pz = x * scale, y * scale, z * scale
    # the chain rule's matrix d(p)/d(x, y, z): scale times (I + distortion's Jacobian)
    jxx, jxy, jxz, jyx, jyy, jyz, jzx, jzy, jzz = scale, 0.0, 0.0, 0.0, scale, 0.0, 0.0, 0.0, scale
    if distortion != 0.0:
        d0, a0, b0, c0 = _noise_signed(px + OFFSET_00, py + OFFSET_01, pz + OFFSET_02)
        d1, a1, b1, c1 = _noise_signed(px + OFFSET_10, py + OFFSET_11, pz + OFFSET_12)
        d2, a2, b2, c2 = _noise_signed(px + OFFSET_20, py + OFFSET_21, pz + OFFSET_22)
        s = distortion * scale
        jxx, jxy, jxz = scale + s * a0, s * b0, s * c0
        jyx, jyy, jyz = s * a1, scale + s * b1, s * c1
        jzx, jzy, jzz = s * a2, s * b2, scale + s * c2
        px, py, pz = px + d0 * distortion, py + d1 * distortion, pz + d2 * distortion
    detail = min(max(detail, 0.0), 15.0)
    roughness = max(roughness, 0.0)
    fscale = 1.0
    amp = 1.0
    maxamp = 0.0
    total = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    n = int(detail)
    for _ in range(n + 1):
        t, ax, ay, az = _noise_signed(fscale * px, fscale * py, fscale * pz)
        total += t * amp
        tx += ax * amp * fscale
        ty += ay * amp * fscale
        tz += az * amp * fscale
        maxamp += amp
        amp *= roughness
        fscale *= lacunarity
    rmd = detail - math.floor(detail)
    if rmd != 0.0:
        t, ax, ay, az = _noise_signed(fscale * px, fscale * py, fscale * pz)
        total2 = total + t * amp
        k1 = (1.0 - rmd) * 0.5 / maxamp
        k2 = rmd * 0.5 / (maxamp + amp)
        value = k1 * total + k2 * total2 + 0.5
        gx = (k1 + k2) * tx + k2 * ax * amp * fscale
        gy = (k1 + k2) * ty + k2 * ay * amp * fscale
        gz = (k1 + k2) * tz + k2 * az * amp * fscale
    else:
        k1 = 0.5 / maxamp
        value = k1 * total + 0.5
        gx, gy, gz = k1 * tx, k1 * ty, k1 * tz
    # back through p(x, y, z): the gradient times the matrix
    return (value, gx * jxx + gy * jyx + gz * jzx, gx * jxy + gy * jyy + gz * jzy,
            gx * jxz + gy * jyz + gz * jzz)
'''
SCALAR_SOURCE = SCALAR_SOURCE.replace("SEED_VALUE", repr(SEED)).replace("HASH_STEPS\n", "".join(
    f"    {a} ^= {b}\n    {a} = ({a} - ((({b} << {k}) | ({b} >> {32 - k})) & m)) & m\n" for a, b, k in _FINAL))
for _c, _axis in enumerate("XYZ"):
    SCALAR_SOURCE = SCALAR_SOURCE.replace(f"G{_axis}_VALUES", repr([float(g) for g in GRADIENTS[:, _c]]))
for _r in range(3):
    for _c in range(3):
        SCALAR_SOURCE = SCALAR_SOURCE.replace(f"OFFSET_{_r}{_c}", repr(float(OFFSETS[_r, _c])))


def _settings(scale, detail, roughness, lacunarity, distortion):
    """The octaves as ``_noise_fbm`` runs them: (scale, the clamped detail's whole octaves as
    (frequency, amplitude) pairs, the fractional octave's (frequency, amplitude, rmd) or None,
    the amplitudes' sum, distortion), each number the double the loop computes."""
    detail = min(max(float(detail), 0.0), MAX_DETAIL)
    roughness = max(float(roughness), 0.0)
    fscale, amp, maxamp, octaves = 1.0, 1.0, 0.0, []
    for _ in range(int(detail) + 1):
        octaves.append((fscale, amp))
        maxamp += amp
        amp *= roughness
        fscale *= float(lacunarity)
    rmd = detail - np.floor(detail)
    last = (fscale, amp, float(rmd)) if rmd != 0.0 else None
    return float(scale), octaves, last, maxamp, float(distortion)


def fbm_source(name, scale=5.0, detail=2.0, roughness=0.5, lacunarity=2.0, distortion=0.0):
    """The source of ``name(x, y, z) -> (value, d/dx, d/dy, d/dz)``: ``_noise_fbm`` with these
    settings written in (its octaves unrolled, the distortion left out when 0), the same
    operations in the same order, so the same numbers; the compiled kernels call it (it calls
    ``_noise_signed`` of SCALAR_SOURCE)."""
    scale, octaves, last, maxamp, distortion = _settings(scale, detail, roughness, lacunarity, distortion)
    r = repr
    lines = [f"def {name}(x, y, z):", f"    px, py, pz = x * {r(scale)}, y * {r(scale)}, z * {r(scale)}",
             f"    jxx, jxy, jxz, jyx, jyy, jyz, jzx, jzy, jzz = {r(scale)}, 0.0, 0.0, 0.0, {r(scale)}, 0.0, 0.0, 0.0, "
             f"{r(scale)}"]
    if distortion != 0.0:
        s = distortion * scale
        for i in range(3):
            off = [r(float(OFFSETS[i, c])) for c in range(3)]
            lines.append(f"    d{i}, a{i}, b{i}, c{i} = _noise_signed(px + {off[0]}, py + {off[1]}, pz + {off[2]})")
        lines += [f"    jxx, jxy, jxz = {r(scale)} + {r(s)} * a0, {r(s)} * b0, {r(s)} * c0",
                  f"    jyx, jyy, jyz = {r(s)} * a1, {r(scale)} + {r(s)} * b1, {r(s)} * c1",
                  f"    jzx, jzy, jzz = {r(s)} * a2, {r(s)} * b2, {r(scale)} + {r(s)} * c2",
                  f"    px, py, pz = px + d0 * {r(distortion)}, py + d1 * {r(distortion)}, pz + d2 * {r(distortion)}"]
    lines.append("    total = 0.0\n    tx = 0.0\n    ty = 0.0\n    tz = 0.0")
    for fscale, amp in octaves:
        f, a = r(fscale), r(amp)
        lines += [f"    t, ax, ay, az = _noise_signed({f} * px, {f} * py, {f} * pz)", f"    total += t * {a}",
                  f"    tx += ax * {a} * {f}", f"    ty += ay * {a} * {f}", f"    tz += az * {a} * {f}"]
    if last is not None:
        fscale, amp, rmd = last
        f, a = r(fscale), r(amp)
        k1, k2 = (1.0 - rmd) * 0.5 / maxamp, rmd * 0.5 / (maxamp + amp)
        both = r(k1 + k2)
        lines += [f"    t, ax, ay, az = _noise_signed({f} * px, {f} * py, {f} * pz)",
                  f"    total2 = total + t * {a}", f"    value = {r(k1)} * total + {r(k2)} * total2 + 0.5",
                  *(f"    g{c} = {both} * t{c} + {r(k2)} * a{c} * {a} * {f}" for c in "xyz")]
    else:
        k1 = r(0.5 / maxamp)
        lines += [f"    value = {k1} * total + 0.5", f"    gx, gy, gz = {k1} * tx, {k1} * ty, {k1} * tz"]
    lines.append("    return (value, gx * jxx + gy * jyx + gz * jzx, gx * jxy + gy * jyy + gz * jzy,\n"
                 "            gx * jxz + gy * jyz + gz * jzz)")
    return "\n".join(lines) + "\n"


def _scalar_namespace():
    import math
    namespace = {"math": math, "np": np}
    exec(compile(SCALAR_SOURCE, "<core.noise>", "exec"), namespace)  # noqa: S102 - our own fixed source
    return namespace


_SCALAR = _scalar_namespace()


def scalar_noise(x, y, z, scale=5.0, detail=2.0, roughness=0.5, lacunarity=2.0, distortion=0.0):
    """The scalar code in plain Python at one point: (value, d/dx, d/dy, d/dz)."""
    return _SCALAR["_noise_fbm"](float(x), float(y), float(z), float(scale), float(detail), float(roughness),
                                 float(lacunarity), float(distortion))


# ----------------------------------------------------------------------------- the numpy twin

_MASK = np.uint64(0xFFFFFFFF)


def _rot(x, k):
    return ((x << np.uint64(k)) | (x >> np.uint64(32 - k))) & _MASK


def _hash3(kx, ky, kz):
    """Jenkins' lookup3 final mix of three (k,) uint64 words below 2**32 (Blender's hash)."""
    seed = np.uint64(SEED)
    return _final_mix({"a": (kx + seed) & _MASK, "b": (ky + seed) & _MASK, "c": (kz + seed) & _MASK}, _MASK, _rot)


def _signed(x, y, z):
    """perlin_signed and its gradient at (k,) arrays: ``_noise_signed``'s operations in its order."""
    x, y, z = (np.where(np.abs(c) < 100000.0, c, c - 100000.0 * np.trunc(c / 100000.0)) for c in (x, y, z))
    fx, fy, fz = np.floor(x), np.floor(y), np.floor(z)
    cell = [(c.astype(np.int64) & 0xFFFFFFFF).astype(np.uint64) for c in (fx, fy, fz)]
    step = [(c + np.uint64(1)) & _MASK for c in cell]
    x, y, z = x - fx, y - fy, z - fz
    x1, y1, z1 = x - 1.0, y - 1.0, z - 1.0
    n, h = [], []
    for corner in range(8):
        i, j, k = corner & 1, (corner >> 1) & 1, (corner >> 2) & 1
        hc = (_hash3(step[0] if i else cell[0], step[1] if j else cell[1], step[2] if k else cell[2])
              & np.uint64(15)).astype(np.intp)
        h.append(hc)
        n.append(GRADIENTS[hc, 0] * (x1 if i else x) + GRADIENTS[hc, 1] * (y1 if j else y)
                 + GRADIENTS[hc, 2] * (z1 if k else z))
    n0, n1, n2, n3, n4, n5, n6, n7 = n
    u = x * x * x * (x * (x * 6.0 - 15.0) + 10.0)
    v = y * y * y * (y * (y * 6.0 - 15.0) + 10.0)
    w = z * z * z * (z * (z * 6.0 - 15.0) + 10.0)
    du = 30.0 * x * x * x1 * x1
    dv = 30.0 * y * y * y1 * y1
    dw = 30.0 * z * z * z1 * z1
    k1, k2, k3 = n1 - n0, n2 - n0, n4 - n0
    k4 = n0 - n1 - n2 + n3
    k5 = n0 - n2 - n4 + n6
    k6 = n0 - n1 - n4 + n5
    k7 = n1 + n2 + n4 + n7 - n0 - n3 - n5 - n6
    value = n0 + k1 * u + k2 * v + k3 * w + k4 * u * v + k5 * v * w + k6 * w * u + k7 * u * v * w
    ou, ov, ow = 1.0 - u, 1.0 - v, 1.0 - w
    weights = (ou * ov * ow, u * ov * ow, ou * v * ow, u * v * ow, ou * ov * w, u * ov * w, ou * v * w, u * v * w)
    sums = []
    for axis in range(3):
        total = weights[0] * GRADIENTS[h[0], axis]
        for c in range(1, 8):
            total = total + weights[c] * GRADIENTS[h[c], axis]
        sums.append(total)
    gx = sums[0] + du * (k1 + k4 * v + k6 * w + k7 * v * w)
    gy = sums[1] + dv * (k2 + k4 * u + k5 * w + k7 * u * w)
    gz = sums[2] + dw * (k3 + k5 * v + k6 * u + k7 * u * v)
    return 0.982 * value, [0.982 * gx, 0.982 * gy, 0.982 * gz]


def noise_gradient(x, y, z, scale=5.0, detail=2.0, roughness=0.5, lacunarity=2.0, distortion=0.0):
    """The numpy twin of ``_noise_fbm`` at (k,) arrays x, y, z (the other arguments numbers):
    (value (k,), [d/dx, d/dy, d/dz] (k,) each)."""
    x, y, z = (np.asarray(c, dtype=np.float64) for c in (x, y, z))
    scale, detail, roughness = float(scale), float(detail), float(roughness)
    lacunarity, distortion = float(lacunarity), float(distortion)
    p = [x * scale, y * scale, z * scale]
    jac = [[np.full_like(x, scale if r == c else 0.0) for c in range(3)] for r in range(3)]
    if distortion != 0.0:
        moved = []
        for r in range(3):
            d, g = _signed(*[p[i] + OFFSETS[r, i] for i in range(3)])
            for c in range(3):
                jac[r][c] = jac[r][c] + distortion * scale * g[c]
            moved.append(p[r] + d * distortion)
        p = moved
    detail = min(max(detail, 0.0), MAX_DETAIL)
    roughness = max(roughness, 0.0)
    fscale, amp, maxamp = 1.0, 1.0, 0.0
    total = np.zeros_like(x)
    t_grad = [np.zeros_like(x) for _ in range(3)]
    for _ in range(int(detail) + 1):
        t, g = _signed(*[fscale * c for c in p])
        total += t * amp
        for i in range(3):
            t_grad[i] += g[i] * amp * fscale
        maxamp += amp
        amp *= roughness
        fscale *= lacunarity
    rmd = detail - np.floor(detail)
    if rmd != 0.0:
        t, g = _signed(*[fscale * c for c in p])
        k1, k2 = (1.0 - rmd) * 0.5 / maxamp, rmd * 0.5 / (maxamp + amp)
        value = k1 * total + k2 * (total + t * amp) + 0.5
        grad = [(k1 + k2) * t_grad[i] + k2 * g[i] * amp * fscale for i in range(3)]
    else:
        k1 = 0.5 / maxamp
        value = k1 * total + 0.5
        grad = [k1 * t_grad[i] for i in range(3)]
    return value, [sum(grad[r] * jac[r][c] for r in range(3)) for c in range(3)]


def noise(x, y, z, scale=5.0, detail=2.0, roughness=0.5, lacunarity=2.0, distortion=0.0):
    """The values alone (the numpy twin)."""
    return noise_gradient(x, y, z, scale, detail, roughness, lacunarity, distortion)[0]
