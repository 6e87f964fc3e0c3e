"""The bake: the paper's four steps, tile by tile.

1. rasterize the triangle soup into UV space; per texel the undisplaced position, the
   displacement evaluated on that texel, and the shading normal;
2. geometric displaced normals from the displaced position map (the Figure 1 fan kernel);
3. geometric normals the same way from the undisplaced (optionally blurred) position map;
4. displaced normal = normalize(shading + (2) - (3)), then tangent or object space.

The map is cut into tiles; each tile is rasterized with a halo (one texel for the kernel,
plus twice the blur radius) so tiles are independent: they run on a thread pool (numpy
releases the GIL) and memory stays bounded at any resolution. Margins follow in a second
tiled pass.
"""

import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from . import margin as _margin
from .normals import blur_soa, displaced_normals_soa, fan_normals_soa, normalize_soa
from .raster import RasterSetup, rasterize
from .errors import BakeCancelled, DisplacementError, MeshError, SettingsError
from .soup import TriangleSoup
from .tangent import NEUTRAL_OBJECT, NEUTRAL_TANGENT, TangentFrame

NORMAL_MAPS = ("normal", "geometric_normal", "geometric_displaced_normal", "displaced_normal")
POSITION_MAPS = ("position", "displaced_position")
ALL_MAPS = NORMAL_MAPS + POSITION_MAPS
SPACES = ("TANGENT", "OBJECT")
GREENS = ("OPENGL", "DIRECTX")
MAP_SETS = ("DISPLACED", "ALL")
MAX_SIZE = 32768
MAX_MARGIN = 1024
MAX_BLUR = 64
# bytes per texel of an output map: normal maps are float32 RGBA (so that Blender images take
# them without a copy), position maps float32 RGB
_NORMAL_MAP_BYTES = 16
_POSITION_MAP_BYTES = 12
# Tiles keep positions in float64 (relative to a point of the tile) and sum the fans in
# float32: the arms P_i - P_c are exact enough, and the sums twice as fast.
KERNEL_DTYPE = np.float32
# rough bytes per texel of a tile's float64 temporaries, per worker thread
_TILE_BYTES = 1200


