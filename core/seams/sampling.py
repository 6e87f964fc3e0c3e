"""The ghosts in each tile: rasterized with the tile's region (:class:`Continuation`,
:class:`GhostLayer`), the nearest ghost sample per texel, and the fan kernels and blur of the
texels that read across a seam (:func:`continued_kernels`).
"""

from dataclasses import dataclass

import numpy as np

from ..normals import blur_soa, fan_normals_soa
from ..raster import RasterSetup, rasterize_pairs
from .ghosts import border_frames, build_ghosts, segment_distance
from .topology import mesh_adjacency


def grown_box(row, col, radius, shape):
    """(r0, r1, c0, c1): the bounding box of texels (row, col) (k > 0) grown by ``radius``,
    within an array of ``shape``."""
    r0, c0 = max(int(row.min()) - radius, 0), max(int(col.min()) - radius, 0)
    return r0, min(int(row.max()) + radius + 1, shape[0]), c0, min(int(col.max()) + radius + 1, shape[1])


def dilated_at(mask, radius, row, col):
    """:func:`box_dilate` of ``mask`` read at texels (row, col) only: worked on the bounding box
    of those texels grown by ``radius`` (what their neighbourhoods can reach), not the whole
    mask. (k,) bool."""
    if row.size == 0:
        return np.zeros(0, dtype=bool)
    r0, r1, c0, c1 = grown_box(row, col, radius, mask.shape)
    return box_dilate(mask[r0:r1, c0:c1], radius)[row - r0, col - c0]


def box_dilate(mask, radius):
    """(h, w) bool: texels within ``radius`` texels (Chebyshev) of a true texel of ``mask``."""
    out = mask
    for axis in (0, 1):
        n = out.shape[axis]
        pad = [(0, 0), (0, 0)]
        pad[axis] = (radius + 1, radius)
        c = np.cumsum(np.pad(out, pad).astype(np.int32), axis=axis)
        out = (np.take(c, np.arange(2 * radius + 1, 2 * radius + 1 + n), axis=axis)
               - np.take(c, np.arange(0, n), axis=axis)) > 0
    return out


@dataclass
class GhostLayer:
    """The ghost samples of one tile's region (see ``core.baker.Tile``): at most one per
    (texel, island), the ghost of that island nearest to its border edge, kept only where the
    island's fans, blur or margin read it (within the halo of the island's texels, and not
    under the island's own coverage).

    Attributes
    ----------
    index : (k,) intp, texel (flat index into the region)
    label : (k,) int64, the island it continues
    ghost : (k,) intp, its ghost triangle
    bary : (k, 3) float64, barycentric weights (of the source face's corners)
    primary : (k,) bool, the sample is an uncovered texel's own: the nearest of its samples to a
        border edge (only where margins are baked)
    position : (k, 3) float64, normal_raw : (k, 3) float32, normal : (k, 3) float32, unit,
    uv : (k, 2) float64, the source face's own UVs, winding : (k,) float32
    offset : (k, 3) float64 or None before the displacement
    valid : (k,) bool or None: the displacement is finite there
    """

    index: np.ndarray
    label: np.ndarray
    ghost: np.ndarray
    bary: np.ndarray
    primary: np.ndarray
    position: np.ndarray = None
    normal_raw: np.ndarray = None
    normal: np.ndarray = None
    uv: np.ndarray = None
    winding: np.ndarray = None
    offset: np.ndarray = None
    valid: np.ndarray = None

    def take(self, keep):
        return GhostLayer(*(None if getattr(self, f) is None else getattr(self, f)[keep]
                            for f in self.__dataclass_fields__))


def _nearest_samples(pairs, ghosts, scale, region, real_label, faces, wanted):
    """From the (texel, ghost) pairs of a region: the best sample per (texel, island) (nearest
    to its border edge, then shallowest, then lowest ghost id: the same whatever the tiling),
    leaving out samples under their own island, samples outside the strip of their border
    edge (another border edge is nearer there) and pairs not ``wanted`` ((k,) bool). Returns
    (index, label, ghost, bary, distance, tie) with ``tie`` the (depth, ghost) order as one int64."""
    row, col, g, w = pairs
    index = row * real_label.shape[1] + col
    keep = wanted
    row, col, g, w, index = row[keep], col[keep], g[keep], w[keep], index[keep]
    label = ghosts.label[g]
    x, y = col + region[0] + 0.5, row + region[1] + 0.5
    keep = real_label.ravel()[index] != label
    gk = g[keep]
    keep[keep] = _point_in_strip(x[keep], y[keep], ghosts.root[gk], ghosts.before[gk], ghosts.after[gk], scale)
    index, label, g, w, x, y = index[keep], label[keep], g[keep], w[keep], x[keep], y[keep]
    a, b = ghosts.root[g, 0] * scale, ghosts.root[g, 1] * scale
    distance = segment_distance(x, y, a[:, 0], a[:, 1], b[:, 0], b[:, 1])
    tie = ghosts.depth[g] * len(ghosts) + g
    best = best_of_groups(index * faces + label, distance, tie)
    return index[best], label[best], g[best], w[best], distance[best], tie[best]


