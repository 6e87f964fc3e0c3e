"""UDIM tile sets: one map per UV tile, each baked as an ordinary bake.

Which tiles the UVs touch, and the tiles' numbers, are :mod:`core.uv_tiles`. Every tile the UVs
touch (a triangle's UV area overlaps it) is baked at the map size through
:func:`core.pipeline.iter_bake`, one tile at a time, so memory is that of one tile. A triangle
that crosses a tile border is split between the tiles: each tile rasterizes its own part.

Each tile is baked as a map larger than the tile by ``extend = margin + 1 + 2 blur`` texels on
every side, with the tile's UVs shifted into place, then cut to the tile: the ring around the
tile holds the neighbouring tiles' triangles at their true place, so the surface continues
across the tile border. The fans (and the blur) of texels at the border see their neighbours
on the other side, and margins extend from the nearest covered texel, whichever tile it lies
in. A tile set of a surface mapped continuously across tiles is therefore texel for texel the
bake of one big map over the same UV range. The displacement sees the true UVs (``u`` of
tile 1002 runs from 1 to 2).
"""

from dataclasses import dataclass, field, replace

import numpy as np

from .baker import new_outputs
from .displacement import SurfaceDirection, SurfacePoints, has_derivatives, source_warnings
from .errors import NO_TEXEL, NoTexelError
from .pipeline import BakeResult, check_input, iter_bake, warnings_of
from .raster import RasterSetup
from .settings import BakeSettings
from .soup import TriangleSoup
from .uv_tiles import CHUNK, tile_offset, tiles_of


class TileDisplacement:
    """A displacement source seen through one tile's bake: the points' triangles, UVs and soup
    are turned back into the whole mesh's, so the source sees the true UVs."""

    def __init__(self, source, soup, ids, scale, offset):
        self.source, self.soup, self.ids = source, soup, ids
        self.scale, self.offset = np.asarray(scale, dtype=np.float64), np.asarray(offset, dtype=np.float64)
        self.thread_safe = bool(getattr(source, "thread_safe", True))
        self.exclusive = bool(getattr(source, "exclusive", False))
        self.precision = getattr(source, "precision", "float32")
        if has_derivatives(source):
            self.derivatives = self._derivatives

    @property
    def warnings(self):
        """The source's warnings (core.displacement.source_warnings)."""
        return source_warnings(self.source)

    def _true(self, points):
        return SurfacePoints(triangle=self.ids[points.triangle], barycentric=points.barycentric,
                             position=points.position, normal=points.normal,
                             uv=points.uv * self.scale + self.offset, soup=self.soup, extra=points.extra)

    def __call__(self, points):
        return self.source(self._true(points))

    def _derivatives(self, points, directions):
        """The source's exact derivatives, along directions whose UV rates are the whole map's."""
        true = [SurfaceDirection(position=d.position, normal=d.normal, uv=d.uv * self.scale,
                                 barycentric=d.barycentric) for d in directions]
        return self.source.derivatives(self._true(points), true)


@dataclass
class UdimResult:
    """What a UDIM bake made: BakeResult's summary attributes over every tile.

    Attributes
    ----------
    settings : BakeSettings, one tile's (every tile has the map size)
    tiles : list of int, the tile numbers baked
    covered : int, covered texels over every tile
    timings : dict of stage -> seconds, summed over tiles and threads
    skipped : int, triangles with zero UV area
    warnings : list of str
    path : str, the path the tiles were baked by (BakeResult.path)
    """

    settings: BakeSettings
    tiles: list
    covered: int = 0
    timings: dict = field(default_factory=dict)
    skipped: int = 0
    warnings: list = field(default_factory=list)
    path: str = ""


