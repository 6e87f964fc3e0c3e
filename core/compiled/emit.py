"""The numba source of an expression's kernels, emitted from the tree that
core.expression.compile_expression has checked (and only from it): the variables are the fixed
names of core.grammar.VARIABLES, numbers are written by ``repr(float)``, operators and
functions come from the fixed tables below. No text of the user's reaches the source;
core.compiled writes it to a module in its cache folder and compiles it with numba.
"""

import ast
import hashlib

from ..grammar import CHAINS, CONSTANTS, VARIABLES
from ..noise import SCALAR_SOURCE as _NOISE_SOURCE
from ..noise import fbm_source as _fbm_source

# how the noise's functions are compiled where a kernel calls them: each its own function (inlined
# into the kernels, a noise of three octaves took 10 to 14 s to compile into two kernels, against
# 3 s, for 97 against 135 ns a point; measured on a million points)
_NUMBA = "@numba.njit(nogil=True, error_model='numpy')\n"
_NOISE = "import math\n\n" + _NOISE_SOURCE.replace("\ndef ", "\n" + _NUMBA + "def ")

# the compiled path's scalar functions (numpy's scalar ufuncs under numba keep numpy's answers
# for NaN, infinities, division by zero and negative bases)
_SCALAR_FUNCTIONS = {
    "sin": "np.sin", "cos": "np.cos", "tan": "np.tan", "asin": "np.arcsin", "acos": "np.arccos",
    "atan": "np.arctan", "atan2": "np.arctan2", "sqrt": "np.sqrt", "exp": "np.exp", "log": "np.log",
    "abs": "np.abs", "floor": "np.floor", "pow": "np.power",
}
_SCALAR_BINARY = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
_SCALAR_COMPARE = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">="}
SCALAR_ARGUMENTS = "P, N, UV, out"


def scalar_source(parts):
    """The source of ``kernel(P, N, UV, out)``: for every point i of (k, 3) positions and normals
    and (k, 2) UVs, ``out[c, i]`` = part c, as scalar code for numba (core.compiled).

    Emitted from a tree that compile_expression has already checked, and only from it: the
    variables are the fixed names of VARIABLES, numbers are written by ``repr(float)``,
    operators and functions come from fixed tables. No text of the user's reaches the source.
    """
    loads = "".join(f"        {name} = {array}[i, {col}]\n" for name, array, col in (
        ("Px", "P", 0), ("Py", "P", 1), ("Pz", "P", 2), ("Nx", "N", 0), ("Ny", "N", 1), ("Nz", "N", 2),
        ("u", "UV", 0), ("v", "UV", 1)))
    body = "".join(f"        out[{c}, i] = {_emit(part)}\n" for c, part in enumerate(parts))
    return f"{_noise_helper(parts)}def kernel({SCALAR_ARGUMENTS}):\n    for i in range(P.shape[0]):\n{loads}{body}"


GRID_ARGUMENTS = "covered, pos, nor, x0, y0, width, height, halo, scale, out"

# The grid kernel's sines and cosines: evaluated a row of texels at a time, each in a loop the
# compiler vectorizes, by the reduction and polynomials of fdlibm's __kernel_sin/__kernel_cos
# (the argument less the nearest multiple of pi/2 in three parts, exact for |x| < 2**16; within
# 2.3e-16 of numpy's sine); larger, infinite or NaN arguments take numpy's scalar function.
_VECTOR_CALLS = {"sin": 0, "cos": 1}  # quarter turns added to the quadrant
_SINCOS = """
_REDUCED = 65536.0


@numba.njit(inline="always")
def _sincos(x, shift):
    n = np.rint(x * 6.36619772367581382433e-01)
    r = ((x - n * 1.57079632673412561417e+00) - n * 6.07710050630396597660e-11) - n * 2.02226624871116645580e-21
    z = r * r
    s = r + (z * r) * (-1.66666666666666324348e-01 + z * (8.33333333332248946124e-03 + z * (
        -1.98412698298579493134e-04 + z * (2.75573137070700676789e-06 + z * (
            -2.50507602534068634195e-08 + z * 1.58969099521155010221e-10)))))
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) + z * (z * (4.16666666666666019037e-02 + z * (-1.38888888888741095749e-03 + z * (
        2.48015872894767294178e-05 + z * (-2.75573143513906633035e-07 + z * (
            2.08757232129817482790e-09 + z * -1.13596475577881948265e-11)))))))
    q = (np.int64(n) + shift) & 3
    v = c if (q & 1) == 1 else s
    return -v if (q & 2) == 2 else v


"""


