"""Parameter estimators: anything with ``update(t, x, u) -> (θ̂, θ̂̇)`` and ``rate_bound``.

``rate_bound(indices)`` is the design bound max_t Σ_{i∈indices} |θ̂̇ᵢ(t)| that EB2 needs in
advance (MATH.md §3). A real estimator (sliding-window least squares, set membership) plugs
in by implementing the same two methods; the simulation calls ``update`` once per control
step, and at step midpoints for the EB3 integral.
"""

from __future__ import annotations

import numpy as np


class LinearSchedule:
    """θ̂(t) = start for t < t0, linear to ``target`` on [t0, t1], ``target`` afterwards.

    The paper's adaptation profile (midpoint of Θ, then linear to θ* on [3, 7] s).
    """

    def __init__(self, start, target, t0: float = 3.0, t1: float = 7.0):
        self.start = np.asarray(start, dtype=float)
        self.target = np.asarray(target, dtype=float)
        if not t1 > t0:
            raise ValueError("the adaptation window needs t1 > t0")
        self.t0, self.t1 = float(t0), float(t1)

    def update(self, t: float, x=None, u=None):
        if t < self.t0:
            return self.start.copy(), np.zeros_like(self.start)
        if t >= self.t1:
            return self.target.copy(), np.zeros_like(self.start)
        rate = (self.target - self.start) / (self.t1 - self.t0)
        return self.start + rate * (t - self.t0), rate

    def rate_bound(self, indices) -> float:
        rate = np.abs(self.target - self.start) / (self.t1 - self.t0)
        return float(np.sum(rate[list(indices)]))


class FrozenEstimate:
    """θ̂ fixed (the non-adaptive baseline)."""

    def __init__(self, value):
        self.value = np.asarray(value, dtype=float)

    def update(self, t: float, x=None, u=None):
        return self.value.copy(), np.zeros_like(self.value)

    def rate_bound(self, indices) -> float:
        return 0.0
