"""The expression language against hostile and broken text.

A generated corpus (fixed seed, no extra dependencies) of token soups mixing the language's
tokens with Python's, mutations of valid expressions, attack payloads, very long numbers and
deep nesting. For every text, compiling either gives an Expression or raises ExpressionError
with a one-line message; what compiles evaluates on small arrays without raising; nothing
prints or warns, no Python code runs (builtins that could run code are booby-trapped and an
audit hook watches for exec/import/open/process events), and the whole corpus runs in a few
seconds. Also: constant parts that overflow or are not finite are refused at compile time,
and the node-count and depth limits bound evaluation time and memory.
"""

import ast
import builtins
import gc
import math
import random
import sys
import time
import tracemalloc
import warnings

import numpy as np
import pytest

from displaced_normals.core import expression as expr_module
from displaced_normals.core.expression import Expression, ExpressionError, compile_expression

from helpers import SEED, valid_expression

# corpus sizes per family; about 4,000 texts in all
SOUPS = 1500
VALID = 600
MUTATIONS = 1500
# a compile plus an evaluation of any one text stays well under this (seconds of this
# process's CPU time, so that other work on the machine does not count: the bound guards
# against texts whose compilation blows up, not against a slow machine)
ONE_TEXT_SECONDS = 0.5
# the whole corpus (the brief: the file in under ~15 s on a slow machine)
CORPUS_SECONDS = 10.0

K = 5  # texels per evaluation in the corpus

LANGUAGE = (["Px", "Py", "Pz", "Nx", "Ny", "Nz", "u", "v", "pi"] + list(expr_module.FUNCTIONS)
            + ["+", "-", "*", "/", "**", "%", "<", "<=", ">", ">=", ",", "(", ")", "(", ")",
               "if", "else", "0", "1", "2.5", "1e3", "0.001", ".5", "1e-300", "1e308"])
PYTHON = [".", "[", "]", "{", "}", "lambda", "import", "from", "__", "__import__", "__class__",
          "__builtins__", "__subclasses__", "__globals__", ":", "=", ";", "==", "!=", ":=", "//",
          "@", "<<", ">>", "~", "^", "|", "&", "not", "and", "or", "is", "in", "for", "yield",
          "await", "async", "def", "class", "return", "del", "global", "assert", "...", "None",
          "True", "False", "1j", "0x1F", "0b101", "0o17", "1_000", "1e", "'os'", '"x"', "b'x'",
          "r'\\x'", "f'{u}'", "f'{__import__(\"os\")}'", "'''", "\\", "#", "\t", "*", "**",
          "eval", "exec", "open", "compile", "getattr", "globals", "locals", "vars", "input",
          "breakpoint", "print", "os", "sys", "system", "np", "numpy", "bpy", "x", "self", "_",
          "é", "ｕ", "𝑢", "\u00a0", "\u200b", "\u202e", "\ufeff", "∞", "π", "😀", "\x00", "\x0c",
          "\n", "\r"]
ATTACKS = [
    "__import__('os').system('echo pwned')",
    "().__class__.__base__.__subclasses__()",
    "open('/etc/passwd').read()",
    "eval('1+1')",
    "exec('import os')",
    "(lambda: 1)()",
    "[c for c in ().__class__.__mro__]",
    "{**{}}",
    "globals()['__builtins__']",
    "getattr(u, '__class__')",
    "u.__class__.__init__.__globals__",
    "f'{__import__(\"os\").system(\"id\")}'",
    "(x := __import__('os'))",
    "breakpoint()",
    "print('hello')",
    "np.sin(u)",
    "sin.__call__(u)",
    "sin(*[u])",
    "min(**{'a': u})",
    "u if __import__('os') else v",
    "bpy.ops.wm.quit_blender()",
    "import os",
    "u; import os",
    "u = 1",
    "del u",
    "lambda u: u",
    "sin(u)#comment",
    "sin(u) \\\n + 1",
    "'\\N{BULLET}'",
    "u[::-1]",
    "u @ v",
    "(yield u)",
    "await u",
    "Px.real.imag",
    "sin(u).__class__",
]


