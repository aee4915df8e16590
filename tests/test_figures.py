"""The figures show what the run has: a plain CCM one column and no estimates, the schedule
window only where it lies inside the run, a bound the two runs share drawn once, titles that
do not claim what the run does not show."""

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

CCM_SPEC = {
    "name": "cubic",
    "states": ["x1", "x2"],
    "inputs": ["u"],
    "dynamics": {"x1": "-x1 + x2", "x2": "u"},
    "domain": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0]},
    "metric": {"degree": 2},
    "synthesis": {"lam": 0.5, "objective": "condition"},
    "reference": {"x1": 0.0, "x2": "0.2*sin(t)"},
    "simulation": {"x0_offset": [0.1, -0.1], "t_final": 0.5, "rate": 100},
}


@pytest.fixture(autouse=True)
def _close_figures():
    """Every figure a test draws is closed after it (pyplot keeps them otherwise)."""
    import matplotlib.pyplot as plt

    yield
    plt.close("all")


@pytest.fixture(scope="module")
def ccm_result():
    import arccm

    metric = arccm.synthesize(arccm.parse_spec(CCM_SPEC), verbose=False).metric
    return arccm.simulate(metric, verbose=False)


def _lines(fig):
    return [ln for ax in fig.axes for ln in ax.get_lines()]


def _labels(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()] if ax.get_legend() else []


def test_a_plain_ccm_draws_one_run_and_no_estimates(ccm_result, tmp_path):
    figs = ccm_result.plot()
    assert figs.estimates is None
    spec = ccm_result.metric.spec
    assert len(figs.states.axes) == spec.n + spec.m  # one column, not "with / without"
    assert all("adaptation" not in ax.get_title() for ax in figs.states.axes)
    # no estimator, so no adaptation window, though this run outlasts the default [3, 7] s
    import arccm

    longer = arccm.simulate(ccm_result.metric, t_final=4.0, verbose=False)
    assert "adaptation_window" not in longer.settings
    drawn = longer.plot()
    assert not [
        ln for ln in _lines(drawn.states) + _lines(drawn.energy) if ln.get_color() == "tab:green"
    ]
    from arccm.simulation.outputs import write_outputs

    out = tmp_path / "out"
    out.mkdir()
    (out / "estimates.png").write_bytes(b"stale")  # from an earlier run of another system
    written = write_outputs(ccm_result, out)
    assert "estimates.png" not in written and not (out / "estimates.png").exists()
    assert (out / "states.png").stat().st_size > 1000


def test_a_plain_ccm_runs_once_and_its_table_names_no_adaptation(ccm_result):
    """Without parameters the frozen run would be the same run: one run, and the table has
    no μ, γ, c or final |θ̂ − θ*| (they would read 0, 0, 1, 0)."""
    from arccm.simulation.outputs import format_table

    assert list(ccm_result.runs) == ["adaptive"]
    table = format_table(ccm_result.summary())
    assert "gamma" not in table and "mu =" not in table and "theta_hat" not in table
    assert table.splitlines()[1].split() == ["run"] and "max E / EB2" in table


def test_the_schedule_window_is_drawn_only_inside_the_run(toy_metric):
    import arccm

    short = arccm.simulate(toy_metric, t_final=1.0, rate=100, estimator="schedule", verbose=False)
    figs = short.plot()
    green = [ln for ln in _lines(figs.states) if ln.get_color() == "tab:green"]
    assert not green  # [3, 7] s lies past t_final = 1 s
    assert figs.states.axes[0].get_xlim()[1] == pytest.approx(1.0)
    long = arccm.simulate(toy_metric, t_final=4.0, rate=50, estimator="schedule", verbose=False)
    energy = long.plot().energy
    green = [ln for ln in _lines(energy) if ln.get_color() == "tab:green"]
    assert len(green) == 1 and np.allclose(green[0].get_xdata(), 3.0)  # 7 s is past 4 s
    assert "adaptation window" in _labels(energy.axes[0])


def test_a_bound_both_runs_share_is_drawn_once_and_titles_are_honest(toy_metric):
    import arccm

    seen = set()
    for estimator in ("frozen", "gradient"):  # the runs equal, then not
        sim = arccm.simulate(toy_metric, t_final=0.5, rate=100, estimator=estimator, verbose=False)
        run_a, run_f = sim.runs["adaptive"], sim.runs["frozen"]
        energy = sim.plot().energy
        labels = _labels(energy.axes[0])
        for series in ("EB2", "EB3"):
            same = np.allclose(getattr(run_a, series), getattr(run_f, series), rtol=1e-6)
            seen.add(same)
            assert labels.count(f"{series}, both runs") == int(same)
            assert (f"{series}, with adaptation" in labels) == (not same)
        online = any(s.startswith("EB_online") for s in labels)
        assert online == (not np.allclose(run_a.EB_online, run_a.EB3, rtol=1e-6))
        title = energy.axes[0].get_title()
        assert "λ = " in title and "lam" not in title
        kept = run_f.E[-1] > 1.01 * run_a.E[-1]
        assert ("keeps E > 0" in energy.axes[1].get_title()) == kept
    assert seen == {True, False}  # both branches drawn
