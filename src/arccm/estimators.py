"""Parameter estimators: the scripted schedule, the frozen estimate, and a gradient estimator
that learns θ from measured x and u.

The protocol (:class:`Estimator`): ``estimate() -> (θ̂, θ̂̇)`` for the coming control interval,
``step(t, h, x, u)`` once per interval after the plant step (x measured at t + h, u held over
the interval), ``rate_bound(indices)`` = max_t Σ_{i∈indices} |θ̂̇ᵢ| declared in advance (EB2
needs it), ``a_priori_error`` = max_t |θ̂ − θ|₂ known in advance, and optionally
``begin(x0)`` (called with the first measurement) and ``error_bound()`` = a bound on
|θ̂(t) − θ|₂ known online (EB_online; without it the a-priori bound is used).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from .errors import ArccmError


class Estimator(Protocol):
    a_priori_error: float

    def estimate(self) -> tuple[np.ndarray, np.ndarray]: ...

    def step(self, t: float, h: float, x, u) -> None: ...

    def rate_bound(self, indices) -> float: ...


class Schedule:
    """θ̂(t) = start for t < t0, linear to ``target`` on [t0, t1], ``target`` afterwards (the
    paper's profile; it is told the answer). |θ̂ − θ*| never exceeds |start − θ*|."""

    def __init__(self, start, target, t0: float = 3.0, t1: float = 7.0):
        self.start = np.asarray(start, dtype=float)
        self.target = np.asarray(target, dtype=float)
        if not t1 > t0:
            raise ArccmError("the adaptation window needs t1 > t0")
        self.t0, self.t1 = float(t0), float(t1)
        self.t = 0.0
        self.a_priori_error = float(np.linalg.norm(self.start - self.target))

    def at(self, t: float):
        if t < self.t0:
            return self.start.copy(), np.zeros_like(self.start)
        if t >= self.t1:
            return self.target.copy(), np.zeros_like(self.start)
        rate = (self.target - self.start) / (self.t1 - self.t0)
        return self.start + rate * (t - self.t0), rate

    def estimate(self):
        return self.at(self.t)

    def step(self, t, h, x=None, u=None) -> None:
        self.t = t + h

    def rate_bound(self, indices) -> float:
        rate = np.abs(self.target - self.start) / (self.t1 - self.t0)
        return float(np.sum(rate[list(indices)]))


class Frozen:
    """θ̂ fixed (the non-adaptive baseline)."""

    def __init__(self, value, a_priori_error: float):
        self.value = np.asarray(value, dtype=float)
        self.a_priori_error = float(a_priori_error)

    def estimate(self):
        return self.value.copy(), np.zeros_like(self.value)

    def step(self, t, h, x=None, u=None) -> None:
        pass

    def rate_bound(self, indices) -> float:
        return 0.0


class Gradient:
    """Normalised gradient on a filtered regression, with projection onto Θ and a rate limit.

    With first-order filters of time constant τ started at x_f(0) = x(0), q(0) = 0, Φ(0) = 0,

        ẋ_f = (x − x_f)/τ,   q̇ = (f(x) + B u − q)/τ,   Φ̇ = (D(x) − Φ)/τ,

    z = (x − x_f)/τ − q satisfies z = Φ θ exactly for constant θ (no ẋ is measured). The update
    θ̂̇ = −Γ Φᵀ(Φθ̂ − z)/(1 + |Φ|²) is scaled so that Σ_{metric}|θ̂̇ᵢ| ≤ r (the declared rate
    bound) and θ̂ is projected onto Θ after each step, so it never leaves the certified box.
    """

    def __init__(self, dynamics, theta0, box, metric_indices, gain=5.0, tau=0.05, rate=1.0):
        for name, v in (("gain", gain), ("tau", tau), ("rate", rate)):
            if not (np.isfinite(v) and v > 0):
                raise ArccmError(f"gradient estimator: {name} = {v!r} must be a number > 0")
        self.dyn = dynamics
        self.lo, self.hi = np.asarray(box, dtype=float).T
        self.theta = np.asarray(theta0, dtype=float).copy()
        self.metric = list(metric_indices)
        self.gain, self.tau, self.rate = float(gain), float(tau), float(rate)
        self.a_priori_error = float(np.linalg.norm(self.hi - self.lo))  # θ̂ anywhere in Θ
        self.rate_dot = np.zeros_like(self.theta)
        self._next = self.theta.copy()
        self.x_prev = None
        self._h = self._a = None

    def rate_bound(self, indices) -> float:
        return self.rate if [i for i in indices if i in self.metric] else 0.0

    def estimate(self):
        return self.theta.copy(), self.rate_dot.copy()

    def begin(self, x0) -> None:
        n, p = self.dyn.n, self.dyn.p
        self.x_prev = np.asarray(x0, dtype=float).copy()
        self.xf, self.q, self.Phi = self.x_prev.copy(), np.zeros(n), np.zeros((n, p))

    def step(self, t, h, x, u) -> None:
        if self.x_prev is None:
            raise ArccmError("gradient estimator: call begin(x0) before step()")
        self.theta = self._next  # θ̂ moves with the rate announced for this interval
        if h != self._h:
            self._h, self._a = h, np.exp(-h / self.tau)
        a, b = self._a, 1.0 - self._a
        xp = self.x_prev
        f, D = self.dyn.f_D_point(xp)
        self.xf = a * self.xf + b * xp
        self.q = a * self.q + b * (f + self.dyn.B @ u)
        self.Phi = a * self.Phi + b * D
        x = np.asarray(x, dtype=float)
        e = self.Phi @ self.theta - (x - self.xf) / self.tau + self.q  # Φθ̂ − z
        rate = (-self.gain / (1.0 + float((self.Phi * self.Phi).sum()))) * (e @ self.Phi)
        if self.metric:
            used = float(np.abs(rate[self.metric]).sum())
            if used > self.rate:
                rate[self.metric] *= self.rate / used
        # the rate actually applied over the next interval, after the projection onto Θ
        self._next = np.minimum(np.maximum(self.theta + h * rate, self.lo), self.hi)
        self.rate_dot = (self._next - self.theta) / h
        self.x_prev = x
