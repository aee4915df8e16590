"""Closed-loop simulation of a spec's scenario: the adaptive controller and the frozen baseline.

Fixed-step RK4 at the control rate with zero-order hold on u; the true system runs with θ*;
the reference is generated from the current model θ̂(t) (:mod:`arccm.reference`), θ̂ comes
from an estimator (:mod:`arccm.estimators`). Along the run: the geodesic energy E(t), ρ(t),
EB2, EB3 and EB_online (:mod:`arccm.bounds`). Writing the results is :mod:`arccm.outputs`.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from .bounds import eb3_step, energy_bound, rho
from .controller import CONTROLLERS, make_controller
from .errors import ArccmError
from .estimators import Frozen, Gradient, Schedule, SetMembership
from .geodesic import GeodesicSolver
from .limits import exceeded, limit
from .metric import ContractionMetric
from .reference import SpecReference
from .scenario import ESTIMATOR_OPTIONS, ESTIMATORS

MAX_DEGREE, MAX_NODES = 40, 200  # beyond these one geodesic solve takes far longer than a step
RTOL, ATOL = 1e-3, 1e-9  # E may exceed a bound by this much before it counts (ZOH, quadrature)
PACKAGED_METRIC = "gessow_lopez_metric.json"


@dataclass
class Run:
    """One controller's trajectory, sampled at every control step (K + 1 samples)."""

    name: str
    t: np.ndarray
    x: np.ndarray
    x_d: np.ndarray
    u: np.ndarray
    theta_hat: np.ndarray
    E: np.ndarray
    EB2: np.ndarray
    EB3: np.ndarray
    rho: np.ndarray
    geodesic_ms: np.ndarray
    residual: np.ndarray
    iterations: np.ndarray
    fallbacks: int
    left_domain: int
    geodesic_left_domain: int
    wall_s: float
    outside_estimation_error: int = 0  # steps with |θ̂ᵢ − θ*ᵢ| > eᵢ (C1-R does not cover them)
    EB_online: np.ndarray | None = None  # Ė_b = −ρE_b + γ·(online bound on |θ̃|)²
    theta_hat_dot: np.ndarray | None = None
    theta_error_bound: np.ndarray | None = None
    rate_declared: float = 0.0
    estimator: str = ""
    set_lo: np.ndarray | None = None  # set membership: the consistent box over time
    set_hi: np.ndarray | None = None
    set_empty: bool = False  # a measurement contradicted the declared error bound
    controller: str = "geodesic"
    # Ė + 2λE under the model at θ̂ (first variation, θ̂ held) at each step: ≤ 0 is the nominal
    # decrease E ≤ E(0)e^{−2λt}; the min-norm controller imposes it
    decrease: np.ndarray | None = None

    rate_scale: float = 0.0  # λ of the metric (for the tolerance of decrease_violations)

    def decrease_violations(self) -> int:
        """Steps where Ė > −2λE under the model beyond rounding (RTOL·2λE + ATOL)."""
        if self.decrease is None:
            return 0
        ok = self.decrease <= RTOL * 2.0 * self.rate_scale * self.E + ATOL
        return int(np.sum(~ok & np.isfinite(self.decrease)))

    def bound_ratio(self, bound: np.ndarray) -> float:
        """max E/bound over t > 0 (at t = 0 both bounds equal E(0) by construction)."""
        return float(np.max(self.E[1:] / np.maximum(bound[1:], 1e-300)))

    def violations(self, bound: np.ndarray) -> int:
        return int(np.sum(self.E > bound * (1 + RTOL) + ATOL))


