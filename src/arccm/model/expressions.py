"""Expressions from files, read as data: a whitelist over Python's syntax tree, never ``eval``.

An expression may hold numbers, declared names, ``+ − * / **``, unary signs, parentheses and
calls of the functions in :data:`FUNCTIONS` by plain name. Everything else — attribute access,
subscripts, lambdas, comprehensions, keywords, strings, other names, non-ASCII characters
(which Python would silently NFKC-normalise, merging ``ｘ1`` into ``x1``) — is refused with a
message naming the offending token. The sympy expression is built from the checked tree.

Work is bounded before it is done (:mod:`arccm.limits`): the text's length, the tree's size
and depth (a chain such as ``a + b + c + …`` counts as one level), every exponent of a
symbolic base, and the degree and number of terms the expression would have once expanded
are checked before sympy builds or expands anything large. A constant that is not a finite
real number (``1/0``, ``0/0``, ``log(0)``, ``sqrt(-1)``, ``10**10**10`` left over) is refused.
"""

from __future__ import annotations

import ast
import keyword
import math

import sympy
from sympy.printing.str import StrPrinter

from ..errors import SpecError
from ..limits import LimitError, exceeded, limit

#: functions an expression may call (by plain name) and the constant ``pi``
FUNCTIONS = {
    name: getattr(sympy, name)
    for name in "sin cos tan tanh sinh cosh exp log sqrt atan asin acos sech".split()
}
CONSTANTS = {"pi": sympy.pi}

_BINARY = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_OPERATORS = {
    ast.MatMult: "@",
    ast.Mod: "%",
    ast.FloorDiv: "//",
    ast.LShift: "<<",
    ast.RShift: ">>",
    ast.BitOr: "|",
    ast.BitAnd: "&",
    ast.BitXor: "^",
    ast.Invert: "~",
    ast.Not: "not",
}
_CHAINS = {ast.Add: (ast.Add, ast.Sub), ast.Sub: (ast.Add, ast.Sub)}
_CHAINS.update({ast.Mult: (ast.Mult, ast.Div), ast.Div: (ast.Mult, ast.Div)})


class _Printer(StrPrinter):
    """Spec text: floats written to round-trip, e as exp(1)."""

    def _print_Float(self, expr):
        return repr(float(expr))

    def _print_Exp1(self, expr):
        return "exp(1)"


def to_text(expr: sympy.Expr) -> str:
    """``expr`` (in the language :func:`parse` reads) as text that parses back to it."""
    return _Printer().doprint(expr)


class ExpressionError(ValueError):
    """An expression that is not in the accepted language; the message names the token."""


def parse(text: str, names) -> sympy.Expr:
    """The sympy expression of ``text`` in the declared ``names`` (raises ExpressionError)."""
    if not isinstance(text, str):
        raise ExpressionError("must be a string expression")
    if len(text) > limit("expression_chars"):
        raise ExpressionError(_over("expression_chars", len(text)))
    bad = next((ch for ch in text if ord(ch) > 127), None)
    if bad is not None:
        raise ExpressionError(f"contains the non-ASCII character {bad!r}; use ASCII names")
    if not text.strip():
        raise ExpressionError("is empty")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"is not a valid expression ({exc.msg})") from None
    except (RecursionError, MemoryError):
        raise ExpressionError(
            "is too long or too deeply nested for Python's parser (a sum of more than about "
            "3000 terms, or more than 200 nested operators); simplify it"
        ) from None
    _check_shape(tree.body)
    symbols = {nm: sympy.Symbol(nm) for nm in names}
    expr = _build(tree.body, symbols)
    _check_constants(expr)
    _check_size(expr, set(symbols.values()))
    return expr


def _over(name: str, value) -> str:
    return "is too large: " + exceeded(name, value)


def _links(node):
    """The operands of a chain of + and − (or * and /) starting at ``node``, as
    [(op, operand)] in order, the first with op None; any other node is a chain of one."""
    chain = _CHAINS.get(type(node.op)) if isinstance(node, ast.BinOp) else None
    if chain is None:
        return [(None, node)]
    out = []
    while isinstance(node, ast.BinOp) and isinstance(node.op, chain):
        out.append((type(node.op), node.right))
        node = node.left
    out.append((None, node))
    return out[::-1]


