"""What a simulation returns: one :class:`Run` per controller and the :class:`SimulationResult`.

The figures of a run are described once, in :data:`RUN_FIGURES` (key, label, format, how it
is computed): ``summary.json``, the printed table and a campaign's ``runs.csv`` all read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..deprecation import deprecated
from ..display import data_frame, html_table
from ..metric.contraction import ContractionMetric
from ..model import state_coordinates
from ..model.spec import SystemSpec

RTOL, ATOL = 1e-3, 1e-9  # E may exceed a bound by this much before it counts (ZOH, quadrature)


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
    #: s(t), the allowance on √E for the control held over each step (bounds.sampling_allowance)
    sampling: np.ndarray | None = None
    #: every per-step value the loop recorded, by name (arccm.simulation.engine.Recorder)
    series: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    #: the spec whose names (states, inputs, parameters) label the columns of to_dict()
    names: SystemSpec | None = field(default=None, repr=False)
    #: max |z − z_d| / tube over the outputs (or the states) and time: ≤ 1 (docs/math.md)
    tube_ratio: float = 0.0

    def __repr__(self) -> str:
        return (
            f"Run({self.name!r}, {self.controller} controller, {self.estimator} estimator, "
            f"{self.t.size} steps to t = {self.t[-1]:g} s, E(0) = {self.E[0]:.4g}, "
            f"E(end) = {self.E[-1]:.4g}, {'ok' if self.ok else 'NOT ok'})"
        )

    def to_dict(self) -> dict[str, np.ndarray]:
        """The run's per-step columns by name — ``t``, ``E``, ``EB2``, ``EB3``, ``EB_online``,
        the states, ``<state>_d``, the inputs, ``<parameter>_hat``, ``rho``, ``decrease`` —
        as in a one-run trajectory file: ``pandas.DataFrame(run.to_dict())``."""
        return {"t": self.t, **run_columns(self, self.names)}

    def to_pandas(self):
        """:meth:`to_dict` as a pandas DataFrame (one row per step)."""
        return data_frame(self.to_dict())

    def decrease_violations(self) -> int:
        """Steps where Ė > −2λE under the model beyond rounding (RTOL·2λE + ATOL)."""
        if self.decrease is None:
            return 0
        ok = self.decrease <= RTOL * 2.0 * self.rate_scale * self.E + ATOL
        return int(np.sum(~ok & np.isfinite(self.decrease)))

    def sampled(self, bound: np.ndarray) -> np.ndarray:
        """The bound the sampled loop obeys: (√bound + s)², s the allowance for the control
        held over each step (O(h); ``bound`` itself without a recorded allowance)."""
        if self.sampling is None:
            return bound
        return (np.sqrt(np.maximum(bound, 0.0)) + self.sampling) ** 2

    def bound_ratio(self, bound: np.ndarray) -> float:
        """max E/bound over t > 0 with the sampling allowance (at t = 0 both bounds equal E(0)
        by construction)."""
        return float(np.max(self.E[1:] / np.maximum(self.sampled(bound)[1:], 1e-300)))

    def violations(self, bound: np.ndarray) -> int:
        """Steps where E exceeds the sampled bound beyond rounding (RTOL, ATOL)."""
        return int(np.sum(self.E > self.sampled(bound * (1 + RTOL) + ATOL)))

    def failures(self) -> list[str]:
        """What keeps the run from counting as ok, one phrase each (empty when it is ok):
        a bound or a tube exceeded, θ̂ outside the certified error, the min-norm decrease
        missed, a value not finite — or a step outside what was certified (the state or a
        geodesic outside X, a geodesic that fell back to the straight line)."""
        return [text for _, text in self._failed()]

    @property
    def bounds_held(self) -> bool:
        """Every energy bound and tube held, θ̂ stayed within the certified error, the
        min-norm law kept its decrease and every value stayed finite (whether or not every
        step was certified)."""
        return not any(kind == "bound" for kind, _ in self._failed())

    @property
    def ok(self) -> bool:
        """No :meth:`failures`: every bound held, every value stayed finite, and every step
        was certified (the state and its geodesics in X, no geodesic fallback)."""
        return not self._failed()

    def _failed(self) -> list[tuple[str, str]]:
        """(kind, phrase) of each failure: kind "bound" or "uncertified"."""
        found = [
            ("bound", f"E exceeded {name} at {k} step(s)")
            for name, bound in (("EB2", self.EB2), ("EB3", self.EB3), ("EB_online", self.EB_online))
            if (k := self.violations(bound))
        ]
        if self.outside_estimation_error:
            found.append(
                (
                    "bound",
                    "theta_hat left the certified estimation error at "
                    f"{self.outside_estimation_error} step(s)",
                )
            )
        if self.tube_ratio > 1.0 + RTOL:
            found.append(("bound", f"an output left its tube (ratio {self.tube_ratio:.4g})"))
        if self.controller == "min-norm" and (k := self.decrease_violations()):
            found.append(("bound", f"the min-norm decrease was missed at {k} step(s)"))
        if not all(np.isfinite(a).all() for a in (self.E, self.x, self.u)):
            found.append(("bound", "a value became non-finite (the run diverged)"))
        if self.left_domain or self.geodesic_left_domain:
            found.append(
                (
                    "uncertified",
                    f"the state left X at {self.left_domain} step(s), a "
                    f"geodesic at {self.geodesic_left_domain}: not certified there",
                )
            )
        if self.fallbacks:
            found.append(
                (
                    "uncertified",
                    f"{self.fallbacks} geodesic solve(s) fell back to the straight line",
                )
            )
        return found


#: a run's series in a trajectory file: these before its state columns, EXTRA_SERIES (any
#: per-step value the loop records, by its name in Run.series) after
ENERGY_SERIES = ("E", "EB2", "EB3", "EB_online")
EXTRA_SERIES = ("rho", "decrease")  # decrease: Ė + 2λE under the model at θ̂ (≤ 0: nominal)


def _series_column(series: str, run: str, several: bool) -> str:
    """A series' column: unsuffixed in a one-run file, suffixed with the run's name in a file
    of several runs (``E_adaptive``, ``EB_online_frozen``)."""
    return f"{series}_{run}" if several else series


def run_columns(run, spec, several: bool = False) -> dict[str, np.ndarray]:
    """One run's columns, named after the spec (``x1``, ``x1_d``, ``u``, ``theta1_hat``; the
    frozen run's with suffix ``_frozen`` in a file of several runs). ``spec`` is anything with
    the spec's ``states``, ``inputs`` and ``parameters``."""
    suffix = f"_{run.name}" if several and run.name != "adaptive" else ""
    cols = {_series_column(s, run.name, several): getattr(run, s) for s in ENERGY_SERIES}
    for i, s in enumerate(spec.states):
        cols[f"{s}{suffix}"] = run.x[:, i]
        cols[f"{s}_d{suffix}"] = run.x_d[:, i]
    if hasattr(spec, "raw"):  # a spec rewritten in z: the states it replaced, too
        x_d = state_coordinates.replaced_states(spec, run.x_d)
        for s, x in state_coordinates.replaced_states(spec, run.x).items():
            cols[f"{s}{suffix}"], cols[f"{s}_d{suffix}"] = x, x_d[s]
    for j, u in enumerate(spec.inputs):
        cols[f"{u}{suffix}"] = run.u[:, j]
    for i, t in enumerate(spec.parameters):
        cols[f"{t}_hat{suffix}"] = run.theta_hat[:, i]
        if run.set_lo is not None:
            cols[f"{t}_lo{suffix}"] = run.set_lo[:, i]
            cols[f"{t}_hi{suffix}"] = run.set_hi[:, i]
    cols.update({_series_column(s, run.name, several): run.series[s] for s in EXTRA_SERIES})
    return cols