@dataclass
class SimulationResult:
    """Both runs plus settings; ``.plot()`` draws the paper's figures."""

    runs: dict[str, Run]
    metric: ContractionMetric
    settings: dict = field(default_factory=dict)

    @property
    def theta_true(self) -> np.ndarray:
        return np.array(self.settings["theta_true"], dtype=float)

    @property
    def metric_idx(self) -> list[int]:
        params = list(self.metric.spec.parameters)
        return [params.index(t) for t in self.metric.spec.metric_parameters]

    def __getitem__(self, name: str) -> Run:
        return self.runs[name]

    @property
    def ok(self) -> bool:
        return all(
            r.violations(r.EB2) == 0
            and r.violations(r.EB3) == 0
            and r.violations(r.EB_online) == 0
            and r.outside_estimation_error == 0
            and (r.controller != "min-norm" or r.decrease_violations() == 0)
            and np.isfinite(r.E).all()
            and np.isfinite(r.x).all()
            and np.isfinite(r.u).all()
            for r in self.runs.values()
        )

    def summary(self) -> dict:
        m = self.metric
        out = {
            "lam": m.lam,
            "mu": m.mu,
            "gamma": m.gamma,
            "alpha": m.gamma**0.5,
            "mode": m.mode,
            "matched_damping": m.matched_damping,
            "lam_convention": "distance rate; energy decays at 2*lam",
            "tolerance": {"rtol": RTOL, "atol": ATOL},
            "ok": self.ok,
        }
        wall = 0.0
        for name, r in self.runs.items():
            ms = r.geodesic_ms
            wall += r.wall_s
            out[name] = {
                "wall_s": r.wall_s,
                "geodesic_ms_median": float(np.median(ms)),
                "geodesic_ms_p99": float(np.percentile(ms, 99)),
                "geodesic_ms_warm_median": float(np.median(ms[1:]))
                if ms.size > 1
                else float(ms[0]),
                "geodesic_fallbacks": r.fallbacks,
                "geodesic_residual_median": float(np.median(r.residual)),
                "geodesic_residual_max": float(np.max(r.residual)),
                "geodesic_iterations_mean": float(np.mean(r.iterations)),
                "max_E_over_EB2": r.bound_ratio(r.EB2),
                "max_E_over_EB3": r.bound_ratio(r.EB3),
                "EB2_violations": r.violations(r.EB2),
                "EB3_violations": r.violations(r.EB3),
                "final_energy": float(r.E[-1]),
                "estimator": r.estimator,
                "final_theta_error": float(np.linalg.norm(r.theta_hat[-1] - self.theta_true)),
                "max_rate_used": float(
                    np.max(np.sum(np.abs(r.theta_hat_dot[:, self.metric_idx]), axis=1))
                )
                if self.metric_idx
                else 0.0,
                "rate_declared": r.rate_declared,
                "set_empty": r.set_empty,
                "max_E_over_EB_online": r.bound_ratio(r.EB_online),
                "EB_online_violations": r.violations(r.EB_online),
                "peak_abs_u": float(np.max(np.abs(r.u))),
                "rms_u": float(np.sqrt(np.mean(r.u**2))),
                "steps_outside_estimation_error": r.outside_estimation_error,
                "initial_energy": float(r.E[0]),
                "steps_outside_domain": r.left_domain,
                "geodesics_outside_domain": r.geodesic_left_domain,
                "controller": r.controller,
                "nominal_decrease_violations": r.decrease_violations(),
                "max_nominal_decrease_excess": float(
                    np.nanmax(r.decrease / np.maximum(r.E, 1e-300))
                )
                if r.decrease is not None and np.isfinite(r.decrease).any()
                else None,
            }
        out["wall_s"] = wall
        for key in (
            "geodesic_ms_median",
            "geodesic_ms_p99",
            "geodesic_fallbacks",
            "max_E_over_EB2",
            "max_E_over_EB3",
            "max_E_over_EB_online",
            "final_energy",
            "peak_abs_u",
            "rms_u",
        ):
            out[key] = {name: out[name][key] for name in self.runs}
        out["settings"] = self.settings
        return out

    def plot(self):
        """(energy figure, states figure) as matplotlib Figures."""
        from .figures import energy_figure, states_figure

        return energy_figure(self), states_figure(self)


