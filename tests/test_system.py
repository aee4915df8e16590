"""Systems from Python (arccm.System) are spec files by another road: the same checks, the same
SystemSpec, and ``to_toml`` writes a file that reads back to the same system."""

import tomllib

import pytest
import sympy

import arccm
from arccm.errors import SpecError

x1, x2, a, u = sympy.symbols("x1 x2 a u")


def _toy(**changes):
    args = dict(
        name="toy",
        states=[x1, x2],
        inputs=[u],
        parameters={a: (0.0, 1.0)},
        dynamics={x1: -x1 + a * x2 + sympy.Rational(1, 10) * sympy.sin(x1), x2: u},
        domain={x1: (-1, 1), "x2": [-1, 1]},
        metric={"degree": 2},
        reference={"x1": 0.0, "x2": "0.3*sin(t)"},
        simulation={"theta_true": {"a": 0.7}, "x0_offset": [0.1, -0.1]},
    )
    args.update(changes)
    return arccm.System(**args)


def test_sympy_and_text_give_the_same_system_as_a_file():
    system = _toy()
    assert system.f == sympy.Matrix([-x1 + sympy.sin(x1) / 10, 0])
    assert system.D == sympy.Matrix([x2, 0]) and system.B == sympy.Matrix([0, 1])
    again = arccm.parse_spec(tomllib.loads(system.to_toml()), "toy.toml")
    assert again.raw == system.raw
    assert (again.f, again.D, again.B) == (system.f, system.D, system.B)
    assert again.simulation == system.simulation and again.metric == system.metric


def test_a_system_is_a_spec_of_its_own_class_and_pickles():
    import pickle

    system = _toy()
    assert type(system) is arccm.System and isinstance(system, arccm.SystemSpec)
    again = pickle.loads(pickle.dumps(system))
    assert type(again) is arccm.System and again == system
    assert again.raw == system.raw and again.f == system.f
    assert system != _toy(name="other")


def test_a_float_survives_the_round_trip_exactly(tmp_path):
    system = _toy(dynamics={x1: -x1 + 0.1 * a * x2, x2: u})
    path = tmp_path / "toy.toml"
    path.write_text(system.to_toml())
    assert arccm.load_spec(path).D[0, 0] == system.D[0, 0] == sympy.Float(0.1) * x2


@pytest.mark.parametrize(
    "rhs, message",
    [
        (sympy.Abs(x1) + u, "holds Abs"),
        (sympy.Function("g")(x1) + u, "which a spec cannot express"),
        (sympy.I * x1 + u, "ImaginaryUnit"),
        (sympy.Symbol("b") * x1 + u, "uses 'b', which is not a declared"),
    ],
)
def test_a_sympy_expression_outside_the_spec_language_is_a_spec_error(rhs, message):
    with pytest.raises(SpecError, match=message):
        _toy(dynamics={x1: -x1, x2: rhs})


def test_a_system_is_accepted_wherever_a_spec_is():
    result = arccm.synthesize(_toy(), verbose=False)
    metric = result.metric
    assert metric.certified and result.sos_certificate["certified"] > 0
    assert metric.spec.name == "toy"


def test_with_options_updates_sections_and_checks_them_again():
    from .conftest import ROOT

    spec = arccm.load_spec(ROOT / "examples" / "pvtol.toml")
    variant = arccm.with_options(spec, metric={"degree": 2}, synthesis={"lam": 0.6})
    assert variant.metric.degree == 2 and variant.synthesis.lam == 0.6
    assert variant.metric.states == spec.metric.states  # the rest of [metric] is kept
    assert spec.metric.degree == 4 and spec.raw["metric"]["degree"] == 4  # spec untouched
    assert variant.dynamics == spec.dynamics
    with pytest.raises(SpecError, match="did you mean 'degree'"):
        arccm.with_options(spec, metric={"degre": 2})
