"""Gram bases for (matrix) SOS certificates: degree bounds, Newton polytope, diagonal consistency.

All monomials here live in the *joint* space (y_1..y_k, v_1..v_n) of yᵀP(v)y, so a basis
element y_i v^β is the exponent row (e_i, β) (the multipartite basis y ⊗ z(v)).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from ..poly import monomials

_NEWTON_CACHE: dict[bytes, np.ndarray] = {}


def candidates(k: int, nvars: int, degrees, active) -> np.ndarray:
    """Joint exponents y_i v^β with |β| <= degrees[i] (β only in ``active`` variables)."""
    rows = []
    for i in range(k):
        if degrees[i] < 0:
            continue
        mons = monomials(nvars, int(degrees[i]), only=active)
        y = np.zeros((mons.shape[0], k), dtype=np.int64)
        y[:, i] = 1
        rows.append(np.hstack([y, mons]))
    if not rows:
        return np.zeros((0, k + nvars), dtype=np.int64)
    return np.vstack(rows)


def pair_sums(basis: np.ndarray) -> np.ndarray:
    """Exponents b_a + b_b for a <= b (the monomials a Gram matrix over ``basis`` produces)."""
    a, b = np.triu_indices(basis.shape[0])
    return basis[a] + basis[b]


def newton_filter(cands: np.ndarray, support: np.ndarray) -> np.ndarray:
    """Keep candidates c with 2c in conv(support) (Reznick's half Newton polytope)."""
    if cands.shape[0] == 0:
        return cands
    support = np.unique(support, axis=0)
    key = cands.tobytes() + b"|" + support.tobytes() + bytes(str(cands.shape), "ascii")
    hit = _NEWTON_CACHE.get(key)
    if hit is not None:
        return hit
    lo, hi = support.min(axis=0), support.max(axis=0)
    mask = np.zeros(cands.shape[0], dtype=bool)
    for n, c in enumerate(cands):
        target = 2 * c
        if np.any(target < lo) or np.any(target > hi):
            continue
        mask[n] = bool(np.any(np.all(support == target, axis=1))) or _in_hull(target, support)
    out = cands[mask]
    _NEWTON_CACHE[key] = out
    return out


def _in_hull(point: np.ndarray, pts: np.ndarray) -> bool:
    """Is ``point`` a convex combination of the rows of ``pts``? (a small LP)"""
    m = pts.shape[0]
    A_eq = np.vstack([pts.T.astype(float), np.ones((1, m))])
    b_eq = np.concatenate([point.astype(float), [1.0]])
    res = linprog(np.zeros(m), A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs")
    return res.status == 0


def diagonal_consistency(basis: np.ndarray, support: np.ndarray) -> np.ndarray:
    """Drop b_i whose square 2b_i is neither in ``support`` nor b_j + b_l for j != l.

    Then Q_ii = 0 in every Gram matrix, so row and column i vanish (Q ⪰ 0).
    """
    sup = {tuple(r) for r in support}
    keep = np.ones(basis.shape[0], dtype=bool)
    changed = True
    while changed:
        changed = False
        idx = np.nonzero(keep)[0]
        cur = basis[idx]
        sums: dict[tuple, int] = {}
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                t = tuple(cur[a] + cur[b])
                sums[t] = sums.get(t, 0) + 1
        for a, i in enumerate(idx):
            sq = tuple(2 * cur[a])
            if sq not in sup and sq not in sums:
                keep[i] = False
                changed = True
    return basis[keep]