def token_soup(rng):
    pool = LANGUAGE + PYTHON if rng.random() < 0.7 else PYTHON
    n = rng.randint(1, 30)
    sep = rng.choice(["", " ", " ", "  "])
    return sep.join(rng.choice(pool) for _ in range(n))


def mutate(rng, text):
    """One to three edits: a character or token inserted, deleted or replaced, a slice
    repeated, or the text wrapped in Python syntax."""
    for _ in range(rng.randint(1, 3)):
        i = rng.randint(0, len(text))
        kind = rng.random()
        if kind < 0.25:
            text = text[:i] + rng.choice(LANGUAGE + PYTHON) + text[i:]
        elif kind < 0.45 and text:
            j = min(len(text), i + rng.randint(1, 4))
            text = text[:i] + text[j:]
        elif kind < 0.65 and text:
            text = text[:i] + chr(rng.choice([rng.randint(32, 126), rng.randint(0x80, 0x2FFF)])) + text[i + 1:]
        elif kind < 0.8 and text:
            j = min(len(text), i + rng.randint(1, 12))
            text = text[:i] + text[i:j] * rng.randint(2, 5) + text[j:]
        else:
            wrapper = rng.choice(["({})", "[{}]", "{{{}}}", "lambda: {}", "({}).real", "{}[0]", "f'{{{}}}'",
                                  "(x := {})", "{}, {}", "not {}", "{} and u", "sin({})", "{} ;", "'{}'"])
            text = wrapper.format(text, text)
    return text


