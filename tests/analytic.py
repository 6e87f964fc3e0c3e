"""Analytic surfaces shared by the core tests: meshes built from exact parametric surfaces,
and exact normals of displaced surfaces obtained by differentiation.

Conventions follow ``core/__init__.py``: a map is ``(h, w, k)`` with row 0 at v = 0 and
texel ``(x, y)`` centred at ``((x + 0.5) / w, (y + 0.5) / h)``.
"""

import numpy as np

from displaced_normals.core.soup import TriangleSoup


def texel_centres(width, height):
    """(u, v) of every texel centre, each (height, width): u[y, x] = (x + .5) / width."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    return np.meshgrid(u, v)


def grid_triangles(nu, nv):
    """Triangles of an (nu + 1) x (nv + 1) vertex grid, index ``j * (nu + 1) + i``,
    counter-clockwise when i grows with u and j with v."""
    tris = []
    for j in range(nv):
        for i in range(nu):
            a = j * (nu + 1) + i
            b, c = a + 1, a + nu + 1
            tris += [(a, b, c + 1), (a, c + 1, c)]
    return np.array(tris, dtype=np.int64)


def grid_params(nu, nv):
    """(n, 2) parameters (s, t) in [0, 1]^2 of the grid vertices, s fastest."""
    s, t = np.meshgrid(np.linspace(0.0, 1.0, nu + 1), np.linspace(0.0, 1.0, nv + 1))
    return np.stack([s.ravel(), t.ravel()], axis=1)


def plane_mesh(n=8, mirrored=False, rotation=None, normals=None):
    """The unit square z = 0 as an n x n grid mesh, UV = (x, y).

    mirrored : UV = (1 - x, y), so every UV triangle is clockwise; the tangent is then -x
        with bitangent sign -1 (MikkTSpace keeps the bitangent along +y = dP/dv).
    rotation : optional (3, 3) matrix applied to positions, normals and tangents.
    normals : optional callable (x, y) -> (n, 3) corner normals, else +z.
    """
    st = grid_params(n, n)
    pos = np.column_stack([st, np.zeros(len(st))])
    uv = st.copy()
    tan = np.tile([1.0, 0.0, 0.0, 1.0], (len(st), 1))
    if mirrored:
        uv[:, 0] = 1.0 - uv[:, 0]
        tan = np.tile([-1.0, 0.0, 0.0, -1.0], (len(st), 1))
    nor = np.tile([0.0, 0.0, 1.0], (len(st), 1)) if normals is None else normals(st[:, 0], st[:, 1])
    if rotation is not None:
        pos = pos @ rotation.T
        nor = nor @ rotation.T
        tan = np.column_stack([tan[:, :3] @ rotation.T, tan[:, 3]])
    return TriangleSoup.from_indexed(pos, grid_triangles(n, n), uv, nor, tan)


def rotation_matrix(axis, angle):
    """Rotation by ``angle`` radians about ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def sphere_point(u, v):
    """Unit sphere, phi = 2 pi u, theta = pi v the polar angle measured from the SOUTH pole.

    With theta from the south pole, dS/du x dS/dv points outward, so a counter-clockwise UV
    triangle is outward facing (as on Blender's UV sphere, where v grows upward).
    """
    phi = 2.0 * np.pi * np.asarray(u, dtype=np.float64)
    theta = np.pi * np.asarray(v, dtype=np.float64)
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), -np.cos(theta)], axis=-1)


def sphere_tangent(u):
    """Unit d/du direction of :func:`sphere_point`: (-sin phi, cos phi, 0)."""
    phi = 2.0 * np.pi * np.asarray(u, dtype=np.float64)
    return np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], axis=-1)


def sphere_mesh(n_lon, n_lat):
    """Latitude/longitude sphere: vertices exactly on the unit sphere, UV = (phi/2pi, theta/pi),
    vertex normals = exact sphere normals, tangents = unit d/du with sign +1. The seam and
    pole vertices are duplicated per column, so the UV map is one rectangle."""
    uv = grid_params(n_lon, n_lat)
    pos = sphere_point(uv[:, 0], uv[:, 1])
    tan = np.column_stack([sphere_tangent(uv[:, 0]), np.ones(len(uv))])
    return TriangleSoup.from_indexed(pos, grid_triangles(n_lon, n_lat), uv, pos.copy(), tan)


def normal_from_partials(xu, xv):
    """normalize(dX/du x dX/dv)."""
    n = np.cross(xu, xv)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def central_difference_normal(surface, u, v, step=1e-5):
    """Normal of the exact parametric surface ``surface(u, v) -> (..., 3)`` by central
    differences (truncation error ~ step^2, rounding ~ 1e-16 / step: both far below the
    tolerances of the tests)."""
    xu = (surface(u + step, v) - surface(u - step, v)) / (2 * step)
    xv = (surface(u, v + step) - surface(u, v - step)) / (2 * step)
    return normal_from_partials(xu, xv)


def boundary_mask(covered):
    """Covered texels with an uncovered (or off-map) 8-neighbour: where the fan is one-sided."""
    h, w = covered.shape
    padded = np.zeros((h + 2, w + 2), dtype=bool)
    padded[1:-1, 1:-1] = covered
    full = np.ones_like(covered)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            full &= padded[1 + dy:h + 1 + dy, 1 + dx:w + 1 + dx]
    return covered & ~full
