"""The active object's evaluated mesh as a triangle soup (object space)."""

import bpy
import numpy as np

from ...core.errors import BakeError, MeshError
from ...core.soup import TriangleSoup

_NORMAL_ATTR = ".dnb_corner_normal"


def check_object(obj):
    """Raise MeshError when ``obj`` cannot be baked at all (cheap checks for poll and refusals)."""
    if obj is None:
        raise MeshError("no active object: select the mesh to bake")
    if obj.type != 'MESH':
        kind = obj.type.lower().replace('_', ' ')
        article = "an" if kind[0] in "aeiou" else "a"
        raise MeshError(f"'{obj.name}' is {article} {kind}, not a mesh")
    mesh = obj.data
    if len(mesh.polygons) == 0 and not obj.modifiers:
        raise MeshError(f"'{obj.name}' has no faces")
    if len(mesh.uv_layers) == 0 and not obj.modifiers:
        raise MeshError(f"'{obj.name}' has no UV map: unwrap it first (UV > Unwrap)")


def cannot_bake(obj):
    """Why ``obj`` cannot be baked, in a user's words, or None when it can."""
    try:
        check_object(obj)
    except BakeError as exc:
        return str(exc)
    return None


def _tangents(mesh, uv_name, n_loops, what):
    """(n_loops, 4) float32 MikkTSpace tangents of UV map ``uv_name`` and bitangent signs;
    MeshError naming ``what`` where Blender cannot compute them."""
    try:
        mesh.calc_tangents(uvmap=uv_name)
    except RuntimeError as exc:
        raise MeshError(f"cannot compute {what}: {exc}") from None
    tangents = np.empty((n_loops, 4), dtype=np.float32)
    tangents[:, :3] = _read(mesh.loops, "tangent", n_loops, 3)
    tangents[:, 3] = _read(mesh.loops, "bitangent_sign", n_loops, 1)
    return tangents


def _read(collection, attr, count, width, dtype=np.float32):
    buf = np.empty(count * width, dtype=dtype)
    collection.foreach_get(attr, buf)
    return buf.reshape(count, width) if width > 1 else buf


def _resolve_uv(mesh, name, obj_name):
    layers = mesh.uv_layers
    if len(layers) == 0:
        raise MeshError(f"'{obj_name}' has no UV map: unwrap it first (UV > Unwrap)")
    if name:
        if name not in layers:
            have = ", ".join(f"'{layer.name}'" for layer in layers)
            raise MeshError(f"'{obj_name}' has no UV map named '{name}' (it has {have})")
        return name
    for layer in layers:
        if layer.active_render:
            return layer.name
    return layers.active.name if layers.active else layers[0].name


def _triangulate_ngons(mesh, corner_normals):
    """Triangulate the n-gons (faces of more than four corners) so tangents can be computed,
    carrying the corner normals along as a temporary corner attribute."""
    import bmesh
    attr = mesh.attributes.new(_NORMAL_ATTR, 'FLOAT_VECTOR', 'CORNER')
    attr.data.foreach_set("vector", corner_normals.ravel())
    bm = bmesh.new()
    try:
        bm.from_mesh(mesh)
        ngons = [f for f in bm.faces if len(f.verts) > 4]
        bmesh.ops.triangulate(bm, faces=ngons, quad_method='BEAUTY', ngon_method='BEAUTY')
        bm.to_mesh(mesh)
    finally:
        bm.free()
    attr = mesh.attributes[_NORMAL_ATTR]
    normals = _read(attr.data, "vector", len(mesh.loops), 3)
    mesh.attributes.remove(attr)
    return normals


def _corner_values(mesh, attribute, n_loops):
    """A generic attribute of any domain but edges, as (n_loops, c) float32 per corner."""
    width = _ATTRIBUTE_WIDTHS.get(attribute.data_type)
    if width is None or attribute.domain not in ('POINT', 'CORNER', 'FACE'):
        return None
    count = len(attribute.data)
    if attribute.data_type in ('INT', 'BOOLEAN', 'INT8'):
        raw = np.empty(count, dtype=bool if attribute.data_type == 'BOOLEAN' else np.int32)
        attribute.data.foreach_get("value", raw)
        values = raw.astype(np.float32)[:, None]
    else:
        buf = np.empty(count * width, dtype=np.float32)
        attribute.data.foreach_get(_ATTRIBUTE_PROPS[attribute.data_type], buf)
        values = buf.reshape(count, width)
    if attribute.domain == 'POINT':
        return values[_read(mesh.loops, "vertex_index", n_loops, 1, np.int32)]
    if attribute.domain == 'FACE':
        return values[_loop_faces(mesh, n_loops)]
    return values


