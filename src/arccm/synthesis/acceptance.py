"""When a solve counts: every certificate checks, whatever the solver's status.

A solver's "optimal" is a claim about tolerances, not a proof; what a result rests on is the
check of each SOS constraint against its own margin (:meth:`arccm.sos.SOSResult.certificate`)
and a finite γ (β = 1/γ > 0). The same rule decides every bisection step and the final solve.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .base import Program

#: β at or below this is "γ unbounded": the unmatched uncertainty is not absorbed
BETA_MIN = 1e-12


@dataclass
class Verdict:
    accepted: bool
    reason: str
    certificates: list[dict] = field(default_factory=list)
    beta: float | None = None
    damping: float | None = None
    w_hi: float | None = None

    @property
    def certified(self) -> int:
        return sum(c["certified"] for c in self.certificates)


@dataclass(frozen=True)
class Attempt:
    """One solve: the program built, the solver's result, the verdict on it, and the
    ``[synthesis]`` options it was built with (the margin refinement changes the margin)."""

    program: Program
    result: object
    verdict: Verdict
    options: object


def group_slack(certs: list[dict]) -> dict[str, float]:
    """The slack of each dominated condition, from its constraints' own (docs/math.md §5).

    With S_m ± E_m ⪰ s_m I and −(E₀ + Σ_m S_m) ⪰ s₀ I (each s = ε − deficit, from its
    certificate; s_m the smaller of the pair, or the one imposed when a symmetry maps them onto
    each other), S'_m = S_m − s_m I satisfies S'_m ± E_m ⪰ 0, so t^m E_m ⪯ S'_m and
    C ⪯ E₀ + Σ S'_m ⪯ −(s₀ + Σ_m s_m) I: the condition holds when that sum is ≥ 0, even if
    one constraint alone misses its margin."""
    parts: dict[str, dict[str, float]] = {}
    for c in certs:
        if c.get("group") is None:
            continue
        group, part = c["group"]
        slack = c["margin"] - c["deficit"]
        table = parts.setdefault(group, {})
        table[part] = min(table.get(part, slack), slack)
    return {g: sum(table.values()) for g, table in parts.items()}


def judge(program: Program, result) -> Verdict:
    """Check a solve of ``program``: certificates of every non-auxiliary constraint, β > 0."""
    if result.output.x is None:
        return Verdict(False, f"solver status '{result.status}' ({result.output.raw_status})")
    constraints = [c for c in program.sos.constraints if not c.auxiliary]
    certs = [result.certificate(c) | {"group": c.group} for c in constraints]
    slack = group_slack(certs)
    for c in certs:
        if c["group"] is not None and not c["unboxed"]:
            c["group_slack"] = slack[c["group"][0]]
            c["certified"] = slack[c["group"][0]] >= 0
    beta = result.scalar(program.beta) if program.beta is not None else None
    damping = _value(result, program.damping)
    w_hi = _value(result, program.w_hi)
    failing = [c for c in certs if not c["certified"]]
    if failing:
        worst = max(failing, key=lambda c: c["deficit"])
        why = (
            f"variables {worst['unboxed']} have no box"
            if worst["unboxed"]
            else f"deficit {worst['deficit']:.2e} > margin {worst['margin']:g}"
        )
        return Verdict(
            False,
            f"{len(failing)} of {len(certs)} certificates do not check (worst '{worst['name']}': {why})",
            certs,
            beta,
            damping,
            w_hi,
        )
    if beta is not None and beta <= BETA_MIN:
        return Verdict(False, "beta = 1/gamma = 0: gamma unbounded", certs, beta, damping, w_hi)
    return Verdict(True, f"all {len(certs)} certificates checked", certs, beta, damping, w_hi)


def _value(result, v) -> float:
    return float(v) if isinstance(v, float) else result.scalar(v)


def certified_bounds(verdict: Verdict, program: Program, w_lo: float, T=None):
    """(w_lo, w_hi) that the certificates prove: W − w_lo I ⪰ ε I holds up to each
    constraint's deficit d, so W ⪰ (w_lo + (ε − d)/‖T‖²) I, and likewise for w_hi (T: the
    change of coordinates the bounds were imposed in, docs/math.md §1; identity otherwise)."""
    eps = program.margins["bounds"]
    k = 1.0 if T is None else 1.0 / float(np.linalg.norm(T, 2)) ** 2

    def worst(prefix):
        return max(c["deficit"] for c in verdict.certificates if c["name"].startswith(prefix))

    return w_lo + k * (eps - worst("W>=w_lo")), verdict.w_hi - k * (eps - worst("W<=w_hi"))
