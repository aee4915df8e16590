"""SCS backend (optional): first-order, fast on well-conditioned problems, less accurate.

SCS stores a PSD block as the *lower* triangle column by column (√2 off the diagonal),
which is the upper triangle row by row; the rows of each block are permuted accordingly.
SCS has no callback: its log (through Python's ``sys.stdout``) is read line by line for the
heartbeat's iterations, and shown only when ``verbose``.
"""

from __future__ import annotations

import contextlib
import re
import sys
import time

import numpy as np
import scipy.sparse as sp

from .conic import ConicProblem, SolverOutput, svec_indices
from .process import report_iterate

#: a line of SCS's iteration table: iter | pri res | dua res | gap | ...
_ITERATION = re.compile(r"^\s*(\d+)\|\s*(\S+)\s+(\S+)\s+(\S+)")


class _Log:
    """A ``sys.stdout`` for the solve: each iteration line goes to the heartbeat
    (:func:`report_iterate`), the text to ``echo`` if given."""

    def __init__(self, echo=None):
        self.echo, self.pending = echo, ""

    def write(self, text: str) -> int:
        if self.echo is not None:
            self.echo.write(text)
        *lines, self.pending = (self.pending + text).split("\n")
        for line in lines:
            if match := _ITERATION.match(line):
                try:
                    k, res_p, res_d, gap = (float(v) for v in match.groups())
                except ValueError:
                    continue
                report_iterate(k, abs(gap), res_p, res_d)
        return len(text)

    def flush(self) -> None:
        if self.echo is not None:
            self.echo.flush()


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
    settings = {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 100_000, **options}
    settings["verbose"] = True  # its log is the heartbeat's progress (shown only if verbose)
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(_Log(sys.stdout if verbose else None)):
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