def scalar_grid_source(parts):
    """The source of ``grid_kernel(covered, pos, nor, x0, y0, width, height, halo, scale, out)``:
    the offsets of a tile's covered texels (pos (3, H, W) float64, nor (3, H, W) unit normals,
    texel-centre UVs of region texel (x0, y0) in a width x height map) times ``scale`` into
    ``out`` (3, H, W), as core.displacement.evaluate makes them (a height along the normal);
    texels whose offset is not finite get zero; returns how many of them lie inside the halo.

    Row by row: the arguments of its sines and cosines (each distinct one once, innermost
    first), their values in vectorized loops, then the texels. Emitted as :func:`scalar_source`
    is, from the checked tree only; it needs ``np`` and ``numba`` in its module."""
    calls = _vector_calls(parts)
    pad, row = " " * 16, " " * 8
    loads = "".join(f"{{pad}}{name} = {array}[{col}, Y, X]\n" for name, array, col in (
        ("Px", "pos", 0), ("Py", "pos", 1), ("Pz", "pos", 2)))
    loads += "".join(f"{{pad}}{name} = np.float64(nor[{col}, Y, X])\n"
                     for name, col in (("Nx", 0), ("Ny", 1), ("Nz", 2)))
    loads += "{pad}u = (x0 + X + 0.5) / width\n{pad}v = (y0 + Y + 0.5) / height\n"
    stages = []
    subst = {}
    for stage in sorted({c[2] for c in calls}):
        mine = [(i, c) for i, c in enumerate(calls) if c[2] == stage]
        arguments = "".join(f"{row}    a{i}[X] = {_emit(node.args[0], subst)}\n" for i, (_, node, _) in mine)
        values = "".join(f"{row}    b{i}[X] = _sincos(a{i}[X], {_VECTOR_CALLS[node.func.id]})\n"
                         for i, (_, node, _) in mine)
        large = "".join(f"{row}    if not abs(a{i}[X]) < _REDUCED:\n{row}        b{i}[X] = np.{node.func.id}(a{i}[X])\n"
                        for i, (_, node, _) in mine)
        stages.append(f"{row}for X in range(W):\n{loads.format(pad=row + '    ')}{arguments}"
                      f"{row}for X in range(W):\n{values}{row}for X in range(W):\n{large}")
        subst.update({key: f"b{i}[X]" for i, (key, _, _) in mine})
    if len(parts) == 1:
        body = (f"{pad}h = {_emit(parts[0], subst)}\n{pad}d0 = h * Nx * scale\n{pad}d1 = h * Ny * scale\n"
                f"{pad}d2 = h * Nz * scale\n")
    else:
        body = "".join(f"{pad}d{c} = ({_emit(part, subst)}) * scale\n" for c, part in enumerate(parts))
    store = (f"{pad}if np.isfinite(d0) and np.isfinite(d1) and np.isfinite(d2):\n"
             f"{pad}    out[0, Y, X], out[1, Y, X], out[2, Y, X] = d0, d1, d2\n"
             f"{pad}elif halo <= Y < H - halo and halo <= X < W - halo:\n{pad}    bad += 1\n")
    buffers = "".join(f"    a{i} = np.empty(W)\n    b{i} = np.empty(W)\n" for i in range(len(calls)))
    helper = (_SINCOS if calls else "") + _noise_helper(parts)
    return (f"{helper}def grid_kernel({GRID_ARGUMENTS}):\n    H, W = covered.shape\n    bad = 0\n"
            f"{buffers}    for Y in range(H):\n{''.join(stages)}        for X in range(W):\n"
            f"            if covered[Y, X]:\n{loads.format(pad=pad)}{body}{store}    return bad\n")


def _noise_settings(parts):
    """The settings of the parts' noise() calls (core.expression records them on each call
    node), distinct, in the order met (an explicit walk: ast.walk imports a module when first
    used, and an expression's compilation imports nothing)."""
    found, stack = {}, list(parts)
    while stack:
        node = stack.pop()
        if type(node) is ast.Call and node.func.id == "noise":
            found.setdefault(node.noise_settings, None)
        stack.extend(ast.iter_child_nodes(node))
    return list(found)


def uses_noise(parts):
    """Whether the checked parts call noise()."""
    return bool(_noise_settings(parts))


