"""Certified output tubes (docs/math.md §4b).

For an output z = C x (a row, or a channel of k rows), Cauchy–Schwarz in the metric along the
geodesic γ from x_d to x gives

    |C(x − x_d)| ≤ ∫₀¹ ‖C W(γ)^{1/2}‖ · √(γ_sᵀ M γ_s) ds ≤ √(g · E),   g ≥ max λ_max(C W_θ(x) Cᵀ),

with g certified by SOS (min g with g I − C W Cᵀ ⪰ 0 on X × Θ, Gram matrices checked as every
certificate is). So every energy bound EB(t) is a tube √(g·EB(t)) per output. With
disturbances, EB1 reads Ė ≤ −2λE + γ|w|² (no adaptation), so from E(0) = 0 the energy stays
below γ w̄²/(2λ) and the peak gain from w to z is α = √(g γ / (2λ)): the steady tube is
α·w̄, w̄ = |w̄|₂ the corner of the disturbance box (with parameters too, |θ̃|² adds to |w|²).
An output with inputs, z = C x + D_z u, has z − z_d = ∫ (C W + D_z Y) η ds under the geodesic
feedback, so its gain bounds λ_max((CW + D_zY) W⁻¹ (CW + D_zY)ᵀ) (:func:`input_gain`).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import sympy

from ..sos import SOSProgram
from ..sos.poly import NotPolynomialError, PolyMatrix, from_sympy
from .conditions import c1_terms

#: the SOS margin of a gain, relative to its a-priori bound w_hi·|c|²
GAIN_MARGIN = 1e-6


def gain(metric, C) -> tuple[float, str]:
    """(g, how): a certified upper bound of λ_max(C W_θ(x) Cᵀ) over X × Θ (C a row c or a
    k × n channel), by SOS (g I − C W Cᵀ ⪰ 0 on the box, min g), or the bound w_hi·‖C‖²
    the synthesis certified when the SOS certificate does not check."""
    C = np.atleast_2d(np.asarray(C, dtype=float))
    spec = metric.spec
    k = C.shape[0]
    fallback = float(metric.w_hi * np.linalg.norm(C, 2) ** 2)
    variables = spec.states + list(spec.parameters)
    quad = np.einsum("ai,tij,bj->tab", C, metric.coefficients, C)
    keep = np.abs(quad).max(axis=(1, 2)) > 0
    P = PolyMatrix.from_terms(metric.exps[keep], quad[keep], variables)
    prog = SOSProgram(variables)
    t = prog.new_scalar()
    box = {**spec.domain, **spec.parameters}
    eps = GAIN_MARGIN * fallback
    con = prog.add_sos(
        t * PolyMatrix.constant(np.eye(k), variables) - P, domain=box, margin=eps, name="gain"
    )
    prog.minimize(t)
    try:
        res = prog.solve()
    except MemoryError:
        return fallback, "w_hi*|C|^2 (the SOS program is too large here)"
    if res.output.x is None:
        return fallback, f"w_hi*|C|^2 (the SOS solve failed: {res.status})"
    cert = res.certificate(con)
    value = res.scalar(t)
    if not cert["certified"] or not value < fallback:
        return fallback, "w_hi*|C|^2 (no tighter SOS certificate)"
    return float(value), f"SOS: g I - C W C^T >= 0 on X x Theta (deficit {cert['deficit']:.1e})"


#: at most this many variables go to the vertices of their box in an input gain's
#: certificate (2^k SOS constraints); the rest stay SOS indeterminates
MAX_VERTEX_VARIABLES = 8


def input_gain(metric, C, Dz) -> tuple[float | None, str]:
    """(g, how): a certified g ≥ max λ_max(R W⁻¹ Rᵀ) over X × Θ, R = C W + D_z Y, so that
    |z − z_d| ≤ √(g·E) for the geodesic feedback (z − z_d = ∫₀¹ R η ds, η = M γ_s): SOS of
    [g I, R; Rᵀ, W] ⪰ 0. A polynomial Y is the file's; the matched cancellation at θ̂ (w = 0)
    has each non-polynomial term lifted to a variable of its own on its interval bound (sound,
    if looser). The variables the matrix is affine in go to their box's vertices (exact).
    (None, why) when the metric has no Y (weak C2) or a change of input coordinates."""
    spec = metric.spec
    if metric.c2 == "weak" or spec.coordinates is not None:
        return None, "an input tube needs the geodesic feedback's Y in the spec's coordinates"
    box = {**spec.domain, **spec.parameters}
    lifted = {}
    if metric.Y_terms is None:
        R, lifted = _cancellation_R(metric, C, Dz, box)
        if R is None:
            return None, lifted  # why
    variables = spec.states + list(spec.parameters) + list(lifted)
    box.update(lifted)
    zeros = np.zeros((len(metric.exps), len(lifted)), dtype=np.int64)
    P_W = PolyMatrix.from_terms(np.hstack([metric.exps, zeros]), metric.coefficients, variables)
    if metric.Y_terms is not None:
        P_Y = PolyMatrix.from_terms(*metric.Y_terms, variables)
        P_R = (
            PolyMatrix.constant(np.atleast_2d(C), variables) @ P_W
            + PolyMatrix.constant(np.atleast_2d(Dz), variables) @ P_Y
        )
    else:
        try:
            P_R = from_sympy(R, variables)
        except NotPolynomialError as exc:
            return None, f"Y is not polynomial once its functions are lifted ({exc})"
    k = P_R.shape[0]
    prog = SOSProgram(variables)
    g = prog.new_scalar()
    gI = g * PolyMatrix.constant(np.eye(k), variables)
    M = PolyMatrix.block([[gI, P_R], [P_R.T, P_W]])
    degree = {v: int(M.exps[:, i].max(initial=0)) for i, v in enumerate(variables)}
    affine = [v for v in variables if degree[v] == 1 and v in box][:MAX_VERTEX_VARIABLES]
    sos_box = {v: b for v, b in box.items() if v not in affine and degree[v] > 0}
    eps = GAIN_MARGIN * max(metric.w_hi, _sampled_input_gain(metric, C, Dz))  # the scale
    cons = []
    for corner in itertools.product(*(box[v] for v in affine)):
        Mv = M.subs(dict(zip(affine, corner, strict=True))) if affine else M
        cons.append(
            prog.add_sos(
                Mv,
                domain=sos_box,
                margin=eps,
                name="input gain",
                multiplier_degree=spec.synthesis.multiplier_degree,
            )
        )
    prog.minimize(g)
    try:
        res = prog.solve()
    except MemoryError as exc:  # the gain is reported as not certified, the metric stands
        return None, f"its SOS program is too large here ({exc})"
    if res.output.x is None:
        return None, f"the SOS solve failed ({res.status})"
    certs = [res.certificate(c) for c in cons]
    if not all(c["certified"] for c in certs):
        return None, "its SOS certificate does not check"
    worst = max(c["deficit"] for c in certs)
    where = f", {len(cons)} vertices of {affine}" if affine else ""
    lifts = f", {len(lifted)} non-polynomial terms of Y on their intervals" if lifted else ""
    return float(res.scalar(g)), (
        f"SOS: [g I, C W + D Y; (C W + D Y)^T, W] >= 0 on X x Theta{where}{lifts} "
        f"(deficit {worst:.1e})"
    )


def _cancellation_R(metric, C, Dz, box):
    """(R, lifted): R = C W + D_z Y with Y the matched cancellation at θ̂ (w = 0), built as
    :meth:`ContractionMetric.y_from_terms` does, each non-polynomial term replaced by a symbol
    ``lifted[name]`` = its interval bound on the box; (None, why) without one."""
    from ..model import intervals

    spec = metric.spec
    x, th = spec.symbols
    W = _symbolic_W(metric, list(x) + list(th))
    F = spec.drift(th)
    A = F.jacobian(sympy.Matrix(x))
    D = sympy.Matrix.hstack(spec.D, spec.Bw)
    dW_F = sum((W.diff(xk) * F[k] for k, xk in enumerate(x)), sympy.zeros(spec.n, spec.n))
    DDt = metric.beta * D * D.T if spec.p or spec.q else None
    Q = c1_terms(W, A * W, dW_F, metric.lam, DDt)  # the same terms Y cancels online
    R_rows = metric.actuated
    Z = Q.extract(R_rows, list(range(spec.n)))
    for i, r in enumerate(R_rows):
        for r2 in R_rows:
            Z[i, r2] = Z[i, r2] / 2
        Z[i, r] += metric.matched_damping / 2
    Y = -sympy.Matrix(np.linalg.inv(metric.dynamics.B[R_rows, :])) * Z
    R = (sympy.Matrix(np.atleast_2d(C)) * W + sympy.Matrix(np.atleast_2d(Dz)) * Y).applyfunc(
        sympy.expand
    )
    lifted = {}
    for node in sorted(R.atoms(sympy.Function), key=lambda e: -len(str(e))):  # outer first
        if not R.has(node):
            continue  # inside a term lifted already
        name = f"lift{len(lifted)}"
        try:
            lifted[name] = intervals.bound(node, box)
        except ValueError as exc:
            return None, f"a term of Y has no interval bound ({exc})"
        R = R.xreplace({node: sympy.Symbol(name)})
    return R, lifted


def _sampled_input_gain(metric, C, Dz, samples: int = 2000) -> float:
    """max λ_max(R W⁻¹ Rᵀ) at random points of X × Θ: the scale of the margin, not a bound."""
    spec = metric.spec
    rng = np.random.default_rng(0)
    lo, hi = np.array([*spec.domain.values(), *spec.parameters.values()]).T
    pts = lo + (hi - lo) * rng.random((samples, lo.size))
    x, th = pts[:, : spec.n], pts[:, spec.n :]
    W, Y = metric.W(x, th), metric.Y(x, th)
    R = np.atleast_2d(C)[None] @ W + np.atleast_2d(Dz)[None] @ Y
    return float(np.linalg.eigvalsh(R @ np.linalg.solve(W, np.swapaxes(R, 1, 2)))[:, -1].max())


def _symbolic_W(metric, symbols) -> sympy.Matrix:
    """W(x, θ) as a sympy matrix from the file's monomials and coefficients."""
    W = sympy.zeros(metric.n, metric.n)
    for e, Ct in zip(metric.exps, metric.coefficients, strict=True):
        mono = sympy.Mul(*[s ** int(k) for s, k in zip(symbols, e, strict=True)])
        W += mono * sympy.Matrix(Ct)
    return W


