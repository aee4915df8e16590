"""Scenarios in the spec: ``[reference]`` and ``[simulation]`` for any system.

Independent facts: the example's reference reproduces the paper's closed-form u_d; a plain
CCM (no parameters) obeys E(t) <= E(0) e^{-2 lam t}; a small rigorous toy metric stays under
EB2/EB3; every bad scenario input is a one-line error.
"""

import json

import numpy as np
import pytest

from arccm import load_spec, parse_spec, simulate, synthesize, verify
from arccm.errors import ArccmError, SpecError
from arccm.online.reference import SpecReference

from .conftest import EXAMPLE, run_cli
from .test_rigorous import TOY, quiet


def test_example_reference_matches_the_papers_closed_form():
    ref = SpecReference(load_spec(EXAMPLE))
    th, thd = np.array([0.3, 1.1, -0.2, 0.4]), np.array([0.5, 0.0, 0.0, 0.0])
    ref.reset({"x2": -0.3})
    t = 1.3
    x, u = ref.output(t, th, thd)
    s, c = np.sin(t), np.cos(t)
    x3 = c + th[0] * s
    ud = (-s + th[0] * c + thd[0] * s) - np.tanh(-0.3) + th[2] * x3 + th[3] * s * s
    np.testing.assert_allclose(x, [s, -0.3, x3])
    np.testing.assert_allclose(u, [ud])
    ref.advance(t, 1e-3, th)  # x2' = -x2 - theta2 x1^2, one RK4 step
    expected = -0.3 + 1e-3 * (0.3 - th[1] * s**2)
    assert ref.output(t + 1e-3, th, thd)[0][1] == pytest.approx(expected, abs=1e-6)


def toy_with_scenario():
    data = json.loads(json.dumps(TOY))
    data["reference"] = {"x1": "0.5*sin(t)", "x2": "0.5*cos(t) + a*0.5*sin(t)"}
    data["simulation"] = {
        "theta_true": {"a": 0.8, "b": 0.3},
        "x0_offset": [0.2, -0.2],
        "t_final": 2.0,
        "rate": 500,
        "schedule": [0.5, 1.5],
    }
    return data


def test_a_rigorous_toy_metric_simulates_from_its_spec(tmp_path):
    metric = synthesize(parse_spec(toy_with_scenario(), "toy"), progress=quiet).metric
    result = simulate(metric, progress=quiet)
    assert result.ok
    for run in result.runs.values():
        assert run.violations(run.EB2) == 0 and run.violations(run.EB3) == 0
    np.testing.assert_allclose(result.runs["adaptive"].theta_hat[-1], [0.8, 0.3])
    p = tmp_path / "toy.json"
    metric.save(p)
    res = run_cli("simulate", p, "--out", tmp_path / "o", "--no-figures")
    assert res.returncode == 0, res.stderr
    header = (tmp_path / "o" / "trajectory.csv").read_text().splitlines()[0].split(",")
    for col in ("x1", "x1_d", "x2_d", "u", "a_hat", "b_hat", "x1_frozen", "a_hat_frozen"):
        assert col in header, col


def test_a_plain_ccm_decays_at_twice_lam(tmp_path):
    data = {
        "name": "cubic",
        "states": ["x1", "x2"],
        "inputs": ["u"],
        "dynamics": {"x1": "-x1 - x1**3 + x2", "x2": "u"},
        "domain": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0]},
        "metric": {"degree": 2},
        "synthesis": {"lam": 0.5},
        "reference": {"x1": 0.0, "x2": "0.0"},
        "simulation": {"x0_offset": [0.3, -0.3], "t_final": 2.0, "rate": 400},
    }
    metric = synthesize(parse_spec(data, "cubic"), progress=quiet).metric
    run = simulate(metric, progress=quiet).runs["adaptive"]
    bound = run.E[0] * np.exp(-2 * metric.lam * run.t)
    assert np.all(run.E <= bound * (1 + 1e-3) + 1e-12)


@pytest.mark.parametrize(
    "change, needle",
    [
        (lambda d: d["reference"].update(x1="cos(t)"), "does not satisfy its row"),
        (lambda d: d["reference"].update(x1="sin(t) + q"), "uses 'q'"),
        (lambda d: d["reference"].update(z="0"), "'z' is not a declared state"),
        (lambda d: d["reference"].pop("x2"), "gives nothing for x2"),
        (lambda d: d["reference"].update(x2=0.0), "are not determined by the prescribed"),
        (lambda d: d["simulation"].update(theta_true={"a": 0.8}), "theta_true must give every"),
        (lambda d: d["simulation"].update(theta_true={"a": 9.0, "b": 0.0}), "must be a number in"),
        (lambda d: d["simulation"].update(x0_offset=[0.1]), "x0_offset must be a list of 2"),
        (lambda d: d["simulation"].update(estimator="magic"), "estimator"),
        (lambda d: d["simulation"].update(schedule=[2.0, 1.0]), "schedule"),
    ],
)
def test_bad_scenarios_are_one_line_errors(tmp_path, change, needle):
    data = toy_with_scenario()
    change(data)
    with pytest.raises(SpecError, match=None) as exc:
        parse_spec(data, "toy.toml")
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_cli_overrides_are_checked(packaged_metric, tmp_path):
    for args, needle in (
        (["--theta-true", "theta1=5"], "outside Theta"),
        (["--theta-true", "theta9=0.1"], "unknown ['theta9']"),
        (["--theta-true", "theta1"], "is not NAME=NUMBER"),
        (["--x0", "0", "0"], "x0 must be 3 finite numbers"),
        (["--reference-initial", "x1=0"], "no integrated state 'x1'"),
    ):
        res = run_cli("simulate", *args, "--out", tmp_path / "o", "--t-final", "0.05")
        assert res.returncode == 2 and needle in res.stderr, (args, res.stderr)
    with pytest.raises(ArccmError, match="theta_true"):
        simulate(packaged_metric, theta_true=[0.0, 1.0], t_final=0.01, progress=quiet)


def test_parameters_on_actuated_rows_only_get_a_finite_gamma_and_a_valid_bound():
    """With b acting only on the actuated row, the old γ = 0 would claim E ≤ E(0)e^{−2λt};
    a true b ≠ b̂ keeps E away from 0, so that bound fails — EB2 with the certified γ holds."""
    data = {
        "name": "matched",
        "states": ["x1", "x2"],
        "inputs": ["u"],
        "parameters": {"b": [-1.0, 1.0]},
        "dynamics": {"x1": "-x1 + x2", "x2": "-b*x1**2 + u"},
        "domain": {"x1": [-1.0, 1.0], "x2": [-1.5, 1.5]},
        "metric": {"degree": 2},
        "synthesis": {"lam": 0.5, "gamma_min": 0.05, "mode": "paper"},
        "reference": {"x1": "0.5*sin(t)", "x2": "0.5*cos(t) + 0.5*sin(t)"},
        "simulation": {
            "theta_true": {"b": 0.9},
            "x0_offset": [0.1, 0.0],
            "t_final": 4.0,
            "rate": 400,
            "estimator": "frozen",
        },
    }
    metric = synthesize(parse_spec(data, "matched"), progress=quiet).metric
    assert metric.gamma == pytest.approx(0.05, rel=1e-3)  # limited by gamma_min alone
    assert verify(metric, samples=3000).ok
    result = simulate(metric, progress=quiet)
    run = result.runs["frozen"]
    assert run.violations(run.EB2) == 0 and run.violations(run.EB3) == 0
    assert np.any(run.E > run.E[0] * np.exp(-2 * metric.lam * run.t) * 1.01)
