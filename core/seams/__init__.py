"""The surface continued across UV seams: ghost triangles.

A UV island ends at its border, but the surface goes on: across a seam (a mesh edge whose two
faces lie in different UV islands, or have different UVs on it) into the neighbouring face.
For every border edge of an island this module unfolds the neighbouring triangle into the
island's own UV chart, and keeps unfolding across the ghosts' other edges, several triangles
deep, until the ghosts are more than a given reach from the border edge they started from.

Unfolding across an edge is the similarity transform (a rotation, a uniform scale and a
translation) that maps the neighbour's UV edge onto the island's UV edge, reflected when
needed so that the ghost lies on the far side of the edge, as Blender's Adjacent Faces margin
maps a point across a seam by its edge parameter and distance. A ghost keeps the real
neighbour's corners: positions, normals, UVs (the displacement sees the surface's own texture
coordinates). Its tangent frame, for margins in tangent space, is the frame of the island's
border triangle it was unfolded from, extrapolated barycentrically (:func:`border_frames`): the
renderer reads a margin texel only through filtering (bilinear, mip levels) at points by the
border, where it decodes with that triangle's interpolated frame, so the margin continues that
very field; across a mirrored seam it keeps the island's handedness, not the neighbour's.

Mesh edges are matched by the 3-D positions of their corners (the soup's vertex indices only
speed that up: a mesh split along its seams has two vertices there), equal within
``tolerances.POSITION`` of the mesh's bounding-box diagonal (:func:`core.weld.vertex_ids`), so
that split vertices whose positions differ by float rounding are one; an edge with one face,
or more than two, is a true boundary and gets no ghost.

Arrays follow ``core.soup``: ``[triangle, corner, component]``; edge ``k`` of a triangle is the
one opposite its corner ``k``. Charts are in UV units; the raster works in (sub-)texels.
"""

from dataclasses import dataclass

import numpy as np

from .. import compiled as _compiled
from .. import weld as _weld
from ..fixed import HALF, ONE
from ..normals import blur_soa, fan_normals_soa
from ..raster import RasterSetup, rasterize_pairs

# unfolding stops after this many triangles even if ghosts are still within reach (a guard
# against pathological meshes; the reach stops it long before on any mesh of sane density)
MAX_GHOST_DEPTH = 64
# a neighbour's UV edge shorter than this (UV units) cannot be mapped onto another
MIN_UV_EDGE = 1e-12
# a ghost whose texel density (chart area over surface area) differs from its border triangle's
# by more than this factor (of areas: 16 is 4x in length) is no continuation of the island: such
# ghosts come from unfolding around a vertex with many UVs, shrinking at every step
DENSITY_RANGE = 16.0
# unfolding a strongly curved region (a crease, an ear) folds it over itself in the chart: faces
# far away on the surface land near the border. A ghost whose face is farther from its border
# edge on the surface than this many times the reach (in the border triangle's texels) is no
# continuation near the border
SURFACE_REACH = 1.5
# ghosts per texel of the map (beyond depth 2): the unfolding's time and memory kept in
# proportion to the bake's. A fine mesh and a margin as wide as its islands (16 texels of a 256
# map) would need every face ghosted into many islands; then the farthest margins are Extend's
GHOSTS_PER_TEXEL = 0.1
MIN_GHOSTS = 20_000
MAX_GHOSTS = 500_000
# bytes a ghost takes (its record, corner tables and rasterizer set-up), for memory estimates
GHOST_BYTES = 800


def ghost_budget(width, height):
    """How many ghosts beyond depth 2 a width x height map may have (for its margins)."""
    return int(min(max(GHOSTS_PER_TEXEL * width * height, MIN_GHOSTS), MAX_GHOSTS))


# the other two corners of each corner: its opposite edge runs from _NEXT to _PREV
_NEXT = np.array([1, 2, 0])
_PREV = np.array([2, 0, 1])


@dataclass
class Adjacency:
    """Which triangle lies across each edge.

    Attributes
    ----------
    vertex : (t, 3) int64, a vertex id per corner (equal positions within the tolerance, equal ids)
    neighbour : (t, 3) int64, the triangle across edge k, -1 on a boundary
    edge : (t, 3) int64, the index of that edge in the neighbour
    """

    vertex: np.ndarray
    neighbour: np.ndarray
    edge: np.ndarray


def vertex_ids(positions, vertex_index=None):
    """(t, 3) int64 ids of the corners' positions: positions within ``tolerances.POSITION`` of
    the mesh's bounding-box diagonal share one (:func:`core.weld.vertex_ids`, the same ids on
    the numpy and the compiled path)."""
    return _weld.vertex_ids(positions, vertex_index)


