"""The ``[disturbances]`` and ``[outputs]`` of a spec: external disturbances |wᵢ| ≤ w̄ᵢ (their
columns B_w(x) come from the dynamics) and outputs z = cᵀx + dᵀu whose tubes are certified
(:mod:`arccm.metric.tubes`)."""

from __future__ import annotations

import math

import numpy as np
import sympy

from ..errors import SpecError
from ..limits import exceeded, limit
from .expressions import ExpressionError, check_identifier, parse
from .options import is_number


def read_disturbances(raw, source) -> dict[str, float]:
    """``[disturbances]``: name = w̄ > 0, the box |w| ≤ w̄."""
    if not isinstance(raw, dict):
        raise SpecError(source, "disturbances", "must be a table of name = bound (|w| <= bound)")
    out = {}
    for k, v in raw.items():
        check_identifier(k, source, "disturbances")
        if not is_number(v) or not math.isfinite(float(v)) or float(v) <= 0:
            raise SpecError(
                source,
                "disturbances",
                f"{k} = {v!r}: give the bound of |{k}| as a positive number, e.g. {k} = 1.0",
            )
        out[k] = float(v)
    if len(out) > limit("disturbances"):
        raise SpecError(source, "disturbances", exceeded("disturbances", len(out)))
    return out


def read_outputs(spec, raw) -> None:
    """``[outputs]``: name = "expression" linear in the states and inputs (z = c x + d u), or
    a list of them: one channel z = C x + D u whose tube bounds |z − z_d|₂."""
    if not isinstance(raw, dict):
        raise SpecError(spec.source, "outputs", 'must be a table of name = "expression"')
    if len(raw) > limit("outputs"):
        raise SpecError(spec.source, "outputs", exceeded("outputs", len(raw)))
    x, u = sympy.symbols(spec.states), sympy.symbols(spec.inputs)
    for name, value in raw.items():
        check_identifier(name, spec.source, "outputs")
        texts = value if isinstance(value, list) and value else [value]
        if not all(isinstance(t, str) for t in texts):
            raise SpecError(
                spec.source,
                "outputs",
                f'{name} must be an expression as a string, e.g. "{spec.states[0]}", or a list '
                "of them (one channel, its Euclidean norm)",
            )
        rows = [_linear_row(spec, name, t, x, u) for t in texts]
        if spec.input_map is not None and any(np.any(d) for _, d in rows):
            raise SpecError(
                spec.source,
                "outputs",
                f"{name} uses an input, but the input matrix depends on the state (B(x) = "
                "[0; G(x)]): the tubes are certified for outputs of the states only",
            )
        spec.outputs[name] = value
        spec.output_matrices[name] = (
            np.array([c for c, _ in rows]),
            np.array([d for _, d in rows]),
        )


def _linear_row(spec, name, text, x, u):
    """(c, d) of one expression c·x + d·u, or a SpecError."""
    try:
        expr = sympy.expand(parse(text, spec.states + spec.inputs))
    except ExpressionError as exc:
        msg = str(exc).replace("a declared name", "a state or an input")
        raise SpecError(spec.source, "outputs", f"{name} {msg}") from None
    poly = expr.as_poly(*x, *u) if expr.free_symbols else None
    if (
        expr.free_symbols
        and (poly is None or poly.total_degree() > 1)
        or expr.subs({a: 0 for a in (*x, *u)}) != 0
    ):
        raise SpecError(
            spec.source,
            "outputs",
            f"{name} = {text!r} is not linear in the states and inputs; an output is "
            'c1*x1 + ... + d1*u1 + ..., e.g. "x1" or "x1 - 0.5*u"',
        )
    return [float(expr.diff(a)) for a in x], [float(expr.diff(a)) for a in u]
