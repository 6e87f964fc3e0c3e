"""Prototype, not shipped: the fan kernel (core.normals.fan_normals_soa) compiled by numba, against
the numpy path at 4096 (256 tiles of 256 texels and the one-texel ring, the float32 sums of
the bake's tiles, positions in float64 relative to a point of the tile), with and without
masking. The kernel repeats the numpy path's operations in its order, so that the two agree.

    pip install --target /tmp/nbsite numba        (numba and llvmlite, outside the .venv)
    PYTHONPATH=/tmp/nbsite .venv/bin/python tools/numba_fan.py

Prints the compile (or cache load) time of the first call, the CPU seconds of each path, and
the largest difference in the encoded colour (n * 0.5 + 0.5).
"""

import importlib.util
import os
import sys
import time

import numba
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
spec = importlib.util.spec_from_file_location("_dnb_bake_loader", os.path.join(ROOT, "bake.py"))
loader = importlib.util.module_from_spec(spec)
spec.loader.exec_module(loader)
loader.load_package()
from displaced_normals.core.normals import DEGENERATE_FAN, fan_normals_soa  # noqa: E402

T, N = 256, 4096


@numba.njit(inline="always")
def arm(c, Y, X, dy, dx, neg, mm):
    """P_n - P_c (or, neg, P_c - P_n) in float64, cast to float32, masked."""
    if neg:
        return np.float32(c[Y, X] - c[Y + dy, X + dx]) * mm
    return np.float32(c[Y + dy, X + dx] - c[Y, X]) * mm


@numba.njit(cache=True, boundscheck=False)
def fan_nb(cx, cy, cz, weight, labels, winding, fbx, fby, fbz, ox, oy, oz, valid, degenerate):
    """fan_normals_soa's normals and validity, a texel at a time (float32 sums)."""
    H, W = weight.shape
    h, w = H - 2, W - 2
    # E NE N NW W SW S SE, (dx, dy); W, SW, S, SE negated, as core.normals.fan_arms keeps them
    offs = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))
    negs = (False, False, False, False, True, True, True, True)
    ax = np.empty(8, np.float32)
    ay = np.empty(8, np.float32)
    az = np.empty(8, np.float32)
    for y in range(h):
        for x in range(w):
            Y, X = y + 1, x + 1
            lc = labels[Y, X]
            for i in range(8):
                dx, dy = offs[i]
                mm = weight[Y + dy, X + dx]
                if labels[Y + dy, X + dx] != lc:
                    mm = np.float32(0.0)
                ax[i] = arm(cx, Y, X, dy, dx, negs[i], mm)
                ay[i] = arm(cy, Y, X, dy, dx, negs[i], mm)
                az[i] = arm(cz, Y, X, dy, dx, negs[i], mm)
            nx = np.float32(0.0)
            ny = np.float32(0.0)
            nz = np.float32(0.0)
            # NE x (N - E) - NW x (W' + N) + SW' x (S' - W') - SE' x (E + S')
            for t in range(4):
                a = (1, 3, 5, 7)[t]
                if t == 0:
                    bx, by, bz = ax[2] - ax[0], ay[2] - ay[0], az[2] - az[0]
                elif t == 1:
                    bx, by, bz = ax[4] + ax[2], ay[4] + ay[2], az[4] + az[2]
                elif t == 2:
                    bx, by, bz = ax[6] - ax[4], ay[6] - ay[4], az[6] - az[4]
                else:
                    bx, by, bz = ax[0] + ax[6], ay[0] + ay[6], az[0] + az[6]
                if t % 2 == 0:
                    nx = nx + ay[a] * bz
                    nx = nx - az[a] * by
                    ny = ny + az[a] * bx
                    ny = ny - ax[a] * bz
                    nz = nz + ax[a] * by
                    nz = nz - ay[a] * bx
                else:
                    nx = nx - ay[a] * bz
                    nx = nx + az[a] * by
                    ny = ny - az[a] * bx
                    ny = ny + ax[a] * bz
                    nz = nz - ax[a] * by
                    nz = nz + ay[a] * bx
            scale = np.float32(0.0)
            for i in (0, 2, 4, 6):
                scale = scale + ax[i] * ax[i]
                scale = scale + ay[i] * ay[i]
                scale = scale + az[i] * az[i]
            length = np.sqrt(nx * nx + ny * ny + nz * nz)
            ok = weight[Y, X] > 0 and length > degenerate * scale and length > 0
            valid[y, x] = ok
            if ok:
                f = winding[y, x] / length
                ox[y, x] = nx * f
                oy[y, x] = ny * f
                oz[y, x] = nz * f
            else:
                ox[y, x] = fbx[y, x]
                oy[y, x] = fby[y, x]
                oz[y, x] = fbz[y, x]


