"""Polynomial arithmetic against sympy, including property tests."""

import re

import numpy as np
import pytest
import sympy
from hypothesis import given, settings
from hypothesis import strategies as st

from arccm.sos.poly import NotPolynomialError, PolyMatrix, from_sympy, monomials

X, Y, Z = sympy.symbols("x y z")
VARS = ["x", "y", "z"]

small_int = st.integers(min_value=-3, max_value=3)
exponent = st.integers(min_value=0, max_value=3)


@st.composite
def sympy_poly(draw):
    terms = draw(
        st.lists(st.tuples(small_int, exponent, exponent, exponent), min_size=0, max_size=5)
    )
    return sum((c * X**a * Y**b * Z**e for c, a, b, e in terms), sympy.Integer(0))


@st.composite
def sympy_matrix(draw, rows, cols):
    return sympy.Matrix(rows, cols, [draw(sympy_poly()) for _ in range(rows * cols)])


def same(poly: PolyMatrix, expected: sympy.Matrix) -> bool:
    diff = sympy.expand(poly.to_sympy(sympy.symbols(VARS)) - expected)
    return (
        all(abs(float(c)) < 1e-9 for e in diff for c in sympy.Poly(e, X, Y, Z).coeffs())
        if any(e != 0 for e in diff)
        else True
    )


@settings(max_examples=40, deadline=None)
@given(sympy_matrix(2, 3), sympy_matrix(2, 3), sympy_matrix(3, 2))
def test_add_mul_transpose_match_sympy(a, b, c):
    A, B, C = (from_sympy(m, VARS) for m in (a, b, c))
    assert same(A + B, a + b)
    assert same(A - B, a - b)
    assert same(A @ C, a * c)
    assert same(A.T, a.T)
    assert same(2.5 * A, 2.5 * a)


@settings(max_examples=40, deadline=None)
@given(sympy_matrix(2, 2), st.sampled_from(VARS), st.floats(-2, 2))
def test_diff_and_subs_match_sympy(a, var, value):
    A = from_sympy(a, VARS)
    assert same(A.diff(var), a.diff(sympy.Symbol(var)))
    assert same(A.subs({var: value}), a.subs(sympy.Symbol(var), value))


@settings(max_examples=30, deadline=None)
@given(sympy_matrix(2, 2), st.lists(st.floats(-2, 2), min_size=3, max_size=3))
def test_evaluate_matches_sympy(a, point):
    A = from_sympy(a, VARS)
    expected = np.array(a.subs(dict(zip((X, Y, Z), point, strict=True))), dtype=float)
    np.testing.assert_allclose(A.evaluate(point)[0], expected, atol=1e-9)


def test_scale_variables_is_the_change_of_variables():
    a = sympy.Matrix([[X**3 - 2 * X * Y + 1, Y**2], [Z, X * Y * Z]])
    A = from_sympy(a, VARS).scale_variables([1.0, -0.5, 0.0], [2.0, 3.0, 0.5])
    expected = a.subs({X: 1 + 2 * X, Y: -0.5 + 3 * Y, Z: 0.5 * Z}, simultaneous=True)
    assert same(A, expected.expand())


def test_scalar_times_matrix_and_blocks():
    s = from_sympy(X + 1, VARS)
    m = from_sympy(sympy.Matrix([[X, 1], [Y, Z]]), VARS)
    assert same(s * m, (X + 1) * sympy.Matrix([[X, 1], [Y, Z]]))
    blk = PolyMatrix.block([[m, m[:, 0:1]], [m[0:1, :], s]])
    assert same(blk, sympy.Matrix([[X, 1, X], [Y, Z, Y], [X, 1, X + 1]]))


def test_decision_polynomial_is_affine_and_symmetric():
    D, count = PolyMatrix.decision(monomials(3, 1), (2, 2), VARS, first=0, symmetric=True)
    assert count == 4 * 3  # 4 monomials × 3 free entries of a symmetric 2×2
    d = np.arange(1.0, count + 1)
    C = D.coefficients(d)
    np.testing.assert_array_equal(C, np.transpose(C, (0, 2, 1)))
    M = from_sympy(sympy.Matrix([[X, 0], [1, Y]]), VARS)
    prod = (M @ D).substitute_decisions(d)
    direct = M @ D.substitute_decisions(d)
    np.testing.assert_allclose(
        prod.evaluate([[0.3, -1.2, 2.0]]), direct.evaluate([[0.3, -1.2, 2.0]]), atol=1e-12
    )
    with pytest.raises(ValueError, match="not affine"):
        D @ D


def test_monomial_counts():
    assert monomials(2, 3).shape == (10, 2)
    assert monomials(3, 4, only=[0, 1]).shape == (15, 3)
    assert monomials(2, 2, min_degree=2).tolist() == [[2, 0], [1, 1], [0, 2]]


@pytest.mark.parametrize(
    "expr, culprit",
    [(sympy.tanh(Y) + X, "tanh(y)"), (sympy.sqrt(X), "sqrt(x)"), (1 / (1 + X**2), "x**2 + 1")],
)
def test_non_polynomial_input_names_the_term(expr, culprit):
    with pytest.raises(NotPolynomialError, match=re.escape(culprit)):
        from_sympy(expr, VARS)


def test_unknown_symbol_is_rejected():
    with pytest.raises(NotPolynomialError, match="'w'"):
        from_sympy(X + sympy.Symbol("w"), VARS)


def test_from_sympy_refuses_text_at_any_depth():
    """sympy would parse text (sympify is eval-like): only sympy objects are accepted."""
    import pytest

    from arccm.sos.poly import from_sympy

    for text in ("x", ["x"], [["x", 1]], ([1, ("x",)],)):
        with pytest.raises(TypeError, match="not text"):
            from_sympy(text, ["x"])


def test_text_inside_other_containers_is_refused_not_parsed():
    """What the text check does not see (an array of str) sympify refuses, strictly."""
    import numpy as np
    import pytest
    import sympy

    from arccm.model.intervals import bound
    from arccm.sos.poly import from_sympy

    with pytest.raises(sympy.SympifyError):
        from_sympy(np.array(["x**2"]), ["x"])
    with pytest.raises((TypeError, sympy.SympifyError)):
        bound(np.str_("x"), {"x": (0.0, 1.0)})