def _noise_name(settings):
    """The kernel module's function of the noise of these settings."""
    return "_noise_" + hashlib.sha256(repr(settings).encode()).hexdigest()[:12]


def _noise_helper(parts):
    """core.noise's scalar code and a function per noise() settings (core.noise.fbm_source), for
    a kernel whose parts call noise(), else nothing."""
    settings = _noise_settings(parts)
    if not settings:
        return ""
    return _NOISE + "".join(f"\n\n{_NUMBA}{_fbm_source(_noise_name(s), *s)}" for s in settings) + "\n\n"


def _emit_noise(node, subst=None):
    x, y, z = (_emit(a, subst) for a in node.args[:3])
    return f"{_noise_name(node.noise_settings)}({x}, {y}, {z})"


def _vector_calls(parts):
    """The distinct sin and cos calls of the parts, as (key, node, stage) innermost first: stage
    1 for a call whose argument holds none, else one more than the deepest it holds."""
    found = {}

    def stage_of(node):
        """The deepest stage of the calls in ``node`` (0: none)."""
        inner = max((stage_of(child) for child in ast.iter_child_nodes(node)), default=0)
        if type(node) is ast.Call and node.func.id in _VECTOR_CALLS and len(node.args) == 1:
            key = ast.dump(node)
            if key not in found:
                found[key] = (key, node, inner + 1)
            return inner + 1
        return inner
    for part in parts:
        stage_of(part)
    return sorted(found.values(), key=lambda c: c[2])


def _emit(node, subst=None):
    """Scalar source of a checked node (chains of + - and * / iteratively, as the compiler);
    ``subst``: source of calls already evaluated, by their ``ast.dump`` (the grid kernel's)."""
    kind = type(node)
    if subst and kind is ast.Call and node.func.id in _VECTOR_CALLS:
        done = subst.get(ast.dump(node))
        if done is not None:
            return done
    if kind is ast.Constant:
        return repr(float(node.value))
    if kind is ast.Name:
        return node.id if node.id in VARIABLES else repr(float(CONSTANTS[node.id]))
    if kind is ast.UnaryOp:
        operand = _emit(node.operand, subst)
        return f"(-{operand})" if isinstance(node.op, ast.USub) else operand
    if kind is ast.BinOp:
        return _emit_binary(node, subst)
    if kind is ast.Compare:
        terms = [_emit(t, subst) for t in [node.left, *node.comparators]]
        tests = " & ".join(f"({a} {_SCALAR_COMPARE[type(op)]} {b})"
                           for op, a, b in zip(node.ops, terms, terms[1:]))
        return f"(1.0 if ({tests}) else 0.0)"
    if kind is ast.IfExp:
        return f"({_emit(node.body, subst)} if ({_emit(node.test, subst)}) != 0.0 else {_emit(node.orelse, subst)})"
    if node.func.id == "noise":
        return f"{_emit_noise(node, subst)}[0]"
    return _emit_call(node.func.id, [_emit(a, subst) for a in node.args])


def _emit_binary(node, subst=None):
    spine = []
    cur = node
    group = CHAINS.get(type(node.op))
    while type(cur) is ast.BinOp and group is not None and CHAINS.get(type(cur.op)) == group:
        spine.append(cur)
        cur = cur.left
    if not spine:  # ** and %
        name = "np.power" if type(node.op) is ast.Pow else "np.mod"
        return f"{name}({_emit(node.left, subst)}, {_emit(node.right, subst)})"
    out = _emit(cur, subst)
    for part in reversed(spine):
        out = f"({out} {_SCALAR_BINARY[type(part.op)]} {_emit(part.right, subst)})"
    return out


def _emit_call(name, args):
    if name in ("min", "max"):
        out = args[0]
        for a in args[1:]:
            out = f"np.{name}imum({out}, {a})"
        return out
    if name == "clamp":
        return f"np.minimum(np.maximum({args[0]}, {args[1]}), {args[2]})"
    if name == "mix":
        return f"({args[0]} + ({args[1]} - {args[0]}) * {args[2]})"
    return f"{_SCALAR_FUNCTIONS[name]}({', '.join(args)})"


DERIVATIVE_ARGUMENTS = "P, N, UV, dP0, dN0, dUV0, dP1, dN1, dUV1, out, rates"
# the variables' rows in the direction records: (array of the first direction, column)
_DIRECTION_LOADS = (("Px", "dP", 0), ("Py", "dP", 1), ("Pz", "dP", 2), ("Nx", "dN", 0), ("Ny", "dN", 1),
                    ("Nz", "dN", 2), ("u", "dUV", 0), ("v", "dUV", 1))