def simulate(
    metric: ContractionMetric,
    *,
    reference=None,
    estimator=None,
    theta_true=None,
    x0=None,
    x_offset=None,
    t_final: float | None = None,
    rate: float | None = None,
    reference_initial: dict | None = None,
    x2d0: float | None = None,
    degree: int = 6,
    nodes: int | None = None,
    adapt_start: float | None = None,
    adapt_end: float | None = None,
    controllers=("adaptive", "frozen"),
    progress=None,
    geodesic_solver=GeodesicSolver,
    check_domain: bool = True,
    estimator_options: dict | None = None,
    noise: float = 0.0,
    seed: int = 0,
    uncertified: bool = False,
    checked: bool = False,
    controller: str | None = None,
) -> SimulationResult:
    """Simulate the adaptive controller and the frozen baseline on the spec's scenario.

    Parameters
    ----------
    metric : ContractionMetric
    reference : Reference, optional
        x_d, u_d for the current model (:class:`arccm.reference.Reference`); default the
        spec's ``[reference]``.
    estimator : str or Estimator, optional
        θ̂(t) of the adaptive run: "schedule" (from the midpoint of Θ, linear to θ* on the
        ``schedule`` window), "frozen", "gradient" (:class:`arccm.estimators.Gradient`), or any
        object of the :class:`arccm.estimators.Estimator` protocol; default ``[simulation]
        estimator``.
    estimator_options : dict, optional
        For "gradient": ``gain``, ``tau``, ``rate`` (default ``[simulation.estimator_options]``).
    noise, seed : float, int
        Measurement noise uniform in [−noise, noise] per state on the x the controller and the
        estimator see, seeded by ``seed``.
    theta_true : dict or sequence, optional
        θ* of the plant (default ``[simulation] theta_true``).
    x0, x_offset : sequence, optional
        Initial state, or x_d(0) + offset (default ``[simulation] x0`` / ``x0_offset``).
    t_final, rate : float, optional
        Seconds simulated and control rate in Hz (RK4 with zero-order hold on u).
    reference_initial : dict, optional
        x_d(0) of integrated reference states by name (``x2d0`` is ``{"x2": x2d0}``).
    degree, nodes : int
        Chebyshev degree of the geodesic and its quadrature nodes (default degree + 2).
    adapt_start, adapt_end : float, optional
        Override the schedule's window.
    progress : callable, optional
        Receives lines of text (default: stderr).
    check_domain : bool
        False lets x(0) lie outside X (a warning instead of an error).
    uncertified : bool
        Run a metric whose file fails its digest or whose spot check fails (refused
        otherwise); the summary says so.
    checked : bool
        The caller has already run :func:`check_metric` on this metric (a campaign does it
        once for all runs).
    controller : str, optional
        The feedback law (:mod:`arccm.controller`): "geodesic" (u = u_d + ∫K γ_s ds) or
        "min-norm" (the pointwise min-norm feedback); default ``[simulation] controller``.
    """
    spec = metric.spec
    say = progress or (lambda s: print(s, file=sys.stderr, flush=True))
    sim = spec.simulation
    t_final, rate, controller = check_run_options(
        metric,
        t_final=t_final,
        rate=rate,
        estimator=estimator,
        estimator_options=estimator_options,
        noise=noise,
        seed=seed,
        controllers=controllers,
        controller=controller,
    )
    if estimator_options is None:
        estimator_options = sim.estimator_options
    if x0 is None and x_offset is None:
        x0, x_offset = sim.x0, sim.x0_offset
    adapt_start = sim.schedule[0] if adapt_start is None else adapt_start
    adapt_end = sim.schedule[1] if adapt_end is None else adapt_end
    if x2d0 is not None:
        reference_initial = {**(reference_initial or {}), "x2": x2d0}
    if isinstance(degree, bool) or not isinstance(degree, int) or not 2 <= degree <= MAX_DEGREE:
        raise ArccmError(
            f"degree = {degree!r}: the geodesic degree must be an integer in [2, {MAX_DEGREE}]"
        )
    if nodes is not None and (
        isinstance(nodes, bool)
        or not isinstance(nodes, int)
        or not degree + 1 <= nodes <= MAX_NODES
    ):
        raise ArccmError(
            f"nodes = {nodes!r}: need an integer in [degree + 1, {MAX_NODES}] = [{degree + 1}, {MAX_NODES}]"
        )
    check_metric(metric, uncertified=uncertified, checked=checked)
    if uncertified and not checked and not (metric.certified and metric.spot_check.ok):
        say(
            "  warning: simulating an uncertified metric ("
            + (metric.uncertified or "its spot check failed")
            + "): the energy bounds are not certified"
        )
    for name, v in (("x0", x0), ("x_offset", x_offset)):
        if v is not None:
            arr = np.asarray(v, dtype=float)
            if arr.shape != (spec.n,) or not np.all(np.isfinite(arr)):
                raise ArccmError(
                    f"{name} must be {spec.n} finite numbers ({', '.join(spec.states)})"
                )
    if x0 is not None and x_offset is not None:
        raise ArccmError("give x0 or x_offset, not both")
    theta_true = _theta_true(spec, theta_true)
    lo = np.array([spec.parameters[t][0] for t in spec.parameters])
    hi = np.array([spec.parameters[t][1] for t in spec.parameters])
    mid = 0.5 * (lo + hi)
    half_norm = float(np.linalg.norm(0.5 * (hi - lo)))
    if np.any(theta_true < lo) or np.any(theta_true > hi):
        raise ArccmError(f"theta_true {theta_true.tolist()} lies outside Theta")
    err = np.array([metric.estimation_error[t] for t in spec.parameters])
    if metric.mode == "rigorous" and np.any(np.abs(mid - theta_true) > err + 1e-12):
        raise ArccmError(
            f"|theta_hat(0) - theta_true| = {np.abs(mid - theta_true).round(4).tolist()} exceeds the "
            f"estimation error {err.tolist()} the metric's C1-R certificate covers; choose "
            "theta_true closer to the midpoint of Theta or synthesise with a larger estimation_error"
        )
    ref = SpecReference(spec) if reference is None else reference
    ref.reset(reference_initial)
    xd0, _ = ref.output(0.0, mid, np.zeros_like(mid))
    if x0 is None:
        x0 = xd0 + (0.0 if x_offset is None else np.asarray(x_offset, dtype=float))
    x0 = np.asarray(x0, dtype=float)
    X_lo = np.array([spec.domain[s][0] for s in spec.states])
    X_hi = np.array([spec.domain[s][1] for s in spec.states])
    if np.any(x0 < X_lo) or np.any(x0 > X_hi):
        message = (
            f"initial state {x0.tolist()} is outside the certified domain X "
            f"{[list(spec.domain[s]) for s in spec.states]}"
        )
        if check_domain:
            raise ArccmError(message + "; choose --x0 inside it (or pass --no-domain-check)")
        say(f"  warning: {message}; the bounds are not certified there")
    metric_idx = [list(spec.parameters).index(t) for t in spec.metric_parameters]
    say(
        f"arccm simulate: lam = {metric.lam:g}, mu = {metric.mu:g}, gamma = {metric.gamma:.4g} "
        f"(mode {metric.mode}), {controller} controller; {t_final:g} s at {rate:g} Hz, "
        f"x(0) = {np.round(x0, 4).tolist()}"
    )
    settings = {
        "t_final": t_final,
        "rate_hz": rate,
        "x0": x0.tolist(),
        "reference_initial": reference_initial or {},
        "geodesic_degree": degree,
        "geodesic_nodes": nodes or degree + 2,
        "theta_true": theta_true.tolist(),
        "theta_hat0": mid.tolist(),
        "estimator": estimator
        if isinstance(estimator, str)
        else sim.estimator
        if estimator is None
        else type(estimator).__name__,
        "estimator_options": estimator_options or {},
        "noise": noise,
        "seed": seed,
        "controller": controller,
        "integrator": "RK4, zero-order hold",
        "metric_file": metric.record.get("source_file", ""),
        "certified": metric.certified and metric.spot_check.ok,
        "uncertified_reason": metric.uncertified
        or (None if metric.spot_check.ok else "the spot check of its conditions failed"),
    }
    ctx = _Context(
        metric,
        x0,
        t_final,
        rate,
        degree,
        nodes,
        theta_true,
        err,
        metric_idx,
        X_lo,
        X_hi,
        say,
        geodesic_solver,
        float(noise),
        int(seed),
        controller,
    )
    box = [spec.parameters[t] for t in spec.parameters]
    if settings["estimator"] == "schedule":
        settings["adaptation_window"] = [adapt_start, adapt_end]

    def make(name):
        if name == "frozen":
            return Frozen(mid, half_norm)
        if name == "schedule":
            est = Schedule(mid, theta_true, adapt_start, adapt_end)
            est.a_priori_error = half_norm  # θ̂ stays between the midpoint and θ*
            return est
        rate_default = metric.lam / metric.mu if metric.mu else 1.0
        if name == "gradient":
            opts = {"gain": 5.0, "tau": 0.05, "rate": rate_default}
        else:
            opts = {"tau": 0.05, "rate": rate_default, "noise_bound": None}
        opts.update(estimator_options or {})
        if name == "gradient":
            return Gradient(dyn, mid, box, metric_idx, **opts)
        return SetMembership(dyn, mid, box, metric_idx, noise=noise, **opts)

    dyn = metric.dynamics
    chosen = estimator if estimator is not None else sim.estimator
    runs = {}
    for name in controllers:
        if name == "adaptive":
            est = make(chosen) if isinstance(chosen, str) else chosen
        else:
            est = make("frozen")
        rb = float(rho(metric.lam, metric.mu, est.rate_bound(metric_idx)))
        if rb <= 0:
            raise ArccmError(
                f"rho_bar = 2*lam - mu*r = {rb:.4g} <= 0 with the estimator's declared rate "
                f"r = {est.rate_bound(metric_idx):g}: the adaptation is too fast for this metric; "
                "lower the rate bound"
            )
        ref.reset(reference_initial)
        runs[name] = _run(name, est, ref, ctx)
    return SimulationResult(runs, metric, settings)


