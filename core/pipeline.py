"""The bake, tile by tile, by one of two methods (``BakeSettings.method``).

'PAPER', the paper's four steps:

1. rasterize the triangle soup into UV space; per texel the undisplaced position, the
   displacement evaluated on that texel, and the shading normal;
2. geometric displaced normals from the displaced position map (the Figure 1 fan kernel);
3. geometric normals the same way from the undisplaced (optionally blurred) position map;
4. displaced normal = normalize(shading + (2) - (3)), then tangent or object space.

'SMOOTH' (the default, ``core/smooth.py``): rasterize as in 1; per texel a point of the smooth
surface the mesh stands for and its normal, the displacement there and at four points a
fraction of a texel around it (or its exact derivatives), and the normal of the displaced
surface from those derivatives, then tangent or object space.

The map is cut into tiles; for the paper's method each tile is rasterized with a halo (one
texel for the kernel, plus twice the blur radius; the smooth method needs none) so tiles are
independent: they run on a thread pool (numpy releases the GIL) and memory stays bounded at
any resolution. Margins follow in a second tiled pass.
"""

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from . import displacement as _displacement
from . import margin as _margin
from . import smooth as _smooth
from .errors import BakeCancelled, DisplacementError, MeshError
from .normals import blur_soa, displaced_normals_soa, fan_normals_soa, normalize_soa
from .raster import RasterSetup, rasterize
from .settings import (ALL_MAPS, GREENS, MAP_SETS, MAX_BLUR, MAX_MARGIN, MAX_SIZE,  # noqa: F401 (re-exported)
                       METHODS, NORMAL_MAPS, POSITION_MAPS, SPACES, BakeSettings)
from .soup import TriangleSoup
from .tangent import NEUTRAL_OBJECT, NEUTRAL_TANGENT, TangentFrame

# Tiles keep positions in float64 (relative to a point of the tile) and sum the fans in
# float32: the arms P_i - P_c are exact enough, and the sums twice as fast.
KERNEL_DTYPE = np.float32
# rough bytes per texel of a tile's float64 temporaries, per worker thread (measured with
# tracemalloc at 256 x 256 texels: 555 for the paper's method, 850 for the smooth one, whose
# stencil holds the base, its normal and two directions of motion per texel)
TILE_BYTES = 1200
TILE_BYTES_SMOOTH = 1600
NO_TEXEL = ("the UV map covers no texel: every triangle has zero UV area or lies outside the "
            "0..1 UV square; unwrap the mesh into that square")


def halo_of(settings):
    """Texels of halo a tile needs around it: the paper's fan reads one texel beyond, the blur
    twice its radius more; the smooth method reads none."""
    return 0 if settings.method == "SMOOTH" else 1 + 2 * settings.blur


def estimate_memory(settings):
    """Bytes the bake will allocate at its peak (outputs plus the tiles in flight)."""
    tile = min(settings.tile, max(settings.width, settings.height)) + 2 * halo_of(settings)
    per_texel = TILE_BYTES_SMOOTH if settings.method == "SMOOTH" else TILE_BYTES
    return settings.output_bytes() + settings.worker_count * tile * tile * per_texel


@dataclass
class BakeResult:
    """Baked maps.

    Attributes
    ----------
    maps : dict of name -> (h, w, 3) float32; normal maps hold colours ``n * 0.5 + 0.5``
        (tangent or object space), position maps hold object-space positions
    coverage : (h, w) bool, texels covered by a triangle
    settings : BakeSettings, as baked
    timings : dict of stage -> seconds, summed over worker threads
    skipped : int, triangles with zero UV area
    rgba : dict of name -> (h, w, 4) float32, the normal maps' storage with alpha 1 (the
        arrays in ``maps`` are views of these)
    warnings : list of str, what the user should know about a bake that succeeded
    """

    maps: dict
    coverage: np.ndarray
    settings: BakeSettings
    timings: dict = field(default_factory=dict)
    skipped: int = 0
    rgba: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)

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


