"""Polynomial surrogates with rigorous remainder bounds, carried into C1.

Independent facts: the bounds hold against the true functions on a grid 50x finer than the
one they were computed on; ẋ1 = −x1 + ½ sin x1, ẋ2 = u has the closed-form best rate
λ* = min(1 − ½ cos x1) = ½ (at x1 = 0 C1 reads 2(λ − ½)W11 ≤ 0), which the synthesis
approaches from below by at most the remainder's effect; a coarse surrogate (large
remainder) must cost rate, which shows the remainder is in the certificate. At an
equilibrium x* of a scalar unactuated row C1 reads 2(λ + ∂f/∂x1(x*))W11 ≤ 0, a cap on λ
for any function (tan, tanh, log, sqrt). Dominated remainders are sound (verify on the
true functions) and at most as good as the exact vertices.
"""

import json

import numpy as np
import pytest
import sympy

from arccm import parse_spec, synthesize, verify
from arccm.model.surrogates import build, find
from arccm.synthesis import formulation

from .conftest import run_cli

X = sympy.Symbol("s")
TERMS = {
    "sin": (sympy.sin(X), [(-1.5, 1.5), (-np.pi / 3, np.pi / 3), (0.2, 2.0)]),
    "cos": (sympy.cos(X), [(-1.5, 1.5), (0.2, 2.0)]),
    "exp": (sympy.exp(X), [(-1.5, 1.5), (0.2, 2.0)]),
    "tan": (sympy.tan(X), [(-1.2, 1.2), (2.0, 4.0)]),
    "tanh": (sympy.tanh(X), [(-2.0, 2.0)]),
    "sqrt": (sympy.sqrt(X + 2), [(-1.0, 1.0)]),
    "log": (sympy.log(X), [(0.2, 2.0)]),
    "pow": (1 / (1 + X**2), [(-2.0, 2.0)]),
    "nested": (sympy.exp(sympy.sin(X)), [(-2.0, 2.0)]),
    "asin": (sympy.asin(X), [(-0.8, 0.8)]),
}


@pytest.mark.parametrize("name, interval", [(k, iv) for k, (_, ivs) in TERMS.items() for iv in ivs])
@pytest.mark.parametrize("degree", [2, 4, 7])
def test_remainder_bounds_hold_on_a_much_finer_grid(name, interval, degree):
    term = TERMS[name][0]
    sur = build(term, "s", interval, degree=degree)
    s = np.linspace(*interval, 1_000_001)
    g, dg = sympy.lambdify(X, term), sympy.lambdify(X, sympy.diff(term, X))
    assert np.abs(g(s) - sur.evaluate(s)).max() <= sur.bound
    assert np.abs(dg(s) - sur.evaluate(s, derivative=True)).max() <= sur.derivative_bound
    # the polynomial sympy sees is the same polynomial
    p = sympy.lambdify(X, sur.polynomial(X))
    np.testing.assert_allclose(p(s[::1000]), sur.evaluate(s[::1000]), atol=1e-10)


def test_a_pole_inside_the_interval_is_refused():
    with pytest.raises(ValueError, match="pole of tan"):
        build(sympy.tan(2 * X), "s", (0.5, 1.5), degree=4)
    with pytest.raises(ValueError, match="leaves its domain"):
        build(sympy.sqrt(X), "s", (-0.5, 1.0), degree=4)


def test_find_takes_maximal_terms_of_one_state():
    x1, x2 = sympy.symbols("x1 x2")
    e = x1 * sympy.sin(x2) * sympy.cos(x2) + sympy.exp(sympy.sin(x1)) + 1 / (1 + x1**2)
    found = find([e], ["x1", "x2"])
    assert {str(t) for t, _ in found} == {"sin(x2)", "cos(x2)", "exp(sin(x1))", "1/(x1**2 + 1)"}
    with pytest.raises(ValueError, match="single state"):
        find([sympy.sin(x1 * x2)], ["x1", "x2"])


def test_a_term_inside_another_is_replaced_only_as_itself():
    """cos x1 and 1/(6 cos x1 + 10) in one row: each gets its own surrogate, in either order,
    and the result is polynomial in x1 and the remainders (the acrobot's row in z had both)."""
    from arccm.model.surrogates import substitute

    x1 = sympy.Symbol("x1")
    row = sympy.Matrix([0.2 * sympy.cos(x1) + 1 / (6 * sympy.cos(x1) + 10)])
    surs = [build(term, state, (-1.0, 1.0)) for term, state in find(list(row), ["x1"])]
    assert len(surs) == 2
    for order in (surs, surs[::-1]):
        F, A = substitute(row, order, ["x1"])
        for e in (F[0], A[0]):
            assert sympy.Poly(e, x1, *(e.free_symbols - {x1}))  # polynomial in every symbol


