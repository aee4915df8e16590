"""Sign symmetries: block-diagonal Gram matrices without loss (Gatermann & Parrilo 2004).

A sign symmetry of a polynomial p(v) is a σ ∈ {±1}ⁿ with p(σ ∘ v) = p(v); over GF(2) (σ = (−1)^g)
it is a g with α·g ≡ 0 (mod 2) for every exponent α of p's support — the null space of the
support's exponent matrix mod 2. For a matrix constraint yᵀP(v)y the joint exponents (of y and
v) are used, so a symmetry may also flip rows (P(σ ∘ v) = D P(v) D with D = diag(±1)).

If p = z(v)ᵀ Q z(v) with Q ⪰ 0, averaging Q over the symmetry group gives another Gram matrix
of p that is block diagonal: the basis monomials split by their *character* (the signs g·β of
each generator g). So an SOS certificate can use one smaller Gram block per character class,
and the same holds for the Putinar multipliers σ_k of a box (g_k = 1 − t_k² is invariant). The
split costs nothing: a program with a solution has one with block-diagonal Gram matrices.
"""

from __future__ import annotations

import numpy as np


def nullspace_gf2(rows: np.ndarray, n: int) -> np.ndarray:
    """A basis (k × n, entries 0/1) of {g ∈ GF(2)ⁿ : rows @ g ≡ 0 (mod 2)}."""
    A = (np.asarray(rows, dtype=np.int64).reshape(-1, n) % 2).astype(np.uint8)
    A = np.unique(A, axis=0) if A.size else A
    pivots = []
    r = 0
    for c in range(n):
        if r == A.shape[0]:
            break
        hit = np.nonzero(A[r:, c])[0]
        if hit.size == 0:
            continue
        p = r + hit[0]
        A[[r, p]] = A[[p, r]]
        others = np.nonzero(A[:, c])[0]
        others = others[others != r]
        A[others] ^= A[r]
        pivots.append(c)
        r += 1
    free = [c for c in range(n) if c not in pivots]
    basis = np.zeros((len(free), n), dtype=np.uint8)
    for k, f in enumerate(free):
        basis[k, f] = 1
        for i, c in enumerate(pivots):
            basis[k, c] = A[i, f]
    return basis


def characters(exps: np.ndarray, generators: np.ndarray) -> np.ndarray:
    """For each exponent row, its signs under the generators: (N × k) entries 0/1."""
    if generators.shape[0] == 0:
        return np.zeros((exps.shape[0], 0), dtype=np.uint8)
    return ((np.asarray(exps, dtype=np.int64) @ generators.T.astype(np.int64)) % 2).astype(np.uint8)


def split(basis: np.ndarray, generators: np.ndarray) -> list[np.ndarray]:
    """The basis rows grouped by character (one array of rows per class, largest first)."""
    if basis.shape[0] == 0 or generators.shape[0] == 0:
        return [basis]
    chars = characters(basis, generators)
    _, label = np.unique(chars, axis=0, return_inverse=True)
    label = label.ravel()
    groups = [basis[label == k] for k in range(label.max() + 1)]
    return sorted(groups, key=lambda g: -g.shape[0])


def invariant(exps: np.ndarray, generators: np.ndarray) -> np.ndarray:
    """Which exponent rows are invariant (sign +1 under every generator)."""
    return ~characters(exps, generators).any(axis=1) if len(exps) else np.zeros(0, dtype=bool)
