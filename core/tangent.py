"""Tangent-space maths, exactly as Blender decodes a tangent-space normal map.

Per texel, with the interpolated and unnormalized corner normal ``N`` and MikkTSpace tangent
``T`` and the bitangent sign ``s``: ``B = s * cross(N, T)`` and a tangent-space normal ``ts``
decodes to ``normalize(ts.x T + ts.y B + ts.z N)``. Encoding inverts that 3x3 matrix.
Colours store ``n * 0.5 + 0.5``.

A tangent-space displacement map is read by Blender's Vector Displacement node (Cycles) in
another frame: ``D = d.x t + d.y n + d.z b`` (R along the tangent, G along the normal, B along
the bitangent) with the unit shading normal ``n = normalize(N)``, the tangent made unit and
perpendicular to it and ``b = s * cross(n, t)``, as at the vertices of the subdivided mesh
Cycles displaces: :class:`DisplacementFrame`.
"""

import numpy as np

NEUTRAL_TANGENT = np.array([0.5, 0.5, 1.0])
NEUTRAL_OBJECT = np.array([0.5, 0.5, 0.5])
# frames with |det [T B N]| below this (relative to |T|^2 |N|^2) are degenerate
DEGENERATE_FRAME = 1e-12


def bitangents(normals, tangents, signs):
    """B = sign * cross(N, T). normals, tangents : (k, 3); signs : (k,). Returns (k, 3).

    A test oracle: the bake itself works on channel arrays through :class:`TangentFrame`."""
    return signs[:, None] * np.cross(normals, tangents)


def corner_bitangents(normals, tangents):
    """Per-corner bitangents ``sign * cross(N, T)``, for per-vertex decoders.

    Parameters
    ----------
    normals : (t, 3, 3) float, corner normals
    tangents : (t, 3, 4) float, corner tangents and bitangent signs

    Returns
    -------
    (t, 3, 3) float64
    """
    normals = np.asarray(normals, dtype=np.float64)
    tangents = np.asarray(tangents, dtype=np.float64)
    return np.where(tangents[..., 3:] < 0, -1.0, 1.0) * np.cross(normals, tangents[..., :3])


def to_tangent_space(vectors, normals, tangents, signs):
    """Express object-space unit vectors in each texel's tangent frame.

    Parameters
    ----------
    vectors : (k, 3) float, object-space unit normals to encode
    normals : (k, 3) float, interpolated corner normals (unnormalized)
    tangents : (k, 3) float, interpolated tangents (unnormalized)
    signs : (k,) float, bitangent signs (+1 or -1)

    Returns
    -------
    (k, 3) float64 unit tangent-space vectors; texels with a degenerate frame get (0, 0, 1)

    A test oracle and convenience wrapper: the bake calls :meth:`TangentFrame.to_tangent`.
    """
    cols = lambda a: [np.asarray(a, dtype=np.float64)[:, i] for i in range(3)]  # noqa: E731
    frame = TangentFrame(cols(normals), cols(tangents), np.asarray(signs, dtype=np.float64))
    return np.stack(frame.to_tangent(cols(vectors)), axis=1)


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


class TangentFrame:
    """Per-texel tangent frames on channel arrays (any shape, float32 or float64).

    ``normals`` and ``tangents`` are 3 arrays each (interpolated, unnormalized), ``signs``
    one array of +1 / -1. The bitangent is ``signs * cross(N, T)`` per texel (Blender's
    decoder), or the given ``bitangents`` (3 arrays: corner bitangents interpolated like N and
    T, for decoders that take the bitangent per vertex). :meth:`to_tangent` inverts
    ``[T B N]`` as the decoder applies it: ``normalize(x T + y B + z N)``.
    """

    def __init__(self, normals, tangents, signs, bitangents=None):
        n, t = normals, tangents
        b = [signs * c for c in _cross(n, t)] if bitangents is None else bitangents
        self.rows = (_cross(b, n), _cross(n, t), _cross(t, b))
        det = _dot(t, self.rows[0])
        scale = _dot(t, t) * _dot(n, n)
        self.ok = np.abs(det) > DEGENERATE_FRAME * np.maximum(scale, np.finfo(det.dtype).tiny)
        self.inv_det = 1 / np.where(self.ok, det, 1)

    def to_tangent(self, vectors):
        """Unit tangent-space vectors (3 arrays) of object-space ``vectors``; (0, 0, 1) where
        the frame is degenerate."""
        ts = [_dot(r, vectors) * self.inv_det for r in self.rows]
        length = np.sqrt(_dot(ts, ts))
        ok = self.ok & (length > 0)
        inv = 1 / np.where(ok, length, 1)
        return [np.where(ok, c * inv, z) for c, z in zip(ts, (0.0, 0.0, 1.0))]


