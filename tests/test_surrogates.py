"""Polynomial surrogates with rigorous remainder bounds, carried into C1.

Independent facts: the bounds hold against the true functions on a grid 50x finer than the
one they were computed on; ẋ1 = −x1 + ½ sin x1, ẋ2 = u has the closed-form best rate
λ* = min(1 − ½ cos x1) = ½ (at x1 = 0 C1 reads 2(λ − ½)W11 ≤ 0), which the synthesis
approaches from below by at most the remainder's effect; a coarse surrogate (large
remainder) must cost rate, which shows the remainder is in the certificate.
"""

import numpy as np
import pytest

from arccm import parse_spec, synthesize, verify
from arccm.errors import SpecError
from arccm.surrogates import build

from .conftest import run_cli


@pytest.mark.parametrize("function", ["sin", "cos", "exp"])
@pytest.mark.parametrize("interval", [(-1.5, 1.5), (-np.pi / 3, np.pi / 3), (0.2, 2.0)])
@pytest.mark.parametrize("degree", [2, 4, 7])
def test_remainder_bounds_hold_on_a_much_finer_grid(function, interval, degree):
    sur = build(function, "s", interval, degree=degree)
    s = np.linspace(*interval, 1_000_001)
    g, dg = {
        "sin": (np.sin, np.cos),
        "cos": (np.cos, lambda v: -np.sin(v)),
        "exp": (np.exp, np.exp),
    }[function]
    assert np.abs(g(s) - sur.evaluate(s)).max() <= sur.bound
    assert np.abs(dg(s) - sur.evaluate(s, derivative=True)).max() <= sur.derivative_bound
    # the polynomial sympy sees is the same polynomial
    import sympy

    x = sympy.Symbol("s")
    p = sympy.lambdify(x, sur.polynomial(x))
    np.testing.assert_allclose(p(s[::1000]), sur.evaluate(s[::1000]), atol=1e-10)


def test_tolerance_picks_the_smallest_degree():
    sur = build("sin", "phi", (-np.pi / 3, np.pi / 3), tolerance=1e-6)
    assert max(sur.bound, sur.derivative_bound) <= 1e-6
    lower = build("sin", "phi", (-np.pi / 3, np.pi / 3), degree=sur.degree - 1)
    assert max(lower.bound, lower.derivative_bound) > 1e-6


def sine_spec(degree):
    return parse_spec(
        {
            "name": "sine",
            "states": ["x1", "x2"],
            "inputs": ["u"],
            "dynamics": {"x1": "-x1 + 0.5*sin(x1)", "x2": "u"},
            "domain": {"x1": [-1.5, 1.5], "x2": [-1.0, 1.0]},
            "metric": {"degree": 2, "surrogate_degree": degree},
            "synthesis": {"lam": [0.2, 0.8], "bisection_steps": 8},
        },
        "sine",
    )


def test_true_trigonometric_dynamics_are_certified_up_to_the_closed_form_rate():
    metric, _ = synthesize(sine_spec(5), progress=lambda s: None)
    sur = metric.record["surrogates"][0]
    assert (sur["function"], sur["state"], sur["degree"]) == ("sin", "x1", 5)
    resolution = 0.6 / 2**8
    assert 0.5 - 0.5 * sur["derivative_bound"] - resolution - 1e-3 <= metric.lam <= 0.5
    report = verify(metric, samples=20000)  # the true sin, not the surrogate
    assert report.ok and report.realised_lam >= metric.lam


def test_a_coarse_surrogate_costs_rate_because_its_remainder_is_certified():
    fine, _ = synthesize(sine_spec(5), progress=lambda s: None)
    coarse, _ = synthesize(sine_spec(1), progress=lambda s: None)
    eps = coarse.record["surrogates"][0]["derivative_bound"]
    assert eps > 0.05
    assert coarse.lam < fine.lam - 0.25 * eps  # ½·ε of the rate is lost at x1 = 0
    assert verify(coarse, samples=5000).ok


@pytest.mark.parametrize(
    "term, needle",
    [
        ("tanh(x1)", "has no surrogate"),
        ("sin(x1*x1)", "of a single state"),
        ("x1**(1/2)", "no surrogate"),
    ],
)
def test_unsupported_terms_in_unactuated_rows(tmp_path, term, needle):
    spec = tmp_path / "s.toml"
    spec.write_text(
        'name = "s"\nstates = ["x1", "x2"]\ninputs = ["u"]\n'
        f'[dynamics]\nx1 = "-x1 + 0.1*{term}"\nx2 = "u"\n'
        "[domain]\nx1 = [0.5, 1.5]\nx2 = [-1.0, 1.0]\n"
    )
    res = run_cli("synthesize", spec, "-o", tmp_path / "m.json")
    assert res.returncode == 2 and needle in res.stderr and "Traceback" not in res.stderr
    with pytest.raises(SpecError):
        from arccm import load_spec

        load_spec(spec)