def check_run_options(
    metric,
    *,
    t_final,
    rate,
    estimator,
    estimator_options,
    noise,
    seed,
    controllers,
    controller=None,
) -> tuple[float, float, str]:
    """Every run option checked before any work (a campaign calls this before its cluster
    starts); returns (t_final, rate, controller) with the spec's defaults filled in."""
    sim = metric.spec.simulation
    controller = sim.controller if controller is None else controller
    weak = metric.c2 == "weak"
    if controller is None:  # what the metric supports: weak C2 only the min-norm feedback
        controller = "min-norm" if weak else "geodesic"
    if controller not in CONTROLLERS:
        raise ArccmError(f"controller {controller!r} is not one of {list(CONTROLLERS)}")
    if weak and controller != "min-norm":
        raise ArccmError(
            f"the {controller} controller needs C2 in its strong form; this metric has weak C2 "
            "(W depends on actuated states): use --controller min-norm"
        )
    if not (isinstance(noise, int | float) and math.isfinite(noise) and noise >= 0):
        raise ArccmError(f"noise = {noise!r} must be a finite number >= 0")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ArccmError(f"seed = {seed!r} must be an integer >= 0")
    t_final = sim.t_final if t_final is None else t_final
    rate = sim.rate if rate is None else rate
    for name, v in (("t_final", t_final), ("rate", rate)):
        if (
            isinstance(v, bool)
            or not isinstance(v, int | float)
            or not (math.isfinite(v) and v > 0)
        ):
            raise ArccmError(f"{name} = {v!r} must be a finite number > 0")
    steps = t_final * rate
    if not steps >= 1:
        raise ArccmError(
            f"t_final * rate = {steps:.3g}: fewer than one control step; raise --t-final or --rate"
        )
    if steps > limit("simulation_steps"):
        raise ArccmError(exceeded("simulation_steps", steps, "t_final * rate"))
    if not controllers or any(c not in ("adaptive", "frozen") for c in controllers):
        raise ArccmError(
            f"controllers = {tuple(controllers)!r}: give one or both of 'adaptive', 'frozen'"
        )
    chosen = sim.estimator if estimator is None else estimator
    if isinstance(chosen, str):
        if chosen not in ESTIMATORS:
            raise ArccmError(f"estimator {chosen!r} is not one of {list(ESTIMATORS)}")
        options = estimator_options or {}
        allowed = ESTIMATOR_OPTIONS[chosen]
        unknown = sorted(set(options) - set(allowed))
        if estimator_options and not allowed:
            raise ArccmError(f"the {chosen} estimator takes no options; got {sorted(options)}")
        if unknown:
            raise ArccmError(
                f"estimator_options for {chosen}: unknown {unknown}; known: {sorted(allowed)}"
            )
        for k, v in options.items():
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not (math.isfinite(v) and v > 0)
            ):
                raise ArccmError(f"estimator option {k} = {v!r} must be a finite number > 0")
    return float(t_final), float(rate), controller


