"""The shipped examples beyond the paper's: synthesised small, verified on the true dynamics
and simulated for a short horizon (for a CCM: E(t) <= E(0) e^{-2 lam t})."""

import tomllib

import numpy as np

from arccm import parse_spec, simulate, synthesize, verify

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
