"""The bake, tile by tile, by one of two methods (``BakeSettings.method``).

'PAPER', the paper's four steps:

1. rasterize the triangle soup into UV space; per texel the undisplaced position, the
   displacement evaluated on that texel, and the shading normal;
2. geometric displaced normals from the displaced position map (the Figure 1 fan kernel);
3. geometric normals the same way from the undisplaced (optionally blurred) position map;
4. displaced normal = normalize(shading + (2) - (3)), then tangent or object space.

'SMOOTH' (the default, ``core/smooth.py``): rasterize as in 1; per texel a point of the smooth
surface the mesh stands for and its normal, the displacement there and its derivatives (exact,
or from the source at points a fraction of a texel around it), and the normal of the displaced
surface from those derivatives, then tangent or object space.

The modules: this one holds the public API (:func:`bake`, :func:`iter_bake`, :func:`drive`,
:class:`BakeResult`) and the checks before a bake; core.baker a bake's shared state and its tile
stages (rasterize, displace, finish, margins); core.schedule the threads that run the tiles;
core.tables the corner tables in the two paths' layouts.

The map is cut into tiles; for the paper's method each tile is rasterized with a halo (one
texel for the kernel, plus twice the blur radius; the smooth method reads no neighbour and
needs none) so tiles are independent: they run on a thread pool (numpy
releases the GIL) and memory stays bounded at any resolution. Where an island ends at a seam,
its texels read the surface continued across it (core/seams/__init__.py: ghost faces, rasterized with
the tile, beyond the map's border too), and with Adjacent Faces margins the uncovered texels
near an island are baked from them; the rest of the margin follows in a second tiled pass
(Extend).
"""


from dataclasses import dataclass, field

import numpy as np

from . import displacement as _displacement
from . import memory as _memory
from . import seams as _seams
from . import smooth_curvature as _smooth_curvature
from .baker import TILE_BYTES, TILE_BYTES_SMOOTH, Baker, halo_of
from .errors import NO_TEXEL, NO_TEXEL_START, BakeCancelled, DisplacementError, MeshError, NoTexelError
from .schedule import Clock, Served, build, map_tiles, run, run_served
from .settings import BakeSettings
from .soup import TriangleSoup
from .uv_tiles import tile_hint


def _no_texel(soup):
    """The refusal of a bake that covers no texel, with the UDIM tiles the UVs touch."""
    hint = tile_hint(soup.uvs)
    if hint:
        return NoTexelError(NO_TEXEL_START + " of the 0..1 UV square" + hint)
    return NoTexelError(NO_TEXEL)


def check_input(soup, settings):
    """The refusals of a bake's input before any work (core.udim's too): the soup's type, the
    settings, tangents for tangent space. Returns the settings."""
    if not isinstance(soup, TriangleSoup):
        raise TypeError("soup must be a TriangleSoup")
    settings.validate()
    if settings.space == "TANGENT" and soup.tangents is None:
        raise MeshError("tangent space needs tangents; bake in object space or supply them")
    return settings


