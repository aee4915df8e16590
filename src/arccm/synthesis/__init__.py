"""Offline synthesis of an aRCCM: conditions C1 (or C1-R), C2, C3 and the bounds as SOS programs.

One formulation object per mode (:mod:`.paper`, :mod:`.rigorous`), each with the metric
parameters on a grid or continuous on Θ (:class:`.base.Parameters`); the (λ, μ) search is
:mod:`.search`; whether a solve counts is :mod:`.acceptance` (every certificate checks).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import ArccmError, SynthesisFailed, printable
from ..limits import check as check_limit
from ..metric import ContractionMetric
from ..spec import MODES, PARAMETERS_AS, SystemSpec, check_rates
from .acceptance import certified_bounds, judge
from .base import Formulation, Parameters, Program
from .paper import PaperFormulation
from .rigorous import RigorousFormulation
from .search import search

__all__ = ["SynthesisResult", "synthesize", "formulation", "Formulation", "Program"]

FORMULATIONS = {"paper": PaperFormulation, "rigorous": RigorousFormulation}


@dataclass
class SynthesisResult:
    """What a synthesis did: the (λ, μ) search, solver figures, certificate check, timings."""

    lam: float
    mu: float
    gamma: float
    damping: float
    status: str
    search: list[dict] = field(default_factory=list)
    solver: dict = field(default_factory=dict)
    sos_certificate: dict = field(default_factory=dict)
    problem: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "status": self.status,
            "search": self.search,
            "solver": self.solver,
            "sos_certificate": self.sos_certificate,
            "problem": self.problem,
            "timings": self.timings,
        }

    def __repr__(self) -> str:
        c = self.sos_certificate
        return (
            f"SynthesisResult(lam={self.lam:g}, mu={self.mu:g}, gamma={self.gamma:.5g}, "
            f"c={self.damping:.4g}, certified {c.get('certified')}/{c.get('constraints')}, "
            f"{self.timings.get('total_s', 0):.1f} s)"
        )


# Solver tolerances: the margins are relative (a few % of the scale they protect, e.g. 3e-4 at
# w_lo = 0.01), and the certificate check needs deficits below them. Clarabel at 1e-7 gives
# deficits of about 5e-5 on the example (1e-6: 1e-3, rejected; 1e-8: 4e-7 but 70 % more
# iterations); a solve that misses by at most 100x is repeated at 1e-8, then at 1e-9.
_SOLVER_DEFAULTS = {"clarabel": {"tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7, "tol_feas": 1e-7}}
_TIGHTER = {
    "clarabel": [
        {"tol_gap_abs": 1e-8, "tol_gap_rel": 1e-8, "tol_feas": 1e-8},
        {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9},
    ]
}
NEAR_MISS = 100.0  # deficits within this factor of the margins: solve again, tighter


def formulation(
    spec: SystemSpec, mode=None, parameters_as=None, grid=None, lam=None
) -> Formulation:
    """The formulation object for ``spec`` (arguments override the spec; ``lam``, a number or
    the search interval, sets the default surrogate tolerance)."""
    mode = mode or spec.synthesis.mode
    parameters_as = parameters_as or spec.metric.parameters_as
    if mode not in MODES:
        raise ArccmError(f"mode {mode!r} is not one of {list(MODES)}")
    if parameters_as not in PARAMETERS_AS:
        raise ArccmError(f"parameters_as {parameters_as!r} is not one of {list(PARAMETERS_AS)}")
    grid = spec.metric.grid if grid is None else grid
    if isinstance(grid, bool) or not isinstance(grid, int | float) or not np.isfinite(grid):
        raise ArccmError(
            f"grid = {grid!r}: need an integer of at least 2 points per metric parameter"
        )
    if parameters_as == "grid" and spec.metric_parameters and (int(grid) != grid or grid < 2):
        raise ArccmError(
            f"grid = {grid!r}: need an integer of at least 2 points per metric parameter"
        )
    if parameters_as == "grid":
        check_limit("grid_points", int(grid) ** len(spec.metric_parameters), "grid points")
    spec = spec.input_coordinates  # B acting on more than m rows: formulate in z = T x
    return FORMULATIONS[mode](spec, Parameters(spec, parameters_as, int(grid)), lam=lam)


def synthesize(
    spec: SystemSpec,
    *,
    lam=None,
    mu=None,
    grid: int | None = None,
    mode: str | None = None,
    parameters_as: str | None = None,
    solver: str | None = None,
    adaptation_rate: float | None = None,
    verbose: bool = False,
    progress=None,
    solver_options: dict | None = None,
):
    """Synthesise an aRCCM for ``spec``; returns ``(ContractionMetric, SynthesisResult)``.

    Parameters
    ----------
    spec : SystemSpec
        From :func:`arccm.load_spec` or :func:`arccm.parse_spec`.
    lam, mu : float or [low, high], optional
        Override the spec. With an interval, λ is bisected for fixed μ (largest accepted),
        μ for fixed λ (smallest accepted); with both, ρ̄ = 2λ − μ·r is maximised.
    grid : int, optional
        Points per metric parameter when ``parameters_as = "grid"``.
    mode : {"rigorous", "paper"}, optional
        C1-R (the condition the energy bound needs) or the paper's C1.
    parameters_as : {"continuous", "grid"}, optional
        Metric parameters as SOS indeterminates on Θ, or on a grid.
    solver : {"clarabel", "scs"}, optional
    adaptation_rate : float, optional
        r = max Σ|θ̂̇ᵢ| for the joint (λ, μ) search (overrides the spec).
    progress : callable, optional
        Receives lines of text (default: print to stderr).
    solver_options : dict, optional
        Passed to the backend (e.g. Clarabel settings).

    Raises
    ------
    ArccmError
        When no accepted solve exists (every certificate must check).
    """
    t_start = time.perf_counter()
    say = progress or (lambda s: print(s, file=sys.stderr, flush=True))
    opts = spec.synthesis
    lam = opts.lam if lam is None else lam
    mu = opts.mu if mu is None else mu
    solver = solver or opts.solver
    rate = opts.adaptation_rate if adaptation_rate is None else adaptation_rate
    check_rates(lam, mu, rate, spec.source)
    if rate is not None and not (isinstance(rate, int | float) and np.isfinite(rate) and rate >= 0):
        raise ArccmError(f"{spec.source}: adaptation_rate = {rate!r} must be a number >= 0")
    if solver not in ("clarabel", "scs", "cvxpy"):
        raise ArccmError(f"solver {solver!r} is not one of ['clarabel', 'scs', 'cvxpy']")
    if not spec.metric_parameters:
        mu = 0.0  # no metric parameter: C3 is void
    form = formulation(spec, mode, parameters_as, grid, lam)
    say(
        f"arccm synthesize: {printable(spec.name)}: mode {form.mode}, metric parameters "
        f"{form.metric_params or 'none'} {form.parameters.how}"
        + (f" ({len(form.parameters.points)} points)" if form.parameters.how == "grid" else "")
        + f", W degree {spec.metric.degree}/{spec.metric.parameter_degree}"
    )
    if spec.p and form.DDt is None:
        say(
            f"  note: the parameters act only on actuated rows: gamma is limited by gamma_min = "
            f"{opts.gamma_min:g} alone, and the controller's gain on them grows like 1/gamma; "
            "raise gamma_min to trade the bound for a lower gain"
        )
    steps: list[dict] = []

    def attempt(lv, mv, final=False, bound=None):
        t0 = time.perf_counter()
        program = form.program(
            lv, mv, opts, progress=say if final or not steps else None, bound=bound
        )
        t_form = time.perf_counter() - t0
        settings = {**_SOLVER_DEFAULTS.get(solver, {}), **(solver_options or {})}
        try:
            res = program.sos.solve(solver, verbose=verbose, progress=say, **settings)
        except (MemoryError, ArccmError) as exc:
            hint = (
                f"; with {len(form.remainders)} surrogate remainders at their vertices, "
                '[metric] remainders = "dominated" needs far fewer constraints'
                if form.remainders and spec.metric.remainders == "vertices"
                else ""
            )
            raise ArccmError(f"{spec.source}: {exc}{hint}") from None
        verdict = judge(program, res)
        for tighter in _TIGHTER.get(solver, []):
            fails = [c for c in verdict.certificates if not c["certified"]]
            if not fails or not all(
                not c["unboxed"] and c["deficit"] <= NEAR_MISS * c["margin"] for c in fails
            ):
                break
            # a near miss at this tolerance: solve again, 10x tighter (while that helps)
            say(f"  {verdict.reason}; solving again at tolerance {tighter['tol_feas']:g}")
            spent, worst = res.output.solve_time, max(c["deficit"] for c in fails)
            res = program.sos.solve(
                solver, verbose=verbose, progress=say, **{**settings, **tighter}
            )
            res.output.solve_time += spent
            verdict = judge(program, res)
            still = [c["deficit"] for c in verdict.certificates if not c["certified"]]
            if still and max(still) > 0.5 * worst:
                break  # the tighter solve did not get closer: no third one
        if final and res.output.x is None and not res.status.startswith("infeasible"):
            verdict.reason += _diagnosis(program.sos.best_margin(solver, **settings))
        steps.append(
            {
                "lam": lv,
                "mu": mv,
                "objective": f"min c, {program.objective} within {bound:.6g}"
                if bound
                else {"gamma": "max beta", "condition": "min w_hi"}[program.objective],
                "status": res.status,
                "accepted": verdict.accepted,
                "reason": verdict.reason,
                "iterations": res.output.iterations,
                "formulate_s": round(t_form, 3),
                "build_s": round(res.build_time, 3),
                "solve_s": round(res.output.solve_time, 3),
            }
        )
        say(
            f"  step {len(steps)}: lam={lv:.4g} mu={mv:.4g} -> {res.status}, "
            f"{'accepted' if verdict.accepted else 'rejected'}: {verdict.reason} "
            f"({res.output.iterations} it, formulate {t_form:.1f} s, solve {res.output.solve_time:.1f} s)"
        )
        return program, res, verdict

    lam, mu = search(
        lambda lv, mv: attempt(lv, mv)[2].accepted,
        lam,
        mu,
        opts.bisection_steps,
        rate,
        say,
        spec.source,
    )
    mu = float(mu if not isinstance(mu, list) else mu[1])
    program, res, verdict = attempt(float(lam), mu, final=True)
    if not verdict.accepted:
        raise SynthesisFailed(
            f"{spec.source}: synthesis at lam = {lam:g}, mu = {mu:g} ({form.mode} mode) is not "
            f"certified: {verdict.reason}; lower lam, raise mu, enlarge the degree or shrink the domain"
        )
    if not isinstance(program.damping, float) and opts.damping_slack > 0:
        slack = 1.0 + opts.damping_slack
        if program.objective == "gamma":
            bound, what = verdict.beta / slack, f"gamma <= {slack / verdict.beta:.5g}"
        else:
            bound, what = verdict.w_hi * slack, f"w_hi <= {verdict.w_hi * slack:.5g}"
        say(f"  smallest matched damping c with {what} (best + {100 * opts.damping_slack:g} %)")
        second = attempt(float(lam), mu, final=True, bound=bound)
        if second[2].accepted:
            program, res, verdict = second
        else:
            say(f"  kept the first solve: {second[2].reason}")
    gamma = 1.0 / verdict.beta if verdict.beta is not None else 0.0
    T = spec.input_coordinates.transformed_by
    w_lo, w_hi = certified_bounds(verdict, program, opts.w_lo, None if T is None else T.T)
    result = _result(
        spec, form, program, res, verdict, lam, mu, gamma, steps, solver, t_start, (w_lo, w_hi)
    )
    say(
        f"  SOS certificates: {verdict.certified}/{len(verdict.certificates)} checked, each "
        f"within its margin (worst deficit {result.sos_certificate['worst_deficit']:.2e}); "
        f"gamma = {gamma:.5g}, c = {verdict.damping:.4g}"
    )
    Wn = res.value(program.W)
    coef = Wn.coefficients()
    keep = np.abs(coef).max(axis=(1, 2)) > 0
    exps, coef = Wn.exps[keep][:, : spec.n + spec.p], coef[keep]
    if spec.coordinates is not None:  # W_x(x) = T⁻¹ W_z(T x) T⁻ᵀ
        exps, coef = spec.coordinates.metric_to_x(exps, coef, spec.n, spec.p)
    metric = ContractionMetric(
        spec,
        exps,
        coef,
        lam=lam,
        mu=mu,
        gamma=gamma,
        w_lo=w_lo,
        w_hi=w_hi,
        mode=form.mode,
        matched_damping=verdict.damping,
        record={
            "degrees": {
                "W_states": spec.metric.degree,
                "W_parameters": spec.metric.parameter_degree,
            },
            "parameters_as": form.parameters.how,
            **form.record(),
            "certificate_basis": form.certificate_basis(),
            **result.to_dict(),
        },
    )
    return metric, result


def _diagnosis(margin) -> str:
    """What a phase-one solve says about a failed one (SOSProgram.best_margin)."""
    if margin is None:
        return "; a phase-one solve failed too"
    if margin < 0:
        return (
            f"; a phase-one solve finds the program infeasible at these degrees (best margin "
            f"{margin:.2e} < 0)"
        )
    return (
        f"; a phase-one solve finds the program feasible (margin {margin:.2e}): the failure is "
        "numerical — try --solver scs, or another surrogate or multiplier degree"
    )


def _result(
    spec, form, program: Program, res, verdict, lam, mu, gamma, steps, solver, t_start, bounds
):
    certs = verdict.certificates
    deficits = np.array([c["deficit"] for c in certs])
    prog = program.sos
    return SynthesisResult(
        lam=float(lam),
        mu=float(mu),
        gamma=gamma,
        damping=float(verdict.damping),
        status=res.status,
        search=steps,
        solver={
            "name": solver,
            "status": res.status,
            "raw_status": res.output.raw_status,
            "iterations": res.output.iterations,
            "objective": program.objective,
            "objective_beta": verdict.beta,
            "condition_bound": bounds[1] / bounds[0],
            "certified_bounds": {"w_lo": bounds[0], "w_hi": bounds[1]},
            "imposed_bounds": {"w_lo": spec.synthesis.w_lo, "w_hi": verdict.w_hi},
        },
        sos_certificate={
            "constraints": len(certs),
            "certified": verdict.certified,
            "margin": spec.synthesis.margin,
            "margins": program.margins,
            "worst_deficit": float(deficits.max()) if deficits.size else 0.0,
            "min_gram_eig": float(min((c["min_gram_eig"] for c in certs), default=0.0)),
            "max_residual": float(max((c["max_residual"] for c in certs), default=0.0)),
            "meaning": "each SOS constraint P - margin*I = Gram + residual on the unit box of its "
            "variables; certified when sum_blocks N*max(0,-eig_min) + sum|residual| <= its margin",
        },
        problem={
            **prog.size(),
            "constraints": len(prog.constraints),
            "grid_points": len(form.parameters.points) if form.parameters.how == "grid" else 0,
            "decision_variables": prog.ndec,
        },
        timings={
            "total_s": round(time.perf_counter() - t_start, 3),
            "final_solve_s": round(res.output.solve_time, 3),
            "final_build_s": round(res.build_time, 3),
        },
    )