def mesh_adjacency(positions, vertex_index=None):
    """Triangles sharing an edge, matched by the positions of the edge's two corners (equal
    within ``tolerances.POSITION`` of the mesh's size: :func:`vertex_ids`).

    Parameters
    ----------
    positions : (t, 3, 3) float64
    vertex_index : (t, 3) ints or None, the corners' mesh vertices (:func:`vertex_ids`)

    Returns
    -------
    Adjacency; edges with one face or with more than two are boundaries, and so are the edges
    of triangles with two equal corners
    """
    t = positions.shape[0]
    vertex = vertex_ids(positions, vertex_index)
    fast = _compiled.setup_kernels()
    if fast is not None:
        neighbour, edge = np.full((t, 3), -1, dtype=np.int64), np.full((t, 3), -1, dtype=np.int64)
        fast.edge_pairs(np.ascontiguousarray(vertex), neighbour, edge)
        return Adjacency(vertex, neighbour, edge)
    a, b = vertex[:, _NEXT], vertex[:, _PREV]
    count = int(vertex.max()) + 1
    key = (np.minimum(a, b) * count + np.maximum(a, b)).ravel()
    proper = np.repeat((vertex[:, 0] != vertex[:, 1]) & (vertex[:, 1] != vertex[:, 2])
                       & (vertex[:, 0] != vertex[:, 2]), 3)
    ids = np.flatnonzero(proper)
    order = ids[np.argsort(key[ids], kind="stable")]
    key = key[order]
    start = np.ones(order.size, dtype=bool)
    start[1:] = key[1:] != key[:-1]
    group = np.cumsum(start) - 1
    size = np.bincount(group)[group] if order.size else np.zeros(0, dtype=np.int64)
    first = start & (size == 2)
    e1 = order[first]
    e2 = order[np.flatnonzero(first) + 1]
    neighbour = np.full(3 * t, -1, dtype=np.int64)
    edge = np.full(3 * t, -1, dtype=np.int64)
    neighbour[e1], edge[e1] = e2 // 3, e2 % 3
    neighbour[e2], edge[e2] = e1 // 3, e1 % 3
    return Adjacency(vertex, neighbour.reshape(t, 3), edge.reshape(t, 3))


def seam_edges(adjacency, fixed, area2, islands):
    """The UV-border edges that continue into another face.

    Parameters
    ----------
    adjacency : Adjacency
    fixed : (t, 3, 2) int64, snapped UVs (``RasterSetup.fixed``)
    area2 : (t,) int64, twice the UV area (0: the triangle is not rasterized)
    islands : (t,) int, UV island labels

    Returns
    -------
    tri, edge : (s,) int64, each seam edge as (triangle, edge index); the face across it has
        UV area and lies in another island or has other UVs on that edge
    """
    flags = _edge_flags(adjacency, fixed, area2, islands)
    if flags is not None:
        return np.nonzero(flags[0])
    tri, edge = np.nonzero(adjacency.neighbour >= 0)
    other = adjacency.neighbour[tri, edge]
    ok = (area2[tri] != 0) & (area2[other] != 0)
    a, b = _matched_corners(adjacency, tri, edge)
    same_uv = ((fixed[tri, _NEXT[edge]] == fixed[other, a]).all(axis=1)
               & (fixed[tri, _PREV[edge]] == fixed[other, b]).all(axis=1))
    seam = ok & ((islands[tri] != islands[other]) | ~same_uv)
    return tri[seam], edge[seam]


def _edge_flags(adjacency, fixed, area2, islands):
    """(seam, half): the (t, 3) bool edges of :func:`seam_edges` and :func:`half_seams` by the
    compiled set-up, or None on the numpy path."""
    fast = _compiled.setup_kernels()
    if fast is None:
        return None
    seam, half = np.empty(adjacency.neighbour.shape, dtype=bool), np.empty(adjacency.neighbour.shape, dtype=bool)
    c = np.ascontiguousarray
    fast.edge_flags(c(adjacency.neighbour, dtype=np.int64), c(adjacency.edge, dtype=np.int64),
                    c(adjacency.vertex, dtype=np.int64), c(fixed, dtype=np.int64), c(area2, dtype=np.int64),
                    c(islands, dtype=np.int32), seam, half)
    return seam, half


def _matched_corners(adjacency, tri, edge):
    """For edges (tri, edge): the corners of the neighbour holding this triangle's corners
    _NEXT[edge] and _PREV[edge]. Returns two (k,) int64 arrays."""
    other = adjacency.neighbour[tri, edge]
    oe = adjacency.edge[tri, edge]
    first, second = _NEXT[oe], _PREV[oe]
    same = adjacency.vertex[other, first] == adjacency.vertex[tri, _NEXT[edge]]
    return np.where(same, first, second), np.where(same, second, first)


