"""Polynomial surrogates of non-polynomial terms, with rigorous remainder bounds.

A non-polynomial term g(s) of one state s on its interval [a, b] — sin(phi), tanh(x2),
sqrt(x1 + 2), 1/(1 + x1**2), exp(sin(x1)): any maximal subexpression of the spec language that
is not a polynomial and depends on a single state — is replaced, for the SOS program only, by

    g(s) = p(s) + r(s),   |r(s)| ≤ ε₀,   |r′(s)| ≤ ε₁   on [a, b],

p the Chebyshev interpolant of degree d. The remainder enters the dynamics' value and
Jacobian as two bounded quantities ρ ∈ [−ε₀, ε₀], ρ′ ∈ [−ε₁, ε₁] that C1 is affine in (see
:meth:`arccm.synthesis.base.Formulation.impose_negative`), so the certificate holds for the
*true* g (``verify`` always evaluates the true functions).

The bounds: on a grid of spacing h, |r| ≤ max_grid |r| + (h²/8)·sup|r″| and
|r′| ≤ max_grid |r′| + (h²/8)·sup|r‴| (the error of linear interpolation between grid
points), with sup|r^(j)| ≤ sup|g^(j)| + sup|p^(j)|; sup|g^(j)| is bounded by interval
arithmetic on the symbolic derivative over 64 sub-intervals (:mod:`arccm.model.intervals`), and
sup|p^(j)| ≤ Σ_k |c_k| T_k^(j)(1) (2/(b − a))^j (Markov: |T_k^(j)| ≤ T_k^(j)(1) on [−1, 1]).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy
from numpy.polynomial import chebyshev as C

from . import intervals

GRID = 20_001
PIECES = 64  # sub-intervals for the interval bounds of sup|g″|, sup|g‴|
MAX_DEGREE = 20


@dataclass(eq=False)
class Surrogate:
    """g(state) ≈ p(state) on [a, b] with |g − p| ≤ bound and |g′ − p′| ≤ derivative_bound."""

    term: sympy.Expr  # g, e.g. sin(phi)
    state: str
    interval: tuple[float, float]
    degree: int
    coefficients: list[float]  # Chebyshev coefficients in t = (2s − a − b)/(b − a)
    bound: float
    derivative_bound: float

    @property
    def function(self) -> str:
        """The outermost function of g ("sin", "sqrt", "pow", ...)."""
        if isinstance(self.term, sympy.Pow):
            return "sqrt" if self.term.exp == sympy.Rational(1, 2) else "pow"
        return type(self.term).__name__

    @property
    def value_variable(self) -> str:
        return f"rho.{self.term}"

    @property
    def derivative_variable(self) -> str:
        return f"drho.{self.term}"

    def polynomial(self, s: sympy.Symbol) -> sympy.Expr:
        """p(s) as a sympy polynomial in s."""
        a, b = self.interval
        t = (2 * s - a - b) / (b - a)
        mono = C.cheb2poly(np.array(self.coefficients))
        return sympy.expand(sum(sympy.Float(c) * t**k for k, c in enumerate(mono)))

    def evaluate(self, s, derivative: bool = False) -> np.ndarray:
        a, b = self.interval
        t = (2 * np.asarray(s, dtype=float) - a - b) / (b - a)
        c = np.array(self.coefficients)
        if derivative:
            return C.chebval(t, C.chebder(c)) * 2 / (b - a)
        return C.chebval(t, c)

    def record(self) -> dict:
        return {
            "term": str(self.term),
            "function": self.function,
            "state": self.state,
            "interval": list(self.interval),
            "degree": self.degree,
            "chebyshev_coefficients": self.coefficients,
            "bound": self.bound,
            "derivative_bound": self.derivative_bound,
        }


def _markov(c: np.ndarray, j: int, scale: float) -> float:
    """sup over [a, b] of |p^(j)| ≤ Σ_k |c_k| T_k^(j)(1) scale^j."""
    k = np.arange(len(c), dtype=float)
    factor = np.ones_like(k)
    for i in range(j):
        factor *= (k**2 - i**2) / (2 * i + 1)
    return float(np.sum(np.abs(c) * np.maximum(factor, 0.0)) * scale**j)


def _numeric(expr, s: sympy.Symbol):
    f = sympy.lambdify(s, expr, "numpy")
    return lambda v: np.broadcast_to(np.asarray(f(v), dtype=float), np.shape(v))


def _sup_abs(expr, state: str, a: float, b: float) -> float:
    """An upper bound of |expr| on [a, b] by interval arithmetic on PIECES sub-intervals."""
    edges = np.linspace(a, b, PIECES + 1)
    return max(
        intervals.abs_bound(expr, {state: (lo, hi)})
        for lo, hi in zip(edges[:-1], edges[1:], strict=True)
    )


def build(term, state: str, interval, degree=None, tolerance=1e-4) -> Surrogate:
    """The surrogate of ``term`` (a sympy expression in ``state`` alone) on ``interval``: the
    given degree, or the smallest with both bounds at most ``tolerance``. Raises ValueError
    if g is not smooth on the interval (its derivatives cannot be bounded there)."""
    x = sympy.Symbol(state)
    if not isinstance(term, sympy.Basic):
        raise TypeError(
            "build() takes a sympy expression (parse text with arccm.model.expressions)"
        )
    a, b = map(float, interval)
    g, dg = _numeric(term, x), _numeric(sympy.diff(term, x), x)
    try:
        sup2 = _sup_abs(sympy.diff(term, x, 2), state, a, b)
        sup3 = _sup_abs(sympy.diff(term, x, 3), state, a, b)
    except (ValueError, ZeroDivisionError, OverflowError) as exc:
        raise ValueError(f"{term} is not smooth on {state} in [{a:g}, {b:g}] ({exc})") from None
    degrees = [degree] if degree is not None else range(1, MAX_DEGREE + 1)
    s = np.linspace(a, b, GRID)
    h = (b - a) / (GRID - 1)
    scale = 2 / (b - a)
    for d in degrees:
        c = C.chebinterpolate(lambda t: g(0.5 * (b - a) * t + 0.5 * (a + b)), d)
        # coefficients at rounding level (the even ones of an odd function) are exactly zero,
        # so the surrogate keeps g's parity and the sign symmetries of the system; the bounds
        # below are those of this cleaned polynomial
        c[np.abs(c) <= 1e-13 * np.abs(c).sum()] = 0.0
        t = (2 * s - a - b) / (b - a)
        r = np.abs(g(s) - C.chebval(t, c)).max()
        dr = np.abs(dg(s) - C.chebval(t, C.chebder(c)) * scale).max()
        # between grid points: |r| <= the larger end value + (h²/8) sup|r″| (linear
        # interpolation error), and the same for r′ with sup|r‴|
        e0 = r + h * h / 8 * (sup2 + _markov(c, 2, scale))
        e1 = dr + h * h / 8 * (sup3 + _markov(c, 3, scale))
        # rounding of the evaluations above: a relative 1e-12 of the magnitudes involved
        e0 += 1e-12 * (1 + np.abs(c).sum())
        e1 += 1e-12 * (1 + _markov(c, 1, scale))
        if not (np.isfinite(e0) and np.isfinite(e1)):
            raise ValueError(f"{term} is not finite on {state} in [{a:g}, {b:g}]")
        if degree is not None or max(e0, e1) <= tolerance:
            return Surrogate(term, state, (a, b), d, c.tolist(), float(e0), float(e1))
    raise ValueError(
        f"{term} on [{a:g}, {b:g}] needs more than degree {MAX_DEGREE} for "
        f"tolerance {tolerance:g}; raise surrogate_tolerance or shrink the domain"
    )


def substitute(expr_matrix: sympy.Matrix, surrogates: list[Surrogate], states: list[str]):
    """(F, A) of ``expr_matrix`` with every g(s) replaced by p(s) + ρ and its derivative by
    p′(s) + ρ′ — polynomials in the states and the remainder variables."""
    x = sympy.symbols(states)
    remainder = {}
    for k, sur in enumerate(surrogates):
        remainder[sur] = sympy.Function(f"R{k}")(sympy.Symbol(sur.state))
    # at once: a term inside another (cos x in 1/(2 + cos x)) must not be replaced inside it
    replaced = expr_matrix.xreplace(
        {sur.term: sur.polynomial(sympy.Symbol(sur.state)) + R for sur, R in remainder.items()}
    )
    jac = replaced.jacobian(sympy.Matrix(x))
    for sur, R in remainder.items():
        jac = jac.subs(
            sympy.Derivative(R, sympy.Symbol(sur.state)), sympy.Symbol(sur.derivative_variable)
        )
    F = replaced.subs({R: sympy.Symbol(sur.value_variable) for sur, R in remainder.items()})
    A = jac.subs({R: sympy.Symbol(sur.value_variable) for sur, R in remainder.items()})
    return sympy.expand(F), sympy.expand(A)


def replace_values(expr_matrix: sympy.Matrix, surrogates: list[Surrogate]) -> sympy.Matrix:
    """``expr_matrix`` (any shape) with every g(s) replaced by p(s) + ρ (values only)."""
    values = {
        sur.term: sur.polynomial(sympy.Symbol(sur.state)) + sympy.Symbol(sur.value_variable)
        for sur in surrogates
    }
    return sympy.expand(expr_matrix.xreplace(values))


def _is_polynomial_node(e) -> bool:
    if isinstance(e, sympy.Pow):
        return e.exp.is_Integer and e.exp >= 0
    return not isinstance(e, sympy.Function)


def find(exprs, states: list[str]) -> list[tuple[sympy.Expr, str]]:
    """The (term, state) pairs of the maximal non-polynomial subexpressions of ``exprs`` that
    depend on the states; raises ValueError naming a term that depends on more than one
    state (or on anything else), which has no univariate surrogate."""
    names = {sympy.Symbol(n) for n in states}
    found = []
    for e in exprs:
        walk = sympy.preorder_traversal(e)
        for sub in walk:
            if _is_polynomial_node(sub) or not (sub.free_symbols & names):
                continue
            walk.skip()  # the whole term gets one surrogate
            free = sub.free_symbols
            if len(free) != 1 or not free <= names:
                raise ValueError(
                    f"{sub} has no surrogate: a non-polynomial term that C1 must bound (in an "
                    "unactuated row, or multiplying a parameter in rigorous mode) must depend "
                    "on a single state (e.g. sin(phi), sqrt(x1 + 2))"
                )
            if all(sub != t for t, _ in found):
                found.append((sub, str(next(iter(free)))))
    return found
