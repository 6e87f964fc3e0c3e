"""The mesh as the baker sees it: a triangle soup with per-corner arrays.

Every array is indexed ``[triangle, corner, component]``:

- ``positions`` : (t, 3, 3) float64, object space
- ``normals``   : (t, 3, 3) float64, shading (corner) normals, not necessarily unit
- ``uvs``       : (t, 3, 2) float64, texture coordinates
- ``tangents``  : (t, 3, 4) float64, MikkTSpace tangent xyz and bitangent sign (w)
- ``attributes``: dict of name -> (t, 3, c) float64, further corner data a displacement
  source may interpolate (other UV maps, colours); empty unless the front end reads some
- ``vertex_index``: (t, 3) int64, the shared vertex of each corner, or None: corners of one
  vertex have one position, so that the set-up can find equal positions vertex by vertex,
  not corner by corner (a mesh's vertex has about six corners); never required, and checked where used
"""

import numpy as np

from .errors import MeshError


def _coerce(name, array, width=None, count=None):
    try:
        arr = np.asarray(array, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"{name} must be numeric: {exc}") from None
    if arr.ndim != 3 or arr.shape[1] != 3 or (width is not None and arr.shape[2] != width):
        raise MeshError(f"{name} must have shape (t, 3, {width or 'c'}), got {arr.shape}")
    if count is not None and arr.shape[0] != count:
        raise MeshError(f"{name} has {arr.shape[0]} triangles, positions have {count}")
    if not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr)).any(axis=(1, 2)).sum())
        raise MeshError(f"{name} has non-finite values on {bad} triangles")
    return arr


def _vertex_index(index, count):
    arr = np.asarray(index)
    if arr.shape != (count, 3) or arr.dtype.kind not in "iu":
        raise MeshError(f"vertex_index must be (t, 3) integers, got {arr.shape} {arr.dtype}")
    if arr.size and arr.min() < 0:
        raise MeshError("vertex_index must not be negative")
    return np.ascontiguousarray(arr, dtype=np.int64)


class TriangleSoup:
    """Validated per-corner mesh arrays (see the module docstring for shapes).

    ``tangents`` may be None, in which case only object-space output is possible.
    """

    def __init__(self, positions, normals, uvs, tangents=None, attributes=None, vertex_index=None):
        self.positions = _coerce("positions", positions, 3)
        count = self.positions.shape[0]
        if count == 0:
            raise MeshError("the mesh has no triangles")
        self.normals = _coerce("normals", normals, 3, count)
        self.uvs = _coerce("uvs", uvs, 2, count)
        self.tangents = None if tangents is None else _coerce("tangents", tangents, 4, count)
        self.attributes = {str(k): _coerce(f"attribute '{k}'", v, None, count)
                           for k, v in (attributes or {}).items()}
        self.vertex_index = None if vertex_index is None else _vertex_index(vertex_index, count)

    def __len__(self):
        return self.positions.shape[0]

    @classmethod
    def from_indexed(cls, vertices, triangles, uvs, normals=None, tangents=None):
        """Build a soup from shared vertices.

        Parameters
        ----------
        vertices : (n, 3) float, positions
        triangles : (t, 3) int, vertex indices
        uvs : (n, 2) float per vertex, or (t, 3, 2) per corner
        normals : (n, 3) per vertex, (t, 3, 3) per corner, or None (area-weighted vertex normals)
        tangents : (n, 4), (t, 3, 4) or None
        """
        vertices = np.asarray(vertices, dtype=np.float64)
        tris = np.asarray(triangles, dtype=np.int64)
        pos = vertices[tris]

        def corner(a):
            if a is None:
                return None
            a = np.asarray(a, dtype=np.float64)
            return a if a.ndim == 3 else a[tris]

        if normals is None:
            face = np.cross(pos[:, 1] - pos[:, 0], pos[:, 2] - pos[:, 0])
            vn = np.zeros_like(vertices)
            for k in range(3):
                np.add.at(vn, tris[:, k], face)
            vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
            normals = vn
        return cls(pos, corner(normals), corner(uvs), corner(tangents), vertex_index=tris)