@dataclass
class Ghosts:
    """Ghost triangles: neighbouring faces unfolded into the chart of the island they extend.

    Attributes
    ----------
    source : (g,) int64, the real triangle each ghost is a copy of
    chart : (g, 3, 2) float64, its corners in the island's chart (UV units), in the real
        triangle's corner order
    label : (g,) int64, the island it extends (a label of ``RasterSetup.islands``)
    depth : (g,) int64, 1 for the face across the border edge, 2 for its neighbours...
    root : (g, 2, 2) float64, the island's border edge it was unfolded from (UV units)
    sign : (g,) float64, the island's bitangent sign at that edge (+1 or -1; 1 without tangents)
    entry : (g,) int64, the edge of the source it was entered through
    origin : (g,) int64, which border edge it was unfolded from (an index over the border edges)
    border : (g,) int64, the real triangle of the island that border edge belongs to
    density : (g,) float64, UV area per surface area of the border triangle it was unfolded from
    edge3 : (g, 2, 3) float64, that border edge on the surface (object space)
    before, after : (g, 2) float64, the far ends of the island's border edges that meet the
        border edge at its first and second end (NaN where none does): with it they bound the
        strip of the map the border edge is nearest to, which its ghosts must overlap
    """

    source: np.ndarray
    chart: np.ndarray
    label: np.ndarray
    depth: np.ndarray
    root: np.ndarray
    sign: np.ndarray
    entry: np.ndarray
    origin: np.ndarray
    border: np.ndarray
    density: np.ndarray
    edge3: np.ndarray
    before: np.ndarray
    after: np.ndarray

    def __len__(self):
        return self.source.shape[0]

    def take(self, keep):
        return Ghosts(*(getattr(self, f)[keep] for f in self.__dataclass_fields__))

    @classmethod
    def concatenate(cls, parts):
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in cls.__dataclass_fields__))


def _cross2(a, b):
    return a.real * b.imag - a.imag * b.real


def unfold(adjacency, uvs, area2, parent_chart, parent_tri, edge):
    """Unfold the faces across edges of (real or ghost) triangles into the parents' charts.

    Parameters
    ----------
    adjacency : Adjacency
    uvs : (t, 3, 2) float64, the real UVs
    area2 : (t,) int64, twice the snapped UV area (0: skipped triangles are never unfolded)
    parent_chart : (k, 3, 2) float64, the parents' corners in the chart
    parent_tri : (k,) int64, the real triangle of each parent
    edge : (k,) int64, the parent's edge to unfold across

    Returns
    -------
    keep : (k,) bool, the edges that have a face across them that can be unfolded
    source : (m,) int64, that face, for the kept edges
    chart : (m, 3, 2) float64, its corners in the chart, in its own corner order
    entry : (m,) int64, the face's edge that was crossed
    """
    other = adjacency.neighbour[parent_tri, edge]
    keep = other >= 0
    keep[keep] = area2[other[keep]] != 0
    parent_tri, edge, other, parent_chart = parent_tri[keep], edge[keep], other[keep], parent_chart[keep]
    a, b = _matched_corners(adjacency, parent_tri, edge)
    rows = np.arange(other.size)
    z = parent_chart[..., 0] + 1j * parent_chart[..., 1]
    u = uvs[other, :, 0] + 1j * uvs[other, :, 1]
    ca, cb, ck = z[rows, _NEXT[edge]], z[rows, _PREV[edge]], z[rows, edge]
    ua, ub = u[rows, a], u[rows, b]
    span = ub - ua
    ok = np.abs(span) > MIN_UV_EDGE
    span = np.where(ok, span, 1.0)
    alpha = (cb - ca) / span
    chart = alpha[:, None] * (u - ua[:, None]) + ca[:, None]
    entry = adjacency.edge[parent_tri, edge]
    far = _cross2(cb - ca, chart[rows, entry] - ca)
    near = _cross2(cb - ca, ck - ca)
    mirror = far * near > 0
    alpha_m = (cb - ca) / np.conj(span)
    chart = np.where(mirror[:, None], alpha_m[:, None] * np.conj(u - ua[:, None]) + ca[:, None], chart)
    ok &= (far != 0) & np.isfinite(chart).all(axis=1)
    keep[keep] = ok
    return keep, other[ok], np.stack([chart.real, chart.imag], axis=-1)[ok], entry[ok]