def best_of_groups(group, distance, tie):
    """The element of each group with the least distance, then the least tie (unique within a
    group): (m,) indices, in the order of the groups. One sort and two reductions (none for no
    elements: ``reduceat`` refuses an empty array)."""
    if group.size == 0:
        return np.zeros(0, dtype=np.intp)
    order = np.argsort(group, kind="stable")
    ordered = group[order]
    starts = np.flatnonzero(np.r_[True, ordered[1:] != ordered[:-1]])
    run = np.repeat(np.arange(starts.size), np.diff(np.r_[starts, order.size]))
    d = distance[order]
    nearest = d == np.minimum.reduceat(d, starts)[run]
    t = np.where(nearest, tie[order], np.iinfo(np.int64).max)
    return order[nearest & (t == np.minimum.reduceat(t, starts)[run])]


def _point_in_strip(x, y, root, before, after, scale):
    """:func:`_strip` for single points (k,), in plain arithmetic."""
    ax, ay = root[:, 0, 0] * scale[0], root[:, 0, 1] * scale[1]
    bx, by = root[:, 1, 0] * scale[0], root[:, 1, 1] * scale[1]

    def param(ox, oy, far):
        missing = np.isnan(far[:, 0])
        fx, fy = np.where(missing, ox + 1, far[:, 0] * scale[0]), np.where(missing, oy, far[:, 1] * scale[1])
        dx, dy = fx - ox, fy - oy
        return ((x - ox) * dx + (y - oy) * dy) / np.maximum(dx * dx + dy * dy, 1e-300), missing
    t, _ = param(ax, ay, root[:, 1])
    after_b, no_next = param(bx, by, after)
    before_a, no_previous = param(ax, ay, before)
    return (((t >= 0) & (t <= 1)) | ((t > 1) & (no_next | (after_b < 0)))
            | ((t < 0) & (no_previous | (before_a < 0))))


