"""Displaced Normal Baker core: numpy only, no bpy.

Array convention: a mesh is a triangle soup, every array indexed ``[triangle, corner, ...]``
in ``(t, 3, k)`` float form. Texel maps are ``(h, w, k)`` with row 0 at v = 0 (the bottom
of the image, as Blender stores pixels) and texel ``(x, y)`` centred at
``((x + 0.5) / w, (y + 0.5) / h)`` in UV space.
"""
