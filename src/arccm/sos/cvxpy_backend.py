"""cvxpy backend: the same SOS program as a cvxpy problem, for users who add constraints.

:func:`to_cvxpy` returns the problem with a handle on the decision vector ``d`` (so that
further convex constraints on the polynomial coefficients can be appended); one vectorised
equality per SOS constraint matches coefficients, one PSD variable per Gram block.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from .conic import SolverOutput, svec_indices, svec_weights

STATUS = {
    "optimal": "optimal",
    "optimal_inaccurate": "inaccurate",
    "infeasible": "infeasible",
    "infeasible_inaccurate": "infeasible_inaccurate",
    "unbounded": "unbounded",
    "unbounded_inaccurate": "unbounded_inaccurate",
    "user_limit": "max_iterations",
    "solver_error": "numerical_error",
}


def _svec_operator(n: int) -> sp.csr_array:
    """S with svec(X) = S·vec(X) (vec column-major, as cvxpy's vec)."""
    r, c = svec_indices(n)
    return sp.csr_array((svec_weights(n), (np.arange(r.size), c * n + r)), shape=(r.size, n * n))


def to_cvxpy(program):
    """(problem, d, grams): a cvxpy Problem equivalent to ``program.build()``."""
    import cvxpy as cp

    nd = program.ndec
    program.layout()
    d = cp.Variable(nd, name="d") if nd else None
    grams, constraints = [], []
    for con in program.constraints:
        parts = []
        for block in con.blocks:
            Q = cp.Variable((block.size, block.size), PSD=True)
            grams.append(Q)
            parts.append(_svec_operator(block.size) @ cp.vec(Q, order="F"))
        q = cp.hstack(parts) if len(parts) > 1 else parts[0]
        P = sp.csr_array(con.P)
        P.resize((P.shape[0], 1 + nd))
        lhs = con.G @ q
        rhs = P[:, [0]].toarray().ravel()
        if nd:
            rhs = rhs + P[:, 1:] @ d
        constraints.append(lhs == rhs)
    for _, E in program.equalities:
        E = sp.csr_array(E)
        E.resize((E.shape[0], 1 + nd))
        constraints.append(E[:, 1:] @ d + E[:, [0]].toarray().ravel() == 0)
    obj = sp.csr_array(program.objective_row)
    obj.resize((1, 1 + nd))
    c = obj[:, 1:].toarray().ravel()
    offset = float(obj[0, 0]) if obj.shape[1] else 0.0
    expr = c @ d + offset if nd else cp.Constant(offset)
    return cp.Problem(cp.Minimize(expr), constraints), d, grams


def solve(program, verbose: bool = False, solver: str = "CLARABEL", **options):
    """Solve through cvxpy; returns (SolverOutput, build_time)."""
    t0 = time.perf_counter()
    problem, d, grams = to_cvxpy(program)
    problem.get_problem_data(solver)  # compile once so build and solve times separate
    build_time = time.perf_counter() - t0
    t1 = time.perf_counter()
    problem.solve(solver=solver, verbose=verbose, **options)
    elapsed = time.perf_counter() - t1
    status = STATUS.get(problem.status, "numerical_error")
    x = None
    if status in ("optimal", "inaccurate"):
        parts = [d.value] if d is not None else []
        for Q in grams:
            n = Q.shape[0]
            parts.append(_svec_operator(n) @ np.asarray(Q.value).ravel(order="F"))
        x = np.concatenate(parts)
    stats = problem.solver_stats
    return (
        SolverOutput(
            status=status,
            raw_status=str(problem.status),
            x=x,
            objective=float(problem.value) if x is not None else float("nan"),
            iterations=int(stats.num_iters or 0) if stats else 0,
            solve_time=elapsed,
        ),
        build_time,
    )
