"""How fast the surface's normal turns: a shape operator per vertex from the corner normals
around it, interpolated over each triangle (for the smooth method, ``core/smooth.py``).

The shape operator ``W`` of a surface takes a step along it to the change of its unit normal
(``dn = W dS``; on a sphere of radius r, ``W`` is the identity of the tangent plane over r).

- Per triangle, the symmetric part of the map of its plane that takes its two edges
  ``e_a = P_a - P_0`` to the changes ``n_a - n_0`` of its corner normals along them (their
  in-plane parts).
- Per vertex (corners welded by equal position and equal normal, within ``core.tolerances``, so
  that a sharp edge keeps its two sides apart and a seam's split vertices are one), the
  area-weighted mean of the operators of the triangles around it, each turned into the vertex's
  tangent plane by the rotation that takes the face normal to the vertex normal.
- Sharpened: a mean over the triangles around a vertex is a mean over a neighbourhood, below a
  peak of curvature and above a trough (a second-order smoothing). The difference between the
  vertex's mean and its neighbours' means (turned into its tangent plane) estimates that
  smoothing, and SHARPEN times it is added back; vertices on a mesh boundary, with neighbours
  on one side only, are left as they are.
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

from . import tolerances
from . import weld as _weld

# a triangle whose edges span less than this fraction of their squared lengths is degenerate
DEGENERATE = 1e-12
# the share of the difference to the neighbours' means added back to a vertex's operator:
# measured on coarse latitude-longitude ellipsoids and tori of 768 triangles (regular and with
# jittered vertices), 0.5 lowers the 99th percentile error of a bake by 10 to 35% on the ellipsoids
# and leaves the tori's within 3% (better on the regular one, 2% worse with jittered vertices); the
# 1D analysis of a parabola gives 1/3, regular 2D grids want more
SHARPEN = 0.5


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


def turn(x, a, b):
    """The vectors x, normal to the unit vectors a, turned by the rotations taking a to b (about
    a x b): ``x - (b . x) / (1 + a . b) (a + b)``; all (m, 3)."""
    c = 1 + np.einsum("md,md->m", a, b)
    return x - (np.einsum("md,md->m", b, x) / np.where(c > 1e-12, c, 1e-12))[:, None] * (a + b)


def weld(positions, normals, fast=None, compiled=None, vertex_index=None, positions_welded=None):
    """Vertex ids: corners with the same position and the same normal share one: positions
    within ``tolerances.POSITION`` of the mesh's size (:func:`core.weld.vertex_ids`, the seam
    matching's own ids), and normals within ``tolerances.NORMAL`` at one position, so that a
    UV seam's corners split or made by two formulas weld too and a sharp edge keeps its sides
    apart. ``fast``: the compiled set-up (core.compiled.setup) or None; ``compiled``: the bake
    kernels (their normal_pairs and first_corners) or None; ``vertex_index``: the soup's (t, 3)
    mesh vertices, or None (see core.weld.exact_ids).

    Returns
    -------
    ids : (t, 3) int64
    first : (vertices,) int64, the flat index (corner 3 i + j) of each vertex's first corner
    """
    if positions_welded is not None:
        vertex = np.ascontiguousarray(positions_welded(), dtype=np.int64).ravel()
    else:
        vertex = _weld.vertex_ids(positions, vertex_index, fast=fast).ravel()
    flat = np.ascontiguousarray(normals.reshape(-1, 3) + 0.0)
    if compiled is not None:
        # the same pairs by one pass over the corners (numbered otherwise: the same vertices)
        first, inverse = compiled.normal_pairs(vertex, flat.view(np.int64), int(vertex.max()) + 1 if vertex.size else 0)
    else:
        keys = np.ascontiguousarray(np.concatenate([vertex[:, None], flat.view(np.int64)], axis=1))
        # the exact (vertex, normal) pairs, each row as one opaque value (a one-dimensional unique,
        # faster than unique over rows), then their normals joined within the tolerance per vertex
        _, first, inverse = np.unique(keys.view(np.dtype((np.void, 4 * 8))).ravel(), return_index=True,
                                      return_inverse=True)
    roots = _weld.near_roots(flat[first], tolerances.NORMAL, group=vertex[first], fast=fast)
    ids = _weld.dense_ids(roots)[inverse.ravel()]
    if compiled is not None:
        first = compiled.first_corners(ids, int(ids.max()) + 1 if ids.size else 0)
    else:
        _, first = np.unique(ids, return_index=True)
    return ids.reshape(-1, 3), first


def tangent_basis(n):
    """(p, q): an orthonormal basis of the planes normal to the unit vectors n, (m, 3) each."""
    helper = np.where((np.abs(n[:, 0]) < 0.6)[:, None], [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    p = np.cross(n, helper)
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return p, np.cross(n, p)


def corner_operators(positions, normals, kernels=None, vertex_index=None, positions_welded=None, into=None):
    """The vertex operators at each triangle's corners, in the triangle's plane.

    Parameters
    ----------
    positions, normals : (t, 3, 3) float64, corner positions and unit corner normals
    kernels : the bake's core.compiled.Kernels, or None (numpy): its compiled set-up welds, its
        bake kernels (core.compiled.surface: face_operators, vertex_means, neighbour_means,
        corner_operators) do the per-triangle and per-vertex work
    vertex_index : the soup's (t, 3) mesh vertices or None (:func:`weld`)
    positions_welded : None, or a callable giving the positions' vertex ids (:func:`weld`)
    into : None, or (operators, u, w, f) arrays (views) the compiled kernels write the results
        into (the smooth base's table: core.smooth)

    Returns
    -------
    operators : (t, 3, 3) float64, per corner the components (w11, w12, w22) in the frame
        ``(u, w)`` of :func:`frames`
    u, w, f : the frames, (t, 3) float64 each
    ok : (t,) bool, triangles with area (the others have no operator)
    """
    compiled = None if kernels is None else kernels.bake
    ids, first = weld(positions, normals, None if kernels is None else kernels.setup, compiled, vertex_index,
                      positions_welded)
    if compiled is not None:
        return _compiled_corner_operators(compiled, positions, normals, ids, first, into)
    t = positions.shape[0]
    u, w, f, ok = frames(positions, normals)
    faces = np.repeat(face_operators(positions, normals, u, w, ok), 3, axis=0)  # per corner
    ids = ids.ravel()
    vertex_normal = normals.reshape(-1, 3)[first][ids]
    p, q = tangent_basis(vertex_normal)
    # the face frame turned into the vertex's tangent plane (a = R u, b = R w), in the vertex's
    # basis (p, q): the face's operator there is R W R' = w11 a a' + w12 (a b' + b a') + w22 b b'
    f3 = np.repeat(f, 3, axis=0)
    a, b = turn(np.repeat(u, 3, axis=0), f3, vertex_normal), turn(np.repeat(w, 3, axis=0), f3, vertex_normal)
    area = np.repeat(0.5 * np.linalg.norm(np.cross(positions[:, 1] - positions[:, 0],
                                                   positions[:, 2] - positions[:, 0]), axis=1) * ok, 3)
    total = _sums(ids, in_basis(faces, a, b, p, q) * area[:, None], first.size)
    weight = np.bincount(ids, weights=area, minlength=first.size)
    means = total / np.where(weight > 0, weight, 1.0)[:, None]
    vertex = sharpen(means, ids.reshape(t, 3), normals.reshape(-1, 3)[first], weight > 0)
    # back into each face's plane: R' V R in the frame (u, w) is (a' V a, a' V b, b' V b)
    operators = in_basis(vertex[ids], p, q, a, b)
    return operators.reshape(t, 3, 3), u, w, f, ok


def _compiled_corner_operators(compiled, positions, normals, ids, first, into=None):
    """:func:`corner_operators` by the compiled kernels (the same steps, per triangle and per
    vertex instead of per array), into the arrays ``into`` where given."""
    t = positions.shape[0]
    P, n = np.ascontiguousarray(positions), np.ascontiguousarray(normals)
    operators, u, w, f = into if into is not None else (np.empty((t, 3, 3)), *(np.empty((t, 3)) for _ in range(3)))
    ok, faces, area = np.empty(t, dtype=bool), np.empty((t, 3)), np.empty(t)
    compiled.face_operators(P, n, u, w, f, ok, faces, area)
    ids = np.ascontiguousarray(ids, dtype=np.int64)
    vertex_normal = np.ascontiguousarray(normals.reshape(-1, 3)[first])
    means, weight = compiled.vertex_means(ids, vertex_normal, u, w, f, faces, area, first.size)
    vertex = sharpen(means, ids, vertex_normal, weight > 0, compiled)
    compiled.corner_operators(ids, vertex, vertex_normal, u, w, f, operators)
    return operators, u, w, f, ok


def in_basis(operators, a, b, p, q):
    """Operators (m, 3) in the orthonormal basis (a, b) of a plane, in the basis (p, q) of the
    same plane: (m, 3) (w11, w12, w22); all vectors (m, 3)."""
    pa, pb, qa, qb = (np.einsum("md,md->m", x, y) for x, y in ((p, a), (p, b), (q, a), (q, b)))
    w11, w12, w22 = operators.T
    return np.stack([w11 * pa * pa + 2 * w12 * pa * pb + w22 * pb * pb,
                     w11 * pa * qa + w12 * (pa * qb + pb * qa) + w22 * pb * qb,
                     w11 * qa * qa + 2 * w12 * qa * qb + w22 * qb * qb], axis=1)


def sharpen(means, ids, normals, known, compiled=None):
    """The vertex means plus SHARPEN times their difference to the mean of their neighbours'
    (each turned into the vertex's tangent plane), except on mesh boundaries.

    Parameters
    ----------
    means : (v, 3) float64, each vertex's operator in its basis :func:`tangent_basis`
    ids : (t, 3) int64, the triangles' vertex ids
    normals : (v, 3) float64, unit vertex normals
    known : (v,) bool, vertices with a mean (the others, whose triangles have no area, are
        neither sharpened nor read)
    compiled : the bake kernels (their mesh_edges and neighbour_means), or None

    Returns
    -------
    (v, 3) float64
    """
    vertices = len(means)
    lo, hi, boundary = mesh_edges(ids, known, vertices, compiled)
    i, j = np.concatenate([lo, hi]), np.concatenate([hi, lo])
    if compiled is not None:
        total, neighbours = compiled.neighbour_means(np.ascontiguousarray(i), np.ascontiguousarray(j), means,
                                                     np.ascontiguousarray(normals), vertices)
    else:
        p, q = tangent_basis(normals)
        theirs = in_basis(means[j], turn(p[j], normals[j], normals[i]), turn(q[j], normals[j], normals[i]),
                          p[i], q[i])
        total = _sums(i, theirs, vertices)
        neighbours = np.bincount(i, minlength=vertices)
    keep = boundary | (neighbours == 0) | ~known
    around = total / np.maximum(neighbours, 1)[:, None]
    return np.where(keep[:, None], means, means + SHARPEN * (means - around))


def mesh_edges(ids, known, vertices, compiled=None):
    """The distinct edges between known vertices of the triangles ``ids`` ((t, 3) int64 ids
    below ``vertices``; ``known`` (vertices,) bool) and the vertices on an edge of one triangle.

    Returns
    -------
    lo, hi : (e,) int64, each edge's two vertices (lo < hi), in the order of ``lo * vertices + hi``
    boundary : (vertices,) bool
    """
    if compiled is not None:
        return compiled.mesh_edges(np.ascontiguousarray(ids, dtype=np.int64), np.ascontiguousarray(known), vertices)
    edges = np.sort(np.concatenate([ids[:, [0, 1]], ids[:, [1, 2]], ids[:, [2, 0]]]), axis=1)
    edges = edges[(edges[:, 0] != edges[:, 1]) & known[edges].all(axis=1)]
    keys, uses = np.unique(edges[:, 0] * vertices + edges[:, 1], return_counts=True)
    pairs = np.stack([keys // vertices, keys % vertices], axis=1)
    boundary = np.zeros(vertices, dtype=bool)
    boundary[pairs[uses == 1].ravel()] = True
    return pairs[:, 0], pairs[:, 1], boundary


def _sums(ids, values, size):
    """(size, c) sums of the rows of ``values`` (m, c) per id ((m,) int in [0, size)): what
    ``np.add.at`` gives, by one bincount per column (many times faster)."""
    return np.stack([np.bincount(ids, weights=values[:, c], minlength=size) for c in range(values.shape[1])], axis=1)


def normal_rates(coeffs, b, normal, steps):
    """The change of the unit normal ``normal`` along tangent vectors ``steps``.

    Parameters
    ----------
    coeffs : dict with ``"shape"`` (3, 3, k) per corner operators (corner, component, point),
        ``"u"``, ``"w"``, ``"f"`` (3, k) the points' triangles' frames
    b : 3 arrays (k,), barycentric weights
    normal : (3, k) float64, unit normals at the points
    steps : list of (3, k) float64, tangent vectors (normal to ``normal``)

    Returns
    -------
    list of (3, k) float64, W step for each step, normal to ``normal``
    """
    ops = coeffs["shape"]
    w11, w12, w22 = (b[0] * ops[0, j] + b[1] * ops[1, j] + b[2] * ops[2, j] for j in range(3))
    u, w, f = coeffs["u"], coeffs["w"], coeffs["f"]
    inv = 1 / (1 + _dot(normal, f))
    both = normal + f
    out = []
    for step in steps:
        # into the face's plane by the rotation taking the normal to f, and back
        x = step - (_dot(f, step) * inv) * both
        xu, xw = _dot(x, u), _dot(x, w)
        y = (w11 * xu + w12 * xw) * u + (w12 * xu + w22 * xw) * w
        out.append(y - (_dot(normal, y) * inv) * both)
    return out


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
