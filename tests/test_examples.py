"""The shipped examples beyond the paper's: synthesised small, verified on the true dynamics
and simulated for a short horizon (for a CCM: E(t) <= E(0) e^{-2 lam t})."""

import tomllib

import numpy as np

from arccm import load_metric, parse_spec, simulate, synthesize, verify

from .conftest import ROOT


def test_pvtol_ccm_certifies_the_true_trigonometric_dynamics_and_contracts():
    data = tomllib.loads((ROOT / "examples" / "pvtol.toml").read_text())
    data["metric"]["degree"] = 2  # the shipped degree 4 runs in benchmarks/bench_examples.py
    data["simulation"].update(t_final=1.0, rate=500)
    result = synthesize(parse_spec(data, "pvtol"), progress=lambda s: None)
    metric = result.metric
    assert result.sos_certificate["certified"] == result.sos_certificate["constraints"]
    assert {s["function"] for s in metric.record["surrogates"]} == {"sin", "cos"}
    report = verify(metric, samples=5000)  # true sin and cos
    assert report.ok and report.realised_lam >= metric.lam
    run = simulate(metric, progress=lambda s: None).runs["adaptive"]
    assert np.all(run.E <= run.E[0] * np.exp(-2 * metric.lam * run.t) * (1 + 1e-3) + 1e-12)
    np.testing.assert_allclose(run.u[-1], [0.486 * 9.81 / 2] * 2, atol=0.5)  # hovering


def test_flexible_joint_arm_ccm_tracks_its_swinging_reference():
    data = tomllib.loads((ROOT / "examples" / "flexible_joint.toml").read_text())
    data["simulation"].update(t_final=2.0, rate=500)
    metric = synthesize(parse_spec(data, "arm"), progress=lambda s: None).metric
    assert metric.record["certificate_basis"].startswith("C1 (a plain CCM")
    assert verify(metric, samples=5000).ok
    run = simulate(metric, progress=lambda s: None).runs["adaptive"]
    assert np.all(run.E <= run.E[0] * np.exp(-2 * metric.lam * run.t) * (1 + 1e-3) + 1e-12)


def test_pvtol_drag_arccm_shipped_metric_is_certified_and_adapts():
    """The shipped aRCCM of examples/pvtol_drag.toml (the synthesis takes ~6 min and 8.5 GB:
    benchmarks/bench_examples.py): verify on the true sin/cos passes, and a short adaptive run
    stays under EB2 and EB3 while the gradient estimator moves towards theta*."""
    metric = load_metric(ROOT / "examples" / "pvtol_drag.metric.json")
    assert metric.mode == "rigorous" and metric.record["parameters_as"] == "continuous"
    assert {s["function"] for s in metric.record["surrogates"]} == {"sin", "cos"}
    assert verify(metric, samples=5000).ok
    out = simulate(metric, t_final=1.5, rate=500, progress=lambda s: None)
    run, summary = out.runs["adaptive"], out.summary()["adaptive"]
    assert out.ok and summary["max_E_over_EB2"] <= 1 and summary["max_E_over_EB3"] <= 1
    start = np.linalg.norm(run.theta_hat[0] - out.theta_true)
    assert np.linalg.norm(run.theta_hat[-1] - out.theta_true) < 0.7 * start


def test_quadrotor_shipped_metric_is_weak_c2_and_its_min_norm_feedback_contracts():
    """The shipped quadrotor metric (examples/quadrotor.toml: weak C2, W(thrust, roll, pitch) of
    degree 4, λ = 1.29; the synthesis takes about 20 min): verify on the true sin/cos passes
    (corners included), W's velocity-position block is constant while W moves with the
    actuated states, and a short run of the min-norm feedback decays at 2λ at every step."""
    metric = load_metric(ROOT / "examples" / "quadrotor.metric.json")
    assert metric.c2 == "weak" and metric.lam == 1.29 and metric.certified
    assert metric.record["solver"]["condition_bound"] <= 150  # RobustMP: 150 (surrogate alone)
    report = verify(metric, samples=5000)
    assert report.ok and report.structured_points > 1000
    spec = metric.spec
    actuated = [spec.states.index(s) for s in ("thrust", "roll", "pitch")]
    assert np.any(metric.exps[:, actuated])
    x = np.array([0.1, -0.2, 0.3, 0.5, -0.4, 0.2, 9.0, 0.3, -0.2])
    Ws = [metric.W(x + d, []) for d in (np.zeros(9), np.eye(9)[6], 0.5 * np.eye(9)[7])]
    np.testing.assert_allclose(Ws[1][:6, :6], Ws[0][:6, :6], atol=1e-12)
    np.testing.assert_allclose(Ws[2][:6, :6], Ws[0][:6, :6], atol=1e-12)
    assert np.abs(Ws[1] - Ws[0]).max() > 1e-6
    out = simulate(metric, t_final=1.0, rate=500, progress=lambda s: None)
    run = out.runs["adaptive"]
    assert out.ok and out.settings["controller"] == "min-norm"
    assert np.all(run.decrease <= 1e-9 * run.E + 1e-15)
    assert np.all(run.E <= run.E[0] * np.exp(-2 * metric.lam * run.t) * (1 + 1e-3) + 1e-12)


def test_pvtol_wind_shipped_metric_certifies_its_position_and_thrust_tubes():
    """The shipped robust CCM of examples/pvtol_wind.toml (about 2 min to synthesise,
    benchmarks/bench_tubes.py), Y a polynomial: verify on the true sin/cos passes with w at its
    vertices and every gain checked; under the worst-case wind the position and the thrusts
    stay in their certified tubes."""
    metric = load_metric(ROOT / "examples" / "pvtol_wind.metric.json")
    tubes = metric.record["tubes"]
    assert metric.spec.q == 1 and metric.Y_terms is not None
    assert tubes["position"]["certified"] and tubes["thrust"]["certified"]
    report = verify(metric, samples=5000)
    assert report.ok and any(c.name == "gains" for c in report.conditions)
    out = simulate(metric, disturbance="worst", t_final=1.0, rate=500, progress=lambda s: None)
    run = out.runs["adaptive"]
    assert out.ok and 0 < run.tube_ratio <= 1.0 and run.bound_ratio(run.EB2) <= 1.0
