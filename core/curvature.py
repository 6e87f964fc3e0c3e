"""How fast the surface's normal turns: a shape operator per vertex from the corner normals
around it, interpolated over each triangle (for the smooth method, ``core/smooth.py``).

The shape operator ``W`` of a surface takes a step along it to the change of its unit normal
(``dn = W dS``; on a sphere of radius r, ``W`` is the identity of the tangent plane over r).

- Per triangle, the symmetric map of its plane closest to taking its two edges ``e_a`` to the
  changes ``n_a - n_0`` of its corner normals along them (the in-plane part of them).
- Per vertex (corners welded by equal position and equal normal, so that a sharp edge keeps its
  two sides apart), the area-weighted mean of the operators of the triangles around it, each
  turned into the vertex's tangent plane by the rotation that takes the face normal to the
  vertex normal.
- Per triangle corner, the vertex's operator turned back into the triangle's plane: a point of
  the triangle takes the mean of its corners' operators weighted by its barycentric weights,
  turned into its own tangent plane.

A triangle's own operator jumps from one triangle to the next (as the derivative of the
interpolated normal does); the vertex means vary continuously across edges, and on a sphere
with radial corner normals they are exact. Welding needs the mesh's other triangles: this is
the one part of the smooth method that looks beyond a triangle.

Arrays are SoA as in ``core/smooth.py``: (3, k) for vectors over ``k`` points; a symmetric
2 x 2 operator in a triangle's plane is its three components (w11, w12, w22) in the basis
``(u, w)`` of that plane.
"""

import numpy as np

# a triangle whose edges span less than this fraction of their squared lengths is degenerate
DEGENERATE = 1e-12
# corners closer than this (relative to the mesh's largest coordinate, and for normals) are one vertex
WELD = 1e-9


def frames(positions, normals):
    """Per triangle an orthonormal frame of its plane: ``u`` along the first edge, ``f`` the face
    normal on the side of the corner normals, ``w = f x u``.

    Parameters
    ----------
    positions, normals : (t, 3, 3) float64 (normals unit)

    Returns
    -------
    u, w, f : (t, 3) float64 each (zero for degenerate triangles)
    ok : (t,) bool, the triangle has area
    """
    e1 = positions[:, 1] - positions[:, 0]
    e2 = positions[:, 2] - positions[:, 0]
    f = np.cross(e1, e2)
    area2 = np.einsum("td,td->t", f, f)
    scale = np.einsum("td,td->t", e1, e1) + np.einsum("td,td->t", e2, e2)
    ok = area2 > DEGENERATE * scale * scale
    f = np.where(ok[:, None], f, 0.0) / np.sqrt(np.where(ok, area2, 1.0))[:, None]
    f *= np.where(np.einsum("td,td->t", f, normals.sum(axis=1)) < 0, -1.0, 1.0)[:, None]
    u = np.where(ok[:, None], e1, 0.0) / np.sqrt(np.where(ok, np.einsum("td,td->t", e1, e1), 1.0))[:, None]
    return u, np.cross(f, u), f, ok


def face_operators(positions, normals, u, w, ok):
    """Each triangle's symmetric operator in its plane: (t, 3) float64 (w11, w12, w22)."""
    def coords(v):
        return np.stack([np.einsum("td,td->t", v, u), np.einsum("td,td->t", v, w)], axis=-1)
    E = np.stack([coords(positions[:, 1] - positions[:, 0]), coords(positions[:, 2] - positions[:, 0])], axis=-1)
    D = np.stack([coords(normals[:, 1] - normals[:, 0]), coords(normals[:, 2] - normals[:, 0])], axis=-1)
    E = np.where(ok[:, None, None], E, np.eye(2))
    M = D @ np.linalg.inv(E)  # M E = D
    return np.where(ok[:, None], np.stack([M[:, 0, 0], 0.5 * (M[:, 0, 1] + M[:, 1, 0]), M[:, 1, 1]], axis=1), 0.0)


