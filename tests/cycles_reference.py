"""A Cycles reference for the displaced normal map: Blender's own "Selected to Active" bake of
a finely tessellated, displaced high-poly copy of the low-poly mesh.

The high-poly is built in numpy from the low-poly's own triangle soup (as the baker reads it),
so its surface is the displaced surface the baker models, point for point:

- every loop triangle is cut barycentrically into ``level**2`` sub-triangles; grid points on a
  low-poly edge or corner are keyed by the low-poly vertices and integer weights, so they are
  shared by the triangles on both sides (the high-poly is welded, with no cracks);
- at each grid point the undisplaced position ``P``, the normalized interpolated corner normal
  ``N`` and the UV are interpolated, the height ``h(P, N, u, v)`` is evaluated exactly as the
  baker evaluates it, and the point is moved to ``S + h N``.

``S`` is the undisplaced *base* surface. ``base='FLAT'`` uses the low-poly's flat triangles
(``S = P``). That surface is faceted, while the paper's step 4 deliberately removes faceting
(displaced normal = shading normal + geometric displaced - geometric), so a flat base differs
from our map by the angle between the shading normal and the face normal, several degrees on
a coarse sphere, even with no displacement at all. ``base='SPHERE'`` uses the smooth surface
whose normal *is* the shading normal: for a unit sphere whose corner normals are radial
(:func:`build_low_poly` sets them so), ``S = N``. That is the surface the method assumes, and
the one the comparison is made against.

Array conventions: images are (h, w, 3) float, row 0 at the bottom (v = 0), colours n*0.5+0.5.
Everything here is test support: it needs bpy and the Cycles add-on (bundled with the bpy module).
"""

import time

import numpy as np

from helpers import bake_target, colour_angle_deg, enable_cycles

HIGH_POLY_NAME = "ReferenceHighPoly"
LOW_POLY_NAME = "ReferenceLowPoly"
BAKE_IMAGE_NAME = "cycles_reference_bake"


def build_low_poly(bpy, segments=32, rings=16, radial_normals=True, name=LOW_POLY_NAME, mirror_u=False):
    """Add a smooth unit UV sphere; with ``radial_normals`` its corner normals are set to the
    exact radial directions (custom normals), so the smooth surface they describe is the sphere.
    ``mirror_u`` flips its UVs to 1 - u: every triangle then winds clockwise in UV space, as on
    a mirrored island, and MikkTSpace's bitangent sign turns negative."""
    bpy.ops.mesh.primitive_uv_sphere_add(segments=segments, ring_count=rings, radius=1.0,
                                         calc_uvs=True, location=(0.0, 0.0, 0.0))
    obj = bpy.context.active_object
    obj.name = name
    obj.data.name = name
    obj.data.shade_smooth()
    if radial_normals:
        mesh = obj.data
        co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", co)
        co = co.reshape(-1, 3).astype(np.float64)
        radial = co / np.linalg.norm(co, axis=1, keepdims=True)
        mesh.normals_split_custom_set_from_vertices(radial.astype(np.float32))
    if mirror_u:
        uv = obj.data.uv_layers.active.uv
        values = np.empty(len(uv) * 2, dtype=np.float32)
        uv.foreach_get("vector", values)
        values[0::2] = 1.0 - values[0::2]
        uv.foreach_set("vector", values)
    return obj


def _grid(level):
    """Integer barycentric grid of one triangle cut ``level`` times.

    Returns
    -------
    counts : (p, 3) int64, weights times ``level`` of the three corners at each grid point
    faces : (level**2, 3) int64, counter-clockwise (same as the parent) sub-triangles
    """
    index = {}
    counts = []
    for i in range(level + 1):
        for j in range(level + 1 - i):
            index[i, j] = len(counts)
            counts.append((level - i - j, i, j))
    faces = []
    for i in range(level):
        for j in range(level - i):
            # corner 0 at (0, 0), corner 1 along i, corner 2 along j
            faces.append((index[i, j], index[i + 1, j], index[i, j + 1]))
            if i + j + 1 < level:
                faces.append((index[i + 1, j], index[i + 1, j + 1], index[i, j + 1]))
    return np.array(counts, dtype=np.int64), np.array(faces, dtype=np.int64)


