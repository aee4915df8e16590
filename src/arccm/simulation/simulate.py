"""Closed-loop simulation of a spec's scenario: the adaptive controller and the frozen baseline.

:func:`simulate` checks its options (:mod:`.options`), builds each run's estimator and runs the
loop (:mod:`.engine`: fixed-step RK4 at the control rate, zero-order hold on u, the plant at θ*,
the reference from the current model θ̂(t)); the result is :mod:`.results`, writing it
:mod:`.outputs`.
"""

from __future__ import annotations

import inspect
from importlib import resources
from pathlib import Path

import numpy as np

from ..codegen.compiled import CompiledDynamics, library
from ..deprecation import deprecated
from ..errors import expect
from ..metric.contraction import ContractionMetric
from ..online.estimators import RunContext, check_rate, make_estimator
from ..progress import lines
from . import engine, run_options
from .options import prepare
from .results import ATOL, RTOL, Run, SimulationResult
from .run_options import RunOptions

__all__ = ["ATOL", "RTOL", "Run", "SimulationResult", "packaged_metric_path", "simulate"]
PACKAGED_METRIC = "gessow_lopez_metric.json"


def simulate(metric: ContractionMetric, **options) -> SimulationResult:
    """Simulate the adaptive controller and the frozen baseline on the spec's scenario.

    The keywords are the fields of :class:`~arccm.simulation.run_options.RunOptions` (this
    signature and the list below are made from them); an unknown one is a ``TypeError``.

    Parameters
    ----------
    metric : ContractionMetric
        The metric (from :func:`arccm.load_metric` or ``arccm.synthesize(...).metric``).
    {options}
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
    controllers, x2d0 = options.pop("controllers", None), options.pop("x2d0", None)
    if controllers is not None:
        deprecated("simulate(controllers=...)", "simulate(runs=...)")
        options.setdefault("runs", tuple(controllers))
    if x2d0 is not None:
        deprecated("simulate(x2d0=...)", "simulate(reference_initial={'x2': ...})")
        options["reference_initial"] = {**(options.get("reference_initial") or {}), "x2": x2d0}
    names = {f.name for f in run_options.public()}
    for name in options:
        if name not in names:
            raise TypeError(
                f"simulate() got an unexpected keyword argument {name!r}; its options are "
                f"{', '.join(sorted(names))}"
            )
    return run_with(metric, RunOptions(**options))


_KEYWORD = inspect.Parameter.KEYWORD_ONLY
simulate.__signature__ = run_options.signature(
    [inspect.Parameter("metric", inspect.Parameter.POSITIONAL_OR_KEYWORD)],
    [inspect.Parameter(old, _KEYWORD, default=None) for old in ("controllers", "x2d0")],
    SimulationResult,
)
simulate.__doc__ = simulate.__doc__.replace("    {options}", run_options.parameters_doc("    "))


def run_with(metric: ContractionMetric, options: RunOptions) -> SimulationResult:
    """:func:`simulate` with its options as one :class:`RunOptions` (a campaign's runs come
    here, with ``checked`` once the metric is checked for all of them)."""
    say = lines(options.progress, options.verbose)
    o = options.filled(metric.spec)
    setup, settings = prepare(metric, o, say, options.estimator_options)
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
