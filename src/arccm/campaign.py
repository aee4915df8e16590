"""Monte Carlo campaigns: many closed-loop runs over Θ and initial states, on Dask.

Run i is defined by (seed, i) alone: θ* (the corners of Θ first, then uniform in Θ), x(0) =
x_d(0) + a point uniform in the ball of radius R scaled by the half-widths of X, and the noise
seed — so any run can be replayed alone with ``arccm simulate`` (:func:`replay_command`).
Runs go to a local Dask cluster (``workers``) or an existing scheduler (``scheduler``); each
worker loads the metric once (it is scattered to the workers). Records are appended to
``runs.csv`` as they arrive, so an interruption loses at most the runs in flight, and
``resume`` skips the runs already recorded.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ArccmError
from .files import write_atomic, write_json_atomic

COLUMNS = (
    "run",
    "status",
    "message",
    "theta_true",
    "x0",
    "seed",
    "max_E_over_EB2",
    "max_E_over_EB3",
    "max_E_over_EB_online",
    "final_energy",
    "peak_abs_u",
    "geodesic_fallbacks",
    "steps_outside_domain",
    "theta_error0",
    "wall_s",
)


@dataclass
class Settings:
    """What every run of a campaign shares."""

    runs: int
    seed: int = 0
    estimator: str | None = None
    x0_radius: float = 0.2
    noise: float = 0.0
    t_final: float | None = None
    rate: float | None = None
    trajectories: str | None = None  # a folder: each run's trajectory as run_<i>.csv


def sample(spec, settings: Settings, i: int) -> dict:
    """θ*, x(0) offset and noise seed of run i (reproducible from (seed, i) alone)."""
    rng = np.random.default_rng([settings.seed, i])
    box = np.array([spec.parameters[t] for t in spec.parameters]).reshape(-1, 2)
    corners = list(itertools.product(*box)) if spec.p and 2**spec.p <= settings.runs else []
    if i < len(corners):
        theta = np.array(corners[i], dtype=float)
    else:
        theta = box[:, 0] + (box[:, 1] - box[:, 0]) * rng.random(spec.p)
    d = rng.standard_normal(spec.n)
    d *= rng.random() ** (1.0 / spec.n) / max(np.linalg.norm(d), 1e-300)  # uniform in the ball
    half = np.array([0.5 * (hi - lo) for lo, hi in (spec.domain[s] for s in spec.states)])
    return {
        "theta_true": theta.tolist(),
        "offset": (settings.x0_radius * d * half).tolist(),
        "seed": int(rng.integers(0, 2**31 - 1)),
    }


def run_one(metric, settings: Settings, i: int) -> dict:
    """One run's small record; an exception is recorded with its message, never raised."""
    from .simulate import simulate

    t0 = time.perf_counter()
    s = sample(metric.spec, settings, i)
    rec = {"run": i, "theta_true": s["theta_true"], "seed": s["seed"], "x0": None}
    try:
        result = simulate(
            metric,
            estimator=settings.estimator,
            theta_true=s["theta_true"],
            x_offset=s["offset"],
            noise=settings.noise,
            seed=s["seed"],
            t_final=settings.t_final,
            rate=settings.rate,
            check_domain=False,
            controllers=("adaptive",),
            progress=lambda line: None,
        )
        a = result.summary()["adaptive"]
        run = result["adaptive"]
        if settings.trajectories:
            _write_trajectory(Path(settings.trajectories) / f"run_{i}.csv", result)
        rec.update(
            status="ok" if result.ok else "bound_exceeded",
            message="",
            x0=run.x[0].tolist(),
            max_E_over_EB2=a["max_E_over_EB2"],
            max_E_over_EB3=a["max_E_over_EB3"],
            max_E_over_EB_online=a["max_E_over_EB_online"],
            final_energy=a["final_energy"],
            peak_abs_u=a["peak_abs_u"],
            geodesic_fallbacks=a["geodesic_fallbacks"],
            steps_outside_domain=a["steps_outside_domain"],
            theta_error0=float(np.linalg.norm(run.theta_hat[0] - result.theta_true)),
        )
    except Exception as exc:  # noqa: BLE001 - a failed run is data, recorded with its message
        rec.update(status="failed", message=f"{type(exc).__name__}: {exc}")
    rec["wall_s"] = time.perf_counter() - t0
    return rec