def subdivide_soup(soup, level):
    """Barycentric subdivision of a triangle soup, welded along the low-poly's edges.

    Parameters
    ----------
    soup : TriangleSoup (positions, normals, uvs (t, 3, d) float64)
    level : int, cuts per edge

    Returns
    -------
    P : (n, 3) float64, undisplaced positions on the flat triangles
    N : (n, 3) float64, unit interpolated shading normals
    uv : (n, 2) float64
    faces : (t * level**2, 3) int64, indices into the arrays above
    """
    t = len(soup)
    counts, sub_faces = _grid(level)
    p = counts.shape[0]
    # low-poly vertex ids from exact corner positions (corners are copies of vertex coordinates)
    corners = soup.positions.reshape(-1, 3)
    _, vid = np.unique(corners, axis=0, return_inverse=True)
    vid = vid.reshape(t, 3)
    # key of a grid point: (vertex id, count) pairs of its nonzero weights, sorted by id
    ids = np.broadcast_to(vid[:, None, :], (t, p, 3))
    cnt = np.broadcast_to(counts[None], (t, p, 3))
    ids = np.where(cnt > 0, ids, -1)
    order = np.argsort(ids, axis=2, kind="stable")
    key = np.concatenate([np.take_along_axis(ids, order, 2), np.take_along_axis(cnt, order, 2)], axis=2)
    key = key.reshape(t * p, 6)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    w = counts.astype(np.float64) / level
    P = np.einsum("pc,tcd->tpd", w, soup.positions).reshape(-1, 3)[first]
    Nraw = np.einsum("pc,tcd->tpd", w, soup.normals).reshape(-1, 3)[first]
    N = Nraw / np.linalg.norm(Nraw, axis=1, keepdims=True)
    uv = np.einsum("pc,tcd->tpd", w, soup.uvs).reshape(-1, 2)[first]
    faces = (sub_faces[None] + (np.arange(t) * p)[:, None, None]).reshape(-1, 3)
    faces = inverse.reshape(-1)[faces]
    return P, N, uv, faces


def displaced_vertices(P, N, uv, height, base="SPHERE"):
    """Vertex positions of the displaced high-poly: ``S + h(P, N, u, v) N``.

    ``height`` is a compiled expression (its ``evaluate(P, N, u, v)``: one value per point, or a constant).
    ``base`` 'SPHERE' takes ``S = N`` (the unit sphere; needs radial shading normals),
    'FLAT' takes ``S = P`` (the low-poly's flat triangles).
    """
    if base not in ("SPHERE", "FLAT"):
        raise ValueError(f"base must be 'SPHERE' or 'FLAT', got {base!r}")
    h = np.broadcast_to(np.asarray(height.evaluate(P, N, uv[:, 0], uv[:, 1]), dtype=np.float64), (P.shape[0],))
    S = N if base == "SPHERE" else P
    return S + h[:, None] * N


def add_mesh_object(bpy, name, vertices, faces, smooth=True):
    """A new mesh object from (n, 3) vertices and (f, 3) triangles, linked to the scene."""
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(vertices.shape[0])
    mesh.vertices.foreach_set("co", vertices.astype(np.float32).ravel())
    f = faces.shape[0]
    mesh.loops.add(3 * f)
    mesh.loops.foreach_set("vertex_index", faces.astype(np.int32).ravel())
    mesh.polygons.add(f)
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * f, 3, dtype=np.int32))
    mesh.update(calc_edges=True)
    mesh.validate()
    if smooth:
        mesh.shade_smooth()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def barycentric_high_poly(bpy, low, height, level, base="SPHERE", name=HIGH_POLY_NAME):
    """The displaced high-poly copy of ``low``: its loop triangles cut barycentrically ``level``
    times per edge, welded, displaced to ``S + h N`` (see the module docstring). Returns the object."""
    from displaced_normals.operators.bridge.mesh_data import extract_soup
    soup, _ = extract_soup(low, bpy.context.evaluated_depsgraph_get(), need_tangents=False)
    P, N, uv, faces = subdivide_soup(soup, level)
    verts = displaced_vertices(P, N, uv, height, base)
    high = add_mesh_object(bpy, name, verts, faces)
    high.matrix_world = low.matrix_world.copy()
    return high


