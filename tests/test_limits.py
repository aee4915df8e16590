"""Work is bounded before it is done: every limit answers at once, with its name and its fix.

Each case is a reproducer of fault pass 3 (group 1) or a variant; each must be refused (or
accepted) without a traceback, naming the limit or the real problem, and before anything of
the work's size is built: the refusal's peak allocation (tracemalloc, which sees numpy's and
sympy's) stays small, where doing the work would take gigabytes.
"""

import contextlib
import json
import tracemalloc

import pytest

from arccm import parse_spec
from arccm.errors import ArccmError
from arccm.limits import LIMITS, LimitError, check, read_bounded
from arccm.model.expressions import ExpressionError, degree_and_terms, parse

from .conftest import run_cli

NAMES = ["x1", "x2", "u", "a"]
TOY = {
    "name": "toy",
    "states": ["x1", "x2"],
    "inputs": ["u"],
    "parameters": {"a": [0.0, 1.0]},
    "dynamics": {"x1": "-x1 + a*x2", "x2": "u"},
    "domain": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0]},
    "metric": {"degree": 2},
}


def toy(**changes):
    data = json.loads(json.dumps(TOY))
    for key, value in changes.items():
        table, _, field = key.partition("__")
        if field:
            data.setdefault(table, {})[field] = value
        else:
            data[table] = value
    return data


@contextlib.contextmanager
def bounded(megabytes: float = 64):
    """The work inside allocates at most ``megabytes`` at its peak."""
    tracemalloc.start()
    try:
        yield
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= megabytes * 2**20, f"peak allocation {peak / 2**20:.1f} MB"


def refused(text, needle):
    with bounded(), pytest.raises(ExpressionError, match=needle):
        parse(text, NAMES)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("-x1 + a*x2 + 1e-9*x2**(10**10)", "ARCCM_LIMIT_EXPONENT"),  # a dense 10^10 Poly
        ("-x1 + a*x2 + 1e-9*x1**1000", "ARCCM_LIMIT_EXPONENT"),
        ("x1**(-100)", "ARCCM_LIMIT_EXPONENT"),  # variant: a negative power
        ("(x1 + x2 + 1)**200", "ARCCM_LIMIT_EXPONENT"),
        ("(x1 + x2 + u + 1)**60", "ARCCM_LIMIT_EXPRESSION_DEGREE"),  # 60 <= 64, degree 60
        ("((x1 + 1)**8)**8", "ARCCM_LIMIT_EXPRESSION_DEGREE"),  # variant: nested powers
        ("sin((x1 + x2)**30)", "ARCCM_LIMIT_EXPRESSION_DEGREE"),  # variant: inside a call
        ("(x1+x2+u+a+1)**10 * (x1-x2+u-a+2)**10", "ARCCM_LIMIT_EXPRESSION_TERMS"),
        ("-" * 1200 + "x1", "ARCCM_LIMIT_EXPRESSION_DEPTH"),
        ("-" * 100_000 + "x1", "ARCCM_LIMIT_EXPRESSION_CHARS"),
        ("+".join(["sin(x1*x2*x1*x2*x1)"] * 2000), "ARCCM_LIMIT_EXPRESSION_NODES"),
        ("+".join(["x1"] * 30_000), "too long or too deeply nested"),
        ("x1 + 10**10**10", "no float can hold it"),  # never computed exactly
        ("-x1 + a*x2 + 0*10**10**10", "no float can hold it"),  # refused before sympy sees it
        ("0*9**9**9**9", "no float can hold it"),  # was: a hang in verify of a metric file
        ("x1 + 2**2**2**2**2", "too large for a float"),
        ("x1 + pi**1000", "too large for a float"),
        ("-x1 + a*x2 + 1/0", "divides by zero"),
        ("u + 0/0", "divides by zero"),  # was: "B has dependent columns"
        ("x1/(x2 - x2)", "divides by zero"),  # variant: a zero the tree cancels
        ("-x1 + a*x2 + log(0)*0", "not a finite number"),  # a NaN constant
        ("u*sqrt(-1)", "not a real number"),  # was: TypeError traceback
        ("u + asin(2)", "not a real number"),
        ("x1 @ x1", "operator '@'"),  # was: "operator ''"
        ("x1 % 2", "operator '%'"),
        ("~x1", "operator '~'"),
    ],
)
def test_large_or_undefined_expressions_are_refused_at_once(text, needle):
    refused(text, needle)


@pytest.mark.parametrize(
    "text, value",
    [
        ("0*2**2**2**2**2 + x1", "x1"),
        ("0*10**100000 + x1", "x1"),
        ("+".join(["x1"] * 1000), "1000*x1"),  # a long chain is not deep nesting
        ("x1**2.0", "x1**2"),
        ("(" * 150 + "x1" + ")" * 150, "x1"),  # parentheses are no nesting of operators
    ],
)
def test_large_but_harmless_expressions_are_accepted(text, value):
    assert str(parse(text, NAMES)) == value


def test_degree_and_terms_bound_the_expansion():
    import sympy

    x1, x2, u = sympy.symbols("x1 x2 u")
    e = parse("(x1 + x2 + 1)**5 * (x1 - u)", NAMES)
    degree, terms = degree_and_terms(e, {x1, x2, u})
    expanded = sympy.Poly(sympy.expand(e), x1, x2, u)
    assert degree == expanded.total_degree() == 6
    assert terms >= len(expanded.terms())