def build_ghosts(soup, setup, adjacency, reach, beyond, budget=None):
    """Ghost triangles of every island border, unfolded until they are more than ``reach``
    texels of ``setup``'s raster from the border edge they started from, or more than
    ``beyond`` texels beyond the map's border (where only the fans of the map's border texels
    read them).

    Parameters
    ----------
    soup : TriangleSoup
    setup : RasterSetup of the real UVs at the raster's size
    adjacency : Adjacency of the soup
    reach, beyond : float, texels
    budget : int or None, at most this many ghosts beyond depth 2 (but those within ``beyond``
        of their border edge, which fans and blur read): the unfolding is breadth first and
        nearest first, so a budget leaves out the farthest (whose margins Extend fills)

    Returns
    -------
    Ghosts (possibly empty). The unfolding is breadth first and visits a face at most once per
    border edge (so it cannot spiral around a vertex); beyond depth 2, copies of a face in the
    same island whose centroids fall in the same texel are kept once (the copy nearest to its
    border edge: the unfoldings from neighbouring border edges of one seam meet there); and
    ghosts hidden by their own island (the texels of their centroid and of the points halfway to
    their corners all covered by it) are left out and not unfolded further, and so are ghosts
    whose texel density departs from their border triangle's by more than DENSITY_RANGE, ghosts
    outside the strip their border edge is nearest to, and unfoldings across half seams beyond
    depth 1: around a vertex with many UVs (the pole of a UV sphere) the unfolding would
    otherwise pile ghosts onto the island round and round.
    """
    area = surface_areas(soup.positions)
    half = half_seams(adjacency, setup.fixed)
    frontier = _first_level(soup, setup, adjacency, area)
    scale = np.array([setup.width, setup.height], dtype=np.float64)
    parts, seen, covered = [], _Seen(len(soup)), CoverageLocator(setup)
    count = 0
    for _ in range(MAX_GHOST_DEPTH):
        wanted = (_within_reach(frontier, scale, reach, beyond) & _in_strip(frontier, scale)
                  & _near_on_the_surface(frontier, soup.positions, scale, reach))
        frontier = frontier.take(wanted & _dense_alike(frontier, area))
        frontier = seen.fresh(frontier.take(~_hidden(frontier, covered, scale)), setup, scale)
        if budget is not None and len(frontier) and frontier.depth[0] > 2 and count + len(frontier) > budget:
            # the fans' and the blur's always; then the nearest of this level (the list's order)
            needed = _within_reach(frontier, scale, beyond + 1, beyond)
            room = np.cumsum(~needed) <= max(budget - count - int(needed.sum()), 0)
            frontier = frontier.take(needed | room)
        if len(frontier) == 0:
            break
        count += len(frontier)
        parts.append(frontier)
        frontier = _next_level(frontier, adjacency, soup.uvs, setup.area2, half)
    return Ghosts.concatenate(parts) if parts else frontier


def _first_level(soup, setup, adjacency, area):
    """The faces across the island borders' seam edges, unfolded onto them: Ghosts of depth 1."""
    tri, edge = seam_edges(adjacency, setup.fixed, setup.area2, setup.islands)
    keep, source, chart, entry = unfold(adjacency, soup.uvs, setup.area2, soup.uvs[tri], tri, edge)
    tri, edge = tri[keep], edge[keep]
    ends = np.stack([_NEXT[edge], _PREV[edge]], axis=1)
    root = soup.uvs[tri[:, None], ends]
    sign = np.ones(tri.size) if soup.tangents is None else np.where(soup.tangents[tri, ends[:, 0], 3] < 0, -1.0, 1.0)
    density = _uv_area(soup.uvs[tri]) / np.maximum(area[tri], np.finfo(np.float64).tiny)
    label = setup.islands[tri].astype(np.int64)
    before, after = _border_neighbours(setup, soup.uvs, tri, edge)
    return Ghosts(source, chart, label, np.ones(tri.size, dtype=np.int64), root, sign, entry,
                  np.arange(tri.size, dtype=np.int64), tri, density, soup.positions[tri[:, None], ends], before, after)


def _point_keys(fixed):
    """(...) int64 keys of snapped UV points (...,  2): equal points, equal keys."""
    return ((fixed[..., 0] + (1 << 29)) << 30) | (fixed[..., 1] + (1 << 29))


def _runs(*keys):
    """Sort by the keys (the last the primary) and mark where runs of equal keys start. Returns
    the order and (n,) bool run starts, in sorted order."""
    order = np.lexsort(keys)
    start = np.zeros(order.size, dtype=bool)
    start[:1] = True
    for k in keys:
        ordered = k[order]
        start[1:] |= ordered[1:] != ordered[:-1]
    return order, start