class UdimBake:
    """A UDIM bake of a soup: :attr:`tiles` to bake, :meth:`steps` to bake them one by one."""

    def __init__(self, soup, displacement, settings):
        self.soup, self.displacement, self.settings = soup, displacement, check_input(soup, settings)
        self.tiles = tiles_of(soup.uvs)
        self.extend = settings.margin + 1 + 2 * settings.blur

    def tile_bake(self, number):
        """The soup, displacement and settings of one tile's ordinary bake (the tile grown by
        :attr:`extend` texels on every side, the UVs shifted so that it sits in the middle)."""
        s, e = self.settings, self.extend
        ut, vt = tile_offset(number)
        size = np.array([s.width, s.height], dtype=np.float64)
        grown = size + 2 * e
        lo, hi = self.soup.uvs.min(axis=1), self.soup.uvs.max(axis=1)
        reach = e / size
        near = ((hi > np.array([ut, vt]) - reach) & (lo < np.array([ut + 1, vt + 1]) + reach)).all(axis=1)
        ids = np.flatnonzero(near)
        uvs = ((self.soup.uvs[ids] - np.array([ut, vt])) * size + e) / grown
        soup = self.soup
        part = TriangleSoup(soup.positions[ids], soup.normals[ids], uvs,
                            None if soup.tangents is None else soup.tangents[ids],
                            {k: v[ids] for k, v in soup.attributes.items()},
                            None if soup.vertex_index is None else soup.vertex_index[ids]) if ids.size else None
        displacement = TileDisplacement(self.displacement, soup, ids, grown / size,
                                        np.array([ut, vt]) - e / size)
        settings = BakeSettings(**{**vars(s), "width": s.width + 2 * e, "height": s.height + 2 * e})
        return part, displacement, settings

    def tile_steps(self, number):
        """Generator: one tile's bake (yields ``(done, total)``), returns its BakeResult."""
        part, displacement, settings = self.tile_bake(number)
        try:
            if part is None:
                raise NoTexelError(NO_TEXEL)
            result = yield from iter_bake(part, displacement, settings)
        except NoTexelError:
            return blank_result(self.settings)
        return crop(result, self.extend, self.settings)

    def steps(self, consume):
        """Generator: bake every tile in turn, calling ``consume(number, BakeResult)`` after
        each (the result is dropped afterwards); yields ``(done, total)`` over all tiles and
        returns a :class:`UdimResult`. Refuses a set in which no tile covers a texel."""
        out = UdimResult(self.settings, list(self.tiles), skipped=skipped_triangles(self.soup.uvs, self.settings))
        per_tile = None
        for i, number in enumerate(self.tiles):
            steps = self.tile_steps(number)
            while True:
                try:
                    done, total = next(steps)
                except StopIteration as stop:
                    result = stop.value
                    break
                per_tile = total
                yield i * total + done, len(self.tiles) * total
            out.covered += result.covered
            out.path = result.path or out.path  # a blank tile ran no code
            for stage, seconds in result.timings.items():
                out.timings[stage] = out.timings.get(stage, 0.0) + seconds
            consume(number, result)
            del result
            if per_tile is not None:
                yield (i + 1) * per_tile, len(self.tiles) * per_tile
        if out.covered == 0:
            raise NoTexelError(NO_TEXEL)
        out.warnings = warnings_of(self.settings, out.skipped, self.displacement)
        return out


def skipped_triangles(uvs, settings):
    """Triangles with zero UV area at the map's resolution (the rasterizer skips them)."""
    return sum(RasterSetup(uvs[i:i + CHUNK], settings.width, settings.height).skipped
               for i in range(0, len(uvs), CHUNK))


def crop(result, extend, settings):
    """The tile of a grown bake: its per-texel arrays (maps, coverage, rgba, fraction) cut to
    views of the middle ``settings.height x settings.width``, the rest as the bake gave them."""
    box = (slice(extend, extend + settings.height), slice(extend, extend + settings.width))
    return replace(result, maps={k: v[box] for k, v in result.maps.items()}, coverage=result.coverage[box],
                   settings=settings, rgba={k: v[box] for k, v in result.rgba.items()},
                   fraction=None if result.fraction is None else result.fraction[box],
                   warnings=list(result.warnings))


def blank_result(settings):
    """A tile with no covered texel (a triangle only grazes it): the background colours."""
    maps, rgba, coverage, fraction = new_outputs(settings)
    return BakeResult(maps, coverage, settings, rgba=rgba, fraction=fraction)