def tubes(metric) -> dict:
    """The file's ``"tubes"``: per output of the spec ``{"gain", "how"}`` and, with
    disturbances, ``{"alpha", "mu", "tube"}`` (α = √(g γ/(2λ)), μ = γ the channel's gain,
    tube = α·|d̄|₂, d̄ the corner of the (θ̃, w) box; θ̃ over the estimation error)."""
    spec = metric.spec
    out = {}
    wbar2 = sum(b * b for b in spec.disturbances.values())
    dbar2 = wbar2 + sum(e * e for e in metric.estimation_error.values())
    for name, (c, d) in spec.output_matrices.items():
        g, how = input_gain(metric, c, d) if np.any(d) else gain(metric, c)
        if g is None:
            out[name] = {"certified": False, "why": how}
            continue
        rec = {"certified": True, "gain": g, "how": how}
        if spec.q:  # μ in the anchor's convention (V̇ ≤ −2λV + μ|d|²) is γ
            alpha = math.sqrt(g * metric.gamma / (2.0 * metric.lam))
            rec.update(alpha=alpha, mu=metric.gamma, tube=alpha * math.sqrt(dbar2))
        out[name] = rec
    return out


def state_gains(metric) -> dict[str, float]:
    """``{state: g}``: the certified gain of each state (c = eᵢ, g ≥ max W_ii) for the bands
    of the states figure."""
    eye = np.eye(metric.spec.n)
    return {s: gain(metric, eye[i])[0] for i, s in enumerate(metric.spec.states)}