@dataclass
class _Tile:
    """One tile's texel values on its region: the tile plus a halo of ``halo`` texels on
    every side, ``(H, W) = (y1 - y0 + 2 halo, x1 - x0 + 2 halo)``. Lists are channel arrays
    (one (H, W) array per component); values where ``covered`` is False are undefined.

    Attributes
    ----------
    box : (x0, y0, x1, y1) int, the tile in the map
    covered : (H, W) bool
    triangle : (H, W) intp, covering triangle (0 where uncovered)
    bary : 3 arrays (H, W) float64, barycentric weights
    bary32 : the same, float32
    normal_raw : 3 arrays (H, W) float32, interpolated (unnormalized) corner normals
    normal : 3 arrays (H, W) float32, unit shading normals
    position : 3 arrays (H, W) float64, undisplaced object-space positions on the flat
        triangles (the paper's method; None for the smooth one, whose stencil has its base's)
    uv : 2 arrays (H, W) float64, texel-centre UVs
    offset : 3 arrays (H, W) float64, the displacement (zero where uncovered), or None
        before :meth:`_Baker.displace` (the paper's method; the smooth one keeps its offsets
        with its rates)
    stencil : the smooth method's :class:`~core.smooth.Stencil` of the covered texels, or None
    rates : the smooth method's rates of the displacement over the stencil (see
        :func:`core.smooth.rates`), or None before :meth:`_Baker.displace`
    """

    box: tuple
    covered: np.ndarray
    triangle: np.ndarray
    bary: list
    bary32: list
    normal_raw: list
    normal: list
    position: list
    uv: list
    offset: list = None
    stencil: object = None
    rates: object = None


