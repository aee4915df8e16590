"""Clarabel backend (default): the conic data go to the solver as they are."""

from __future__ import annotations

import time

import clarabel
import numpy as np
import scipy.sparse as sp

from .conic import ConicProblem, SolverOutput
from .process import available_cores, kkt_memory, report_iterate

#: programs whose KKT system (kkt_memory) is at least this large are factored on every core.
#: Measured on 2 cores, two threads against one: four iterations 0.86-0.93x for the examples
#: of 0.24-0.27 GB; whole syntheses 1.11x for pvtol_drag (0.60 GB: 67.2 -> 60.7 s) and 1.53x
#: for the quadrotor (2.5 GB: 694 -> 452 s)
THREADS_FROM_BYTES = 0.4 * 2**30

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


def threads(problem: ConicProblem, cores: int | None = None) -> int:
    """The factorisation's threads: one for a small program (where a second costs more in
    synchronisation than it saves), ``cores`` (default: every available core) from
    THREADS_FROM_BYTES on."""
    if kkt_memory(problem.psd_sizes) < THREADS_FROM_BYTES:
        return 1
    return max(1, int(available_cores() if cores is None else cores))


def _report(info) -> bool:
    """Per iteration: hand the progress to the heartbeat; never stops the solver."""
    report_iterate(info.iterations, info.gap_rel, info.res_primal, info.res_dual)
    return False


def solve(problem: ConicProblem, verbose: bool = False, **options) -> SolverOutput:
    """Solve with Clarabel. ``options`` are Clarabel settings (e.g. max_iter, tol_gap_rel),
    and ``cores``: the cores this solve may use when max_threads is not given (:func:`threads`)."""
    settings = clarabel.DefaultSettings()
    settings.verbose = verbose
    # faer's supernodal LDL beats the default QDLDL 5-7x on SOS programs
    settings.direct_solve_method = options.pop("direct_solve_method", "faer")
    cores, chosen = options.pop("cores", None), options.pop("max_threads", None)
    settings.max_threads = threads(problem, cores) if chosen is None else chosen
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
    solver.set_termination_callback(_report)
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
        info={"threads": int(settings.max_threads)},
    )
