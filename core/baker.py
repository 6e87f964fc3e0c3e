"""One bake's shared state and its tile stages (core.pipeline runs them; core.schedule's threads
call them): the set-up (the rasterizer's, the corner tables, the smooth base, the ghosts across
the seams on a helper thread), then per tile: rasterize, displace, finish (steps 2 to 4, tangent
space, the colours), and the Extend margins.
"""

import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from . import compiled as _compiled
from . import curvature_map as _curvature_map
from . import displacement as _displacement
from . import margin as _margin
from . import seams as _seams
from . import smooth as _smooth
from . import smooth_curvature as _smooth_curvature
from .normals import blur_soa, displaced_normals_soa, fan_normals_soa, normalize_soa
from .raster import RasterSetup, rasterize, region_triangles
from .schedule import timed
from .settings import NORMAL_MAPS, map_channels
from .tables import channel_tables, corner_views, interpolate, triangle_tables
from .tangent import NEUTRAL_OBJECT, NEUTRAL_TANGENT, DisplacementFrame, TangentFrame, corner_bitangents

# Tiles keep positions in float64 (relative to a point of the tile) and sum the fans in
# float32: the arms P_i - P_c are exact enough, and the sums twice as fast.
KERNEL_DTYPE = np.float32


# rough bytes per texel of a tile's float64 temporaries, per worker thread (measured with
# tracemalloc at 256 x 256 texels: 555 for the paper's method, 850 for the smooth one, whose
# stencil holds the base, its normal and two directions of motion per texel)
TILE_BYTES = 1200


TILE_BYTES_SMOOTH = 1600


def background(settings, name):
    """The colour (channels,) of a map's texels beyond the margin: the neutral normal, or zero."""
    if name not in NORMAL_MAPS:
        return np.zeros(map_channels(name))
    return NEUTRAL_TANGENT if settings.space == "TANGENT" else NEUTRAL_OBJECT


def new_outputs(settings):
    """A bake's outputs before any texel is covered (core.udim's blank tiles are these).

    Returns
    -------
    maps : dict of name -> (h, w, 3) float32 ((h, w, 1) for a scalar map: height), holding the
        background (which the texels beyond the margin keep); the normal maps' are views of ``rgba``
    rgba : dict of name -> (h, w, 4) float32, the normal maps with alpha 1 (RGBA, so that
        Blender images take the pixels without another copy)
    coverage : (h, w) bool, False
    fraction : (h, w) float32 zeros with more than one sample per texel, else None
    """
    h, w = settings.height, settings.width
    rgba, maps = {}, {}
    for name in settings.map_names:
        if name in NORMAL_MAPS:
            rgba[name] = np.ones((h, w, 4), dtype=np.float32)
            maps[name] = rgba[name][..., :3]
            maps[name][...] = background(settings, name)
        else:
            maps[name] = np.zeros((h, w, map_channels(name)), dtype=np.float32)
    fraction = np.zeros((h, w), dtype=np.float32) if settings.grid > 1 else None
    return maps, rgba, np.zeros((h, w), dtype=bool), fraction


def halo_of(settings, displacement=None):
    """Texels of halo a tile needs around it: the paper's fan reads one texel beyond, the blur
    twice its radius more; the smooth method reads none, but for a source without derivatives
    (``displacement``, when given), whose texels are differenced between the texels of their
    rows: the values of core.smooth.NEIGHBOURS texels beyond (so that the maps do not depend on
    the tiles)."""
    if settings.method != "SMOOTH":
        return 1 + 2 * settings.blur
    if displacement is None or _displacement.has_derivatives(displacement):
        return 0
    return _smooth.NEIGHBOURS


