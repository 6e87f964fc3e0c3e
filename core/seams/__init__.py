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

from .ghosts import (
    DENSITY_RANGE,
    GHOST_BYTES,
    MAX_GHOST_DEPTH,
    MAX_GHOSTS,
    MIN_GHOSTS,
    CoverageLocator,
    Ghosts,
    border_frames,
    build_ghosts,
    ghost_budget,
    unfold,
)
from .sampling import Continuation, GhostLayer, TexelValues, best_of_groups, continued_kernels
from .topology import Adjacency, half_seams, mesh_adjacency, seam_edges, surface_areas, vertex_ids

__all__ = [
    "DENSITY_RANGE", "GHOST_BYTES", "MAX_GHOST_DEPTH", "MAX_GHOSTS", "MIN_GHOSTS", "Adjacency", "Continuation",
    "CoverageLocator", "GhostLayer", "Ghosts", "TexelValues", "best_of_groups", "border_frames", "build_ghosts",
    "continued_kernels", "ghost_budget", "half_seams", "mesh_adjacency", "seam_edges", "surface_areas", "unfold",
    "vertex_ids",
]
