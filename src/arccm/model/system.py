"""Systems defined in Python: a :class:`System` is the same :class:`SystemSpec` a spec file
gives, built from strings or sympy expressions.

A sympy expression is accepted when it is built from numbers, symbols, ``+ − * / **``, ``pi``
and the functions a spec file may call (:data:`arccm.model.expressions.FUNCTIONS`); it is then
printed as text and read by the same parser as a file, so the symbols must be the declared
states, inputs and parameters (and ``t`` in a reference). Anything else — an ``Abs``, an
undefined function, ``I``, ``oo`` — is a :class:`SpecError` naming the section and the key.
"""

from __future__ import annotations

import math
import numbers

import sympy

from ..errors import SpecError
from .expressions import FUNCTIONS, to_text
from .spec import SystemSpec, parse_spec

_FUNCTION_CLASSES = tuple(f for f in FUNCTIONS.values() if isinstance(f, type))  # sqrt is a Pow
_ALLOWED = (
    sympy.Symbol,
    sympy.Integer,
    sympy.Rational,
    sympy.Float,
    sympy.Add,
    sympy.Mul,
    sympy.Pow,
    type(sympy.pi),
    type(sympy.E),
)


#: sections whose values are expressions (a sympy number stays an expression there)
_EXPRESSIONS = ("dynamics", "reference", "outputs")


def _text(value, source: str, field: str, key: str):
    """A spec value from a string, a number or a sympy expression (checked)."""
    if isinstance(value, str | bool) or value is None:
        return value
    if isinstance(value, numbers.Number) and not isinstance(value, sympy.Basic):
        if isinstance(value, float) and not math.isfinite(value) and field in _EXPRESSIONS:
            raise SpecError(source, field, f"{key} = {value}, which is not a finite number")
        return float(value) if not isinstance(value, int) else value
    if isinstance(value, sympy.Basic):
        for node in sympy.preorder_traversal(value):
            if isinstance(node, sympy.Symbol) and not (
                node.name.isascii() and node.name.isidentifier()
            ):  # its name would be read back as an expression of its own
                raise SpecError(
                    source, field, f"{key} has the symbol {node.name!r}, which is not a name"
                )
            if isinstance(node, sympy.Float) and not math.isfinite(float(node)):
                raise SpecError(source, field, f"{key} has a number that no float can hold")
            if not isinstance(node, _ALLOWED) and not isinstance(node, _FUNCTION_CLASSES):
                raise SpecError(
                    source,
                    field,
                    f"{key} holds {type(node).__name__} ({node}), which a spec cannot express; "
                    f"use numbers, symbols, + - * / **, pi and {sorted(FUNCTIONS)}",
                )
        if value.is_number and field not in _EXPRESSIONS:
            return float(value)
        return to_text(value)
    if isinstance(value, list | tuple):
        return [_text(v, source, field, key) for v in value]
    if isinstance(value, dict):
        return {_name(k): _text(v, source, field, f"{key}.{k}") for k, v in value.items()}
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        return _text(value.tolist(), source, field, key)
    raise SpecError(source, field, f"{key} = {value!r} is not a string, number or sympy expression")


def _name(k) -> str:
    return k.name if isinstance(k, sympy.Symbol) else k


class System(SystemSpec):
    """A system spec from Python: the content of a spec file, section by section — a
    :class:`SystemSpec` (``isinstance(system, SystemSpec)``), accepted wherever a spec is.

    Parameters
    ----------
    name : str
        The system's name.
    states, inputs : list of str or sympy.Symbol
        The state and input names, in order.
    parameters : dict, optional
        ``{name: (low, high)}``: the uncertain parameters θ and the box Θ.
    dynamics : dict
        ``{state: expression}``: ẋᵢ as a string or a sympy expression in the states, inputs
        and parameters (affine in θ and u, constant B).
    domain : dict
        ``{state: (low, high)}``: the box X.
    metric, synthesis, simulation : dict, optional
        The ``[metric]``, ``[synthesis]`` and ``[simulation]`` options (docs/spec.md).
    reference : dict, optional
        ``{state or input: expression in t or number}`` (the spec's ``[reference]``).
    disturbances : dict, optional
        ``{name: bound}``: external disturbances |wᵢ| ≤ bound, used in ``dynamics``
        affinely (``[disturbances]``).
    outputs : dict, optional
        ``{name: expression}``: outputs linear in the states and inputs whose tubes are
        certified (``[outputs]``).

    Raises
    ------
    SpecError
        For anything a spec file would be refused for, and for a sympy expression outside the
        language of spec files.
    """

    def __init__(
        self,
        name: str,
        states,
        inputs,
        parameters: dict | None = None,
        dynamics: dict | None = None,
        *,
        domain: dict | None = None,
        metric: dict | None = None,
        synthesis: dict | None = None,
        reference: dict | None = None,
        simulation: dict | None = None,
        disturbances: dict | None = None,
        outputs: dict | None = None,
    ):
        parsed = _parse(
            name,
            states,
            inputs,
            {
                "parameters": parameters,
                "dynamics": dynamics,
                "domain": domain,
                "metric": metric,
                "synthesis": synthesis,
                "reference": reference,
                "simulation": simulation,
                "disturbances": disturbances,
                "outputs": outputs,
            },
        )
        self.__dict__.update(parsed.__dict__)


def _parse(name, states, inputs, sections: dict) -> SystemSpec:
    """The SystemSpec of :class:`System`'s arguments (checked as a spec file is)."""
    source = f"System({name!r})"
    for what, names in (("states", states), ("inputs", inputs)):
        if isinstance(names, str | sympy.Symbol):
            raise SpecError(
                source, what, f"must be a list of names, e.g. [{str(names)!r}], not one string"
            )
    data: dict = {
        "name": name,
        "states": [_name(s) for s in states],
        "inputs": [_name(u) for u in inputs],
    }
    for section, table in sections.items():
        if table is None:
            continue
        if not isinstance(table, dict):
            raise SpecError(source, section, "must be a dict")
        data[section] = {
            _name(k): _text(v, source, section, str(_name(k))) for k, v in table.items()
        }
    for state, rhs in (data.get("dynamics") or {}).items():
        if isinstance(rhs, int | float) and not isinstance(rhs, bool):
            data["dynamics"][state] = repr(rhs)  # a constant right-hand side, as text
    return parse_spec(data, source)


def with_options(spec: SystemSpec, **sections: dict) -> SystemSpec:
    """``spec`` with some options of its sections replaced, e.g.
    ``with_options(spec, metric={"degree": 2}, synthesis={"lam": 0.6})``: each section's
    table is updated (not replaced) and the whole spec is parsed again, so every check of a
    spec file applies.

    Parameters
    ----------
    spec : SystemSpec
        The spec to start from (it is not changed).
    **sections : dict
        Per section (``metric``, ``synthesis``, ``simulation``, ...), the options to replace.

    Returns
    -------
    SystemSpec
        The new spec; its ``source`` names what was replaced.
    """
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in spec.raw.items()}
    for section, values in sections.items():
        if not isinstance(values, dict):
            raise SpecError(spec.source, section, "with_options takes a dict per section")
        raw[section] = {**raw.get(section, {}), **values}
    changed = ", ".join(f"[{s}] {', '.join(v)}" for s, v in sections.items())
    return parse_spec(raw, f"{spec.source} with {changed}")
