"""What a simulation writes: summary.json, trajectory.csv, the figures, the printed table."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from .files import staged, write_atomic

FIGURES = ("energy.png", "energy.pdf", "states.png", "estimates.png")


def trajectory_columns(result) -> dict[str, np.ndarray]:
    """trajectory.csv's columns: named after the spec (``x1``, ``x1_d``, ``u``,
    ``theta1_hat``), the frozen run's with suffix ``_frozen``; ``x1d`` and ``theta_hat_1`` are
    kept as aliases."""
    spec = result.metric.spec
    a, f = result.runs["adaptive"], result.runs["frozen"]
    cols = {
        "t": a.t,
        "E_adaptive": a.E,
        "E_frozen": f.E,
        "EB2_adaptive": a.EB2,
        "EB2_frozen": f.EB2,
        "EB3_adaptive": a.EB3,
        "EB3_frozen": f.EB3,
        "rho_adaptive": a.rho,
        "rho_frozen": f.rho,
        "EB_online": a.EB_online,
        "EB_online_frozen": f.EB_online,
        "decrease_adaptive": a.decrease,  # Ė + 2λE under the model at θ̂ (≤ 0: nominal rate)
        "decrease_frozen": f.decrease,
    }
    for run, suffix in ((a, ""), (f, "_frozen")):
        for i, s in enumerate(spec.states):
            cols[f"{s}{suffix}"] = run.x[:, i]
            cols[f"{s}_d{suffix}"] = run.x_d[:, i]
        for j, u in enumerate(spec.inputs):
            cols[f"{u}{suffix}"] = run.u[:, j]
        for i, t in enumerate(spec.parameters):
            cols[f"{t}_hat{suffix}"] = run.theta_hat[:, i]
            if run.set_lo is not None:
                cols[f"{t}_lo{suffix}"] = run.set_lo[:, i]
                cols[f"{t}_hi{suffix}"] = run.set_hi[:, i]
        for i, s in enumerate(spec.states):  # the names of version 0.1
            cols.setdefault(f"{s}d{suffix}", run.x_d[:, i])
        for i in range(spec.p):
            cols.setdefault(f"theta_hat_{i + 1}{suffix}", run.theta_hat[:, i])
    return cols


def write_table(path: Path, cols: dict[str, np.ndarray], chunk: int = 10_000) -> None:
    """A CSV of equal-length columns, written in chunks of rows (bounded memory)."""
    data = np.column_stack(list(cols.values()))
    with open(path, "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerow(cols)
        for k in range(0, data.shape[0], chunk):
            buf = io.StringIO()
            np.savetxt(buf, data[k : k + chunk], fmt="%.10g", delimiter=",")
            fh.write(buf.getvalue())


def write_csv(result, path: Path) -> None:
    """trajectory.csv (:func:`trajectory_columns`), atomically."""
    write_atomic(path, lambda tmp: write_table(tmp, trajectory_columns(result)))


def write_outputs(result, out: Path, figures: bool = True) -> list[str]:
    """summary.json, trajectory.csv and (with ``figures``) the figures into ``out`` as one
    set: all are staged and renamed into place together, so the folder never mixes two runs;
    figures of an earlier run are removed with ``figures=False``. Returns the names written."""
    written = ["summary.json", "trajectory.csv"]
    with staged(remove=[] if figures else [out / f for f in FIGURES]) as stage:
        stage.write(
            out / "summary.json",
            lambda tmp: tmp.write_text(json.dumps(result.summary(), indent=1) + "\n"),
        )
        stage.write(
            out / "trajectory.csv", lambda tmp: write_table(tmp, trajectory_columns(result))
        )
        if figures:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt

            from .figures import energy_figure, estimates_figure, states_figure

            fig_e, fig_s, fig_t = (
                energy_figure(result),
                states_figure(result),
                estimates_figure(result),
            )
            for fig, name in zip((fig_e, fig_e, fig_s, fig_t), FIGURES, strict=True):
                stage.write(
                    out / name, lambda tmp, fig=fig: fig.savefig(tmp, dpi=200, bbox_inches="tight")
                )
            for fig in (fig_e, fig_s, fig_t):
                plt.close(fig)
            written += list(FIGURES)
    return written


def format_table(summary: dict) -> str:
    names = [k for k in ("adaptive", "frozen") if k in summary]
    rows = [
        ("wall time [s]", "wall_s", "{:.2f}"),
        ("geodesic median [ms]", "geodesic_ms_median", "{:.3f}"),
        ("geodesic p99 [ms]", "geodesic_ms_p99", "{:.3f}"),
        ("fallbacks", "geodesic_fallbacks", "{:d}"),
        ("optimality residual (median)", "geodesic_residual_median", "{:.1e}"),
        ("max E / EB2", "max_E_over_EB2", "{:.4f}"),
        ("max E / EB3", "max_E_over_EB3", "{:.4f}"),
        ("max E / EB_online", "max_E_over_EB_online", "{:.4f}"),
        ("final |theta_hat - theta*|", "final_theta_error", "{:.4g}"),
        ("E(0)", "initial_energy", "{:.4g}"),
        ("E(t_final)", "final_energy", "{:.4g}"),
        ("controller", "controller", "{}"),
        ("nominal decrease violations", "nominal_decrease_violations", "{:d}"),
        ("peak |u|", "peak_abs_u", "{:.4g}"),
        ("rms u", "rms_u", "{:.4g}"),
    ]
    lines = [
        f"lam = {summary['lam']:g} (distance rate), mu = {summary['mu']:g}, "
        f"gamma = {summary['gamma']:.4g} (alpha = {summary['alpha']:.4g}), "
        f"c = {summary['matched_damping']:.4g}, mode {summary['mode']}",
        f"{'':<30}" + "".join(f"{n:>14}" for n in names),
    ]
    for label, key, fmt in rows:
        lines.append(f"{label:<30}" + "".join(f"{fmt.format(summary[n][key]):>14}" for n in names))
    return "\n".join(lines)