def _rate_used(run: Run, result: SimulationResult) -> float:
    idx = result.metric_idx
    return float(np.max(np.sum(np.abs(run.theta_hat_dot[:, idx]), axis=1))) if idx else 0.0


def _decrease_excess(run: Run, result: SimulationResult) -> float | None:
    if run.decrease is None or not np.isfinite(run.decrease).any():
        return None
    return float(np.nanmax(run.decrease / np.maximum(run.E, 1e-300)))


@dataclass(frozen=True)
class Figure:
    """One figure of a run: its ``summary.json`` key, its label in the printed table (None:
    not printed), the table's format, and how it is computed from the run."""

    key: str
    label: str | None
    fmt: str
    of: object  # (run, result) -> value
    overall: bool = False  # also in summary.json's top level, as {run name: value}


def _ms(run: Run) -> np.ndarray:
    return run.geodesic_ms


#: every figure of a run, in the order of summary.json and the printed table
RUN_FIGURES = (
    Figure("wall_s", "wall time [s]", "{:.2f}", lambda r, s: r.wall_s),
    Figure(
        "geodesic_ms_median",
        "geodesic median [ms]",
        "{:.3f}",
        lambda r, s: float(np.median(_ms(r))),
        True,
    ),
    Figure(
        "geodesic_ms_p99",
        "geodesic p99 [ms]",
        "{:.3f}",
        lambda r, s: float(np.percentile(_ms(r), 99)),
        True,
    ),
    Figure(
        "geodesic_ms_warm_median",
        None,
        "{:.3f}",
        lambda r, s: float(np.median(_ms(r)[1:])) if _ms(r).size > 1 else float(_ms(r)[0]),
    ),
    Figure("geodesic_fallbacks", "fallbacks", "{:d}", lambda r, s: r.fallbacks, True),
    Figure(
        "geodesic_residual_median",
        "optimality residual (median)",
        "{:.1e}",
        lambda r, s: float(np.median(r.residual)),
    ),
    Figure("geodesic_residual_max", None, "{:.1e}", lambda r, s: float(np.max(r.residual))),
    Figure("geodesic_iterations_mean", None, "{:.2f}", lambda r, s: float(np.mean(r.iterations))),
    Figure("max_E_over_EB2", "max E / EB2", "{:.4f}", lambda r, s: r.bound_ratio(r.EB2), True),
    Figure("max_E_over_EB3", "max E / EB3", "{:.4f}", lambda r, s: r.bound_ratio(r.EB3), True),
    Figure("EB2_violations", None, "{:d}", lambda r, s: r.violations(r.EB2)),
    Figure("EB3_violations", None, "{:d}", lambda r, s: r.violations(r.EB3)),
    Figure(
        "max_E_over_EB_online",
        "max E / EB_online",
        "{:.4f}",
        lambda r, s: r.bound_ratio(r.EB_online),
        True,
    ),
    Figure("EB_online_violations", None, "{:d}", lambda r, s: r.violations(r.EB_online)),
    Figure("max_tube_ratio", "max |z - z_d| / tube", "{:.4f}", lambda r, s: r.tube_ratio, True),
    Figure(
        "max_sampling_allowance",
        None,
        "{:.3g}",
        lambda r, s: float(np.max(r.sampling)) if r.sampling is not None else 0.0,
    ),
    Figure(
        "final_theta_error",
        "final |theta_hat - theta*|",
        "{:.4g}",
        lambda r, s: float(np.linalg.norm(r.theta_hat[-1] - s.theta_true)),
    ),
    Figure("initial_energy", "E(0)", "{:.4g}", lambda r, s: float(r.E[0])),
    Figure("final_energy", "E(t_final)", "{:.4g}", lambda r, s: float(r.E[-1]), True),
    Figure("estimator", None, "{}", lambda r, s: r.estimator),
    Figure("max_rate_used", None, "{:.4g}", _rate_used),
    Figure("rate_declared", None, "{:.4g}", lambda r, s: r.rate_declared),
    Figure("set_empty", None, "{}", lambda r, s: r.set_empty),
    Figure("controller", "controller", "{}", lambda r, s: r.controller),
    Figure(
        "nominal_decrease_violations",
        "nominal decrease violations",
        "{:d}",
        lambda r, s: r.decrease_violations(),
    ),
    Figure("max_nominal_decrease_excess", None, "{:.3g}", _decrease_excess),
    Figure(
        "peak_abs_u", "peak |u|", "{:.4g}", lambda r, s: float(np.max(np.abs(r.u), initial=0)), True
    ),
    Figure(
        "rms_u",
        "rms u",
        "{:.4g}",
        lambda r, s: float(np.sqrt(np.mean(r.u**2))) if r.u.size else 0.0,
        True,
    ),
    Figure("steps_outside_estimation_error", None, "{:d}", lambda r, s: r.outside_estimation_error),
    Figure("steps_outside_domain", None, "{:d}", lambda r, s: r.left_domain),
    Figure("geodesics_outside_domain", None, "{:d}", lambda r, s: r.geodesic_left_domain),
)


