"""Reference trajectories feasible for the current model θ̂(t) (MATH.md §8)."""

from __future__ import annotations

import numpy as np
import sympy

from .errors import ArccmError
from .spec import SystemSpec


class GessowLopezReference:
    """The paper's reference for ẋ = [x3 − θ1x1, −x2 − θ2x1², tanh x2 − θ3x3 − θ4x1² + u]:

    x1d = sin t,  x3d = cos t + θ̂1 sin t,  ẋ2d = −x2d − θ̂2 x1d²  (integrated, x2d(0) given),
    u_d = ẋ3d − tanh(x2d) + θ̂3 x3d + θ̂4 x1d²,  ẋ3d = −sin t + θ̂1 cos t + θ̂̇1 sin t.
    """

    def __init__(self, x2d0: float = 0.0):
        self.x2d = float(x2d0)

    @classmethod
    def check(cls, spec: SystemSpec, source: str) -> None:
        """Raise unless ``spec`` is the example system (same f, D, B up to names)."""
        x = sympy.symbols("x1 x2 x3")
        th = sympy.symbols("theta1:5")
        ok = spec.n == 3 and spec.m == 1 and spec.p == 4
        if ok:
            sub = dict(zip(spec.symbols[0], x, strict=True)) | dict(
                zip(spec.symbols[1], th, strict=True)
            )
            f = spec.f.subs(sub)
            D = spec.D.subs(sub)
            D_exp = sympy.Matrix(
                [[-x[0], 0, 0, 0], [0, -(x[0] ** 2), 0, 0], [0, 0, -x[2], -(x[0] ** 2)]]
            )
            ok = (
                sympy.simplify(f - sympy.Matrix([x[2], -x[1], sympy.tanh(x[1])]))
                == sympy.zeros(3, 1)
                and sympy.simplify(D - D_exp) == sympy.zeros(3, 4)
                and list(spec.B) == [0, 0, 1]
            )
        if not ok:
            raise ArccmError(
                f"{source}: the metric is for system '{spec.name}', but 'arccm simulate' reproduces "
                "the Gessow-Lopez example (3 states, 4 parameters); use a metric synthesised from "
                "examples/gessow_lopez.toml"
            )

    def output(self, t: float, theta_hat, theta_hat_dot):
        """(x_d, u_d) at time t for the current model."""
        th, thd = theta_hat, theta_hat_dot
        s, c = np.sin(t), np.cos(t)
        x1, x2, x3 = s, self.x2d, c + th[0] * s
        x3dot = -s + th[0] * c + thd[0] * s
        ud = x3dot - np.tanh(x2) + th[2] * x3 + th[3] * x1 * x1
        return np.array([x1, x2, x3]), np.array([ud])

    def advance(self, t: float, h: float, theta_hat) -> None:
        """Integrate x2d over [t, t+h] (RK4, θ̂ held)."""

        def f(tt, v):
            return -v - theta_hat[1] * np.sin(tt) ** 2

        v = self.x2d
        k1 = f(t, v)
        k2 = f(t + h / 2, v + h / 2 * k1)
        k3 = f(t + h / 2, v + h / 2 * k2)
        k4 = f(t + h, v + h * k3)
        self.x2d = v + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
