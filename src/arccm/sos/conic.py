"""The conic problem handed to a solver, and the conventions shared by all backends.

    minimise cᵀx  subject to  A x + s = b,  s ∈ {0}^{n_zero} × S_+^{N_1} × ... × S_+^{N_K}

A PSD block is stored as ``svec``: the upper triangle in column-major order with the
off-diagonal entries scaled by √2 (Clarabel's order; the SCS backend permutes it), so that
⟨svec X, svec Y⟩ = tr(XY).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

SQRT2 = np.sqrt(2.0)


def svec_indices(n: int):
    """(rows, cols) of the upper triangle in column-major order: svec position -> (i, j)."""
    rows, cols = [], []
    for j in range(n):
        for i in range(j + 1):
            rows.append(i)
            cols.append(j)
    return np.array(rows), np.array(cols)


def svec_weights(n: int) -> np.ndarray:
    """1 on the diagonal, √2 off it, in svec order."""
    r, c = svec_indices(n)
    return np.where(r == c, 1.0, SQRT2)


def smat(v: np.ndarray, n: int) -> np.ndarray:
    """Symmetric matrix from its svec."""
    r, c = svec_indices(n)
    X = np.zeros((n, n))
    vals = v / svec_weights(n)
    X[r, c] = vals
    X[c, r] = vals
    return X


def svec_size(n: int) -> int:
    return n * (n + 1) // 2


@dataclass
class ConicProblem:
    """Sparse conic data (see module docstring)."""

    A: sp.csc_array
    b: np.ndarray
    c: np.ndarray
    n_zero: int
    psd_sizes: list[int]
    objective_offset: float = 0.0


@dataclass
class SolverOutput:
    """What a backend hands back, already in arccm's vocabulary."""

    status: str  # "optimal", "infeasible", "unbounded", "inaccurate", "max_iterations", ...
    raw_status: str
    x: np.ndarray | None
    objective: float
    iterations: int
    solve_time: float
    info: dict = field(default_factory=dict)


class SolverError(RuntimeError):
    """A solve ended in a status that cannot be accepted as a certificate."""

    def __init__(self, output: SolverOutput, context: str = ""):
        self.output = output
        what = f"{context}: " if context else ""
        super().__init__(
            f"{what}solver ended with status '{output.status}' ({output.raw_status}) after "
            f"{output.iterations} iterations; no certificate is accepted from it"
        )