def _border_neighbours(setup, uvs, tri, edge):
    """For border edges (tri, edge) of islands: at each end, the far end (UV) of another border
    edge of the same island meeting it there, seam or true boundary (NaN where none does).
    Returns the (r, 2) float64 far ends at the edges' first (_NEXT) and second (_PREV) ends."""
    fast = _compiled.setup_kernels()
    if fast is not None:
        edges = np.flatnonzero(setup.uv_border(fast))
        other = fast.end_partners(edges, *setup.uv_points(fast), np.ascontiguousarray(setup.islands, dtype=np.int32))
        t, k = edges // 3, edges % 3
        return _border_ends(uvs, t, k, other, setup.area2.size, tri, edge)
    t, k = np.nonzero(np.repeat((setup.area2 != 0)[:, None], 3, axis=1))
    pa, pb = _point_keys(setup.fixed[t, _NEXT[k]]), _point_keys(setup.fixed[t, _PREV[k]])
    label = setup.islands[t].astype(np.int64)
    order, start = _runs(np.maximum(pa, pb), np.minimum(pa, pb), label)
    size = np.diff(np.append(np.flatnonzero(start), order.size))
    border = np.zeros(t.size, dtype=bool)
    border[order[start][size == 1]] = True  # a UV edge of one face: the island ends there
    t, k, pa, pb, label = t[border], k[border], pa[border], pb[border], label[border]
    n = t.size
    point = np.concatenate([pa, pb])
    order, start = _runs(point, np.concatenate([label, label]))
    group = np.cumsum(start) - 1
    first = np.flatnonzero(start)[group]
    last = np.append(np.flatnonzero(start)[1:], order.size)[group] - 1
    partner = np.where(np.arange(order.size) < last, np.arange(order.size) + 1, first)  # cyclic in the run
    other = np.full(2 * n, -1)
    other[order] = np.where(partner != np.arange(order.size), order[partner], -1)
    return _border_ends(uvs, t, k, other, setup.area2.size, tri, edge)


def _border_ends(uvs, t, k, other, faces, tri, edge):
    """The end of :func:`_border_neighbours`: from the n border edges (t, k) and the (2n,)
    partner of each of their ends (-1: none), the far ends at the edges (tri, edge)."""
    n = t.size
    far = np.concatenate([uvs[t, _PREV[k]], uvs[t, _NEXT[k]]])
    index = np.full(3 * faces, -1)
    index[t * 3 + k] = np.arange(n)
    ids = index[tri * 3 + edge]
    out = []
    for end in (ids, ids + n):
        mate = other[end]
        out.append(np.where((mate >= 0)[:, None], far[np.maximum(mate, 0)], np.nan))
    return out[0], out[1]


def _strip(points, root, before, after, scale):
    """Whether (g, m, 2) points (texels) of ghosts lie in the strip of the map nearest to the
    ghost's border edge AB: the edge's parameter in [0, 1], or beyond B where the next border
    edge BC's parameter (from B) is below 0 (the wedge at a corner), and the same at A.
    Returns the (g,) booleans for any point of each ghost, conservatively (per-ghost intervals
    of the parameters: exact for one point, and for a triangle's corners since the parameters
    are linear). ``root``, ``before``, ``after``: as :class:`Ghosts`' fields of those ghosts."""
    a, b = root[:, 0] * scale, root[:, 1] * scale

    def param(origin, towards):
        d = towards - origin
        t = np.einsum("gkc,gc->gk", points - origin[:, None], d) / np.maximum(np.einsum("gc,gc->g", d, d),
                                                                             1e-300)[:, None]
        return t.min(axis=1), t.max(axis=1)
    lo, hi = param(a, b)
    out = (hi >= 0) & (lo <= 1)
    for beyond_end, end, far in ((hi > 1, b, after), (lo < 0, a, before)):
        missing = np.isnan(far[:, 0])
        past = param(end, np.where(missing[:, None], end + 1, far * scale))[0] < 0
        out |= beyond_end & (missing | past)
    return out


def _in_strip(ghosts, scale):
    """(g,) bool: ghosts that overlap the strip of the map nearest to their border edge."""
    return _strip(ghosts.chart * scale, ghosts.root, ghosts.before, ghosts.after, scale)


def half_seams(adjacency, fixed):
    """(t, 3) bool: edges whose two faces have the same UV at one end and not at the other, as
    every edge at the pole of a UV sphere has (its pole vertex has a UV per face): across them a
    face is a rotation of its neighbour about the shared end, which fills the gap between their
    UVs, but unfolding on across them only circles the vertex."""
    if _compiled.setup_kernels() is not None:
        # area and islands only decide the seams, not returned here
        zero = np.zeros(adjacency.neighbour.shape[0], dtype=np.int64)
        return _edge_flags(adjacency, fixed, zero, zero.astype(np.int32))[1]
    tri, edge = np.nonzero(adjacency.neighbour >= 0)
    other = adjacency.neighbour[tri, edge]
    a, b = _matched_corners(adjacency, tri, edge)
    same_a = (fixed[tri, _NEXT[edge]] == fixed[other, a]).all(axis=1)
    same_b = (fixed[tri, _PREV[edge]] == fixed[other, b]).all(axis=1)
    out = np.zeros(adjacency.neighbour.shape, dtype=bool)
    out[tri, edge] = same_a != same_b
    return out