def _write_trajectory(path: Path, result) -> None:
    spec, run = result.metric.spec, result["adaptive"]
    cols = {"t": run.t, "E": run.E, "EB2": run.EB2, "EB3": run.EB3, "EB_online": run.EB_online}
    for k, s in enumerate(spec.states):
        cols[s] = run.x[:, k]
        cols[f"{s}_d"] = run.x_d[:, k]
    for k, u in enumerate(spec.inputs):
        cols[u] = run.u[:, k]
    for k, t in enumerate(spec.parameters):
        cols[f"{t}_hat"] = run.theta_hat[:, k]
    data = np.column_stack(list(cols.values()))
    text = ",".join(cols) + "\n" + "\n".join(",".join(f"{v:.10g}" for v in row) for row in data)
    write_atomic(path, lambda tmp: tmp.write_text(text + "\n"))


def replay_command(metric_path, settings: Settings, rec: dict, spec) -> str:
    """The ``arccm simulate`` command that replays run ``rec`` alone."""
    s = sample(spec, settings, rec["run"])
    parts = ["arccm", "simulate", str(metric_path)]
    if spec.p:
        parts += ["--theta-true"] + [
            f"{t}={v:.17g}" for t, v in zip(spec.parameters, s["theta_true"], strict=True)
        ]
    parts += ["--x0-offset"] + [f"{v:.17g}" for v in s["offset"]]
    parts += ["--seed", str(s["seed"]), "--noise", f"{settings.noise:g}", "--no-domain-check"]
    if settings.estimator:
        parts += ["--estimator", settings.estimator]
    if settings.t_final:
        parts += ["--t-final", f"{settings.t_final:g}"]
    if settings.rate:
        parts += ["--rate", f"{settings.rate:g}"]
    return " ".join(parts)


def _recorded(path: Path) -> dict[int, dict]:
    if not path.exists():
        return {}
    with open(path, newline="") as fh:
        return {int(r["run"]): r for r in csv.DictReader(fh)}


def _append(path: Path, rec: dict) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as fh:
        w = csv.writer(fh)
        if new:
            w.writerow(COLUMNS)
        w.writerow([_cell(rec.get(c, "")) for c in COLUMNS])
        fh.flush()
        os.fsync(fh.fileno())


def _cell(v):
    if isinstance(v, list):
        return json.dumps(v)
    if isinstance(v, float):
        return f"{v:.10g}"
    return "" if v is None else v


def run_campaign(
    metric,
    settings: Settings,
    out: Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    serial: bool = False,
    run_function=None,
    progress=None,
) -> list[dict]:
    """Run (or finish, with ``resume``) a campaign; returns every record in run order.

    ``serial`` runs in this process (no Dask); ``run_function(metric, settings, i)`` replaces
    :func:`run_one` (e.g. to inject a failure in a test).
    """
    say = progress or (lambda s: print(s, file=sys.stderr, flush=True))
    fn = run_function or run_one
    out.mkdir(parents=True, exist_ok=True)
    path = out / "runs.csv"
    if path.exists() and not resume:
        raise ArccmError(f"{path} exists; pass --resume to finish that campaign or choose --out")
    done = _recorded(path)
    todo = [i for i in range(settings.runs) if i not in done]
    say(f"arccm campaign: {settings.runs} runs, {len(done)} recorded, {len(todo)} to go")
    records = []
    t0 = time.perf_counter()
    failures = 0

    def record(rec):
        nonlocal failures
        _append(path, rec)
        records.append(rec)
        failures += rec["status"] != "ok"
        k = len(records)
        eta = (time.perf_counter() - t0) / k * (len(todo) - k)
        say(f"  {k}/{len(todo)} runs done, {failures} not ok, ETA {eta:5.0f} s")

    if serial or not todo:
        for i in todo:
            record(fn(metric, settings, i))
    else:
        client, cluster = _client(workers, scheduler)
        try:
            from dask.distributed import as_completed

            shared = client.scatter(metric, broadcast=True)
            futures = client.map(fn, [shared] * len(todo), [settings] * len(todo), todo, pure=False)
            for fut in as_completed(futures):
                try:
                    rec = fut.result()
                except Exception as exc:  # noqa: BLE001 - the worker itself failed
                    rec = {
                        "run": todo[futures.index(fut)],
                        "status": "failed",
                        "message": f"{type(exc).__name__}: {exc}",
                    }
                record(rec)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    all_records = {
        **{int(k): _parse_row(v) for k, v in done.items()},
        **{r["run"]: r for r in records},
    }
    return [all_records[i] for i in sorted(all_records)]


