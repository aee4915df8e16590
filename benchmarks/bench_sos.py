"""Matrix SOS programs of the synthesis' shape: build and solve times, block sizes, memory.

K constraints P_k(x) = W(x) − R_k(x) ⪰ 0 on a box share the decision polynomial W (3×3,
symmetric, degree d in n variables); R_k are fixed random symmetric polynomial matrices.
Objective: minimise the trace of W at the box centre. For each K the table gives the model
build time (everything before the solver starts), the solve time, their ratio and the peak
resident memory, for Clarabel and SCS on the directly assembled data and for cvxpy.

    python benchmarks/bench_sos.py [--ks 1 10 100 400] [--nvars 2] [--degree 4]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from arccm.sos import SOSProgram
from arccm.sos.poly import PolyMatrix, monomials


def make_program(K: int, nvars: int, degree: int, seed: int = 0) -> SOSProgram:
    names = [f"x{i + 1}" for i in range(nvars)]
    prog = SOSProgram(names)
    mons = monomials(nvars, degree)
    W = prog.new_poly(mons, (3, 3), symmetric=True)
    rng = np.random.default_rng(seed)
    box = {v: (-1.0, 1.0) for v in names}
    for _ in range(K):
        C = rng.normal(scale=0.3, size=(mons.shape[0], 3, 3))
        R = PolyMatrix.from_terms(mons, 0.5 * (C + np.transpose(C, (0, 2, 1))), names)
        prog.add_sos(W - R, domain=box)
    centre = W.subs({v: 0.0 for v in names})
    trace = centre[0:1, 0:1] + centre[1:2, 1:2] + centre[2:3, 2:3]
    prog.minimize(trace)
    return prog


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run(K, nvars, degree, solver):
    t0 = time.perf_counter()
    prog = make_program(K, nvars, degree)
    formulate = time.perf_counter() - t0
    res = prog.solve(solver)
    build = formulate + res.build_time
    blocks = sorted({b.size for c in prog.constraints for b in c.blocks}, reverse=True)
    return build, res.output.solve_time, res.status, blocks


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ks", type=int, nargs="+", default=[1, 10, 100, 400])
    ap.add_argument("--nvars", type=int, default=2)
    ap.add_argument("--degree", type=int, default=4)
    ap.add_argument("--solvers", nargs="+", default=["clarabel", "scs", "cvxpy"])
    # peak MB is the process' high-water mark so far (ru_maxrss), so it never decreases
    args = ap.parse_args()
    print(f"3x3 matrix SOS, degree {args.degree} in {args.nvars} variables, on a box")
    head = f"{'K':>5} {'solver':>9} {'blocks':>12} {'build s':>9} {'solve s':>9} {'build/solve':>11} {'peak MB':>8}  status"
    print(head)
    print("-" * len(head))
    for K in args.ks:
        for solver in args.solvers:
            build, solve, status, blocks = run(K, args.nvars, args.degree, solver)
            print(
                f"{K:>5} {solver:>9} {str(blocks):>12} {build:>9.3f} {solve:>9.3f} "
                f"{100 * build / solve:>10.1f}% {peak_mb():>8.0f}  {status}",
                flush=True,
            )


if __name__ == "__main__":
    main()
