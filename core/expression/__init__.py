"""The displacement expression language.

A Python-like expression over the per-texel names ``Px Py Pz`` (undisplaced object-space
position), ``Nx Ny Nz`` (unit shading normal), ``u v`` (texture coordinates) and the
constant ``pi``. One value is a height along the normal; three comma-separated values are
an object-space offset vector.

The text is parsed with :mod:`ast` and every node is checked against a whitelist; the
checked tree is then compiled into a tree of numpy closures. Nothing of the user's text is
ever ``eval``-ed as Python, so an expression cannot reach attributes, imports, builtins or any
other code. The compiled path runs source emitted from the checked tree (core.compiled.emit:
fixed names, numbers by ``repr(float)``, operators and functions from fixed tables), which
core.compiled executes and hands to numba.
All arithmetic is float64 numpy; errors from bad values (division by zero, ``sqrt(-1)``)
become non-finite numbers, which the baker refuses and counts. Parts made only of numbers
and ``pi`` are computed once, at compile time, the same way; one that overflows or is not
finite (``9**9**9``, ``exp(1000)``, ``0/0``) is refused there, with its column.

Limits: MAX_LENGTH characters, MAX_NODES parts and MAX_DEPTH levels of nesting. Evaluation
is elementwise over the texels and holds a few arrays per level (min/max arguments and
chained comparisons are taken one at a time), so time and memory stay bounded by
parts x texels and levels x texels.
"""

import ast
import math
import warnings

import numpy as np

from .. import compiled as accel
from .. import noise as _noise_module
from ..compiled.emit import derivative_source, scalar_grid_source, scalar_source, second_derivative_source
from ..errors import BakeError
from ..grammar import CHAINS, CONSTANTS, VARIABLES
from . import dual, jet

MAX_LENGTH = 10_000
MAX_NODES = 2_000
MAX_DEPTH = 64
# sub-expressions occurring more than once are evaluated once; at most this many are kept
MAX_SHARED = 32
_CACHE = object()
# longest piece of the text quoted in a message
_QUOTE = 40
# points evaluated at a time with derivatives (their temporaries stay in the processor's cache)
DUAL_CHUNK = 8192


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


# noise()'s arguments after the vector, with the defaults of Blender's Noise Texture node
NOISE_SETTINGS = (("scale", 5.0), ("detail", 2.0), ("roughness", 0.5), ("lacunarity", 2.0), ("distortion", 0.0))


def _noise(x, y, z, *settings):
    """Blender's Noise Texture (3D, fBM, normalized: its Fac) of the vector (x, y, z), the other
    arguments numbers (core.noise); on Dual numbers its exact derivatives too."""
    settings = [float(np.asarray(s)) for s in settings]
    args = (x, y, z)
    if not any(isinstance(a, dual.Dual) for a in args):
        x, y, z = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in args))
        return _noise_module.noise(x, y, z, *settings)
    values = np.broadcast_arrays(*(np.asarray(dual._value(a), dtype=np.float64) for a in args))
    value, gradient = _noise_module.noise_gradient(*values, *settings)
    rates = dual._sum(*(dual._scaled(dual._rates(a), g) for a, g in zip(args, gradient)))
    return dual.Dual(value, rates)


