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
    for obj in (toy_metric, sim, sim["adaptive"], report):
        assert len(repr(obj)) < 240 and "\n" not in repr(obj)
    for obj in (toy_metric, sim, report):
        assert obj._repr_html_().startswith("<table>")
    assert "max E / EB2" in sim._repr_html_()


def test_records_are_one_row_per_run_and_step(toy_metric):
    import arccm

    sim = arccm.simulate(toy_metric, t_final=0.05, rate=100, verbose=False)
    run = sim["adaptive"]
    cols = run.to_dict()
    assert {"t", "E", "EB2", "x1", "x1_d", "u", "a_hat"} <= set(cols)
    assert all(len(v) == run.t.size for v in cols.values())
    records = sim.to_records()
    assert len(records) == 2 * run.t.size and records[0]["run"] == "adaptive"
    assert np.isclose(records[3]["E"], run.E[3]) and records[-1]["run"] == "frozen"
