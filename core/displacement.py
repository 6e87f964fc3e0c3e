"""The displacement protocol: what the bake asks of a displacement source, stated once.

A source (an expression, a Geometry Nodes group, a material) is called on a
:class:`SurfacePoints` record of ``k`` points on the mesh and returns, per point, a height
along the point's normal, ``(k,)``, or an object-space offset, ``(k, 3)``. The bake calls it
on the texels of a tile today; the record does not assume that: points need not be texel
centres, nor one per texel, nor in any order (sub-samples of a texel, points continued
across a UV seam, points offset to take derivatives are points like any other). A source
that needs more than position, normal and UV interpolates it from the mesh's corners with
:meth:`SurfacePoints.interpolate` (a second UV map, a colour attribute, the tangents).

The position and normal are those of the base surface the bake's method displaces: the flat
low-poly triangle and the interpolated corner normal for the paper's method, the smooth base
and its normal for the smooth method (``core/smooth.py``), which also calls the source at
points a fraction of a texel around each texel to take derivatives. A source that can give
exact derivatives itself offers ``derivatives(points, directions)`` (see :class:`Displacement`);
one that computes in 64-bit floats says so with ``precision = 'float64'`` (finer differences).
"""

from dataclasses import dataclass, field
from typing import Optional, Protocol, runtime_checkable

import numpy as np

from .errors import DisplacementError


@runtime_checkable
class Displacement(Protocol):
    """A displacement source.

    ``thread_safe`` : bool. False keeps every call on the thread that started the bake (the
    pool then rasterizes and finishes tiles around it); True lets worker threads call it.
    Optional ``exclusive`` : bool, True for a source that must run alone: no other thread of
    the bake exists while it is called (no worker and no helper thread: the whole bake then
    runs on one thread between its calls too). Cycles' bake operator needs that on the bpy
    of Blender 4.2 and 4.5 (Python 3.11): it runs without the GIL and reads the context
    override's Python dict while another Python thread may hold the GIL (Blender then takes
    it for its own), and segfaults when that thread lets the GIL go meanwhile.

    Optional methods, called by the front ends when present: ``prepare()`` once before the
    first call (make temporary data), ``release()`` once after the last, also when the bake
    fails or is cancelled (remove it). Optional attribute ``corner_data``: a tuple of
    ``(key, kind, name)`` requests for mesh data the front end reads into the soup's
    ``attributes`` under ``key`` (see ``operators/bridge/mesh_data.py``), for the source to
    interpolate at its points. Optional attribute ``warnings``: a list of str, what the user
    should know about the values the source gave (read when the bake ends, before
    ``release()``; each becomes one of the bake's warnings).

    Optional, for the smooth method: ``precision`` : 'float64' when the source computes in
    64-bit floats (default 'float32': derivatives are then differenced over a quarter texel);
    ``derivatives(points, directions)`` -> ``(values, rates)``: the values at ``points`` and,
    for each :class:`SurfaceDirection`, their derivative along it ((k,) or (k, 3) each, as the
    values), computed exactly (the expression language does so with forward-mode derivatives).
    """

    thread_safe: bool

    def __call__(self, points: "SurfacePoints") -> np.ndarray:
        """(k,) heights or (k, 3) offsets, float, at ``points``."""


@dataclass
class SurfacePoints:
    """``k`` points on a triangle soup's surface.

    Attributes
    ----------
    triangle : (k,) intp, index of the point's triangle in the soup
    barycentric : (k, 3) float64, the point's weights of that triangle's corners
    position : (k, 3) float64, undisplaced object-space position (on the base surface the
        bake's method displaces: the flat triangle for the paper's, the smooth patch for the
        smooth method)
    normal : (k, 3) float64, unit normal there (the interpolated shading normal for the
        paper's method, the smooth patch's normal for the smooth one)
    uv : (k, 2) float64, texture coordinates in the baked UV map
    soup : the :class:`~core.soup.TriangleSoup` the points lie on, or None
    extra : dict of name -> (k, ...) arrays a later stage adds (for instance the texel a
        sub-sample belongs to); sources ignore names they do not know
    """

    triangle: np.ndarray
    barycentric: np.ndarray
    position: np.ndarray
    normal: np.ndarray
    uv: np.ndarray
    soup: Optional[object] = None
    extra: dict = field(default_factory=dict)

    def __len__(self):
        return self.position.shape[0]

    def interpolate(self, corners):
        """Interpolate per-corner data at the points.

        Parameters
        ----------
        corners : (t, 3, c) float array indexed like the soup's, or the name of one of the
            soup's ``attributes``

        Returns
        -------
        (k, c) float64
        """
        if isinstance(corners, str):
            if self.soup is None or corners not in self.soup.attributes:
                raise KeyError(f"the mesh has no corner attribute named {corners!r}")
            corners = self.soup.attributes[corners]
        corners = np.asarray(corners)
        values = corners[self.triangle]  # (k, 3, c)
        return np.einsum("kj,kjc->kc", self.barycentric, values, dtype=np.float64)


