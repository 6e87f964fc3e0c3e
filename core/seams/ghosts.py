"""Ghost triangles: the faces across every island border unfolded into the island's UV chart,
level after level, until they are beyond the reach of the border (the package's docstring says
how); their tangent frames (:func:`border_frames`).
"""

from dataclasses import dataclass

import numpy as np

from ..fixed import HALF, ONE
from .topology import _NEXT, _PREV, _matched_corners, half_seams, seam_edges, surface_areas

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
    fast = setup.kernels.setup
    area = surface_areas(soup.positions, fast)
    half = half_seams(adjacency, setup.fixed, fast)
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
    tri, edge = seam_edges(adjacency, setup.fixed, setup.area2, setup.islands, setup.kernels.setup)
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
    Returns the (r, 2) float64 far ends at the edges' first (_NEXT) and second (_PREV) ends
    (compiled twin: core.compiled.setup.end_partners, where the set-up is compiled)."""
    fast = setup.kernels.setup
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
    cells of a grid their texel boxes overlap, then the rasterizer's exact edge tests (the
    binning compiled where the set-up is: core.compiled.setup.box_spans and cell_triangles).

    Parameters
    ----------
    setup : RasterSetup
    """

    def __init__(self, setup):
        self.setup = setup
        ids = setup.active
        fast = setup.kernels.setup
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
