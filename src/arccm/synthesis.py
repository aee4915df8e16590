"""Offline synthesis of an aRCCM: conditions C1–C3 and the bounds as SOS programs.

Formulation (MATH.md §2, §5), for constant B acting on the actuated rows R:

* W_θ(x) is a symmetric polynomial in the unactuated states x_U (degree ``degree``) and the
  metric parameters (degree ``parameter_degree``): C2 holds by construction.
* C1 in the variables β = 1/γ (linear, equivalent to the Schur form for γ > 0):
  −∂_F W + He(AW + BY) + 2λW + β D Dᵀ ⪯ 0. Y cancels every term in the matched rows
  (:mod:`arccm.metric`), so C1 ⇔ its unmatched block Q_UU ⪯ −εI, which needs no Y at all.
  Q_UU is affine in the actuated states and in the non-metric parameters: imposed at the
  vertices of their intervals (exact by convexity); metric parameters on a grid.
* C3: μW ∓ ∂W/∂θᵢ ⪰ εI and the bounds (w_lo + ε)I ⪯ W ⪯ (w_hi − ε)I at every grid point.
* Objective: maximise β (minimise γ = α²), β ≤ 1/γ_min.
"""

from __future__ import annotations

import itertools
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import sympy

from .errors import ArccmError
from .metric import ContractionMetric
from .poly import PolyMatrix, from_sympy, monomials
from .sos import SOSProgram
from .spec import SystemSpec


@dataclass
class SynthesisResult:
    """What a synthesis did: the (λ, μ) search, solver figures, certificate check, timings."""

    lam: float
    mu: float
    gamma: float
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


# Clarabel's 1e-8 defaults stall near the end on large grids ("AlmostSolved" after 22
# iterations on the 21×21 example); 1e-6 ends "Solved" in 18. What a result rests on is the
# certificate check (deficit <= margin = 1e-3), which 1e-6 passes with deficits of 1e-13.
_SOLVER_DEFAULTS = {"clarabel": {"tol_gap_abs": 1e-6, "tol_gap_rel": 1e-6, "tol_feas": 1e-6}}


