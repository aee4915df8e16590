"""Weak C2: W's unactuated block independent of the actuated states, C1 in its B⊥ form, the
min-norm feedback — on examples/planar_thrust.toml, whose force direction is an actuated state
(the quadrotor's structure), where the strong form has no solution."""

import json
import tomllib

import numpy as np
import pytest

from arccm import parse_spec, simulate, synthesize
from arccm.errors import ArccmError, MetricFileError, SpecError
from arccm.metric.contraction import ContractionMetric

from .conftest import ROOT

G = 9.81
PLANAR = tomllib.loads((ROOT / "examples" / "planar_thrust.toml").read_text())
PLANAR["simulation"].update(t_final=1.0, rate=200)
U = [0, 1]


def planar(**changes):
    data = json.loads(json.dumps(PLANAR))
    for key, value in changes.items():
        data[key] = value
    return parse_spec(data, "planar.toml")


@pytest.fixture(scope="module")
def weak_metric():
    metric = synthesize(planar(), progress=lambda s: None).metric
    return metric


def corners_and_samples(spec, n_samples=300, seed=0):
    lo, hi = np.array([spec.domain[s] for s in spec.states]).T
    lo, hi = lo + 1e-4 * (hi - lo), hi - 1e-4 * (hi - lo)  # x ± h stays in X
    corners = np.array(np.meshgrid(*zip(lo, hi, strict=True))).reshape(len(lo), -1).T
    rng = np.random.default_rng(seed)
    return np.vstack([corners, lo + (hi - lo) * rng.random((n_samples, len(lo)))])


def test_w_depends_on_the_actuated_states_but_its_unactuated_block_does_not(weak_metric):
    """B⊥ᵀ ∂_b W B⊥ = 0 by central differences along each column of B, while ∂_b W itself is
    not zero (W does use thrust and phi); B = [0; I] so B⊥ picks the rows vx, vz."""
    B = weak_metric.dynamics.B
    h = 1e-5
    moved = 0.0
    for x in corners_and_samples(weak_metric.spec, 100):
        for b in B.T:
            dW = (weak_metric.W(x + h * b, []) - weak_metric.W(x - h * b, [])) / (2 * h)
            assert np.abs(dW[np.ix_(U, U)]).max() <= 1e-8
            moved = max(moved, np.abs(dW).max())
    assert moved > 1e-3


def test_c1_in_the_b_perp_form_holds_with_these_dynamics(weak_metric):
    """The UU block of −∂_f W + AW + WAᵀ + 2λW, with f and A written out here (numpy sin and
    cos, the Jacobian by hand, ∂W by central differences), is negative definite at every
    corner of X and at samples — and its λ is the file's."""
    m, lam, h = weak_metric, weak_metric.lam, 1e-6
    worst = -np.inf
    for x in corners_and_samples(m.spec):
        vx, vz, T, phi = x
        f = np.array([-T * np.sin(phi), T * np.cos(phi) - G, 0.0, 0.0])
        A = np.zeros((4, 4))
        A[0, 2:] = [-np.sin(phi), -T * np.cos(phi)]
        A[1, 2:] = [np.cos(phi), -T * np.sin(phi)]
        W = m.W(x, [])
        dW_f = sum(
            f[k] * (m.W(x + h * e, []) - m.W(x - h * e, [])) / (2 * h)
            for k, e in enumerate(np.eye(4))
        )
        C = -dW_f + A @ W + W @ A.T + 2 * lam * W
        worst = max(worst, np.linalg.eigvalsh(C[np.ix_(U, U)]).max())
    assert worst < 0


def test_the_strong_form_has_no_solution_here():
    """A W of the unactuated states only cannot follow the force direction phi."""
    metric_opts = {"degree": 2}
    with pytest.raises(ArccmError, match="infeasible|not certified"):
        synthesize(planar(metric=metric_opts), progress=lambda s: None)


def test_the_min_norm_feedback_runs_by_default_and_decreases_at_every_step(weak_metric):
    result = simulate(weak_metric, progress=lambda s: None)
    run = result.runs["adaptive"]
    assert result.settings["controller"] == "min-norm" and result.ok
    assert np.all(run.decrease <= 1e-9 * run.E + 1e-15)
    assert np.all(run.E <= run.E[0] * np.exp(-2 * weak_metric.lam * run.t) * (1 + 1e-3))
    with pytest.raises(ArccmError, match="needs C2 in its strong form"):
        simulate(weak_metric, controller="geodesic", progress=lambda s: None)


def test_the_file_round_trips_and_a_tampered_block_is_refused(weak_metric, tmp_path):
    path = tmp_path / "weak.json"
    weak_metric.save(path)
    data = json.loads(path.read_text())
    assert data["Y"]["form"] == "none" and data["c2"] == "weak"
    again = ContractionMetric.from_dict(data, "weak.json")
    x = np.array([0.1, -0.2, 12.0, 0.3])
    np.testing.assert_allclose(again.W(x, []), weak_metric.W(x, []), rtol=1e-12)
    # a W_UU term in thrust breaks weak C2: refused on load
    k = data["variables"].index("thrust")
    terms = data["W"]["monomials"]
    j = next(i for i, e in enumerate(terms) if e[k] > 0)
    data["W"]["coefficients"][j][0][0] = 0.5
    with pytest.raises(MetricFileError, match="unactuated block depends on the actuated state"):
        ContractionMetric.from_dict(data, "weak.json")
    data = json.loads(path.read_text())
    data["Y"] = {"form": "matched_cancellation", "matched_damping": 1.0}
    with pytest.raises(MetricFileError, match="does not match the embedded spec's C2"):
        ContractionMetric.from_dict(data, "weak.json")


def test_the_states_errors_say_which_form_allows_what():
    with pytest.raises(SpecError, match=r"'thrust', an actuated state.*c2 = \"weak\""):
        planar(metric={"degree": 2, "states": ["thrust"]})
    with pytest.raises(SpecError, match="is for plain CCMs"):
        data = json.loads(json.dumps(PLANAR))
        data["parameters"] = {"a": [0.0, 1.0]}
        data["dynamics"]["vx"] = "-thrust*sin(phi) - a*vx"
        parse_spec(data, "planar.toml")