def _check_shape(root) -> None:
    """Node count and depth (a chain counts once), without recursion."""
    stack, nodes = [(root, 1)], 0
    depth_limit, node_limit = limit("expression_depth"), limit("expression_nodes")
    while stack:
        node, depth = stack.pop()
        nodes += 1
        if nodes > node_limit:
            raise ExpressionError(_over("expression_nodes", f"more than {node_limit:.0f}"))
        if depth > depth_limit:
            raise ExpressionError(_over("expression_depth", f"more than {depth_limit:.0f}"))
        if isinstance(node, ast.BinOp) and type(node.op) in _CHAINS:
            links = _links(node)
            nodes += len(links) - 1
            stack += [(operand, depth + 1) for _, operand in links]
        else:
            stack += [(child, depth + 1) for child in ast.iter_child_nodes(node)]


def _build(node, symbols):
    if isinstance(node, ast.BinOp):
        op = type(node.op)
        if op not in _BINARY:
            token = _OPERATORS.get(op, type(node.op).__name__)
            hint = "; write powers as '**' (e.g. x1**2)" if op is ast.BitXor else ""
            raise ExpressionError(f"uses the operator '{token}', which is not allowed{hint}")
        if op in _CHAINS:
            return _chain(node, symbols)
        return _power(_build(node.left, symbols), _build(node.right, symbols))
    if isinstance(node, ast.UnaryOp):
        if not isinstance(node.op, ast.USub | ast.UAdd):
            token = _OPERATORS.get(type(node.op), type(node.op).__name__)
            raise ExpressionError(f"uses the operator '{token}', which is not allowed")
        value = _build(node.operand, symbols)
        return _constant(-value if isinstance(node.op, ast.USub) else value, node)
    if isinstance(node, ast.Constant):
        v = node.value
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ExpressionError(f"contains the literal {v!r}; only numbers are allowed")
        if not math.isfinite(v):
            raise ExpressionError(f"contains the non-finite number {v!r}")
        return sympy.Integer(v) if isinstance(v, int) else sympy.Float(v)
    if isinstance(node, ast.Name):
        if node.id in symbols:
            return symbols[node.id]
        if node.id in CONSTANTS:
            return CONSTANTS[node.id]
        if node.id in FUNCTIONS:
            raise ExpressionError(f"uses the function '{node.id}' without calling it")
        raise ExpressionError(f"uses '{node.id}', which is not a declared name")
    if isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            what = node.func.id if isinstance(node.func, ast.Name) else _token(node.func)
            raise ExpressionError(f"uses the unknown function '{what}'; known: {sorted(FUNCTIONS)}")
        if node.keywords or len(node.args) != 1 or isinstance(node.args[0], ast.Starred):
            raise ExpressionError(f"{node.func.id}() takes exactly one plain argument")
        return _constant(FUNCTIONS[node.func.id](_build(node.args[0], symbols)), node)
    raise ExpressionError(f"contains '{_token(node)}', which is not allowed in an expression")


def _chain(node, symbols):
    """a ± b ± c … (or a * b / c …) built flat, without recursion along the chain."""
    links = _links(node)
    additive = type(node.op) in (ast.Add, ast.Sub)
    terms = []
    for op, operand in links:
        value = _build(operand, symbols)
        if op is ast.Sub:
            value = -value
        elif op is ast.Div:
            if value == 0:
                raise ExpressionError(f"divides by zero in '{_token(node)}'")
            value = 1 / value
        terms.append(value)
    return _constant(sympy.Add(*terms) if additive else sympy.Mul(*terms), node)


def _power(base, exponent):
    if exponent.is_Float and float(exponent).is_integer():
        exponent = sympy.Integer(int(float(exponent)))  # x1**2.0 is x1**2
    if base.free_symbols:
        if exponent.is_Integer and abs(int(exponent)) > limit("exponent"):
            raise ExpressionError(_over("exponent", abs(int(exponent))))
        return base**exponent
    if exponent.free_symbols:
        return base**exponent
    if base == 0 and exponent.is_negative:
        raise ExpressionError("divides by zero (0 to a negative power)")
    if exponent.is_Number and abs(exponent) > limit("exponent"):
        # exactly, 2**2**2**2**2 has 19 729 digits and 10**10**10 ten billion: compute such a
        # power as a Float (refused at the end unless it vanishes, as in 0*2**65536), and
        # refuse one whose decimal exponent is beyond a million, which nothing can hold
        size = abs(complex(sympy.N(base)))
        digits = abs(float(exponent)) * abs(math.log10(size)) if size not in (0.0, 1.0) else 0.0
        if not digits <= 1e6:
            raise ExpressionError(
                f"has the constant {base}**{sympy.N(exponent, 3)}, about 10**({digits:.3g}): no "
                "float can hold it"
            )
        return _constant(sympy.Float(base, 30) ** sympy.Float(exponent, 30), None)
    return _constant(base**exponent, None)