def check_metric(metric: ContractionMetric, *, uncertified: bool = False, checked: bool = False):
    """Refuse a metric that cannot be simulated honestly: W not positive definite (always), a
    file that fails its digest or a failed spot check of its conditions (unless
    ``uncertified``). The spot check is :func:`arccm.verify.verify` at 500 samples and up to
    1500 corner and face points (about 0.1 s), run once per metric object."""
    if checked:
        return
    _check_positive_definite(metric)
    report = metric.spot_check
    if uncertified:
        return
    if not metric.certified:
        raise ArccmError(
            f"the metric is uncertified: {metric.uncertified}; run 'arccm verify' on it or "
            "re-run 'arccm synthesize' (pass --uncertified to simulate it anyway)"
        )
    if not report.ok:
        worst = max(
            (c for c in report.conditions if c.claimed),
            key=lambda c: max(c.max_eig, c.structured_max_eig),
        )
        raise ArccmError(
            f"the metric fails a spot check of its conditions: {worst.name} has the largest "
            f"eigenvalue {max(worst.max_eig, worst.structured_max_eig):.3g} > 0 at "
            f"{worst.violations + worst.structured_violations} of "
            f"{report.samples + report.structured_points} points; run 'arccm verify' on it (pass "
            "--uncertified to simulate it anyway)"
        )