@dataclass
class SimulationResult:
    """Both runs plus settings; ``.plot()`` draws the paper's figures.

    Attributes
    ----------
    runs : dict of str to Run
        ``"adaptive"`` and/or ``"frozen"``.
    metric : ContractionMetric
        The metric simulated.
    settings : dict
        The run options, as ``summary.json`` records them.
    """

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
        """``result["adaptive"]``, the item access of arccm 0.x: deprecated."""
        deprecated('SimulationResult["<run>"]', 'SimulationResult.runs["<run>"]')
        return self.runs[name]

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.runs.values())

    def summary(self) -> dict:
        """summary.json: the metric's figures, then every run's :data:`RUN_FIGURES`."""
        m = self.metric
        out = {
            "lam": m.lam,
            "mu": m.mu,
            "gamma": m.gamma,
            "alpha": m.gamma**0.5,
            "mode": m.mode,
            "matched_damping": m.matched_damping,
            "c2": m.c2,  # weak: no matched block, so no c
            "lam_convention": "distance rate; energy decays at 2*lam",
            "tolerance": {"rtol": RTOL, "atol": ATOL},
            "ok": self.ok,
            "backend": self.settings.get("backend", "python"),
        }
        for name, run in self.runs.items():
            out[name] = {f.key: f.of(run, self) for f in RUN_FIGURES}
        out["wall_s"] = sum(r.wall_s for r in self.runs.values())
        for f in RUN_FIGURES:
            if f.overall:
                out[f.key] = {name: out[name][f.key] for name in self.runs}
        out["settings"] = self.settings
        return out

    def __repr__(self) -> str:
        runs = ", ".join(
            f"{name}: max E/EB2 = {r.bound_ratio(r.EB2):.3f}" for name, r in self.runs.items()
        )
        return (
            f"SimulationResult({self.metric.spec.name!r}, {runs}, {'ok' if self.ok else 'NOT ok'})"
        )

    def _repr_html_(self) -> str:
        labelled = [f for f in RUN_FIGURES if f.label is not None]
        rows = [
            (f.label, *(f.fmt.format(f.of(r, self)) for r in self.runs.values())) for f in labelled
        ]
        title = f"SimulationResult: {self.metric.spec.name} ({'ok' if self.ok else 'NOT ok'})"
        return html_table(title, rows, ("", *self.runs))

    def to_dict(self) -> dict:
        """The record ``summary.json`` holds (:meth:`summary`)."""
        return self.summary()

    def to_pandas(self):
        """:meth:`to_records` as a pandas DataFrame (one row per run and step)."""
        return data_frame(self.to_records())

    def to_records(self) -> list[dict]:
        """One record per run and step (``run`` plus :meth:`Run.to_dict`'s columns)."""
        out = []
        for name, run in self.runs.items():
            cols = run.to_dict()
            keys = list(cols)
            for k in range(run.t.size):
                out.append({"run": name, **{key: _scalar(cols[key][k]) for key in keys}})
        return out

    def plot(self) -> Figures:
        """Every figure of the run as matplotlib Figures: ``Figures(energy, states,
        estimates)``, ``estimates`` None for a system without parameters."""
        from .figures import energy_figure, estimates_figure, states_figure

        estimates = estimates_figure(self) if self.metric.p else None
        return Figures(energy_figure(self), states_figure(self), estimates)


class Figures(NamedTuple):
    """What :meth:`SimulationResult.plot` draws."""

    energy: object
    states: object
    estimates: object | None


def _scalar(v):
    return float(v) if np.ndim(v) == 0 else v
