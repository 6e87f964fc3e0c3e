"""The fixed-point grid of UV space, shared by the rasterizer, the seams' ghost faces, the
smooth method and the compiled kernels (a leaf module: it imports nothing of the package).

UVs are snapped to ``ONE = 2**SUBPIXEL_BITS`` steps per texel, so that every edge function is
evaluated exactly in int64 (core.raster); ``HALF`` is a texel centre's offset on that grid.
"""

SUBPIXEL_BITS = 8
ONE = 1 << SUBPIXEL_BITS
HALF = ONE >> 1
# UVs beyond this many texels from the origin are treated as broken and skipped: it keeps
# every edge-function product well inside int64.
MAX_TEXEL_COORD = 1 << 20
