"""A short adaptive run obeys EB2/EB3; outputs and bad input of ``arccm simulate``."""

import csv
import json

import numpy as np
import pytest

from arccm import simulate

from .conftest import run_cli
from .test_controller import constant_metric

THETA_STAR = [-0.3, 0.8, -0.25, -0.75]  # the example spec's [simulation] theta_true


@pytest.fixture(scope="module")
def short_run(packaged_metric):
    return simulate(
        packaged_metric,
        t_final=2.0,
        rate=500,
        adapt_start=0.5,
        adapt_end=1.5,
        progress=lambda s: None,
    )


def test_short_adaptive_run_stays_under_eb2_and_eb3(short_run):
    for name, run in short_run.runs.items():
        assert run.violations(run.EB2) == 0, name
        assert run.violations(run.EB3) == 0, name
        assert run.fallbacks == 0
        assert np.median(run.residual) < 1e-4
    a = short_run.runs["adaptive"]
    np.testing.assert_allclose(a.theta_hat[-1], THETA_STAR)
    # during adaptation ρ = 2λ − μ Σ|θ̂̇_metric|, with |θ̂̇| = |θ* − mid| per second here
    m = short_run.metric
    k = np.searchsorted(a.t, 1.0)
    assert a.rho[k] == pytest.approx(2 * m.lam - m.mu * (0.3 + 0.2))
    assert short_run.ok


def test_initial_energy_lies_between_independent_bounds(short_run):
    run = short_run.runs["adaptive"]
    m = short_run.metric
    dx = run.x[0] - run.x_d[0]
    s = np.linspace(0.0, 1.0, 2001)
    M = m.M(run.x_d[0] + s[:, None] * dx, run.theta_hat[0])
    line = np.trapezoid(np.einsum("i,sij,j->s", dx, M, dx), s)
    assert run.E[0] <= line * (1 + 1e-6)  # a geodesic is no longer than the straight line
    assert run.E[0] >= dx @ dx / m.w_hi  # M ⪰ I / w_hi


def test_cli_writes_every_output(tmp_path):
    res = run_cli("simulate", "--out", tmp_path, "--t-final", "1.0", "--rate", "200")
    assert res.returncode == 0, res.stderr
    for f in ("energy.png", "energy.pdf", "states.png", "trajectory.csv", "summary.json"):
        assert (tmp_path / f).stat().st_size > 0, f
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in (
        "lam",
        "mu",
        "gamma",
        "wall_s",
        "geodesic_ms_median",
        "geodesic_ms_p99",
        "geodesic_fallbacks",
        "max_E_over_EB2",
        "max_E_over_EB3",
        "final_energy",
        "settings",
    ):
        assert key in summary, key
    assert set(summary["max_E_over_EB2"]) == {"adaptive", "frozen"}
    with open(tmp_path / "trajectory.csv") as fh:
        header = next(csv.reader(fh))
    needed = (
        "t E_adaptive E_frozen EB2_adaptive EB2_frozen EB3_adaptive EB3_frozen rho_adaptive "
        "EB_online_adaptive x1 x2 x3 x1_d x2_d x3_d u theta1_hat theta4_hat x1_frozen u_frozen"
    ).split()
    assert set(needed) <= set(header)
    assert not {"x1d", "theta_hat_1", "EB_online"} & set(header)  # one naming scheme
    assert "max E / EB2" in res.stdout


def test_bad_inputs_exit_2_with_one_line(tmp_path, packaged_metric):
    cases = {}
    cases["missing"] = [tmp_path / "none.json"]
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    cases["corrupted"] = [bad]
    other = tmp_path / "other.json"
    constant_metric(np.eye(2)).save(other)
    cases["other system"] = [other]
    cases["outside"] = ["--x0", "5", "0", "0"]
    expect = {
        "missing": "metric file not found",
        "corrupted": "corrupted",
        "other system": "the spec has no [reference]",
        "outside": "outside the certified domain",
    }
    for key, args in cases.items():
        res = run_cli("simulate", *args, "--out", tmp_path / "o", "--t-final", "0.1")
        assert res.returncode == 2, (key, res.stderr)
        lines = res.stderr.strip().splitlines()
        assert expect[key] in lines[-1] and "Traceback" not in res.stderr, key


