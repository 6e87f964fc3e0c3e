"""Forward-mode derivatives: numbers that carry their rates of change along a few directions.

A :class:`Dual` holds a value array ``(k,)`` and its derivatives ``(m, k)`` along ``m``
directions. numpy's ufuncs and ``np.where`` dispatch to it (``__array_ufunc__``,
``__array_function__``), so code written for plain arrays (the expression compiler's
closures) computes exact derivatives when its inputs are Duals: no finite differences, no
step size. Comparisons return plain arrays (their derivative is zero); a function whose
derivative is not finite at a point (``sqrt`` at 0, ``abs`` has none at 0 and gets 0) gives a
non-finite derivative there, which the caller may test.
"""

import numpy as np


class Arithmetic:
    """The operators of Python numbers, through numpy's ufuncs (which dispatch to the
    subclass's ``__array_ufunc__``): shared by :class:`Dual` and ``jet.Jet``."""

    __slots__ = ()

    def __add__(self, other):
        return np.add(self, other)

    def __radd__(self, other):
        return np.add(other, self)

    def __sub__(self, other):
        return np.subtract(self, other)

    def __rsub__(self, other):
        return np.subtract(other, self)

    def __mul__(self, other):
        return np.multiply(self, other)

    def __rmul__(self, other):
        return np.multiply(other, self)

    def __truediv__(self, other):
        return np.divide(self, other)

    def __rtruediv__(self, other):
        return np.divide(other, self)

    def __neg__(self):
        return np.negative(self)


class Dual(Arithmetic):
    """A value ``(k,)`` float64 and its derivatives ``(m, k)`` float64 (None: all zero)."""

    __slots__ = ("value", "rates")
    __array_priority__ = 100

    def __init__(self, value, rates):
        self.value = value
        self.rates = rates

    def __array__(self, dtype=None, copy=None):
        return np.asarray(self.value, dtype=dtype)

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        rule = _RULES.get(ufunc)
        if method != "__call__" or rule is None or kwargs:
            return NotImplemented
        values = [x.value if isinstance(x, Dual) else x for x in inputs]
        rates = [x.rates if isinstance(x, Dual) else None for x in inputs]
        return rule(*values, *rates)

    def __array_function__(self, func, types, args, kwargs):
        if func is not np.where or kwargs or len(args) != 3:
            return NotImplemented
        condition, a, b = args
        condition = np.asarray(condition)
        value = np.where(condition, _value(a), _value(b))
        ra, rb = _rates(a), _rates(b)
        if ra is None and rb is None:
            return Dual(value, None)
        return Dual(value, np.where(condition, 0.0 if ra is None else ra, 0.0 if rb is None else rb))


def _value(x):
    return x.value if isinstance(x, Dual) else x


def _rates(x):
    return x.rates if isinstance(x, Dual) else None


def variable(value, rates):
    """A Dual input: ``value`` (k,), ``rates`` a sequence of ``m`` (k,) arrays, its derivatives
    along the directions."""
    value = np.ascontiguousarray(value, dtype=np.float64)
    return Dual(value, np.array(rates, dtype=np.float64).reshape(len(rates), value.size))


def split(x, k, m):
    """(value (k,), rates (m, k)) of a Dual or a plain result (a constant has zero rates)."""
    if isinstance(x, Dual):
        value = np.broadcast_to(np.asarray(x.value, dtype=np.float64), (k,))
        rates = np.zeros((m, k)) if x.rates is None else np.broadcast_to(x.rates, (m, k))
        return np.array(value), np.array(rates)
    return np.array(np.broadcast_to(np.asarray(x, dtype=np.float64), (k,))), np.zeros((m, k))


def _scaled(rate, factor):
    """rate * factor, with None for a zero rate."""
    return None if rate is None else rate * factor


def _sum(*rates):
    present = [r for r in rates if r is not None]
    if not present:
        return None
    out = present[0]
    for r in present[1:]:
        out = out + r
    return out


def _unary(fn, derivative):
    """A rule for ``fn(x)`` with ``derivative(x, fn(x))``."""
    def rule(x, rx):
        value = fn(x)
        return Dual(value, None if rx is None else rx * derivative(x, value))
    return rule


def _power(a, b, ra, rb):
    value = np.power(a, b)
    rate_a = None if ra is None else ra * (b * np.power(a, b - 1.0))
    rate_b = None
    if rb is not None:
        # d/db a^b = a^b log a, zero where a^b is 0 (a = 0, b > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            rate_b = rb * np.where(value == 0, 0.0, value * np.log(np.where(a > 0, a, np.nan)))
    return Dual(value, _sum(rate_a, rate_b))


def _divide(a, b, ra, rb):
    value = np.divide(a, b)
    return Dual(value, _sum(_scaled(ra, 1.0 / b), _scaled(rb, -value / b)))


def _mod(a, b, ra, rb):
    # a % b = a - floor(a / b) b
    return Dual(np.mod(a, b), _sum(ra, _scaled(rb, -np.floor(np.divide(a, b)))))


def _choose(fn, pick_first):
    """min or max: numpy's value (NaN propagates), the rate of the operand chosen."""
    def rule(a, b, ra, rb):
        value = fn(a, b)
        first = pick_first(a, b)
        if ra is None and rb is None:
            return Dual(value, None)
        return Dual(value, np.where(first, 0.0 if ra is None else ra, 0.0 if rb is None else rb))
    return rule


def _atan2(y, x, ry, rx):
    r2 = x * x + y * y
    return Dual(np.arctan2(y, x), _sum(_scaled(ry, x / r2), _scaled(rx, -y / r2)))


def _compare(fn):
    def rule(a, b, ra, rb):
        return fn(a, b)
    return rule


_RULES = {
    np.add: lambda a, b, ra, rb: Dual(np.add(a, b), _sum(ra, rb)),
    np.subtract: lambda a, b, ra, rb: Dual(np.subtract(a, b), _sum(ra, _scaled(rb, -1.0))),
    np.multiply: lambda a, b, ra, rb: Dual(np.multiply(a, b), _sum(_scaled(ra, b), _scaled(rb, a))),
    np.divide: _divide,
    np.power: _power,
    np.remainder: _mod,
    np.negative: lambda a, ra: Dual(np.negative(a), _scaled(ra, -1.0)),
    np.positive: lambda a, ra: Dual(a, ra),
    np.sin: _unary(np.sin, lambda x, v: np.cos(x)),
    np.cos: _unary(np.cos, lambda x, v: -np.sin(x)),
    np.tan: _unary(np.tan, lambda x, v: 1.0 + v * v),
    np.arcsin: _unary(np.arcsin, lambda x, v: 1.0 / np.sqrt(1.0 - x * x)),
    np.arccos: _unary(np.arccos, lambda x, v: -1.0 / np.sqrt(1.0 - x * x)),
    np.arctan: _unary(np.arctan, lambda x, v: 1.0 / (1.0 + x * x)),
    np.sqrt: _unary(np.sqrt, lambda x, v: 0.5 / v),
    np.exp: _unary(np.exp, lambda x, v: v),
    np.log: _unary(np.log, lambda x, v: 1.0 / x),
    np.absolute: _unary(np.absolute, lambda x, v: np.sign(x)),
    np.floor: lambda a, ra: Dual(np.floor(a), None),
    np.arctan2: _atan2,
    np.minimum: _choose(np.minimum, lambda a, b: a <= b),
    np.maximum: _choose(np.maximum, lambda a, b: a >= b),
    np.less: _compare(np.less),
    np.less_equal: _compare(np.less_equal),
    np.greater: _compare(np.greater),
    np.greater_equal: _compare(np.greater_equal),
}
