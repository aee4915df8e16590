"""Expressions from files, read as data: a whitelist over Python's syntax tree, never ``eval``.

An expression may hold numbers, declared names, ``+ − * / **``, unary signs, parentheses and
calls of the functions in :data:`FUNCTIONS` by plain name. Everything else — attribute access,
subscripts, lambdas, comprehensions, keywords, strings, other names, non-ASCII characters
(which Python would silently NFKC-normalise, merging ``ｘ1`` into ``x1``) — is refused with a
message naming the offending token. The sympy expression is built from the checked tree.
"""

from __future__ import annotations

import ast
import math

import sympy

#: functions an expression may call (by plain name) and the constant ``pi``
FUNCTIONS = {
    name: getattr(sympy, name)
    for name in "sin cos tan tanh sinh cosh exp log sqrt atan asin acos sech".split()
}
CONSTANTS = {"pi": sympy.pi}

_BINARY = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}


class ExpressionError(ValueError):
    """An expression that is not in the accepted language; the message names the token."""


def parse(text: str, names) -> sympy.Expr:
    """The sympy expression of ``text`` in the declared ``names`` (raises ExpressionError)."""
    if not isinstance(text, str):
        raise ExpressionError("must be a string expression")
    bad = next((ch for ch in text if ord(ch) > 127), None)
    if bad is not None:
        raise ExpressionError(f"contains the non-ASCII character {bad!r}; use ASCII names")
    if not text.strip():
        raise ExpressionError("is empty")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"is not a valid expression ({exc.msg})") from None
    symbols = {nm: sympy.Symbol(nm) for nm in names}
    return _build(tree.body, symbols)


def _build(node, symbols):
    if isinstance(node, ast.BinOp):
        op = type(node.op)
        if op is ast.BitXor:
            raise ExpressionError("uses '^'; write powers as '**' (e.g. x1**2)")
        if op not in _BINARY:
            raise ExpressionError(f"uses the operator '{_token(node.op)}', which is not allowed")
        left = _build(node.left, symbols)
        right = _build(node.right, symbols)
        if op is ast.Pow and right.is_Float and float(right).is_integer():
            right = sympy.Integer(int(float(right)))  # x1**2.0 is x1**2
        return _BINARY[op](left, right)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        value = _build(node.operand, symbols)
        return -value if isinstance(node.op, ast.USub) else value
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
        return FUNCTIONS[node.func.id](_build(node.args[0], symbols))
    raise ExpressionError(f"contains '{_token(node)}', which is not allowed in an expression")


def _token(node) -> str:
    try:
        text = ast.unparse(node)
    except Exception:  # noqa: BLE001 - any node we cannot print is named by its type
        text = type(node).__name__
    return text if len(text) <= 40 else text[:37] + "..."
