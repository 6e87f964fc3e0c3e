"""Tangent-space maths, exactly as Blender decodes a tangent-space normal map.

Per texel, with the interpolated and unnormalized corner normal ``N`` and MikkTSpace tangent
``T`` and the bitangent sign ``s``: ``B = s * cross(N, T)`` and a tangent-space normal ``ts``
decodes to ``normalize(ts.x T + ts.y B + ts.z N)``. Encoding inverts that 3x3 matrix.
Colours store ``n * 0.5 + 0.5``.
"""

import numpy as np

NEUTRAL_TANGENT = np.array([0.5, 0.5, 1.0])
NEUTRAL_OBJECT = np.array([0.5, 0.5, 0.5])
# frames with |det [T B N]| below this (relative to |T|^2 |N|^2) are degenerate
DEGENERATE_FRAME = 1e-12


def bitangents(normals, tangents, signs):
    """B = sign * cross(N, T). normals, tangents : (k, 3); signs : (k,). Returns (k, 3)."""
    return signs[:, None] * np.cross(normals, tangents)


def to_tangent_space(vectors, normals, tangents, signs):
    """Express object-space unit vectors in each texel's tangent frame.

    Parameters
    ----------
    vectors : (k, 3) float64, object-space unit normals to encode
    normals : (k, 3) float64, interpolated corner normals (unnormalized)
    tangents : (k, 3) float64, interpolated tangents (unnormalized)
    signs : (k,) float64, bitangent signs (+1 or -1)

    Returns
    -------
    (k, 3) float64 unit tangent-space vectors; texels with a degenerate frame get (0, 0, 1)
    """
    b = bitangents(normals, tangents, signs)
    t, n = tangents, normals
    bxn = np.cross(b, n)
    nxt = np.cross(n, t)
    txb = np.cross(t, b)
    det = np.einsum("ij,ij->i", t, bxn)
    scale = np.einsum("ij,ij->i", t, t) * np.einsum("ij,ij->i", n, n)
    ok = np.abs(det) > DEGENERATE_FRAME * np.maximum(scale, 1e-300)
    # inverse of the column matrix [T B N] has rows (B x N, N x T, T x B) / det
    ts = np.stack([np.einsum("ij,ij->i", bxn, vectors),
                   np.einsum("ij,ij->i", nxt, vectors),
                   np.einsum("ij,ij->i", txb, vectors)], axis=1)
    ts /= np.where(ok, det, 1.0)[:, None]
    length = np.linalg.norm(ts, axis=1, keepdims=True)
    ok &= length[:, 0] > 0
    ts = ts / np.where(length > 0, length, 1.0)
    ts[~ok] = (0.0, 0.0, 1.0)
    return ts


def from_tangent_space(ts, normals, tangents, signs):
    """Decode tangent-space vectors (k, 3) as Blender does; returns (k, 3) unit object-space."""
    b = bitangents(normals, tangents, signs)
    v = ts[:, 0:1] * tangents + ts[:, 1:2] * b + ts[:, 2:3] * normals
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)


def encode(vectors):
    """Unit vectors to colours: n * 0.5 + 0.5."""
    return vectors * 0.5 + 0.5


def decode(colours):
    """Colours back to vectors: c * 2 - 1."""
    return np.asarray(colours, dtype=np.float64) * 2.0 - 1.0