_ATTRIBUTE_WIDTHS = {'FLOAT': 1, 'INT': 1, 'BOOLEAN': 1, 'INT8': 1, 'FLOAT2': 2, 'FLOAT_VECTOR': 3,
                     'FLOAT_COLOR': 4, 'BYTE_COLOR': 4}
_ATTRIBUTE_PROPS = {'FLOAT': "value", 'INT': "value", 'BOOLEAN': "value", 'INT8': "value",
                    'FLOAT2': "vector", 'FLOAT_VECTOR': "vector", 'FLOAT_COLOR': "color",
                    'BYTE_COLOR': "color"}


def _loop_faces(mesh, n_loops):
    """(n_loops,) int, the face of each corner."""
    starts = _read(mesh.polygons, "loop_start", len(mesh.polygons), 1, np.int32)
    sizes = _read(mesh.polygons, "loop_total", len(mesh.polygons), 1, np.int32)
    return np.repeat(np.arange(len(starts), dtype=np.int32), sizes)[:n_loops]


def _read_extra(mesh, requests, n_loops, corners, uv_name, tangents):
    """The corner data a displacement source asks for (its ``corner_data``), per triangle
    corner: dict of key -> (t, 3, c) float32. Requests are (key, kind, name) with kind

    - 'UV': the UV map ``name``;
    - 'TANGENT': MikkTSpace tangent and bitangent sign of the UV map ``name``;
    - 'ATTRIBUTE': the generic attribute ``name`` (point, face or corner domain);
    - 'MATERIAL': the face's material index (``name`` unused).

    Names the mesh does not have are left out."""
    out = {}
    for key, kind, name in requests:
        values = None
        if kind == 'UV' and name in mesh.uv_layers:
            values = _read(mesh.uv_layers[name].uv, "vector", n_loops, 2)
        elif kind == 'TANGENT' and name in mesh.uv_layers:
            if name == uv_name and tangents is not None:
                values = tangents
            else:
                values = _tangents(mesh, name, n_loops, f"the tangents of UV map '{name}'")
        elif kind == 'ATTRIBUTE' and name in mesh.attributes:
            values = _corner_values(mesh, mesh.attributes[name], n_loops)
        elif kind == 'MATERIAL':
            index = np.zeros(len(mesh.polygons), dtype=np.int32)
            if len(mesh.polygons):
                mesh.polygons.foreach_get("material_index", index)
            values = index[_loop_faces(mesh, n_loops)].astype(np.float32)[:, None]
        if values is not None:
            out[key] = values[corners]
    return out


def extract_soup(obj, depsgraph, uv_map="", need_tangents=True, extra=()):
    """Read ``obj``'s evaluated mesh (modifiers applied) in object space.

    ``extra``: further corner data for the soup's ``attributes`` (a displacement source's
    ``corner_data``; see :func:`_read_extra`).

    Returns
    -------
    soup : TriangleSoup with corner normals (sharp edges, flat faces and custom normals
        respected), the chosen UV map (default: the active render one) and MikkTSpace tangents
    uv_name : str, the UV map used
    """
    check_object(obj)
    evaluated = obj.evaluated_get(depsgraph)
    mesh = bpy.data.meshes.new_from_object(evaluated, preserve_all_data_layers=True, depsgraph=depsgraph)
    try:
        if len(mesh.polygons) == 0:
            raise MeshError(f"'{obj.name}' has no faces")
        uv_name = _resolve_uv(mesh, uv_map, obj.name)
        # the evaluated UV layer of that name must stay active for tangents
        n_loops = len(mesh.loops)
        normals = _read(mesh.corner_normals, "vector", n_loops, 3)
        sizes = _read(mesh.polygons, "loop_total", len(mesh.polygons), 1, np.int32)
        if (sizes > 4).any():
            normals = _triangulate_ngons(mesh, normals)
            n_loops = len(mesh.loops)
        tangents = None
        if need_tangents:
            tangents = _tangents(mesh, uv_name, n_loops, f"tangents of '{obj.name}'")
        mesh.calc_loop_triangles()
        n_tris = len(mesh.loop_triangles)
        corners = _read(mesh.loop_triangles, "loops", n_tris, 3, np.int32)
        verts = _read(mesh.vertices, "co", len(mesh.vertices), 3)
        loop_vert = _read(mesh.loops, "vertex_index", n_loops, 1, np.int32)
        uvs = _read(mesh.uv_layers[uv_name].uv, "vector", n_loops, 2)
        attributes = _read_extra(mesh, extra, n_loops, corners, uv_name, tangents) if extra else None
        vertex_index = loop_vert[corners]
        soup = TriangleSoup(verts[vertex_index], normals[corners], uvs[corners],
                            None if tangents is None else tangents[corners], attributes, vertex_index)
    finally:
        bpy.data.meshes.remove(mesh)
    return soup, uv_name
