"""Sampling check of a metric, independent of the synthesis path.

At (x, θ) drawn uniformly in X × Θ (all parameters, not only the grid) every condition is
re-evaluated from the metric's W, ∂W, Y and the *true* dynamics (tanh, sech², …), with the
Jacobian by complex-step differentiation rather than sympy's (MATH.md §6):

    C1    −∂_F W + He(A W + B Y) + 2λW + (1/γ) D Dᵀ ⪯ 0
    C1-R  the same with A_ϑ, F_ϑ for an independent ϑ ∈ Θ in the dynamics slots (§4)
    C3    −μW ⪯ ∂W/∂θᵢ ⪯ μW  (metric parameters)
    bounds  w_lo I ⪯ W ⪯ w_hi I

Realised λ: ½ min over samples of the smallest generalised eigenvalue of (−C1₀, W), C1₀ = C1
without its 2λW; realised μ: the largest |eig(W⁻¹ ∂W/∂θᵢ)|. Sampling is evidence, not proof.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .metric import ContractionMetric

TOL = 1e-8  # an eigenvalue above this counts as a violation


@dataclass
class Condition:
    name: str
    max_eig: float
    violations: int
    claimed: bool


@dataclass
class VerificationReport:
    samples: int
    seed: int
    conditions: list[Condition]
    realised_lam: float
    realised_mu: float
    seconds: float
    tol: float = TOL
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(c.violations == 0 for c in self.conditions if c.claimed)

    def to_dict(self) -> dict:
        return {
            "samples": self.samples,
            "seed": self.seed,
            "tol": self.tol,
            "ok": self.ok,
            "realised_lam": self.realised_lam,
            "realised_mu": self.realised_mu,
            "seconds": round(self.seconds, 3),
            "conditions": [c.__dict__ for c in self.conditions],
        }

    def table(self, metric: ContractionMetric) -> str:
        lines = [
            f"verify: {self.samples} samples (seed {self.seed}) uniform in X x Theta, "
            f"mode '{metric.mode}', {self.seconds:.2f} s",
            f"{'condition':<10} {'max eig':>12} {'violations':>11}  claimed",
        ]
        for c in self.conditions:
            lines.append(
                f"{c.name:<10} {c.max_eig:>12.4e} {c.violations:>11d}  {'yes' if c.claimed else 'no (reported)'}"
            )
        lines.append(
            f"realised lam = {self.realised_lam:.4f} (claimed {metric.lam:g}, distance rate; "
            f"C1 uses 2*lam), realised mu = {self.realised_mu:.4f} (claimed {metric.mu:g})"
        )
        lines += self.notes
        lines.append(
            "PASS: every claimed condition holds at every sample"
            if self.ok
            else "FAIL: a claimed condition is violated at some sample"
        )
        return "\n".join(lines)


def sample_box(rng, box: list[tuple[float, float]], N: int) -> np.ndarray:
    if not box:
        return np.zeros((N, 0))
    lo = np.array([b[0] for b in box])
    hi = np.array([b[1] for b in box])
    return lo + (hi - lo) * rng.random((N, len(box)))


def _sym_max_eig(X):
    return np.linalg.eigvalsh(0.5 * (X + np.swapaxes(X, -1, -2)))[..., -1]


def _generalised_eigs(C, L):
    """Eigenvalues of the pencil (C, W) with W = L Lᵀ: eig(L⁻¹ C L⁻ᵀ), ascending."""
    S = np.linalg.solve(L, np.swapaxes(np.linalg.solve(L, C), 1, 2))
    return np.linalg.eigvalsh(0.5 * (S + np.swapaxes(S, 1, 2)))


def verify(
    metric: ContractionMetric, samples: int = 100_000, seed: int = 0, chunk: int = 25_000
) -> VerificationReport:
    """Check C1, C1-R, C3 and the bounds at random points (see module docstring)."""
    t0 = time.perf_counter()
    spec, dyn = metric.spec, metric.dynamics
    rng = np.random.default_rng(seed)
    X = [spec.domain[s] for s in spec.states]
    TH = [spec.parameters[t] for t in spec.parameters]
    metric_idx = [list(spec.parameters).index(t) for t in spec.metric_parameters]
    n = spec.n
    I = np.eye(n)
    worst = {k: -np.inf for k in ("C1", "C1-R", "C3", "bounds")}
    bad = dict.fromkeys(worst, 0)
    lam_min, mu_max = np.inf, 0.0
    done = 0
    while done < samples:
        N = min(chunk, samples - done)
        x = sample_box(rng, X, N)
        th = sample_box(rng, TH, N)
        vth = sample_box(rng, TH, N)
        W = metric.W(x, th).reshape(N, n, n)
        pd = np.linalg.eigvalsh(W)[:, 0] > 0  # realised λ, μ use the samples where W ≻ 0
        L = np.linalg.cholesky(W[pd])
        dW = metric.dW_dx(x, th).reshape(N, n, n, n)
        Y = metric.Y(x, th).reshape(N, metric.m, n)
        BY = dyn.B @ Y
        D = dyn.D(x)
        DDt = metric.beta * D @ np.swapaxes(D, 1, 2)
        common = BY + np.swapaxes(BY, 1, 2) + 2 * metric.lam * W + DDt
        for name, theta_dyn in (("C1", th), ("C1-R", vth)):
            A = dyn.A_complex_step(x, theta_dyn)
            F = dyn.drift(x, theta_dyn)
            AW = A @ W
            C = -np.einsum("nk,nkij->nij", F, dW) + AW + np.swapaxes(AW, 1, 2) + common
            e = _sym_max_eig(C)
            worst[name] = max(worst[name], float(e.max()))
            bad[name] += int(np.sum(e > TOL))
            if name == "C1" and pd.any():
                C0 = C[pd] - 2 * metric.lam * W[pd]
                lam_min = min(lam_min, 0.5 * float(_generalised_eigs(-C0, L)[:, 0].min()))
        if metric_idx:
            dth = metric.dW_dtheta(x, th).reshape(N, spec.p, n, n)
            for i in metric_idx:
                G = dth[:, i]
                e = np.maximum(_sym_max_eig(G - metric.mu * W), _sym_max_eig(-G - metric.mu * W))
                worst["C3"] = max(worst["C3"], float(e.max()))
                bad["C3"] += int(np.sum(e > TOL))
                if pd.any():
                    mu_max = max(mu_max, float(np.abs(_generalised_eigs(G[pd], L)).max()))
        eb = np.maximum(_sym_max_eig(metric.w_lo * I - W), _sym_max_eig(W - metric.w_hi * I))
        worst["bounds"] = max(worst["bounds"], float(eb.max()))
        bad["bounds"] += int(np.sum(eb > TOL))
        done += N
    rigorous = metric.mode == "rigorous"
    conditions = [
        Condition("C1", worst["C1"], bad["C1"], True),
        Condition("C1-R", worst["C1-R"], bad["C1-R"], rigorous),
    ]
    if metric_idx:
        conditions.append(Condition("C3", worst["C3"], bad["C3"], True))
    conditions.append(Condition("bounds", worst["bounds"], bad["bounds"], True))
    notes = []
    if not rigorous:
        notes.append(
            "C1-R (MATH.md sec. 4: metric at theta_hat, dynamics at an independent theta) "
            "is reported, not claimed: this metric was synthesised in paper mode"
        )
    if not np.isfinite(lam_min):
        notes.append("W is not positive definite at any sample: realised lam is undefined")
        lam_min = float("nan")
    return VerificationReport(
        samples,
        seed,
        conditions,
        lam_min,
        mu_max if metric_idx else 0.0,
        time.perf_counter() - t0,
        notes=notes,
    )
