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

from .errors import SpecError
from .expressions import ExpressionError, parse

ESTIMATORS = ("schedule", "frozen", "gradient", "set-membership")
#: the options each estimator takes (all numbers > 0)
ESTIMATOR_OPTIONS = {
    "schedule": (),
    "frozen": (),
    "gradient": ("gain", "tau", "rate"),
    "set-membership": ("tau", "rate", "noise_bound"),
}
CONTROLLERS = ("geodesic", "min-norm")  # arccm.controller
T = sympy.Symbol("t")


@dataclass
class SimulationOptions:
    theta_true: dict[str, float] | None = None  # default: the spec has none; simulate needs it
    x0: list[float] | None = None
    x0_offset: list[float] | None = None
    t_final: float = 10.0
    rate: float = 1000.0
    estimator: str = "schedule"
    schedule: tuple[float, float] = (3.0, 7.0)
    estimator_options: dict | None = None  # gain, tau, rate of the gradient estimator
    # the feedback law: "geodesic" or "min-norm" (arccm.controller); None: what the metric
    # supports (geodesic with strong C2, min-norm with weak)
    controller: str | None = None


@dataclass
class ReferenceSpec:
    """The symbolic reference: prescribed states, integrated states, given inputs."""

    prescribed: dict[str, sympy.Expr] = field(default_factory=dict)
    integrated: dict[str, float] = field(default_factory=dict)
    given_inputs: dict[str, sympy.Expr] = field(default_factory=dict)
    solved_inputs: dict[str, str] = field(
        default_factory=dict
    )  # input -> the state it is solved from


def _number(v) -> bool:
    import math

    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def parse_simulation(spec, raw) -> SimulationOptions:
    src, fld = spec.source, "simulation"
    if not isinstance(raw, dict):
        raise SpecError(src, fld, "must be a table")
    known = set(SimulationOptions.__dataclass_fields__)
    for k in raw:
        if k not in known:
            raise SpecError(src, fld, f"unknown option '{k}'; known: {sorted(known)}")
    opts = SimulationOptions()
    if "theta_true" in raw:
        tt = raw["theta_true"]
        if not isinstance(tt, dict) or set(tt) != set(spec.parameters):
            raise SpecError(
                src,
                fld,
                f"theta_true must give every parameter {list(spec.parameters)}, e.g. "
                "theta_true = { theta1 = 0.2, ... }",
            )
        for t, v in tt.items():
            lo, hi = spec.parameters[t]
            if not _number(v) or not lo <= v <= hi:
                raise SpecError(
                    src, fld, f"theta_true {t} = {v!r} must be a number in [{lo}, {hi}]"
                )
        opts.theta_true = {t: float(tt[t]) for t in spec.parameters}
    for key in ("x0", "x0_offset"):
        if key in raw:
            v = raw[key]
            if not (isinstance(v, list) and len(v) == spec.n and all(_number(e) for e in v)):
                raise SpecError(src, fld, f"{key} must be a list of {spec.n} numbers {spec.states}")
            setattr(opts, key, [float(e) for e in v])
    if "x0" in raw and "x0_offset" in raw:
        raise SpecError(src, fld, "give x0 or x0_offset, not both")
    for key in ("t_final", "rate"):
        if key in raw:
            if not (_number(raw[key]) and raw[key] > 0):
                raise SpecError(src, fld, f"{key} must be a number > 0")
            setattr(opts, key, float(raw[key]))
    if "estimator" in raw:
        if raw["estimator"] not in ESTIMATORS:
            raise SpecError(
                src, fld, f"estimator = {raw['estimator']!r} is not one of {list(ESTIMATORS)}"
            )
        opts.estimator = raw["estimator"]
    if "controller" in raw:
        if raw["controller"] not in CONTROLLERS:
            raise SpecError(
                src, fld, f"controller = {raw['controller']!r} is not one of {list(CONTROLLERS)}"
            )
        opts.controller = raw["controller"]
    if "estimator_options" in raw:
        eo = raw["estimator_options"]
        known_opts = {k for opts in ESTIMATOR_OPTIONS.values() for k in opts}
        if (
            not isinstance(eo, dict)
            or set(eo) - known_opts
            or not all(_number(v) and v > 0 for v in eo.values())
        ):
            raise SpecError(
                src, fld, f"estimator_options must be a table of {sorted(known_opts)} = number > 0"
            )
        opts.estimator_options = {k: float(v) for k, v in eo.items()}
    if "schedule" in raw:
        v = raw["schedule"]
        if not (
            isinstance(v, list)
            and len(v) == 2
            and all(_number(e) and e >= 0 for e in v)
            and v[0] < v[1]
        ):
            raise SpecError(
                src, fld, "schedule must be [start, end] with 0 <= start < end (seconds)"
            )
        opts.schedule = (float(v[0]), float(v[1]))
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
        elif _number(v):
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
    x = sympy.symbols(spec.states)
    th = [sympy.Symbol(t) for t in spec.parameters]
    # θ̂̇ᵢ as "d<name>/dt": not an identifier, so no declared name can be the same symbol
    thd = [sympy.Symbol(f"d{t}/dt") for t in spec.parameters]
    solved = [u for u in spec.inputs if u not in ref.given_inputs]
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
    solved_rows = {spec.states.index(s) for s in ref.solved_rows}
    # every prescribed state outside the solved rows must satisfy its own row identically
    xd = {x[i]: ref.prescribed.get(s, x[i]) for i, s in enumerate(spec.states)}
    F = spec.f + (spec.D * sympy.Matrix(th) if spec.p else sympy.zeros(spec.n, 1))
    for s, e in ref.prescribed.items():
        i = spec.states.index(s)
        if i in solved_rows:
            continue
        rhs = F[i].subs(xd)
        for j, u in enumerate(spec.inputs):
            if spec.B[i, j] != 0:
                rhs += spec.B[i, j] * ref.given_inputs[u]
        lhs = sympy.diff(e, T) + sum(sympy.diff(e, th[k]) * thd[k] for k in range(spec.p))
        residual = sympy.simplify(sympy.expand(lhs - rhs))
        if residual != 0:
            raise SpecError(
                src,
                fld,
                f"{s} = {raw[s]!r} does not satisfy its row d{s}/dt = {F[i]}: residual "
                f"{residual}; prescribe it consistently or make it a number",
            )
    return ref