def _read_by_fans(index, label, primary, real_label, halo):
    """(k,) bool: the samples within ``halo`` texels (Chebyshev) of a texel of their own island
    in the tile's inner part (a covered texel, or an uncovered one whose own sample it is)."""
    H, W = real_label.shape
    keep = np.zeros(index.size, dtype=bool)
    inner = np.full((H, W), -1, dtype=np.int64)
    inner[halo:H - halo, halo:W - halo] = real_label[halo:H - halo, halo:W - halo]
    flat = inner.ravel()
    flat[index[primary]] = label[primary]
    for island in np.unique(label):
        mine = np.flatnonzero(label == island)
        keep[mine] = dilated_at(inner == island, halo, index[mine] // W, index[mine] % W)
    return keep


def _primary(index, distance, tie, uncovered):
    """(k,) bool: each uncovered texel's own sample, the nearest of its samples (of any island)
    to a border edge."""
    cand = np.flatnonzero(uncovered)
    out = np.zeros(index.size, dtype=bool)
    out[cand[best_of_groups(index[cand], distance[cand], tie[cand])]] = True
    return out


class Continuation:
    """The surface continued across the seams of one bake: the ghosts, their rasterizer set-up
    (beyond the map's border too) and their corner data.

    Parameters
    ----------
    soup : TriangleSoup
    setup : RasterSetup of the real UVs, at the raster's size (sub-samples with several samples)
    reach : float, how far (raster texels) from a border edge ghosts are needed
    beyond : float, how far beyond the map's border they are needed
    frames : str or None, "PIXEL" or "VERTEX" for tangent-space bakes (their bitangents), None
    budget : int or None, see :func:`build_ghosts`
    adjacency : the soup's :func:`mesh_adjacency` when already computed, or None
    """

    def __init__(self, soup, setup, reach, beyond, frames=None, budget=None, adjacency=None):
        if adjacency is None:
            adjacency = mesh_adjacency(soup.positions, soup.vertex_index, setup.kernels.setup)
        self.adjacency = adjacency
        g = self.ghosts = build_ghosts(soup, setup, self.adjacency, reach, beyond, budget)
        self.scale = np.array([setup.width, setup.height], dtype=np.float64)
        self.faces = len(soup)
        self.setup = RasterSetup(g.chart, setup.width, setup.height, clip=False, kernels=setup.kernels)
        self.positions = soup.positions[g.source]
        self.normals = soup.normals[g.source].astype(np.float32)
        self.uvs = soup.uvs[g.source]
        self.frame_normals = self.tangents = self.bitangents = None
        if frames is not None:
            normals, tangents, bitangents = border_frames(g, soup, frames == "VERTEX")
            self.frame_normals, self.tangents = normals.astype(np.float32), tangents.astype(np.float32)
            self.bitangents = None if bitangents is None else bitangents.astype(np.float32)

    def __len__(self):
        return len(self.ghosts)

    def layer(self, region, real_label, halo, margins, halo_margins=False):
        """The :class:`GhostLayer` of a tile's region, or None when no ghost sample is needed.

        Parameters
        ----------
        region : (x0, y0, x1, y1) int, raster texels, the tile and its halo (may pass the map's
            border)
        real_label : (H, W) int64, the island of the real triangle covering each texel (-1: none)
        halo : int, texels, the tile's halo (the reach of fans and blur)
        margins : bool, whether uncovered texels of the tile get their own sample (baked margins)
        halo_margins : bool, the uncovered texels of the halo too (the smooth method's rows of
            neighbours read their values)
        """
        pairs = rasterize_pairs(self.setup, *region)
        if pairs[0].size == 0:
            return None
        # only texels a fan can read: by a covered texel, or an uncovered one (a margin texel)
        wanted = dilated_at(real_label >= 0, halo, pairs[0], pairs[1])
        if margins:
            wanted |= real_label[pairs[0], pairs[1]] < 0
        index, label, ghost, bary, distance, tie = _nearest_samples(pairs, self.ghosts, self.scale, region, real_label,
                                                                    self.faces, wanted)
        H, W = real_label.shape
        row, col = index // W, index % W
        inner = (row >= halo) & (row < H - halo) & (col >= halo) & (col < W - halo)
        primary = np.zeros(index.size, dtype=bool)
        if margins:
            uncovered = real_label.ravel()[index] < 0
            primary = _primary(index, distance, tie, uncovered) & (inner | halo_margins)
        keep = _read_by_fans(index, label, primary, real_label, halo)
        if not keep.any():
            return None
        out = GhostLayer(index[keep], label[keep], ghost[keep], bary[keep], primary[keep])
        self._interpolate(out)
        return out

    def _interpolate(self, layer):
        """Positions, normals, UVs and windings of a layer's samples."""
        g, w = layer.ghost, layer.bary
        layer.position = np.einsum("kc,kcd->kd", w, self.positions[g])
        layer.normal_raw = np.einsum("kc,kcd->kd", w.astype(np.float32), self.normals[g])
        length = np.linalg.norm(layer.normal_raw, axis=1, keepdims=True)
        layer.normal = layer.normal_raw / np.where(length > 0, length, 1)
        layer.uv = np.einsum("kc,kcd->kd", w, self.uvs[g])
        layer.winding = self.setup.winding[g].astype(np.float32)

    def frames(self, layer, keep):
        """The frames of samples ``keep`` of a layer (:func:`border_frames`): (normal, tangent,
        bitangent or None), (m, 3), (m, 4), (m, 3) float32, unnormalized as interpolated."""
        g, w = layer.ghost[keep], layer.bary[keep].astype(np.float32)

        def at(table):
            return None if table is None else np.einsum("kc,kcd->kd", w, table[g])
        return at(self.frame_normals), at(self.tangents), at(self.bitangents)


@dataclass
class TexelValues:
    """A tile's inner texels as the kernels give them: channel lists of (h, w) arrays.

    Attributes
    ----------
    written : (h, w) bool, texels with a value: the covered ones and, with baked margins, the
        uncovered ones with a sample of their own
    own : (h, w) intp, each uncovered written texel's sample in the layer (-1 elsewhere)
    shading, geometric, geometric_displaced : 3 arrays float32, unit normals
    position, displaced : 3 arrays float64, the undisplaced positions and the displaced ones
        relative to ``origin``
    origin : 3 floats
    """

    written: np.ndarray
    own: np.ndarray
    shading: list
    geometric: list
    geometric_displaced: list
    position: list
    displaced: list
    origin: list


def continued_kernels(tile, layer, halo, blur, winding, islands, dtype, fast=None, near_only=False, origin=None):
    """Steps 2 and 3 of a tile with ghost samples: each island's fans (and blur) on that island's
    texels continued by its ghost samples, so that a texel by a seam sees a full neighbourhood.

    Parameters
    ----------
    tile : core.baker.Tile (covered, triangle, position, normal, offset)
    layer : GhostLayer with offsets
    halo : int, blur : int, texels
    winding : (t,) float32, the real triangles' UV windings; islands : (t,) their islands
    dtype : dtype of the fan sums
    fast : core.compiled.kernels (the compiled path) or None
    near_only : only the texels within ``halo`` of a ghost sample of their island (the others'
        fans read no ghost sample: the caller has them from the plain kernels); for layers
        without primary samples (no baked margins)
    origin : 3 floats, the origin of the relative positions (None: the tile's first covered
        texel, or its first sample)

    Returns
    -------
    TexelValues
    """
    covered = tile.covered
    H, W = covered.shape
    inner = (slice(halo, H - halo), slice(halo, W - halo))
    real_label = np.where(covered, np.take(islands, tile.triangle), -1)
    mine_own = layer.primary & layer.valid
    own = np.full(H * W, -1, dtype=np.intp)
    own[layer.index[mine_own]] = np.flatnonzero(mine_own)
    own = own.reshape(H, W)
    label_map = np.where(covered, real_label, np.where(own >= 0, layer.label[own], -1))
    if origin is None:
        origin = [c[covered][0] for c in tile.position] if covered.any() else list(layer.position[0])
    shape = (H - 2 * halo, W - 2 * halo)
    out = TexelValues(written=label_map[inner] >= 0, own=own[inner],
                      shading=_composite(tile.normal, layer.normal.astype(np.float32), own, inner),
                      geometric=[np.zeros(shape, dtype=np.float32) for _ in range(3)],
                      geometric_displaced=[np.zeros(shape, dtype=np.float32) for _ in range(3)],
                      position=_composite(tile.position, layer.position, own, inner),
                      displaced=[np.zeros(shape) for _ in range(3)], origin=origin)
    written = np.zeros(shape, dtype=bool) if near_only else out.written
    # near only: the islands with a valid ghost sample (no other island's texel is near one)
    for island in _labels_of(layer.label[layer.valid] if near_only else label_map[inner][out.written]):
        centres = np.zeros((H, W), dtype=bool)
        centres[inner] = label_map[inner] == island
        if near_only:
            centres &= _near_samples(layer, island, (H, W), halo)
            if not centres.any():
                continue
            written |= centres[inner]
        _island_fans(tile, layer, island, centres, real_label == island, halo, blur, winding, dtype, out, fast)
    out.written = written
    return out


def _labels_of(labels):
    """The distinct non-negative labels of an int array, ascending."""
    if labels.size == 0:
        return np.zeros(0, dtype=np.int64)
    present = np.flatnonzero(np.bincount(labels + 1)) - 1  # labels >= -1 (-1: none)
    return present[present >= 0]


def _near_samples(layer, island, shape, reach):
    """(H, W) bool: the texels within ``reach`` (a square) of a valid ghost sample of ``island``."""
    index = layer.index[(layer.label == island) & layer.valid]
    out = np.zeros(shape, dtype=bool)
    if index.size == 0:
        return out
    rows, cols = index // shape[1], index % shape[1]
    r0, r1, c0, c1 = grown_box(rows, cols, reach, shape)
    samples = np.zeros((r1 - r0, c1 - c0), dtype=bool)
    samples[rows - r0, cols - c0] = True
    out[r0:r1, c0:c1] = box_dilate(samples, reach)
    return out


def _composite(real, ghost, own, inner):
    """3 (h, w) arrays: the real channels where covered, the texel's own sample's elsewhere."""
    mask = own[inner] >= 0
    picked = own[inner][mask]
    out = []
    for c in range(len(real)):
        a = real[c][inner].copy()
        a[mask] = ghost[picked, c]
        out.append(a)
    return out


def _numpy_island_fans(tile, layer, box, mine, dense, ghost, blur, winding, dtype, out, fast):
    """The composite of :func:`_island_fans` and its fans, in numpy (the fans compiled with
    ``fast``: core.compiled.kernels.fans); returns base, displaced, geometric and geometric
    displaced channels. :func:`_island_fans` takes core.compiled.kernels.composite instead where
    it can."""
    sample = np.where(ghost, dense, 0)

    def channels(real, samples, fill=0.0):
        return [np.where(mine, r[box], np.where(ghost, samples[sample, c], fill)) for c, r in enumerate(real)]
    base = [c - o for c, o in zip(channels(tile.position, layer.position), out.origin)]
    weight = (mine | ghost).astype(dtype)
    if blur:
        base = blur_soa(base, weight.astype(np.float64), blur)
    displaced = [b + d for b, d in zip(base, channels(tile.offset, layer.offset))]
    wind = np.where(mine, np.take(winding, tile.triangle[box]), np.where(ghost, layer.winding[sample], 0))
    core = (slice(1, -1), slice(1, -1))
    shading = [s[core] for s in channels(tile.normal, layer.normal.astype(np.float32))]
    wind = wind[core].astype(np.float32)
    if fast is not None and dtype == np.float32:
        shading = np.stack(shading)
        geometric, geometric_displaced = np.empty_like(shading), np.empty_like(shading)
        fast.fans(np.stack(base), np.stack(displaced), weight, wind, shading, geometric, geometric_displaced)
    else:
        full = bool(weight.min() > 0)
        geometric, _ = fan_normals_soa(base, weight, wind, shading, full)
        geometric_displaced, _ = fan_normals_soa(displaced, weight, wind, shading, full)
    return base, displaced, geometric, geometric_displaced


def _island_fans(tile, layer, island, centres, mine, halo, blur, winding, dtype, out, fast=None):
    """The fans of one island's texels (``centres``, (H, W) bool) into ``out``, on the bounding box
    of those texels grown by the halo: its real texels (``mine``) and its ghost samples."""
    rows, cols = np.nonzero(centres)
    H, W = centres.shape
    r0, r1 = max(rows.min() - halo, 0), min(rows.max() + halo + 1, H)
    c0, c1 = max(cols.min() - halo, 0), min(cols.max() + halo + 1, W)
    box = (slice(r0, r1), slice(c0, c1))
    mine = mine[box]
    pick = np.flatnonzero((layer.label == island) & layer.valid)
    pr, pc = layer.index[pick] // W - r0, layer.index[pick] % W - c0
    inside = (pr >= 0) & (pr < r1 - r0) & (pc >= 0) & (pc < c1 - c0)
    dense = np.full(mine.shape, -1, dtype=np.intp)
    dense[pr[inside], pc[inside]] = pick[inside]
    ghost = dense >= 0
    core = (slice(1, -1), slice(1, -1))
    if fast is not None and not blur and dtype == np.float32:
        h, w = mine.shape
        base, displaced = np.empty((3, h, w)), np.empty((3, h, w))
        weight, wind, shading = (np.empty(shape, dtype=np.float32) for shape in ((h, w), (h - 2, w - 2),
                                                                                (3, h - 2, w - 2)))
        # contiguous, the layouts the kernel was compiled for before the bake
        c = np.ascontiguousarray
        fast.composite(c(mine), dense, r0, c0, c(tile.position), c(tile.offset), c(tile.normal), c(tile.triangle),
                       winding, c(layer.position), c(layer.offset), c(layer.normal, dtype=np.float32),
                       c(layer.winding), c(out.origin, dtype=np.float64), base, displaced, weight, wind, shading)
        geometric, geometric_displaced = np.empty_like(shading), np.empty_like(shading)
        fast.fans(base, displaced, weight, wind, shading, geometric, geometric_displaced)
    else:
        base, displaced, geometric, geometric_displaced = _numpy_island_fans(tile, layer, box, mine, dense, ghost,
                                                                             blur, winding, dtype, out, fast)
    rr, cc = np.nonzero(centres[box][core])
    ti, tj = rr + r0 + 1 - halo, cc + c0 + 1 - halo
    for c in range(3):
        out.geometric[c][ti, tj] = geometric[c][rr, cc]
        out.geometric_displaced[c][ti, tj] = geometric_displaced[c][rr, cc]
        out.displaced[c][ti, tj] = displaced[c][core][rr, cc]
