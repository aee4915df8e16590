"""[metric] feedback = "polynomial": Y a decision polynomial (the anchor's RCCM form), the
input's tube in the objective, the file, the controller in Python and in C."""

import numpy as np
import pytest

import arccm
from arccm.errors import ArccmError, MetricFileError
from arccm.metric.contraction import ContractionMetric

from .test_tubes import W_BAR, _own_c1, _system

OUTPUTS = {"z": "x1", "u": "u"}


@pytest.fixture(scope="module")
def poly():
    metric = arccm.synthesize(_system(outputs=OUTPUTS), verbose=False).metric
    return metric


def _box_points(n=4000, seed=11):
    rng = np.random.default_rng(seed)
    corners = [[a, b] for a in (-1.9999, 1.9999) for b in (-1.9999, 1.9999)]
    return np.vstack([rng.uniform(-2, 2, (n, 2)), corners])


def test_an_output_with_an_input_makes_Y_a_polynomial_unless_told_otherwise():
    assert _system(outputs=OUTPUTS).feedback == "polynomial"
    assert _system(outputs={"z": "x1"}).feedback == "matched_cancellation"
    told = _system(outputs=OUTPUTS, metric={"degree": 2, "feedback": "matched_cancellation"})
    assert told.feedback == "matched_cancellation"
    asked = _system(outputs={"z": "x1"}, metric={"degree": 2, "feedback": "polynomial"})
    assert asked.feedback == "polynomial"


@pytest.mark.parametrize(
    "metric, synthesis",
    [
        ({"degree": 2, "feedback": "polynomial", "c2": "weak"}, {"lam": 0.5}),
        ({"degree": 2, "feedback": "polynomial"}, {"lam": 0.5, "mode": "paper"}),
    ],
)
def test_a_polynomial_Y_where_it_cannot_be_certified_is_refused(metric, synthesis):
    with pytest.raises(ArccmError, match='feedback = "polynomial" needs C2 in its strong form'):
        _system(metric=metric, synthesis=synthesis)


def test_the_robust_condition_holds_with_the_files_polynomial_Y(poly):
    """C1-R from our own dynamics (central differences) with the metric's Y, at random points,
    the box's corners and w at ±w̄: the actuated rows are certified, not cancelled."""
    exps, coef = poly.Y_terms
    assert coef.shape[1:] == (1, 2) and exps[:, 1].max() == 0  # Y(x1): W's variables only
    worst = max(
        np.linalg.eigvalsh(_own_c1(poly, x, w)).max()
        for x in _box_points(300)
        for w in (-W_BAR, 0.0, W_BAR)
    )
    assert worst < 0
    # Y is what it says: the polynomial of the file, not a cancellation of C1's terms
    x = _box_points(50)
    mono = np.prod(x[:, None, :] ** exps[None, :, :2], axis=2)
    np.testing.assert_allclose(
        poly.Y(x, np.zeros((len(x), 0))), np.einsum("nt,tij->nij", mono, coef)
    )
    Q = poly.c1_terms(x, np.zeros((len(x), 0)))
    assert not np.allclose(Q[:, 1, 1] + 2 * poly.Y(x, np.zeros((len(x), 0)))[:, 0, 1], 0)


def test_the_input_tube_is_certified_tight_and_in_the_objective(poly):
    tubes = poly.record["tubes"]
    u = tubes["u"]
    assert u["certified"] and u["how"].startswith("SOS") and "non-polynomial" not in u["how"]
    x = _box_points()
    W, Y = poly.W(x, np.zeros((len(x), 0))), poly.Y(x, np.zeros((len(x), 0)))
    sampled = np.einsum("nij,njk->nik", Y, np.linalg.solve(W, np.swapaxes(Y, 1, 2))).max()
    assert sampled <= u["gain"] <= 1.01 * sampled
    # the objective bounds every output's alpha; the cancellation Y is far worse for u
    alpha = poly.record["solver"]["objective_alpha"]
    assert u["alpha"] <= 1.001 * alpha and tubes["z"]["alpha"] <= 1.001 * alpha
    other = arccm.synthesize(
        _system(outputs=OUTPUTS, metric={"degree": 2, "feedback": "matched_cancellation"}),
        verbose=False,
    ).metric
    assert other.Y_terms is None
    assert other.record["tubes"]["u"]["tube"] > 1.5 * u["tube"]


def test_the_geodesic_feedback_keeps_u_in_its_tube_and_a_larger_w_leaves_it(poly):
    run = arccm.simulate(poly, disturbance="worst", runs=("adaptive",), verbose=False)
    assert run.ok and 0.5 < run.runs["adaptive"].tube_ratio <= 1.0
    big = {"w": f"{6 * W_BAR}*sin(3*t)"}
    run = arccm.simulate(poly, disturbance=big, runs=("adaptive",), verbose=False)
    assert run.runs["adaptive"].tube_ratio > 1.0
    assert run.runs["adaptive"].left_domain > 0 and not run.ok  # pushed out of the box too


def test_the_file_carries_the_polynomial_and_checks_it(poly, tmp_path):
    path = tmp_path / "poly.json"
    poly.save(path)
    back = arccm.load_metric(path)
    assert back.to_dict()["Y"]["form"] == "polynomial"
    np.testing.assert_array_equal(back.Y_terms[1], poly.Y_terms[1])
    assert arccm.verify(back, samples=3000).ok
    data = poly.to_dict()
    data["Y"]["coefficients"] = data["Y"]["coefficients"][:-1]
    with pytest.raises(MetricFileError, match="Y monomials/coefficients do not match"):
        ContractionMetric.from_dict(data)
    data = poly.to_dict()
    data["Y"] = {"form": "matched_cancellation", "matched_damping": 0.0}
    with pytest.raises(MetricFileError, match="does not match the embedded spec's C2 and feedback"):
        ContractionMetric.from_dict(data)


def test_an_arccm_with_a_polynomial_Y_keeps_its_energy_bounds_and_tubes():
    """Parameters in both rows (a unmatched, b matched: not cancelled either) and w: C1-R
    with the polynomial Y verifies, and adaptive and frozen runs under the worst-case w stay
    below EB2, EB3 and inside the tubes of z and u."""
    spec = arccm.System(
        "adaptive_poly",
        ["x1", "x2"],
        ["u"],
        parameters={"a": (0.0, 0.3), "b": (-0.5, 0.5)},
        dynamics={"x1": "-x1 + x2 + a*x1**2 + w", "x2": "-x1**3 + b*x2 + u"},
        domain={"x1": (-1.5, 1.5), "x2": (-1.5, 1.5)},
        metric={"degree": 2, "feedback": "polynomial"},
        synthesis={"lam": 0.4},
        disturbances={"w": 0.2},
        outputs={"z": "x1", "u": "u"},
        reference={"x1": "0.5*sin(t)", "x2": "0.5*cos(t) + 0.5*sin(t) - 0.25*a*sin(t)**2"},
        simulation={"t_final": 4.0, "rate": 400, "theta_true": {"a": 0.25, "b": -0.4}},
    )
    metric = arccm.synthesize(spec, verbose=False).metric
    assert metric.Y_terms is not None and metric.record["tubes"]["u"]["certified"]
    assert arccm.verify(metric, samples=5000).ok
    out = arccm.simulate(metric, disturbance="worst", estimator="gradient", verbose=False)
    for run in out.runs.values():
        assert run.ok and run.bound_ratio(run.EB2) <= 1.0 and run.bound_ratio(run.EB3) <= 1.0
        assert 0 < run.tube_ratio <= 1.0
