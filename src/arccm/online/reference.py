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
        self.given = [spec.inputs.index(u) for u in ref.given_inputs]
        self.integ = [spec.states.index(s) for s in ref.integrated]
        self.solved = [spec.inputs.index(u) for u in ref.solved_inputs]
        self.solved_rows = [spec.states.index(s) for s in ref.solved_rows]
        self._solve = (
            np.linalg.inv(np.asarray(spec.B.extract(self.solved_rows, self.solved), dtype=float))
            if self.solved
            else None
        )
        self.B = np.array(spec.B, dtype=float)
        self._rhs = self._integrated_rhs(spec, th)
        self._out = self._output_terms(spec, th)
        self.reset()

    def _output_terms(self, spec, th):
        """One function of (t, z, θ̂) giving, stacked: the prescribed x_d, the given u_d, ∂_t and
        each ∂_θ̂ᵢ of the prescribed states, and F at the solved rows (one call per step)."""
        ref = spec.reference
        x = sympy.symbols(spec.states)
        z = [sympy.Dummy(f"z{i}") for i in self.integ]
        exprs = list(ref.prescribed.values())
        sub = {x[i]: z[k] for k, i in enumerate(self.integ)}
        sub.update({x[spec.states.index(s)]: e for s, e in ref.prescribed.items()})
        F = spec.drift(th)
        parts = [
            exprs,
            list(ref.given_inputs.values()),
            [sympy.diff(e, TIME) for e in exprs],
            *([sympy.diff(e, v) for e in exprs] for v in th),
            [F[r].xreplace(sub) for r in self.solved_rows] if self.solved else [],
        ]
        ends = np.cumsum([0] + [len(q) for q in parts]).tolist()
        cuts = [slice(a, b) for a, b in zip(ends[:-1], ends[1:], strict=True)]
        flat = [e for q in parts for e in q]
        fn = sympy.lambdify([TIME, *z, *th], flat, modules="numpy") if flat else None

        def terms(tt, zz, thh):
            values = np.zeros(ends[-1])
            if fn:
                values[:] = fn(tt, *zz, *thh)  # constants broadcast
            return [values[c] for c in cuts]

        return terms

    def _integrated_rhs(self, spec, th):
        """ż of the integrated states as one function of (t, z, θ̂): their rows of F + B u with
        the prescribed states and the given inputs substituted (one call per RK4 stage)."""
        if not self.integ:
            return None
        ref = spec.reference
        x = sympy.symbols(spec.states)
        z = [sympy.Dummy(f"z{i}") for i in self.integ]
        sub = {x[i]: z[k] for k, i in enumerate(self.integ)}
        sub.update({x[spec.states.index(s)]: e for s, e in ref.prescribed.items()})
        u = {spec.inputs.index(name): e for name, e in ref.given_inputs.items()}
        F = spec.drift(th)
        rows = [
            F[i].xreplace(sub) + sum(spec.B[i, j] * u[j] for j in u if spec.B[i, j] != 0)
            for i in self.integ
        ]
        fn = sympy.lambdify([TIME, *z, *th], rows, modules="numpy")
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
            u[self.solved] = self._solve @ need
        return x, u

    def advance(self, t, h, theta_hat) -> None:
        if not self.integ:
            return
        th = np.asarray(theta_hat, dtype=float)
        self.z = rk4(lambda tt, z: self._rhs(tt, z, th), t, self.z, h)