def derivative_source(parts):
    """The source of ``derivative_kernel(P, N, UV, dP0, dN0, dUV0, dP1, dN1, dUV1, out, rates)``:
    for every point i of (3, k) positions and normals and (2, k) UVs (SoA: the smooth method's
    layout), ``out[c, i]`` = part c and ``rates[a, c, i]`` its derivative along the direction
    ``a`` (0, 1) whose rates of the variables are dP_a (3, k), dN_a (3, k), dUV_a (2, k). The
    rules and their order are core.expression.dual's (forward mode): a rate that is
    structurally zero there (a constant's) is left out here too, so that a zero rate times an
    infinite factor stays zero as there. Emitted from the checked tree only, as
    :func:`scalar_source` is."""
    lines = []
    for name, array, col in (("Px", "P", 0), ("Py", "P", 1), ("Pz", "P", 2), ("Nx", "N", 0), ("Ny", "N", 1),
                             ("Nz", "N", 2), ("u", "UV", 0), ("v", "UV", 1)):
        lines.append(f"{name} = {array}[{col}, i]")
    for name, array, col in _DIRECTION_LOADS:
        for a in (0, 1):
            lines.append(f"r{a}_{name} = {array}{a}[{col}, i]")
    emitter = _Derivatives(lines)
    for c, part in enumerate(parts):
        value, rate = emitter.node(part)
        lines.append(f"out[{c}, i] = {value}")
        for a in (0, 1):
            lines.append(f"rates[{a}, {c}, i] = {rate[a] if rate else '0.0'}")
    body = "".join(f"        {line}\n" for line in lines)
    helper = (_SINCOS if emitter.trig else "") + _noise_helper(parts)
    return f"{helper}def derivative_kernel({DERIVATIVE_ARGUMENTS}):\n    for i in range(P.shape[1]):\n{body}"