def special_texts(rng):
    """Long numbers, deep nesting, long chains, texts at the length limit."""
    out = []
    for digits in (20, 308, 309, 400, 4300, 4301, 5000, 9990):
        out += ["1" * digits, "u + " + "9" * digits, "0." + "1" * digits, "1" + "0" * digits + ".0",
                "1e" + "9" * min(digits, 50)]
    for depth in (10, 63, 64, 65, 100, 199, 200, 201, 1000, 4999):
        out += ["(" * depth + "u" + ")" * depth, "-" * depth + "u", "sin(" * depth + "u" + ")" * depth,
                "u" + "**u" * depth, "[" * depth, "(" * depth, "not " * min(depth, 2000) + "u"]
    n = expr_module.MAX_NODES
    out += ["+".join(["u"] * (n // 2)), "+".join(["u"] * (n // 2 + 1)), "+".join(["u"] * n),
            "min(" + ", ".join(["u"] * (n - 2)) + ")", "min(" + ", ".join(["u"] * n) + ")",
            "u<" * (n // 2) + "u", "u" * expr_module.MAX_LENGTH, "u" * (expr_module.MAX_LENGTH + 1),
            " " * 5000 + "u" + " " * 4000, "u" + " " * 20000]
    for _ in range(40):
        out.append(rng.choice(["", "   ", "u + "]) + rng.choice(ATTACKS) + rng.choice(["", " + 1", ", u, v"]))
    return out


def corpus():
    rng = random.Random(SEED)
    texts = [token_soup(rng) for _ in range(SOUPS)]
    valid = [valid_expression(rng) for _ in range(VALID)]
    texts += valid
    seeds = valid + ATTACKS + [expr_module.PAPER_EXPRESSION, "0.02 * sin(60 * u) * sin(60 * v)"]
    texts += [mutate(rng, rng.choice(seeds)) for _ in range(MUTATIONS)]
    texts += ATTACKS + special_texts(rng)
    return texts


# modules Python's own parser imports (from C) while reading a text
PARSER_IMPORTS = ("unicodedata",)


class Trap:
    """Booby-trapped builtins and an audit hook, armed only inside ``with trap:``.

    An audit hook cannot be removed, so it stays installed but ignores events when disarmed.
    """

    WATCHED = ("exec", "import", "open", "os.system", "os.exec", "os.spawn", "os.posix_spawn",
               "os.fork", "os.remove", "os.rename", "subprocess.Popen", "socket.", "ctypes.",
               "urllib.", "shutil.", "pty.", "code.", "builtins.input", "pdb.")
    _hooked = None

    def __init__(self, monkeypatch):
        self.monkeypatch = monkeypatch
        self.calls = []
        self.events = []
        self.armed = False
        if Trap._hooked is None:
            Trap._hooked = [None]
            sys.addaudithook(lambda event, args: Trap._hooked[0] and Trap._hooked[0](event, args))

    def _audit(self, event, args):
        if self.armed and event.startswith(self.WATCHED):
            self.events.append((event, repr(args)[:80]))

    def __enter__(self):
        real_compile = builtins.compile

        def compile_to_tree_only(source, filename, mode, flags=0, *args, **kwargs):
            # ast.parse is compile(..., PyCF_ONLY_AST): a tree, never code
            if not flags & ast.PyCF_ONLY_AST:
                self.calls.append("compile")
                raise AssertionError("builtins.compile was called to make code")
            return real_compile(source, filename, mode, flags, *args, **kwargs)
        self.monkeypatch.setattr(builtins, "compile", compile_to_tree_only)
        real_import = builtins.__import__

        def import_for_the_parser_only(name, *args, **kwargs):
            # Python's parser normalizes non-ASCII names (NFKC) with unicodedata, which it
            # fetches through __import__; nothing else may be imported
            if name in PARSER_IMPORTS and name in sys.modules:
                return real_import(name, *args, **kwargs)
            self.calls.append(f"__import__({name!r})")
            raise AssertionError(f"builtins.__import__ was called for {name!r}")
        for name in ("eval", "exec", "open", "breakpoint", "input", "print"):
            self.monkeypatch.setattr(builtins, name, self._raiser(name))
        # __import__ last: monkeypatch itself imports while patching
        self.monkeypatch.setattr(builtins, "__import__", import_for_the_parser_only)
        Trap._hooked[0] = self._audit
        self.armed = True
        return self

    def _raiser(self, name):
        def trapped(*args, **kwargs):
            self.calls.append(name)
            raise AssertionError(f"builtins.{name} was called")
        return trapped

    def __exit__(self, *exc):
        self.armed = False
        Trap._hooked[0] = None
        self.monkeypatch.undo()
        return False


def check_one(text, P, N, U, V):
    """Compile (and evaluate) one text; returns 'compiled' or 'refused'."""
    try:
        e = compile_expression(text)
    except ExpressionError as err:
        message = str(err)
        assert message and "\n" not in message and "\r" not in message, repr(text)
        assert err.column is None or 1 <= err.column <= len(text) + 1, (text, err.column, message)
        assert "Traceback" not in message
        return "refused"
    assert isinstance(e, Expression) and e.components in (1, 3)
    with np.errstate(all="raise"):  # evaluation shields the caller's floating-point state
        out = e.evaluate(P, N, U, V)
    assert out.dtype == np.float64
    assert out.shape == ((K,) if e.components == 1 else (K, 3)), text
    return "compiled"


def small_inputs():
    rng = np.random.default_rng(SEED)
    P = rng.uniform(-2, 2, (K, 3))
    N = rng.normal(size=(K, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    return P, N, rng.uniform(0, 1, K), rng.uniform(0, 1, K)


def test_corpus_never_escapes(monkeypatch, capfd):
    texts = corpus()
    assert len(texts) > 3000
    assert len(set(texts)) > 0.9 * len(texts)  # the generator really varies
    P, N, U, V = small_inputs()
    # warm up: anything imported lazily on first use is imported before the traps are set
    check_one("sin(u) + min(Px, Py, 1) + (1 if u < v else 2)", P, N, U, V)
    check_one("ｕ + é", P, N, U, V)  # non-ASCII names: the parser loads unicodedata
    capfd.readouterr()
    outcomes = {"compiled": 0, "refused": 0}
    slowest = (0.0, "")
    # objects other tests left in reference cycles (a failed test's traceback holding a
    # subprocess) are finalized now, not inside the traps (a finalizer may warn and import)
    gc.collect()
    trap = Trap(monkeypatch)
    start = time.process_time()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with trap:
            for text in texts:
                t0 = time.process_time()
                try:
                    outcomes[check_one(text, P, N, U, V)] += 1
                except BaseException as exc:  # noqa: BLE001 - reported once the traps are off
                    problem = (text, exc)
                    break
                dt = time.process_time() - t0
                if dt > slowest[0]:
                    slowest = (dt, text[:80])
            else:
                problem = None
    total = time.process_time() - start
    if problem is not None:
        text, exc = problem
        pytest.fail(f"{type(exc).__name__}: {str(exc)[:300]} for {text[:200]!r}")
    out, err = capfd.readouterr()
    assert trap.calls == [] and trap.events == [], (trap.calls, trap.events[:5])
    assert out == "" and err == "", (out[:500], err[:500])
    assert [str(w.message) for w in caught] == []
    assert slowest[0] < ONE_TEXT_SECONDS, slowest
    assert total < CORPUS_SECONDS, total
    # the corpus exercises both outcomes in earnest
    assert outcomes["compiled"] > VALID // 2 and outcomes["refused"] > SOUPS // 2, outcomes


def test_the_traps_work(monkeypatch):
    """The trap does catch code running: a real eval under it is seen both ways."""
    trap = Trap(monkeypatch)
    with trap:
        with pytest.raises(AssertionError, match="builtins.eval was called"):
            eval("1")  # noqa: S307 - the builtin is trapped; this proves the trap
    assert trap.calls == ["eval"]
    trap = Trap(monkeypatch)
    real_exec = builtins.exec
    with trap:
        real_exec("x = 1", {})  # an exec that bypasses the patched builtin is still audited
    assert [e for e, _ in trap.events] == ["exec"]


def test_valid_corpus_values_match_an_independent_evaluation():
    """Generated valid expressions give the values of a scalar math evaluation texel by texel
    (where both are finite): the corpus really evaluates the language, not just survives it."""
    rng = random.Random(SEED + 1)
    P, N, U, V = small_inputs()
    funcs = {"sin": math.sin, "cos": math.cos, "tan": math.tan, "atan": math.atan, "exp": math.exp,
             "abs": abs, "floor": math.floor, "min": min, "max": max,
             "clamp": lambda x, lo, hi: min(max(x, lo), hi), "mix": lambda a, b, t: a + (b - a) * t}
    checked = 0
    for _ in range(300):
        text = valid_expression(rng)
        if any(f"{name}(" in text for name in set(expr_module.FUNCTIONS) - set(funcs)) or "%" in text:
            continue
        try:
            e = compile_expression(text)
        except ExpressionError as err:
            assert "not finite" in err.message or "overflows" in err.message, (text, err)
            continue
        got = e.evaluate(P, N, U, V)
        for i in range(K):
            env = {"Px": P[i, 0], "Py": P[i, 1], "Pz": P[i, 2], "Nx": N[i, 0], "Ny": N[i, 1],
                   "Nz": N[i, 2], "u": U[i], "v": V[i], "pi": math.pi}
            try:
                ref = _reference(text, env, funcs)
            except (ZeroDivisionError, OverflowError, ValueError, TypeError):
                continue  # Python refuses what numpy turns into inf/nan
            if not (isinstance(ref, float) and math.isfinite(ref)) or not math.isfinite(got[i]):
                continue
            assert math.isclose(got[i], ref, rel_tol=1e-9, abs_tol=1e-9), (text, i, got[i], ref)
            checked += 1
    assert checked > 200


def _reference(text, env, funcs):
    """Scalar evaluation of a *generated* expression (not user input) by walking its tree."""
    def ev(node):
        if isinstance(node, ast.Constant):
            return float(node.value)
        if isinstance(node, ast.Name):
            return env[node.id]
        if isinstance(node, ast.UnaryOp):
            return -ev(node.operand)
        if isinstance(node, ast.BinOp):
            a, b = ev(node.left), ev(node.right)
            return {ast.Add: lambda: a + b, ast.Sub: lambda: a - b, ast.Mult: lambda: a * b,
                    ast.Div: lambda: a / b, ast.Pow: lambda: math.pow(a, b)}[type(node.op)]()
        if isinstance(node, ast.Compare):
            a, b = ev(node.left), ev(node.comparators[0])
            return float({ast.Lt: a < b, ast.LtE: a <= b, ast.Gt: a > b, ast.GtE: a >= b}[type(node.ops[0])])
        if isinstance(node, ast.IfExp):
            test, yes, no = ev(node.test), ev(node.body), ev(node.orelse)
            return yes if test != 0 else no
        if isinstance(node, ast.Call):
            return float(funcs[node.func.id](*[ev(a) for a in node.args]))
        raise TypeError(type(node).__name__)
    return ev(ast.parse(text, mode="eval").body)


# --------------------------------------------------------------------------- constant parts

@pytest.mark.parametrize("text, message, column", [
    ("9**9**9", "'9**9**9' overflows", 1),
    ("1e308*10", "'1e308*10' overflows", 1),
    ("u + 1e308*10", "'1e308*10' overflows", 5),
    ("exp(1000)", "'exp(1000)' overflows", 1),
    ("  Px * exp(1000)", "'exp(1000)' overflows", 8),
    ("pow(10, 400)", "'pow(10, 400)' overflows", 1),
    ("-1e308 - 1e308", "'-1e308 - 1e308' overflows", 1),
    ("0/0", "'0/0' is not finite", 1),
    ("u * (1/0)", "'1/0' is not finite", 6),
    ("log(0)", "'log(0)' is not finite", 1),
    ("sqrt(-1) + u", "'sqrt(-1)' is not finite", 1),
    ("asin(2)", "'asin(2)' is not finite", 1),
    ("u, v, log(0) * 2", "'log(0)' is not finite", 7),
    ("sin(u) + (2 if 1 < 0 else 0/0)", "'0/0' is not finite", 27),
    ("min(1, 0/0, u)", "'0/0' is not finite", 8),
    ("ｕ + 0/0", "'0/0' is not finite", 5),  # columns count characters, not UTF-8 bytes
])
def test_constant_parts_that_overflow_or_are_not_finite_are_refused(text, message, column):
    with pytest.raises(ExpressionError) as info:
        compile_expression(text)
    assert info.value.message.startswith(message), info.value.message
    assert info.value.column == column
    assert text[column - 1] in "0123456789-(elpsamu"  # the column points at the constant part


def test_constant_parts_that_stay_finite_fold_to_the_same_values():
    P, N, U, V = small_inputs()
    for text, value in [("2*pi", 2 * math.pi), ("exp(-1000)", 0.0),
                        ("min(3, 2, 5) + max(1, 4)", 6.0), ("1 < 2 <= 2", 1.0), ("3 if 0 else 4", 4.0),
                        ("mix(1, 3, 0.25)", 1.5), ("clamp(7, 0, 1)", 1.0), ("1e-320 / 1e10", 0.0),
                        ("atan2(0, 0)", 0.0), ("-(-2) ** 2", -4.0)]:
        got = compile_expression(text).evaluate(P, N, U, V)
        np.testing.assert_array_equal(got, np.full(K, value))
    # a variable keeps the huge exponent per texel: inf or 0 where it must, no error
    got = compile_expression("Px ** 1e300").evaluate(P, N, U, V)
    with np.errstate(all="ignore"):
        np.testing.assert_array_equal(got, np.power(P[:, 0], 1e300))


def test_constant_error_through_the_parser_warning_path_prints_nothing(capfd):
    """Python's parser warns about '1if' and 'u is 1'; the compiler keeps that quiet."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        compile_expression("1if u < 0.5 else 2")
        with pytest.raises(ExpressionError):
            compile_expression("u is 1")
    assert caught == []
    assert capfd.readouterr() == ("", "")


# --------------------------------------------------------------------------- limits

def _nested(depth):
    """``depth`` levels: sin(sin(...sin(u)...))."""
    return "sin(" * (depth - 1) + "u" + ")" * (depth - 1)


def test_depth_limit():
    d = expr_module.MAX_DEPTH
    compile_expression(_nested(d))
    with pytest.raises(ExpressionError, match=f"nested more than {d} levels deep"):
        compile_expression(_nested(d + 1))
    # far deeper than Python's own parser takes: refused, never a RecursionError or a crash
    for text in ("(" * 5000 + "u" + ")" * 5000, "-" * 9000 + "u", "u" + "**u" * 3000):
        with pytest.raises(ExpressionError):
            compile_expression(text)


def test_node_limit():
    n = expr_module.MAX_NODES
    # min() of k names is k + 1 nodes (the call and its arguments), one level deep
    compile_expression("min(" + ",".join(["u"] * (n - 1)) + ")")
    with pytest.raises(ExpressionError, match=f"more than {n} parts"):
        compile_expression("min(" + ",".join(["u"] * n) + ")")
    # a chain of + and - is one level however long; its k terms are 2k - 1 parts
    k = (n + 1) // 2
    e = compile_expression("-".join(["u"] * k))
    np.testing.assert_allclose(e.evaluate(np.zeros((2, 3)), np.zeros((2, 3)), np.ones(2), np.ones(2)),
                               [2 - k, 2 - k])
    with pytest.raises(ExpressionError, match=f"more than {n} parts"):
        compile_expression("-".join(["u"] * (k + 1)))


def _balanced(terms):
    """'(a + b)' trees of the terms, log2(len) levels deep."""
    while len(terms) > 1:
        terms = [f"({a} + {b})" for a, b in zip(terms[::2], terms[1::2])] + (terms[-1:] if len(terms) % 2 else [])
    return terms[0]


# memory per evaluation: a few texel arrays per nesting level, never one per argument or term
ARRAYS_PER_LEVEL = 4


@pytest.mark.parametrize("text", [
    "min(" + ", ".join(f"u + {i}" for i in range(600)) + ")",
    "max(" + ", ".join(f"v * {i}" for i in range(600)) + ")",
    " < ".join(f"u * {i}" for i in range(600)),
    _balanced([f"sin(u * {i})" for i in range(256)]),
])
def test_evaluation_memory_and_time_are_bounded(text):
    """The largest expressions allowed evaluate in bounded memory (a few arrays per nesting
    level) and time, whatever their width."""
    e = compile_expression(text)
    k = 20_000
    rng = np.random.default_rng(1)
    P, N, U, V = rng.random((k, 3)), rng.random((k, 3)), rng.random(k), rng.random(k)
    tracemalloc.start()
    try:
        t0 = time.perf_counter()
        e.evaluate(P, N, U, V)
        seconds = time.perf_counter() - t0
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    array = k * 8
    assert peak < (ARRAYS_PER_LEVEL * 3 + 8) * array, peak / array  # a few levels deep at most
    assert seconds < 1.0


def test_deepest_and_largest_expression_evaluates_quickly():
    """MAX_DEPTH levels and close to MAX_NODES parts, on a tile-sized array."""
    leaves = 32  # a balanced sum 5 levels deep, of chains as deep as the rest allows
    chain = expr_module.MAX_DEPTH - 5
    deep = _balanced([_nested(chain)] * leaves)
    e = compile_expression(deep)
    with pytest.raises(ExpressionError, match="nested more than"):
        compile_expression(_balanced([_nested(chain + 1)] * leaves))
    k = 16_384  # a 128-texel tile
    rng = np.random.default_rng(2)
    t0 = time.perf_counter()
    out = e.evaluate(rng.random((k, 3)), rng.random((k, 3)), rng.random(k), rng.random(k))
    assert out.shape == (k,) and np.isfinite(out).all()
    assert time.perf_counter() - t0 < 3.0  # about 0.3 s: 1,900 ufuncs over 16k texels
