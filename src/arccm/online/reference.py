"""Reference trajectories x_d(t), u_d(t) feasible for the current model θ̂(t).

Anything with the three methods of :class:`Reference` plugs into :func:`arccm.simulate`;
:class:`SpecReference` is the implementation of a spec's ``[reference]`` (:mod:`arccm.model.scenario`).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import sympy

from ..errors import ArccmError
from ..model.dynamics import rk4
from ..model.scenario import TIME


class Reference(Protocol):
    """x_d, u_d for the model at θ̂: ``reset`` once, then ``output`` and ``advance`` per step."""

    def reset(self, initial: dict | None = None) -> None:
        """Back to t = 0 (``initial`` overrides x_d(0) of integrated states by name)."""

    def output(self, t: float, theta_hat, theta_hat_dot) -> tuple[np.ndarray, np.ndarray]:
        """(x_d(t), u_d(t)) for the current model."""

    def advance(self, t: float, h: float, theta_hat) -> None:
        """Integrate the reference's own states over [t, t + h] with θ̂ held."""


class SpecReference:
    """The spec's ``[reference]``: prescribed states, integrated states, inputs (see scenario)."""

    def __init__(self, spec):
        if spec.reference is None:
            raise ArccmError(
                f"{spec.source}: the spec has no [reference]; add one (x_d per state) or pass "
                "reference= to arccm.simulate"
            )
        self.spec, ref = spec, spec.reference
        th = [sympy.Symbol(t) for t in spec.parameters]
        self.pre = [spec.states.index(s) for s in ref.prescribed]
        # with G(x), every input is given and enters as v = G(x_d) u_d (see _given)
        mapped = spec.input_map is not None and ref.given_inputs
        self.given = (
            list(range(spec.m)) if mapped else [spec.inputs.index(u) for u in ref.given_inputs]
        )
        self.integ = [spec.states.index(s) for s in ref.integrated]
        self.solved = [spec.inputs.index(u) for u in ref.solved_inputs]
        self.solved_rows = [spec.states.index(s) for s in ref.solved_rows]
        self.solve_matrix = (
            np.linalg.inv(np.asarray(spec.B.extract(self.solved_rows, self.solved), dtype=float))
            if self.solved
            else None
        )
        self.B = np.array(spec.B, dtype=float)
        self.z_symbols = [sympy.Dummy(f"z{i}") for i in self.integ]
        self.output_parts = self._output_expressions(spec, th)
        self.rhs_rows = self._integrated_expressions(spec, th)
        self._out = self._output_terms(th)
        self._rhs = self._integrated_rhs(th)
        self.reset()

    def _substitution(self, spec) -> dict:
        """States → the reference: the integrated ones z, the prescribed ones their x_d(t, θ̂)."""
        x = sympy.symbols(spec.states)
        sub = {x[i]: z for i, z in zip(self.integ, self.z_symbols, strict=True)}
        sub.update({x[spec.states.index(s)]: e for s, e in spec.reference.prescribed.items()})
        return sub

    def _output_expressions(self, spec, th) -> list[list]:
        """Of (t, z, θ̂), in turn: the prescribed x_d, the given u_d, ∂_t and each ∂_θ̂ᵢ of the
        prescribed states, and F at the solved rows (sympy; the compiled backend's too)."""
        ref = spec.reference
        exprs = list(ref.prescribed.values())
        sub = self._substitution(spec)
        F = spec.drift(th)
        return [
            exprs,
            self._given(spec, sub),
            [sympy.diff(e, TIME) for e in exprs],
            *([sympy.diff(e, v) for e in exprs] for v in th),
            [F[r].xreplace(sub) for r in self.solved_rows] if self.solved else [],
        ]

    def _integrated_expressions(self, spec, th) -> list:
        """ż of the integrated states, of (t, z, θ̂): their rows of F + B u with the prescribed
        states and the given inputs substituted."""
        sub = self._substitution(spec)
        u = dict(zip(self.given, self._given(spec, sub), strict=True))
        F = spec.drift(th)
        return [
            F[i].xreplace(sub) + sum(spec.B[i, j] * u[j] for j in u if spec.B[i, j] != 0)
            for i in self.integ
        ]

    def _given(self, spec, sub) -> list:
        """The given inputs' u_d(t, z, θ̂), as the input v = G(x_d) u_d of B = [0; I] when the
        inputs enter through G(x) (then every input is given)."""
        given = list(spec.reference.given_inputs.values())
        if spec.input_map is None or not given:
            return given
        u = sympy.Matrix([spec.reference.given_inputs[name] for name in spec.inputs])
        return list(spec.input_map.xreplace(sub) * u)

    def _output_terms(self, th):
        """The output parts as one function of (t, z, θ̂) (one call per step)."""
        parts = self.output_parts
        ends = np.cumsum([0] + [len(q) for q in parts]).tolist()
        cuts = [slice(a, b) for a, b in zip(ends[:-1], ends[1:], strict=True)]
        flat = [e for q in parts for e in q]
        fn = sympy.lambdify([TIME, *self.z_symbols, *th], flat, modules="numpy") if flat else None

        def terms(tt, zz, thh):
            values = np.zeros(ends[-1])
            if fn:
                values[:] = fn(tt, *zz, *thh)  # constants broadcast
            return [values[c] for c in cuts]

        return terms

    def _integrated_rhs(self, th):
        """ż as one function of (t, z, θ̂) (one call per RK4 stage)."""
        if not self.integ:
            return None
        fn = sympy.lambdify([TIME, *self.z_symbols, *th], self.rhs_rows, modules="numpy")
        return lambda tt, zz, thh: np.array(fn(tt, *zz, *thh), dtype=float)

    def reset(self, initial: dict | None = None) -> None:
        values = dict(self.spec.reference.integrated)
        for k, v in (initial or {}).items():
            if k not in values:
                raise ArccmError(
                    f"the reference has no integrated state '{k}' (integrated: {sorted(values)})"
                )
            values[k] = float(v)
        self.z = np.array([values[self.spec.states[i]] for i in self.integ], dtype=float)

    def output(self, t, theta_hat, theta_hat_dot):
        th = np.asarray(theta_hat, dtype=float)
        p = self.spec.p
        pre, given, e_t, *rest = self._out(t, self.z, th)
        e_th, F_solved = rest[:p], rest[p]
        x = np.empty(self.spec.n)
        x[self.pre] = pre
        x[self.integ] = self.z
        u = np.zeros(self.spec.m)
        u[self.given] = given
        if self.solved:
            xdot = e_t + sum(thd * d for thd, d in zip(theta_hat_dot, e_th, strict=True))
            rows = dict(zip(self.pre, xdot, strict=True))
            Bu = self.B @ u
            need = np.array([rows[r] - F_solved[k] - Bu[r] for k, r in enumerate(self.solved_rows)])
            u[self.solved] = self.solve_matrix @ need
        return x, u

    def advance(self, t, h, theta_hat) -> None:
        if not self.integ:
            return
        th = np.asarray(theta_hat, dtype=float)
        self.z = rk4(lambda tt, z: self._rhs(tt, z, th), t, self.z, h)