class _Derivatives:
    """Emits a checked tree's value and rates along two directions as numbered temporaries:
    :meth:`node` returns (value name, (rate 0, rate 1) names, or None for a zero rate)."""

    def __init__(self, lines):
        self.lines = lines
        self.count = 0
        self.trig = False
        self.noises = {}

    def let(self, expression):
        name = f"t{self.count}"
        self.count += 1
        self.lines.append(f"{name} = {expression}")
        return name

    def rates(self, fn):
        """Two rates, ``fn(a)`` giving the expression of direction ``a``'s."""
        return tuple(self.let(fn(a)) for a in (0, 1))

    def node(self, node):
        kind = type(node)
        if kind is ast.Constant:
            return repr(float(node.value)), None
        if kind is ast.Name:
            if node.id in VARIABLES:
                return node.id, (f"r0_{node.id}", f"r1_{node.id}")
            return repr(float(CONSTANTS[node.id])), None
        if kind is ast.UnaryOp:
            value, rate = self.node(node.operand)
            if not isinstance(node.op, ast.USub):
                return value, rate
            return self.let(f"-{value}"), self.scaled(rate, "-1.0")
        if kind is ast.BinOp:
            return self.binary(node)
        if kind is ast.Compare:
            terms = [self.node(t)[0] for t in [node.left, *node.comparators]]
            tests = " & ".join(f"({a} {_SCALAR_COMPARE[type(op)]} {b})"
                               for op, a, b in zip(node.ops, terms, terms[1:]))
            return self.let(f"1.0 if ({tests}) else 0.0"), None
        if kind is ast.IfExp:
            test = self.node(node.test)[0]
            (a, ra), (b, rb) = self.node(node.body), self.node(node.orelse)
            chosen = self.let(f"({test}) != 0.0")
            return self.let(f"{a} if {chosen} else {b}"), self.where(chosen, ra, rb)
        if node.func.id == "noise":
            return self.noise(node)
        return self.call(node.func.id, [self.node(arg) for arg in node.args])

    def noise(self, node):
        """core.noise's value and gradient: the rates are the gradient times the vector's. A
        noise() written more than once (a height in each of an offset's components) is
        evaluated once."""
        key = ast.dump(node)
        if key not in self.noises:
            self.noises[key] = self._noise(node)
        return self.noises[key]

    def _noise(self, node):
        args = [self.node(arg) for arg in node.args[:3]]
        both = self.let(f"{_noise_name(node.noise_settings)}({', '.join(a for a, _ in args)})")
        rate = None
        for i, (_, r) in enumerate(args):
            rate = self.sum(rate, self.scaled(r, self.let(f"{both}[{i + 1}]")))
        return self.let(f"{both}[0]"), rate

    def scaled(self, rate, factor):
        """rate * factor (dual._scaled), None for a zero rate."""
        return None if rate is None else self.rates(lambda a: f"{rate[a]} * ({factor})")

    def sum(self, *rates):  # two rates, as dual's rules add them
        """dual._sum: the present rates added in order."""
        present = [r for r in rates if r is not None]
        if len(present) < 2:
            return present[0] if present else None
        first, second = present
        return self.rates(lambda a: f"{first[a]} + {second[a]}")

    def where(self, condition, ra, rb):
        """The rate of the operand chosen (dual's np.where, _choose): zero for a missing one."""
        if ra is None and rb is None:
            return None
        return self.rates(lambda a: f"{ra[a] if ra else '0.0'} if {condition} else {rb[a] if rb else '0.0'}")

    def binary(self, node):
        spine, cur = [], node
        group = CHAINS.get(type(node.op))
        while type(cur) is ast.BinOp and group is not None and CHAINS.get(type(cur.op)) == group:
            spine.append(cur)
            cur = cur.left
        if not spine:  # ** and %
            return self.apply("pow" if type(node.op) is ast.Pow else "mod", self.node(node.left),
                              self.node(node.right))
        out = self.node(cur)
        for part in reversed(spine):
            out = self.apply(type(part.op).__name__, out, self.node(part.right))
        return out

    def apply(self, op, left, right):
        """A binary operation's value and rates by dual's rule for it."""
        (a, ra), (b, rb) = left, right
        if op == "Add":
            return self.let(f"{a} + {b}"), self.sum(ra, rb)
        if op == "Sub":
            return self.let(f"{a} - {b}"), self.sum(ra, self.scaled(rb, "-1.0"))
        if op == "Mult":
            return self.let(f"{a} * {b}"), self.sum(self.scaled(ra, b), self.scaled(rb, a))
        if op == "Div":
            value = self.let(f"{a} / {b}")
            return value, self.sum(self.scaled(ra, f"1.0 / {b}"), self.scaled(rb, f"-{value} / {b}"))
        if op == "pow":
            value = self.let(f"np.power({a}, {b})")
            rate_a = self.scaled(ra, f"{b} * np.power({a}, {b} - 1.0)")
            rate_b = self.scaled(rb, f"0.0 if {value} == 0 else {value} * np.log({a} if {a} > 0 else np.nan)")
            return value, self.sum(rate_a, rate_b)
        if op == "mod":
            return self.let(f"np.mod({a}, {b})"), self.sum(ra, self.scaled(rb, f"-np.floor({a} / {b})"))
        if op in ("min", "max"):
            value = self.let(f"np.{op}imum({a}, {b})")
            first = self.let(f"{a} {'<=' if op == 'min' else '>='} {b}")
            return value, self.where(first, ra, rb)
        raise ValueError(op)

    def call(self, name, args):
        if name in ("min", "max"):
            out = args[0]
            for arg in args[1:]:
                out = self.apply(name, out, arg)
            return out
        if name == "clamp":
            return self.apply("min", self.apply("max", args[0], args[1]), args[2])
        if name == "mix":
            (a, ra), (b, rb), t = args
            return self.apply("Add", (a, ra), self.apply("Mult", self.apply("Sub", (b, rb), (a, ra)), t))
        if name == "pow":
            return self.apply("pow", *args)
        if name == "atan2":
            (y, ry), (x, rx) = args
            r2 = self.let(f"{x} * {x} + {y} * {y}")
            return self.let(f"np.arctan2({y}, {x})"), self.sum(self.scaled(ry, f"{x} / {r2}"),
                                                               self.scaled(rx, f"-{y} / {r2}"))
        (x, rx), = args
        if name in _VECTOR_CALLS:
            # sine and cosine of one argument share fdlibm's reduction (the grid kernel's)
            self.trig = True
            small = self.let(f"abs({x}) < _REDUCED")
            sin, cos = (self.let(f"_sincos({x}, {shift}) if {small} else np.{fn}({x})")
                        for fn, shift in (("sin", 0), ("cos", 1)))
            value, derivative = (sin, cos) if name == "sin" else (cos, f"-{sin}")
            return value, self.scaled(rx, derivative)
        value = self.let(f"{_SCALAR_FUNCTIONS[name]}({x})")
        derivative = {"sin": f"np.cos({x})", "cos": f"-np.sin({x})", "tan": f"1.0 + {value} * {value}",
                      "asin": f"1.0 / np.sqrt(1.0 - {x} * {x})", "acos": f"-1.0 / np.sqrt(1.0 - {x} * {x})",
                      "atan": f"1.0 / (1.0 + {x} * {x})", "sqrt": f"0.5 / {value}", "exp": value,
                      "log": f"1.0 / {x}", "abs": f"np.sign({x})", "floor": None}[name]
        return value, None if derivative is None else self.scaled(rx, derivative)