class _Formulation:
    """The symbolic parts of C1–C3, computed once and reused for every (λ, μ) and grid point."""

    def __init__(self, spec: SystemSpec, grid: int):
        self.spec = spec
        self.vars = spec.states + list(spec.parameters)
        n = spec.n
        self.U, self.R = spec.unactuated, spec.actuated
        self.metric_params = spec.metric_parameters
        self.other_params = [t for t in spec.parameters if t not in self.metric_params]
        idx = {v: i for i, v in enumerate(self.vars)}
        mx = monomials(len(self.vars), spec.metric.degree, only=self.U)
        mp = (
            monomials(
                len(self.vars),
                spec.metric.parameter_degree,
                only=[idx[t] for t in self.metric_params],
            )
            if self.metric_params
            else mx[:1] * 0
        )
        self.W_monomials = (mx[:, None, :] + mp[None, :, :]).reshape(-1, len(self.vars))
        x, th = spec.symbols
        F = spec.f + (spec.D * sympy.Matrix(th) if spec.p else sympy.zeros(n, 1))
        FU = F.extract(self.U, [0])
        self.F_U = [from_sympy(FU[k], self.vars) for k in range(len(self.U))]
        self.A_U = from_sympy(FU.jacobian(sympy.Matrix(x)), self.vars)
        DU = spec.D.extract(self.U, list(range(spec.p))) if spec.p else None
        self.DDt = from_sympy(DU * DU.T, self.vars) if DU is not None and any(DU) else None
        self.box_U = {spec.states[i]: spec.domain[spec.states[i]] for i in self.U}
        axes = [np.linspace(*spec.parameters[t], grid) for t in self.metric_params]
        self.grid = [
            dict(zip(self.metric_params, pt, strict=True)) for pt in itertools.product(*axes)
        ]

    def program(self, lam: float, mu: float, opts, progress=None):
        """The SOS program for fixed (λ, μ); returns (program, W, β or None)."""
        spec = self.spec
        prog = SOSProgram(self.vars)
        W = prog.new_poly(self.W_monomials, (spec.n, spec.n), symmetric=True)
        beta = prog.new_scalar() if self.DDt is not None else None
        eps, md = opts.margin, opts.multiplier_degree
        I = np.eye(spec.n)
        lo = PolyMatrix.constant(opts.w_lo * I, self.vars)
        hi = PolyMatrix.constant(opts.w_hi * I, self.vars)
        dW = [W.diff(t) for t in self.metric_params]
        for g, point in enumerate(self.grid):
            Wg = W.subs(point)
            Qg = self._c1_unmatched(Wg, point, lam, beta)
            for vertex in self._vertices(Qg):
                prog.add_sos(
                    -Qg.subs(vertex),
                    domain=self._domain(Qg, vertex),
                    margin=eps,
                    name=f"C1@{g}",
                    multiplier_degree=md,
                )
            prog.add_sos(
                Wg - lo, domain=self.box_U, margin=eps, name=f"W>=w_lo@{g}", multiplier_degree=md
            )
            prog.add_sos(
                hi - Wg, domain=self.box_U, margin=eps, name=f"W<=w_hi@{g}", multiplier_degree=md
            )
            for t, dWt in zip(self.metric_params, dW, strict=True):
                dg = dWt.subs(point)
                prog.add_sos(
                    mu * Wg - dg,
                    domain=self.box_U,
                    margin=eps,
                    name=f"C3+{t}@{g}",
                    multiplier_degree=md,
                )
                prog.add_sos(
                    mu * Wg + dg,
                    domain=self.box_U,
                    margin=eps,
                    name=f"C3-{t}@{g}",
                    multiplier_degree=md,
                )
            if progress and (g + 1) % max(1, len(self.grid) // 10) == 0:
                progress(f"  formulated grid point {g + 1}/{len(self.grid)}")
        if beta is not None:
            prog.add_sos(beta, name="beta>=0")
            prog.add_sos(
                PolyMatrix.constant(1.0 / opts.gamma_min, self.vars) - beta,
                name="beta<=1/gamma_min",
            )
            prog.maximize(beta)
        return prog, W, beta

    def _c1_unmatched(self, W: PolyMatrix, point: dict, lam: float, beta):
        """Q_UU = −Σ_j ∂W_UU/∂x_j F_j + He(A_U W_{:,U}) + 2λW_UU + β D_U D_Uᵀ at θ = point."""
        U = self.U
        AW = self.A_U.subs(point) @ W[:, U]
        Q = AW + AW.T + 2.0 * lam * W[U, U]
        for k, j in enumerate(U):
            Q = Q - self.F_U[k].subs(point) * W.diff(self.vars[j])[U, U]
        if beta is not None:
            Q = Q + beta * self.DDt
        return Q

    def _vertices(self, Q: PolyMatrix):
        """Vertex assignments for the actuated states and non-metric parameters Q is affine in."""
        names = [self.spec.states[i] for i in self.R] + self.other_params
        used = [v for v in names if Q.exps[:, self.vars.index(v)].max(initial=0) >= 1]
        affine = [v for v in used if Q.exps[:, self.vars.index(v)].max() == 1]
        ranges = {**self.spec.domain, **self.spec.parameters}
        return [
            dict(zip(affine, c, strict=True))
            for c in itertools.product(*(ranges[v] for v in affine))
        ]

    def _domain(self, Q: PolyMatrix, vertex: dict):
        """Box of the SOS indeterminates: x_U, plus actuated states Q is not affine in."""
        dom = dict(self.box_U)
        for i in self.R:
            s = self.spec.states[i]
            if s not in vertex and Q.exps[:, self.vars.index(s)].max(initial=0) > 1:
                dom[s] = self.spec.domain[s]
        for t in self.other_params:
            if t not in vertex and Q.exps[:, self.vars.index(t)].max(initial=0) > 0:
                raise ArccmError(
                    f"parameter {t} enters C1 non-affinely; make it a metric parameter"
                )
        return dom


def synthesize(
    spec: SystemSpec,
    *,
    lam=None,
    mu=None,
    grid: int | None = None,
    solver: str | None = None,
    verbose: bool = False,
    progress=None,
    solver_options: dict | None = None,
):
    """Synthesise an aRCCM for ``spec``; returns ``(ContractionMetric, SynthesisResult)``.

    ``lam`` and ``mu`` (a number or [low, high]) and ``grid`` override the spec. With an
    interval, λ is bisected for fixed μ (largest feasible), μ for fixed λ (smallest
    feasible), and with both intervals ρ̄ = 2λ − μ·r is maximised over a μ grid.
    ``progress`` is a callable taking a line of text (default: print to stderr);
    ``solver_options`` are passed to the backend (e.g. Clarabel settings).
    """
    t_start = time.perf_counter()
    say = progress or (lambda s: print(s, file=sys.stderr, flush=True))
    opts = spec.synthesis
    lam = opts.lam if lam is None else lam
    mu = opts.mu if mu is None else mu
    solver = solver or opts.solver
    if not spec.metric_parameters:
        mu = 0.0  # no metric parameter: C3 is void
    form = _Formulation(spec, grid or spec.metric.grid)
    say(
        f"arccm synthesize: {spec.name}: {len(form.grid)} grid point(s), metric parameters "
        f"{form.metric_params or 'none'}, W degree {spec.metric.degree}/{spec.metric.parameter_degree}"
    )
    search: list[dict] = []

    def attempt(lv, mv, final=False):
        t0 = time.perf_counter()
        prog, W, beta = form.program(lv, mv, opts, progress=say if final or not search else None)
        t_form = time.perf_counter() - t0
        res = prog.solve(
            solver,
            verbose=verbose,
            **{**_SOLVER_DEFAULTS.get(solver, {}), **(solver_options or {})},
        )
        step = {
            "lam": lv,
            "mu": mv,
            "status": res.status,
            "iterations": res.output.iterations,
            "formulate_s": round(t_form, 3),
            "build_s": round(res.build_time, 3),
            "solve_s": round(res.output.solve_time, 3),
        }
        cert = [res.certificate(c) for c in prog.constraints] if res.output.x is not None else []
        # "inaccurate" is accepted only when every SOS certificate checks out on its own
        accepted = res.ok or (res.status == "inaccurate" and _all_certified(cert, opts.margin))
        step["accepted"] = accepted
        search.append(step)
        note = " (accepted: every certificate checked)" if accepted and not res.ok else ""
        say(
            f"  step {len(search)}: lam={lv:.4g} mu={mv:.4g} -> {res.status}{note} "
            f"({res.output.iterations} it, formulate {t_form:.1f} s, solve {res.output.solve_time:.1f} s)"
        )
        return prog, W, beta, res, cert, accepted

    lam_search = isinstance(lam, list)
    mu_search = isinstance(mu, list) and bool(spec.metric_parameters)
    if mu_search and lam_search:
        r = opts.adaptation_rate
        best = None
        for mv in np.linspace(mu[0], mu[1], 4):
            lv = _bisect(
                lambda v, mv=mv: attempt(v, mv)[5], lam[0], lam[1], opts.bisection_steps, True
            )
            if lv is not None:
                rho = 2 * lv - mv * r
                say(f"  mu={mv:.4g}: lam*={lv:.4g}, rho_bar = 2 lam - mu r = {rho:.4g}")
                if best is None or rho > best[0]:
                    best = (rho, lv, mv)
        if best is None:
            raise ArccmError(f"{spec.source}: no feasible (lam, mu) in the given intervals")
        lam, mu = best[1], best[2]
    elif lam_search:
        lv = _bisect(lambda v: attempt(v, mu)[5], lam[0], lam[1], opts.bisection_steps, True)
        if lv is None:
            raise ArccmError(
                f"{spec.source}: infeasible at lam = {lam[0]}; lower the interval or mu"
            )
        lam = lv
    elif mu_search:
        mv = _bisect(lambda v: attempt(lam, v)[5], mu[0], mu[1], opts.bisection_steps, False)
        if mv is None:
            raise ArccmError(f"{spec.source}: infeasible at mu = {mu[1]}; raise mu or lower lam")
        mu = mv
    mu = float(mu) if not isinstance(mu, list) else float(mu[1])
    prog, W, beta, res, cert, accepted = attempt(float(lam), mu, final=True)
    if not accepted:
        why = " and its certificates do not check out" if res.status == "inaccurate" else ""
        raise ArccmError(
            f"{spec.source}: synthesis at lam = {lam:g}, mu = {mu:g} ended '{res.status}' "
            f"({res.output.raw_status}){why}; lower lam, raise mu, enlarge the degree or shrink the domain"
        )
    deficits = np.array([c["deficit"] for c in cert])
    margin = opts.margin
    certified = int(np.sum(deficits <= margin))
    b = res.scalar(beta) if beta is not None else 0.0
    if beta is not None and b <= 1e-12:
        raise ArccmError(
            f"{spec.source}: the unmatched uncertainty cannot be absorbed at lam = {lam:g} "
            "(beta = 1/gamma = 0, gamma unbounded); lower lam or shrink the parameter box"
        )
    gamma = 1.0 / b if beta is not None else 0.0
    Wn = res.value(W)
    coef = Wn.coefficients()
    keep = np.abs(coef).max(axis=(1, 2)) > 0
    timings = {
        "total_s": round(time.perf_counter() - t_start, 3),
        "final_solve_s": round(res.output.solve_time, 3),
        "final_build_s": round(res.build_time, 3),
    }
    size = prog.size()
    result = SynthesisResult(
        lam=float(lam),
        mu=mu,
        gamma=gamma,
        status=res.status,
        search=search,
        solver={
            "name": solver,
            "status": res.status,
            "raw_status": res.output.raw_status,
            "iterations": res.output.iterations,
            "objective_beta": b,
        },
        sos_certificate={
            "constraints": len(cert),
            "certified": certified,
            "margin": margin,
            "worst_deficit": float(deficits.max()) if deficits.size else 0.0,
            "min_gram_eig": float(min(c["min_gram_eig"] for c in cert)),
            "max_residual": float(max(c["max_residual"] for c in cert)),
            "meaning": "each SOS constraint P - margin*I = Gram + residual; certified when "
            "sum_blocks N*max(0,-eig_min) + sum|residual| <= margin (unit box)",
        },
        problem={
            **size,
            "grid_points": len(form.grid),
            "decision_variables": prog.ndec,
        },
        timings=timings,
    )
    say(
        f"  SOS certificates: {certified}/{len(cert)} checked within margin {margin:g} "
        f"(worst deficit {result.sos_certificate['worst_deficit']:.2e})"
    )
    metric = ContractionMetric(
        spec,
        Wn.exps[keep],
        coef[keep],
        lam=lam,
        mu=mu,
        gamma=gamma,
        w_lo=opts.w_lo,
        w_hi=opts.w_hi,
        mode=opts.mode,
        matched_damping=opts.matched_damping,
        record={
            "degrees": {
                "W_states": spec.metric.degree,
                "W_parameters": spec.metric.parameter_degree,
            },
            "grid": {
                "parameters": form.metric_params,
                "points_per_parameter": grid or spec.metric.grid,
                "values": {t: sorted({p[t] for p in form.grid}) for t in form.metric_params},
            },
            "certificate_basis": "SOS on the grid points only; between grid points: sampling (verify)",
            **result.to_dict(),
        },
    )
    return metric, result


def _all_certified(cert: list[dict], margin: float) -> bool:
    return bool(cert) and all(c["deficit"] <= margin for c in cert)


def _bisect(feasible, lo, hi, steps, larger_is_harder):
    """Bisection for the boundary of a monotone feasibility; None if the easy end fails."""
    easy, hard = (lo, hi) if larger_is_harder else (hi, lo)
    if feasible(hard):
        return hard
    if not feasible(easy):
        return None
    for _ in range(steps):
        mid = 0.5 * (easy + hard)
        if feasible(mid):
            easy = mid
        else:
            hard = mid
    return easy
