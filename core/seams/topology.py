"""The mesh's topology as the seams need it: vertex ids matched by position within a tolerance,
the triangles across each edge, the seam edges and half seams, the faces' surface areas. Each
function takes ``fast``, the compiled set-up (core.compiled.setup, its compiled twins) or None.
"""

from dataclasses import dataclass

import numpy as np

from .. import weld as _weld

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


def vertex_ids(positions, vertex_index=None, fast=None):
    """(t, 3) int64 ids of the corners' positions: positions within ``tolerances.POSITION`` of
    the mesh's bounding-box diagonal share one (:func:`core.weld.vertex_ids`, the same ids on
    the numpy and the compiled path)."""
    return _weld.vertex_ids(positions, vertex_index, fast)


def mesh_adjacency(positions, vertex_index=None, fast=None):
    """Triangles sharing an edge, matched by the positions of the edge's two corners (equal
    within ``tolerances.POSITION`` of the mesh's size: :func:`vertex_ids`).

    Parameters
    ----------
    positions : (t, 3, 3) float64
    vertex_index : (t, 3) ints or None, the corners' mesh vertices (:func:`vertex_ids`)
    fast : the compiled set-up (core.compiled.setup: ``edge_pairs``, the compiled twin), or None

    Returns
    -------
    Adjacency; edges with one face or with more than two are boundaries, and so are the edges
    of triangles with two equal corners
    """
    t = positions.shape[0]
    vertex = vertex_ids(positions, vertex_index, fast)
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


def seam_edges(adjacency, fixed, area2, islands, fast=None):
    """The UV-border edges that continue into another face.

    Parameters
    ----------
    adjacency : Adjacency
    fixed : (t, 3, 2) int64, snapped UVs (``RasterSetup.fixed``)
    area2 : (t,) int64, twice the UV area (0: the triangle is not rasterized)
    islands : (t,) int, UV island labels
    fast : the compiled set-up (core.compiled.setup: ``edge_flags``, the compiled twin), or None

    Returns
    -------
    tri, edge : (s,) int64, each seam edge as (triangle, edge index); the face across it has
        UV area and lies in another island or has other UVs on that edge
    """
    if fast is not None:
        return np.nonzero(_edge_flags(adjacency, fixed, area2, islands, fast)[0])
    tri, edge = np.nonzero(adjacency.neighbour >= 0)
    other = adjacency.neighbour[tri, edge]
    ok = (area2[tri] != 0) & (area2[other] != 0)
    a, b = _matched_corners(adjacency, tri, edge)
    same_uv = ((fixed[tri, _NEXT[edge]] == fixed[other, a]).all(axis=1)
               & (fixed[tri, _PREV[edge]] == fixed[other, b]).all(axis=1))
    seam = ok & ((islands[tri] != islands[other]) | ~same_uv)
    return tri[seam], edge[seam]


def _edge_flags(adjacency, fixed, area2, islands, fast):
    """(seam, half): the (t, 3) bool edges of :func:`seam_edges` and :func:`half_seams` by the
    compiled set-up ``fast``."""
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


def half_seams(adjacency, fixed, fast=None):
    """(t, 3) bool: edges whose two faces have the same UV at one end and not at the other, as
    every edge at the pole of a UV sphere has (its pole vertex has a UV per face): across them a
    face is a rotation of its neighbour about the shared end, which fills the gap between their
    UVs, but unfolding on across them only circles the vertex. ``fast``: the compiled set-up
    (its ``edge_flags``), or None."""
    if fast is not None:
        # area and islands only decide the seams, not returned here
        zero = np.zeros(adjacency.neighbour.shape[0], dtype=np.int64)
        return _edge_flags(adjacency, fixed, zero, zero.astype(np.int32), fast)[1]
    tri, edge = np.nonzero(adjacency.neighbour >= 0)
    other = adjacency.neighbour[tri, edge]
    a, b = _matched_corners(adjacency, tri, edge)
    same_a = (fixed[tri, _NEXT[edge]] == fixed[other, a]).all(axis=1)
    same_b = (fixed[tri, _PREV[edge]] == fixed[other, b]).all(axis=1)
    out = np.zeros(adjacency.neighbour.shape, dtype=bool)
    out[tri, edge] = same_a != same_b
    return out


def surface_areas(positions, fast=None):
    """(t,) float64 areas of the triangles on the surface (compiled twin: ``fast``, the compiled
    set-up's ``surface_areas``)."""
    if fast is not None:
        return fast.surface_areas(np.ascontiguousarray(positions, dtype=np.float64))
    return 0.5 * np.linalg.norm(np.cross(positions[:, 1] - positions[:, 0], positions[:, 2] - positions[:, 0]), axis=1)