def _check_positive_definite(metric: ContractionMetric, samples: int = 4000) -> None:
    """Refuse a metric whose W is not positive definite on X × Θ (corners and samples)."""
    from .verify import sample_box, structured_points

    spec = metric.spec
    box = [spec.domain[s] for s in spec.states] + [spec.parameters[t] for t in spec.parameters]
    lo, hi = np.array(box).T
    rng = np.random.default_rng(0)
    unit = np.vstack(
        [structured_points(len(box), 4096, rng), sample_box(rng, [(0, 1)] * len(box), samples)]
    )
    pts = lo + (hi - lo) * unit
    W = metric.W(pts[:, : spec.n], pts[:, spec.n :])
    with np.errstate(all="ignore"):
        finite = np.isfinite(W).all(axis=(1, 2))
        ok = finite.all() and np.linalg.eigvalsh(W)[:, 0].min() > 0
    if not ok:
        raise ArccmError(
            "the metric's W is not positive definite on X x Theta; it cannot define an energy "
            "(run 'arccm verify' on it)"
        )


def _theta_true(spec, value) -> np.ndarray:
    """θ* as an array in spec order, from a dict, a sequence or the spec's [simulation]."""
    if value is None:
        value = spec.simulation.theta_true
        if value is None and spec.p:
            raise ArccmError(
                f"{spec.source}: no theta_true: add [simulation] theta_true = {{...}} to the spec "
                "or give --theta-true NAME=VALUE"
            )
    if isinstance(value, dict):
        unknown = sorted(set(value) - set(spec.parameters))
        missing = [t for t in spec.parameters if t not in value]
        if unknown or missing:
            raise ArccmError(
                f"theta_true: unknown {unknown} / missing {missing}; give every parameter "
                f"{list(spec.parameters)}"
            )
        value = [value[t] for t in spec.parameters]
    arr = np.asarray(value if value is not None else [], dtype=float).reshape(-1)
    if arr.shape != (spec.p,) or not np.all(np.isfinite(arr)):
        raise ArccmError(f"theta_true must be {spec.p} finite numbers {list(spec.parameters)}")
    for t, v in zip(spec.parameters, arr, strict=True):
        lo, hi = spec.parameters[t]
        if not lo <= v <= hi:
            raise ArccmError(f"theta_true {t} = {v:g} lies outside Theta [{lo:g}, {hi:g}]")
    return arr


