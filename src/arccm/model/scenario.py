"""A spec's scenario: the ``[reference]`` x_d(t) and the ``[simulation]`` settings.

``[reference]`` gives, per state, a string (prescribed: an expression in ``t`` and the
parameter names, which stand for the current estimate θ̂) or a number (integrated from the
model's own row at θ̂, starting at this value); an input may be given by name (then the
actuated states it drives are integrated). Each remaining input is solved from the actuated
row it drives: B_r u_d = ẋ_r,d − F_r(x_d, θ̂), with d/dt of a prescribed expression including
the θ̂̇ terms. A prescribed state whose row is not solved for an input must satisfy that row
identically (checked symbolically, for every θ̂ and θ̂̇). Every check names the field.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import sympy

from ..errors import SpecError
from .expressions import ExpressionError, parse
from .options import SimulationOptions, is_number, read_options

TIME = sympy.Symbol("t")  # the time of a prescribed reference


@dataclass
class ReferenceSpec:
    """The symbolic reference: prescribed states, integrated states, given inputs."""

    prescribed: dict[str, sympy.Expr] = field(default_factory=dict)
    integrated: dict[str, float] = field(default_factory=dict)
    given_inputs: dict[str, sympy.Expr] = field(default_factory=dict)
    solved_inputs: dict[str, str] = field(
        default_factory=dict
    )  # input -> the state it is solved from


def parse_simulation(spec, raw) -> SimulationOptions:
    """``[simulation]``, each option checked against its description (:mod:`.options`)."""
    opts = read_options(SimulationOptions, raw, spec.source, "simulation", spec)
    if opts.x0 is not None and opts.x0_offset is not None:
        raise SpecError(spec.source, "simulation", "give x0 or x0_offset, not both")
    return opts


def parse_reference(spec, raw) -> ReferenceSpec:
    """Check ``[reference]`` against the spec's dynamics (needs spec.f, D, B)."""
    src, fld = spec.source, "reference"
    if not isinstance(raw, dict):
        raise SpecError(src, fld, 'must be a table: state = "expression in t" or a number')
    names = set(spec.states) | set(spec.inputs)
    for k in raw:
        if k not in names:
            raise SpecError(
                src, fld, f"'{k}' is not a declared state or input {spec.states + spec.inputs}"
            )
    if "t" in set(spec.states) | set(spec.inputs) | set(spec.parameters):
        raise SpecError(src, fld, "'t' is the time of [reference]; rename the declared 't'")
    ref = ReferenceSpec()
    allowed = ["t", *spec.parameters]
    for k, v in raw.items():
        if isinstance(v, str):
            try:
                e = parse(v, allowed)
            except ExpressionError as exc:
                msg = str(exc).replace("a declared name", "t or a parameter name")
                raise SpecError(src, fld, f"{k} {msg}") from None
            (ref.prescribed if k in spec.states else ref.given_inputs)[k] = e
        elif is_number(v):
            if k in spec.states:
                ref.integrated[k] = float(v)
            else:
                ref.given_inputs[k] = sympy.Float(v)
        else:
            raise SpecError(src, fld, f"{k} must be a string expression or a number")
    for s in spec.states:
        if s not in ref.prescribed and s not in ref.integrated:
            raise SpecError(
                src,
                fld,
                f"gives nothing for {s}: a string (prescribed x_d) or a number (its x_d(0), integrated)",
            )
    _solve_inputs(spec, ref)
    _check_prescribed_rows(spec, ref, raw)
    return ref


def _solve_inputs(spec, ref: ReferenceSpec) -> None:
    """The inputs not given by name are solved from prescribed actuated rows (an invertible
    block of B); an integrated state may be driven only by given inputs."""
    src, fld = spec.source, "reference"
    solved = [u for u in spec.inputs if u not in ref.given_inputs]
    if spec.input_map is not None and ref.given_inputs and solved:
        raise SpecError(
            src,
            fld,
            f"{next(iter(ref.given_inputs))} is given but {solved[0]} is not, and the input "
            "matrix depends on the state (B(x) = [0; G(x)]): give every input by name, or "
            "prescribe the actuated states and u_d is solved",
        )
    if solved and spec.coordinates is not None:
        raise SpecError(
            src,
            fld,
            f"the inputs act on more than m = {spec.m} rows, so u_d cannot be solved from "
            f'prescribed states; give every input by name ({solved[0]} = "...") and each '
            "state its x_d(0) as a number",
        )
    rows = [i for i in spec.actuated if spec.states[i] in ref.prescribed]
    block = spec.B.extract(rows, [spec.inputs.index(u) for u in solved])
    if len(rows) != len(solved) or (solved and block.det() == 0):
        raise SpecError(
            src,
            fld,
            f"the inputs {solved} are not determined by the prescribed actuated states "
            f"{[spec.states[i] for i in rows]}: prescribe one actuated state per input (with an "
            'invertible block of B) or give the input as u = "..."',
        )
    ref.solved_inputs = solved
    ref.solved_rows = [spec.states[i] for i in rows]
    for s in ref.integrated:
        i = spec.states.index(s)
        driven = [spec.inputs[j] for j in range(spec.m) if spec.B[i, j] != 0]
        missing = [u for u in driven if u not in ref.given_inputs]
        if missing:
            raise SpecError(
                src,
                fld,
                f'{s} is integrated but driven by {missing}; prescribe {s} or give {missing[0]} = "..."',
            )


def _check_prescribed_rows(spec, ref: ReferenceSpec, raw) -> None:
    """Every prescribed state outside the solved rows satisfies its own row identically (for
    every θ̂ and θ̂̇), checked symbolically."""
    src, fld = spec.source, "reference"
    x = sympy.symbols(spec.states)
    th = [sympy.Symbol(t) for t in spec.parameters]
    # θ̂̇ᵢ as "d<name>/dt": not an identifier, so no declared name can be the same symbol
    thd = [sympy.Symbol(f"d{t}/dt") for t in spec.parameters]
    solved_rows = {spec.states.index(s) for s in ref.solved_rows}
    xd = {x[i]: ref.prescribed.get(s, x[i]) for i, s in enumerate(spec.states)}
    F = spec.drift(th)
    for s, e in ref.prescribed.items():
        i = spec.states.index(s)
        if i in solved_rows:
            continue
        rhs = F[i].subs(xd)
        for j, u in enumerate(spec.inputs):
            if spec.B[i, j] != 0:
                rhs += spec.B[i, j] * ref.given_inputs[u]
        lhs = sympy.diff(e, TIME) + sum(sympy.diff(e, th[k]) * thd[k] for k in range(spec.p))
        residual = sympy.simplify(sympy.expand(lhs - rhs))
        if residual != 0:
            raise SpecError(
                src,
                fld,
                f"{s} = {raw[s]!r} does not satisfy its row d{s}/dt = {F[i]}: residual "
                f"{residual}; prescribe it consistently or make it a number",
            )