def _next_level(ghosts, adjacency, uvs, area2, half):
    """The faces across the two edges of every ghost other than the one it was entered by, but
    not across half seams (:func:`half_seams`)."""
    parents = np.repeat(np.arange(len(ghosts)), 2)
    edge = np.stack([_NEXT[ghosts.entry], _PREV[ghosts.entry]], axis=1).ravel()
    open_ = ~half[ghosts.source[parents], edge]
    parents, edge = parents[open_], edge[open_]
    keep, source, chart, entry = unfold(adjacency, uvs, area2, ghosts.chart[parents], ghosts.source[parents], edge)
    inherit = ghosts.take(parents[keep])
    return Ghosts(source, chart, inherit.label, inherit.depth + 1, inherit.root, inherit.sign, entry,
                  inherit.origin, inherit.border, inherit.density, inherit.edge3, inherit.before, inherit.after)


def surface_areas(positions):
    """(t,) float64 areas of the triangles on the surface."""
    fast = _compiled.setup_kernels()
    if fast is not None:
        return fast.surface_areas(np.ascontiguousarray(positions, dtype=np.float64))
    return 0.5 * np.linalg.norm(np.cross(positions[:, 1] - positions[:, 0], positions[:, 2] - positions[:, 0]), axis=1)


def _uv_area(corners):
    """(k,) float64 unsigned areas of (k, 3, 2) triangles."""
    d1, d2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    return 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def _near_on_the_surface(ghosts, positions, scale, reach):
    """(g,) bool: ghosts whose face comes within SURFACE_REACH x ``reach`` texels (at their border
    triangle's texel density) of their border edge in object space."""
    corners = positions[ghosts.source]  # (g, 3, 3)
    a, b = ghosts.edge3[:, 0], ghosts.edge3[:, 1]
    d = b - a
    t = np.clip(np.einsum("gkc,gc->gk", corners - a[:, None], d) / np.maximum(np.einsum("gc,gc->g", d, d),
                                                                            1e-300)[:, None], 0, 1)
    gap = np.linalg.norm(corners - a[:, None] - t[..., None] * d[:, None], axis=-1).min(axis=1)
    texels = np.sqrt(ghosts.density * scale[0] * scale[1])  # texels per unit of length on the surface
    return gap * texels <= SURFACE_REACH * reach


def _dense_alike(ghosts, area):
    """(g,) bool: ghosts whose texel density is within DENSITY_RANGE of their border triangle's."""
    ratio = _uv_area(ghosts.chart) / np.maximum(area[ghosts.source], np.finfo(np.float64).tiny) / ghosts.density
    return (ratio <= DENSITY_RANGE) & (ratio >= 1 / DENSITY_RANGE)


def segment_distance(px, py, ax, ay, bx, by):
    """Distance from points (px, py) to segments (a, b); all arrays of one shape (k,)."""
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / np.where(length2 > 0, length2, 1), 0, 1)
    return np.hypot(px - ax - t * dx, py - ay - t * dy)


def _within_reach(ghosts, scale, reach, beyond):
    """(g,) bool: ghosts whose bounding box comes within ``reach`` texels of their border edge's
    and within ``beyond`` texels of the map (lower bounds of the true distances, so no ghost
    within reach is dropped)."""
    lo, hi = (ghosts.chart * scale).min(axis=1), (ghosts.chart * scale).max(axis=1)
    edge = ghosts.root * scale
    gap = np.maximum(np.maximum(lo - edge.max(axis=1), edge.min(axis=1) - hi), 0)
    out = np.maximum(np.maximum(-hi, lo - scale), 0)
    return (np.hypot(gap[:, 0], gap[:, 1]) <= reach) & (np.hypot(out[:, 0], out[:, 1]) <= beyond)