def _constant(value, node):
    """``value`` unchanged, after checking that a constant is a finite real number."""
    if value.free_symbols:
        return value
    if value.has(sympy.zoo, sympy.nan, sympy.oo, -sympy.oo):
        where = f" ('{_token(node)}')" if node is not None else ""
        raise ExpressionError(
            f"has a constant that is not a finite number{where}: a division by zero or a "
            "logarithm of zero"
        )
    try:
        re, im = sympy.N(value, 20).as_real_imag()
    except (TypeError, ValueError, OverflowError):
        return value
    if im != 0:
        where = f" '{_token(node)}'" if node is not None else ""
        raise ExpressionError(f"has the constant{where}, which is not a real number")
    return value


def _check_constants(expr) -> None:
    """Every constant part of the finished expression is within the range of a float."""
    walk = sympy.preorder_traversal(expr)
    for sub in walk:
        if sub.free_symbols:
            continue
        walk.skip()
        try:
            value = abs(complex(sympy.N(sub, 20)))
        except (TypeError, ValueError, OverflowError):
            value = math.inf
        if not value <= 1.7976931348623157e308:
            raise ExpressionError(
                f"has the constant {sympy.N(sub, 3)}, which is too large for a float"
            )


def degree_and_terms(expr, symbols) -> tuple[int, int]:
    """Upper bounds on the polynomial degree of ``expr`` in ``symbols`` and on its number of
    terms once expanded, from the tree alone (nothing is expanded). A non-polynomial part
    (a function, a negative or fractional power) counts as one term of degree 1; its
    argument must be within the limits itself."""
    if not (expr.free_symbols & symbols):
        return 0, 1
    if expr.is_Symbol:
        return 1, 1
    if expr.is_Add or expr.is_Mul:
        parts = [degree_and_terms(a, symbols) for a in expr.args]
        if expr.is_Add:
            return max(d for d, _ in parts), sum(t for _, t in parts)
        return sum(d for d, _ in parts), math.prod(t for _, t in parts)
    if expr.is_Pow and expr.exp.is_Integer and expr.exp >= 0:
        d, t = degree_and_terms(expr.base, symbols)
        k = int(expr.exp)
        return d * k, math.comb(t + k - 1, k)
    for arg in expr.args:
        _check_size(arg, symbols)
    return 1, 1


def _check_size(expr, symbols) -> None:
    degree, terms = degree_and_terms(expr, symbols)
    if degree > limit("expression_degree"):
        raise ExpressionError(_over("expression_degree", degree))
    if terms > limit("expression_terms"):
        raise ExpressionError(_over("expression_terms", f"up to {terms}"))


def _token(node) -> str:
    try:
        text = ast.unparse(node)
    except Exception:  # noqa: BLE001 - any node we cannot print is named by its type
        text = type(node).__name__
    return text if len(text) <= 40 else text[:37] + "..."


__all__ = ["CONSTANTS", "FUNCTIONS", "ExpressionError", "LimitError", "degree_and_terms", "parse"]


def check_identifier(nm, source, fld) -> None:
    """A name a spec may declare: an ASCII identifier, not a Python keyword, not the name of
    a function or constant of the expressions (SpecError naming the field otherwise)."""
    if isinstance(nm, str) and keyword.iskeyword(nm):
        raise SpecError(source, fld, f"'{nm}' is a Python keyword; choose another name")
    if not isinstance(nm, str) or not nm.isascii() or not nm.isidentifier():
        raise SpecError(source, fld, f"{nm!r} is not a valid name (ASCII letters, digits, _)")
    if nm in FUNCTIONS or nm in CONSTANTS:
        raise SpecError(source, fld, f"'{nm}' is the name of a function; choose another name")
