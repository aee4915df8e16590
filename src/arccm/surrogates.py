"""Polynomial surrogates of non-polynomial terms, with rigorous remainder bounds.

A term g(s) of one state s on its interval [a, b] is replaced, for the SOS program only, by

    g(s) = p(s) + r(s),   |r(s)| ≤ ε₀,   |r′(s)| ≤ ε₁   on [a, b],

p the Chebyshev interpolant of degree d. The remainder enters the dynamics' value and
Jacobian as two bounded quantities ρ ∈ [−ε₀, ε₀], ρ′ ∈ [−ε₁, ε₁] that C1 is affine in, so C1
is imposed at their vertices and the certificate holds for the *true* g (``verify`` always
evaluates the true functions).

The bounds: on a grid of spacing h, |r| ≤ max_grid |r| + (h²/8)·sup|r″| and
|r′| ≤ max_grid |r′| + (h²/8)·sup|r‴| (the error of linear interpolation between grid
points), with sup|r^(j)| ≤ sup|g^(j)| + sup|p^(j)|; sup|g^(j)| is
known in closed form for the supported functions (1 for sin and cos, e^b for exp) and
sup|p^(j)| ≤ Σ_k |c_k| T_k^(j)(1) (2/(b − a))^j (Markov: |T_k^(j)| ≤ T_k^(j)(1) on [−1, 1]).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import sympy
from numpy.polynomial import chebyshev as C

#: functions with a closed-form bound on every derivative over an interval [a, b]
SUPPORTED = {
    "sin": (np.sin, np.cos, lambda a, b: 1.0),
    "cos": (np.cos, lambda s: -np.sin(s), lambda a, b: 1.0),
    "exp": (np.exp, np.exp, lambda a, b: math.exp(b)),
}
GRID = 20_001
MAX_DEGREE = 20


@dataclass(eq=False)
class Surrogate:
    """g(state) ≈ p(state) on [a, b] with |g − p| ≤ bound and |g′ − p′| ≤ derivative_bound."""

    function: str
    state: str
    interval: tuple[float, float]
    degree: int
    coefficients: list[float]  # Chebyshev coefficients in t = (2s − a − b)/(b − a)
    bound: float
    derivative_bound: float

    @property
    def value_variable(self) -> str:
        return f"rho.{self.function}({self.state})"

    @property
    def derivative_variable(self) -> str:
        return f"drho.{self.function}({self.state})"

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


def build(function: str, state: str, interval, degree=None, tolerance=1e-4) -> Surrogate:
    """The surrogate of ``function(state)`` on ``interval``: the given degree, or the smallest
    with both bounds at most ``tolerance``."""
    g, dg, sup = SUPPORTED[function]
    a, b = map(float, interval)
    degrees = [degree] if degree is not None else range(1, MAX_DEGREE + 1)
    s = np.linspace(a, b, GRID)
    h = (b - a) / (GRID - 1)
    scale = 2 / (b - a)
    for d in degrees:
        c = C.chebinterpolate(lambda t, g=g: g(0.5 * (b - a) * t + 0.5 * (a + b)), d)
        t = (2 * s - a - b) / (b - a)
        r = np.abs(g(s) - C.chebval(t, c)).max()
        dr = np.abs(dg(s) - C.chebval(t, C.chebder(c)) * scale).max()
        # between grid points: |r| <= the larger end value + (h²/8) sup|r″| (linear
        # interpolation error), and the same for r′ with sup|r‴|
        e0 = r + h * h / 8 * (sup(a, b) + _markov(c, 2, scale))
        e1 = dr + h * h / 8 * (sup(a, b) + _markov(c, 3, scale))
        # rounding of the evaluations above: a relative 1e-12 of the magnitudes involved
        e0 += 1e-12 * (1 + np.abs(c).sum())
        e1 += 1e-12 * (1 + _markov(c, 1, scale))
        if degree is not None or max(e0, e1) <= tolerance:
            return Surrogate(function, state, (a, b), d, c.tolist(), float(e0), float(e1))
    raise ValueError(
        f"{function}({state}) on [{a:g}, {b:g}] needs more than degree {MAX_DEGREE} for "
        f"tolerance {tolerance:g}; raise surrogate_tolerance or shrink the domain"
    )


def substitute(expr_matrix: sympy.Matrix, surrogates: list[Surrogate], states: list[str]):
    """(F, A) of ``expr_matrix`` with every g(s) replaced by p(s) + ρ and its derivative by
    p′(s) + ρ′ — polynomials in the states and the remainder variables."""
    x = sympy.symbols(states)
    remainder = {}
    replaced = expr_matrix
    for sur in surrogates:
        s = sympy.Symbol(sur.state)
        R = sympy.Function(f"R_{sur.function}_{sur.state}")(s)
        remainder[sur] = R
        fn = getattr(sympy, sur.function)
        replaced = replaced.subs(fn(s), sur.polynomial(s) + R)
    jac = replaced.jacobian(sympy.Matrix(x))
    for sur, R in remainder.items():
        jac = jac.subs(
            sympy.Derivative(R, sympy.Symbol(sur.state)), sympy.Symbol(sur.derivative_variable)
        )
    F = replaced.subs({R: sympy.Symbol(sur.value_variable) for sur, R in remainder.items()})
    A = jac.subs({R: sympy.Symbol(sur.value_variable) for sur, R in remainder.items()})
    return sympy.expand(F), sympy.expand(A)


def find(exprs, states: list[str]) -> list[tuple[str, str]]:
    """The (function, state) pairs of the non-polynomial terms in ``exprs``; raises ValueError
    naming a term that is not a supported function of one state."""
    names = set(states)
    found = []
    for e in exprs:
        for sub in sympy.preorder_traversal(e):
            if isinstance(sub, sympy.Function) and sub.free_symbols & {
                sympy.Symbol(n) for n in names
            }:
                name = type(sub).__name__
                arg = sub.args[0] if len(sub.args) == 1 else None
                if name not in SUPPORTED or not (
                    arg is not None and arg.is_Symbol and str(arg) in names
                ):
                    raise ValueError(
                        f"{sub} has no surrogate: unactuated rows may hold "
                        f"{sorted(SUPPORTED)} of a single state (e.g. sin(phi))"
                    )
                if (name, str(arg)) not in found:
                    found.append((name, str(arg)))
            elif isinstance(sub, sympy.Pow) and sub.free_symbols & {sympy.Symbol(n) for n in names}:
                if not (sub.exp.is_Integer and sub.exp >= 0):
                    raise ValueError(f"{sub} has no surrogate (only integer powers)")
    return found