def tile_data(rng, ty, tx):
    """A displaced sphere's positions on tile (ty, tx) of the 4096 map, a few holes, two islands."""
    v = (np.arange(ty * T - 1, ty * T + T + 1) + 0.5) / N
    u = (np.arange(tx * T - 1, tx * T + T + 1) + 0.5) / N
    U, V = np.meshgrid(u, v)
    th, ph = U * 2 * np.pi, V * np.pi
    r = 1 + 0.02 * np.sin(600 * U * V) + 0.01 * np.sin(17 * np.cos(th))
    P = [r * np.sin(ph) * np.cos(th), r * np.sin(ph) * np.sin(th), r * np.cos(ph)]
    P = [p - p[1, 1] for p in P]
    covered = rng.random(U.shape) > 0.02
    labels = np.where(U > 0.5, 1, 0).astype(np.int64)
    winding = np.where(covered[1:-1, 1:-1], 1.0, 0.0).astype(np.float32)
    fb = [np.zeros((T, T), np.float32), np.zeros((T, T), np.float32), np.ones((T, T), np.float32)]
    return P, covered.astype(np.float32), labels, winding, fb


def compiled(P, weight, labels, winding, fb):
    outs = [np.empty((T, T), np.float32) for _ in range(3)]
    valid = np.empty((T, T), np.bool_)
    fan_nb(*P, weight, labels, winding, *fb, *outs, valid, np.float32(DEGENERATE_FAN))
    return outs, valid


def compare(data, masked):
    """CPU seconds of 256 tiles each way (medians of 3) and the largest encoded difference."""
    times = {"numpy": [], "numba": []}
    worst = 0.0
    for _ in range(3):
        for name in times:
            t0 = time.process_time()
            for k in range(256):
                P, weight, labels, winding, fb = data[k % len(data)]
                if name == "numba":
                    compiled(P, weight, labels, winding, fb)
                elif masked:
                    fan_normals_soa(P, weight, winding, fb, False, labels=labels)
                else:
                    fan_normals_soa(P, weight, winding, fb, True)
            times[name].append(time.process_time() - t0)
    for P, weight, labels, winding, fb in data:
        ref, ref_valid = (fan_normals_soa(P, weight, winding, fb, False, labels=labels) if masked
                          else fan_normals_soa(P, weight, winding, fb, True))
        outs, valid = compiled(P, weight, labels, winding, fb)
        assert (valid == ref_valid).all()
        worst = max([worst] + [float(np.abs((o * 0.5 + 0.5) - (r * 0.5 + 0.5)).max()) for o, r in zip(outs, ref)])
    return float(np.median(times["numpy"])), float(np.median(times["numba"])), worst


def main():
    rng = np.random.default_rng(0)
    data = [tile_data(rng, ty, tx) for ty in range(4) for tx in range(4)]
    t0 = time.perf_counter()
    compiled(*data[0])
    print(f"numba {numba.__version__}, first call (compile, or load from the cache) {time.perf_counter() - t0:.2f} s")
    full = [(P, np.ones_like(w), np.zeros_like(lab), np.ones_like(win), fb) for P, w, lab, win, fb in data]
    for label, cases, masked in (("holes, two islands (masked)", data, True), ("full coverage", full, False)):
        a, b, worst = compare(cases, masked)
        print(f"{label}: numpy {a:.3f} s, numba {b:.3f} s, {a / b:.2f}x; largest encoded difference {worst:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