@dataclass
class BakeSettings:
    """What to bake. Sizes in texels; ``space``, ``green`` and ``maps`` are upper-case names."""

    width: int = 1024
    height: int = 1024
    scale: float = 1.0
    space: str = "TANGENT"
    green: str = "OPENGL"
    margin: int = 16
    blur: int = 0
    maps: str = "DISPLACED"
    tile: int = 256
    threads: int = 0  # 0: one per core

    def validate(self):
        for name in ("width", "height", "margin", "blur", "tile", "threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise SettingsError(f"{name} must be a whole number, got {value!r}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if not 1 <= value <= MAX_SIZE:
                raise SettingsError(f"{name} must be between 1 and {MAX_SIZE} texels, got {value}")
        if not 0 <= self.margin <= MAX_MARGIN:
            raise SettingsError(f"margin must be between 0 and {MAX_MARGIN} texels, got {self.margin}")
        if not 0 <= self.blur <= MAX_BLUR:
            raise SettingsError(f"blur must be between 0 and {MAX_BLUR} texels, got {self.blur}")
        if self.tile < 16:
            raise SettingsError(f"tile must be at least 16 texels, got {self.tile}")
        try:
            scale = float(self.scale)
        except (TypeError, ValueError):
            raise SettingsError(f"scale must be a number, got {self.scale!r}") from None
        if not np.isfinite(scale):
            raise SettingsError("scale must be finite")
        for name, allowed in (("space", SPACES), ("green", GREENS), ("maps", MAP_SETS)):
            value = getattr(self, name)
            if value not in allowed:
                raise SettingsError(f"{name} must be one of {', '.join(a.lower() for a in allowed)}, got {value!r}")
        return self

    @property
    def map_names(self):
        return ALL_MAPS if self.maps == "ALL" else ("displaced_normal",)

    @property
    def worker_count(self):
        return self.threads or os.cpu_count() or 1


def estimate_memory(settings):
    """Bytes the bake will allocate at its peak (outputs plus the tiles in flight)."""
    texels = settings.width * settings.height
    halo = 1 + 2 * settings.blur
    tile = min(settings.tile, max(settings.width, settings.height)) + 2 * halo
    per_texel = sum(_NORMAL_MAP_BYTES if n in NORMAL_MAPS else _POSITION_MAP_BYTES
                    for n in settings.map_names) + 1  # + the coverage mask
    return (texels * per_texel
            + settings.worker_count * tile * tile * _TILE_BYTES)


@dataclass
class BakeResult:
    """Baked maps.

    Attributes
    ----------
    maps : dict of name -> (h, w, 3) float32; normal maps hold colours ``n * 0.5 + 0.5``
        (tangent or object space), position maps hold object-space positions
    coverage : (h, w) bool, texels covered by a triangle
    timings : dict of stage -> seconds, summed over worker threads
    skipped : int, triangles with zero UV area
    rgba : dict of name -> (h, w, 4) float32, the normal maps' storage with alpha 1 (the
        arrays in ``maps`` are views of these)
    """

    maps: dict
    coverage: np.ndarray
    settings: BakeSettings
    timings: dict = field(default_factory=dict)
    skipped: int = 0
    rgba: dict = field(default_factory=dict)

    @property
    def covered(self):
        return int(self.coverage.sum())


class _Clock:
    def __init__(self):
        self.lock = threading.Lock()
        self.totals = {}

    def add(self, stage, seconds):
        with self.lock:
            self.totals[stage] = self.totals.get(stage, 0.0) + seconds


def _tiles(width, height, size):
    return [(x, y, min(x + size, width), min(y + size, height))
            for y in range(0, height, size) for x in range(0, width, size)]


def _corner_tables(corners, dtype):
    """(t, 3, c) corner data -> [[(t,) array per channel] per corner], contiguous."""
    return [[np.ascontiguousarray(corners[:, k, c], dtype=dtype) for c in range(corners.shape[2])]
            for k in range(3)]


def _interp(tables, tri, weights):
    """Interpolate corner tables at texels: tri (h, w) intp, weights 3 arrays (h, w).
    Returns one (h, w) array per channel."""
    out = []
    for c in range(len(tables[0])):
        v = np.take(tables[0][c], tri) * weights[0]
        v += np.take(tables[1][c], tri) * weights[1]
        v += np.take(tables[2][c], tri) * weights[2]
        out.append(v)
    return out


def _displacement_values(displacement, P, N, u, v, scale):
    """Call the displacement on k texels; returns (k, 3) float64 offsets (heights along N)."""
    out = displacement(P, N, u, v)
    out = np.asarray(out, dtype=np.float64)
    k = P.shape[0]
    if out.ndim == 0:
        out = np.full(k, float(out))
    with np.errstate(invalid="ignore", over="ignore"):
        if out.shape == (k,):
            return out[:, None] * N * scale
        if out.shape == (k, 3):
            return out * scale
    raise DisplacementError(f"the displacement gave values of shape {out.shape} for {k} texels; "
                            f"expected ({k},) heights or ({k}, 3) offsets")


class _Baker:
    """One bake's shared state; its tile methods may run on several threads at once, each
    writing only its own tile of the outputs."""

    def __init__(self, soup, displacement, settings, clock):
        self.soup = soup
        self.displacement = displacement
        self.s = settings
        self.clock = clock
        self.halo = 1 + 2 * settings.blur
        t0 = time.perf_counter()
        self.setup = RasterSetup(soup.uvs, settings.width, settings.height)
        self.winding = self.setup.winding.astype(np.float32)
        self.islands = self.setup.islands
        self.positions = _corner_tables(soup.positions, np.float64)
        self.normals = _corner_tables(soup.normals, np.float32)
        self.tangents = (_corner_tables(soup.tangents, np.float32)
                         if settings.space == "TANGENT" else None)
        clock.add("raster", time.perf_counter() - t0)
        h, w = settings.height, settings.width
        self.rgba = {}
        self.maps = {}
        for name in settings.map_names:
            if name in NORMAL_MAPS:
                # RGBA, so that Blender images take the pixels without another copy
                self.rgba[name] = np.ones((h, w, 4), dtype=np.float32)
                self.maps[name] = self.rgba[name][..., :3]
            else:
                self.maps[name] = np.zeros((h, w, 3), dtype=np.float32)
        self.coverage = np.zeros((h, w), dtype=bool)
        self.nonfinite = 0
        self.lock = threading.Lock()

    def tile(self, box):
        """All of one tile's work, on whichever thread runs it."""
        state = self.prepare(box)
        if state is not None:
            self.displace(state)
            self.finish(state)

    def prepare(self, box):
        """Rasterize a tile with its halo and interpolate the texel values. None if empty.

        The region is always the tile plus a full halo on every side; the parts beyond the
        map are uncovered, so the kernels never need to special-case the map's border.
        Texel values are channel arrays over the region (garbage where uncovered).
        """
        s, clock = self.s, self.clock
        x0, y0, x1, y1 = box
        hl = self.halo
        rx0, ry0 = max(x0 - hl, 0), max(y0 - hl, 0)
        rx1, ry1 = min(x1 + hl, s.width), min(y1 + hl, s.height)
        t0 = time.perf_counter()
        tri, bary = rasterize(self.setup, rx0, ry0, rx1, ry1)
        pad = ((ry0 - (y0 - hl), (y1 + hl) - ry1), (rx0 - (x0 - hl), (x1 + hl) - rx1))
        if any(pad[0] + pad[1]):
            tri = np.pad(tri, pad, constant_values=-1)
            bary = np.pad(bary, pad + ((0, 0),))
        cov = tri >= 0
        t1 = time.perf_counter()
        clock.add("raster", t1 - t0)
        if not cov[hl:-hl, hl:-hl].any():
            return None
        tri0 = np.where(cov, tri, 0).astype(np.intp)
        b64 = [np.ascontiguousarray(bary[..., k]) for k in range(3)]
        b32 = [b.astype(np.float32) for b in b64]
        with np.errstate(invalid="ignore", divide="ignore"):
            n_raw = _interp(self.normals, tri0, b32)
            # a covered texel's UV is its centre (interpolating the snapped corners would
            # only add the snapping's error)
            rows, cols = cov.shape
            u = (np.arange(x0 - hl, x0 - hl + cols) + 0.5) / s.width
            v = (np.arange(y0 - hl, y0 - hl + rows) + 0.5) / s.height
            state = dict(box=box, cov=cov, tri=tri0, b32=b32, n_raw=n_raw,
                         P=_interp(self.positions, tri0, b64),
                         uv=np.broadcast_arrays(u[None, :], v[:, None]), N=normalize_soa(n_raw))
        clock.add("interpolate", time.perf_counter() - t1)
        return state

    def displace(self, state):
        """Evaluate the displacement of a prepared tile (the only step that calls user code)."""
        t0 = time.perf_counter()
        cov = state["cov"]
        P = np.stack([c[cov] for c in state["P"]], axis=1)
        N = np.stack([c[cov] for c in state["N"]], axis=1).astype(np.float64)
        D = _displacement_values(self.displacement, P, N, state["uv"][0][cov], state["uv"][1][cov],
                                 float(self.s.scale))
        bad = ~np.isfinite(D).all(axis=1)
        if bad.any():
            hl = self.halo
            inner = np.zeros(cov.shape, dtype=bool)
            inner[hl:-hl, hl:-hl] = True
            count = int((bad & inner[cov]).sum())
            with self.lock:
                self.nonfinite += count
            D[bad] = 0.0
        grids = []
        for c in range(3):
            g = np.zeros(cov.shape)
            g[cov] = D[:, c]
            grids.append(g)
        state["D"] = grids
        self.clock.add("displace", time.perf_counter() - t0)

    def finish(self, state):
        """Steps 2 to 4 on a displaced tile, and the encoded texels into the output maps."""
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            self._finish(state)

    def _finish(self, state):
        s, clock = self.s, self.clock
        t0 = time.perf_counter()
        x0, y0, x1, y1 = state["box"]
        hl = self.halo
        cov, tri = state["cov"], state["tri"]
        H, W = cov.shape
        # positions relative to a point of the tile keep float32 exact enough anywhere
        ref = [c[cov][0] for c in state["P"]]
        weight = cov.astype(KERNEL_DTYPE)
        base = [c - r for c, r in zip(state["P"], ref)]
        if s.blur:
            base = self._blur(base, cov, tri)
        displaced = [b + d for b, d in zip(base, state["D"])]
        k = (slice(hl - 1, H - hl + 1), slice(hl - 1, W - hl + 1))
        inner = (slice(hl, H - hl), slice(hl, W - hl))
        c = cov[inner]
        full = bool(weight[k].min() > 0)
        winding = np.where(c, np.take(self.winding, tri[inner]), 0).astype(np.float32)
        ns = [n[inner] for n in state["N"]]
        labels = None
        isl = np.take(self.islands, tri[k])
        seen = isl[cov[k]]
        if seen.min() != seen.max():
            labels = isl
        g, _ = fan_normals_soa([b[k] for b in base], weight[k], winding, ns, full, labels=labels)
        gd, _ = fan_normals_soa([d[k] for d in displaced], weight[k], winding, ns, full, labels=labels)
        g = [x.astype(np.float32, copy=False) for x in g]
        gd = [x.astype(np.float32, copy=False) for x in gd]
        t1 = time.perf_counter()
        clock.add("kernel", t1 - t0)

        vectors = {"displaced_normal": displaced_normals_soa(ns, g, gd)}
        if s.maps == "ALL":
            vectors.update(normal=ns, geometric_normal=g, geometric_displaced_normal=gd)
        if s.space == "TANGENT":
            b32 = [b[inner] for b in state["b32"]]
            tan = _interp(self.tangents, tri[inner], b32)
            sign = np.where(tan[3] < 0, np.float32(-1), np.float32(1))
            frame = TangentFrame([n[inner] for n in state["n_raw"]], tan[:3], sign)
            for name, vec in vectors.items():
                ts = frame.encode(vec)
                if s.green == "DIRECTX":
                    ts[1] = -ts[1]
                vectors[name] = ts
        out = (slice(y0, y1), slice(x0, x1))
        for name, vec in vectors.items():
            view = self.maps[name][out]
            for i in range(3):
                np.copyto(view[..., i], vec[i] * 0.5 + 0.5, where=c)
        if s.maps == "ALL":
            for name, chans in (("position", [p[inner] for p in state["P"]]),
                                ("displaced_position", [d[inner] + r for d, r in zip(displaced, ref)])):
                view = self.maps[name][out]
                for i in range(3):
                    np.copyto(view[..., i], chans[i], where=c, casting="unsafe")
        self.coverage[out] = c
        clock.add("encode", time.perf_counter() - t1)

    def _blur(self, chans, cov, tri):
        """Blur the undisplaced positions within each UV island of the region separately, so
        that islands touching in UV space do not mix."""
        isl = np.take(self.islands, tri)
        present = np.unique(isl[cov])
        if present.size == 1:
            return blur_soa(chans, cov.astype(np.float64), self.s.blur)
        out = [c.copy() for c in chans]
        for label in present:
            mine = cov & (isl == label)
            blurred = blur_soa(chans, mine.astype(np.float64), self.s.blur)
            for o, b in zip(out, blurred):
                o[mine] = b[mine]
        return out

    def margin_tile(self, box):
        t0 = time.perf_counter()
        names = list(self.maps)
        neutral = NEUTRAL_TANGENT if self.s.space == "TANGENT" else NEUTRAL_OBJECT
        backgrounds = [neutral if n in NORMAL_MAPS else np.zeros(3) for n in names]
        _margin.extend_tile([self.maps[n] for n in names], self.coverage, self.s.margin,
                            *box, backgrounds)
        self.clock.add("margin", time.perf_counter() - t0)


# how long a worker future is waited on before the generator yields a "still working" tick
_TICK = 0.05


def _wait(future):
    """Generator: wait for a future, yielding False at every tick; returns its result."""
    while True:
        try:
            return future.result(timeout=_TICK)
        except TimeoutError:
            yield False


def _run(tasks, fn, workers):
    """Generator: run fn over tasks on a pool of ``workers`` threads; yields True per task done
    and False while waiting. Closing it cancels the tasks not yet started."""
    if workers <= 1:
        for task in tasks:
            fn(task)
            yield True
        return
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(fn, task) for task in tasks]
        try:
            for f in futures:
                yield from _wait(f)
                yield True
        except BaseException:
            for f in futures:
                f.cancel()
            raise


