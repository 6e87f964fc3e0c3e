"""UDIM tile sets: one map per UV tile, each baked as an ordinary bake.

Tile ``1001 + u_tile + 10 v_tile`` holds the UVs ``u_tile <= u <= u_tile + 1``,
``v_tile <= v <= v_tile + 1``, and those within ``tolerances.UV`` (1e-5) outside its border (a
rounding error: Smart UV Project leaves islands 1e-7 outside the square); ``u_tile`` runs from 0
to 9 and ``v_tile`` from 0 to 99 (tiles 1001 to 2000). Every tile the UVs touch (a triangle's
UV area overlaps it) is baked at the map size through :func:`core.pipeline.iter_bake`, one tile
at a time, so memory is that of one tile. A triangle that crosses a tile border is split
between the tiles: each tile rasterizes its own part.

Each tile is baked as a map larger than the tile by ``extend = margin + 1 + 2 blur`` texels on
every side, with the tile's UVs shifted into place, then cut to the tile: the ring around the
tile holds the neighbouring tiles' triangles at their true place, so the surface continues
across the tile border. The fans (and the blur) of texels at the border see their neighbours
on the other side, and margins extend from the nearest covered texel, whichever tile it lies
in. A tile set of a surface mapped continuously across tiles is therefore texel for texel the
bake of one big map over the same UV range. The displacement sees the true UVs (``u`` of
tile 1002 runs from 1 to 2).
"""

from dataclasses import dataclass, field

import numpy as np

from . import tolerances
from .displacement import SurfaceDirection, SurfacePoints, has_derivatives
from .errors import MeshError
from .pipeline import NO_TEXEL, BakeResult, NoTexelError, iter_bake
from .raster import RasterSetup
from .settings import NORMAL_MAPS, BakeSettings
from .soup import TriangleSoup
from .tangent import NEUTRAL_OBJECT, NEUTRAL_TANGENT

FIRST_TILE = 1001
U_TILES = 10
V_TILES = 100
# triangles examined at a time when finding the tiles they touch
_CHUNK = 1 << 17


def tile_number(u_tile, v_tile):
    return FIRST_TILE + int(u_tile) + U_TILES * int(v_tile)


def tile_offset(number):
    """(u_tile, v_tile) of a tile number."""
    k = int(number) - FIRST_TILE
    return k % U_TILES, k // U_TILES


def _tri_area2(uvs):
    a, b, c = uvs[:, 0], uvs[:, 1], uvs[:, 2]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def _overlaps(tri, cells):
    """Whether each triangle's interior meets its unit cell's interior (separating axes: the
    cells' bounds hold by construction, so only the triangles' three edge normals are left).
    tri : (k, 3, 2) float64; cells : (k, 2) int64. Returns (k,) bool."""
    square = cells[:, None, :] + np.array([[0, 0], [1, 0], [0, 1], [1, 1]], dtype=np.float64)[None]
    keep = np.ones(tri.shape[0], dtype=bool)
    for s, e in ((0, 1), (1, 2), (2, 0)):
        edge = tri[:, e] - tri[:, s]
        normal = np.stack([-edge[:, 1], edge[:, 0]], axis=1)
        pt = np.einsum("kjc,kc->kj", tri, normal)
        ps = np.einsum("kjc,kc->kj", square, normal)
        keep &= (pt.max(axis=1) > ps.min(axis=1)) & (ps.max(axis=1) > pt.min(axis=1))
    return keep


def on_borders(uvs):
    """UVs within ``tolerances.UV`` of a tile border (an integer) moved onto it: a rounding error
    outside a tile's border belongs to the tile (float64 array of the same shape)."""
    uvs = np.asarray(uvs, dtype=np.float64)
    border = np.rint(uvs)
    return np.where(np.abs(uvs - border) <= tolerances.UV, border, uvs)