class DisplacementFrame:
    """Per-texel frames of Blender's Vector Displacement node in Tangent space (channel arrays
    of any shape): ``normals`` and ``tangents`` as for :class:`TangentFrame` (interpolated,
    unnormalized), ``signs`` +1 / -1. The node reads a vector ``d`` as the offset
    ``d.x t + d.y n + d.z b`` in the frame of the vertices of the subdivided mesh Cycles displaces:
    the unit normal ``n = normalize(N)``, the tangent made unit and perpendicular to it,
    ``t = normalize(T - (T . n) n)``, and ``b = s cross(n, t)``. The frame is orthonormal:
    :meth:`to_tangent` takes the offset's components along it."""

    def __init__(self, normals, tangents, signs):
        n = [np.asarray(c, dtype=np.float64) for c in normals]
        length = np.sqrt(_dot(n, n))
        n = [c / np.where(length > 0, length, 1) for c in n]
        raw = [np.asarray(c, dtype=np.float64) for c in tangents]
        along = _dot(raw, n)
        t = [c - along * m for c, m in zip(raw, n)]
        length = np.sqrt(_dot(t, t))
        # a tangent of (next to) no length, or along the normal, gives no frame
        self.ok = length > np.sqrt(DEGENERATE_FRAME * _dot(raw, raw))
        t = [c / np.where(self.ok, length, 1) for c in t]
        self.frame = (t, n, [signs * c for c in _cross(n, t)])

    def to_tangent(self, offsets):
        """The node's vectors (3 float64 arrays: R, G, B) of object-space ``offsets`` (3 arrays);
        (0, D . n, 0) where the texel has no tangent (a degenerate frame)."""
        offsets = [np.asarray(c, dtype=np.float64) for c in offsets]
        t, n, b = self.frame
        return [np.where(self.ok, _dot(t, offsets), 0.0), _dot(n, offsets), np.where(self.ok, _dot(b, offsets), 0.0)]


def from_vector_displacement(d, normals, tangents, signs):
    """Decode tangent-space displacement vectors (k, 3) as Blender's Vector Displacement node
    does at the vertices of a subdivided mesh (the tangent unit and perpendicular to the unit
    normal); returns (k, 3) object-space offsets. A test oracle (the bake never decodes)."""
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    t = tangents - n * (tangents * n).sum(1, keepdims=True)
    t = t / np.linalg.norm(t, axis=1, keepdims=True)
    b = signs[:, None] * np.cross(n, t)
    return d[:, 0:1] * t + d[:, 1:2] * n + d[:, 2:3] * b


def from_tangent_space(ts, normals, tangents, signs):
    """Decode tangent-space vectors (k, 3) as Blender does; returns (k, 3) unit object-space.

    A test oracle (the bake never decodes)."""
    b = bitangents(normals, tangents, signs)
    v = ts[:, 0:1] * tangents + ts[:, 1:2] * b + ts[:, 2:3] * normals
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)


def to_colour(vectors):
    """Unit vectors to colours: n * 0.5 + 0.5."""
    return vectors * 0.5 + 0.5


def from_colour(colours):
    """Colours back to vectors: c * 2 - 1."""
    return np.asarray(colours, dtype=np.float64) * 2.0 - 1.0