@dataclass
class SurfaceDirection:
    """A direction of motion over ``k`` points: the rates of change of their position, normal,
    UV and barycentric weights along it.

    Attributes
    ----------
    position : (k, 3) float64
    normal : (k, 3) float64
    uv : (k, 2) float64
    barycentric : (k, 3) float64 (rates of corner data a source interpolates follow from it)
    """

    position: np.ndarray
    normal: np.ndarray
    uv: np.ndarray
    barycentric: np.ndarray


def has_derivatives(displacement):
    """Whether the source gives exact derivatives (``derivatives(points, directions)``)."""
    return callable(getattr(displacement, "derivatives", None))


def evaluate_derivatives(displacement, points, directions, scale=1.0):
    """The offsets at ``points`` and their derivatives along ``directions``, from a source
    with ``derivatives``.

    Returns
    -------
    offsets : (k, 3) float64 object-space offsets times ``scale`` (heights along the normal)
    rates : list of (k, 3) float64, their derivatives along each direction (for a height ``h``,
        ``dh n + h dn``)

    Raises DisplacementError when the source answers with arrays of other shapes.
    """
    values, rates = displacement.derivatives(points, directions)
    values = np.asarray(values, dtype=np.float64)
    rates = [np.asarray(r, dtype=np.float64) for r in rates]
    k = len(points)
    if len(rates) != len(directions) or any(r.shape != values.shape for r in rates):
        raise DisplacementError("the displacement's derivatives do not match its values")
    with np.errstate(invalid="ignore", over="ignore"):
        if values.shape == (k,):
            n = points.normal
            return (values[:, None] * n * scale,
                    [(r[:, None] * n + values[:, None] * d.normal) * scale for r, d in zip(rates, directions)])
        if values.shape == (k, 3):
            return values * scale, [r * scale for r in rates]
    raise DisplacementError(f"the displacement gave values of shape {values.shape} for {k} points; "
                            f"expected ({k},) heights or ({k}, 3) offsets")


def evaluate(displacement, points, scale=1.0, heights=False):
    """Call ``displacement`` on ``points``; returns (k, 3) float64 object-space offsets
    (heights are turned into offsets along the normal), times ``scale``; with ``heights``,
    (offsets, the (k,) heights times ``scale``, or None for a source of offsets).

    Raises DisplacementError when the source answers with values of another shape. Values
    that are not finite are kept (the caller counts and refuses them).
    """
    out = np.asarray(displacement(points), dtype=np.float64)
    k = len(points)
    if out.ndim == 0:
        out = np.full(k, float(out))
    with np.errstate(invalid="ignore", over="ignore"):
        if out.shape == (k,):
            offsets = out[:, None] * points.normal * scale
            return (offsets, out * scale) if heights else offsets
        if out.shape == (k, 3):
            return (out * scale, None) if heights else out * scale
    raise DisplacementError(f"the displacement gave values of shape {out.shape} for {k} points; "
                            f"expected ({k},) heights or ({k}, 3) offsets")


class PointFunction:
    """A displacement source from a plain function ``fn(P, N, u, v)`` of (k, 3), (k, 3), (k,)
    and (k,) float64 arrays (positions, unit normals, u, v), returning heights or offsets
    (``precision``: 'float64' for numpy code, see :class:`Displacement`)."""

    def __init__(self, fn, thread_safe=True, precision="float64"):
        self.fn = fn
        self.thread_safe = thread_safe
        self.precision = precision

    def __call__(self, points):
        return self.fn(points.position, points.normal, points.uv[:, 0], points.uv[:, 1])


def prepare(displacement):
    """Call the source's optional ``prepare()``."""
    method = getattr(displacement, "prepare", None)
    if method is not None:
        method()


def release(displacement):
    """Call the source's optional ``release()``."""
    method = getattr(displacement, "release", None)
    if method is not None:
        method()


def source_warnings(displacement):
    """The source's optional ``warnings``: a list of str (empty when it has none)."""
    return [str(w) for w in getattr(displacement, "warnings", None) or ()]


def is_thread_safe(displacement):
    """Whether worker threads may call the source (sources say so with ``thread_safe``)."""
    return bool(getattr(displacement, "thread_safe", True))


def is_exclusive(displacement):
    """Whether the source must run with no worker thread working (``exclusive``)."""
    return bool(getattr(displacement, "exclusive", False))