def test_summary_reports_the_gain_cost_and_the_mode(short_run):
    s = short_run.summary()
    assert s["mode"] == short_run.metric.mode == "rigorous"
    assert s["matched_damping"] == short_run.metric.matched_damping
    for name, run in short_run.runs.items():
        assert s[name]["peak_abs_u"] == pytest.approx(np.abs(run.u).max())
        assert 0 < s[name]["rms_u"] <= s[name]["peak_abs_u"]
        assert s[name]["steps_outside_estimation_error"] == 0


def test_rigorous_metric_refuses_an_estimate_outside_its_estimation_error(packaged_metric):
    from arccm.errors import ArccmError
    from arccm.metric.contraction import ContractionMetric

    data = packaged_metric.to_dict()
    data["estimation_error"] = {"theta3": 0.01}  # |midpoint − θ*3| = 0.325
    metric = ContractionMetric.from_dict(data)
    assert metric.estimation_error["theta3"] == 0.01
    with pytest.raises(ArccmError, match="exceeds the estimation error"):
        simulate(metric, t_final=0.1, progress=lambda s: None, uncertified=True)


def test_the_controller_is_chosen_by_flag_or_spec_and_recorded(toy_metric_file, tmp_path):
    r = run_cli("simulate", toy_metric_file, "--controller", "min-norm", "--out", tmp_path / "a")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["settings"]["controller"] == summary["adaptive"]["controller"] == "min-norm"
    assert summary["adaptive"]["nominal_decrease_violations"] == 0
    header = (tmp_path / "a" / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert "decrease_adaptive" in header
    r = run_cli("simulate", toy_metric_file, "--controller", "pid", "--out", tmp_path / "b")
    assert r.returncode == 2 and "invalid choice: 'pid'" in r.stderr
    assert not (tmp_path / "b").exists()


def test_a_spec_controller_that_does_not_exist_is_named(tmp_path):
    import tomllib

    from arccm import parse_spec
    from arccm.errors import SpecError

    from .conftest import TOY_SPEC

    data = tomllib.loads(TOY_SPEC)
    data["simulation"]["controller"] = "lqr"
    with pytest.raises(SpecError, match=r"\[simulation\].*controller = 'lqr' is not one of"):
        parse_spec(data, "toy.toml")


def test_simulate_and_campaign_files_share_one_column_rule(short_run):
    """A one-run file (a campaign's run_<i>.csv) names each column as the two-run
    trajectory.csv does, without the run suffix; every value is the run's own."""
    from arccm.simulation.outputs import trajectory_columns
    from arccm.simulation.results import SimulationResult

    both = trajectory_columns(short_run)
    run = short_run.runs["adaptive"]
    one = trajectory_columns(SimulationResult({"adaptive": run}, short_run.metric))
    assert list(one)[:5] == ["t", "E", "EB2", "EB3", "EB_online"]
    for name, values in one.items():
        twin = (
            name
            if name in both and name not in ("E", "EB2", "EB3", "rho", "decrease")
            else (f"{name}_adaptive")
        )
        assert np.array_equal(both[twin], values, equal_nan=True), name
    assert np.array_equal(both["E_frozen"], short_run.runs["frozen"].E)


def test_the_backend_defaults_to_compiled_only_where_a_compiler_exists(monkeypatch):
    """Without a C compiler the default is python and asking for compiled is a clear error."""
    import arccm.codegen.compiled as compiled
    from arccm.errors import ArccmError
    from arccm.online.geodesic import GeodesicSolver
    from arccm.simulation.options import resolve_backend

    monkeypatch.setattr(compiled, "compiler", lambda: None)
    assert resolve_backend(None) == "python"
    with pytest.raises(ArccmError, match="needs a C compiler"):
        resolve_backend("compiled")
    monkeypatch.setattr(compiled, "compiler", lambda: "cc")
    assert resolve_backend(None) == "compiled"
    assert resolve_backend(None, type("Mine", (GeodesicSolver,), {})) == "python"
    with pytest.raises(ArccmError, match="not one of"):
        resolve_backend("fortran")