class _Seen:
    """The keys of the ghosts met so far: (border edge, face) visits as one int64, and (island,
    face, texel of the centroid) cells for depths beyond 2 as two int64 columns. Each set is kept
    sorted (cells by a hash of their two columns, compared in full on lookup: a collision can
    only keep a duplicate, never drop a ghost), so a level costs a merge, not a sort of all."""

    def __init__(self, faces):
        self.faces = faces
        self.visits = np.zeros(0, dtype=np.int64)
        self.hashes = np.zeros(0, dtype=np.int64)
        self.cells = np.zeros((0, 2), dtype=np.int64)

    def first_visits(self, key):
        """(k,) bool: the first occurrence of each (k,) int64 visit key not visited before; adds
        them."""
        _, first = np.unique(key, return_index=True)
        out = np.zeros(key.size, dtype=bool)
        out[first] = True
        if self.visits.size:
            at = np.minimum(np.searchsorted(self.visits, key), self.visits.size - 1)
            out &= self.visits[at] != key
        self.visits = np.sort(np.concatenate([self.visits, key[out]]), kind="stable")
        return out

    def first_cells(self, key, wanted):
        """(k,) bool: the wanted (k, 2) int64 cell keys not seen before, first occurrences only;
        adds them."""
        cand = np.flatnonzero(wanted)
        order = cand[np.lexsort((key[cand, 1], key[cand, 0]))]
        first = np.ones(order.size, dtype=bool)
        first[1:] = (key[order[1:]] != key[order[:-1]]).any(axis=1)
        out = np.zeros(key.shape[0], dtype=bool)
        out[order[first]] = True
        digest = key[:, 0] * np.int64(-7046029254386353131) ^ key[:, 1] * np.int64(-4417276706812531889)
        if self.hashes.size:
            at = np.minimum(np.searchsorted(self.hashes, digest), self.hashes.size - 1)
            out &= ~((self.hashes[at] == digest) & (self.cells[at] == key).all(axis=1))
        merged = np.argsort(np.concatenate([self.hashes, digest[out]]), kind="stable")
        self.hashes = np.concatenate([self.hashes, digest[out]])[merged]
        self.cells = np.concatenate([self.cells, key[out]])[merged]
        return out

    def fresh(self, ghosts, setup, scale):
        """The ghosts not met before, nearest to their border edge first; remembers them."""
        centre = ghosts.chart.mean(axis=1) * scale
        a, b = ghosts.root[:, 0] * scale, ghosts.root[:, 1] * scale
        ghosts = ghosts.take(np.argsort(segment_distance(centre[:, 0], centre[:, 1], a[:, 0], a[:, 1], b[:, 0],
                                                         b[:, 1]), kind="stable"))
        centre = np.floor(ghosts.chart.mean(axis=1) * scale).astype(np.int64)
        visit = ghosts.origin * self.faces + ghosts.source
        cell = np.stack([ghosts.label * self.faces + ghosts.source,
                         (centre[:, 0] + (1 << 30)) * (1 << 31) + centre[:, 1] + (1 << 30)], axis=1)
        fixed = np.rint(ghosts.chart * scale * ONE).astype(np.int64)
        on_itself = ((setup.islands[ghosts.source] == ghosts.label)
                     & (fixed == setup.fixed[ghosts.source]).all(axis=(1, 2)))
        # every visit counts, kept or not: a face is unfolded once per border edge
        keep = self.first_visits(visit) & ~on_itself
        deep = ghosts.depth > 2
        keep &= ~deep | self.first_cells(cell, keep & deep)
        return ghosts.take(keep)


def _hidden(ghosts, covered, scale):
    """(g,) bool: ghosts whose centroid and the three points halfway from it to the corners all
    fall on texels that real triangles of the ghost's own island cover."""
    centre = ghosts.chart.mean(axis=1, keepdims=True)
    points = (np.concatenate([centre, (ghosts.chart + centre) / 2], axis=1) * scale).reshape(-1, 2)  # (4g, 2)
    return covered.covers(points, np.repeat(ghosts.label, 4)).reshape(-1, 4).all(axis=1)