def _variadic(fn):
    def reduce(*args):
        out = args[0]
        for a in args[1:]:
            out = fn(out, a)
        return out
    reduce.pairwise = fn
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
    "noise": (3, 3 + len(NOISE_SETTINGS), _noise),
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
    precision = "float64"

    def __init__(self, text, components, parts, names):
        self.text = text
        self.components = components
        self._parts = parts
        self.names = frozenset(names)
        # the compiled path's kernel source (see scalar_source), or None
        self.scalar_source = self.scalar_grid_source = self.derivative_source = self.second_source = None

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
        kernel = accel.expression_kernel(self)
        if kernel is not None and positions.shape == normals.shape == (k, 3):
            uv = np.empty((k, 2))
            uv[:, 0], uv[:, 1] = u, v
            out = np.empty((self.components, k))
            kernel(np.ascontiguousarray(positions), np.ascontiguousarray(normals), uv, out)
            return out[0] if self.components == 1 else out.T
        env = {"Px": positions[:, 0], "Py": positions[:, 1], "Pz": positions[:, 2],
               "Nx": normals[:, 0], "Ny": normals[:, 1], "Nz": normals[:, 2],
               "u": np.asarray(u, dtype=np.float64), "v": np.asarray(v, dtype=np.float64)}
        with np.errstate(all="ignore"):
            values = [np.broadcast_to(np.asarray(p(env), dtype=np.float64), (k,)) for p in self._parts]
        if self.components == 1:
            return np.array(values[0], dtype=np.float64)
        return np.stack(values, axis=1)

    def __call__(self, points):
        """The displacement protocol (core.displacement): heights or offsets at ``points``,
        a record with ``position`` (k, 3), ``normal`` (k, 3) and ``uv`` (k, 2) float64."""
        return self.evaluate(points.position, points.normal, points.uv[:, 0], points.uv[:, 1])

    def derivatives(self, points, directions):
        """Values at ``points`` and their exact derivatives along ``directions`` (records with
        ``position`` (k, 3), ``normal`` (k, 3) and ``uv`` (k, 2) rates), by evaluating the same
        closures on :class:`~core.expression.dual.Dual` numbers, DUAL_CHUNK points at a time
        (or by the compiled derivative kernel where this bake compiled it, for two directions).

        Returns
        -------
        values : (k,) or (k, 3) float64
        rates : list of arrays shaped like ``values``, one per direction
        """
        k, m = len(points), len(directions)
        values = np.empty((self.components, k))
        rates = np.empty((m, self.components, k))
        kernel = accel.expression_kernel(self, derivatives=True) if m == 2 else None
        if kernel is not None:
            # its compiled twin (core.compiled.emit.derivative_source): the same rules, per point
            # SoA (c, k): no copy of the smooth method's records (views of (c, k) arrays)
            f64 = [np.ascontiguousarray(np.asarray(a, dtype=np.float64).T)
                   for a in (points.position, points.normal, points.uv)]
            moves = [np.ascontiguousarray(np.asarray(getattr(d, name), dtype=np.float64).T) for d in directions
                     for name in ("position", "normal", "uv")]
            kernel(*f64, *moves, values, rates)
        else:
            for lo in range(0, k, DUAL_CHUNK):
                part = slice(lo, min(lo + DUAL_CHUNK, k))
                env = self._dual_env(points, directions, part)
                with np.errstate(all="ignore"):
                    for c, closure in enumerate(self._parts):
                        values[c, part], rates[:, c, part] = dual.split(closure(env), part.stop - lo, m)
        if self.components == 1:
            return values[0], list(rates[:, 0])
        return values.T, [r.T for r in rates]

    def second_derivatives(self, position, normal, uv):
        """The expression's values and their first and second derivatives along two directions
        x and y, from its inputs as :class:`~core.expression.jet.Jet` numbers (forward mode of
        second order, by the same closures as :meth:`evaluate`).

        Parameters
        ----------
        position, normal : Jet of value (3, k): P and N and their rates along x and y
        uv : Jet of value (2, k)

        Returns
        -------
        list of ``components`` Jets of value (k,) (a height, or the offset's x, y and z)
        """
        k = np.shape(position.value)[-1]
        kernel = accel.expression_kernel(self, second=True)
        if kernel is not None:
            # its compiled twin (core.compiled.emit.second_derivative_source): the same rules
            values, first, second = np.empty((self.components, k)), np.empty((2, self.components, k)), \
                np.empty((3, self.components, k))
            arrays = [jet.parts(x, (width, k)) for x, width in ((position, 3), (normal, 3), (uv, 2))]
            kernel(*(np.ascontiguousarray(a[0]) for a in arrays),
                   *(np.ascontiguousarray(np.moveaxis(a[1], -1, 0)) for a in arrays),
                   *(np.ascontiguousarray(np.moveaxis(a[2], -1, 0)) for a in arrays), values, first, second)
            return [jet.Jet(values[c], np.ascontiguousarray(first[:, c].T), np.ascontiguousarray(second[:, c].T))
                    for c in range(self.components)]
        env = {"P" + axis: position[i] for i, axis in enumerate("xyz")}
        env.update({"N" + axis: normal[i] for i, axis in enumerate("xyz")})
        env.update({"u": uv[0], "v": uv[1]})
        out = []
        with np.errstate(all="ignore"):
            for closure in self._parts:
                out.append(jet.Jet(*jet.parts(closure(env), (k,))))
        return out

    @staticmethod
    def _dual_env(points, directions, part):
        """The variables of the points ``part`` as Dual numbers."""
        env = {}
        sources = (("P", points.position, "position"), ("N", points.normal, "normal"))
        for prefix, array, name in sources:
            for i, axis in enumerate("xyz"):
                env[prefix + axis] = dual.variable(array[part, i], [getattr(d, name)[part, i] for d in directions])
        for i, name in enumerate("uv"):
            env[name] = dual.variable(points.uv[part, i], [d.uv[part, i] for d in directions])
        return env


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
    source = text.strip()
    try:
        # Python's parser warns (SyntaxWarning) about texts like '1if u else 2': nothing may print
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tree = ast.parse(source, mode="eval")
    except SyntaxError as exc:
        msg = (exc.msg or "invalid syntax").split(" (")[0].splitlines()[0]
        # exc.offset is 1-based in the stripped text, or 0/None when Python gives no position
        column = exc.offset + offset if exc.offset and exc.lineno in (None, 1) else None
        if column is not None:
            column = min(column, len(text) + 1)
        raise ExpressionError(f"syntax error: {msg}", column) from None
    except (ValueError, RecursionError, MemoryError, OverflowError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ExpressionError(f"the expression cannot be read: {reason}") from None
    compiler = _Compiler(source, offset)
    body = tree.body
    if sum(1 for _ in _walk(tree)) <= MAX_NODES:
        try:
            compiler.count_repeats(tree)
        except RecursionError:
            pass  # nested too deeply: compiling says so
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
    expression = Expression(text, len(parts), parts, compiler.names)
    if compiler.noise:
        # noise() has exact first derivatives, not second ones: a curvature map is differenced
        expression.second_derivatives = None
    try:
        parts = elements if isinstance(body, ast.Tuple) else [body]
        expression.scalar_source = scalar_source(parts)
        expression.scalar_grid_source = scalar_grid_source(parts)
        expression.derivative_source = derivative_source(parts)
        expression.second_source = second_derivative_source(parts)
    except RecursionError:  # nested too deeply for the emitter: the numpy closures serve
        expression.scalar_source = expression.scalar_grid_source = expression.derivative_source = None
        expression.second_source = None
    return expression


def _walk(tree):
    """Every node of ``tree`` (like ast.walk, which imports collections when first used)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        stack.extend(ast.iter_child_nodes(node))
        yield node


def _constant(value):
    return lambda env: value


class _Compiler:
    """Checks a parsed tree and turns it into numpy closures, ``closure(env) -> array``, where
    ``env`` maps each variable name to its (k,) float64 values.

    - :meth:`compile` ``(node, depth) -> closure``: the entry point of compile_expression.
    - :meth:`visit` ``(node, depth) -> (closure, value)``: ``value`` is the float64 number of a
      subtree made only of constants (folded at compile time, and refused there if it overflows
      or is not finite), None otherwise. A sub-expression that occurs more than once gets one
      closure, shared by its occurrences and run once per evaluation.
    - :meth:`_dispatch` ``(node, depth) -> (closure, value)``: counts the node against MAX_NODES,
      checks its depth against MAX_DEPTH and hands it to the method for its type,
      ``_compile_<type>`` (``_compile_BinOp`` for an ast.BinOp), or :meth:`_not_allowed`.

    Each ``_compile_<type>(node, depth)`` checks its node, visits the children at ``depth + 1``
    and returns ``(closure, value)`` as :meth:`visit` does. Every refusal is an
    :class:`ExpressionError` raised by :meth:`fail`, with the node's column.
    """

    def __init__(self, source, offset):
        self.source = source
        self.encoded = source.encode("utf-8")
        self.offset = offset
        self.nodes = 0
        self.names = set()
        self.shared = {}
        self.repeats = {}
        self.noise = False  # whether noise() is called

    def count_repeats(self, tree):
        """How often each sub-expression occurs (by structure, positions aside)."""
        for n in _walk(tree):
            if isinstance(n, (ast.BinOp, ast.Call, ast.UnaryOp, ast.Compare, ast.IfExp)):
                key = ast.dump(n)
                self.repeats[key] = self.repeats.get(key, 0) + 1

    def column(self, node):
        col = getattr(node, "col_offset", None)
        if col is None:
            return None
        # ast offsets count UTF-8 bytes; columns count characters
        chars = len(self.encoded[:col].decode("utf-8", errors="ignore"))
        return chars + 1 + self.offset

    def fail(self, node, message):
        raise ExpressionError(message, self.column(node))

    def text_of(self, node):
        try:
            text = ast.get_source_segment(self.source, node) or ""
        except Exception:  # noqa: BLE001 - a position Python cannot map back: describe without it
            text = ""
        text = " ".join(text.split())
        if not text:
            return "a constant part"
        return f"'{text}'" if len(text) <= _QUOTE else f"'{text[:_QUOTE - 3]}...'"

    def fold(self, node, compute):
        """The value of a constant subtree, computed in float64 as evaluation would."""
        try:
            with np.errstate(over="raise", divide="ignore", invalid="ignore", under="ignore"):
                value = np.float64(np.asarray(compute(), dtype=np.float64))
        except FloatingPointError:
            self.fail(node, f"{self.text_of(node)} overflows (too large for a number)")
        if not np.isfinite(value):
            self.fail(node, f"{self.text_of(node)} is not finite (NaN or infinite)")
        return _constant(value), value

    def count_parts(self, node, parts):
        """Count ``parts`` more parts (at ``node``) against MAX_NODES."""
        self.nodes += parts
        if self.nodes > MAX_NODES:
            self.fail(node, f"the expression has more than {MAX_NODES} parts")

    # ------------------------------------------------------------------ traversal

    def compile(self, node, depth):
        """The closure of ``node`` at nesting level ``depth``."""
        return self.visit(node, depth)[0]

    def visit(self, node, depth):
        """``(closure, value)`` of ``node`` at nesting level ``depth``; a sub-expression that
        occurs more than once is evaluated only once per evaluation (the paper's function has
        sin(600*u*v) three times)."""
        fn, value = self._dispatch(node, depth)
        if value is not None or isinstance(node, (ast.Name, ast.Constant)) or not self.repeats:
            return fn, value
        return self._shared(node, fn), None

    def _shared(self, node, fn):
        """The closure to use for ``node``, compiled as ``fn``: for a repeated sub-expression
        (while fewer than MAX_SHARED are kept) one that caches its result in ``env``."""
        try:
            key = ast.dump(node)
        except RecursionError:  # a long chain: ast.dump recurses along it
            return fn
        if self.repeats.get(key, 0) < 2:
            return fn
        if key in self.shared:
            return self.shared[key]
        if len(self.shared) >= MAX_SHARED:
            return fn

        def shared(env, fn=fn, key=key):
            cache = env.setdefault(_CACHE, {})
            if key not in cache:
                cache[key] = fn(env)
            return cache[key]
        self.shared[key] = shared
        return shared

    def _dispatch(self, node, depth):
        """Count ``node``, check ``depth`` and compile ``node`` with the method for its type."""
        self.count_parts(node, 1)
        if depth > MAX_DEPTH:
            self.fail(node, f"the expression is nested more than {MAX_DEPTH} levels deep")
        method = getattr(self, "_compile_" + type(node).__name__, self._not_allowed)
        return method(node, depth)

    # ------------------------------------------------------------------ node types

    def _compile_Constant(self, node, depth):
        value = node.value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(node, f"only numbers are allowed, not {type(value).__name__} {value!r:.20}")
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            self.fail(node, "number too large")
        return _constant(number), np.float64(number)

    def _compile_Name(self, node, depth):
        name = node.id
        if name.startswith("__"):
            self.fail(node, f"names starting with '__' are not allowed: '{name}'")
        if name in VARIABLES:
            self.names.add(name)
            return (lambda env: env[name]), None
        if name in CONSTANTS:
            value = CONSTANTS[name]
            return _constant(value), np.float64(value)
        if name in FUNCTIONS:
            self.fail(node, f"'{name}' is a function: call it as {name}(...)")
        self.fail(node, f"unknown name '{name}'")

    def _compile_UnaryOp(self, node, depth):
        operand, value = self.visit(node.operand, depth + 1)
        if isinstance(node.op, ast.USub):
            if value is not None:
                return self.fold(node, lambda: np.negative(value))
            return (lambda env: np.negative(operand(env))), None
        if isinstance(node.op, ast.UAdd):
            return operand, value
        self.fail(node, f"operator '{'not' if isinstance(node.op, ast.Not) else '~'}' is not allowed")

    def _compile_BinOp(self, node, depth):
        op = _BINARY.get(type(node.op))
        if op is None:
            self.fail(node, f"operator '{_BINARY_TEXT.get(type(node.op), '?')}' is not allowed")
        group = CHAINS.get(type(node.op))
        if group is not None and type(node.left) is ast.BinOp and CHAINS.get(type(node.left.op)) == group:
            return self.chain(node, depth + 1)
        left, a = self.visit(node.left, depth + 1)
        right, b = self.visit(node.right, depth + 1)
        if a is not None and b is not None:
            return self.fold(node, lambda: op(a, b))
        return (lambda env: op(left(env), right(env))), None

    def chain(self, node, depth):
        """A left-nested run of + and - (or of * and /), like a + b - c + d: compiled as one
        level evaluated left to right, so that a long sum neither counts one nesting level per
        term nor recurses per term. Same operations in the same order as the nested form.
        ``depth`` is the level of the terms."""
        group = CHAINS[type(node.op)]
        spine = []
        cur = node
        while type(cur) is ast.BinOp and CHAINS.get(type(cur.op)) == group:
            spine.append(cur)
            cur = cur.left
        spine.reverse()  # innermost first
        self.count_parts(node, len(spine) - 1)  # the spine's other BinOps are parts too
        acc, value = self.visit(cur, depth)
        steps = []
        for part in spine:
            op = _BINARY[type(part.op)]
            fn, b = self.visit(part.right, depth)
            if not steps and value is not None and b is not None:
                acc, value = self.fold(part, lambda op=op, a=value, b=b: op(a, b))  # constant prefix
                continue
            steps.append((op, fn))
        if not steps:
            return acc, value
        first = acc

        def run(env):
            out = first(env)
            for op, fn in steps:
                out = op(out, fn(env))
            return out
        return run, None

    def _compile_Compare(self, node, depth):
        ops = [_COMPARE.get(type(op)) for op in node.ops]
        if any(op is None for op in ops):
            self.fail(node, "only the comparisons < <= > >= are allowed")
        compiled = [self.visit(term, depth + 1) for term in [node.left, *node.comparators]]
        terms = [fn for fn, _ in compiled]

        def compare(env):
            # pairwise, so that a long chain holds two terms at a time
            previous = terms[0](env)
            out = None
            for op, term in zip(ops, terms[1:]):
                current = term(env)
                step = op(previous, current)
                out = step if out is None else out & step
                previous = current
            return np.asarray(out, dtype=np.float64)
        if all(value is not None for _, value in compiled):
            return self.fold(node, lambda: compare(None))
        return compare, None

    def _compile_IfExp(self, node, depth):
        test, t = self.visit(node.test, depth + 1)
        yes, a = self.visit(node.body, depth + 1)
        no, b = self.visit(node.orelse, depth + 1)

        def choose(env):
            return np.where(np.asarray(test(env)) != 0, yes(env), no(env))
        if t is not None and a is not None and b is not None:
            return self.fold(node, lambda: choose(None))
        return choose, None

    def _compile_Call(self, node, depth):
        fn = self._function(node)
        compiled = [self.visit(arg, depth + 1) for arg in node.args]
        if fn is _noise:
            for arg, (_, value), (name, _) in zip(node.args[3:], compiled[3:], NOISE_SETTINGS):
                if value is None:
                    self.fail(arg, f"noise()'s {name} must be a number")
            # the settings' numbers, for the compiled kernels' noise of these settings (an
            # attribute of the node, outside its fields: ast.dump, the sharing's key, ignores it)
            given = [float(value) for _, value in compiled[3:]]
            node.noise_settings = tuple(given + [d for _, d in NOISE_SETTINGS[len(given):]])
            self.noise = True
        args = [closure for closure, _ in compiled]
        pairwise = getattr(fn, "pairwise", None)
        if pairwise is not None:
            # min/max of many arguments: one argument at a time, not all of them at once
            def call(env):
                out = args[0](env)
                for arg in args[1:]:
                    out = pairwise(out, arg(env))
                return out
        else:
            def call(env):
                return fn(*[arg(env) for arg in args])
        if all(value is not None for _, value in compiled):
            return self.fold(node, lambda: call(None))
        return call, None

    def _function(self, node):
        """The implementation of the function a call names, once the name and the number of
        arguments are checked."""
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
        return fn

    def _compile_Tuple(self, node, depth):
        self.fail(node, "a group of values is only allowed as the whole expression")

    def _not_allowed(self, node, depth):
        """Any other type of node: attributes, subscripts, lambdas, strings..."""
        what = _DESCRIBE.get(type(node), type(node).__name__)
        self.fail(node, f"{what} not allowed")


# The displacement of the paper's benchmark, with its sin(600uv) read as sin(600*u*v).
PAPER_EXPRESSION = ("(2*sin(17*Nx) + sin(1*Px) - Nx*sin(600*u*v))/80, "
                    "(2*sin(23*Ny) + sin(2*Py) - Ny*sin(600*u*v))/80, "
                    "(2*sin(31*Nz) + sin(3*Pz) - Nz*sin(600*u*v))/80")
