"""What :func:`arccm.verify` returns: one :class:`Condition` per condition checked, in a
:class:`VerificationReport` (its table, its file record, ``ok``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..display import data_frame, html_table
from .contraction import ContractionMetric

TOL = 1e-8  # an eigenvalue above this counts as a violation


@dataclass
class Condition:
    name: str
    max_eig: float
    violations: int
    claimed: bool
    structured_max_eig: float = -np.inf
    structured_violations: int = 0


@dataclass
class VerificationReport:
    """What :func:`verify` found: each condition's largest eigenvalue and its violations at
    random and at corner/face points; ``ok`` when every claimed condition holds everywhere.

    Attributes
    ----------
    samples, seed : int
        Random points checked and their seed.
    conditions : list of Condition
        C1 (or C1-R), C2, C3, bounds: largest eigenvalue and violations, claimed or reported.
    realised_lam, realised_mu : float
        The largest λ and smallest μ the checked points support.
    seconds : float
        Time taken.
    structured_points : int
        Corner and face points checked.
    tol : float
        An eigenvalue above this counts as a violation.
    notes : list of str
        What the table adds below the conditions.
    not_positive_definite : int
        Points where W is not positive definite (or not finite): no energy is defined there.
    """

    samples: int
    seed: int
    conditions: list[Condition]
    realised_lam: float
    realised_mu: float
    seconds: float
    structured_points: int = 0
    tol: float = TOL
    notes: list[str] = field(default_factory=list)
    not_positive_definite: int = 0

    @property
    def ok(self) -> bool:
        return bool(
            all(
                c.violations == 0 and c.structured_violations == 0
                for c in self.conditions
                if c.claimed
            )
            and np.isfinite(self.realised_lam)
        )

    def __repr__(self) -> str:
        worst = max(
            (c for c in self.conditions if c.claimed),
            key=lambda c: max(c.max_eig, c.structured_max_eig),
            default=None,
        )
        tail = (
            ""
            if worst is None
            else f", worst {worst.name} max eig {max(worst.max_eig, worst.structured_max_eig):.3g}"
        )
        return (
            f"VerificationReport({'PASS' if self.ok else 'FAIL'}, {self.samples} samples + "
            f"{self.structured_points} corner/face points{tail}, {self.seconds:.2f} s)"
        )

    def _repr_html_(self) -> str:
        rows = [
            (
                c.name,
                f"{c.max_eig:.4e}",
                c.violations,
                f"{c.structured_max_eig:.4e}",
                c.structured_violations,
                "yes" if c.claimed else "no",
            )
            for c in self.conditions
        ]
        title = (
            f"VerificationReport: {'PASS' if self.ok else 'FAIL'} ({self.samples} samples, "
            f"{self.structured_points} corner/face points)"
        )
        header = ("condition", "max eig", "violations", "corner max", "violations", "claimed")
        return html_table(title, rows, header)

    def to_pandas(self):
        """The conditions as a pandas DataFrame: one row per condition (name, max_eig,
        violations, claimed, structured_max_eig, structured_violations)."""
        return data_frame([c.__dict__ for c in self.conditions])

    def to_dict(self) -> dict:
        """The report as the metric file records it (``verification``)."""
        return {
            "samples": self.samples,
            "structured_points": self.structured_points,
            "seed": self.seed,
            "tol": self.tol,
            "ok": bool(self.ok),
            "realised_lam": self.realised_lam,
            "realised_mu": self.realised_mu,
            "seconds": round(self.seconds, 3),
            "conditions": [
                {
                    k: (float(v) if isinstance(v, float | np.floating) else v)
                    for k, v in c.__dict__.items()
                }
                for c in self.conditions
            ],
        }

    def table(self, metric: ContractionMetric) -> str:
        """The printed table (``arccm verify``).

        Parameters
        ----------
        metric : ContractionMetric
            The metric checked (for its claimed λ, μ and mode).
        """
        width = max([10] + [len(c.name) for c in self.conditions])
        lines = [
            f"verify: {self.samples} samples (seed {self.seed}) uniform in X x Theta x vartheta-box "
            f"and {self.structured_points} corner/face points, mode '{metric.mode}', {self.seconds:.2f} s",
            f"{'condition':<{width}} {'max eig':>12} {'violations':>11} {'corner max':>12} "
            f"{'violations':>11}  claimed",
        ]
        for c in self.conditions:
            lines.append(
                f"{c.name:<{width}} {c.max_eig:>12.4e} {c.violations:>11d} {c.structured_max_eig:>12.4e} "
                f"{c.structured_violations:>11d}  {'yes' if c.claimed else 'no (reported)'}"
            )
        lines.append(
            f"realised lam = {self.realised_lam:.4f} (claimed {metric.lam:g}, distance rate; "
            f"C1 uses 2*lam), realised mu = {self.realised_mu:.4f} (claimed {metric.mu:g})"
        )
        lines += self.notes
        lines.append(
            "PASS: every claimed condition holds at every point checked"
            if self.ok
            else "FAIL: a claimed condition is violated at some point (see docs/math.md)"
        )
        return "\n".join(lines)