def tile_cells(uvs):
    """The unit UV cells ``(u_tile, v_tile)`` whose interior a triangle of positive UV area
    overlaps, its corners within ``tolerances.UV`` of a tile border taken on it (a triangle
    reaching no farther into a cell covers no texel there: see ``core.tolerances``).

    Parameters
    ----------
    uvs : (t, 3, 2) float, corner UVs

    Returns
    -------
    (k, 2) int64, unique cells, sorted by tile number order (v, then u)
    """
    uvs = np.asarray(uvs, dtype=np.float64)
    found = []
    for start in range(0, uvs.shape[0], _CHUNK):
        tri = uvs[start:start + _CHUNK]
        tri = tri[np.isfinite(tri).all(axis=(1, 2)) & (_tri_area2(tri) != 0)]
        tri = on_borders(tri)
        lo = np.floor(tri.min(axis=1)).astype(np.int64)
        hi = np.ceil(tri.max(axis=1)).astype(np.int64) - 1
        span = hi - lo + 1
        counts = span[:, 0] * span[:, 1]
        owner = np.repeat(np.arange(tri.shape[0]), counts)
        index = np.arange(owner.size) - np.repeat(np.cumsum(counts) - counts, counts)
        cells = lo[owner] + np.stack([index % span[owner, 0], index // span[owner, 0]], axis=1)
        found.append(np.unique(cells[_overlaps(tri[owner], cells)], axis=0))
    cells = np.unique(np.concatenate(found), axis=0) if found else np.zeros((0, 2), dtype=np.int64)
    return cells[np.lexsort((cells[:, 0], cells[:, 1]))].reshape(-1, 2)


def describe_tiles(cells):
    """Tile numbers as a user reads them: ``1001, 1002 and 1011``."""
    names = [str(tile_number(u, v)) for u, v in cells]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def tiles_of(uvs):
    """Sorted tile numbers a UDIM bake of ``uvs`` makes; refuses UVs outside the tile range."""
    cells = tile_cells(uvs)
    bad = (cells[:, 0] < 0) | (cells[:, 0] >= U_TILES) | (cells[:, 1] < 0) | (cells[:, 1] >= V_TILES)
    if bad.any():
        u = np.asarray(uvs)[..., 0]
        v = np.asarray(uvs)[..., 1]
        raise MeshError(f"UDIM tiles hold UVs from u 0 to {U_TILES} and v 0 to {V_TILES} (tiles {FIRST_TILE} "
                        f"to {tile_number(U_TILES - 1, V_TILES - 1)}); this UV map reaches u {u.min():g} to "
                        f"{u.max():g}, v {v.min():g} to {v.max():g}: move its islands into that range")
    if cells.shape[0] == 0:
        raise MeshError(NO_TEXEL.split(":")[0] + ": every triangle has zero UV area")
    return [tile_number(u, v) for u, v in cells]


def tile_hint(uvs):
    """What to do when a bake of the 0..1 square finds no texel, or "" when the UVs touch no
    tile beyond 1001 (then the UVs themselves are broken)."""
    cells = tile_cells(uvs)
    if cells.shape[0] == 0 or (cells.shape[0] == 1 and tuple(cells[0]) == (0, 0)):
        return ""
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < U_TILES) & (cells[:, 1] >= 0) & (cells[:, 1] < V_TILES)
    if not inside.all():
        return "; its UVs lie outside the UDIM tiles too: unwrap the mesh into the 0..1 UV square"
    word = "tile" if cells.shape[0] == 1 else "tiles"
    return (f"; its UVs lie in UDIM {word} {describe_tiles(cells)}: bake UDIM tiles (<UDIM> in the "
            f"output file name, or the UDIM setting) or unwrap the mesh into the 0..1 square")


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
        if not isinstance(soup, TriangleSoup):
            raise TypeError("soup must be a TriangleSoup")
        self.soup, self.displacement, self.settings = soup, displacement, settings.validate()
        if settings.space == "TANGENT" and soup.tangents is None:
            raise MeshError("tangent space needs tangents; bake in object space or supply them")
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
            out.path = result.path
            for stage, seconds in result.timings.items():
                out.timings[stage] = out.timings.get(stage, 0.0) + seconds
            consume(number, result)
            del result
            if per_tile is not None:
                yield (i + 1) * per_tile, len(self.tiles) * per_tile
        if out.covered == 0:
            raise MeshError(NO_TEXEL)
        if out.skipped:
            n = out.skipped
            out.warnings.append(f"{n} triangle{'s' if n != 1 else ''} with no UV area (zero or broken UVs) "
                                f"{'were' if n != 1 else 'was'} not baked")
        return out


def skipped_triangles(uvs, settings):
    """Triangles with zero UV area at the map's resolution (the rasterizer skips them)."""
    return sum(RasterSetup(uvs[i:i + _CHUNK], settings.width, settings.height).skipped
               for i in range(0, len(uvs), _CHUNK))


def crop(result, extend, settings):
    """The tile of a grown bake: views of the middle ``settings.height x settings.width``."""
    box = (slice(extend, extend + settings.height), slice(extend, extend + settings.width))
    return BakeResult({k: v[box] for k, v in result.maps.items()}, result.coverage[box], settings,
                      result.timings, result.skipped, {k: v[box] for k, v in result.rgba.items()},
                      list(result.warnings), path=result.path)


def blank_result(settings):
    """A tile with no covered texel (a triangle only grazes it): the background colours."""
    h, w = settings.height, settings.width
    neutral = NEUTRAL_TANGENT if settings.space == "TANGENT" else NEUTRAL_OBJECT
    rgba, maps = {}, {}
    for name in settings.map_names:
        if name in NORMAL_MAPS:
            rgba[name] = np.ones((h, w, 4), dtype=np.float32)
            rgba[name][..., :3] = neutral
            maps[name] = rgba[name][..., :3]
        else:
            maps[name] = np.zeros((h, w, 3), dtype=np.float32)
    return BakeResult(maps, np.zeros((h, w), dtype=bool), settings, {}, 0, rgba, [])
