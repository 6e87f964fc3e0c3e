"""Second-order forward-mode derivatives along two directions: numbers that carry their first
and second rates of change.

A :class:`Jet` holds a value array (any shape ``s``), its first derivatives ``(*s, 2)`` along
the directions x and y, and its second derivatives ``(*s, 3)``: xx, xy, yy. The direction axes
are the last ones, so that Jets of different shapes combine by numpy's broadcasting (a ``(k,)``
Jet times a ``(3, k)`` one). numpy's ufuncs, ``np.where`` and ``np.stack`` dispatch to it, as
they do to :class:`~core.expression.dual.Dual` (the first-order numbers of the expression
language, whose rules these extend): the expression compiler's closures and the smooth base's
formulas (``core/smooth.py``) compute exact second derivatives when their inputs are Jets.
Comparisons return plain arrays; a function whose derivatives are not finite at a point
(``sqrt`` at 0) gives non-finite derivatives there, which the caller may test. ``abs`` has a
zero second derivative (its kink at 0 gets a first derivative of 0, as with Duals).

For ``f(a, b)`` with partial derivatives ``f_a, f_b, f_aa, f_ab, f_bb``:

    d f  = f_a d a + f_b d b
    dd f = f_a dd a + f_b dd b + f_aa (d a)^2 + f_ab (d a d b + d b d a) + f_bb (d b)^2

where ``(d a)^2`` holds ``(a_x a_x, a_x a_y, a_y a_y)``.
"""

import numpy as np

from .dual import Arithmetic
from .dual import _sum as _add  # the present terms added in order


class Jet(Arithmetic):
    """A value (float64 array or scalar), its first derivatives ``(..., 2)`` and second
    derivatives ``(..., 3)`` (xx, xy, yy); None for a derivative that is zero. ``order`` 1: a
    number whose second derivatives are not wanted (they are left out of everything computed
    from it, which is then of order 1 too)."""

    __slots__ = ("value", "first", "second", "order")
    __array_priority__ = 100

    def __init__(self, value, first=None, second=None, order=2):
        self.value = value
        self.first = first
        self.second = None if order == 1 else second
        self.order = order

    def __array__(self, dtype=None, copy=None):
        return np.asarray(self.value, dtype=dtype)

    def __getitem__(self, index):
        """The Jet of ``value[index]`` (the index applies to the value's own axes)."""
        if not isinstance(index, tuple):
            index = (index,)
        rates = index + (slice(None),)
        return Jet(self.value[index], None if self.first is None else self.first[rates],
                   None if self.second is None else self.second[rates], self.order)

    @property
    def shape(self):
        return np.shape(self.value)

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        rule = _RULES.get(ufunc)
        if method != "__call__" or rule is None or kwargs:
            return NotImplemented
        return rule(*[_jet(x) for x in inputs])

    def __array_function__(self, func, types, args, kwargs):
        if func is np.where and not kwargs and len(args) == 3:
            return _where(*args)
        if func is np.stack:
            return _stack(*args, **kwargs)
        return NotImplemented

    def __pow__(self, other):
        return np.power(self, other)

    def __rpow__(self, other):
        return np.power(other, self)

    def __mod__(self, other):
        return np.remainder(self, other)

    def __neg__(self):
        return np.negative(self)

    def __pos__(self):
        return self

    def __lt__(self, other):
        return np.less(self, other)

    def __le__(self, other):
        return np.less_equal(self, other)

    def __gt__(self, other):
        return np.greater(self, other)

    def __ge__(self, other):
        return np.greater_equal(self, other)

    def __eq__(self, other):
        return np.equal(self, other)

    def __ne__(self, other):
        return np.not_equal(self, other)

    __hash__ = None


def variable(value, first, second=None):
    """A Jet input: ``value`` (...), ``first`` its derivatives (..., 2), ``second`` (..., 3) or
    None (zero)."""
    value = np.asarray(value, dtype=np.float64)
    first = np.asarray(first, dtype=np.float64)
    second = None if second is None else np.asarray(second, dtype=np.float64)
    return Jet(value, first, second)


def parts(x, shape):
    """(value, first (*shape, 2), second (*shape, 3)) of a Jet or a plain result, broadcast to
    ``shape`` (a constant has zero derivatives)."""
    if not isinstance(x, Jet):
        x = Jet(x)
    value = np.array(np.broadcast_to(np.asarray(x.value, dtype=np.float64), shape))
    first = np.zeros(shape + (2,)) if x.first is None else np.array(np.broadcast_to(x.first, shape + (2,)))
    second = np.zeros(shape + (3,)) if x.second is None else np.array(np.broadcast_to(x.second, shape + (3,)))
    return value, first, second


