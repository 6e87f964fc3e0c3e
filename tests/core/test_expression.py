"""The displacement expression language: values against numpy/math, the paper's function,
height vs offset, error messages and columns, and that no expression can run code."""

import math
import os

import numpy as np
import pytest

from displaced_normals.core import expression as expr_module
from displaced_normals.core.expression import ExpressionError, compile_expression
from displaced_normals.core.noise import scalar_noise
from displaced_normals.core.pipeline import BakeSettings, DisplacementError, bake

from analytic import plane_mesh

# the numpy path, whatever ran before (conftest.bake_path; tests/core/test_accel.py compares the compiled
# one with it); a test that bakes says so
pytestmark = pytest.mark.bake_path("numpy", baked=False)

# numpy ufuncs and math agree to a few ulps; the compiled tree applies the same ufuncs
VALUE_RTOL = 1e-13
VALUE_ATOL = 1e-15

rng = np.random.default_rng(2024)
K = 200
P = rng.uniform(-2, 2, (K, 3))
N = rng.normal(size=(K, 3))
N /= np.linalg.norm(N, axis=1, keepdims=True)
U = rng.uniform(0, 1, K)
V = rng.uniform(0, 1, K)
ENV = {"Px": P[:, 0], "Py": P[:, 1], "Pz": P[:, 2], "Nx": N[:, 0], "Ny": N[:, 1], "Nz": N[:, 2],
       "u": U, "v": V}


def evaluate(text):
    return compile_expression(text).evaluate(P, N, U, V)


def per_texel(fn, *names):
    """Apply a scalar math function texel by texel: an independent reference."""
    return np.array([fn(*(ENV[n][i] for n in names)) for i in range(K)])


# --------------------------------------------------------------------------- values

@pytest.mark.parametrize("text,reference", [
    ("sin(Px)", lambda: per_texel(math.sin, "Px")),
    ("cos(Py)", lambda: per_texel(math.cos, "Py")),
    ("tan(u)", lambda: per_texel(math.tan, "u")),
    ("asin(Nx)", lambda: per_texel(math.asin, "Nx")),
    ("acos(Ny)", lambda: per_texel(math.acos, "Ny")),
    ("atan(Pz)", lambda: per_texel(math.atan, "Pz")),
    ("atan2(Py, Px)", lambda: per_texel(math.atan2, "Py", "Px")),
    ("sqrt(u)", lambda: per_texel(math.sqrt, "u")),
    ("exp(Px)", lambda: per_texel(math.exp, "Px")),
    ("log(v)", lambda: per_texel(math.log, "v")),
    ("abs(Pz)", lambda: per_texel(abs, "Pz")),
    ("floor(Px)", lambda: per_texel(math.floor, "Px")),
    ("min(Px, Py)", lambda: per_texel(min, "Px", "Py")),
    ("min(Px, Py, Pz, u)", lambda: per_texel(min, "Px", "Py", "Pz", "u")),
    ("max(Px, Py)", lambda: per_texel(max, "Px", "Py")),
    ("max(Px, Py, Pz, -u)", lambda: per_texel(lambda a, b, c, d: max(a, b, c, -d), "Px", "Py", "Pz", "u")),
    ("clamp(Px, -0.5, 0.7)", lambda: per_texel(lambda x: min(max(x, -0.5), 0.7), "Px")),
    ("mix(Px, Py, u)", lambda: per_texel(lambda a, b, t: a * (1 - t) + b * t, "Px", "Py", "u")),
    ("pow(u, 2.5)", lambda: per_texel(lambda x: x ** 2.5, "u")),
    ("pow(Px, 3)", lambda: per_texel(lambda x: x ** 3, "Px")),
    ("Px + Py * Pz - u / v", lambda: per_texel(lambda a, b, c, d, e: a + b * c - d / e, "Px", "Py", "Pz", "u", "v")),
    ("u ** v", lambda: per_texel(lambda a, b: a ** b, "u", "v")),
    ("Px % 0.3", lambda: per_texel(lambda a: a % 0.3, "Px")),  # Python's sign convention
    ("-Px + +Py", lambda: per_texel(lambda a, b: -a + b, "Px", "Py")),
    ("2 * pi * u", lambda: per_texel(lambda a: 2 * math.pi * a, "u")),
    ("Px < Py", lambda: per_texel(lambda a, b: float(a < b), "Px", "Py")),
    ("Px >= 0", lambda: per_texel(lambda a: float(a >= 0), "Px")),
    ("0.2 < u <= 0.7", lambda: per_texel(lambda a: float(0.2 < a <= 0.7), "u")),
    ("Nx if u > 0.5 else Nz", lambda: per_texel(lambda a, b, c: a if b > 0.5 else c, "Nx", "u", "Nz")),
    # Blender's Noise Texture: core.noise's scalar code run point by point (tests/core/test_noise.py
    # and tests/blender/test_node_twin.py check it against Blender's own)
    ("noise(Px, Py, Pz)", lambda: per_texel(lambda a, b, c: scalar_noise(a, b, c)[0], "Px", "Py", "Pz")),
    ("noise(Px, u, 2, 3.5, 4.5, 0.6, 1.9, 0.4)",
     lambda: per_texel(lambda a, b: scalar_noise(a, b, 2, 3.5, 4.5, 0.6, 1.9, 0.4)[0], "Px", "u")),
])
def test_function_values(text, reference):
    got = evaluate(text)
    assert got.shape == (K,) and got.dtype == np.float64
    np.testing.assert_allclose(got, reference(), rtol=VALUE_RTOL, atol=VALUE_ATOL)


