"""The second stages of a synthesis at the (λ, μ) found: margins sized by the solver's
achieved accuracy, then the smallest matched damping c within the objective's slack. Each
takes the driver's session (:class:`arccm.synthesis.driver._Session`) and the accepted
(program, result, verdict), and returns the one that stands."""

from __future__ import annotations

import dataclasses

import numpy as np

from .acceptance import certified_bounds

MARGIN_STEP, MARGIN_HEADROOM = 10.0, 3.0  # a tenth of the margin, if the deficits fit 3x in it


def refine_margin(session, lam: float, mu: float, first):
    """Margins sized by the solver's achieved accuracy: the margin protects each certificate
    against the solver's deficit and costs figures (C1's is a surplus of rate). When every
    deficit would fit ``MARGIN_HEADROOM`` times into a ``MARGIN_STEP``-th of its margin, solve
    once more with that margin; the better certified result stands."""
    program, res, verdict = first
    opts = session.options
    ratios = [c["deficit"] / c["margin"] for c in verdict.certificates if c["margin"] > 0]
    if not opts.refine_margin or not ratios or max(ratios) * MARGIN_STEP * MARGIN_HEADROOM > 1:
        return first
    session.options = dataclasses.replace(opts, margin=opts.margin / MARGIN_STEP)
    session.say(
        f"  the largest deficit is {max(ratios):.1e} of its margin: solving again with margin "
        f"{session.options.margin:g}"
    )
    second = session.attempt(lam, mu, final=True)
    if second[2].accepted and _figure(session, *second) < _figure(session, *first):
        return second
    session.options = opts
    why = "its certified figure is better" if second[2].accepted else second[2].reason
    session.say(f"  kept the first solve: {why}")
    return first


def certified(session, program, verdict) -> tuple[float, float]:
    """(w_lo, w_hi) the certificates prove (in x, whatever coordinates they were imposed in)."""
    z_of_x = session.spec.input_coordinates.transformed_by  # z = T x, or None
    T = None if z_of_x is None else z_of_x.T
    return certified_bounds(verdict, program, session.options.w_lo, T)


def _figure(session, program, res, verdict) -> float:
    """The figure the objective minimises: γ = 1/β, the condition bound, or α (the tubes are
    then certified with W fixed, :mod:`arccm.metric.tubes`)."""
    if program.objective == "gamma":
        return 1.0 / verdict.beta if verdict.beta else np.inf
    if program.objective == "tube":
        return res.scalar(program.alpha)
    w_lo, w_hi = certified(session, program, verdict)
    return w_hi / w_lo


def refine_damping(session, lam: float, mu: float, first):
    """The second stage: the smallest matched damping c whose objective stays within
    ``damping_slack`` of the first solve's; the first solve stands if this one fails."""
    program, res, verdict = first
    opts = session.options
    if isinstance(program.damping, float) or opts.damping_slack <= 0:
        return first
    slack = 1.0 + opts.damping_slack
    if program.objective == "gamma":
        bound, what = verdict.beta / slack, f"gamma <= {slack / verdict.beta:.5g}"
    elif program.objective == "tube":
        alpha = res.scalar(program.alpha)
        bound, what = alpha * slack, f"alpha <= {alpha * slack:.5g}"
    else:
        bound, what = verdict.w_hi * slack, f"w_hi <= {verdict.w_hi * slack:.5g}"
    session.say(f"  smallest matched damping c with {what} (best + {100 * opts.damping_slack:g} %)")
    second = session.attempt(lam, mu, final=True, bound=bound)
    if second[2].accepted:
        return second
    session.say(f"  kept the first solve: {second[2].reason}")
    return first
