"""Campaign throughput: 2 Dask workers against 1 on the same runs, and the per-run overhead.

Overhead per run = (campaign wall time × workers − Σ run wall times) / runs, i.e. scheduling,
metric transfer and recording; reported against a run's own wall time. Then one larger
campaign (default 200 runs, default estimator) with its worst ratios.

    python benchmarks/bench_campaign.py [--runs 20] [--big 200] [--t-final 10]
        [--backend compiled|python]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from arccm import load_metric
from arccm.simulation.campaign import Settings, run_campaign, summarize
from arccm.simulation.simulate import packaged_metric_path


def timed(metric, settings, workers):
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        recs = run_campaign(metric, settings, Path(d), workers=workers, progress=lambda s: None)
        return time.perf_counter() - t0, recs


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--big", type=int, default=200)
    ap.add_argument("--t-final", type=float, default=10.0)
    ap.add_argument("--backend", choices=["compiled", "python"], default=None)
    args = ap.parse_args()
    metric = load_metric(packaged_metric_path())
    if args.runs:  # 1 against 2 workers
        s = Settings(runs=args.runs, seed=0, t_final=args.t_final, backend=args.backend)
        print(
            f"{args.runs} runs of {args.t_final:g} s (adaptive controller, default estimator, "
            f"{args.backend or 'default'} backend)"
        )
        print(
            f"{'workers':>8} {'wall s':>8} {'sum run s':>10} {'overhead/run s':>15} {'of a run':>9}"
        )
        walls = {}
        for k in (1, 2):
            wall, recs = timed(metric, s, k)
            runs_s = sum(r["wall_s"] for r in recs)
            over = (wall * k - runs_s) / len(recs)
            walls[k] = wall
            print(
                f"{k:>8} {wall:>8.1f} {runs_s:>10.1f} {over:>15.3f} {100 * over / (runs_s / len(recs)):>8.1f}%"
            )
        print(f"speed-up 2 vs 1 workers: {walls[1] / walls[2]:.2f}x")
    if args.big:
        big = Settings(runs=args.big, seed=1, t_final=args.t_final, backend=args.backend)
        wall, recs = timed(metric, big, 2)
        sm = summarize(recs, big)
        print(
            f"\n{args.big} runs on 2 workers: {wall:.0f} s; ok {sm['ok']}, exceeded "
            f"{sm['bound_exceeded']}, failed {sm['failed']}; worst E/EB2 "
            f"{sm['max_E_over_EB2']['worst']:.4f} (run {sm['max_E_over_EB2']['worst_run']}), "
            f"worst E/EB3 {sm['max_E_over_EB3']['worst']:.4f} (run {sm['max_E_over_EB3']['worst_run']})"
        )


if __name__ == "__main__":
    main()
