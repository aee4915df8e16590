"""The plug-in tables (arccm.registry) are the one list of names: the spec checks, the CLI and
the simulation all read them, and a new plug-in is its code plus one entry."""

import inspect

import numpy as np
import pytest

from arccm import simulate
from arccm.cli.parser import build_parser
from arccm.errors import ArccmError
from arccm.registry import CONTROLLERS, ESTIMATORS, MODES, SOLVERS, Option, Plugin


class Halfway:
    """θ̂ fixed halfway between the midpoint of Θ and θ* (a user's own estimator)."""

    def __init__(self, value, a_priori_error):
        self.value, self.a_priori_error = np.asarray(value, dtype=float), a_priori_error

    @classmethod
    def from_run(cls, run, weight):
        value = (1 - weight) * run.theta0 + weight * run.theta_true
        return cls(value, run.half_width_norm)

    def estimate(self):
        return self.value.copy(), np.zeros_like(self.value)

    def step(self, t, h, x=None, u=None):
        pass

    def rate_bound(self, indices):
        return 0.0


@pytest.mark.parametrize("registry", [MODES, SOLVERS, ESTIMATORS, CONTROLLERS])
def test_every_entry_names_code_that_exists(registry):
    for name in registry.names(public_only=False):
        assert callable(registry[name].load()), name


def test_estimator_options_are_the_parameters_of_from_run():
    """The registry's option list and each class's from_run cannot drift apart."""
    for name in ESTIMATORS:
        params = list(inspect.signature(ESTIMATORS[name].load().from_run).parameters)[1:]
        assert params == [o.name for o in ESTIMATORS[name].options], name


def _choices(cmd, flag):
    sub = build_parser()._subparsers._group_actions[0].choices
    return next(a.choices for a in sub[cmd]._actions if flag in a.option_strings)


def test_the_cli_offers_exactly_the_registered_names():
    assert _choices("simulate", "--estimator") == ESTIMATORS.names()
    assert _choices("campaign", "--controller") == CONTROLLERS.names()
    assert _choices("synthesize", "--mode") == MODES.names()
    assert _choices("synthesize", "--solver") == SOLVERS.names() == ["clarabel", "scs"]


def test_an_unknown_name_is_an_error_that_lists_the_choices():
    with pytest.raises(ArccmError, match=r"estimator 'kalman' is not one of \['schedule'"):
        ESTIMATORS.get("kalman")


def test_a_registered_estimator_runs_from_the_spec_and_the_api(toy_metric):
    """One entry makes a user's estimator a name the spec, the API and the CLI accept."""
    ESTIMATORS.add(
        Plugin(
            "halfway",
            f"{__name__}:Halfway",
            "halfway to theta*",
            options=(Option("weight", 0.5, "how far towards theta*"),),
        )
    )
    try:
        result = simulate(
            toy_metric,
            estimator="halfway",
            estimator_options={"weight": 0.25},
            t_final=0.05,
            rate=100,
            runs=("adaptive",),
            progress=lambda s: None,
        )
        run = result.runs["adaptive"]
        expected = 0.75 * np.array(result.settings["theta_hat0"]) + 0.25 * result.theta_true
        assert run.estimator == "Halfway" and np.allclose(run.theta_hat[-1], expected)
        with pytest.raises(ArccmError, match="unknown \\['gain'\\]"):
            simulate(toy_metric, estimator="halfway", estimator_options={"gain": 1.0})
        assert "halfway" in _choices("simulate", "--estimator")
    finally:
        ESTIMATORS.remove("halfway")
    assert "halfway" not in ESTIMATORS
