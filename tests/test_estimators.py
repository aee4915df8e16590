"""Estimators that learn θ from the closed loop (``arccm.online.estimators``).

Independent facts: the filtered regression z = Φθ holds exactly for the true θ (so the
gradient estimate converges on a persistently exciting reference); θ̂ stays in Θ and its rate
within the declared bound; a declared rate with μ·r ≥ 2λ is refused; without excitation
nothing converges but the bounds still hold.
"""

import json

import numpy as np
import pytest

from arccm import parse_spec, simulate, synthesize
from arccm.errors import ArccmError
from arccm.online.estimators import Gradient

from .conftest import run_cli
from .test_rigorous import quiet
from .test_scenario import toy_with_scenario


def test_filtered_regression_is_exact_for_the_true_parameters(packaged_metric):
    dyn = packaged_metric.dynamics
    theta = np.array([-0.3, 0.8, -0.25, -0.75])
    box = list(packaged_metric.spec.parameters.values())
    est = Gradient(dyn, theta, box, [0, 1], gain=1e-12, tau=0.05, rate=1.0)
    x = np.array([0.3, -0.2, 0.5])
    est.begin(x)
    h = 1e-4
    for k in range(2000):  # open loop with a known input, exact RK4 plant
        u = np.array([np.sin(3 * k * h)])

        def F(xx, u=u):
            return dyn.drift_point(xx, theta) + dyn.B @ u

        k1 = F(x)
        k2 = F(x + h / 2 * k1)
        k3 = F(x + h / 2 * k2)
        k4 = F(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        est.step(k * h, h, x, u)
    z = (x - est.xf) / est.tau - est.q
    np.testing.assert_allclose(est.Phi @ theta, z, atol=1e-3)  # O(h) filter discretisation


@pytest.fixture(scope="module")
def gradient_run(packaged_metric):
    return simulate(packaged_metric, estimator="gradient", rate=500, progress=quiet)


def test_gradient_estimate_converges_and_beats_the_frozen_baseline(gradient_run, packaged_metric):
    a, f = gradient_run.runs["adaptive"], gradient_run.runs["frozen"]
    lo, hi = np.array(list(packaged_metric.spec.parameters.values())).T
    diameter = np.linalg.norm(hi - lo)
    err = np.linalg.norm(a.theta_hat[-1] - gradient_run.theta_true)
    assert err < 0.05 * diameter  # measured 0.4 % at 10 s
    assert a.E[-1] < f.E[-1] / 10  # measured ~3000x
    for bound in (a.EB2, a.EB3, a.EB_online):
        assert a.violations(bound) == 0
    assert gradient_run.ok


def test_estimate_stays_in_theta_and_within_its_rate(gradient_run):
    a = gradient_run.runs["adaptive"]
    spec = gradient_run.metric.spec
    lo, hi = np.array(list(spec.parameters.values())).T
    assert np.all(a.theta_hat >= lo - 1e-12) and np.all(a.theta_hat <= hi + 1e-12)
    used = np.sum(np.abs(a.theta_hat_dot[:, gradient_run.metric_idx]), axis=1)
    assert used.max() <= a.rate_declared * (1 + 1e-9)
    s = gradient_run.summary()
    assert s["adaptive"]["max_rate_used"] <= s["adaptive"]["rate_declared"] * (1 + 1e-9)


def test_a_rate_bound_that_breaks_rho_bar_is_refused(packaged_metric):
    m = packaged_metric
    with pytest.raises(ArccmError, match="rho_bar"):
        simulate(
            m, estimator="gradient", estimator_options={"rate": 2 * m.lam / m.mu}, progress=quiet
        )


def test_without_excitation_the_bounds_still_hold():
    data = toy_with_scenario()
    data["reference"] = {"x1": "0.0", "x2": "0.0"}  # a constant reference: no excitation
    data["simulation"]["estimator"] = "gradient"
    metric = synthesize(parse_spec(data, "toy"), progress=quiet).metric
    result = simulate(metric, progress=quiet)
    run = result.runs["adaptive"]
    for bound in (run.EB2, run.EB3, run.EB_online):
        assert run.violations(bound) == 0
    assert result.ok


def test_noise_is_seeded_and_cli_options_reach_the_estimator(packaged_metric, tmp_path):
    kw = dict(estimator="gradient", noise=1e-3, t_final=0.2, rate=200, progress=quiet)
    a = simulate(packaged_metric, seed=3, **kw).runs["adaptive"]
    b = simulate(packaged_metric, seed=3, **kw).runs["adaptive"]
    c = simulate(packaged_metric, seed=4, **kw).runs["adaptive"]
    np.testing.assert_array_equal(a.u, b.u)
    assert not np.array_equal(a.u, c.u)
    res = run_cli(
        "simulate",
        "--estimator",
        "gradient",
        "--estimator-option",
        "rate=0.5",
        "--t-final",
        "0.2",
        "--rate",
        "200",
        "--no-figures",
        "--out",
        tmp_path,
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["adaptive"]["estimator"] == "Gradient"
    assert summary["adaptive"]["rate_declared"] == 0.5
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0]
    assert "EB_online_adaptive" in header.split(",")


@pytest.mark.parametrize("seed", range(20))
def test_set_membership_never_excludes_the_true_theta(packaged_metric, seed):
    """20 noise seeds, the regression-error bound derived from A: θ* stays in every box."""
    result = simulate(
        packaged_metric,
        estimator="set-membership",
        noise=2e-3,
        seed=seed,
        t_final=1.5,
        rate=250,
        runs=("adaptive",),
        progress=quiet,
    )
    run = result.runs["adaptive"]
    th = result.theta_true
    assert np.all(run.set_lo <= th + 1e-12) and np.all(run.set_hi >= th - 1e-12)
    width = run.set_hi - run.set_lo
    assert np.all(np.diff(width, axis=0) <= 1e-12)  # the set never grows
    assert width[-1].sum() < width[0].sum()  # and it shrinks
    assert not run.set_empty
    bound = run.theta_error_bound
    assert np.all(np.linalg.norm(run.theta_hat - th, axis=1) <= bound + 1e-12)


def test_set_membership_with_a_violated_bound_reports_an_empty_set(packaged_metric):
    result = simulate(
        packaged_metric,
        estimator="set-membership",
        estimator_options={"noise_bound": 1e-9},  # far below the filters' sampling error
        t_final=1.0,
        rate=250,
        runs=("adaptive",),
        progress=quiet,
    )
    assert result.runs["adaptive"].set_empty
    assert result.summary()["adaptive"]["set_empty"] is True
