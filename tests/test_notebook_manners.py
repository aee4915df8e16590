"""Notebook manners: progress through the ``arccm`` logger and a bar, silenced by
verbose=False; short reprs, HTML tables, and records that pandas can take."""

import logging

import numpy as np


def test_verbose_false_is_silent_and_the_lines_go_to_the_logger(toy_metric, capsys, caplog):
    arccm = __import__("arccm")
    arccm.simulate(toy_metric, t_final=0.02, rate=100, verbose=False)
    assert capsys.readouterr().err == ""
    with caplog.at_level(logging.INFO, logger="arccm"):
        arccm.simulate(toy_metric, t_final=0.02, rate=100, verbose=True)
    assert any(r.name == "arccm" and "arccm simulate" in r.getMessage() for r in caplog.records)


def test_a_warning_reaches_the_logger_even_when_quiet(toy_metric, caplog):
    import arccm

    x0 = [1.5, 0.0]  # outside X = [-1, 1]^2
    with caplog.at_level(logging.WARNING, logger="arccm"):
        arccm.simulate(toy_metric, t_final=0.02, rate=100, x0=x0, check_domain=False, verbose=False)
    assert any(r.levelno == logging.WARNING and "outside" in r.getMessage() for r in caplog.records)


def test_results_print_short_and_show_as_tables(toy_metric):
    import arccm

    sim = arccm.simulate(toy_metric, t_final=0.05, rate=100, verbose=False)
    report = arccm.verify(toy_metric, samples=500)
    for obj in (toy_metric, sim, sim.runs["adaptive"], report):
        assert len(repr(obj)) < 240 and "\n" not in repr(obj)
    for obj in (toy_metric, sim, report):
        assert obj._repr_html_().startswith("<table>")
    assert "max E / EB2" in sim._repr_html_()


def test_records_are_one_row_per_run_and_step(toy_metric):
    import arccm

    sim = arccm.simulate(toy_metric, t_final=0.05, rate=100, verbose=False)
    run = sim.runs["adaptive"]
    cols = run.to_dict()
    assert {"t", "E", "EB2", "x1", "x1_d", "u", "a_hat"} <= set(cols)
    assert all(len(v) == run.t.size for v in cols.values())
    records = sim.to_records()
    assert len(records) == 2 * run.t.size and records[0]["run"] == "adaptive"
    assert np.isclose(records[3]["E"], run.E[3]) and records[-1]["run"] == "frozen"


def test_every_result_has_ok_to_dict_and_to_pandas(toy_metric):
    import tomllib

    import arccm

    from .conftest import TOY_SPEC

    result = arccm.synthesize(arccm.parse_spec(tomllib.loads(TOY_SPEC), "toy"), verbose=False)
    assert isinstance(result, arccm.SynthesisResult)
    assert isinstance(result.metric, arccm.ContractionMetric) and result.ok
    report = arccm.verify(result.metric, samples=300)
    sim = arccm.simulate(toy_metric, t_final=0.05, rate=100, verbose=False)
    run = sim.runs["adaptive"]
    for obj in (result, report, sim, run):
        assert isinstance(obj.ok, bool) and isinstance(obj.to_dict(), dict)
    frames = {
        "synthesis": (result.to_pandas(), len(result.search)),
        "verify": (report.to_pandas(), len(report.conditions)),
        "simulate": (sim.to_pandas(), 2 * run.t.size),
        "run": (run.to_pandas(), run.t.size),
    }
    for name, (frame, rows) in frames.items():
        assert len(frame) == rows, name
    assert list(frames["run"][0].columns) == list(run.to_dict())
    assert np.allclose(frames["run"][0]["E"], run.E)
    assert list(frames["verify"][0]["name"]) == [c.name for c in report.conditions]
    assert frames["synthesis"][0]["accepted"].iloc[-1]


def test_the_old_shapes_warn_once_with_the_new_one(toy_metric, monkeypatch):
    import warnings

    import pytest

    import arccm
    from arccm import deprecation

    monkeypatch.setattr(deprecation, "_warned", set())
    sim = arccm.simulate(toy_metric, t_final=0.02, rate=100, verbose=False)
    with pytest.warns(FutureWarning, match=r'runs\["<run>"\]'):
        assert sim["adaptive"] is sim.runs["adaptive"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sim["frozen"]  # once only: no second warning
    with pytest.warns(FutureWarning, match=r"runs=\.\.\."):
        old = arccm.simulate(
            toy_metric, t_final=0.02, rate=100, controllers=("frozen",), verbose=False
        )
    assert list(old.runs) == ["frozen"]
    # x2d0 is reference_initial={"x2": ...}; the toy's x2 is prescribed, not integrated
    with (
        pytest.warns(FutureWarning, match="reference_initial"),
        pytest.raises(arccm.errors.ArccmError, match="no integrated state 'x2'"),
    ):
        arccm.simulate(toy_metric, t_final=0.02, rate=100, x2d0=0.1, verbose=False)
    result = arccm.SynthesisResult(lam=0.5, mu=0.0, gamma=1.0, damping=0.0, status="optimal")
    result.metric = toy_metric
    with pytest.warns(FutureWarning, match="result.metric"):
        metric, same = result
    assert metric is toy_metric and same is result


def test_to_pandas_without_pandas_names_the_fix(monkeypatch):
    import sys

    import pytest

    from arccm.display import data_frame

    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match="pip install pandas"):
        data_frame([{"a": 1}])


def test_the_run_options_are_spelled_once(toy_metric):
    """simulate's keywords, its documented parameters and the RunOptions fields are one list;
    an unknown keyword names the options; RunOptions is frozen."""
    import dataclasses
    import inspect

    import pytest

    import arccm
    from arccm.simulation import run_options

    from .test_docstrings import documented_parameters

    public = [f.name for f in run_options.public()]
    keywords = list(inspect.signature(arccm.simulate).parameters)
    assert keywords == ["metric", *public, "controllers", "x2d0"]
    assert set(keywords) <= documented_parameters(inspect.getdoc(arccm.simulate))
    assert "checked" not in keywords  # internal: a campaign's, not a user's
    with pytest.raises(TypeError, match="unexpected keyword argument 'tfinal'.*t_final"):
        arccm.simulate(toy_metric, tfinal=1.0)
    options = arccm.RunOptions(t_final=0.02, rate=100, verbose=False)
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.t_final = 1.0
    filled = options.filled(toy_metric.spec)
    assert options.runs is None and filled.runs == ("adaptive", "frozen")
    assert filled.window == tuple(toy_metric.spec.simulation.schedule)