def rotation(a, b):
    """(m, 3, 3) rotations taking the unit vectors a to b ((m, 3) each), about a x b (for
    opposite vectors, about an axis normal to a)."""
    v = np.cross(a, b)
    c = np.einsum("md,md->m", a, b)
    opposite = c <= -1 + 1e-12
    if opposite.any():
        axis = np.cross(a, np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        v = np.where(opposite[:, None], axis * 1e-6, v)
        c = np.where(opposite, -1 + 1e-12, c)
    K = np.zeros((a.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return np.eye(3) + K + (K @ K) / (1 + c)[:, None, None]


def weld(positions, normals):
    """(t, 3) int64 vertex ids: corners with the same position and the same normal share one
    (equal to WELD of the mesh's size and of a unit normal: a UV seam's corners made by two
    formulas weld too)."""
    size = max(float(np.abs(positions).max()), np.finfo(np.float64).tiny)
    keys = np.concatenate([np.rint(positions / (size * WELD)), np.rint(normals / WELD)], axis=2)
    _, ids = np.unique(keys.reshape(-1, 6).astype(np.int64), axis=0, return_inverse=True)
    return ids.reshape(-1, 3)


def corner_operators(positions, normals):
    """The vertex operators at each triangle's corners, in the triangle's plane.

    Parameters
    ----------
    positions, normals : (t, 3, 3) float64, corner positions and unit corner normals

    Returns
    -------
    operators : (t, 3, 3) float64, per corner the components (w11, w12, w22) in the frame
        ``(u, w)`` of :func:`frames`
    u, w, f : the frames, (t, 3) float64 each
    ok : (t,) bool, triangles with area (the others have no operator)
    """
    t = positions.shape[0]
    u, w, f, ok = frames(positions, normals)
    ops = face_operators(positions, normals, u, w, ok)
    basis = np.stack([u, w], axis=-1)  # (t, 3, 2): columns u, w
    W3 = basis @ np.stack([ops[:, [0, 1]], ops[:, [1, 2]]], axis=1) @ np.transpose(basis, (0, 2, 1))
    area = 0.5 * np.linalg.norm(np.cross(positions[:, 1] - positions[:, 0], positions[:, 2] - positions[:, 0]),
                                axis=1) * ok
    corner_normals = normals.reshape(-1, 3)
    to_vertex = rotation(np.repeat(f, 3, axis=0), corner_normals)  # (3t, 3, 3)
    turned = to_vertex @ np.repeat(W3, 3, axis=0) @ np.transpose(to_vertex, (0, 2, 1))
    ids = weld(positions, normals).ravel()
    total = np.zeros((ids.max() + 1, 3, 3))
    weight = np.zeros(ids.max() + 1)
    np.add.at(total, ids, turned * np.repeat(area, 3)[:, None, None])
    np.add.at(weight, ids, np.repeat(area, 3))
    vertex = total / np.where(weight > 0, weight, 1.0)[:, None, None]
    back = np.transpose(to_vertex, (0, 2, 1)) @ vertex[ids] @ to_vertex  # into each face's plane
    b3 = np.repeat(basis, 3, axis=0)
    local = np.transpose(b3, (0, 2, 1)) @ back @ b3  # (3t, 2, 2)
    operators = np.stack([local[:, 0, 0], 0.5 * (local[:, 0, 1] + local[:, 1, 0]), local[:, 1, 1]], axis=1)
    return operators.reshape(t, 3, 3), u, w, f, ok


def normal_rate(coeffs, b, normal, step):
    """The change of the unit normal ``normal`` along tangent vectors ``step``.

    Parameters
    ----------
    coeffs : dict with ``"shape"`` (3, 3, k) per corner operators (corner, component, point),
        ``"u"``, ``"w"``, ``"f"`` (3, k) the points' triangles' frames
    b : 3 arrays (k,), barycentric weights
    normal : (3, k) float64, unit normals at the points
    step : (3, k) float64, tangent vectors (normal to ``normal``)

    Returns
    -------
    (3, k) float64, W step, normal to ``normal``
    """
    ops = coeffs["shape"]
    w11, w12, w22 = (b[0] * ops[0, j] + b[1] * ops[1, j] + b[2] * ops[2, j] for j in range(3))
    u, w, f = coeffs["u"], coeffs["w"], coeffs["f"]
    c1 = 1 + _dot(normal, f)
    # into the face's plane by the rotation taking the normal to f, and back
    x = step - (_dot(f, step) / c1) * (normal + f)
    xu, xw = _dot(x, u), _dot(x, w)
    y = (w11 * xu + w12 * xw) * u + (w12 * xu + w22 * xw) * w
    return y - (_dot(normal, y) / c1) * (f + normal)


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
