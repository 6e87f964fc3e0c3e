"""The named tolerances: how far apart two values from float rounding may be and still be one.

A leaf module (it imports nothing), so that every part of the core that matches values reads
the same numbers. Each is relative to the scale named beside it.
"""

# Positions whose every coordinate differs by at most this fraction of the mesh's bounding-box
# diagonal are one point (core.weld): the seam matching (core.seams.vertex_ids, numpy and
# compiled alike) and the smooth method's vertex welding (core.curvature.weld). Split vertices
# of a UV seam written by two formulas, or stored in float32 (6e-8 of a coordinate's size), are
# one; no sane mesh has distinct vertices this close (a million of its size apart).
POSITION = 1e-6

# Unit normals whose every component differs by at most this (an absolute difference, about
# 0.02 degree) are one normal in the smooth method's vertex welding (core.curvature.weld):
# Blender stores custom normals as 16-bit angles in each corner's fan, up to 5e-5 off, so that
# the two copies of a split vertex differ by up to about 1e-4; a sharp edge turns by far more
# (one degree is 0.017).
NORMAL = 3e-4

# UV coordinates within this (in UV units: a tile's side is 1) of a UDIM tile's border, or of
# the 0..1 square's, count as inside it (core.uv_tiles): float32 UVs round by up to 1e-6 at the
# tiles' far end (u near 10), and Smart UV Project leaves islands 1e-7 outside the square. A
# triangle reaching no farther into a tile covers none of its texels, whose centres lie half a
# texel in: 1e-5 is a third of a texel of the largest map (core.settings.MAX_SIZE, 32768), so the
# rasterizer, which covers a texel only when its centre lies inside, agrees with the tile checks.
UV = 1e-5
