"""The displacement expression language.

A Python-like expression over the per-texel names ``Px Py Pz`` (undisplaced object-space
position), ``Nx Ny Nz`` (unit shading normal), ``u v`` (texture coordinates) and the
constant ``pi``. One value is a height along the normal; three comma-separated values are
an object-space offset vector.

The text is parsed with :mod:`ast` and every node is checked against a whitelist; the
checked tree is then compiled into a tree of numpy closures. Nothing is ever ``eval``-ed
as Python, so an expression cannot reach attributes, imports, builtins or any other code.
All arithmetic is float64 numpy; errors from bad values (division by zero, ``sqrt(-1)``)
become non-finite numbers, which the baker refuses and counts.
"""

import ast
import math

import numpy as np

from .errors import BakeError

VARIABLES = ("Px", "Py", "Pz", "Nx", "Ny", "Nz", "u", "v")
CONSTANTS = {"pi": math.pi}
MAX_LENGTH = 10_000
MAX_NODES = 2_000
MAX_DEPTH = 64


class ExpressionError(BakeError, ValueError):
    """An expression that cannot be compiled; ``column`` is 1-based or None."""

    def __init__(self, message, column=None):
        self.message = message
        self.column = column
        super().__init__(f"{message} at column {column}" if column else message)


def _clamp(x, lo, hi):
    return np.minimum(np.maximum(x, lo), hi)


def _mix(a, b, t):
    return a + (b - a) * t


def _variadic(fn):
    def reduce(*args):
        out = args[0]
        for a in args[1:]:
            out = fn(out, a)
        return out
    return reduce


# name -> (minimum arguments, maximum arguments or None for unbounded, implementation)
FUNCTIONS = {
    "sin": (1, 1, np.sin),
    "cos": (1, 1, np.cos),
    "tan": (1, 1, np.tan),
    "asin": (1, 1, np.arcsin),
    "acos": (1, 1, np.arccos),
    "atan": (1, 1, np.arctan),
    "atan2": (2, 2, np.arctan2),
    "sqrt": (1, 1, np.sqrt),
    "exp": (1, 1, np.exp),
    "log": (1, 1, np.log),
    "abs": (1, 1, np.abs),
    "floor": (1, 1, np.floor),
    "min": (2, None, _variadic(np.minimum)),
    "max": (2, None, _variadic(np.maximum)),
    "clamp": (3, 3, _clamp),
    "mix": (3, 3, _mix),
    "pow": (2, 2, np.power),
}

_BINARY = {
    ast.Add: np.add,
    ast.Sub: np.subtract,
    ast.Mult: np.multiply,
    ast.Div: np.divide,
    ast.Pow: np.power,
    ast.Mod: np.mod,
}
_BINARY_TEXT = {ast.FloorDiv: "//", ast.MatMult: "@", ast.LShift: "<<", ast.RShift: ">>",
                ast.BitOr: "|", ast.BitAnd: "&", ast.BitXor: "^"}
_COMPARE = {
    ast.Lt: np.less,
    ast.LtE: np.less_equal,
    ast.Gt: np.greater,
    ast.GtE: np.greater_equal,
}
_DESCRIBE = {
    ast.Attribute: "attribute access", ast.Subscript: "subscripts", ast.Lambda: "lambdas",
    ast.ListComp: "comprehensions", ast.SetComp: "comprehensions", ast.DictComp: "comprehensions",
    ast.GeneratorExp: "comprehensions", ast.List: "lists", ast.Dict: "dictionaries",
    ast.Set: "sets", ast.Starred: "starred arguments", ast.NamedExpr: "assignments",
    ast.JoinedStr: "strings", ast.BoolOp: "'and'/'or'", ast.Await: "await", ast.Yield: "yield",
    ast.YieldFrom: "yield", ast.Slice: "slices",
}


class Expression:
    """A compiled expression.

    Attributes
    ----------
    text : str
    components : int, 1 (height) or 3 (offset)
    names : frozenset of str, the variables it reads
    """

    thread_safe = True

    def __init__(self, text, components, parts, names):
        self.text = text
        self.components = components
        self._parts = parts
        self.names = frozenset(names)

    @property
    def kind(self):
        return "height" if self.components == 1 else "offset"

    def evaluate(self, positions, normals, u, v):
        """Evaluate on ``k`` texels.

        Parameters
        ----------
        positions, normals : (k, 3) float
        u, v : (k,) float

        Returns
        -------
        (k,) float64 heights, or (k, 3) float64 offsets
        """
        positions = np.asarray(positions, dtype=np.float64)
        normals = np.asarray(normals, dtype=np.float64)
        k = positions.shape[0]
        env = {"Px": positions[:, 0], "Py": positions[:, 1], "Pz": positions[:, 2],
               "Nx": normals[:, 0], "Ny": normals[:, 1], "Nz": normals[:, 2],
               "u": np.asarray(u, dtype=np.float64), "v": np.asarray(v, dtype=np.float64)}
        with np.errstate(all="ignore"):
            values = [np.broadcast_to(np.asarray(p(env), dtype=np.float64), (k,)) for p in self._parts]
        if self.components == 1:
            return np.array(values[0], dtype=np.float64)
        return np.stack(values, axis=1)

    __call__ = evaluate