@dataclass
class _Context:
    """What both runs share."""

    metric: ContractionMetric
    x0: np.ndarray
    t_final: float
    rate: float
    degree: int
    nodes: int | None
    theta_true: np.ndarray
    estimation_error: np.ndarray  # eᵢ of the metric's C1-R certificate
    metric_idx: list[int]
    X_lo: np.ndarray
    X_hi: np.ndarray
    say: object
    solver_class: type
    noise: float = 0.0
    seed: int = 0
    controller: str = "geodesic"


def _run(name, est, ref, ctx: _Context) -> Run:
    """One closed-loop run: per control step θ̂ ← estimate(), x_d, u_d ← reference, u ←
    controller (on the measured x), plant RK4 with u held, then estimator.step()."""
    metric, x0, t_final, rate = ctx.metric, ctx.x0, ctx.t_final, ctx.rate
    theta_true, metric_idx, X_lo, X_hi, say = (
        ctx.theta_true,
        ctx.metric_idx,
        ctx.X_lo,
        ctx.X_hi,
        ctx.say,
    )
    dyn = metric.dynamics
    h = 1.0 / rate
    K = int(round(t_final * rate))
    n, m, p = metric.n, metric.m, metric.p
    ctrl = make_controller(
        ctx.controller, metric, degree=ctx.degree, nodes=ctx.nodes, solver_class=ctx.solver_class
    )
    rng = np.random.default_rng([ctx.seed, 0 if name == "adaptive" else 1])

    def measure(xx):
        return xx + rng.uniform(-ctx.noise, ctx.noise, n) if ctx.noise else xx

    t = np.arange(K + 1) * h
    X = np.empty((K + 1, n))
    XD = np.empty((K + 1, n))
    U = np.empty((K + 1, m))
    TH = np.empty((K + 1, p))
    THD = np.empty((K + 1, p))
    BOUND = np.empty(K + 1)  # the estimator's online bound on |θ̂ − θ|₂
    has_set = hasattr(est, "set_lo")
    SETLO = np.full((K + 1, p), np.nan)
    SETHI = np.full((K + 1, p), np.nan)
    E = np.empty(K + 1)
    EB3 = np.empty(K + 1)
    EBO = np.empty(K + 1)
    RHO = np.empty(K + 1)
    ms = np.empty(K + 1)
    res = np.empty(K + 1)
    DEC = np.empty(K + 1)
    its = np.empty(K + 1, dtype=int)
    fallbacks = outside = geo_outside = outside_err = 0
    x = x0.copy()
    xm = measure(x)
    if hasattr(est, "begin"):
        est.begin(xm)
    wall0 = time.perf_counter()
    next_report = 1.0
    B = dyn.B
    online = getattr(est, "error_bound", None)

    def f_true(xx, uu):
        return dyn.drift_point(xx, theta_true) + B @ uu

    def theta_error(v):
        return float(np.sum((v - theta_true) ** 2))

    for k in range(K + 1):
        tk = t[k]
        th, thd = est.estimate()
        xd, ud = ref.output(tk, th, thd)
        t0 = time.perf_counter()
        try:
            if not (np.isfinite(xm).all() and np.isfinite(xd).all() and np.isfinite(ud).all()):
                raise ValueError("non-finite state or reference")
            with np.errstate(all="ignore"):
                u, geo = ctrl(xm, xd, ud, th)
        except (ValueError, np.linalg.LinAlgError):
            X[k], XD[k] = x, xd  # the state, the reference or the geodesic diverged: stop
            for arr in (U, TH, THD, BOUND, E, EB3, EBO, RHO, ms, res, DEC):
                arr[k] = np.nan
            its[k] = 0
            k -= 1
            break
        ms[k] = 1e3 * (time.perf_counter() - t0)
        X[k], XD[k], U[k], TH[k], THD[k] = x, xd, u, th, thd
        BOUND[k] = online() if online is not None else est.a_priori_error
        if has_set:
            SETLO[k], SETHI[k] = est.set_lo, est.set_hi
        E[k], res[k], its[k] = geo.energy, geo.residual, geo.iterations
        DEC[k] = ctrl.decrease
        RHO[k] = float(rho(metric.lam, metric.mu, np.sum(np.abs(thd[metric_idx]))))
        fallbacks += geo.fallback
        if np.any(np.abs(th - theta_true) > ctx.estimation_error + 1e-12):
            outside_err += 1
        if np.any(x < X_lo) or np.any(x > X_hi):
            outside += 1
        if np.any(geo.points < X_lo) or np.any(geo.points > X_hi):
            geo_outside += 1
        if k == 0:
            EB3[0] = EBO[0] = E[0]
        else:
            # EB3 and EB_online over [t_{k-1}, t_k] from the recorded history: ρ of the step,
            # |θ̃|² (or the online bound²) at its ends and at the midpoint of the linear θ̂
            a, b = TH[k - 1], TH[k]
            d = (theta_error(a), theta_error(0.5 * (a + b)), theta_error(b))
            EB3[k] = eb3_step(EB3[k - 1], h, RHO[k - 1], *d, metric.gamma)
            o = (BOUND[k - 1] ** 2, (0.5 * (BOUND[k - 1] + BOUND[k])) ** 2, BOUND[k] ** 2)
            EBO[k] = eb3_step(EBO[k - 1], h, RHO[k - 1], *o, metric.gamma)
        if k == K or not np.all(np.isfinite(u)):
            break
        k1 = f_true(x, u)
        k2 = f_true(x + 0.5 * h * k1, u)
        k3 = f_true(x + 0.5 * h * k2, u)
        k4 = f_true(x + h * k3, u)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        ref.advance(tk, h, th)
        xm = measure(x)
        est.step(tk, h, xm, u)
        if tk + h >= next_report - 1e-12:
            say(
                f"  {name}: t = {tk + h:5.2f} s / {t_final:g} s, E = {E[k]:.3e}, "
                f"{time.perf_counter() - wall0:5.1f} s wall"
            )
            next_report += 1.0
    if k < K:  # a non-finite value ended the run: the rest is NaN, and the run fails
        for arr in (X, XD, U, TH, THD, BOUND, E, EB3, EBO, RHO, ms, res, DEC):
            arr[k + 1 :] = np.nan
        its[k + 1 :] = 0
        say(f"  {name}: a value became non-finite at t = {t[k + 1]:.3f} s; the run stops")
    wall = time.perf_counter() - wall0
    rate_bound = est.rate_bound(metric_idx)
    EB2 = energy_bound(t, E[0], metric.lam, metric.mu, metric.gamma, rate_bound, est.a_priori_error)
    if fallbacks:
        say(f"  {name}: {fallbacks} geodesic solve(s) fell back to the straight line")
    if outside or geo_outside:
        say(
            f"  warning: {name}: the state left the certified domain X at {outside} step(s), "
            f"a geodesic at {geo_outside} step(s); the bounds are not certified there"
        )
    if outside_err and metric.mode == "rigorous":
        say(
            f"  warning: {name}: |theta_hat - theta_true| exceeded the certified estimation error at "
            f"{outside_err} step(s); C1-R and the energy bounds are not certified there"
        )
    return Run(
        name,
        t,
        X,
        XD,
        U,
        TH,
        E,
        EB2,
        EB3,
        RHO,
        ms,
        res,
        its,
        fallbacks,
        outside,
        geo_outside,
        wall,
        outside_err if metric.mode == "rigorous" else 0,
        EB_online=EBO,
        theta_hat_dot=THD,
        theta_error_bound=BOUND,
        rate_declared=rate_bound,
        estimator=type(est).__name__,
        set_lo=SETLO if has_set else None,
        set_hi=SETHI if has_set else None,
        set_empty=bool(getattr(est, "empty", False)),
        controller=ctx.controller,
        decrease=DEC,
        rate_scale=metric.lam,
    )


def packaged_metric_path() -> Path:
    return Path(str(resources.files("arccm") / "data" / PACKAGED_METRIC))