def _run_split(baker, tiles, workers):
    """Generator for tiles whose displacement must stay on this thread: the pool rasterizes
    and finishes tiles while this thread evaluates the displacement, a few tiles ahead."""
    if workers <= 1:
        yield from _run(tiles, baker.tile, 1)
        return
    ahead = workers + 1
    with ThreadPoolExecutor(max_workers=workers) as pool:
        prepared = [pool.submit(baker.prepare, box) for box in tiles[:ahead]]
        finishing = []
        try:
            for i in range(len(tiles)):
                state = yield from _wait(prepared[i])
                prepared[i] = None
                if i + ahead < len(tiles):
                    prepared.append(pool.submit(baker.prepare, tiles[i + ahead]))
                if state is not None:
                    baker.displace(state)
                    finishing.append(pool.submit(baker.finish, state))
                else:
                    yield True
                while finishing and (finishing[0].done() or len(finishing) > ahead):
                    yield from _wait(finishing.pop(0))
                    yield True
            for f in finishing:
                yield from _wait(f)
                yield True
        except BaseException:
            for f in prepared + finishing:
                if f is not None:
                    f.cancel()
            raise


def iter_bake(soup, displacement, settings):
    """The bake as a generator, for front ends with their own event loop.

    Yields ``(done, total)`` steps, repeating the last one while workers are busy (about
    every 50 ms), and returns the :class:`BakeResult` (``StopIteration.value``). Closing the
    generator stops the bake; nothing outside it has been changed. Arguments as :func:`bake`.
    """
    if not isinstance(soup, TriangleSoup):
        raise TypeError("soup must be a TriangleSoup")
    settings.validate()
    if settings.space == "TANGENT" and soup.tangents is None:
        raise MeshError("tangent space needs tangents; bake in object space or supply them")
    clock = _Clock()
    baker = _Baker(soup, displacement, settings, clock)
    if baker.setup.active.size == 0:
        raise MeshError("the UV map covers no texel: every triangle has zero UV area or lies outside "
                        "the 0..1 UV square; unwrap the mesh into that square")
    tiles = _tiles(settings.width, settings.height, settings.tile)
    workers = min(settings.worker_count, len(tiles))
    total = 2 * len(tiles)
    done = 0
    yield done, total
    if getattr(displacement, "thread_safe", True):
        steps = _run(tiles, baker.tile, workers)
    else:
        steps = _run_split(baker, tiles, workers)
    for finished in steps:
        done += finished
        yield done, total
    if baker.nonfinite:
        raise DisplacementError(f"the displacement is not finite (NaN or infinite) at {baker.nonfinite} texels")
    if not baker.coverage.any():
        raise MeshError("the UV map covers no texel: every triangle lies outside the 0..1 UV square; "
                        "unwrap the mesh into that square")
    for finished in _run(tiles, baker.margin_tile, workers):
        done += finished
        yield done, total
    return BakeResult(baker.maps, baker.coverage, settings, dict(clock.totals), baker.setup.skipped,
                      baker.rgba)


def drive(steps, progress=None, cancelled=None):
    """Run an :func:`iter_bake` generator to the end; returns its result.

    ``progress(done, total)`` is called when a step completes; ``cancelled()`` is polled at
    every step and tick, and a true answer closes the generator and raises BakeCancelled.
    """
    last = None
    while True:
        try:
            step = next(steps)
        except StopIteration as stop:
            return stop.value
        if cancelled is not None and cancelled():
            steps.close()
            raise BakeCancelled()
        if progress is not None and step != last:
            progress(*step)
        last = step


def bake(soup, displacement, settings, progress=None, cancelled=None):
    """Bake the displaced normal map (and, with ``maps='ALL'``, the other maps).

    Parameters
    ----------
    soup : TriangleSoup
    displacement : callable ``(P (k, 3), N (k, 3), u (k,), v (k,)) -> (k,) heights or (k, 3)
        offsets``; an attribute ``thread_safe = False`` keeps every call on the calling thread
    settings : BakeSettings
    progress : callable ``(done, total)`` or None
    cancelled : callable returning True to stop (raises BakeCancelled) or None

    Returns
    -------
    BakeResult
    """
    return drive(iter_bake(soup, displacement, settings), progress, cancelled)