SECOND_ARGUMENTS = "P, N, UV, dP, dN, dUV, ddP, ddN, ddUV, out, first, second"


def second_derivative_source(parts):
    """The source of ``second_kernel(P, N, UV, dP, dN, dUV, ddP, ddN, ddUV, out, first,
    second)``: for every point i of (3, k) positions and normals and (2, k) UVs, their first
    rates along x and y ``dP[a, :, i]`` (a = 0, 1) and second rates ``ddP[j, :, i]`` (j: xx,
    xy, yy; likewise dN, ddN, dUV, ddUV), ``out[c, i]`` = part c, ``first[a, c, i]`` its first
    and ``second[j, c, i]`` its second derivatives. The rules and their order are
    core.expression.jet's (second-order forward mode), a structurally zero rate left out as
    there. Emitted from the checked tree only, as :func:`scalar_source` is. None for parts that
    call noise(), which has no second derivatives here."""
    if uses_noise(parts):
        return None
    lines = []
    for name, array, col in (("Px", "P", 0), ("Py", "P", 1), ("Pz", "P", 2), ("Nx", "N", 0), ("Ny", "N", 1),
                             ("Nz", "N", 2), ("u", "UV", 0), ("v", "UV", 1)):
        lines.append(f"{name} = {array}[{col}, i]")
        for a in (0, 1):
            lines.append(f"d{a}_{name} = d{array}[{a}, {col}, i]")
        for j in (0, 1, 2):
            lines.append(f"s{j}_{name} = dd{array}[{j}, {col}, i]")
    emitter = _Jets(lines)
    for c, part in enumerate(parts):
        value, first, second = emitter.node(part)
        lines.append(f"out[{c}, i] = {value}")
        for a in (0, 1):
            lines.append(f"first[{a}, {c}, i] = {first[a] if first else '0.0'}")
        for j in (0, 1, 2):
            lines.append(f"second[{j}, {c}, i] = {second[j] if second else '0.0'}")
    body = "".join(f"        {line}\n" for line in lines)
    helper = _SINCOS if emitter.trig else ""
    return f"{helper}def second_kernel({SECOND_ARGUMENTS}):\n    for i in range(P.shape[1]):\n{body}"