class _Baker:
    """One bake's shared state; its tile methods may run on several threads at once, each
    writing only its own tile of the outputs."""

    def __init__(self, soup, displacement, settings, clock):
        self.soup = soup
        self.displacement = displacement
        self.settings = settings
        self.clock = clock
        self.halo = halo_of(settings)
        t0 = time.perf_counter()
        self.setup = RasterSetup(soup.uvs, settings.width, settings.height)
        self.winding = self.setup.winding.astype(np.float32)
        self.surface = self.islands = self.positions = None
        if settings.method == "PAPER":
            self.islands = self.setup.islands
            self.positions = _corner_tables(soup.positions, np.float64)
        self.normals = _corner_tables(soup.normals, np.float32)
        self.tangents = (_corner_tables(soup.tangents, np.float32)
                         if settings.space == "TANGENT" else None)
        t1 = time.perf_counter()
        clock.add("raster", t1 - t0)
        if settings.method == "SMOOTH":
            self.surface = _smooth.SmoothSurface(soup, self.setup)
            self.step = _smooth.step_for(displacement)
            clock.add("smooth base", time.perf_counter() - t1)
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
        tile = self.prepare(box)
        if tile is not None:
            self.displace(tile)
            self.finish(tile)

    def prepare(self, box):
        """Rasterize a tile with its halo and interpolate the texel values: a :class:`_Tile`,
        or None when no texel of the tile is covered.

        The region is always the tile plus a full halo on every side; the parts beyond the
        map are uncovered, so the kernels never need to special-case the map's border.
        """
        settings, halo = self.settings, self.halo
        x0, y0, x1, y1 = box
        rx0, ry0 = max(x0 - halo, 0), max(y0 - halo, 0)
        rx1, ry1 = min(x1 + halo, settings.width), min(y1 + halo, settings.height)
        t0 = time.perf_counter()
        tri, bary = rasterize(self.setup, rx0, ry0, rx1, ry1)
        pad = ((ry0 - (y0 - halo), (y1 + halo) - ry1), (rx0 - (x0 - halo), (x1 + halo) - rx1))
        if any(pad[0] + pad[1]):
            tri = np.pad(tri, pad, constant_values=-1)
            bary = np.pad(bary, pad + ((0, 0),))
        covered = tri >= 0
        t1 = time.perf_counter()
        self.clock.add("raster", t1 - t0)
        rows, cols = covered.shape
        if not covered[halo:rows - halo, halo:cols - halo].any():
            return None
        triangle = np.where(covered, tri, 0).astype(np.intp)
        b64 = [np.ascontiguousarray(bary[..., k]) for k in range(3)]
        b32 = [b.astype(np.float32) for b in b64]
        with np.errstate(invalid="ignore", divide="ignore"):
            n_raw = _interp(self.normals, triangle, b32)
            # a covered texel's UV is its centre (interpolating the snapped corners would
            # only add the snapping's error)
            u = (np.arange(x0 - halo, x0 - halo + cols) + 0.5) / settings.width
            v = (np.arange(y0 - halo, y0 - halo + rows) + 0.5) / settings.height
            tile = _Tile(box=box, covered=covered, triangle=triangle, bary=b64, bary32=b32,
                         normal_raw=n_raw, normal=normalize_soa(n_raw),
                         position=None if self.positions is None else _interp(self.positions, triangle, b64),
                         uv=list(np.broadcast_arrays(u[None, :], v[:, None])))
        t2 = time.perf_counter()
        self.clock.add("interpolate", t2 - t1)
        if self.surface is not None:
            tile.stencil = _smooth.make_stencil(
                self.surface, self.soup, triangle[covered], np.stack([b[covered] for b in b64], axis=1),
                np.stack([c[covered] for c in tile.uv], axis=1), (settings.width, settings.height), self.step)
            self.clock.add("smooth base", time.perf_counter() - t2)
        return tile

    def points(self, tile):
        """The covered texels of a tile as a :class:`~core.displacement.SurfacePoints` record."""
        covered = tile.covered
        return _displacement.SurfacePoints(
            triangle=tile.triangle[covered],
            barycentric=np.stack([b[covered] for b in tile.bary], axis=1),
            position=np.stack([c[covered] for c in tile.position], axis=1),
            normal=np.stack([c[covered] for c in tile.normal], axis=1).astype(np.float64),
            uv=np.stack([c[covered] for c in tile.uv], axis=1),
            soup=self.soup)

    def displace(self, tile):
        """Evaluate the displacement of a prepared tile (the only step that calls user code)."""
        t0 = time.perf_counter()
        covered = tile.covered
        scale = float(self.settings.scale)
        if tile.stencil is not None:
            tile.rates = _smooth.rates(tile.stencil, self.displacement, scale, self.settings.maps == "ALL")
            self.clock.add("displace", time.perf_counter() - t0)
            return
        offsets = _displacement.evaluate(self.displacement, self.points(tile), scale)
        bad = ~np.isfinite(offsets).all(axis=1)
        if bad.any():
            inner = np.zeros(covered.shape, dtype=bool)
            inner[self._inner(tile)] = True
            self._count_nonfinite(bad & inner[covered])
            offsets[bad] = 0.0
        tile.offset = _scatter(offsets.T, covered)
        self.clock.add("displace", time.perf_counter() - t0)

    def _count_nonfinite(self, bad):
        count = int(bad.sum())
        if count:
            with self.lock:
                self.nonfinite += count

    def finish(self, tile):
        """Steps 2 to 4 on a displaced tile, and the encoded texels into the output maps."""
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            t0 = time.perf_counter()
            if tile.stencil is not None:
                vectors, positions = self._smooth_normals(tile)
            else:
                vectors, positions = self._kernels(tile)
            t1 = time.perf_counter()
            self.clock.add("kernel", t1 - t0)
            if self.settings.space == "TANGENT":
                vectors = self._to_tangent_space(tile, vectors)
            self._store(tile, vectors, positions)
            self.clock.add("encode", time.perf_counter() - t1)

    def _inner(self, tile):
        """Slices of the tile itself within its region."""
        H, W = tile.covered.shape
        return slice(self.halo, H - self.halo), slice(self.halo, W - self.halo)

    def _smooth_normals(self, tile):
        """The smooth method's object-space normals of the tile's texels, from the displacement's
        rates over the stencil. Returns what :meth:`_kernels` returns."""
        covered, stencil = tile.covered, tile.stencil
        offsets, rates = tile.rates
        normals, offsets, bad = _smooth.displaced_normals(stencil, offsets, rates)
        self._count_nonfinite(bad)
        inner = self._inner(tile)
        displaced = [n[inner].astype(np.float32) for n in _scatter(normals, covered)]
        vectors = {"displaced_normal": displaced}
        positions = None
        if self.settings.maps == "ALL":
            base = _scatter(stencil.base, covered)
            vectors.update(normal=[n[inner] for n in tile.normal], geometric_displaced_normal=displaced,
                           geometric_normal=[n[inner].astype(np.float32)
                                             for n in _scatter(stencil.base_normal, covered)])
            positions = ([b[inner] for b in base],
                         [b[inner] + d[inner] for b, d in zip(base, _scatter(offsets, covered))])
        return vectors, positions

    def _kernels(self, tile):
        """Steps 2 to 4: the object-space normals of the tile's texels.

        Returns the dict of map name -> 3 channel arrays (h, w) of unit vectors, and the
        (undisplaced, displaced) object-space positions of the tile, 3 channel arrays (h, w)
        each (None unless the position maps are baked)."""
        halo, covered = self.halo, tile.covered
        H, W = covered.shape
        # positions relative to a point of the tile keep float32 exact enough anywhere
        origin = [c[covered][0] for c in tile.position]
        weight = covered.astype(KERNEL_DTYPE)
        base = [c - r for c, r in zip(tile.position, origin)]
        if self.settings.blur:
            base = self._blur(base, covered, tile.triangle)
        displaced = [b + d for b, d in zip(base, tile.offset)]
        # the inner region plus the one-texel ring the fans read
        ring = (slice(halo - 1, H - halo + 1), slice(halo - 1, W - halo + 1))
        inner = self._inner(tile)
        inner_covered = covered[inner]
        full = bool(weight[ring].min() > 0)
        winding = np.where(inner_covered, np.take(self.winding, tile.triangle[inner]), 0).astype(np.float32)
        shading = [n[inner] for n in tile.normal]
        islands = np.take(self.islands, tile.triangle[ring])
        seen = islands[covered[ring]]
        labels = islands if seen.min() != seen.max() else None
        geometric, _ = fan_normals_soa([b[ring] for b in base], weight[ring], winding, shading, full,
                                       labels=labels)
        geometric_displaced, _ = fan_normals_soa([d[ring] for d in displaced], weight[ring], winding,
                                                 shading, full, labels=labels)
        geometric = [x.astype(np.float32, copy=False) for x in geometric]
        geometric_displaced = [x.astype(np.float32, copy=False) for x in geometric_displaced]
        vectors = {"displaced_normal": displaced_normals_soa(shading, geometric, geometric_displaced)}
        positions = None
        if self.settings.maps == "ALL":
            vectors.update(normal=shading, geometric_normal=geometric,
                           geometric_displaced_normal=geometric_displaced)
            positions = ([p[inner] for p in tile.position], [d[inner] + r for d, r in zip(displaced, origin)])
        return vectors, positions

    def _to_tangent_space(self, tile, vectors):
        """Object-space unit vectors into each texel's tangent frame (and the DirectX flip)."""
        inner = self._inner(tile)
        tan = _interp(self.tangents, tile.triangle[inner], [b[inner] for b in tile.bary32])
        sign = np.where(tan[3] < 0, np.float32(-1), np.float32(1))
        frame = TangentFrame([n[inner] for n in tile.normal_raw], tan[:3], sign)
        out = {}
        for name, vec in vectors.items():
            ts = frame.to_tangent(vec)
            if self.settings.green == "DIRECTX":
                ts[1] = -ts[1]
            out[name] = ts
        return out

    def _store(self, tile, vectors, positions):
        """Colours of the normal maps and the positions (undisplaced, displaced: 3 channel arrays
        each, or None) into the tile of the output maps."""
        x0, y0, x1, y1 = tile.box
        inner = self._inner(tile)
        inner_covered = tile.covered[inner]
        out = (slice(y0, y1), slice(x0, x1))
        for name, vec in vectors.items():
            view = self.maps[name][out]
            for i in range(3):
                np.copyto(view[..., i], vec[i] * 0.5 + 0.5, where=inner_covered)
        if positions is not None:
            for name, chans in zip(POSITION_MAPS, positions):
                view = self.maps[name][out]
                for i in range(3):
                    np.copyto(view[..., i], chans[i], where=inner_covered, casting="unsafe")
        self.coverage[out] = inner_covered

    def _blur(self, chans, covered, triangle):
        """Blur the undisplaced positions within each UV island of the region separately, so
        that islands touching in UV space do not mix."""
        islands = np.take(self.islands, triangle)
        present = np.unique(islands[covered])
        if present.size == 1:
            return blur_soa(chans, covered.astype(np.float64), self.settings.blur)
        out = [c.copy() for c in chans]
        for label in present:
            mine = covered & (islands == label)
            blurred = blur_soa(chans, mine.astype(np.float64), self.settings.blur)
            for o, b in zip(out, blurred):
                o[mine] = b[mine]
        return out

    def margin_tile(self, box):
        t0 = time.perf_counter()
        names = list(self.maps)
        neutral = NEUTRAL_TANGENT if self.settings.space == "TANGENT" else NEUTRAL_OBJECT
        backgrounds = [neutral if n in NORMAL_MAPS else np.zeros(3) for n in names]
        _margin.extend_tile([self.maps[n] for n in names], self.coverage, self.settings.margin,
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
                tile = yield from _wait(prepared[i])
                prepared[i] = None
                if i + ahead < len(tiles):
                    prepared.append(pool.submit(baker.prepare, tiles[i + ahead]))
                if tile is not None:
                    baker.displace(tile)
                    finishing.append(pool.submit(baker.finish, tile))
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
        raise MeshError(NO_TEXEL)
    tiles = _tiles(settings.width, settings.height, settings.tile)
    workers = min(settings.worker_count, len(tiles))
    total = 2 * len(tiles)
    done = 0
    yield done, total
    if _displacement.is_thread_safe(displacement):
        steps = _run(tiles, baker.tile, workers)
    else:
        steps = _run_split(baker, tiles, workers)
    for finished in steps:
        done += finished
        yield done, total
    if baker.nonfinite:
        raise DisplacementError(f"the displacement is not finite (NaN or infinite) at {baker.nonfinite} texels")
    if not baker.coverage.any():
        raise MeshError(NO_TEXEL)
    for finished in _run(tiles, baker.margin_tile, workers):
        done += finished
        yield done, total
    return BakeResult(baker.maps, baker.coverage, settings, dict(clock.totals), baker.setup.skipped,
                      baker.rgba, _warnings(baker))


def _scatter(values, covered):
    """(3, k) values of the covered texels into 3 channel arrays shaped like ``covered`` (zero
    elsewhere)."""
    grids = []
    for c in range(3):
        g = np.zeros(covered.shape)
        g[covered] = values[c]
        grids.append(g)
    return grids


def _warnings(baker):
    """What the user should know about a bake that succeeded."""
    out = []
    if baker.settings.method == "SMOOTH" and baker.settings.blur:
        out.append("blur applies to the paper method only (the smooth method's base has no facets): "
                   "it was not used")
    skipped = baker.setup.skipped
    if skipped:
        out.append(f"{skipped} triangle{'s' if skipped != 1 else ''} with no UV area (zero or broken UVs) "
                   f"{'were' if skipped != 1 else 'was'} not baked")
    return out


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
    displacement : a :class:`~core.displacement.Displacement`, called on
        :class:`~core.displacement.SurfacePoints` records, returning (k,) heights or (k, 3)
        offsets (a plain ``fn(P, N, u, v)`` becomes one through
        :class:`~core.displacement.PointFunction`)
    settings : BakeSettings
    progress : callable ``(done, total)`` or None
    cancelled : callable returning True to stop (raises BakeCancelled) or None

    Returns
    -------
    BakeResult
    """
    return drive(iter_bake(soup, displacement, settings), progress, cancelled)