def test_tolerance_picks_the_smallest_degree():
    phi = sympy.Symbol("phi")
    sur = build(sympy.sin(phi), "phi", (-np.pi / 3, np.pi / 3), tolerance=1e-6)
    assert max(sur.bound, sur.derivative_bound) <= 1e-6
    lower = build(sympy.sin(phi), "phi", (-np.pi / 3, np.pi / 3), degree=sur.degree - 1)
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
    metric = synthesize(sine_spec(5), progress=lambda s: None).metric
    sur = metric.record["surrogates"][0]
    assert (sur["function"], sur["state"], sur["degree"]) == ("sin", "x1", 5)
    resolution = 0.6 / 2**8
    assert 0.5 - 0.5 * sur["derivative_bound"] - resolution - 1e-3 <= metric.lam <= 0.5
    report = verify(metric, samples=20000)  # the true sin, not the surrogate
    assert report.ok and report.realised_lam >= metric.lam


def test_a_coarse_surrogate_costs_rate_because_its_remainder_is_certified():
    fine = synthesize(sine_spec(5), progress=lambda s: None).metric
    coarse = synthesize(sine_spec(1), progress=lambda s: None).metric
    eps = coarse.record["surrogates"][0]["derivative_bound"]
    assert eps > 0.05
    assert coarse.lam < fine.lam - 0.25 * eps  # ½·ε of the rate is lost at x1 = 0
    assert verify(coarse, samples=5000).ok


def scalar_spec(row, domain, remainders="vertices", lam=(0.2, 0.8)):
    return parse_spec(
        {
            "name": "scalar",
            "states": ["x1", "x2"],
            "inputs": ["u"],
            "dynamics": {"x1": row, "x2": "u"},
            "domain": {"x1": list(domain), "x2": [-1.0, 1.0]},
            "metric": {"degree": 2, "surrogate_degree": 6, "remainders": remainders},
            "synthesis": {"lam": list(lam), "bisection_steps": 7},
        },
        "scalar",
    )


@pytest.mark.parametrize(
    "row, domain, cap",
    [
        ("-x1 + 0.5*tanh(x1)", (-1.0, 1.0), 0.5),
        ("-x1 + 0.5*tan(x1)", (-0.5, 0.5), 0.5),
        ("-x1 + 0.5*log(1 + x1)", (-0.5, 1.0), 0.5),
        ("-x1 + sqrt(x1 + 4) - 2", (-1.0, 1.0), 0.75),
    ],
)
def test_any_smooth_function_is_certified_below_its_equilibrium_cap(row, domain, cap):
    metric = synthesize(scalar_spec(row, domain, lam=(0.2, 1.2)), progress=lambda s: None).metric
    assert 0.3 <= metric.lam <= cap
    assert verify(metric, samples=5000).ok  # on the true function


def test_dominated_remainders_are_sound_cheaper_and_no_better_than_vertices():
    spec = {
        "name": "three",
        "states": ["x1", "x2", "x3"],
        "inputs": ["u"],
        "dynamics": {
            "x1": "-2*x1 + 0.8*sin(x1) + 0.2*cos(x2)*x1",
            "x2": "-x2 + 0.5*tanh(x1) + x3",
            "x3": "u",
        },
        "domain": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0], "x3": [-1.0, 1.0]},
        "metric": {"degree": 2, "surrogate_degree": 3},
        # x3 at its vertices; the remainders as [metric] remainders says
        "synthesis": {"lam": [0.2, 1.5], "bisection_steps": 6, "uncertainty": "vertices"},
    }
    count = {}
    for symmetric in (False, True):
        for how in ("vertices", "dominated"):
            spec["metric"]["remainders"] = how
            spec["synthesis"]["symmetry"] = symmetric
            s = parse_spec(spec, "three")
            prog = formulation(s).program(0.5, 0.5, s.synthesis).sos
            count[how, symmetric] = sum(c.name.startswith("C1") for c in prog.constraints)
    # 6 remainders at 2^6 vertices, times the two vertices of x3; dominated: 2 main + 2 per
    # remainder (x3 does not enter their coefficient matrices E_m). The system is odd in
    # (x1, x2, x3) and the remainders of the odd terms flip with it: one vertex per orbit (half),
    # and one of S_m ± E_m for each flipped remainder
    assert count[("vertices", False)] == 128 and count[("dominated", False)] == 14
    assert count[("vertices", True)] == 64 and count[("dominated", True)] < 14
    dominated = synthesize(s, progress=lambda m: None).metric
    assert verify(dominated, samples=5000).ok
    # the exact treatment reaches 0.972 on this system (measured; 40 s, not run here)
    assert 0.85 <= dominated.lam <= 0.972 + 1.3 / 2**6