def _col(factor):
    """A factor of the values, shaped to multiply derivatives (a trailing axis added)."""
    return np.asarray(factor)[..., None]


def _square(d):
    """(d_x d_x, d_x d_y, d_y d_y) of first derivatives (..., 2)."""
    return np.stack([d[..., 0] * d[..., 0], d[..., 0] * d[..., 1], d[..., 1] * d[..., 1]], axis=-1)


def _product(p, q):
    """(2 p_x q_x, p_x q_y + p_y q_x, 2 p_y q_y): the symmetric product of two first rates."""
    return np.stack([2 * p[..., 0] * q[..., 0], p[..., 0] * q[..., 1] + p[..., 1] * q[..., 0],
                     2 * p[..., 1] * q[..., 1]], axis=-1)


def _scaled(rate, factor):
    if rate is None:
        return None
    if np.ndim(factor) == 0 and factor == 1.0:
        return rate
    return rate * _col(factor)


def _unary(fn, first, second):
    """A rule for ``fn(x)`` with ``first(x, fn(x))`` and ``second(x, fn(x))`` its derivatives
    (``second`` None: zero)."""
    def rule(x):
        value = fn(x.value)
        if x.first is None and x.second is None:
            return Jet(value, order=x.order)
        f1 = first(x.value, value)
        curve = None
        if second is not None and x.first is not None and x.order == 2:
            curve = _square(x.first) * _col(second(x.value, value))
        return Jet(value, _scaled(x.first, f1), _add(_scaled(x.second, f1), curve), x.order)
    return rule


def _binary(value, a, b, fa, fb, faa=None, fab=None, fbb=None):
    """The Jet of ``f(a, b) = value`` from its partial derivatives (arrays or callables of no
    arguments, evaluated only when the rates they multiply are not zero; None: zero)."""
    def get(f):
        return f() if callable(f) else f
    order = min(a.order, b.order)
    if order == 1:
        faa = fab = fbb = None
    first, second = [], []
    if a.first is not None or a.second is not None:
        ga = get(fa)
        first.append(_scaled(a.first, ga))
        second.append(_scaled(a.second, ga))
    if b.first is not None or b.second is not None:
        gb = get(fb)
        first.append(_scaled(b.first, gb))
        second.append(_scaled(b.second, gb))
    if faa is not None and a.first is not None:
        second.append(_square(a.first) * _col(get(faa)))
    if fab is not None and a.first is not None and b.first is not None:
        second.append(_product(a.first, b.first) * _col(get(fab)))
    if fbb is not None and b.first is not None:
        second.append(_square(b.first) * _col(get(fbb)))
    return Jet(value, _add(*first), _add(*second), order)


def _mul(a, b):
    return _binary(np.multiply(a.value, b.value), a, b, b.value, a.value, fab=1.0)


def _div(a, b):
    value = np.divide(a.value, b.value)
    inv = np.divide(1.0, b.value)
    return _binary(value, a, b, inv, lambda: -value * inv, fab=lambda: -inv * inv,
                   fbb=lambda: 2.0 * value * inv * inv)


def _power(a, b):
    value = np.power(a.value, b.value)
    if b.first is None and b.second is None:
        e = b.value
        return _binary(value, a, b, lambda: e * np.power(a.value, e - 1.0), None,
                       faa=lambda: e * (e - 1.0) * np.power(a.value, e - 2.0))
    # d/db a^b = a^b log a (zero where a^b is 0: a = 0, b > 0), as the first-order rules
    with np.errstate(divide="ignore", invalid="ignore"):
        log = np.log(np.where(np.asarray(a.value) > 0, a.value, np.nan))
        zero = np.asarray(value) == 0
        fb = np.where(zero, 0.0, value * log)
        fbb = np.where(zero, 0.0, value * log * log)
    e = b.value
    return _binary(value, a, b, lambda: e * np.power(a.value, e - 1.0), fb,
                   faa=lambda: e * (e - 1.0) * np.power(a.value, e - 2.0),
                   fab=lambda: np.where(zero, 0.0, np.power(a.value, e - 1.0) * (1.0 + e * log)), fbb=fbb)


def _mod(a, b):
    # a % b = a - floor(a / b) b
    return _binary(np.mod(a.value, b.value), a, b, 1.0, lambda: -np.floor(np.divide(a.value, b.value)))


def _atan2(y, x):
    r2 = x.value * x.value + y.value * y.value
    r4 = r2 * r2
    return _binary(np.arctan2(y.value, x.value), y, x, lambda: x.value / r2, lambda: -y.value / r2,
                   faa=lambda: -2.0 * x.value * y.value / r4, fab=lambda: (y.value * y.value - x.value * x.value) / r4,
                   fbb=lambda: 2.0 * x.value * y.value / r4)


