"""Second-order forward-mode numbers (core/expression/jet.py) against central differences of
the same functions along a curved path: every function and operator of the expression language,
and the vector formulas of the smooth base (Jets of (3, k) values with (k,) ones)."""

import zlib

import numpy as np
import pytest

from displaced_normals.core.expression import compile_expression
from displaced_normals.core.expression.jet import Jet

pytestmark = pytest.mark.bake_path("numpy", baked=False)

EXPRESSIONS = [
    "sin(3*Px)*cos(2*Py) + Pz**2", "0.1*sqrt(Px*Px + Py*Py + 1)", "exp(-Px)*log(2 + Py)", "atan2(Py, Px + 3)",
    "pow(1.5 + 0.2*Px, Py)", "pow(Px, 3) + (2 + 0.3*Py)**Pz", "max(Px, Py)*min(Pz, u)", "Px/(2 + Py) % 0.7",
    "tan(0.3*Px) + asin(0.3*Py) + acos(0.2*Pz) + atan(Px)", "(Px, Py*Pz, sin(u + v))", "Nx*Ny + Nz/(2 + Nx)",
    "abs(Px - 0.1)*u if Py > 0 else v*v", "clamp(Px, -0.2, 0.2) + mix(Px, Py, u)", "floor(3*Px) + 2**Px",
    "-(Px*Py) + 1/(3 + u)", "1 if Px < Py <= Pz else 2*Pz",
]
STEP = 1e-4


def _path(rng, k, width):
    """x(s, t) = x0 + s dx + t dy + (s^2 axx + 2 s t axy + t^2 ayy) / 2: the Jet of its value."""
    x0, dx, dy, axx, axy, ayy = (rng.normal(size=(width, k)) * (0.5 if i == 0 else 1) for i in range(6))

    def at(s, t):
        return x0 + s * dx + t * dy + 0.5 * s * s * axx + s * t * axy + 0.5 * t * t * ayy
    jet = Jet(x0, np.stack([dx, dy], -1), np.stack([axx, axy, ayy], -1))
    return at, jet


def _differences(fn, at):
    """Central differences of fn along the path, and the points where fn is smooth over the
    stencil (no kink or step of min, max, clamp, abs, floor or a comparison within it: where the
    values at the stencil's points all lie within 1e-8 of their second-order Taylor prediction
    from the differences themselves)."""
    h = STEP
    f = {(i, j): fn(at(i * h, j * h)) for i in (-1, 0, 1) for j in (-1, 0, 1)}
    d = ((f[1, 0] - f[-1, 0]) / (2 * h), (f[0, 1] - f[0, -1]) / (2 * h),
         (f[1, 0] - 2 * f[0, 0] + f[-1, 0]) / h ** 2,
         (f[1, 1] - f[1, -1] - f[-1, 1] + f[-1, -1]) / (4 * h * h),
         (f[0, 1] - 2 * f[0, 0] + f[0, -1]) / h ** 2)
    smooth = np.ones(np.shape(f[0, 0]), dtype=bool)
    for (i, j), value in f.items():
        s, t = i * h, j * h
        taylor = f[0, 0] + s * d[0] + t * d[1] + 0.5 * s * s * d[2] + s * t * d[3] + 0.5 * t * t * d[4]
        with np.errstate(invalid="ignore"):
            smooth &= np.abs(value - taylor) <= 1e-8 * (1 + np.abs(f[0, 0]))
    return d, smooth


def _close(jet_parts, differenced, tolerance):
    d, smooth = differenced
    for exact, approx in zip(jet_parts, d):
        ok = smooth & np.isfinite(exact) & np.isfinite(approx)
        assert ok.mean() > 0.8
        error = np.abs(exact[ok] - approx[ok]) / (1 + np.abs(approx[ok]))
        assert error.max() < tolerance


@pytest.mark.parametrize("text", EXPRESSIONS)
def test_second_derivatives_of_an_expression_are_its_differences(text):
    expression = compile_expression(text)
    rng = np.random.default_rng(zlib.crc32(text.encode()))
    k = 200
    at, x = _path(rng, k, 8)
    out = expression.second_derivatives(x[0:3], x[3:6], x[6:8])

    def values(p):
        v = expression.evaluate(p[0:3].T, p[3:6].T, p[6], p[7])
        return np.atleast_2d(v.T)
    differences, smooth = _differences(values, at)
    assert len(out) == expression.components
    for c, jet in enumerate(out):
        first = np.broadcast_to(jet.first, (k, 2))
        second = np.broadcast_to(jet.second if jet.second is not None else 0.0, (k, 3))
        _close([first[:, 0], first[:, 1], second[:, 0], second[:, 1], second[:, 2]],
               ([d[c] for d in differences], smooth[c]), 2e-4)


def test_jets_of_vectors_broadcast_against_jets_of_scalars():
    """A unit normal of the cross product of two (3, k) Jets scaled by a (k,) one."""
    rng = np.random.default_rng(3)
    at_a, a = _path(rng, 100, 3)
    at_b, b = _path(rng, 100, 3)
    at_s, s = _path(rng, 100, 1)

    def cross(p, q):
        return np.stack([p[1] * q[2] - p[2] * q[1], p[2] * q[0] - p[0] * q[2], p[0] * q[1] - p[1] * q[0]])

    def formula(p, q, w):
        g = cross(p, q) * (2 + w[0])
        return g / np.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
    out = formula(a, b, s)
    differenced = _differences(lambda p: formula(*p), lambda s, t: (at_a(s, t), at_b(s, t), at_s(s, t)))
    assert out.value.shape == (3, 100) and out.first.shape == (3, 100, 2) and out.second.shape == (3, 100, 3)
    _close([out.first[..., 0], out.first[..., 1], out.second[..., 0], out.second[..., 1], out.second[..., 2]],
           differenced, 2e-4)


def test_first_order_jets_carry_no_second_derivatives():
    x = Jet(np.array([0.3, 0.5]), np.ones((2, 2)), order=1)
    y = np.sin(x) * x + Jet(np.array([1.0, 2.0]), np.ones((2, 2)), np.ones((2, 3)))
    assert y.order == 1 and y.second is None
    assert np.allclose(y.first[:, 0], np.cos([0.3, 0.5]) * [0.3, 0.5] + np.sin([0.3, 0.5]) + 1)