def _parse_row(row: dict) -> dict:
    out = {}
    for k, v in row.items():
        if k in ("theta_true", "x0"):
            out[k] = json.loads(v) if v else None
        elif k in ("status", "message"):
            out[k] = v
        elif k in ("run", "seed", "geodesic_fallbacks", "steps_outside_domain"):
            out[k] = int(float(v)) if v else None
        else:
            out[k] = float(v) if v else None
    return out


def _client(workers, scheduler):
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ArccmError(
            "arccm campaign needs Dask: pip install 'arccm[campaign]' (dask[distributed])"
        ) from None
    if scheduler:
        try:
            return Client(scheduler, timeout="5s"), None
        except (OSError, TimeoutError) as exc:
            raise ArccmError(
                f"the Dask scheduler {scheduler} does not answer ({type(exc).__name__}); start "
                "one with 'dask scheduler' and 'dask worker ADDRESS' or use --workers"
            ) from None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
    )
    return Client(cluster), cluster


def summarize(records: list[dict], settings: Settings) -> dict:
    """Counts, worst cases with their run ids, quantiles of each ratio."""
    ok = [r for r in records if r["status"] == "ok"]
    out = {
        "runs": len(records),
        "ok": len(ok),
        "bound_exceeded": sum(r["status"] == "bound_exceeded" for r in records),
        "failed": sum(r["status"] == "failed" for r in records),
        "settings": settings.__dict__,
    }
    for key in ("max_E_over_EB2", "max_E_over_EB3", "max_E_over_EB_online", "final_energy"):
        vals = [
            (r[key], r["run"]) for r in records if r.get(key) is not None and math.isfinite(r[key])
        ]
        if not vals:
            continue
        v = np.array([x for x, _ in vals])
        worst = max(vals)
        out[key] = {
            "worst": worst[0],
            "worst_run": worst[1],
            "quantiles": {
                q: float(np.quantile(v, float(q))) for q in ("0.5", "0.9", "0.99", "1.0")
            },
        }
    return out


def figure(records: list[dict]):
    import matplotlib.pyplot as plt

    ok = [r for r in records if r.get("max_E_over_EB2") is not None]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    for ax, key, label in (
        (axes[0], "max_E_over_EB2", "max E / EB2"),
        (axes[1], "max_E_over_EB3", "max E / EB3"),
    ):
        ax.hist([r[key] for r in ok], bins=30, color="tab:blue", alpha=0.8)
        ax.axvline(1.0, color="k", lw=1.0, ls="--")
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
        ax.grid(True, alpha=0.25)
    axes[2].semilogy(
        [r["theta_error0"] for r in ok], [max(r["final_energy"], 1e-300) for r in ok], "o", ms=3
    )
    axes[2].set_xlabel("|theta* - theta_hat(0)|")
    axes[2].set_ylabel("final energy E(T)")
    axes[2].grid(True, which="both", alpha=0.25)
    fig.tight_layout()
    return fig


def write_outputs(records, settings, out: Path) -> dict:
    summary = summarize(records, settings)
    write_json_atomic(out / "summary.json", summary)
    import matplotlib

    matplotlib.use("Agg")
    fig = figure(records)
    write_atomic(out / "campaign.png", lambda tmp: fig.savefig(tmp, dpi=150, bbox_inches="tight"))
    return summary