def test_a_limit_is_raised_by_its_environment_variable(monkeypatch):
    with pytest.raises(ExpressionError, match="ARCCM_LIMIT_EXPONENT"):
        parse("x1**80", NAMES)
    monkeypatch.setenv("ARCCM_LIMIT_EXPONENT", "100")
    monkeypatch.setenv("ARCCM_LIMIT_EXPRESSION_DEGREE", "100")
    assert str(parse("x1**80", NAMES)) == "x1**80"
    monkeypatch.setenv("ARCCM_LIMIT_EXPONENT", "nonsense")
    with pytest.raises(ArccmError, match="is not a number"):
        check("exponent", 1)


def test_every_limit_names_its_variable():
    for lim in LIMITS.values():
        with pytest.raises(LimitError, match=lim.variable):
            check(lim.name, lim.value * 2 + 1)


@pytest.mark.parametrize(
    "table, field, value, needle",
    [
        ("metric", "degree", 100_000, "ARCCM_LIMIT_W_DEGREE"),  # was: a hang in monomials()
        ("metric", "degree", 10**20, "ARCCM_LIMIT_W_DEGREE"),
        ("metric", "parameter_degree", 1000, "ARCCM_LIMIT_PARAMETER_DEGREE"),
        ("synthesis", "multiplier_degree", 1000, "ARCCM_LIMIT_MULTIPLIER_DEGREE"),
        ("metric", "surrogate_degree", 1_000_000, "ARCCM_LIMIT_SURROGATE_DEGREE"),
        ("metric", "grid", 1_000_000_000, "ARCCM_LIMIT_GRID_POINTS"),
        ("synthesis", "bisection_steps", 10**9, "ARCCM_LIMIT_BISECTION_STEPS"),
    ],
)
def test_option_counts_are_limited_before_any_work(table, field, value, needle):
    with bounded(), pytest.raises(ArccmError, match=needle):
        parse_spec(toy(**{f"{table}__{field}": value}))


def test_a_grid_too_large_in_total_is_refused_before_it_is_built():
    from arccm.synthesis import formulation

    data = toy(parameters={"a": [0.0, 1.0], "b": [0.0, 1.0], "c": [0.0, 1.0]})
    data["dynamics"]["x1"] = "-x1 + a*x2 + b*x1 + c*x1**2"
    spec = parse_spec(data)
    with pytest.raises(LimitError, match="ARCCM_LIMIT_GRID_POINTS"):
        formulation(spec, parameters_as="grid", grid=1000)  # 10^9 points


def test_a_domain_too_wide_for_a_float_is_named():
    with pytest.raises(ArccmError, match="too wide"):
        parse_spec(toy(domain={"x1": [-1.7e308, 1.7e308], "x2": [-1.0, 1.0]}))


def test_an_input_used_nowhere_is_named():
    with pytest.raises(ArccmError, match="'v' appears in no right-hand side"):
        parse_spec(toy(inputs=["u", "v"]))


def test_many_parameters_load_without_simplify(monkeypatch):
    """fault pass S-21: 40 states x 64 parameters took 16 s (a simplify per pair). The checks
    are by polynomial arithmetic now: no simplify is called (a count, not a timing)."""
    import sympy

    calls = []

    def counted(*args, **kwargs):
        calls.append(args)
        raise AssertionError("simplify called while parsing a spec")

    monkeypatch.setattr(sympy, "simplify", counted)
    monkeypatch.setattr(sympy.Basic, "simplify", counted)
    n, p = 40, 64
    states = [f"x{i}" for i in range(n)]
    data = {
        "states": states,
        "inputs": ["u"],
        "parameters": {f"a{j}": [0.0, 1.0] for j in range(p)},
        "dynamics": {
            s: f"-{s} + " + " + ".join(f"a{j}*{states[(i + j) % n]}" for j in range(i % 8, p, 8))
            for i, s in enumerate(states[:-1])
        }
        | {states[-1]: "u"},
        "domain": {s: [-1.0, 1.0] for s in states},
    }
    spec = parse_spec(data)
    assert not calls and spec.D.shape == (n, p)


def test_deep_toml_and_json_are_one_line_errors(tmp_path, packaged_metric):
    spec = tmp_path / "deep.toml"
    spec.write_text("name = " + "[" * 5000 + "]" * 5000 + "\n")
    res = run_cli("synthesize", spec, "-o", tmp_path / "m.json")
    assert (
        res.returncode == 2 and "nested too deeply" in res.stderr and "Traceback" not in res.stderr
    )
    data = packaged_metric.to_dict()
    text = json.dumps(data)[:-1] + ', "junk": ' + "[" * 100_000 + "]" * 100_000 + "}"
    metric = tmp_path / "deep.json"
    metric.write_text(text)
    res = run_cli("verify", metric)
    assert (
        res.returncode == 2 and "nested too deeply" in res.stderr and "Traceback" not in res.stderr
    )


def test_endless_files_are_read_only_up_to_their_limit(monkeypatch, tmp_path):
    """/dev/zero as a spec or a metric: read up to the limit, then one line."""
    monkeypatch.setenv("ARCCM_LIMIT_METRIC_BYTES", "1000000")
    monkeypatch.setenv("ARCCM_LIMIT_SPEC_BYTES", "1000000")
    for cmd in (["verify", "/dev/zero"], ["synthesize", "/dev/zero", "-o", tmp_path / "m.json"]):
        with bounded(16):  # read up to the 1 MB limit, not on
            res = run_cli(*cmd)
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
        assert "exceeds the limit" in res.stderr
    big = tmp_path / "big.txt"
    big.write_bytes(b"x" * 1_000_001)
    with pytest.raises(LimitError, match="ARCCM_LIMIT_SPEC_BYTES"):
        read_bounded(big, "spec_bytes")
