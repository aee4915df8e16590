"""The kinds of an SOS certificate, as small types the Gram-basis builder takes
(:func:`arccm.sos.basis.template`, ``SOSProgram.add_sos(..., certificate=...)``).

A certificate of yᵀP(v)y ≥ 0 on a box is σ₀ + Σ_v σ_v (1 − t_v²) with SOS σ's; each kind adds
one thing to how its Gram bases are chosen, through the hooks it defines (a kind may define
any of them; the builder calls every hook of every kind it is given, in order):

* ``multipliers(context)`` — extra Gram blocks (basis, box variable) for σ_v (:class:`Putinar`);
* ``generators(context)`` — sign symmetries: the Gram blocks split by character
  (:class:`SignSymmetry`);
* ``reduce(basis, support)`` — a smaller basis for one of σ₀'s blocks, the certificate kept
  (:class:`Newton`, :class:`DiagonalConsistency`).

A new kind is a class with one of these methods: the builder needs no edit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import symmetry
from .basis import Context, candidates, diagonal_consistency, newton_filter


@dataclass(frozen=True)
class Putinar:
    """σ₀ + Σ_{v in the box} σ_v (1 − t_v²), t the box's unit coordinates. ``degree`` of the
    σ_v in v: None (full: the largest that keeps the certificate's degree, per row), "auto"
    (per row of degree d: 2·max(1, ⌊d/4⌋), at most full, plus the pure powers a row's top
    degree needs) or a number."""

    degree: int | str | None = None

    def multiplier_degrees(self, c: Context) -> np.ndarray:
        """Per row, the degree of the multipliers' bases (half the σ_v's degree)."""
        half = c.half
        if self.degree is None:
            return half - 1
        if self.degree == "auto":
            return np.where(c.row_deg >= 0, np.minimum(half - 1, np.maximum(1, c.row_deg // 4)), -1)
        return np.where(c.row_deg >= 0, int(self.degree) // 2, -1)

    def multipliers(self, c: Context) -> list[tuple[np.ndarray, int]]:
        """One basis per box variable v: y_i t^β with |β| ≤ the row's multiplier degree."""
        mult_deg = self.multiplier_degrees(c)
        out = []
        for v in c.box:
            zb = candidates(c.k, c.n, mult_deg, c.active)
            if self.degree == "auto":
                zb = _pure_powers(zb, c, v, mult_deg)
            if zb.shape[0]:
                out.append((zb, v))
        return out


def _pure_powers(zb, c: Context, v: int, mult_deg) -> np.ndarray:
    """σ_v's basis with the powers y_i t_v^a beyond the "auto" degree that a row's top degree
    in t_v needs: a term t_v^d of a sign the Gram part σ₀ cannot give (a data term such as
    β D Dᵀ with D = θ·sin) is carried only by σ_v (1 − t_v²) with t_v^((d−2)/2) in σ_v."""
    extra = []
    for i in range(c.k):
        for a in range(int(mult_deg[i]) + 1, (int(c.var_deg[i, v]) - 2) // 2 + 1):
            z = np.zeros(c.k + c.n, dtype=np.int64)
            z[i], z[c.k + v] = 1, a
            extra.append(z)
    return np.vstack([zb, *extra]) if extra else zb


@dataclass(frozen=True)
class Newton:
    """σ₀'s basis inside half the Newton polytope of the support (Reznick 1978): no other
    monomial can appear in a Gram matrix of the polynomial."""

    def reduce(self, basis: np.ndarray, support: np.ndarray) -> np.ndarray:
        return newton_filter(basis, support)


@dataclass(frozen=True)
class DiagonalConsistency:
    """Drop a basis monomial whose square the support cannot hold: its Gram row is zero."""

    def reduce(self, basis: np.ndarray, support: np.ndarray) -> np.ndarray:
        return diagonal_consistency(basis, support)


@dataclass(frozen=True)
class SignSymmetry:
    """One Gram block per sign-symmetry class of the support (Gatermann & Parrilo 2004:
    lossless, :mod:`arccm.sos.symmetry`)."""

    def generators(self, c: Context) -> np.ndarray:
        return symmetry.nullspace_gf2(c.joint_exps, c.k + c.n)


def default(multiplier_degree: int | str | None = None, symmetric: bool = True) -> tuple:
    """arccm's certificate: Putinar multipliers of ``multiplier_degree``, the Newton polytope,
    diagonal consistency and (``symmetric``) the sign symmetries."""
    kinds = (Putinar(multiplier_degree), Newton(), DiagonalConsistency())
    return kinds + ((SignSymmetry(),) if symmetric else ())