def compile_expression(text):
    """Parse, check and compile ``text``; raise :class:`ExpressionError` when it is not valid."""
    if not isinstance(text, str):
        raise ExpressionError("the expression must be text")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"the expression is longer than {MAX_LENGTH} characters")
    if not text.strip():
        raise ExpressionError("the expression is empty")
    if "\n" in text.strip() or "\r" in text:
        raise ExpressionError("the expression must be on one line")
    offset = len(text) - len(text.lstrip())
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        msg = (exc.msg or "invalid syntax").split(" (")[0]
        # exc.offset is 1-based in the stripped text, or 0/None when Python gives no position
        raise ExpressionError(f"syntax error: {msg}", exc.offset + offset if exc.offset else None) from None
    except (ValueError, RecursionError, MemoryError, OverflowError) as exc:
        raise ExpressionError(f"the expression cannot be read: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    compiler = _Compiler(offset)
    body = tree.body
    try:
        if isinstance(body, ast.Tuple):
            elements = body.elts
            if len(elements) not in (1, 3):
                raise ExpressionError(
                    f"the expression gives {len(elements)} values; write one (a height) "
                    "or three (an x, y, z offset)")
            parts = [compiler.compile(e, 1) for e in elements]
        else:
            parts = [compiler.compile(body, 1)]
    except RecursionError:
        raise ExpressionError("the expression is nested too deeply") from None
    return Expression(text, len(parts), parts, compiler.names)


class _Compiler:
    def __init__(self, offset):
        self.offset = offset
        self.nodes = 0
        self.names = set()

    def column(self, node):
        col = getattr(node, "col_offset", None)
        return None if col is None else col + 1 + self.offset

    def fail(self, node, message):
        raise ExpressionError(message, self.column(node))

    def compile(self, node, depth):
        self.nodes += 1
        if self.nodes > MAX_NODES:
            self.fail(node, f"the expression has more than {MAX_NODES} parts")
        if depth > MAX_DEPTH:
            self.fail(node, f"the expression is nested more than {MAX_DEPTH} levels deep")
        d = depth + 1
        if isinstance(node, ast.Constant):
            value = node.value
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                self.fail(node, f"only numbers are allowed, not {type(value).__name__} {value!r:.20}")
            try:
                number = float(value)
            except OverflowError:
                number = math.inf
            if not math.isfinite(number):
                self.fail(node, "number too large")
            return lambda env: number
        if isinstance(node, ast.Name):
            name = node.id
            if name.startswith("__"):
                self.fail(node, f"names starting with '__' are not allowed: '{name}'")
            if name in VARIABLES:
                self.names.add(name)
                return lambda env: env[name]
            if name in CONSTANTS:
                value = CONSTANTS[name]
                return lambda env: value
            if name in FUNCTIONS:
                self.fail(node, f"'{name}' is a function: call it as {name}(...)")
            self.fail(node, f"unknown name '{name}'")
        if isinstance(node, ast.UnaryOp):
            operand = self.compile(node.operand, d)
            if isinstance(node.op, ast.USub):
                return lambda env: np.negative(operand(env))
            if isinstance(node.op, ast.UAdd):
                return operand
            self.fail(node, f"operator '{'not' if isinstance(node.op, ast.Not) else '~'}' is not allowed")
        if isinstance(node, ast.BinOp):
            op = _BINARY.get(type(node.op))
            if op is None:
                self.fail(node, f"operator '{_BINARY_TEXT.get(type(node.op), '?')}' is not allowed")
            left = self.compile(node.left, d)
            right = self.compile(node.right, d)
            return lambda env: op(left(env), right(env))
        if isinstance(node, ast.Compare):
            ops = []
            for o in node.ops:
                fn = _COMPARE.get(type(o))
                if fn is None:
                    self.fail(node, "only the comparisons < <= > >= are allowed")
                ops.append(fn)
            terms = [self.compile(node.left, d)] + [self.compile(c, d) for c in node.comparators]

            def compare(env):
                values = [t(env) for t in terms]
                out = ops[0](values[0], values[1])
                for i in range(1, len(ops)):
                    out = out & ops[i](values[i], values[i + 1])
                return np.asarray(out, dtype=np.float64)
            return compare
        if isinstance(node, ast.IfExp):
            test = self.compile(node.test, d)
            yes = self.compile(node.body, d)
            no = self.compile(node.orelse, d)
            return lambda env: np.where(np.asarray(test(env)) != 0, yes(env), no(env))
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name):
                self.fail(node, "only the listed functions can be called")
            name = node.func.id
            if name not in FUNCTIONS:
                self.fail(node, f"unknown function '{name}'")
            if node.keywords:
                self.fail(node, f"{name}() takes no keyword arguments")
            lo, hi, fn = FUNCTIONS[name]
            n = len(node.args)
            if n < lo or (hi is not None and n > hi):
                want = f"{lo}" if lo == hi else (f"at least {lo}" if hi is None else f"{lo} to {hi}")
                self.fail(node, f"{name}() takes {want} argument{'s' if want != '1' else ''}, got {n}")
            args = [self.compile(a, d) for a in node.args]
            return lambda env: fn(*[a(env) for a in args])
        if isinstance(node, ast.Tuple):
            self.fail(node, "a group of values is only allowed as the whole expression")
        what = _DESCRIBE.get(type(node), type(node).__name__)
        self.fail(node, f"{what} not allowed")


# The displacement of the paper's benchmark, with its sin(600uv) read as sin(600*u*v).
PAPER_EXPRESSION = ("(2*sin(17*Nx) + sin(1*Px) - Nx*sin(600*u*v))/80, "
                    "(2*sin(23*Ny) + sin(2*Py) - Ny*sin(600*u*v))/80, "
                    "(2*sin(31*Nz) + sin(3*Pz) - Nz*sin(600*u*v))/80")