def estimate_memory(settings, displacement=None):
    """Bytes the bake will allocate at its peak (outputs, the tiles in flight, and at most the
    ghost faces' budget); a curvature map from the source's second derivatives (``displacement``
    gives them, with the smooth method) holds no copy of the texels (core.smooth_curvature)."""
    grid = settings.grid
    tile = min(max(settings.tile // grid, 1), max(settings.width, settings.height)) * grid + 2 * halo_of(settings)
    per_texel = TILE_BYTES_SMOOTH if settings.method == "SMOOTH" else TILE_BYTES
    ghosts = _seams.ghost_budget(settings.width, settings.height) * _seams.GHOST_BYTES
    exact = settings.method == "SMOOTH" and _smooth_curvature.has_second_derivatives(displacement)
    return int(settings.output_bytes(curvature_inputs=not exact) + settings.worker_count * tile * tile * per_texel
               + ghosts)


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
    fraction : (h, w) float32, the covered fraction of each texel's sub-samples, or None for
        one sample per texel (where it equals ``coverage``)
    path : str, which code ran: 'numba X.Y' (core.compiled's compiled kernels) or 'numpy (why not
        numba)'
    """

    maps: dict
    coverage: np.ndarray
    settings: BakeSettings
    timings: dict = field(default_factory=dict)
    skipped: int = 0
    rgba: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    fraction: np.ndarray = None
    path: str = ""

    @property
    def coverage_values(self):
        """(h, w) float32 coverage as files store it: the covered fraction of each texel."""
        return self.coverage.astype(np.float32) if self.fraction is None else self.fraction

    @property
    def covered(self):
        return int(self.coverage.sum())


def iter_bake(soup, displacement, settings):
    """The bake as a generator, for front ends with their own event loop.

    Yields ``(done, total)`` steps, repeating the last one while workers are busy (about
    every 50 ms), and returns the :class:`BakeResult` (``StopIteration.value``). Closing the
    generator stops the bake; nothing outside it has been changed. Arguments as :func:`bake`.
    While it runs, numpy allocates without its huge-page hint (core.memory).
    """
    with _memory.ordinary_pages():
        return (yield from _iter_bake(soup, displacement, settings))


def _iter_bake(soup, displacement, settings):
    check_input(soup, settings)
    clock = Clock()
    # a tile of the map holds grid**2 sub-samples per texel: as many points as ``tile``**2
    tiles = map_tiles(settings.width, settings.height, max(settings.tile // settings.grid, 1))
    total = 2 * len(tiles)
    yield 0, total
    # the set-up (the path's kernels, the rasterizer's set-up, the smooth base) on a thread of its
    # own: an event loop driving this generator (the interface's modal bake) keeps its ticks
    baker = yield from build(Baker, soup, displacement, settings, clock, tick=(0, total))
    try:
        return (yield from _bake_tiles(baker, soup, displacement, settings, clock, tiles))
    finally:
        baker.close()


def _bake_tiles(baker, soup, displacement, settings, clock, tiles):
    if baker.setup.active.size == 0:
        raise _no_texel(soup)
    workers = min(settings.worker_count, len(tiles))
    total = 2 * len(tiles)
    done = 0
    order = baker.tile_order(tiles)
    if _displacement.is_exclusive(displacement):
        steps = run(order, baker.tile, 1)
    elif _displacement.is_thread_safe(displacement):
        steps = run(order, baker.tile, workers, baker.working)
    elif workers <= 1:
        steps = run(order, baker.tile, 1)
    else:
        # the source stays on this thread: the pool runs the tiles whole, their calls to the
        # source made here (core.schedule.Served)
        baker.displacement = Served(displacement)
        steps = run_served(order, baker.tile, workers, baker.working, baker.displacement)
    for finished in steps:
        done += finished
        yield done, total
    baker.continuation  # noqa: B018 - the helper thread's errors, where no tile read its ghosts
    if baker.nonfinite:
        where = "sub-samples" if settings.grid > 1 else "texels"
        raise DisplacementError(f"the displacement is not finite (NaN or infinite) at {baker.nonfinite} {where}")
    if not baker.coverage.any():
        raise _no_texel(soup)
    if baker.curvature_inputs is not None:
        baker.curvature_pass()
    for finished in run(tiles, baker.margin_tile, workers):
        done += finished
        yield done, total
    return BakeResult(baker.maps, baker.coverage, settings, dict(clock.totals), baker.setup.skipped,
                      baker.rgba, warnings_of(settings, baker.setup.skipped, displacement), baker.fraction,
                      baker.path)


def warnings_of(settings, skipped, displacement=None):
    """What the user should know about a bake that succeeded (core.udim's over its tiles), with
    ``skipped`` triangles of zero UV area; then the displacement source's own warnings."""
    out = []
    if settings.method == "SMOOTH" and settings.blur:
        out.append("blur applies to the paper method only (the smooth method's base has no facets): "
                   "it was not used")
    if skipped:
        out.append(f"{skipped} triangle{'s' if skipped != 1 else ''} with no UV area (zero or broken UVs) "
                   f"{'were' if skipped != 1 else 'was'} not baked")
    out += _displacement.source_warnings(displacement)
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