@dataclass
class Tile:
    """One tile's texel values on its region: the tile plus a halo of ``halo`` texels on
    every side, ``(H, W) = (y1 - y0 + 2 halo, x1 - x0 + 2 halo)``, in sub-sample units: with
    ``samples = n * n`` a tile of the map is a tile n times as large of the sub-sample grid, and
    "texel" below means sub-sample. Lists are channel arrays (one (H, W) array per component);
    values where ``covered`` is False are undefined.

    Attributes
    ----------
    box : (x0, y0, x1, y1) int, the tile in the map (in map texels)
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
        before :meth:`Baker.displace` (the paper's method; the smooth one keeps its offsets
        with its rates)
    label, wind : (H, W) int32 islands and float32 windings of the covering triangles, or None
        (the compiled path has them from its rasterizer, the numpy path takes them as needed)
    tangent, bitangent : (4, H, W) and (3, H, W) float32 interpolated tangents (with their
        signs) and per-vertex bitangents, or None: the compiled rasterizer's frames (for the
        paper kernel and the smooth method's encoded tiles)
    ghost : :class:`~core.seams.GhostLayer` or None, the samples of the surface continued
        across seams that the tile reads (None: the tile needs none)
    stencil : the smooth method's :class:`~core.smooth.Stencil` of the covered texels, then of
        the ghost layer's primary samples (the baked margin's texels), or None
    rates : the smooth method's (offsets, rates) over the stencil (see
        :func:`core.smooth.rates`), or None before :meth:`Baker.displace`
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
    label: np.ndarray = None
    wind: np.ndarray = None
    tangent: np.ndarray = None
    bitangent: np.ndarray = None
    ghost: object = None
    stencil: object = None
    rates: object = None


class Baker:
    """One bake's shared state; its tile methods may run on several threads at once, each
    writing only its own tile of the outputs."""

    def __init__(self, soup, displacement, settings, clock):
        self.soup = soup
        self.displacement = displacement
        self.settings = settings
        self.clock = clock
        self.halo = halo_of(settings, displacement)
        # the sub-sample grid: ``grid`` x ``grid`` points in every texel, baked as a map that
        # many times as large (fans and blur then work at the sub-sample spacing)
        self.grid = settings.grid
        self.size = (settings.width * self.grid, settings.height * self.grid)
        self.bake_margins = settings.margin_type == "ADJACENT_FACES" and settings.margin > 0
        self.baked = np.zeros((settings.height, settings.width), dtype=bool) if self.bake_margins else None
        self._continuing = settings.method == "PAPER" or self.bake_margins
        self._continuation = self._helper = self._cores = None
        self._thread = threading.local()
        # an exclusive source (Cycles' bake) runs with no other thread of the bake alive: the
        # ghosts are then built here, before the first tile, and no helper thread is started
        helped = self._continuing and settings.worker_count > 1 and not _displacement.is_exclusive(displacement)
        adjacency = []

        def match_edges(setup_kernels):
            # on a helper thread: the mesh's edge matching (it needs only the positions; begun as
            # soon as the compiled set-up is loaded, while this thread loads the bake's kernels)
            # while this one sets up the rasterizer, its islands and the corner tables; then the
            # ghosts (from the rasterizer's set-up on), while this thread sets up the smooth base
            # (which takes the matching's vertex ids) and the tiles that read none begin
            # (:meth:`_ghost_layer`). The helper holds one of the worker_count cores until it is
            # done, the tiles the others (:meth:`working`): more threads than cores at work would
            # only take turns, evicting each other's caches.
            self._cores = threading.Semaphore(settings.worker_count - 1)
            self._helper = ThreadPoolExecutor(max_workers=1)
            adjacency.append(self._helper.submit(timed, _seams.mesh_adjacency, soup.positions, soup.vertex_index,
                                                 setup_kernels))
        # the bake's path, decided once here: every stage below takes these kernels (or, where
        # one is None, its numpy twin)
        try:
            self.kernels = _compiled.decide(self.size[0] * self.size[1], len(soup), match_edges if helped else None)
        except BaseException:
            self.close()
            raise
        seconds = self.kernels.seconds
        if helped:
            if not adjacency:
                match_edges(self.kernels.setup)
            adjacency = adjacency[0]
            try:
                self._set_up(soup, settings, clock, seconds, adjacency)
            except BaseException:
                self.close()
                raise
        else:
            self._set_up(soup, settings, clock, seconds)
            if self._continuing:
                self._continuation = self._continue_across_seams(soup, clock)
        self.nonfinite = 0
        self.lock = threading.Lock()
        self._probed = None

    @property
    def continuation(self):
        """The bake's :class:`~core.seams.Continuation`, or None (no seam to continue across, or
        the smooth method without baked margins); waits for the helper thread building it."""
        pending = self._continuation
        if isinstance(pending, Future):
            waits = getattr(self._thread, "core", False) and not pending.done()
            if waits:
                self._cores.release()  # another tile may run while this one waits
            try:
                self._continuation = pending.result()
            finally:
                if waits:
                    self._cores.acquire()
        return self._continuation

    def tile_order(self, tiles):
        """The tiles (map boxes) in the order to bake them: while the ghosts are being built, the
        tiles likely to read no ghost sample first: away from the map's border (a halo past it
        is uncovered) and over bins of triangles (core.raster.TriangleBins) of one island."""
        if not isinstance(self._continuation, Future) or len(tiles) < 2:
            return tiles
        bins = self.setup.bins
        if bins.triangles.size == 0:
            return tiles
        island = self.islands32[bins.triangles]
        full = np.diff(bins.start) > 0
        lo, hi = np.zeros(full.size, dtype=island.dtype), np.zeros(full.size, dtype=island.dtype)
        lo[full] = np.minimum.reduceat(island, bins.start[:-1][full])
        hi[full] = np.maximum.reduceat(island, bins.start[:-1][full])
        mixed = (~full | (lo != hi)).reshape(bins.rows, bins.columns)
        size = max(bins.size // self.grid, 1)  # bins in raster texels, tiles in map texels
        width, height = self.settings.width, self.settings.height

        def waits(box):
            x0, y0, x1, y1 = box
            if x0 == 0 or y0 == 0 or x1 == width or y1 == height:
                return True
            return bool(mixed[(y0 - 1) // size:y1 // size + 1, (x0 - 1) // size:x1 // size + 1].any())
        return sorted(tiles, key=waits)

    def close(self):
        """Let the helper thread go (its work is done or no longer wanted), and wait for it to
        end: a bake (or a failed or cancelled one) leaves no thread of its own running behind it,
        beside the next bake's exclusive source (Cycles' bake; up to a second of seams work on
        a million triangles when the bake stops early)."""
        if self._helper is not None:
            self._helper.shutdown(wait=True, cancel_futures=True)
            self._helper = None

    def _set_up(self, soup, settings, clock, seconds, adjacency=None):
        """The rasterizer's set-up, the corner tables, the compiled path, the smooth method's
        base and the output maps. ``adjacency``: None, or the helper thread's future of the
        mesh's edge matching (the ghosts then follow it there, from the rasterizer's set-up on)."""
        t0 = time.perf_counter()
        self.setup = RasterSetup(soup.uvs, *self.size, kernels=self.kernels)
        welded = None
        if adjacency is not None:
            self._continuation = self._helper.submit(self._continue_across_seams, soup, clock, adjacency)
            self._continuation.add_done_callback(lambda _: self._cores.release())

            def welded():
                return adjacency.result()[0].vertex
        self.winding = self.setup.winding.astype(np.float32)
        self.surface = self.positions = None
        none = np.zeros((0, 0, 0), dtype=np.float32)
        # the compiled kernels' tables hold a triangle's corners together, numpy's a channel of a
        # corner for all triangles (*_table: the tables as this path's kernels take them)
        table, views = (triangle_tables, lambda t: t) if self.kernels.compiled else (channel_tables, corner_views)
        self.position_table = table(soup.positions, np.float64) if settings.method == "PAPER" else None
        self.normal_table = table(soup.normals, np.float32)
        self.tangent_table = table(soup.tangents, np.float32) if settings.space == "TANGENT" else none
        self.bitangent_table = (table(corner_bitangents(soup.normals, soup.tangents), np.float32)
                                if settings.space == "TANGENT" and settings.bitangent == "VERTEX" else none)
        if settings.method == "PAPER":
            self.positions = views(self.position_table)
        self.normals = views(self.normal_table)
        self.tangents = views(self.tangent_table) if settings.space == "TANGENT" else None
        self.bitangents = views(self.bitangent_table) if self.bitangent_table.size else None
        if self.position_table is None:
            self.position_table = np.zeros((0, 0, 0))
        t1 = time.perf_counter()
        clock.add("raster", t1 - t0)
        self._compiled_path(settings, clock, seconds)
        t1 = time.perf_counter()
        if settings.method == "SMOOTH":
            threads = 1 if _displacement.is_exclusive(self.displacement) else settings.worker_count
            self.surface = _smooth.SmoothSurface(soup, self.setup, welded, threads)
            self.step = _smooth.step_for(self.displacement)
            clock.add("smooth base", time.perf_counter() - t1)
        # the UV islands (computed by the seams' helper thread where it runs, meanwhile)
        t1 = time.perf_counter()
        self.islands = self.setup.islands
        self.islands32 = np.asarray(self.islands, dtype=np.int32)
        clock.add("raster", time.perf_counter() - t1)
        self.maps, self.rgba, self.coverage, self.fraction = new_outputs(settings)
        # the curvature map's inputs: every texel's displaced position and normal, and its island
        self.curvature_inputs = None
        # the smooth method's curvature of a source with second derivatives (the expression
        # language) comes per tile from them (core.smooth_curvature); any other is differenced
        # from every texel's displaced position and normal after the tiles (core.curvature_map)
        self.exact_curvature = (settings.wants("curvature") and settings.method == "SMOOTH"
                                and _smooth_curvature.has_second_derivatives(self.displacement))
        if settings.wants("curvature") and not self.exact_curvature:
            h, w = settings.height, settings.width
            self.curvature_inputs = {"position": np.zeros((h, w, 3)), "normal": np.zeros((h, w, 3), dtype=np.float32),
                                     "label": np.full((h, w), -1, dtype=np.int32)}

    def _compiled_path(self, settings, clock, seconds):
        """The compiled path's expression kernels (core.compiled; ``self.kernels``, decided in
        ``__init__`` in ``seconds``); ``self.paper_in_one_kernel``: whether the
        paper method's tiles without ghost samples finish in one compiled kernel (one map, one
        sample per texel)."""
        texels = self.size[0] * self.size[1]
        self.path = self.kernels.path
        if self.kernels.compiled:
            kinds = ("point", "derivatives") if settings.method == "SMOOTH" else ("point", "grid")
            if settings.method == "SMOOTH" and settings.wants("curvature") and _smooth_curvature.EXACT:
                kinds += ("second",)
            seconds += _compiled.prepare(self.displacement, texels, kinds)
        if seconds:
            clock.add("compile", seconds)
        self.paper_in_one_kernel = (self.kernels.compiled and settings.method == "PAPER" and self.grid == 1
                           and settings.map_names == ("displaced_normal",))
        # the smooth method's tiles of the displaced normal map alone, one sample per texel:
        # encoded by the compiled kernel (core.compiled.kernels.encode), their frames from the
        # compiled rasterizer
        self.smooth_encoded = (self.kernels.compiled and settings.method == "SMOOTH" and self.grid == 1
                               and settings.map_names == ("displaced_normal",))

    def _continue_across_seams(self, soup, clock, adjacency=None):
        """The ghost triangles (core.seams) that continue the surface across the seams: within
        the halo of every island border, and within the margin too where margins are baked
        (Adjacent Faces): a :class:`~core.seams.Continuation`, or None when there are none.
        ``adjacency``: a future of (:func:`core.seams.mesh_adjacency`, seconds), or None."""
        t0 = time.perf_counter()
        settings = self.settings
        if adjacency is not None:
            adjacency, seconds = adjacency.result()
            clock.add("seams", seconds)
        reach = self.halo + 1 + (settings.margin * self.grid if self.bake_margins else 0)
        frames = settings.bitangent if settings.space == "TANGENT" else None
        budget = _seams.ghost_budget(settings.width, settings.height)
        continuation = _seams.Continuation(soup, self.setup, reach, self.halo, frames, budget, adjacency)
        clock.add("seams", time.perf_counter() - t0)
        return continuation if len(continuation) else None

    def _ghost_layer(self, region, covered, triangle, label=None):
        """The ghost layer (core.seams) of a tile's region, or None; ``label`` the texels' islands
        (None: taken from ``triangle``). A tile covered wholly by one island reads no ghost sample
        (the layers leave out samples under their own island, and such a tile has no margin
        texel): it does not wait for the ghosts to be built."""
        pending = isinstance(self._continuation, Future) and not self._continuation.done()
        if not pending and self.continuation is None:
            return None
        label = np.take(self.islands, triangle) if label is None else label
        if pending and covered.all() and label.min() == label.max():
            return None
        continuation = self.continuation
        if continuation is None:
            return None
        # the smooth method's halo (a source without derivatives) is read for its values: its
        # margin texels too
        return continuation.layer(region, np.where(covered, label, -1), self.halo, self.bake_margins,
                                  halo_margins=self.surface is not None and self.halo > 0)

    def working(self, fn, *args):
        """``fn(*args)`` on one of the cores the helper thread leaves while it works (see
        ``__init__``): the pools' threads run their tasks through this."""
        cores = self._cores
        if cores is None:
            return fn(*args)
        cores.acquire()
        self._thread.core = True
        try:
            return fn(*args)
        finally:
            self._thread.core = False
            cores.release()

    def tile(self, box):
        """All of one tile's work, on whichever thread runs it."""
        tile = self.prepare(box)
        if tile is not None:
            self.displace(tile)
            self.finish(tile)

    def prepare(self, box):
        """Rasterize a tile with its halo and interpolate the texel values: a :class:`Tile`,
        or None when no texel of the tile is covered.

        The region is always the tile plus a full halo on every side; the parts beyond the
        map are uncovered, so the kernels never need to special-case the map's border.
        """
        halo, width, height = self.halo, *self.size
        x0, y0, x1, y1 = (c * self.grid for c in box)
        rx0, ry0 = max(x0 - halo, 0), max(y0 - halo, 0)
        rx1, ry1 = min(x1 + halo, width), min(y1 + halo, height)
        t0 = time.perf_counter()
        if self.kernels.compiled:
            tri, bary, values = self._raster_tile(x0 - halo, y0 - halo, (y1 - y0 + 2 * halo, x1 - x0 + 2 * halo),
                                                  (rx0, ry0, rx1, ry1))
        else:
            tri, bary = rasterize(self.setup, rx0, ry0, rx1, ry1)
            pad = ((ry0 - (y0 - halo), (y1 + halo) - ry1), (rx0 - (x0 - halo), (x1 + halo) - rx1))
            if any(pad[0] + pad[1]):
                tri = np.pad(tri, pad, constant_values=-1)
                bary = np.pad(bary, pad + ((0, 0),))
            bary = np.moveaxis(bary, 2, 0)
            values = None
        covered = tri >= 0
        triangle = np.where(covered, tri, 0).astype(np.intp)
        ghost = None
        if self._continuing:
            ghost = self._ghost_layer((x0 - halo, y0 - halo, x1 + halo, y1 + halo), covered, triangle,
                                      None if values is None else values["label"])
        t1 = time.perf_counter()
        self.clock.add("raster", t1 - t0)
        rows, cols = covered.shape
        if not covered[halo:rows - halo, halo:cols - halo].any() and (ghost is None or not ghost.primary.any()):
            return None
        # a covered texel's UV is its centre (interpolating the snapped corners would only add
        # the snapping's error)
        u = (np.arange(x0 - halo, x0 - halo + cols) + 0.5) / width
        v = (np.arange(y0 - halo, y0 - halo + rows) + 0.5) / height
        tile = Tile(box=box, covered=covered, triangle=triangle, bary=None, bary32=None, normal_raw=None,
                     normal=None, position=None, uv=list(np.broadcast_arrays(u[None, :], v[:, None])), ghost=ghost)
        if values is None:
            self._interpolate(tile, bary)
        else:
            tile.bary = bary
            for name, value in values.items():
                setattr(tile, name, value)
        t2 = time.perf_counter()
        self.clock.add("interpolate", t2 - t1)
        if self.surface is not None:
            self._make_stencil(tile)
            self.clock.add("smooth base", time.perf_counter() - t2)
        return tile

    def _raster_tile(self, ox, oy, shape, region):
        """The compiled rasterizer with the interpolation (core.compiled.kernels.raster_tile) of a
        region (x0, y0, x1, y1) of the raster into arrays of ``shape`` whose first texel is
        (ox, oy): (tri (H, W) int32, -1 where uncovered; bary (3, H, W) float64; the tile's
        interpolated values by name: bary32, normal_raw, normal, position (None for the smooth
        method), label (the island), wind (the winding), and with the paper kernel in tangent
        space its frames: tangent (4, H, W), bitangent (3, H, W) or None)."""
        s, f32 = self.setup, np.float32
        tri = np.full(shape, -1, dtype=np.int32)
        bary = np.zeros((3,) + shape)
        b32, n_raw, normal = (np.empty((3,) + shape, dtype=f32) for _ in range(3))
        position = np.empty((3,) + shape) if self.positions is not None else np.zeros((0, 0, 0))
        label, wind = np.empty(shape, dtype=np.int32), np.empty(shape, dtype=f32)
        none = np.zeros((0, 0, 0), dtype=f32)
        frames = (self.paper_in_one_kernel or self.smooth_encoded) and self.settings.space == "TANGENT"
        tangents = self.tangent_table if frames else none
        bitangents = self.bitangent_table if frames else none
        tangent = np.empty((4,) + shape, dtype=f32) if frames else none
        bitangent = np.empty((3,) + shape, dtype=f32) if bitangents.size else none
        # in bin order: the rasterizer lets the highest index win, as the numpy path's last
        ids = region_triangles(s, *region, ordered=False)
        compiled = self.kernels.bake
        compiled.raster_tile(s.coef, s.unbias, s.oriented_area2, s.box, ids, *region, ox, oy, self.normal_table,
                             self.position_table, tangents, bitangents, self.islands32, self.winding, tri, bary,
                             b32, n_raw, normal, position, label, wind, tangent, bitangent)
        return tri, bary, {"bary32": b32, "normal_raw": n_raw, "normal": normal,
                           "position": position if self.positions is not None else None, "label": label,
                           "wind": wind, "tangent": tangent if frames else None,
                           "bitangent": bitangent if bitangents.size else None}

    def _interpolate(self, tile, bary):
        """The numpy path's tile weights (float64 and float32), interpolated and unit normals and
        (the paper's method) positions; ``bary`` (3, H, W) float64 weights."""
        triangle = tile.triangle
        b64 = [np.ascontiguousarray(b) for b in bary]
        b32 = [b.astype(np.float32) for b in b64]
        with np.errstate(invalid="ignore", divide="ignore"):
            n_raw = interpolate(self.normals, triangle, b32)
            tile.bary, tile.bary32, tile.normal_raw, tile.normal = b64, b32, n_raw, normalize_soa(n_raw)
            tile.position = None if self.positions is None else interpolate(self.positions, triangle, b64)

    def _make_stencil(self, tile):
        """The smooth method's stencil of a tile: its covered texels, then its ghost layer's
        primary samples (the baked margin's texels: points of the real faces across the seam)."""
        covered = tile.covered
        tri, bary = [tile.triangle[covered]], [np.stack([b[covered] for b in tile.bary], axis=1)]
        uv = [np.stack([c[covered] for c in tile.uv], axis=1)]
        cell = [np.flatnonzero(covered)]
        if tile.ghost is not None:
            tile.ghost = tile.ghost.take(tile.ghost.primary)
            g = tile.ghost
            tri.append(self.continuation.ghosts.source[g.ghost])
            bary.append(g.bary)
            uv.append(g.uv)
            cell.append(g.index)
        tile.stencil = _smooth.make_stencil(self.surface, self.soup, np.concatenate(tri), np.concatenate(bary),
                                            np.concatenate(uv), self.size, self.step)
        if self.halo:
            # a source without derivatives is differenced between the region's neighbouring
            # texels (core.smooth.rates): the points' texels in the region (a margin texel holds
            # one sample), and those of the tile itself, whose rates the tile bakes (the halo's
            # points give their values only)
            stencil = tile.stencil
            stencil.cell, stencil.shape, stencil.ghosts = np.concatenate(cell), covered.shape, cell[0].size
            inner = np.zeros(covered.shape, dtype=bool)
            inner[self._inner(tile)] = True
            stencil.wanted = inner.ravel()[stencil.cell]

    def points(self, tile):
        """The covered texels of a tile, then its ghost samples (points where the surface
        continues across a seam, with the UVs of the face they lie on), as a
        :class:`~core.displacement.SurfacePoints` record (the covered texels listed by
        core.compiled.kernels.gather on the compiled path)."""
        covered = tile.covered
        if self.kernels.compiled:
            k = int(np.count_nonzero(covered))
            own = (np.empty(k, dtype=np.intp),) + tuple(np.empty((k, c)) for c in (3, 3, 3, 2))
            x0, y0 = tile.box[0] * self.grid - self.halo, tile.box[1] * self.grid - self.halo
            compiled = self.kernels.bake
            compiled.gather(covered, tile.triangle, tile.bary, tile.position, tile.normal, x0, y0, *self.size, *own)
            parts = [[a] for a in own]
        else:
            parts = [[tile.triangle[covered]], [np.stack([b[covered] for b in tile.bary], axis=1)],
                     [np.stack([c[covered] for c in tile.position], axis=1)],
                     [np.stack([c[covered] for c in tile.normal], axis=1).astype(np.float64)],
                     [np.stack([c[covered] for c in tile.uv], axis=1)]]
        if tile.ghost is not None:
            for part, extra in zip(parts, self._ghost_points(tile.ghost)):
                part.append(extra)
        triangle, barycentric, position, normal, uv = (p[0] if len(p) == 1 else np.concatenate(p) for p in parts)
        return _displacement.SurfacePoints(triangle=triangle, barycentric=barycentric, position=position,
                                           normal=normal, uv=uv, soup=self.soup)

    def displace(self, tile):
        """Evaluate the displacement of a prepared tile (the only step that calls user code)."""
        t0 = time.perf_counter()
        if tile.stencil is not None:
            if self.halo:
                tile.stencil.sensitivity = self._sensitivity()
            tile.rates = _smooth.rates(tile.stencil, self.displacement, float(self.settings.scale),
                                       self.settings.wants_offsets)
            self.clock.add("displace", time.perf_counter() - t0)
            return
        covered = tile.covered
        if self._grid_displace(tile):
            self.clock.add("displace", time.perf_counter() - t0)
            return
        offsets = _displacement.evaluate(self.displacement, self.points(tile), float(self.settings.scale))
        count = int(covered.sum())
        if tile.ghost is not None:
            _set_ghost_offsets(tile.ghost, offsets[count:])
            offsets = offsets[:count]
        bad = ~np.isfinite(offsets).all(axis=1)
        if bad.any():
            inner = np.zeros(covered.shape, dtype=bool)
            inner[self._inner(tile)] = True
            self._count_nonfinite(bad & inner[covered])
            offsets[bad] = 0.0
        tile.offset = _scatter(offsets.T, covered)
        self.clock.add("displace", time.perf_counter() - t0)

    def _sensitivity(self):
        """The source's rates in the normal and the UVs (core.smooth.sensitivities), probed once
        per bake (the first tile to need them probes them)."""
        with self.lock:
            if self._probed is None:
                self._probed = _smooth.sensitivities(self.surface, self.soup, self.displacement,
                                                     float(self.settings.scale), self.size)
            return self._probed

    def _grid_displace(self, tile):
        """A compiled expression on the tile's grid of covered texels (and, as points, on its
        ghost samples): True, or False where it does not apply (the numpy path, other sources)."""
        grid_kernel = None if not self.kernels.compiled else self.kernels.expression(self.displacement, grid=True)
        if grid_kernel is None:
            return False
        covered = tile.covered
        tile.offset = np.zeros((3,) + covered.shape)
        x0, y0 = tile.box[0] * self.grid - self.halo, tile.box[1] * self.grid - self.halo
        bad = grid_kernel(covered, tile.position, tile.normal, x0, y0, *self.size, self.halo,
                          float(self.settings.scale), tile.offset)
        if bad:
            with self.lock:
                self.nonfinite += bad
        if tile.ghost is not None:
            triangle, barycentric, position, normal, uv = self._ghost_points(tile.ghost)
            points = _displacement.SurfacePoints(triangle=triangle, barycentric=barycentric, position=position,
                                                 normal=normal, uv=uv, soup=self.soup)
            _set_ghost_offsets(tile.ghost, _displacement.evaluate(self.displacement, points,
                                                                  float(self.settings.scale)))
        return True

    def _ghost_points(self, g):
        """A ghost layer's samples as SurfacePoints fields: triangles of the real faces across the
        seam, weights, positions, float64 normals, the faces' own UVs."""
        return self.continuation.ghosts.source[g.ghost], g.bary, g.position, g.normal.astype(np.float64), g.uv

    def finish(self, tile):
        """Steps 2 to 4 on a displaced tile, and the encoded texels into the output maps: in one
        compiled kernel where the paper's method allows it (:meth:`_finish_in_one_kernel`), else
        stage by stage (:meth:`_finish_by_stages`)."""
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            if self.paper_in_one_kernel:
                self._finish_in_one_kernel(tile)
            else:
                self._finish_by_stages(tile)

    def _finish_in_one_kernel(self, tile):
        """The compiled paper tile (:meth:`_compiled_finish`); where the tile reads ghost samples,
        the continued fans (core.seams) of the texels by the seams, and their colours."""
        t0 = time.perf_counter()
        origin = None
        if tile.ghost is None or not self.bake_margins:
            # without baked margins the plain kernel bakes the whole tile first, and the continued
            # fans redo only the texels that read ghost samples
            origin = self._compiled_finish(tile)
            if tile.ghost is not None:
                tile = self._near_ghosts(tile)
            if tile is None or tile.ghost is None:
                self.clock.add("kernel", time.perf_counter() - t0)
                return
        values = _seams.continued_kernels(tile, tile.ghost, self.halo, self.settings.blur, self.winding, self.islands,
                                          KERNEL_DTYPE, self.kernels.bake, not self.bake_margins, origin)
        t1 = time.perf_counter()
        self.clock.add("kernel", t1 - t0)
        self._compiled_encode(tile, values)
        self.clock.add("encode", time.perf_counter() - t1)

    def _finish_by_stages(self, tile):
        """The smooth method's values, or the paper's fans (continued across the seams where the
        tile reads ghost samples); then the vectors, tangent space and the colours."""
        t0 = time.perf_counter()
        if tile.stencil is not None and self.smooth_encoded:
            values = self._smooth_normals(tile)
            t1 = time.perf_counter()
            self.clock.add("kernel", t1 - t0)
            self._compiled_encode(tile, values)
            self.clock.add("encode", time.perf_counter() - t1)
            return
        if tile.stencil is not None:
            values = self._smooth_values(tile)
        elif tile.ghost is None:
            values = self._kernels(tile)
        else:
            values = _seams.continued_kernels(tile, tile.ghost, self.halo, self.settings.blur, self.winding,
                                              self.islands, KERNEL_DTYPE, self.kernels.bake)
        vectors = self._vectors(values)
        t1 = time.perf_counter()
        self.clock.add("kernel", t1 - t0)
        plain = self._displacement_maps(tile, values)
        if self.exact_curvature and tile.stencil is not None:
            plain["curvature"] = [self._exact_curvature(tile, values)]
        hidden = self._curvature_values(tile, values) if self.curvature_inputs is not None else None
        if self.settings.space == "TANGENT":
            vectors = self._to_tangent_space(tile, vectors, values)
        self._store(tile, vectors, values, plain, hidden)
        self.clock.add("encode", time.perf_counter() - t1)

    def _near_ghosts(self, tile):
        """The part of a tile (a :class:`Tile` of contiguous copies, its own halo included) whose
        inner texels lie within the halo of a valid ghost sample, with the layer's samples in it;
        None when no sample is valid. The continued fans of those texels are the same on the
        part as on the whole tile (given the whole tile's origin)."""
        layer, halo = tile.ghost, self.halo
        H, W = tile.covered.shape
        index = layer.index[layer.valid]
        if index.size == 0:
            return None
        rows, cols = index // W, index % W
        # the texels to redo, inside the tile; the part adds a halo around them
        r0, r1 = max(int(rows.min()) - halo, halo), min(int(rows.max()) + halo + 1, H - halo)
        c0, c1 = max(int(cols.min()) - halo, halo), min(int(cols.max()) + halo + 1, W - halo)
        if r1 <= r0 or c1 <= c0:
            return None
        r0, r1, c0, c1 = r0 - halo, r1 + halo, c0 - halo, c1 + halo
        region = (slice(r0, r1), slice(c0, c1))
        rows, cols = layer.index // W, layer.index % W
        inside = (rows >= r0) & (rows < r1) & (cols >= c0) & (cols < c1)
        part = layer.take(inside)
        part.index = (rows[inside] - r0) * (c1 - c0) + (cols[inside] - c0)

        def crop(channels):
            return None if channels is None else np.ascontiguousarray(np.asarray(channels)[:, r0:r1, c0:c1])
        # (one sample per texel: the compiled paper tiles' case) region texel (r, c) is map texel
        # (box y0 - halo + r, box x0 - halo + c)
        x0, y0 = tile.box[0] - halo, tile.box[1] - halo
        box = (x0 + c0 + halo, y0 + r0 + halo, x0 + c1 - halo, y0 + r1 - halo)
        return Tile(box=box, covered=np.ascontiguousarray(tile.covered[region]),
                     triangle=np.ascontiguousarray(tile.triangle[region]), bary=None,
                     bary32=crop(tile.bary32), normal_raw=crop(tile.normal_raw), normal=crop(tile.normal),
                     position=crop(tile.position), uv=None, offset=crop(tile.offset), ghost=part)

    def _compiled_finish(self, tile):
        """Steps 2 to 4, tangent space and the colours of a tile without ghost samples, in one
        compiled kernel (core.compiled.kernels.paper_tile), as _kernels, _vectors,
        _to_tangent_space and _store do on the numpy path; returns the origin of the tile's
        relative positions (3 floats)."""
        halo, covered = self.halo, tile.covered
        position = np.asarray(tile.position)
        origin = first = position.reshape(3, -1)[:, int(np.argmax(covered))].copy()
        if self.settings.blur:
            position = np.stack(self._blur([c - r for c, r in zip(position, origin)], covered, tile.triangle))
            origin = np.zeros(3)
        # every neighbour's island is compared (the numpy path skips that when the tile has one)
        x0, y0, x1, y1 = tile.box
        out = (slice(y0, y1), slice(x0, x1))
        settings = self.settings
        none = np.zeros((0, 0, 0), dtype=np.float32)
        compiled = self.kernels.bake
        compiled.paper_tile(position, np.asarray(tile.offset), origin, covered.astype(np.float32), tile.label, halo,
                            tile.wind, np.asarray(tile.normal),
                            np.asarray(tile.normal_raw), none if tile.tangent is None else tile.tangent,
                            none if tile.bitangent is None else tile.bitangent, settings.space == "TANGENT",
                            settings.green == "DIRECTX", self.maps["displaced_normal"], x0, y0, x1, y1)
        self.coverage[out] = covered[self._inner(tile)]
        if self.baked is not None:
            self.baked[out] = False
        return list(first)

    def _inner(self, tile):
        """Slices of the tile itself within its region."""
        H, W = tile.covered.shape
        return slice(self.halo, H - self.halo), slice(self.halo, W - self.halo)

    def _smooth_texels(self, tile):
        """What both kinds of smooth tile start from: the displaced normals of the stencil's
        points (3, k), their offsets (or None), how many are covered texels, the tile's own
        slices of its region and each texel's ghost sample (own (H, W): its baked margin sample,
        -1 elsewhere and in the halo); the non-finite texels of the tile counted."""
        covered, stencil = tile.covered, tile.stencil
        offsets, rates = tile.rates
        normals, offsets, bad = _smooth.displaced_normals(stencil, offsets, rates, self.kernels.bake)
        count = int(covered.sum())
        inner = self._inner(tile)
        wanted = np.zeros(covered.shape, dtype=bool)
        wanted[inner] = True
        self._count_nonfinite(bad[:count] & wanted[covered])
        own = np.full(covered.shape, -1, dtype=np.intp)
        if tile.ghost is not None:
            valid = ~bad[count:]
            own.ravel()[tile.ghost.index[valid]] = np.flatnonzero(valid)
            own[~wanted] = -1
        return normals, offsets, count, inner, own

    def _smooth_values(self, tile):
        """The smooth method's texel values of a tile, from the displacement's rates over the
        stencil: the base's normal as the geometric normal, the displaced surface's as the
        geometric displaced one; baked margin texels from their own ghost samples where those
        are finite. The region is the tile (halo 0), or the tile and the halo whose values a
        source without derivatives is differenced with: the values are the tile's."""
        covered, stencil = tile.covered, tile.stencil
        normals, offsets, count, inner, own = self._smooth_texels(tile)
        ghost_normals = np.zeros((0, 3), dtype=np.float32) if tile.ghost is None else tile.ghost.normal
        margin = own >= 0
        picked = own[margin]

        def texels(values, dtype=np.float64):
            """3 (H, W) arrays of the tile of (3, k) stencil values: the covered texels', then the
            baked margin texels'."""
            out = _scatter([v[:count] for v in values], covered, dtype)
            for c in range(3):
                out[c][margin] = values[c][count:][picked]
            return [c[inner] for c in out]
        shading = [n.copy() for n in tile.normal]
        for c in range(3):
            shading[c][margin] = ghost_normals[picked, c]
        base = texels(stencil.base)
        displaced = base if offsets is None else [b + d for b, d in zip(base, texels(offsets))]
        return _seams.TexelValues(
            written=(covered | margin)[inner], own=own[inner], shading=[c[inner] for c in shading],
            geometric=texels(stencil.base_normal, dtype=np.float32),
            geometric_displaced=texels(normals, dtype=np.float32),
            position=base, displaced=displaced, origin=[0.0, 0.0, 0.0])

    def _smooth_normals(self, tile):
        """:meth:`_smooth_values` of a tile whose one map the compiled kernel encodes: the
        displaced normals only, of the tile's texels (its region less the halo a source without
        derivatives reads), as (3, h, w) float32 with zero shading and geometric normals (the
        kernel's step 4 then leaves the displaced surface's own normal as it is)."""
        covered = tile.covered
        normals, _, count, inner, own = self._smooth_texels(tile)
        margin = own >= 0
        displaced = np.zeros((3,) + covered.shape, dtype=np.float32)
        for c in range(3):
            displaced[c][covered] = normals[c, :count]
            displaced[c][margin] = normals[c, count:][own[margin]]
        displaced = np.ascontiguousarray(displaced[(slice(None),) + inner])
        zero = np.zeros_like(displaced)
        return _seams.TexelValues(written=(covered | margin)[inner], own=own[inner], shading=zero, geometric=zero,
                                  geometric_displaced=displaced, position=None, displaced=None, origin=None)

    def _count_nonfinite(self, bad):
        count = int(bad.sum())
        if count:
            with self.lock:
                self.nonfinite += count

    def _kernels(self, tile):
        """Steps 2 and 3 of a tile that reads no ghost samples: the geometric and geometric
        displaced normals of its covered texels, as :class:`~core.seams.TexelValues`."""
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
        return _seams.TexelValues(
            written=inner_covered, own=None, shading=shading,
            geometric=[x.astype(np.float32, copy=False) for x in geometric],
            geometric_displaced=[x.astype(np.float32, copy=False) for x in geometric_displaced],
            position=[p[inner] for p in tile.position], displaced=[d[inner] for d in displaced], origin=origin)

    def _vectors(self, values):
        """Step 4 (the smooth method's displaced normal needs none): the object-space normal maps
        (name -> 3 channel arrays of unit vectors)."""
        wanted = self.settings.map_names
        vectors = {}
        if "displaced_normal" in wanted:
            vectors["displaced_normal"] = (values.geometric_displaced if self.settings.method == "SMOOTH" else
                                           displaced_normals_soa(values.shading, values.geometric,
                                                                 values.geometric_displaced))
        for name, vec in (("normal", values.shading), ("geometric_normal", values.geometric),
                          ("geometric_displaced_normal", values.geometric_displaced)):
            if name in wanted:
                vectors[name] = vec
        return vectors

    def _offsets(self, tile, values):
        """The displacement D at the inner texels (3 (h, w) float64 arrays, zero where not written):
        the smooth method's displaced minus base points; the paper's source offsets of the covered
        texels and of the baked margin texels' own ghost samples."""
        if self.settings.method == "SMOOTH":
            return [d - p for d, p in zip(values.displaced, values.position)]
        inner = self._inner(tile)
        out = [np.ascontiguousarray(o[inner]) for o in tile.offset]
        if values.own is not None and tile.ghost is not None:
            mask = values.own >= 0
            picked = values.own[mask]
            for c in range(3):
                out[c][mask] = tile.ghost.offset[picked, c]
        return out

    def _curvature_values(self, tile, values):
        """What the curvature map differences (core.curvature_map), of the inner texels: the
        object-space displaced normal (3 channel arrays), the displaced position (3) and each
        texel's island ((h, w) int32, -1 where not written)."""
        if self.settings.method == "SMOOTH":
            normal = values.geometric_displaced
        else:
            normal = displaced_normals_soa(values.shading, values.geometric, values.geometric_displaced)
        inner = self._inner(tile)
        label = np.where(tile.covered[inner], np.take(self.islands32, tile.triangle[inner]), -1).astype(np.int32)
        if values.own is not None and tile.ghost is not None:
            mask = values.own >= 0
            label[mask] = tile.ghost.label[values.own[mask]]
        label[~values.written] = -1
        return {"normal": normal, "position": [d + r for d, r in zip(values.displaced, values.origin)],
                "label": label}

    def _exact_curvature(self, tile, values):
        """The mean curvature (h, w) float64 of a smooth tile's inner texels from the source's
        second derivatives (core.smooth_curvature): the covered texels', then the baked margin
        texels' from their own ghost samples (0 where not written)."""
        stencil, covered = tile.stencil, tile.covered
        c = stencil.centre
        curvature, _ = _smooth_curvature.mean_curvature(self.surface, c.triangle, c.barycentric, c.uv, stencil.size,
                                                        self.displacement, float(self.settings.scale))
        count = int(covered.sum())
        out = np.zeros(covered.shape)
        out[covered] = curvature[:count]
        out = out[self._inner(tile)]
        margin = values.own >= 0
        out[margin] = curvature[count:][values.own[margin]]
        return np.where(values.written, out, 0.0)

    def curvature_pass(self):
        """The curvature map from every texel's displaced position and normal (after the tiles,
        before the margins)."""
        t0 = time.perf_counter()
        inputs = self.curvature_inputs
        self.maps["curvature"][..., 0] = _curvature_map.mean_curvature(inputs["position"], inputs["normal"],
                                                                      inputs["label"])
        self.curvature_inputs = None
        self.clock.add("curvature", time.perf_counter() - t0)

    def _displacement_maps(self, tile, values):
        """The height and displacement maps of the inner texels (name -> channel arrays), as far
        as the bake makes them: the height is D along the base normal (the smooth patch's with the
        smooth method, the shading normal with the paper's), the displacement D in the bake's
        space (tangent space as Blender's Vector Displacement node reads it)."""
        settings = self.settings
        if not settings.wants("height", "displacement"):
            return {}
        offsets = self._offsets(tile, values)
        out = {}
        if settings.wants("height"):
            base = values.geometric if settings.method == "SMOOTH" else values.shading
            out["height"] = [sum(d * n.astype(np.float64) for d, n in zip(offsets, base))]
        if settings.wants("displacement"):
            if settings.space == "TANGENT":
                normal, tan, _ = self._frames(tile, values)
                sign = np.where(tan[3] < 0, np.float32(-1), np.float32(1))
                offsets = DisplacementFrame(normal, tan[:3], sign).to_tangent(offsets)
            out["displacement"] = offsets
        return out

    def _compiled_encode(self, tile, values):
        """Step 4, tangent space and colours of a tile's texel values in one compiled kernel
        (core.compiled.kernels.encode), as _vectors, _to_tangent_space and _store do."""
        x0, y0, x1, y1 = tile.box
        out = (slice(y0, y1), slice(x0, x1))
        # the kernel writes without bounds checks: the values must be the tile's own texels
        if values.written.shape != (y1 - y0, x1 - x0):
            raise ValueError(f"texel values of shape {values.written.shape} for a tile of {(y1 - y0, x1 - x0)}")
        # only the written texels' bounding box (near the seams, when the plain kernel did the rest)
        rows, cols = np.nonzero(values.written.any(axis=1))[0], np.nonzero(values.written.any(axis=0))[0]
        if rows.size:
            box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
            none = np.zeros((0, 0, 0), dtype=np.float32)
            frames = (none, none, none)
            if self.settings.space == "TANGENT":
                normal, tan, bitangents = self._frames(tile, values, box)
                frames = (np.stack(normal), np.stack(tan), none if bitangents is None else np.stack(bitangents))
            self.kernels.bake.encode(*(np.ascontiguousarray(chans[:, box[0], box[1]]) if isinstance(chans, np.ndarray)
                                       else np.stack([c[box] for c in chans]) for chans in
                                       (values.shading, values.geometric, values.geometric_displaced)),
                             np.ascontiguousarray(values.written[box]), *frames, self.settings.space == "TANGENT",
                             self.settings.green == "DIRECTX", self.maps["displaced_normal"],
                             x0 + box[1].start, y0 + box[0].start)
        covered = tile.covered[self._inner(tile)]
        self.coverage[out] = covered
        if self.baked is not None:
            self.baked[out] = values.written & ~covered

    def _frames(self, tile, values, box=None):
        """The inner texels' tangent frames (or those of ``box``, slices of the inner texels):
        interpolated normals and tangents (with their signs: 4 arrays) and per-vertex bitangents
        (or None); a baked margin texel takes the frame of its island's chart continued
        (core.seams)."""
        inner = self._inner(tile)
        own = values.own
        if box is not None:
            inner = tuple(slice(i.start + b.start, i.start + b.stop) for i, b in zip(inner, box))
            own = None if own is None else own[box]
        normal = [n[inner] for n in tile.normal_raw]
        if tile.tangent is not None:
            # the compiled rasterizer interpolated them (core.compiled.kernels.raster_tile)
            tan = [c[inner] for c in tile.tangent]
            bitangents = None if tile.bitangent is None else [c[inner] for c in tile.bitangent]
        else:
            triangle, bary = tile.triangle[inner], [b[inner] for b in tile.bary32]
            tan = interpolate(self.tangents, triangle, bary)
            bitangents = None if self.bitangents is None else interpolate(self.bitangents, triangle, bary)
        if own is not None and (own >= 0).any():
            mask = own >= 0
            n, t, b = self.continuation.frames(tile.ghost, own[mask])
            for target, source in ((normal, n), (tan, t), (bitangents, b)):
                for c in range(len(target or ())):
                    target[c] = target[c].copy()
                    target[c][mask] = source[:, c]
        return normal, tan, bitangents

    def _to_tangent_space(self, tile, vectors, values):
        """Object-space unit vectors into each texel's tangent frame (and the DirectX flip)."""
        normal, tan, bitangents = self._frames(tile, values)
        sign = np.where(tan[3] < 0, np.float32(-1), np.float32(1))
        frame = TangentFrame(normal, tan[:3], sign, bitangents)
        out = {}
        for name, vec in vectors.items():
            ts = frame.to_tangent(vec)
            if self.settings.green == "DIRECTX":
                ts[1] = -ts[1]
            out[name] = ts
        return out

    def _store(self, tile, vectors, values, plain=None, hidden=None):
        """Colours of the normal maps, and the values of the other maps (``plain``: name -> channel
        arrays; the positions added here), into the tile of the output maps (with sub-samples,
        the normalized average of each texel's covered sub-samples, a margin texel's of its
        baked ones; the plain values' average); ``hidden``: the curvature map's inputs (see
        :meth:`_curvature_values`), into ``curvature_inputs``."""
        x0, y0, x1, y1 = tile.box
        inner = self._inner(tile)
        covered, written = tile.covered[inner], values.written
        out = (slice(y0, y1), slice(x0, x1))
        positions = dict(plain or {})
        if self.settings.wants("position"):
            positions["position"] = values.position
        if self.settings.wants("displaced_position"):
            positions["displaced_position"] = [d + r for d, r in zip(values.displaced, values.origin)]
        if hidden is not None:
            vectors = dict(vectors, _curvature_normal=hidden["normal"])
            positions = dict(positions, _curvature_position=hidden["position"])
            label = hidden["label"]
        if self.grid > 1:
            vectors, positions, covered, written = self._average(vectors, positions, covered, written, out)
            if hidden is not None:
                g = self.grid
                label = label.reshape(label.shape[0] // g, g, label.shape[1] // g, g).max(axis=(1, 3))
        if hidden is not None:
            inputs = self.curvature_inputs
            normal, position = vectors.pop("_curvature_normal"), positions.pop("_curvature_position")
            for i in range(3):
                np.copyto(inputs["normal"][out][..., i], normal[i], where=written, casting="unsafe")
                np.copyto(inputs["position"][out][..., i], position[i], where=written)
            np.copyto(inputs["label"][out], label, where=written)
        for name, vec in vectors.items():
            view = self.maps[name][out]
            for i in range(3):
                np.copyto(view[..., i], vec[i] * 0.5 + 0.5, where=written)
        for name, chans in positions.items():
            view = self.maps[name][out]
            for i in range(len(chans)):
                np.copyto(view[..., i], chans[i], where=written, casting="unsafe")
        self.coverage[out] = covered
        if self.baked is not None:
            self.baked[out] = written & ~covered

    def _average(self, vectors, positions, covered, written, out):
        """Sub-samples to texels: unit vectors become the normalized average of the used
        sub-samples of each texel (a covered texel's covered ones, a margin texel's baked ones),
        positions their average; returns them with the texels' coverage (any sub-sample
        covered) and written texels, and stores the covered fraction."""
        g = self.grid
        h, w = covered.shape[0] // g, covered.shape[1] // g

        def block_sum(a):
            return a.reshape(h, g, w, g).sum(axis=(1, 3), dtype=np.float64)
        count = block_sum(covered)
        self.fraction[out] = count / (g * g)
        texel_covered = count > 0
        used = covered | (written & ~np.repeat(np.repeat(texel_covered, g, axis=0), g, axis=1))
        inv = 1 / np.maximum(block_sum(used), 1)
        averaged = {name: normalize_soa([block_sum(np.where(used, c, 0)) for c in vec])
                    for name, vec in vectors.items()}
        means = {name: [block_sum(np.where(used, c, 0)) * inv for c in chans]
                 for name, chans in positions.items()}
        return averaged, means, texel_covered, block_sum(used) > 0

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
        _margin.extend_tile([self.maps[n] for n in names], self.coverage, self.settings.margin,
                            *box, [background(self.settings, n) for n in names], baked=self.baked,
                            fast=self.kernels.bake, prefilled=True)
        self.clock.add("margin", time.perf_counter() - t0)


def _set_ghost_offsets(layer, offsets):
    """A ghost layer's displacement (k, 3): where finite, and zero with ``valid`` False elsewhere."""
    layer.valid = np.isfinite(offsets).all(axis=1)
    layer.offset = np.where(layer.valid[:, None], offsets, 0.0)


def _scatter(channels, mask, dtype=np.float64):
    """(c, *mask.shape) array holding ``channels`` (c (k,) arrays, k = mask.sum()) at the texels
    of ``mask``, zero elsewhere."""
    out = np.zeros((len(channels),) + mask.shape, dtype=dtype)
    for a, values in zip(out, channels):
        a[mask] = values
    return out
