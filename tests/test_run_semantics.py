"""What a run's ``ok`` means: every bound held *and* every step was certified — a run that
left X or whose geodesic fell back to the straight line is not ok, and says why; a run stops
on divergence only (Diverged, a singular W), any other exception in the loop propagates."""

import pytest

from .conftest import run_cli


def test_a_run_that_leaves_x_is_not_ok_and_says_why(toy_metric):
    import arccm

    x0 = [1.5, 0.0]  # outside X = [-1, 1]^2, on a contracting system: every bound holds
    sim = arccm.simulate(
        toy_metric, t_final=0.05, rate=200, x0=x0, check_domain=False, verbose=False
    )
    run = sim.runs["adaptive"]
    assert run.left_domain > 0
    assert run.bounds_held and not run.ok and not sim.ok
    assert any("left X" in f for f in run.failures())
    inside = arccm.simulate(toy_metric, t_final=0.05, rate=200, verbose=False).runs["adaptive"]
    assert inside.ok and inside.failures() == [] and inside.left_domain == 0


def test_a_geodesic_fallback_makes_a_run_not_ok(toy_metric, monkeypatch):
    """A solver that always falls back: the bounds may still hold (the line is admissible),
    but the step is not the certified controller's."""
    import arccm
    from arccm.online import geodesic

    original = geodesic.GeodesicSolver.solve

    def always_fallback(self, metric, x_d, x, warm=True):
        geo = original(self, metric, x_d, x, warm)
        geo.fallback = True
        return geo

    monkeypatch.setattr(geodesic.GeodesicSolver, "solve", always_fallback)
    run = arccm.simulate(toy_metric, t_final=0.02, rate=200, verbose=False, backend="python").runs[
        "adaptive"
    ]
    assert run.fallbacks == run.t.size and not run.ok
    assert any("fell back" in f for f in run.failures())


def test_a_bug_in_the_loop_propagates_instead_of_ending_the_run_quietly(toy_metric, monkeypatch):
    """A shape bug in an estimator (ValueError) is not a divergence: it must reach the user."""
    import arccm
    from arccm.online import estimators

    def broken(self, *args, **kwargs):
        raise ValueError("operands could not be broadcast together with shapes (2,) (3,)")

    monkeypatch.setattr(estimators.Schedule, "step", broken)
    with pytest.raises(ValueError, match="broadcast"):
        arccm.simulate(toy_metric, t_final=0.02, rate=200, verbose=False, backend="python")


def test_a_diverging_run_names_its_cause(toy_metric_file, tmp_path):
    res = run_cli(
        "simulate",
        toy_metric_file,
        "--out",
        tmp_path / "o",
        "--no-figures",
        "--reference-initial",
        "x1=1e308",
        "--no-domain-check",
        "--backend",
        "python",
    )
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert "became non-finite" in res.stdout + res.stderr
    assert "the run failed" in res.stderr


def test_a_campaign_records_a_run_outside_x_as_uncertified():
    from arccm.simulation.campaign import _status

    class Fake:
        def __init__(self, ok, held):
            self.ok, self.bounds_held = ok, held

    assert _status(Fake(True, True)) == "ok"
    assert _status(Fake(False, True)) == "uncertified"
    assert _status(Fake(False, False)) == "bound_exceeded"


def test_a_grid_metric_is_verified_where_it_is_claimed_and_reported_elsewhere(monkeypatch):
    """A metric synthesised on a θ-grid claims its conditions at the grid points only:
    verify's claimed rows see θ only there (random and corner points), the rows 'off the
    grid' sample Θ uniformly and are reported, never claimed."""
    import tomllib

    import numpy as np

    from arccm import parse_spec, synthesize, verify
    from arccm.metric import verify as verify_module

    from .conftest import TOY_SPEC

    spec = parse_spec(tomllib.loads(TOY_SPEC), "toy.toml")
    metric = synthesize(spec, parameters_as="grid", grid=3, progress=lambda s: None).metric
    assert metric.record["grid"]["parameters_as"] == "grid"
    seen = []
    original = verify_module._Checker.__call__

    def spy(self, x, th, vth, w=None):
        seen.append((id(self), th.copy()))
        return original(self, x, th, vth, w)

    monkeypatch.setattr(verify_module._Checker, "__call__", spy)
    report = verify(metric, samples=3000)
    first = seen[0][0]
    claimed = np.vstack([th for who, th in seen if who == first])
    others = np.vstack([th for who, th in seen if who != first])
    assert np.all(np.isin(np.round(claimed[:, 0], 12), [0.0, 0.5, 1.0]))
    assert not np.all(np.isin(np.round(others[:, 0], 12), [0.0, 0.5, 1.0]))
    names = [c.name for c in report.conditions]
    assert "C1 off the grid" in names
    assert all(not c.claimed for c in report.conditions if c.name.endswith("off the grid"))
    assert any("grid points" in note for note in report.notes)
    assert report.ok  # the claim (at the grid points) holds


def test_a_schedule_window_past_t_final_is_warned_about(toy_metric):
    """The schedule estimator's window (default [3, 7] s) beyond a 0.05 s run: θ̂ cannot move,
    and the run says so."""
    import arccm

    lines = []
    sim = arccm.simulate(
        toy_metric, t_final=0.05, rate=200, estimator="schedule", progress=lines.append
    )
    assert any("schedule estimator adapts on [3, 7] s" in line for line in lines)
    assert (sim.runs["adaptive"].theta_hat == sim.runs["adaptive"].theta_hat[0]).all()
    lines.clear()
    arccm.simulate(toy_metric, t_final=0.05, rate=200, estimator="gradient", progress=lines.append)
    assert not any("schedule estimator" in line for line in lines)
