"""The disturbance w(t) a simulated plant receives (``--disturbance``, ``[simulation]
disturbance``): a signal given in advance, or the worst case, which answers the loop."""

from __future__ import annotations

import numpy as np
import sympy

from ..errors import ArccmError
from ..online.controller import end_covectors

#: the named disturbance signals (besides a table of expressions in t)
SIGNALS = ("zero", "sine", "random", "worst")
HOLD_S = 0.5  # how long a "random" disturbance holds each value


class Signal:
    """w(t) known in advance (an expression, a sine, a held random level)."""

    def __init__(self, fn):
        self._fn = fn

    def __call__(self, t: float) -> np.ndarray:
        return self._fn(t)

    def respond(self, metric, geo, x, x_d, theta_hat) -> None:
        """A signal given in advance does not answer the loop."""


class Worst:
    """The pointwise maximiser of Ė over the box, held over each control step:
    Ė's w-part is 2 (M(x)γ_s(1))ᵀ B_w(x) w, so wᵢ = w̄ᵢ·sign((B_w(x)ᵀ M(x) γ_s(1))ᵢ)."""

    def __init__(self, bounds: np.ndarray):
        self.bounds = bounds
        self.w = np.zeros_like(bounds)

    def __call__(self, t: float) -> np.ndarray:
        return self.w

    def respond(self, metric, geo, x, x_d, theta_hat) -> None:
        _, m1 = end_covectors(metric, geo, x, x_d, theta_hat)
        push = metric.dynamics.Bw(np.asarray(x, dtype=float))[0].T @ m1
        self.w = self.bounds * np.where(push >= 0, 1.0, -1.0)


def disturbance_signal(metric, given, seed: int):
    """The plant's disturbance, or None: a table of expressions in t, or one of
    :data:`SIGNALS` over the declared bounds w̄."""
    spec = metric.spec
    if given is None or given == "zero":
        return None
    if not spec.q:
        raise ArccmError(
            f"{spec.source}: a disturbance is simulated only for declared [disturbances]; "
            "add them to the spec (and synthesise with them)"
        )
    wbar = np.array(list(spec.disturbances.values()))
    if given == "worst":
        return Worst(wbar)
    if given == "sine":
        return Signal(lambda t: wbar * np.sin(t + np.arange(wbar.size)))
    if given == "random":
        rng = np.random.default_rng([seed, 2])
        levels: dict[int, np.ndarray] = {}

        def held(t):
            k = int(t // HOLD_S)
            if k not in levels:
                levels[k] = rng.uniform(-wbar, wbar)
            return levels[k]

        return Signal(held)
    if isinstance(given, str):
        raise ArccmError(
            f'disturbance {given!r} is not one of {list(SIGNALS)} or a table name = "expression in t"'
        )
    from ..model.expressions import parse
    from ..model.scenario import TIME

    fns = [
        sympy.lambdify(TIME, parse(str(given.get(name, "0")), ["t"]), modules="numpy")
        for name in spec.disturbances
    ]
    return Signal(lambda t: np.array([float(f(t)) for f in fns]))
