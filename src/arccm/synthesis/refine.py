"""The second stages of a synthesis at the (λ, μ) found: margins sized by the solver's
achieved accuracy, then the smallest matched damping c within the objective's slack. Each
takes the driver's session (:class:`arccm.synthesis.driver._Session`) and the accepted
:class:`~arccm.synthesis.acceptance.Attempt`, and returns the one that stands (each attempt
carries the options it was built with; the session's are never changed)."""

from __future__ import annotations

import dataclasses

import numpy as np

from .acceptance import Attempt, certified_bounds

#: the margin is sized to MARGIN_HEADROOM times the largest deficit-to-margin ratio, at most
#: MARGIN_STEP times smaller, and solved again when that is at most a MARGIN_WORTH-th of it
#: (the solve a second time costs is worth a margin three times smaller)
MARGIN_STEP, MARGIN_HEADROOM, MARGIN_WORTH = 10.0, 3.0, 3.0


def refine_margin(session, lam: float, mu: float, first: Attempt) -> Attempt:
    """Margins sized by the solver's achieved accuracy: the margin protects each certificate
    against the solver's deficit and costs figures (C1's is a surplus of rate). The smallest
    margin into which every deficit of this solve fits ``MARGIN_HEADROOM`` times (at least a
    ``MARGIN_STEP``-th of the margin) is solved once more when it is at most a
    ``MARGIN_WORTH``-th of the margin; the better certified result stands."""
    opts = first.options
    certs = first.verdict.certificates
    ratios = [c["deficit"] / c["margin"] for c in certs if c["margin"] > 0]
    margin = sized_margin(opts.margin, ratios)
    if not opts.refine_margin or margin is None:
        return first
    session.say(
        f"  the largest deficit is {max(ratios):.1e} of its margin: solving again with margin "
        f"{margin:g}"
    )
    second = session.attempt(lam, mu, final=True, options=dataclasses.replace(opts, margin=margin))
    if second.verdict.accepted and _figure(session, second) < _figure(session, first):
        return second
    why = "its certified figure is better" if second.verdict.accepted else second.verdict.reason
    session.say(f"  kept the first solve: {why}")
    return first


def sized_margin(margin: float, ratios) -> float | None:
    """The relative margin the deficit-to-margin ``ratios`` of a solve at ``margin`` fit
    ``MARGIN_HEADROOM`` times into (at least margin / ``MARGIN_STEP``, rounded up to two
    digits), or None when it would not be a ``MARGIN_WORTH``-th of ``margin``."""
    if not len(ratios):
        return None
    sized = _round_up(margin * max(max(ratios) * MARGIN_HEADROOM, 1.0 / MARGIN_STEP))
    return sized if sized * MARGIN_WORTH <= margin * (1 + 1e-12) else None


def _round_up(x: float) -> float:
    """x rounded up to two significant digits (a margin a reader can repeat in a spec)."""
    step = 10.0 ** (np.floor(np.log10(x)) - 1)
    return float(np.round(np.ceil(x / step - 1e-9) * step, 12))


def certified(session, attempt: Attempt) -> tuple[float, float]:
    """(w_lo, w_hi) the certificates prove (in x, whatever coordinates they were imposed in)."""
    z_of_x = session.spec.input_coordinates.transformed_by  # z = T x, or None
    T = None if z_of_x is None else z_of_x.T
    return certified_bounds(attempt.verdict, attempt.program, attempt.options.w_lo, T)


def _figure(session, attempt: Attempt) -> float:
    """The figure the objective minimises: γ = 1/β, the condition bound, or α (the tubes are
    then certified with W fixed, :mod:`arccm.metric.tubes`)."""
    program, verdict = attempt.program, attempt.verdict
    if program.objective == "gamma":
        return 1.0 / verdict.beta if verdict.beta else np.inf
    if program.objective == "tube":
        return attempt.result.scalar(program.alpha)
    w_lo, w_hi = certified(session, attempt)
    return w_hi / w_lo


def refine_damping(session, lam: float, mu: float, first: Attempt) -> Attempt:
    """The second stage: the smallest matched damping c whose objective stays within
    ``damping_slack`` of the first solve's; the first solve stands if this one fails."""
    program, res, verdict, opts = first.program, first.result, first.verdict, first.options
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
    second = session.attempt(lam, mu, final=True, bound=bound, options=opts)
    if second.verdict.accepted:
        return second
    session.say(f"  kept the first solve: {second.verdict.reason}")
    return first