class _Jets(_Derivatives):
    """Emits a checked tree's value, first rates (x, y) and second rates (xx, xy, yy) as numbered
    temporaries: :meth:`node` returns (value, first names or None, second names or None), by
    the rules of core.expression.jet in their order (the tree's walk and temporaries are
    :class:`_Derivatives`')."""

    def each(self, width, fn):
        return tuple(self.let(fn(j)) for j in range(width))

    def scaled(self, rate, factor):
        """jet._scaled: rate * factor, None for a zero rate (a factor of 1.0 leaves it)."""
        if rate is None:
            return None
        if factor == "1.0":
            return rate
        return self.each(len(rate), lambda j: f"{rate[j]} * ({factor})")

    def add(self, *rates):
        """jet._add: the present rates added left to right."""
        present = [r for r in rates if r is not None]
        if not present:
            return None
        out = present[0]
        for r in present[1:]:
            out = self.each(len(out), lambda j, out=out, r=r: f"{out[j]} + {r[j]}")
        return out

    def square(self, d, factor):
        """jet._square(d) times factor."""
        terms = (f"{d[0]} * {d[0]}", f"{d[0]} * {d[1]}", f"{d[1]} * {d[1]}")
        return self.each(3, lambda j: f"({terms[j]}) * ({factor})")

    def product(self, p, q, factor):
        """jet._product(p, q) times factor."""
        terms = (f"2 * {p[0]} * {q[0]}", f"{p[0]} * {q[1]} + {p[1]} * {q[0]}", f"2 * {p[1]} * {q[1]}")
        return self.each(3, lambda j: f"({terms[j]}) * ({factor})")

    def select(self, condition, a, b):
        """jet._select: the rates of the operand chosen (zero for a missing one)."""
        out = []
        for ra, rb, width in ((a[1], b[1], 2), (a[2], b[2], 3)):
            if ra is None and rb is None:
                out.append(None)
            else:
                out.append(self.each(width, lambda j, ra=ra, rb=rb: f"{ra[j] if ra else '0.0'} if {condition} else "
                                                                    f"{rb[j] if rb else '0.0'}"))
        return out

    def rule(self, value, a, b, fa, fb, faa=None, fab=None, fbb=None):
        """jet._binary: partial derivatives as source text (callables of no arguments, emitted
        only when the rates they multiply are not zero)."""
        first, second = [], []
        if a[1] is not None or a[2] is not None:
            ga = fa() if callable(fa) else fa
            first.append(self.scaled(a[1], ga))
            second.append(self.scaled(a[2], ga))
        if b[1] is not None or b[2] is not None:
            gb = fb() if callable(fb) else fb
            first.append(self.scaled(b[1], gb))
            second.append(self.scaled(b[2], gb))
        for mixed, f, p, q in ((False, faa, a[1], a[1]), (True, fab, a[1], b[1]), (False, fbb, b[1], b[1])):
            if f is not None and p is not None and q is not None:
                g = f() if callable(f) else f
                second.append(self.product(p, q, g) if mixed else self.square(p, g))
        return value, self.add(*first), self.add(*second)

    def node(self, node):
        kind = type(node)
        if kind is ast.Constant:
            return repr(float(node.value)), None, None
        if kind is ast.Name:
            if node.id in VARIABLES:
                n = node.id
                return n, (f"d0_{n}", f"d1_{n}"), (f"s0_{n}", f"s1_{n}", f"s2_{n}")
            return repr(float(CONSTANTS[node.id])), None, None
        if kind is ast.UnaryOp:
            x = self.node(node.operand)
            if not isinstance(node.op, ast.USub):
                return x
            return self.let(f"-{x[0]}"), self.scaled(x[1], "-1.0"), self.scaled(x[2], "-1.0")
        if kind is ast.BinOp:
            return self.binary(node)
        if kind is ast.Compare:
            terms = [self.node(t)[0] for t in [node.left, *node.comparators]]
            tests = " & ".join(f"({a} {_SCALAR_COMPARE[type(op)]} {b})"
                               for op, a, b in zip(node.ops, terms, terms[1:]))
            return self.let(f"1.0 if ({tests}) else 0.0"), None, None
        if kind is ast.IfExp:
            test = self.node(node.test)[0]
            a, b = self.node(node.body), self.node(node.orelse)
            chosen = self.let(f"({test}) != 0.0")
            return (self.let(f"{a[0]} if {chosen} else {b[0]}"), *self.select(chosen, a, b))
        return self.call(node.func.id, [self.node(arg) for arg in node.args])

    def apply(self, op, a, b):
        """A binary operation by jet's rule for it."""
        x, y = a[0], b[0]
        if op == "Add":
            return self.let(f"{x} + {y}"), self.add(a[1], b[1]), self.add(a[2], b[2])
        if op == "Sub":
            return (self.let(f"{x} - {y}"), self.add(a[1], self.scaled(b[1], "-1.0")),
                    self.add(a[2], self.scaled(b[2], "-1.0")))
        if op == "Mult":
            return self.rule(self.let(f"{x} * {y}"), a, b, y, x, fab="1.0")
        if op == "Div":
            value = self.let(f"{x} / {y}")
            inv = self.let(f"1.0 / {y}")
            return self.rule(value, a, b, inv, lambda: self.let(f"-{value} * {inv}"),
                               fab=lambda: self.let(f"-{inv} * {inv}"),
                               fbb=lambda: self.let(f"2.0 * {value} * {inv} * {inv}"))
        if op == "pow":
            value = self.let(f"np.power({x}, {y})")
            def fa():
                return self.let(f"{y} * np.power({x}, {y} - 1.0)")

            def faa():
                return self.let(f"{y} * ({y} - 1.0) * np.power({x}, {y} - 2.0)")
            if b[1] is None and b[2] is None:
                return self.rule(value, a, b, fa, None, faa=faa)
            log = self.let(f"np.log({x} if {x} > 0 else np.nan)")
            zero = self.let(f"{value} == 0")
            fb = self.let(f"0.0 if {zero} else {value} * {log}")
            fbb = self.let(f"0.0 if {zero} else {value} * {log} * {log}")
            mixed = f"0.0 if {zero} else np.power({x}, {y} - 1.0) * (1.0 + {y} * {log})"
            return self.rule(value, a, b, fa, fb, faa=faa, fab=lambda: self.let(mixed), fbb=fbb)
        if op == "mod":
            return self.rule(self.let(f"np.mod({x}, {y})"), a, b, "1.0",
                               lambda: self.let(f"-np.floor({x} / {y})"))
        if op in ("min", "max"):
            value = self.let(f"np.{op}imum({x}, {y})")
            chosen = self.let(f"{x} {'<=' if op == 'min' else '>='} {y}")
            return (value, *self.select(chosen, a, b))
        raise ValueError(op)

    def call(self, name, args):
        if name in ("min", "max"):
            out = args[0]
            for arg in args[1:]:
                out = self.apply(name, out, arg)
            return out
        if name == "clamp":
            return self.apply("min", self.apply("max", args[0], args[1]), args[2])
        if name == "mix":
            a, b, t = args
            return self.apply("Add", a, self.apply("Mult", self.apply("Sub", b, a), t))
        if name == "pow":
            return self.apply("pow", *args)
        if name == "atan2":
            (y, x) = args
            r2 = self.let(f"{x[0]} * {x[0]} + {y[0]} * {y[0]}")
            r4 = self.let(f"{r2} * {r2}")
            return self.rule(self.let(f"np.arctan2({y[0]}, {x[0]})"), y, x, lambda: self.let(f"{x[0]} / {r2}"),
                               lambda: self.let(f"-{y[0]} / {r2}"),
                               faa=lambda: self.let(f"-2.0 * {x[0]} * {y[0]} / {r4}"),
                               fab=lambda: self.let(f"({y[0]} * {y[0]} - {x[0]} * {x[0]}) / {r4}"),
                               fbb=lambda: self.let(f"2.0 * {x[0]} * {y[0]} / {r4}"))
        (x,) = args
        v = x[0]
        if name in _VECTOR_CALLS:
            # sine and cosine of one argument share fdlibm's reduction (the grid kernel's)
            self.trig = True
            small = self.let(f"abs({v}) < _REDUCED")
            sin, cos = (self.let(f"_sincos({v}, {shift}) if {small} else np.{fn}({v})")
                        for fn, shift in (("sin", 0), ("cos", 1)))
            value, f1 = (sin, cos) if name == "sin" else (cos, f"-{sin}")
            return self.unary(value, x, f1, f"-{value}")
        if name in ("floor",):
            return self.let(f"np.floor({v})"), None, None
        value = self.let(f"{_SCALAR_FUNCTIONS[name]}({v})")
        f1, f2 = {"tan": (f"1.0 + {value} * {value}", f"2.0 * {value} * (1.0 + {value} * {value})"),
                  "asin": (f"1.0 / np.sqrt(1.0 - {v} * {v})", f"{v} / (1.0 - {v} * {v}) ** 1.5"),
                  "acos": (f"-1.0 / np.sqrt(1.0 - {v} * {v})", f"-{v} / (1.0 - {v} * {v}) ** 1.5"),
                  "atan": (f"1.0 / (1.0 + {v} * {v})", f"-2.0 * {v} / (1.0 + {v} * {v}) ** 2"),
                  "sqrt": (f"0.5 / {value}", f"-0.25 / ({value} * {value} * {value})"),
                  "exp": (value, value), "log": (f"1.0 / {v}", f"-1.0 / ({v} * {v})"),
                  "abs": (f"np.sign({v})", None)}[name]
        return self.unary(value, x, f1, f2)

    def unary(self, value, x, f1, f2):
        """jet._unary: first f1 x', second f1 x'' + f2 x'^2 (f2 None: zero)."""
        if x[1] is None and x[2] is None:
            return value, None, None
        g1 = self.let(f1)
        curve = None
        if f2 is not None and x[1] is not None:
            curve = self.square(x[1], self.let(f2))
        return value, self.scaled(x[1], g1), self.add(self.scaled(x[2], g1), curve)