def test_every_whitelisted_function_is_covered_above():
    """Adding a function to the whitelist must come with a value test."""
    tested = {"sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sqrt", "exp", "log", "abs",
              "floor", "min", "max", "clamp", "mix", "pow", "noise"}
    assert set(expr_module.FUNCTIONS) == tested


def test_variables_map_to_the_right_inputs():
    for name, values in ENV.items():
        np.testing.assert_array_equal(evaluate(name), values)
    e = compile_expression("Px * Nz + v")
    assert e.names == {"Px", "Nz", "v"}


def test_bad_values_become_non_finite_without_warnings():
    with np.errstate(all="raise"):  # the evaluator must shield the caller's error state
        got = evaluate("sqrt(-1 - u), log(0 * u), 1 / (u - u)")
    assert np.isnan(got[:, 0]).all()
    assert np.isneginf(got[:, 1]).all()
    assert not np.isfinite(got[:, 2]).any()


PAPER = ("(2*sin(17*Nx) + sin(1*Px) - Nx*sin(600*u*v))/80, "
         "(2*sin(23*Ny) + sin(2*Py) - Ny*sin(600*u*v))/80, "
         "(2*sin(31*Nz) + sin(3*Pz) - Nz*sin(600*u*v))/80")


def test_paper_displacement_function():
    """The function of the paper's Results section, computed directly in numpy."""
    e = compile_expression(PAPER)
    assert e.kind == "offset" and e.components == 3
    got = e.evaluate(P, N, U, V)
    s = np.sin(600 * U * V)
    expected = np.stack([
        (2 * np.sin(17 * N[:, 0]) + np.sin(1 * P[:, 0]) - N[:, 0] * s) / 80,
        (2 * np.sin(23 * N[:, 1]) + np.sin(2 * P[:, 1]) - N[:, 1] * s) / 80,
        (2 * np.sin(31 * N[:, 2]) + np.sin(3 * P[:, 2]) - N[:, 2] * s) / 80], axis=1)
    assert got.shape == (K, 3)
    np.testing.assert_allclose(got, expected, rtol=VALUE_RTOL, atol=VALUE_ATOL)
    # the constant the front ends offer is the same function
    np.testing.assert_array_equal(compile_expression(expr_module.PAPER_EXPRESSION).evaluate(P, N, U, V), got)


# --------------------------------------------------------------------------- kinds

def test_height_and_offset_kinds():
    h = compile_expression("0.1 * sin(u)")
    assert (h.kind, h.components) == ("height", 1)
    assert h.evaluate(P, N, U, V).shape == (K,)
    o = compile_expression("u, v, 1")
    assert (o.kind, o.components) == ("offset", 3)
    got = o.evaluate(P, N, U, V)
    assert got.shape == (K, 3)
    np.testing.assert_array_equal(got, np.stack([U, V, np.ones(K)], axis=1))
    # a constant is broadcast to every texel
    np.testing.assert_array_equal(compile_expression("2.5").evaluate(P, N, U, V), np.full(K, 2.5))


