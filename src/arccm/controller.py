"""The aRCCM feedback u = u_d + ∫₀¹ K_θ̂(γ) γ_s ds, K = Y W⁻¹ (paper eq. (control), docs/math.md)."""

from __future__ import annotations

import numpy as np

from .geodesic import Geodesic, GeodesicSolver
from .metric import ContractionMetric


class ArccmController:
    """Geodesic-based tracking controller at the current estimate θ̂.

    With m_q = W(γ_q)⁻¹ γ_s,q from the geodesic, K γ_s = Y m_q, so
    u = u_d + Σ_q w_q Y_θ̂(γ_q) m_q.
    """

    def __init__(
        self,
        metric: ContractionMetric,
        degree: int = 6,
        nodes: int | None = None,
        tol: float = 1e-7,
        solver_class: type[GeodesicSolver] = GeodesicSolver,
    ):
        self.metric = metric
        self.geodesic = solver_class(metric.n, degree=degree, nodes=nodes, tol=tol)

    def __call__(self, x, x_d, u_d, theta_hat) -> tuple[np.ndarray, Geodesic]:
        geo = self.geodesic.solve(self.metric.at(theta_hat), x_d, x)
        Q = self.metric.c1_terms(geo.points, theta_hat, W=geo.W, dW=geo.dW)
        Y = self.metric.y_from_terms(Q)
        u = np.asarray(u_d, dtype=float) + np.einsum("q,qmn,qn->m", geo.weights, Y, geo.m)
        return u, geo
