"""Outer bounds of an expression over a box, by interval arithmetic on its sympy tree.

``bound(expr, box)`` returns (lo, hi) with lo ≤ expr(x) ≤ hi for every x in the box (up to
floating-point rounding, widened by a relative 1e-12). Supported: numbers, symbols, + and ×,
integer powers, rational powers of positive intervals, and the spec language's functions
(monotone ones through their ends, tan between two poles, sin and cos through their extrema,
cosh and sech through |x|).
"""

from __future__ import annotations

import math

import sympy

_INCREASING = {
    "exp": math.exp,
    "tanh": math.tanh,
    "atan": math.atan,
    "asin": math.asin,
    "sinh": math.sinh,
    "log": math.log,
    "sqrt": math.sqrt,
}
_DECREASING = {"acos": math.acos}


def bound(expr, box: dict[str, tuple[float, float]]) -> tuple[float, float]:
    if not isinstance(expr, sympy.Basic | int | float):
        raise TypeError(
            "bound() takes a sympy expression (parse text with arccm.model.expressions)"
        )
    lo, hi = _iv(sympy.sympify(expr, strict=True), box)
    pad = 1e-12 * max(1.0, abs(lo), abs(hi))
    return lo - pad, hi + pad


def abs_bound(expr, box) -> float:
    lo, hi = bound(expr, box)
    return max(abs(lo), abs(hi))


def _mul(a, b):
    p = [a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]]
    return min(p), max(p)


def _pow(a, k: int):
    if k == 0:
        return 1.0, 1.0
    lo, hi = a[0] ** k, a[1] ** k
    if k % 2 == 0:
        top = max(lo, hi)
        return (0.0 if a[0] <= 0 <= a[1] else min(lo, hi)), top
    return lo, hi


def _trig(a, fn, peaks):
    """sin/cos on [a0, a1]: the ends, plus ±1 where a peak (shifted by 2πk) lies inside."""
    lo, hi = min(fn(a[0]), fn(a[1])), max(fn(a[0]), fn(a[1]))
    if a[1] - a[0] >= 2 * math.pi:
        return -1.0, 1.0
    for peak, value in peaks:
        k = math.ceil((a[0] - peak) / (2 * math.pi))
        if peak + 2 * math.pi * k <= a[1]:
            lo, hi = min(lo, value), max(hi, value)
    return lo, hi


def _iv(e, box):
    if e.is_Number:
        v = float(e)
        return v, v
    if e.is_Symbol:
        if str(e) not in box:
            raise ValueError(f"no interval for {e}")
        return tuple(map(float, box[str(e)]))
    if e.is_Add:
        lo = hi = 0.0
        for arg in e.args:
            a = _iv(arg, box)
            lo, hi = lo + a[0], hi + a[1]
        return lo, hi
    if e.is_Mul:
        out = (1.0, 1.0)
        for arg in e.args:
            out = _mul(out, _iv(arg, box))
        return out
    if e.is_Pow and e.exp.is_Integer:
        k = int(e.exp)
        base = _iv(e.base, box)
        if k >= 0:
            return _pow(base, k)
        if base[0] <= 0 <= base[1]:
            raise ValueError(f"{e}: the base's interval contains 0")
        inv = (1.0 / base[1], 1.0 / base[0])
        return _pow(inv, -k)
    if e.is_Pow and e.exp.is_Rational:
        q = float(e.exp)
        base = _iv(e.base, box)
        if base[0] < 0 or (q < 0 and base[0] == 0):
            raise ValueError(
                f"{e}: the base's interval [{base[0]:g}, {base[1]:g}] leaves its domain"
            )
        ends = base[0] ** q, base[1] ** q
        return min(ends), max(ends)
    if isinstance(e, sympy.Function) and len(e.args) == 1:
        name = type(e).__name__
        a = _iv(e.args[0], box)
        if name in _INCREASING:
            f = _INCREASING[name]
            return f(a[0]), f(a[1])
        if name in _DECREASING:
            f = _DECREASING[name]
            return f(a[1]), f(a[0])
        if name == "tan":
            k = math.floor((a[0] + math.pi / 2) / math.pi)
            if a[1] >= math.pi / 2 + k * math.pi:  # a pole inside
                raise ValueError(f"{e}: a pole of tan lies in [{a[0]:g}, {a[1]:g}]")
            return math.tan(a[0]), math.tan(a[1])
        if name == "sin":
            return _trig(a, math.sin, [(math.pi / 2, 1.0), (-math.pi / 2, -1.0)])
        if name == "cos":
            return _trig(a, math.cos, [(0.0, 1.0), (math.pi, -1.0)])
        if name in ("cosh", "sech"):
            m = 0.0 if a[0] <= 0 <= a[1] else min(abs(a[0]), abs(a[1]))
            M = max(abs(a[0]), abs(a[1]))
            if name == "cosh":
                return math.cosh(m), math.cosh(M)
            return 1.0 / math.cosh(M), 1.0 / math.cosh(m)
    raise ValueError(f"cannot bound {e} by interval arithmetic")