def cycles_bake(bpy, low, high, size, extrusion, max_distance, samples=1):
    """Cycles CPU "Selected to Active" tangent-space normal bake of ``high`` onto ``low``.

    Returns
    -------
    colours : (size, size, 3) float32, row 0 at the bottom
    seconds : float, time of the bake operator alone
    """
    enable_cycles(bpy)
    scene = bpy.context.scene
    scene.render.engine = 'CYCLES'
    scene.cycles.device = 'CPU'
    scene.cycles.samples = samples
    scene.render.bake.use_selected_to_active = True
    scene.render.bake.use_cage = False
    scene.render.bake.cage_extrusion = extrusion
    scene.render.bake.max_ray_distance = max_distance
    scene.render.bake.margin = 0
    scene.render.bake.normal_space = 'TANGENT'
    scene.render.bake.normal_r, scene.render.bake.normal_g, scene.render.bake.normal_b = 'POS_X', 'POS_Y', 'POS_Z'
    scene.render.bake.target = 'IMAGE_TEXTURES'
    image = bake_target(bpy, low, size, BAKE_IMAGE_NAME)
    for obj in bpy.context.view_layer.objects:
        obj.select_set(False)
    high.select_set(True)
    low.select_set(True)
    bpy.context.view_layer.objects.active = low
    t0 = time.perf_counter()
    bpy.ops.object.bake(type='NORMAL', normal_space='TANGENT', use_selected_to_active=True,
                        cage_extrusion=extrusion, max_ray_distance=max_distance, margin=0,
                        target='IMAGE_TEXTURES', use_clear=True)
    seconds = time.perf_counter() - t0
    pixels = np.empty(size * size * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    return pixels.reshape(size, size, 4)[..., :3].copy(), seconds


def erode(mask, steps):
    """Binary erosion of an (h, w) bool mask with the 3x3 square, ``steps`` times (outside = False)."""
    m = np.asarray(mask, dtype=bool)
    for _ in range(steps):
        p = np.pad(m, 1, constant_values=False)
        out = np.ones_like(m)
        h, w = m.shape
        for dy in (0, 1, 2):
            for dx in (0, 1, 2):
                out &= p[dy:dy + h, dx:dx + w]
        m = out
    return m


def comparison_mask(coverage, erode_by=2, v_margin=0.0, u_margin=0.0):
    """Texels to compare: covered, eroded by ``erode_by`` texels (island borders, where the
    two bakers' rasterizations and Cycles' rays may disagree), and at least ``v_margin`` (in v)
    from the poles and ``u_margin`` (in u) from the u = 0/1 seam."""
    h, w = coverage.shape
    mask = erode(coverage, erode_by)
    v = (np.arange(h) + 0.5) / h
    u = (np.arange(w) + 0.5) / w
    mask &= ((v >= v_margin) & (v <= 1.0 - v_margin))[:, None]
    mask &= ((u >= u_margin) & (u <= 1.0 - u_margin))[None, :]
    return mask


def affine_interior(positions, coverage, tolerance=1e-5):
    """Texels whose whole 3x3 neighbourhood lies where the UV-to-surface map is affine, i.e.
    inside one low-poly triangle: every second difference of the undisplaced position map
    through the texel vanishes.

    A height written in (u, v) is smooth in UV but creased on the surface along every low-poly
    edge whose two triangles map UV differently (on a UV sphere also the quad diagonals, since
    a trapezoid is no affine image of a rectangle). Both bakers see that crease; they differ
    only in how they filter it (our 3x3 fan straddles it, Cycles point-samples a high-poly
    normal interpolated across it), so such comparisons leave those texels out.

    positions : (h, w, 3) float, the 'position' map; coverage : (h, w) bool.
    Returns (h, w) bool.
    """
    P = np.asarray(positions, dtype=np.float64)
    h, w = coverage.shape
    ok = erode(coverage, 1)
    pad = np.pad(P, ((1, 1), (1, 1), (0, 0)))
    centre = pad[1:h + 1, 1:w + 1]
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        fwd = pad[1 + dy:h + 1 + dy, 1 + dx:w + 1 + dx]
        back = pad[1 - dy:h + 1 - dy, 1 - dx:w + 1 - dx]
        ok &= np.linalg.norm(fwd + back - 2.0 * centre, axis=2) < tolerance
    # a straight crease through the 3x3 block puts one of the eight neighbours on its far
    # side, and so breaks the stencil through that neighbour: the four stencils suffice
    return ok


def stats(errors):
    """max, mean and 99th percentile of an error array (degrees), and its size."""
    return {"max": float(errors.max()), "mean": float(errors.mean()),
            "p99": float(np.percentile(errors, 99)), "count": int(errors.size)}


def format_stats(label, s):
    return (f"{label}: max {s['max']:.3f} deg, mean {s['mean']:.3f} deg, "
            f"99th pct {s['p99']:.3f} deg over {s['count']} texels")


def compare(bpy, expression, size=256, segments=32, rings=16, level=16, base="SPHERE",
            extrusion=0.1, max_distance=0.3, erode_by=2, v_margin=0.0, u_margin=0.0, mirror_u=False,
            method=None):
    """Bake the height ``expression`` on a low-poly sphere both ways.

    Ours is baked as the operator bakes (tangent space, displaced map only, margin 0), by
    ``method`` (None: the default one); a second bake with every map by the paper's method
    supplies the flat triangles' undisplaced position map (for :func:`affine_interior`) and
    their face normals (its geometric normal map).

    Returns
    -------
    dict with ``ours``, ``cycles`` (size, size, 3) colours; ``maps`` our every map (tangent
    space); ``coverage`` and ``mask`` (size, size) bool (see :func:`comparison_mask`);
    ``errors`` (size, size) float64 angles in degrees (0 outside ``mask``); ``stats`` of the
    errors inside ``mask``; ``seconds`` of each step.
    """
    from displaced_normals.core.expression import compile_expression
    from displaced_normals.operators.bridge.job import Job, bake_object
    height = compile_expression(expression)
    if height.components != 1:
        raise ValueError("the reference displaces along the normal: give a height expression")
    t0 = time.perf_counter()
    low = build_low_poly(bpy, segments, rings, radial_normals=True, mirror_u=mirror_u)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    job = Job(expression=expression, width=size, height=size, space='TANGENT', maps='DISPLACED', margin=0)
    if method is not None:
        job.method = method
    out = bake_object(low, depsgraph, job)
    t1 = time.perf_counter()
    job.maps, job.method = 'ALL', 'PAPER'
    job.image_name = "cycles_reference_all"
    everything = bake_object(low, depsgraph, job).result.maps
    t2 = time.perf_counter()
    high = barycentric_high_poly(bpy, low, height, level, base)
    t3 = time.perf_counter()
    ref, bake_seconds = cycles_bake(bpy, low, high, size, extrusion, max_distance)
    ours = out.result.maps["displaced_normal"]
    coverage = out.result.coverage
    mask = comparison_mask(coverage, erode_by, v_margin, u_margin)
    errors = np.zeros(coverage.shape)
    errors[mask] = colour_angle_deg(ours[mask], ref[mask])
    return {"ours": ours, "cycles": ref, "maps": everything, "coverage": coverage, "mask": mask,
            "errors": errors, "stats": stats(errors[mask]),
            "seconds": {"ours": t1 - t0, "ours_all_maps": t2 - t1, "high_poly": t3 - t2,
                        "cycles_bake": bake_seconds}}