def _select(condition, a, b):
    """The Jet of ``np.where(condition, a, b)`` (plain operands have zero derivatives)."""
    value = np.where(condition, a.value, b.value)
    rates = []
    for name in ("first", "second"):
        ra, rb = getattr(a, name), getattr(b, name)
        rates.append(None if ra is None and rb is None else
                     np.where(_col(condition), 0.0 if ra is None else ra, 0.0 if rb is None else rb))
    return Jet(value, *rates, order=min(a.order, b.order))


def _choose(fn, pick_first):
    """min or max: numpy's value (NaN propagates), the derivatives of the operand chosen."""
    def rule(a, b):
        chosen = _select(pick_first(a.value, b.value), a, b)
        return Jet(fn(a.value, b.value), chosen.first, chosen.second, chosen.order)
    return rule


def _jet(x):
    return x if isinstance(x, Jet) else Jet(x)


def _where(condition, a, b):
    return _select(np.asarray(condition), _jet(a), _jet(b))


def _stack(arrays, axis=0):
    """np.stack of Jets and arrays along a value axis (0 or a negative one counted on the values)."""
    jets = [_jet(x) for x in arrays]
    shape = np.broadcast_shapes(*(np.shape(j.value) for j in jets))
    ndim = len(shape) + 1
    axis = axis if axis >= 0 else axis + ndim
    rate_axis = axis  # the value axes come first, the direction axis last
    value = np.stack([np.broadcast_to(j.value, shape) for j in jets], axis=axis)
    out = [value]
    for name, width in (("first", 2), ("second", 3)):
        if all(getattr(j, name) is None for j in jets):
            out.append(None)
            continue
        out.append(np.stack([np.zeros(shape + (width,)) if getattr(j, name) is None else
                             np.broadcast_to(getattr(j, name), shape + (width,)) for j in jets], axis=rate_axis))
    return Jet(*out, order=min(j.order for j in jets))


def _compare(fn):
    def rule(a, b):
        return fn(a.value, b.value)
    return rule


def _constant_rates(fn):
    def rule(x):
        return Jet(fn(x.value), order=x.order)
    return rule


_RULES = {
    np.add: lambda a, b: Jet(np.add(a.value, b.value), _add(a.first, b.first), _add(a.second, b.second),
                             min(a.order, b.order)),
    np.subtract: lambda a, b: Jet(np.subtract(a.value, b.value), _add(a.first, _scaled(b.first, -1.0)),
                                  _add(a.second, _scaled(b.second, -1.0)), min(a.order, b.order)),
    np.multiply: _mul,
    np.divide: _div,
    np.true_divide: _div,
    np.power: _power,
    np.remainder: _mod,
    np.negative: lambda a: Jet(np.negative(a.value), _scaled(a.first, -1.0), _scaled(a.second, -1.0), a.order),
    np.positive: lambda a: a,
    np.sin: _unary(np.sin, lambda x, v: np.cos(x), lambda x, v: -v),
    np.cos: _unary(np.cos, lambda x, v: -np.sin(x), lambda x, v: -v),
    np.tan: _unary(np.tan, lambda x, v: 1.0 + v * v, lambda x, v: 2.0 * v * (1.0 + v * v)),
    np.arcsin: _unary(np.arcsin, lambda x, v: 1.0 / np.sqrt(1.0 - x * x), lambda x, v: x / (1.0 - x * x) ** 1.5),
    np.arccos: _unary(np.arccos, lambda x, v: -1.0 / np.sqrt(1.0 - x * x), lambda x, v: -x / (1.0 - x * x) ** 1.5),
    np.arctan: _unary(np.arctan, lambda x, v: 1.0 / (1.0 + x * x), lambda x, v: -2.0 * x / (1.0 + x * x) ** 2),
    np.sqrt: _unary(np.sqrt, lambda x, v: 0.5 / v, lambda x, v: -0.25 / (v * v * v)),
    np.exp: _unary(np.exp, lambda x, v: v, lambda x, v: v),
    np.log: _unary(np.log, lambda x, v: 1.0 / x, lambda x, v: -1.0 / (x * x)),
    np.absolute: _unary(np.absolute, lambda x, v: np.sign(x), None),
    np.floor: _constant_rates(np.floor),
    np.sign: _constant_rates(np.sign),
    np.arctan2: _atan2,
    np.minimum: _choose(np.minimum, lambda a, b: a <= b),
    np.maximum: _choose(np.maximum, lambda a, b: a >= b),
    np.less: _compare(np.less),
    np.less_equal: _compare(np.less_equal),
    np.greater: _compare(np.greater),
    np.greater_equal: _compare(np.greater_equal),
    np.equal: _compare(np.equal),
    np.not_equal: _compare(np.not_equal),
}
