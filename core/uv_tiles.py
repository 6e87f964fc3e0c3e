"""UV tiles: which UDIM tiles a UV map touches, their numbers and borders (no baking).

Tile ``1001 + u_tile + 10 v_tile`` holds the UVs ``u_tile <= u <= u_tile + 1``,
``v_tile <= v <= v_tile + 1``, and those within ``tolerances.UV`` (1e-5) outside its border (a
rounding error: Smart UV Project leaves islands 1e-7 outside the square); ``u_tile`` runs from 0
to 9 and ``v_tile`` from 0 to 99 (tiles 1001 to 2000). A triangle touches a tile when its UV
area overlaps the tile's interior.

A leaf module (numpy, core.tolerances and core.errors only): the pipeline names the tiles of UVs
outside the 0..1 square in its refusal, and core.udim bakes the tiles.
"""

import numpy as np

from . import tolerances
from .errors import NO_TEXEL_START, MeshError, NoTexelError

FIRST_TILE = 1001
U_TILES = 10
V_TILES = 100
# triangles examined at a time when finding the tiles they touch
CHUNK = 1 << 17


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
    for start in range(0, uvs.shape[0], CHUNK):
        tri = uvs[start:start + CHUNK]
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
        raise NoTexelError(NO_TEXEL_START + ": every triangle has zero UV area")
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
