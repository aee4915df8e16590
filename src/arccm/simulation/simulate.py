"""Closed-loop simulation of a spec's scenario: the adaptive controller and the frozen baseline.

:func:`simulate` checks its options (:mod:`.options`), builds each run's estimator and runs the
loop (:mod:`.engine`: fixed-step RK4 at the control rate, zero-order hold on u, the plant at θ*,
the reference from the current model θ̂(t)); the result is :mod:`.results`, writing it
:mod:`.outputs`.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from ..codegen.compiled import CompiledDynamics, library
from ..deprecation import deprecated
from ..errors import expect
from ..metric.contraction import ContractionMetric
from ..online.estimators import RunContext, check_rate, make_estimator
from ..online.geodesic import GeodesicSolver
from ..progress import lines
from . import engine
from .options import RunOptions, prepare
from .results import ATOL, RTOL, Run, SimulationResult

__all__ = ["ATOL", "RTOL", "Run", "SimulationResult", "packaged_metric_path", "simulate"]
PACKAGED_METRIC = "gessow_lopez_metric.json"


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
    degree: int = 6,
    nodes: int | None = None,
    adapt_start: float | None = None,
    adapt_end: float | None = None,
    runs=None,
    progress=None,
    geodesic_solver=GeodesicSolver,
    check_domain: bool = True,
    estimator_options: dict | None = None,
    noise: float = 0.0,
    seed: int = 0,
    uncertified: bool = False,
    controller: str | None = None,
    verbose: bool = True,
    backend: str | None = None,
    disturbance=None,
    controllers=None,
    x2d0: float | None = None,
) -> SimulationResult:
    """Simulate the adaptive controller and the frozen baseline on the spec's scenario.

    Parameters
    ----------
    metric : ContractionMetric
    reference : Reference, optional
        x_d, u_d for the current model (:class:`arccm.online.reference.Reference`); default the
        spec's ``[reference]``.
    estimator : str or Estimator, optional
        θ̂(t) of the adaptive run: "schedule" (from the midpoint of Θ, linear to θ* on the
        ``schedule`` window), "frozen", "gradient" (:class:`arccm.online.estimators.Gradient`), or any
        object of the :class:`arccm.online.estimators.Estimator` protocol; default ``[simulation]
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
        x_d(0) of integrated reference states by name.
    degree, nodes : int
        Chebyshev degree of the geodesic and its quadrature nodes (default degree + 2).
    adapt_start, adapt_end : float, optional
        Override the schedule's window.
    runs : tuple of str, optional
        The runs: ``"adaptive"`` (the estimator's θ̂) and/or ``"frozen"`` (θ̂ at the midpoint);
        default both, and ``("adaptive",)`` alone for a metric without parameters (a plain
        CCM, where the two would be the same run). ``controller`` is the feedback law each
        run uses.
    progress : callable, optional
        Receives the progress lines (default: the ``arccm`` logger and a progress bar).
    geodesic_solver : type
        The geodesic solver class (default :class:`arccm.GeodesicSolver`).
    check_domain : bool
        False lets x(0) lie outside X (a warning instead of an error).
    uncertified : bool
        Run a metric whose file fails its digest or whose spot check fails (refused
        otherwise); the summary says so.
    controller : str, optional
        The feedback law (:mod:`arccm.online.controller`): "geodesic" (u = u_d + ∫K γ_s ds) or
        "min-norm" (the pointwise min-norm feedback); default ``[simulation] controller``.
    verbose : bool
        Progress bars and INFO lines; False: silent (warnings still reach the logger).
    backend : {"compiled", "python"}, optional
        The controller's implementation: the generated C code (:mod:`arccm.codegen`, compiled
        once per metric and cached) or the Python one; default compiled where a C compiler
        exists. ``summary.json`` records which ran.
    disturbance : dict or str, optional
        w(t) on the plant: ``{name: "expression in t"}``, or "zero", "sine" (w̄ᵢ sin(t)) or
        "random" (a value uniform in the box, held 0.5 s, from ``seed``); default
        ``[simulation] disturbance`` (else zero). Needs declared ``[disturbances]``.
    controllers, x2d0 : optional
        Deprecated spellings of ``runs`` and of ``reference_initial={"x2": x2d0}``: each
        warns once.

    Returns
    -------
    SimulationResult
        One :class:`Run` per controller; ``.summary()``, ``.plot()``, ``.to_records()``.
    """
    expect(
        metric,
        ContractionMetric,
        "arccm.simulate",
        "synthesise the spec first (arccm.synthesize) or load a metric file (arccm.load_metric)",
    )
    o = RunOptions(
        **{k: v for k, v in locals().items() if k not in ("metric", "controllers", "x2d0")}
    )
    if controllers is not None:
        deprecated("simulate(controllers=...)", "simulate(runs=...)")
        o.runs = tuple(controllers) if runs is None else runs
    if x2d0 is not None:
        deprecated("simulate(x2d0=...)", "simulate(reference_initial={'x2': ...})")
        o.reference_initial = {**(reference_initial or {}), "x2": x2d0}
    return run_with(metric, o)


def run_with(metric: ContractionMetric, o: RunOptions) -> SimulationResult:
    """:func:`simulate` with its options as one :class:`RunOptions` (a campaign's runs come
    here, with ``o.checked`` once the metric is checked for all of them)."""
    say = lines(o.progress, o.verbose)
    o.fill_from(metric.spec)
    setup, settings = prepare(metric, o, say)
    figures = f", mu = {metric.mu:g}, gamma = {metric.gamma:.4g}" if metric.p else ""
    say(
        f"arccm simulate: lam = {metric.lam:g}{figures} "
        f"(mode {metric.mode}), {setup.controller} controller; {setup.t_final:g} s at "
        f"{setup.rate:g} Hz, x(0) = {[float(f'{v:.4g}') for v in setup.x0]}"
    )
    dynamics = metric.dynamics
    if setup.backend == "compiled":  # the estimators' f(x), D(x) in the generated C too
        lib = library(metric, setup.controller, setup.degree, setup.nodes)
        dynamics = CompiledDynamics(lib, metric.dynamics)
    context = RunContext(
        dynamics=dynamics,
        theta0=np.array(settings["theta_hat0"], dtype=float),
        box=[metric.spec.parameters[t] for t in metric.spec.parameters],
        metric_indices=setup.metric_idx,
        theta_true=setup.theta_true,
        window=o.window,
        noise=setup.noise,
        default_rate=metric.lam / metric.mu if metric.mu else 1.0,
    )
    runs = {}
    for name in o.runs:
        if name == "frozen":
            est = make_estimator("frozen", context)
        elif isinstance(o.estimator, str):
            est = make_estimator(o.estimator, context, o.estimator_options)
        else:
            est = o.estimator
        check_rate(metric, est, setup.metric_idx)
        o.reference.reset(o.reference_initial)
        runs[name] = engine.run(name, est, o.reference, setup)
    return SimulationResult(runs, metric, settings)


def packaged_metric_path() -> Path:
    """The path of the metric that ships in the package: the paper's example
    (``examples/gessow_lopez.toml``), what ``arccm simulate`` runs without a file."""
    return Path(str(resources.files("arccm") / "data" / PACKAGED_METRIC))