class CoverageLocator:
    """Which real triangle covers a texel, for scattered texels: the real triangles binned by the
    cells of a grid their texel boxes overlap, then the rasterizer's exact edge tests.

    Parameters
    ----------
    setup : RasterSetup
    """

    def __init__(self, setup):
        self.setup = setup
        ids = setup.active
        fast = _compiled.setup_kernels()
        if fast is not None and ids.size:
            box, ids = np.ascontiguousarray(setup.box, dtype=np.int64), np.ascontiguousarray(ids, dtype=np.int64)
            span, lowest = fast.box_spans(box, ids)
            if lowest >= 0:
                self.cell = int(np.clip(np.median(span), 4, 256))
                self.cells, self.triangles, self.columns = fast.cell_triangles(box, ids, self.cell)
                return
        box = setup.box[ids]
        span = np.maximum(box[:, 1] - box[:, 0], box[:, 3] - box[:, 2]) + 1
        self.cell = int(np.clip(np.median(span) if ids.size else 1, 4, 256))
        c0, c1 = box[:, 0] // self.cell, box[:, 1] // self.cell
        r0, r1 = box[:, 2] // self.cell, box[:, 3] // self.cell
        self.columns = int(c1.max()) + 1 if ids.size else 1
        w, h = c1 - c0 + 1, r1 - r0 + 1
        owner = np.repeat(np.arange(ids.size), w * h)
        index = np.arange(owner.size) - np.repeat(np.cumsum(w * h) - w * h, w * h)
        cells = (r0[owner] + index // w[owner]) * self.columns + c0[owner] + index % w[owner]
        order = np.argsort(cells, kind="stable")
        self.cells, self.triangles = cells[order], ids[owner[order]]

    def covers(self, points, labels):
        """(k,) bool: the texel of each point (texel units, (k, 2)) is covered by a real triangle
        whose island is ``labels`` (k,)."""
        setup = self.setup
        tx, ty = np.floor(points[:, 0]).astype(np.int64), np.floor(points[:, 1]).astype(np.int64)
        inside_map = (tx >= 0) & (ty >= 0) & (tx < setup.width) & (ty < setup.height)
        cell = np.where(inside_map, (ty // self.cell) * self.columns + tx // self.cell, -1)
        lo = np.searchsorted(self.cells, cell, side="left")
        hi = np.where(inside_map, np.searchsorted(self.cells, cell, side="right"), lo)
        count = hi - lo
        point = np.repeat(np.arange(points.shape[0]), count)
        tri = self.triangles[np.repeat(lo, count) + np.arange(point.size) - np.repeat(np.cumsum(count) - count, count)]
        fx, fy = tx[point] * ONE + HALF, ty[point] * ONE + HALF
        hit = setup.islands[tri] == labels[point]
        for i in range(3):
            c = setup.coef[i]
            hit &= c[tri, 0] * fx + c[tri, 1] * fy + c[tri, 2] >= 0
        out = np.zeros(points.shape[0], dtype=bool)
        out[point[hit]] = True
        return out


def border_frames(ghosts, soup, bitangents=False):
    """Corner frames of the ghosts: the corner normals, tangents (and per-vertex bitangents) of
    the island's border triangle each was unfolded from, extrapolated barycentrically to the
    ghost's corners in the chart; interpolated over the ghost, that is the border triangle's
    frame extrapolated at every point. A lookup by the border decodes with that triangle's
    interpolated frame, so the margin is encoded in the frame the lookups that read it use.

    Parameters
    ----------
    ghosts : Ghosts
    soup : TriangleSoup with tangents
    bitangents : bool, also the corner bitangents sign * cross(N, T), extrapolated

    Returns
    -------
    normals : (g, 3, 3), tangents : (g, 3, 4) (the island's sign in w), bitangents : (g, 3, 3) or
    None, float64
    """
    border = ghosts.border
    c = soup.uvs[border]
    d1, d2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    q = ghosts.chart - c[:, None, 0]
    w1 = (q[..., 0] * d2[:, None, 1] - q[..., 1] * d2[:, None, 0]) / det[:, None]
    w2 = (d1[:, None, 0] * q[..., 1] - d1[:, None, 1] * q[..., 0]) / det[:, None]
    weights = np.stack([1 - w1 - w2, w1, w2], axis=-1)  # (g, ghost corner, border corner)
    normals = np.einsum("gkr,grd->gkd", weights, soup.normals[border])
    tangents = np.einsum("gkr,grd->gkd", weights, soup.tangents[border])
    tangents[..., 3] = ghosts.sign[:, None]
    out = None
    if bitangents:
        t = soup.tangents[border]
        corner = np.where(t[..., 3:] < 0, -1.0, 1.0) * np.cross(soup.normals[border], t[..., :3])
        out = np.einsum("gkr,grd->gkd", weights, corner)
    return normals, tangents, out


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
    """The ghost samples of one tile's region (see ``pipeline._Tile``): at most one per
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
        self.adjacency = mesh_adjacency(soup.positions, soup.vertex_index) if adjacency is None else adjacency
        g = self.ghosts = build_ghosts(soup, setup, self.adjacency, reach, beyond, budget)
        self.scale = np.array([setup.width, setup.height], dtype=np.float64)
        self.faces = len(soup)
        self.setup = RasterSetup(g.chart, setup.width, setup.height, clip=False)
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

    def layer(self, region, real_label, halo, margins):
        """The :class:`GhostLayer` of a tile's region, or None when no ghost sample is needed.

        Parameters
        ----------
        region : (x0, y0, x1, y1) int, raster texels, the tile and its halo (may pass the map's
            border)
        real_label : (H, W) int64, the island of the real triangle covering each texel (-1: none)
        halo : int, texels, the tile's halo (the reach of fans and blur)
        margins : bool, whether uncovered texels of the tile get their own sample (baked margins)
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
            primary = _primary(index, distance, tie, uncovered) & inner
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
    tile : pipeline._Tile (covered, triangle, position, normal, offset)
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
    ``fast``); returns base, displaced, geometric and geometric displaced channels."""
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