@pytest.mark.bake_path("numpy")
def test_height_bakes_like_the_same_offset_along_the_normal():
    """'h' and 'h*Nx, h*Ny, h*Nz' are the same displacement: identical maps."""
    soup = plane_mesh(4, normals=lambda x, y: np.stack([0.3 * x - 0.1, 0.2 * y, np.ones_like(x)], 1))
    h = "0.03 * sin(9 * u) * cos(7 * v)"
    s = BakeSettings(width=64, height=64, space="OBJECT", margin=0, threads=1, scale=0.7)
    a = bake(soup, compile_expression(h), s).maps["displaced_normal"]
    b = bake(soup, compile_expression(f"({h})*Nx, ({h})*Ny, ({h})*Nz"), s).maps["displaced_normal"]
    flat = bake(soup, compile_expression("0"), s).maps["displaced_normal"]
    assert np.abs(a - flat).max() > 0.01  # the displacement is visible
    np.testing.assert_allclose(a, b, atol=1e-6)


@pytest.mark.bake_path("numpy")
def test_non_finite_expression_is_refused_by_the_bake():
    soup = plane_mesh(2)
    with pytest.raises(DisplacementError, match="not finite"):
        bake(soup, compile_expression("u + 1 / (v - v)"),
             BakeSettings(width=16, height=16, space="OBJECT"))


# --------------------------------------------------------------------------- errors

@pytest.mark.parametrize("text,message,column", [
    ("1+foo", "unknown name 'foo'", 3),
    ("   1+foo", "unknown name 'foo'", 6),
    ("u.real", "attribute access not allowed", 1),
    ("(1).__class__", "attribute access not allowed", 1),
    ("u + Px[0]", "subscripts not allowed", 5),
    ("u[1:2]", "subscripts not allowed", 1),
    ("lambda: 1", "lambdas not allowed", 1),
    ("[x for x in u]", "comprehensions not allowed", 1),
    ("sum(x for x in u)", "unknown function 'sum'", 1),
    ("{x: 1 for x in u}", "comprehensions not allowed", 1),
    ("__class__", "names starting with '__' are not allowed", 1),
    ("u + __builtins__", "names starting with '__' are not allowed", 5),
    ("__import__('os')", "unknown function '__import__'", 1),
    ("eval('1')", "unknown function 'eval'", 1),
    ("open('x')", "unknown function 'open'", 1),
    ("np.sin(u)", "only the listed functions can be called", 1),
    ("(lambda: 1)()", "only the listed functions can be called", 1),
    ("sin(1, 2)", "sin() takes 1 argument, got 2", 1),
    ("u * atan2(u)", "atan2() takes 2 arguments, got 1", 5),
    ("min(1)", "min() takes at least 2 arguments, got 1", 1),
    ("clamp(u, 0)", "clamp() takes 3 arguments, got 2", 1),
    ("sin(x=1)", "sin() takes no keyword arguments", 1),
    ("sin", "'sin' is a function", 1),
    ("1e999", "number too large", 1),
    ("u + 1" + "0" * 400, "number too large", 5),
    ("'text'", "only numbers are allowed", 1),
    ("True", "only numbers are allowed", 1),
    ("1j", "only numbers are allowed", 1),
    ("u == v", "only the comparisons < <= > >= are allowed", 1),
    ("not u", "operator 'not' is not allowed", 1),
    ("u // v", "operator '//' is not allowed", 1),
    ("u and v", "'and'/'or' not allowed", 1),
    ("(x := 1)", "assignments not allowed", 2),
    ("(u, v, (1, 2, 3))", "a group of values is only allowed as the whole expression", 8),
    ("noise(Px, Py)", "noise() takes 3 to 8 arguments, got 2", 1),
    ("noise(Px, Py, Pz, 1, 2, 3, 4, 5, 6)", "noise() takes 3 to 8 arguments, got 9", 1),
    ("noise(Px, Py, Pz, 2 * u)", "noise()'s scale must be a number", 19),
    ("1 + noise(Px, Py, Pz, 5, 2, 0.5, 2, Nx)", "noise()'s distortion must be a number", 37),
])
def test_error_messages_and_columns(text, message, column):
    with pytest.raises(ExpressionError) as info:
        compile_expression(text)
    err = info.value
    assert err.message.startswith(message)
    assert err.column == column
    assert str(err) == f"{err.message} at column {column}"


def test_unknown_name_message_verbatim():
    with pytest.raises(ExpressionError) as info:
        compile_expression("1+foo")
    assert str(info.value) == "unknown name 'foo' at column 3"


