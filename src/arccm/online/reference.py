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
        from ..model.dynamics import Dynamics

        self.spec, ref = spec, spec.reference
        self.dyn = Dynamics(spec)
        th = [sympy.Symbol(t) for t in spec.parameters]
        args = [TIME, *th]
        self.pre = [spec.states.index(s) for s in ref.prescribed]
        exprs = list(ref.prescribed.values())
        self._e = _vector(exprs, args)
        self._e_t = _vector([sympy.diff(e, TIME) for e in exprs], args)
        self._e_th = [_vector([sympy.diff(e, t) for e in exprs], args) for t in th]
        self.given = [spec.inputs.index(u) for u in ref.given_inputs]
        self._u = _vector(list(ref.given_inputs.values()), args)
        self.integ = [spec.states.index(s) for s in ref.integrated]
        self.solved = [spec.inputs.index(u) for u in ref.solved_inputs]
        self.solved_rows = [spec.states.index(s) for s in ref.solved_rows]
        self._solve = (
            np.linalg.inv(np.asarray(spec.B.extract(self.solved_rows, self.solved), dtype=float))
            if self.solved
            else None
        )
        self.B = self.dyn.B
        self.reset()

    def reset(self, initial: dict | None = None) -> None:
        values = dict(self.spec.reference.integrated)
        for k, v in (initial or {}).items():
            if k not in values:
                raise ArccmError(
                    f"the reference has no integrated state '{k}' (integrated: {sorted(values)})"
                )
            values[k] = float(v)
        self.z = np.array([values[self.spec.states[i]] for i in self.integ], dtype=float)

    def _state(self, t, theta_hat, z):
        x = np.empty(self.spec.n)
        x[self.pre] = self._e(t, *theta_hat)
        x[self.integ] = z
        return x

    def _given_u(self, t, theta_hat):
        u = np.zeros(self.spec.m)
        u[self.given] = self._u(t, *theta_hat)
        return u

    def output(self, t, theta_hat, theta_hat_dot):
        th = np.asarray(theta_hat, dtype=float)
        x = self._state(t, th, self.z)
        u = self._given_u(t, th)
        if self.solved:
            F = self.dyn.drift_point(x, th) + self.B @ u
            xdot = self._e_t(t, *th) + sum(
                thd * d(t, *th) for thd, d in zip(theta_hat_dot, self._e_th, strict=True)
            )
            rows = dict(zip(self.pre, xdot, strict=True))
            need = np.array([rows[r] - F[r] for r in self.solved_rows])
            u[self.solved] = self._solve @ need
        return x, u

    def advance(self, t, h, theta_hat) -> None:
        if not self.integ:
            return
        th = np.asarray(theta_hat, dtype=float)

        def f(tt, z):
            x = self._state(tt, th, z)
            return (self.dyn.drift_point(x, th) + self.B @ self._given_u(tt, th))[self.integ]

        self.z = rk4(f, t, self.z, h)


def _vector(exprs, args):
    """f(t, *θ) -> array of the expressions' values."""
    if not exprs:
        return lambda *a: np.zeros(0)
    fn = sympy.lambdify(args, exprs, modules="numpy")
    return lambda *a: np.array(fn(*a), dtype=float)
