"""Certified output tubes (docs/math.md, "Tubes").

For an output z = C x (a row, or a channel of k rows), Cauchy–Schwarz in the metric along the
geodesic γ from x_d to x gives

    |C(x − x_d)| ≤ ∫₀¹ ‖C W(γ)^{1/2}‖ · √(γ_sᵀ M γ_s) ds ≤ √(g · E),   g ≥ max λ_max(C W_θ(x) Cᵀ),

with g certified by SOS (min g with g I − C W Cᵀ ⪰ 0 on X × Θ, Gram matrices checked as every
certificate is). So every energy bound EB(t) is a tube √(g_c·EB(t)) per output. With
disturbances, EB1 reads Ė ≤ −2λE + γ|w|² (no adaptation), so from E(0) = 0 the energy stays
below γ w̄²/(2λ) and the peak gain from w to z is α_c = √(g_c γ / (2λ)): the steady tube is
α_c·w̄, w̄ = |w̄|₂ the corner of the disturbance box (with parameters too, |θ̃|² adds to |w|²).
"""

from __future__ import annotations

import math

import numpy as np

from ..sos import SOSProgram
from ..sos.poly import PolyMatrix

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
    res = prog.solve()
    if res.output.x is None:
        return fallback, f"w_hi*|C|^2 (the SOS solve failed: {res.status})"
    cert = res.certificate(con)
    value = res.scalar(t)
    if not cert["certified"] or not value < fallback:
        return fallback, "w_hi*|C|^2 (no tighter SOS certificate)"
    return float(value), f"SOS: g I - C W C^T >= 0 on X x Theta (deficit {cert['deficit']:.1e})"


def tubes(metric) -> dict:
    """The file's ``"tubes"``: per output of the spec ``{"gain", "how"}`` and, with
    disturbances, ``{"alpha", "tube"}`` (α = √(g γ/(2λ)), tube = α·|d̄|₂, d̄ the corner of
    the (θ̃, w) box; θ̃ over the estimation error)."""
    spec = metric.spec
    out = {}
    wbar2 = sum(b * b for b in spec.disturbances.values())
    dbar2 = wbar2 + sum(e * e for e in metric.estimation_error.values())
    for name, (c, d) in spec.output_matrices.items():
        if np.any(d):
            out[name] = {
                "certified": False,
                "why": "an output with an input part needs Y in the gain (not built yet); "
                "its tube is not reported",
            }
            continue
        g, how = gain(metric, c)
        rec = {"certified": True, "gain": g, "how": how}
        if spec.q:
            alpha = math.sqrt(g * metric.gamma / (2.0 * metric.lam))
            rec.update(alpha=alpha, tube=alpha * math.sqrt(dbar2))
        out[name] = rec
    return out


def state_gains(metric) -> dict[str, float]:
    """``{state: g}``: the certified gain of each state (c = eᵢ, g ≥ max W_ii) for the bands
    of the states figure."""
    eye = np.eye(metric.spec.n)
    return {s: gain(metric, eye[i])[0] for i, s in enumerate(metric.spec.states)}
