"""A constant change of coordinates z = T x under which B acts on m rows only.

The formulations and Y need B to act on m rows R with B_R invertible. A constant B of full
column rank acting on more rows (e.g. ẋ2 = … + u, ẋ3 = … + u) is brought there by

    T = I − E_U K E_Rᵀ,   K = B_U B_R⁻¹   (z_U = x_U − K x_R,  z_R = x_R),

with R the m rows picked by a column-pivoted QR of Bᵀ (the best-conditioned B_R); then
T B = [0; B_R]. Offline everything happens in z: f_z(z) = T f(T⁻¹ z), D_z(z) = T D(T⁻¹ z),
B_z = T B, and the domain is the interval hull of T X (a superset, so the certificate still
covers X). Every term of C1 transforms by the same congruence, C1_x = T⁻¹ C1_z T⁻ᵀ, so the
metric is mapped back exactly:

    W_x(x) = T⁻¹ W_z(T x) T⁻ᵀ,   Y_x = Y_z T⁻ᵀ,

a polynomial in x again; the file stores W_x and T, and ``verify`` checks C1 in x.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import sympy


@dataclass(frozen=True)
class Coordinates:
    """z = T x with T B zero outside the rows R."""

    T: np.ndarray
    rows: tuple[int, ...]  # R

    @classmethod
    def for_input_matrix(cls, B: np.ndarray) -> Coordinates | None:
        """The change of coordinates for a constant B of full column rank, or None when B
        already acts on m rows only. Raises ValueError if B is rank deficient."""
        B = np.asarray(B, dtype=float)
        n, m = B.shape
        nonzero = [i for i in range(n) if np.any(B[i] != 0)]
        if np.linalg.matrix_rank(B) < m:
            raise ValueError("B has dependent columns")
        if len(nonzero) == m:
            return None
        _, _, piv = scipy.linalg.qr(B.T, pivoting=True)
        R = sorted(int(i) for i in piv[:m])
        U = [i for i in range(n) if i not in R]
        T = np.eye(n)
        T[np.ix_(U, R)] = -B[U] @ np.linalg.inv(B[R])
        return cls(T, tuple(R))

    @property
    def T_inv(self) -> np.ndarray:
        return np.linalg.inv(self.T)

    def record(self, states: list[str]) -> dict:
        return {
            "method": "constant change of coordinates z = T x (T B = 0 outside rows R)",
            "T": self.T.tolist(),
            "rows": [states[i] for i in self.rows],
        }

    def transform(self, spec):
        """The spec in z (same names, same order): f, D, B and the domain's interval hull."""
        x = sympy.Matrix(sympy.symbols(spec.states))
        back = dict(zip(list(x), list(_matrix(self.T_inv) * x), strict=True))
        T = _matrix(self.T)
        z = copy.copy(spec)
        z.__dict__.pop("input_coordinates", None)  # a cached view of the original
        z.f = sympy.expand(T * spec.f.xreplace(back))
        z.D = sympy.expand(T * spec.D.xreplace(back)) if spec.p else spec.D
        z.Bw = sympy.expand(T * spec.Bw.xreplace(back)) if spec.q else spec.Bw
        z.B = sympy.Matrix(np.round(self.T @ np.array(spec.B, dtype=float), 15))
        for i in range(spec.n):
            for j in range(spec.m):
                if i not in self.rows:
                    z.B[i, j] = 0  # exactly: T B vanishes outside R
        lo = np.array([spec.domain[s][0] for s in spec.states])
        hi = np.array([spec.domain[s][1] for s in spec.states])
        c, r = (lo + hi) / 2, (hi - lo) / 2
        zc, zr = self.T @ c, np.abs(self.T) @ r
        z.domain = {
            s: (float(zc[i] - zr[i]), float(zc[i] + zr[i])) for i, s in enumerate(spec.states)
        }
        z.coordinates, z.transformed_by = None, self
        return z

    def metric_to_x(self, exps: np.ndarray, coefficients: np.ndarray, n: int, p: int):
        """(exps, coefficients) of W_x(x, θ) = T⁻¹ W_z(T x, θ) T⁻ᵀ from those of W_z."""
        x = sympy.symbols(f"v0:{n + p}")
        z = _matrix(self.T) * sympy.Matrix(x[:n])
        Ti = _matrix(self.T_inv)
        Wz = sympy.zeros(n, n)
        for e, C in zip(exps, coefficients, strict=True):
            mono = sympy.Mul(*[(z[k] if k < n else x[k]) ** int(e[k]) for k in range(n + p)])
            Wz += mono * _matrix(C)
        Wx = (Ti * Wz * Ti.T).applyfunc(sympy.expand)
        terms: dict[tuple, np.ndarray] = {}
        for i in range(n):
            for j in range(n):
                for mono, c in sympy.Poly(Wx[i, j], *x).terms():
                    terms.setdefault(mono, np.zeros((n, n)))[i, j] = float(c)
        keys = sorted(terms)
        out = np.array([terms[k] for k in keys])
        keep = np.abs(out).max(axis=(1, 2)) > 1e-14 * np.abs(out).max()
        return np.array(keys, dtype=np.int64)[keep], out[keep]


def _matrix(a) -> sympy.Matrix:
    return sympy.Matrix(np.asarray(a, dtype=float).tolist())
