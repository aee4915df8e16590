"""SCS backend (optional): first-order, fast on well-conditioned problems, less accurate.

SCS stores a PSD block as the *lower* triangle column by column (√2 off the diagonal),
which is the upper triangle row by row; the rows of each block are permuted accordingly.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from .conic import ConicProblem, SolverOutput, svec_indices

STATUS = {
    "solved": "optimal",
    "solved_inaccurate": "inaccurate",
    "infeasible": "infeasible",
    "infeasible_inaccurate": "infeasible_inaccurate",
    "unbounded": "unbounded",
    "unbounded_inaccurate": "unbounded_inaccurate",
}


def _permutation(problem: ConicProblem) -> np.ndarray:
    perm = [np.arange(problem.n_zero)]
    offset = problem.n_zero
    for n in problem.psd_sizes:
        r, c = svec_indices(n)
        pos = {(i, j): k for k, (i, j) in enumerate(zip(r, c, strict=True))}
        order = [pos[(i, j)] for i in range(n) for j in range(i, n)]
        perm.append(offset + np.array(order, dtype=np.int64))
        offset += len(order)
    return np.concatenate(perm)


def solve(problem: ConicProblem, verbose: bool = False, **options) -> SolverOutput:
    """Solve with SCS. ``options`` are SCS settings (eps_abs, eps_rel, max_iters, ...)."""
    try:
        import scs
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise RuntimeError("the SCS backend needs the 'scs' package: pip install scs") from exc
    perm = _permutation(problem)
    A = sp.csc_matrix(sp.csr_matrix(problem.A)[perm])
    data = {"A": A, "b": np.asarray(problem.b, float)[perm], "c": np.asarray(problem.c, float)}
    cone = {"z": problem.n_zero, "s": list(problem.psd_sizes)}
    settings = {"verbose": verbose, "eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 100_000}
    settings.update(options)
    t0 = time.perf_counter()
    sol = scs.SCS(data, cone, **settings).solve()
    elapsed = time.perf_counter() - t0
    raw = sol["info"]["status"]
    status = STATUS.get(raw, "max_iterations" if "iter" in raw else "numerical_error")
    x = np.array(sol["x"]) if status in ("optimal", "inaccurate") else None
    return SolverOutput(
        status=status,
        raw_status=raw,
        x=x,
        objective=float(sol["info"]["pobj"]) + problem.objective_offset,
        iterations=int(sol["info"]["iter"]),
        solve_time=elapsed,
    )
