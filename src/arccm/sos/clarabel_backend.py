"""Clarabel backend (default): the conic data go to the solver as they are."""

from __future__ import annotations

import time

import clarabel
import numpy as np
import scipy.sparse as sp

from .conic import ConicProblem, SolverOutput

STATUS = {
    "Solved": "optimal",
    "AlmostSolved": "inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "max_iterations",
    "MaxTime": "max_time",
    "NumericalError": "numerical_error",
    "InsufficientProgress": "insufficient_progress",
}


def solve(problem: ConicProblem, verbose: bool = False, **options) -> SolverOutput:
    """Solve with Clarabel. ``options`` are Clarabel settings (e.g. max_iter, tol_gap_rel)."""
    settings = clarabel.DefaultSettings()
    settings.verbose = verbose
    # faer's supernodal LDL beats the default QDLDL 5-7x on SOS programs; on this 2-core
    # class of machine one thread is ~1.4x faster than two (benchmarks/bench_synthesis.py)
    settings.direct_solve_method = options.pop("direct_solve_method", "faer")
    settings.max_threads = options.pop("max_threads", 1)
    for key, value in options.items():
        if not hasattr(settings, key):
            raise TypeError(f"unknown Clarabel setting '{key}'")
        setattr(settings, key, value)
    cones = []
    if problem.n_zero:
        cones.append(clarabel.ZeroConeT(problem.n_zero))
    cones += [clarabel.PSDTriangleConeT(n) for n in problem.psd_sizes]
    n = problem.A.shape[1]
    P = sp.csc_matrix((n, n))
    t0 = time.perf_counter()
    solver = clarabel.DefaultSolver(
        P,
        np.asarray(problem.c, float),
        sp.csc_matrix(problem.A),
        np.asarray(problem.b, float),
        cones,
        settings,
    )
    sol = solver.solve()
    elapsed = time.perf_counter() - t0
    raw = str(sol.status).split(".")[-1]
    status = STATUS.get(raw, "unknown")
    x = np.array(sol.x) if status in ("optimal", "inaccurate") else None
    return SolverOutput(
        status=status,
        raw_status=raw,
        x=x,
        objective=float(sol.obj_val) + problem.objective_offset,
        iterations=int(sol.iterations),
        solve_time=elapsed,
    )
