"""The spec's parameter estimator as C: ``arccm_estimator_begin``, ``arccm_estimator_step``,
``arccm_estimator_rate`` and ``arccm_estimator_box`` in the exported controller (estimator.c).

The C runs the steps of :mod:`arccm.online.estimators` with the constants of the Python
estimator that ``arccm simulate`` would build for the same metric — θ̂(0) the midpoint of Θ,
the declared rate bound r (default λ/μ), the filters' τ and gain, the schedule's θ* and window,
set membership's interval bounds — so a closed loop in C follows the Python run.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources

import numpy as np

from ..errors import ArccmError
from ..online.estimators import (
    RunContext,
    check_estimator_options,
    check_rate,
    make_estimator,
    theta_hat0,
)
from ..registry import ESTIMATORS
from .c_tables import array, c_comment, c_string, number

KINDS = {"frozen": 0, "schedule": 1, "gradient": 2, "set-membership": 3}


@dataclass(frozen=True)
class ExportedEstimator:
    """The estimator an export carries: its registry name, the options it was built with and
    the Python estimator whose constants the C takes."""

    name: str
    options: dict
    estimator: object
    metric_indices: list[int]

    @property
    def rate_bound(self) -> float:
        """r: max Σ_{i ∈ metric} |θ̂̇ᵢ| the estimator keeps (EB2's, ρ̄ = 2λ − μ r)."""
        return float(self.estimator.rate_bound(self.metric_indices))


def exported_estimator(metric, name: str | None = None, options: dict | None = None):
    """The estimator ``name`` (default the spec's ``[simulation] estimator``) for ``metric``,
    with ``options`` (default the spec's when the name is the spec's), built as ``simulate``
    builds it; refused when its declared rate leaves ρ̄ ≤ 0."""
    spec = metric.spec
    sim = spec.simulation
    name = name or sim.estimator
    ESTIMATORS.get(name)
    if name not in KINDS:
        raise ArccmError(f"the {name} estimator has no C form; export with --estimator gradient")
    if options is None:
        options = sim.estimator_options if name == sim.estimator else None
    check_estimator_options(name, options)
    mid = theta_hat0(spec)
    theta_true = mid
    if name == "schedule" and spec.p:  # the scripted profile is told θ*: the spec's scenario
        given = sim.theta_true
        if not isinstance(given, dict) or set(given) != set(spec.parameters):
            raise ArccmError(
                "the schedule estimator needs [simulation] theta_true for every parameter; "
                "export with --estimator gradient for one that learns theta"
            )
        theta_true = np.array([float(given[t]) for t in spec.parameters])
    metric_idx = [list(spec.parameters).index(t) for t in spec.metric_parameters]
    context = RunContext(
        dynamics=metric.dynamics,
        theta0=mid,
        box=[spec.parameters[t] for t in spec.parameters],
        metric_indices=metric_idx,
        theta_true=theta_true,
        window=tuple(sim.schedule),
        default_rate=metric.lam / metric.mu if metric.mu else 1.0,
    )
    try:
        est = make_estimator(name, context, options)
    except ArccmError as exc:
        raise ArccmError(f"the {name} estimator: {exc}") from None
    check_rate(metric, est, metric_idx)
    return ExportedEstimator(name, dict(options or {}), est, metric_idx)


def estimator_tables(exported: ExportedEstimator | None, metric) -> str:
    """The estimator's constants and its state type ``est_t`` (before runtime.c, whose context
    holds one); ``HAS_ESTIMATOR 0`` without an estimator."""
    if exported is None:
        return "#define HAS_ESTIMATOR 0"
    est, p, n = exported.estimator, metric.p, metric.n
    pp = max(p, 1)
    flags = [1 if j in exported.metric_indices else 0 for j in range(p)]
    lines = [
        "#define HAS_ESTIMATOR 1",
        *(f"#define EST_{k.upper().replace('-', '_')} {v}" for k, v in KINDS.items()),
        f"#define EST_KIND {KINDS[exported.name]}",
        f"#define EST_RATE {number(getattr(est, 'rate', 0.0))}",
        f"#define EST_TAU {number(getattr(est, 'tau', 1.0))}",
        f"#define EST_GAIN {number(getattr(est, 'gain', 0.0))}",
        array("EST_THETA0", _start(est, p) or [0.0]),
    ]
    if exported.name in ("gradient", "set-membership"):  # the rate bound's parameters
        lines.append(array("EST_METRIC", flags or [0], "int"))
    if exported.name == "schedule":
        lines += [
            array("EST_TARGET", list(est.target) or [0.0]),
            f"#define EST_T0 {number(est.t0)}",
            f"#define EST_T1 {number(est.t1)}",
        ]
    if exported.name == "set-membership":
        noise_bound = -1.0 if est.noise_bound is None else est.noise_bound
        lines += [
            array("EST_LF", est.Lf.ravel()),
            array("EST_LD", est.LD.ravel() if p else [0.0]),
            array("EST_VMAX", est.vmax),
            array("EST_WMAX", est.wmax),
            array("EST_THMAX", est.thmax if p else [0.0]),
            f"#define EST_NOISE {number(est.noise)}",
            f"#define EST_NOISE_BOUND {number(noise_bound)}",
        ]
    lines += [
        "/* the estimator's state: theta_hat, the announced next value and its rate, the",
        " * filters [x_f, q, Phi], the last measurement, set membership's errors and box */",
        "typedef struct {",
        "    int begun, empty;",
        "    double t;",
        f"    double theta[{pp}], next[{pp}], rate[{pp}], set_lo[{pp}], set_hi[{pp}];",
        f"    double filt[{2 * n + n * pp}], xprev[{n}], e_xf[{n}], e_q[{n}], e_Phi[{n * pp}];",
        "} est_t;",
    ]
    return "\n".join(lines)


def _start(est, p: int) -> list[float]:
    """θ̂(0) of the Python estimator."""
    start = getattr(est, "start", None)
    if start is None:
        start = getattr(est, "theta", getattr(est, "value", np.zeros(p)))
    return [float(v) for v in np.asarray(start)]


def estimator_source(exported: ExportedEstimator | None) -> str:
    """estimator.c (the functions), or nothing without an estimator."""
    if exported is None:
        return ""
    return (resources.files("arccm.codegen") / "estimator.c").read_text()


def estimator_bytes(exported: ExportedEstimator | None, n: int, p: int) -> int:
    """sizeof(est_t): two ints and the doubles of its arrays (0 without an estimator)."""
    if exported is None:
        return 0
    pp = max(p, 1)
    return 8 + 8 * (1 + 5 * pp + 5 * n + 2 * n * pp)


def estimator_stack_doubles(exported: ExportedEstimator | None, n: int, p: int) -> int:
    """The doubles of the estimator functions' local arrays, all counted at once."""
    if exported is None:
        return 0
    pp = max(p, 1)
    return (2 * n + n * pp) + n + n * pp + 2 * pp + 3 * n + n + 2 * pp + pp


def estimator_header(exported: ExportedEstimator | None) -> str:
    """The estimator's part of arccm_controller.h."""
    if exported is None:
        return ""
    opts = ", ".join(f"{k} = {number(v)}" for k, v in sorted(exported.options.items()))
    what = c_comment(exported.name) + ("; " + c_comment(opts) if opts else "")
    return f"""
/* The parameter estimator exported with the controller: ARCCM_ESTIMATOR ({what}),
 * the same steps as arccm's Python estimator. It keeps theta_hat in Theta (projection after every step) and its rate within ARCCM_ESTIMATOR_RATE
 * (sum over the metric's parameters of |d theta_hat / dt|, the bound the certificate's EB2
 * assumes). Its state lives in the context, beside the geodesic's warm start.
 * Per control interval: arccm_estimator_rate, the reference at theta_hat, arccm_control, the
 * plant over dt with u held, then arccm_estimator_step with the new measurement. */
#define ARCCM_ESTIMATOR {c_string(exported.name)}
#define ARCCM_ESTIMATOR_RATE {number(exported.rate_bound)}
#define ARCCM_INCONSISTENT 32 /* set membership: a measurement outside the noise bound */

/* starts the estimator from the first measurement x0 (n, not NULL) and writes theta_hat(0)
 * (p) into theta_hat. Returns 0, ARCCM_NOT_FINITE (x0 not finite: nothing started) or
 * ARCCM_BAD_ARGUMENT. */
int arccm_estimator_begin(arccm_ctx *ctx, const double *x0, double *theta_hat);
/* one step after the plant's: x (n) measured at the end of the interval of length dt > 0
 * over which u (m) was held; theta_hat (p) is updated in place to the estimate for the next
 * interval (its value on entry is not read). Returns 0, ARCCM_NOT_FINITE (x or u not finite:
 * the estimator is left as it was and theta_hat is its current value), ARCCM_INCONSISTENT
 * (set membership: the box was kept), or ARCCM_BAD_ARGUMENT (a NULL pointer, dt not > 0, or
 * arccm_estimator_begin not called on ctx). */
int arccm_estimator_step(arccm_ctx *ctx, const double *x, const double *u, double dt,
                         double *theta_hat);
/* theta_hat_dot (p) := the rate of theta_hat over the coming interval (the reference's
 * feed-forward needs it). Returns 0 or ARCCM_BAD_ARGUMENT. */
int arccm_estimator_rate(const arccm_ctx *ctx, double *theta_hat_dot);
/* lo, hi (p each) := the parameters' box still consistent with the measurements (set
 * membership), else Theta. Returns 0 or ARCCM_BAD_ARGUMENT. */
int arccm_estimator_box(const arccm_ctx *ctx, double *lo, double *hi);
"""
