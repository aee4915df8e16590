"""Synthesis of the paper's example on growing θ-grids: time, peak memory, γ, against a baseline.

"arccm" is the shipped formulation (multiplier degree 2, Clarabel with faer's supernodal LDL
on one thread). The baseline is the straightforward one: full-degree Putinar multipliers and
Clarabel's default QDLDL, measured on the small grids only (it is 5-7x slower). Each run is a
fresh process so that its peak resident memory is its own.

    python benchmarks/bench_synthesis.py [--grids 3 5 11 21] [--baseline-grids 3 5]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time, tomllib
from arccm import parse_spec, synthesize
grid, md, method = int(sys.argv[1]), sys.argv[2], sys.argv[3]
data = tomllib.loads(open(sys.argv[4]).read())
if md != "default":
    data["synthesis"]["multiplier_degree"] = md if md == "full" else int(md)
t0 = time.perf_counter()
m, r = synthesize(parse_spec(data, "example"), grid=grid, progress=lambda s: None,
                  solver_options={"direct_solve_method": method})
print(json.dumps({"total_s": time.perf_counter() - t0, "solve_s": r.timings["final_solve_s"],
    "iterations": r.solver["iterations"], "status": r.status, "gamma": m.gamma,
    "peak_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
    "certified": f"{r.sos_certificate['certified']}/{r.sos_certificate['constraints']}",
    "blocks": r.problem["psd_blocks"], "largest": r.problem["largest_block"]}))
"""


def run(grid, md, method, spec):
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(grid), md, method, spec], capture_output=True, text=True
    )
    if out.returncode:
        return {"status": "error: " + out.stderr.strip().splitlines()[-1]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grids", type=int, nargs="+", default=[3, 5, 11])
    ap.add_argument("--baseline-grids", type=int, nargs="+", default=[3, 5])
    ap.add_argument("--spec", default="examples/gessow_lopez.toml")
    args = ap.parse_args()
    head = (
        f"{'grid':>6} {'formulation':<22} {'total s':>8} {'solve s':>8} {'it':>3} {'peak GB':>8} "
        f"{'blocks':>7} {'max N':>5} {'gamma':>9} {'certified':>11} {'ratio':>6}  status"
    )
    print(head)
    print("-" * len(head))
    for g in sorted(set(args.grids) | set(args.baseline_grids)):
        rows = []
        if g in args.baseline_grids:
            rows.append(("baseline (full, qdldl)", run(g, "full", "qdldl", args.spec)))
        if g in args.grids:
            rows.append(("arccm (deg 2, faer)", run(g, "default", "faer", args.spec)))
        base = rows[0][1].get("total_s") if len(rows) == 2 else None
        for name, r in rows:
            if "total_s" not in r:
                print(f"{g:>4}^2 {name:<22} {r['status']}")
                continue
            ratio = f"{base / r['total_s']:.1f}x" if base and name.startswith("arccm") else ""
            print(
                f"{g:>4}^2 {name:<22} {r['total_s']:>8.1f} {r['solve_s']:>8.1f} {r['iterations']:>3} "
                f"{r['peak_gb']:>8.2f} {r['blocks']:>7} {r['largest']:>5} {r['gamma']:>9.4g} "
                f"{r['certified']:>11} {ratio:>6}  {r['status']}",
                flush=True,
            )


if __name__ == "__main__":
    main()