def test_dominated_equals_vertices_for_one_remainder():
    row = "-x1 + 0.5*sin(x1)"
    lams = [
        synthesize(scalar_spec(row, (-1.5, 1.5), how), progress=lambda s: None).metric.lam
        for how in ("vertices", "dominated")
    ]
    assert lams[0] == pytest.approx(lams[1], abs=0.6 / 2**7)


@pytest.mark.parametrize(
    "term, needle",
    [
        ("sin(x1*x2)", "single state"),
        ("tan(2*x1)", "pole of tan"),
        ("exp(x1)**theta", "not a declared"),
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
    assert not (tmp_path / "m.json").exists()


THETA_SIN = {
    "name": "theta-sin",
    "states": ["x1", "x2"],
    "inputs": ["u"],
    "parameters": {"a": [-0.5, 0.5]},
    "dynamics": {"x1": "-x1 + x2 + a*sin(x1)", "x2": "u"},
    "domain": {"x1": [-1.5, 1.5], "x2": [-1.5, 1.5]},
    "metric": {"degree": 2, "parameter_degree": 1},
    "synthesis": {"lam": 0.3},
}


def test_a_parameter_times_a_non_polynomial_term_is_certified_on_the_true_function():
    """x1' = −x1 + x2 + a·sin(x1): the surrogate's remainder multiplies ϑ in C1-R and D = sin
    enters β D Dᵀ; verify evaluates the true sin (samples and every corner). Against the
    polynomial a·x1 (|sin x| ≤ |x|, the same sign) γ is of the same size, not orders larger."""
    spec = parse_spec(json.loads(json.dumps(THETA_SIN)))
    result = synthesize(spec, progress=lambda s: None)
    metric = result.metric
    assert result.sos_certificate["certified"] == result.sos_certificate["constraints"]
    assert [s.term for s in formulation(spec).surrogates] == [sympy.sin(sympy.Symbol("x1"))]
    report = verify(metric, samples=20_000, seed=7)
    assert report.ok and report.structured_points > 0
    linear = json.loads(json.dumps(THETA_SIN))
    linear["dynamics"]["x1"] = "-x1 + x2 + a*x1"
    gamma_linear = synthesize(parse_spec(linear), progress=lambda s: None).metric.gamma
    assert metric.gamma < 3 * gamma_linear


def test_the_bound_on_d_dt_holds_at_the_true_remainders():
    """D Dᵀ ⪯ the polynomial bound (affine in ρ) of Formulation.outer_bound, checked with the
    true D (sin, cos of the states) and the true remainders ρ = g − p at samples and corners."""
    data = json.loads(json.dumps(THETA_SIN))
    data["states"] = ["x1", "x2", "x3"]
    data["parameters"] = {"a": [-0.5, 0.5], "b": [0.0, 1.0]}
    data["dynamics"] = {
        "x1": "-x1 + x2 + a*sin(x1) + b*cos(x2)",
        "x2": "-x2 + x3 + b*x1*sin(x2)",
        "x3": "u",
    }
    data["domain"]["x3"] = [-1.0, 1.0]
    spec = parse_spec(data)
    form = formulation(spec)
    sur = {s.value_variable: s for s in form.surrogates}
    assert len(sur) == 3  # sin(x1), cos(x2), sin(x2)
    true = {name: sympy.lambdify(sympy.Symbol(s.state), s.term, "numpy") for name, s in sur.items()}
    rng = np.random.default_rng(0)
    corners = np.array(np.meshgrid(*[[-1.5, 1.5]] * 3)).reshape(3, -1).T
    for x in np.vstack([rng.uniform(-1.5, 1.5, (200, 3)), corners]):
        D = np.array([[np.sin(x[0]), np.cos(x[1])], [0.0, x[0] * np.sin(x[1])]])
        point = dict(zip(spec.states, x, strict=True))
        for name, s in sur.items():
            point[name] = float(true[name](point[s.state])) - float(s.evaluate(point[s.state]))
            point[s.derivative_variable] = 0.0
        values = [point.get(v, 0.0) for v in form.vars]
        bound = form.DDt.evaluate(np.array([values]))[0]
        assert np.linalg.eigvalsh(bound - D @ D.T).min() >= -1e-12
