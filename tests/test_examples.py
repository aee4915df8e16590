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
    metric, result = synthesize(parse_spec(data, "pvtol"), progress=lambda s: None)
    assert result.sos_certificate["certified"] == result.sos_certificate["constraints"]
    assert {s["function"] for s in metric.record["surrogates"]} == {"sin", "cos"}
    report = verify(metric, samples=5000)  # true sin and cos
    assert report.ok and report.realised_lam >= metric.lam
    run = simulate(metric, progress=lambda s: None)["adaptive"]
    assert np.all(run.E <= run.E[0] * np.exp(-2 * metric.lam * run.t) * (1 + 1e-3) + 1e-12)
    np.testing.assert_allclose(run.u[-1], [0.486 * 9.81 / 2] * 2, atol=0.5)  # hovering


def test_flexible_joint_arm_ccm_tracks_its_swinging_reference():
    data = tomllib.loads((ROOT / "examples" / "flexible_joint.toml").read_text())
    data["simulation"].update(t_final=2.0, rate=500)
    metric, _ = synthesize(parse_spec(data, "arm"), progress=lambda s: None)
    assert metric.record["certificate_basis"].startswith("C1 (a plain CCM")
    assert verify(metric, samples=5000).ok
    run = simulate(metric, progress=lambda s: None)["adaptive"]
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
    run, summary = out["adaptive"], out.summary()["adaptive"]
    assert out.ok and summary["max_E_over_EB2"] <= 1 and summary["max_E_over_EB3"] <= 1
    start = np.linalg.norm(run.theta_hat[0] - out.theta_true)
    assert np.linalg.norm(run.theta_hat[-1] - out.theta_true) < 0.7 * start
