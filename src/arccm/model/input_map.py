"""State-dependent input matrices B(x) = [0; G(x)] (docs/math.md §2, "State-dependent B").

When the inputs enter m rows R only, through a square G(x) that is invertible on X,

    ẋ_U = f_U(x) + D_U(x)θ,    ẋ_R = f_R(x) + D_R(x)θ + G(x) u,

the input v = G(x) u gives the same system with the constant B = [0; I]. The synthesis, the
metric, the controller and the estimators work with v; the plant receives u = G(x)⁻¹ v. The
closed loop is the same vector field, so every certificate for v is one for u wherever G is
invertible — which :func:`split` proves on all of X by interval arithmetic before anything
else is done. (An Euler–Lagrange system in its natural coordinates is of this form, with
G = M(q)⁻¹; a B(x) acting on more rows than it has inputs, the cart-pole's, is brought to this
form by :mod:`.state_coordinates`.)
"""

from __future__ import annotations

import sympy

from ..errors import SpecError
from . import intervals

#: sub-boxes of X the invertibility proof may split into before it gives up
MAX_BOXES = 4096


def split(spec, B: sympy.Matrix) -> tuple[sympy.Matrix, sympy.Matrix]:
    """(B̃, G): B = B̃ G(x) with B̃ = [0; I] on the rows R the inputs enter and G = B[R, :],
    square and proven invertible on X; a SpecError naming the problem otherwise."""
    rows = [i for i in range(spec.n) if any(B[i, j] != 0 for j in range(spec.m))]
    if len(rows) != spec.m:
        raise SpecError(
            spec.source,
            "dynamics",
            f"the inputs enter {len(rows)} rows ({', '.join(spec.states[i] for i in rows)}) "
            f"with state-dependent factors, but there are m = {spec.m} inputs: arccm takes a "
            "state-dependent B as [0; G(x)], the inputs entering m rows through a square "
            "G(x) invertible on X, or on more rows when some m of them, R, have B_R "
            "invertible on X and B_P B_R^-1 of the others depends only on the states the "
            "inputs do not drive (docs/math.md §2); write the system in such coordinates",
        )
    G = B.extract(rows, list(range(spec.m)))
    _check_invertible(spec, G)
    B_tilde = sympy.zeros(spec.n, spec.m)
    for j, i in enumerate(rows):
        B_tilde[i, j] = 1
    return B_tilde, G


def _check_invertible(spec, G: sympy.Matrix) -> None:
    if not proven_invertible(spec, G):
        det = sympy.together(G.det(method="berkowitz"))
        raise SpecError(
            spec.source,
            "dynamics",
            f"the input matrix G(x) = {G.tolist()} of the actuated rows is not proven "
            f"invertible on X (det G = {det} may vanish there): shrink [domain] to a box where "
            "it is invertible",
        )


def proven_invertible(spec, G: sympy.Matrix) -> bool:
    """det G(x) ≠ 0 on X, proven: interval bounds on sub-boxes of X (split along their widest
    side) until every bound excludes 0 (True), or too many sub-boxes (False)."""
    det = sympy.together(G.det(method="berkowitz"))
    names = sorted(str(s) for s in det.free_symbols)
    boxes = [{s: spec.domain[s] for s in names}]
    while boxes:
        open_ = []
        for box in boxes:
            try:
                lo, hi = intervals.bound(det, box)
            except (ValueError, ZeroDivisionError, OverflowError):
                lo, hi = -float("inf"), float("inf")
            if not (lo > 0 or hi < 0):
                open_.append(box)
        if not open_:
            return True
        if not names or 2 * len(open_) > MAX_BOXES:
            return False
        boxes = [half for box in open_ for half in _halves(box)]
    return True


def _halves(box: dict) -> list[dict]:
    """The two halves of a box along its widest side."""
    name = max(box, key=lambda s: box[s][1] - box[s][0])
    lo, hi = box[name]
    mid = 0.5 * (lo + hi)
    return [{**box, name: (lo, mid)}, {**box, name: (mid, hi)}]