@pytest.mark.parametrize("text,message", [
    ("1, 2", "the expression gives 2 values; write one (a height) or three (an x, y, z offset)"),
    ("u, v, 1, 2", "the expression gives 4 values"),
    ("", "the expression is empty"),
    ("   ", "the expression is empty"),
    ("1\n+ 2", "the expression must be on one line"),
    ("1+", "syntax error"),
    ("sin(u", "syntax error: '(' was never closed"),
    ("1 +* 2", "syntax error"),
    ("(" * 300 + "1" + ")" * 300, ""),
])
def test_refused_without_a_useful_column(text, message):
    with pytest.raises(ExpressionError) as info:
        compile_expression(text)
    assert info.value.message.startswith(message)
    # a column, when given, is 1-based and inside the text
    assert info.value.column is None or 1 <= info.value.column <= len(text) + 1


@pytest.mark.parametrize("text,column", [("sin(u", 4), ("  sin(u", 6), ("1 +* 2", 4), ("   1 +* 2", 7)])
def test_syntax_error_column_counts_leading_spaces(text, column):
    with pytest.raises(ExpressionError) as info:
        compile_expression(text)
    assert info.value.column == column
    assert text[column - 1] in "(*"


def test_not_text_and_too_long():
    with pytest.raises(ExpressionError, match="must be text"):
        compile_expression(b"u")
    with pytest.raises(ExpressionError, match="longer than"):
        compile_expression("u+" * expr_module.MAX_LENGTH + "u")
    with pytest.raises(ExpressionError, match="more than"):
        compile_expression("+".join(["u"] * (expr_module.MAX_NODES + 1)))


# --------------------------------------------------------------------------- no code runs

def test_expressions_cannot_run_code(tmp_path):
    """Texts that would create a file if they were eval-ed as Python are refused, and
    nothing is created while compiling or evaluating anything."""
    target = tmp_path / "pwned"
    attempts = [
        f"open({str(target)!r}, 'w')",
        f"__import__('os').system('touch {target}')",
        f"__import__('pathlib').Path({str(target)!r}).touch()",
        f"[c for c in ().__class__.__base__.__subclasses__()] and open({str(target)!r}, 'w')",
        f"(lambda: open({str(target)!r}, 'w'))()",
        f"exec(\"open({str(target)!r}, 'w')\")",
        f"u if open({str(target)!r}, 'w') else v",
        f"sin(open({str(target)!r}, 'w'))",
        f"u, v, open({str(target)!r}, 'w')",
        "breakpoint()",
    ]
    # the first one really is dangerous Python: prove it on a different, throw-away path
    probe = tmp_path / "probe"
    eval(f"open({str(probe)!r}, 'w').close()")  # noqa: S307 - demonstrates the threat
    assert probe.exists()
    for text in attempts:
        with pytest.raises(ExpressionError):
            e = compile_expression(text)
            e.evaluate(P, N, U, V)
        assert not target.exists(), text
    assert sorted(os.listdir(tmp_path)) == ["probe"]


def test_repeated_sub_expressions_are_evaluated_once(monkeypatch):
    """Of the numpy closures (a compiled kernel leaves common sub-expressions to its compiler)."""
    from displaced_normals.core import compiled
    from displaced_normals.core import expression as ex
    calls = []

    def counting_sin(x):
        calls.append(1)
        return np.sin(x)
    monkeypatch.setitem(ex.FUNCTIONS, "sin", (1, 1, counting_sin))
    e = ex.compile_expression("sin(600*u*v) + Nx*sin(600 * u * v), 0, -sin(600*u*v) + sin(u)")
    rng = np.random.default_rng(1)
    P, N = rng.random((50, 3)), rng.random((50, 3))
    u, v = rng.random(50), rng.random(50)
    with compiled.numpy_path():
        out = e.evaluate(P, N, u, v)
    assert len(calls) == 2  # sin(600*u*v) once, sin(u) once
    s = np.sin(600 * u * v)
    np.testing.assert_allclose(out[:, 0], s + N[:, 0] * s, rtol=1e-15)
    np.testing.assert_allclose(out[:, 2], -s + np.sin(u), rtol=1e-15)
    calls.clear()
    with compiled.numpy_path():
        e.evaluate(P, N, u, v)  # the cache lives for one evaluation only
    assert len(calls) == 2
