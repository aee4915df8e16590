"""System specs (TOML): ẋ = f(x) + D(x)θ + B u, the state box X, metric and synthesis options.

Reading a spec extracts f, D and B symbolically (docs/math.md) and checks everything a later
step relies on, so that a mistake is reported once, as one line naming the file, the field
and the fix.
"""

from __future__ import annotations

import functools
import keyword
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import sympy

from .coordinates import Coordinates
from .errors import SpecError
from .expressions import CONSTANTS, FUNCTIONS, ExpressionError, parse
from .limits import exceeded, limit, read_bounded
from .surrogates import find as find_surrogates

MODES = ("rigorous", "paper")
PARAMETERS_AS = ("continuous", "grid")
OBJECTIVES = ("gamma", "condition")
REMAINDERS = ("vertices", "dominated")
C2_FORMS = ("strong", "weak")
UNCERTAINTY = ("auto", "vertices", "dominated")
SOLVERS = ("clarabel", "scs")
#: option -> the limit of arccm.limits that bounds it
_LIMITED = {
    ("metric", "degree"): "w_degree",
    ("metric", "parameter_degree"): "parameter_degree",
    ("metric", "surrogate_degree"): "surrogate_degree",
    ("metric", "grid"): "grid_points",
    ("synthesis", "multiplier_degree"): "multiplier_degree",
    ("synthesis", "bisection_steps"): "bisection_steps",
}


@dataclass
class MetricOptions:
    degree: int = 4
    parameter_degree: int = 2
    parameters: list[str] | None = None  # metric parameters; None: those on unmatched rows
    states: list[str] | None = None  # states W depends on; None: every unactuated state
    # C2: "strong" (W independent of the actuated states: the geodesic feedback u_d + ∫Kγ_s)
    # or "weak" (only W's unactuated block is; C1 in the B⊥ form; plain CCMs, min-norm feedback)
    c2: str = "strong"
    # "continuous": the metric parameters are SOS indeterminates on Θ (every θ certified);
    # "grid": C1–C3 at the points of a grid with ``grid`` points per metric parameter
    parameters_as: str = "continuous"
    grid: int = 21
    # a non-polynomial term of one state in an unactuated row: a Chebyshev surrogate of this
    # degree, or of the smallest degree whose remainder bounds are below the tolerance
    surrogate_degree: int | None = None
    # the smallest degree with remainder bounds at most this; None: 1e-2·λ (the remainder of
    # the Jacobian then costs about 1 % of the rate 2λ, arccm.synthesis.base)
    surrogate_tolerance: float | None = None
    # how C1 covers the surrogates' remainders ρ when it should differ from
    # [synthesis] uncertainty: "vertices" or "dominated" (None: as uncertainty)
    remainders: str | None = None


@dataclass
class SynthesisOptions:
    lam: float | list[float] = 0.5
    mu: float | list[float] = 0.5
    adaptation_rate: float | None = None  # r = max Σ|θ̂̇ᵢ| for the (λ, μ) search
    w_lo: float = 0.01
    w_hi: float = 1.0
    # ε in C1 ⪯ −εI etc., relative: ε = margin·w_lo for the bounds, ·2λ·w_lo for C1,
    # ·μ·w_lo for C3 (Formulation.margins)
    margin: float = 3e-2
    gamma_min: float = 1e-3  # lower bound on γ (upper bound 1/γ_min on β = 1/γ)
    matched_damping: float = 1.0  # c in paper mode: C1's matched block is −c I (docs/math.md)
    max_damping: float = 30.0  # rigorous mode: c is a decision variable in [0, max_damping]
    # rigorous mode: a second solve minimises c with γ ≤ (1 + damping_slack)·γ* (0: skip it)
    damping_slack: float = 0.05
    # rigorous mode: |θ̂ᵢ − ϑᵢ| ≤ eᵢ covered by C1-R (default: the full width of Θᵢ)
    estimation_error: dict[str, float] | None = None
    bisection_steps: int = 7
    mode: str = "rigorous"
    # "gamma": max β = 1/γ (default with unmatched parameters); "condition": min w_hi with
    # w_lo fixed, the tube-size objective of the CCM literature (default without)
    objective: str | None = None
    solver: str = "clarabel"
    # degree of the Putinar multipliers σ_k: "auto" (per row, from the degree d of the
    # polynomial certified: σ_k of degree 2·max(1, ⌊d/4⌋), at most the full d − 2), "full"
    # (d − 2) or a number
    multiplier_degree: int | str | None = "auto"
    # how C1 covers the variables it is multi-affine in (arccm.synthesis.uncertainty)
    uncertainty: str = "auto"
    # exploit sign symmetries of the data (lossless: invariant W, split Gram blocks, orbits)
    symmetry: bool = True


@dataclass
class SystemSpec:
    """A parsed, validated system spec."""

    name: str
    source: str
    states: list[str]
    inputs: list[str]
    parameters: dict[str, tuple[float, float]]
    dynamics: dict[str, str]
    domain: dict[str, tuple[float, float]]
    metric: MetricOptions
    synthesis: SynthesisOptions
    raw: dict
    warnings: list[str] = field(default_factory=list)
    reference: object = field(repr=False, default=None)  # scenario.ReferenceSpec or None
    simulation: object = field(repr=False, default=None)  # scenario.SimulationOptions
    f: sympy.Matrix = field(repr=False, default=None)
    D: sympy.Matrix = field(repr=False, default=None)
    B: sympy.Matrix = field(repr=False, default=None)
    # z = T x when B acts on more than m rows (arccm.coordinates), else None
    coordinates: object = field(repr=False, default=None)
    # on a spec already transformed to z: the Coordinates it came from (the bounds on W hold
    # for W_x = T⁻¹ W T⁻ᵀ)
    transformed_by: object = field(repr=False, default=None)

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return len(self.inputs)

    @property
    def p(self) -> int:
        return len(self.parameters)

    @property
    def symbols(self):
        """(x, θ) sympy symbols in spec order."""
        return sympy.symbols(self.states), sympy.symbols(list(self.parameters)) if self.p else []

    @property
    def actuated(self) -> list[int]:
        """The m rows R the inputs act on (in the coordinates z = T x when B acts on more
        rows, :mod:`arccm.coordinates`)."""
        if self.coordinates is not None:
            return list(self.coordinates.rows)
        return [i for i in range(self.n) if any(self.B[i, j] != 0 for j in range(self.m))]

    @property
    def unactuated(self) -> list[int]:
        return [i for i in range(self.n) if i not in self.actuated]

    @property
    def estimation_error(self) -> dict[str, float]:
        """eᵢ such that C1-R covers |θ̂ᵢ − ϑᵢ| ≤ eᵢ (default: the full width of Θᵢ)."""
        given = self.synthesis.estimation_error or {}
        return {t: min(given.get(t, hi - lo), hi - lo) for t, (lo, hi) in self.parameters.items()}

    @property
    def metric_parameters(self) -> list[str]:
        if self.metric.parameters is not None:
            return list(self.metric.parameters)
        U = self.unactuated
        D = self.input_coordinates.D
        return [th for i, th in enumerate(self.parameters) if any(D[r, i] != 0 for r in U)]

    @functools.cached_property
    def input_coordinates(self) -> SystemSpec:
        """This spec in the coordinates where B acts on m rows: itself, or its transform
        z = T x (:mod:`arccm.coordinates`), computed once."""
        return self.coordinates.transform(self) if self.coordinates is not None else self


def load_spec(path: str | Path) -> SystemSpec:
    """Read and validate a spec file."""
    path = Path(path)
    source = path.name
    try:
        text = read_bounded(path, "spec_bytes")
    except FileNotFoundError:
        raise SpecError(str(path), "", "file not found") from None
    except IsADirectoryError:
        raise SpecError(str(path), "", "is a folder, not a spec file") from None
    except UnicodeDecodeError:
        raise SpecError(str(path), "", "is not a text file (not UTF-8); is it a spec?") from None
    except OSError as exc:
        raise SpecError(str(path), "", f"cannot be read ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(source, "", f"is not valid TOML: {exc}") from None
    except (RecursionError, MemoryError):
        raise SpecError(source, "", "is nested too deeply to be a spec") from None
    data.setdefault("name", path.stem)
    return parse_spec(data, source)


def parse_spec(data: dict, source: str = "spec") -> SystemSpec:
    """Validate a spec given as a dict (the TOML document) and extract f, D, B."""
    known = {
        "name",
        "states",
        "inputs",
        "parameters",
        "dynamics",
        "domain",
        "metric",
        "synthesis",
        "reference",
        "simulation",
    }
    extra = sorted(set(data) - known)
    if extra:
        raise SpecError(source, "", f"unknown key '{extra[0]}'; known keys: {sorted(known)}")
    name = data.get("name", "system")
    if not isinstance(name, str):
        raise SpecError(source, "name", "must be a string")
    states = _names(data, "states", source, required=True)
    inputs = _names(data, "inputs", source, required=True)
    params_raw = data.get("parameters", {})
    if not isinstance(params_raw, dict):
        raise SpecError(source, "parameters", "must be a table of name = [low, high]")
    for key, count, top in (
        ("states", len(states), "states"),
        ("parameters", len(params_raw), "parameters"),
    ):
        if count > limit(top):
            raise SpecError(source, key, exceeded(top, count))
    parameters = {k: _interval(v, source, "parameters", k) for k, v in params_raw.items()}
    for k in parameters:
        _check_identifier(k, source, "parameters")
    seen: dict[str, str] = {}
    for kind, names in (("state", states), ("input", inputs), ("parameter", list(parameters))):
        for nm in names:
            if nm in seen:
                raise SpecError(source, "", f"'{nm}' is declared as {seen[nm]} and as {kind}")
            seen[nm] = kind
    dyn = data.get("dynamics")
    if not isinstance(dyn, dict):
        raise SpecError(source, "dynamics", "missing: give one right-hand side per state")
    for s in states:
        if s not in dyn:
            raise SpecError(source, "dynamics", f"no right-hand side for state '{s}'")
    for k in dyn:
        if k not in states:
            raise SpecError(source, "dynamics", f"'{k}' is not a declared state {states}")
    dom_raw = data.get("domain")
    if not isinstance(dom_raw, dict):
        raise SpecError(source, "domain", "missing: give an interval [low, high] for every state")
    for k in dom_raw:
        if k not in states:
            raise SpecError(source, "domain", f"'{k}' is not a declared state {states}")
    domain = {}
    for s in states:
        if s not in dom_raw:
            raise SpecError(source, "domain", f"state '{s}' has no interval; add {s} = [low, high]")
        domain[s] = _interval(dom_raw[s], source, "domain", s)
    metric = _options(MetricOptions, data.get("metric", {}), source, "metric")
    synthesis = _options(SynthesisOptions, data.get("synthesis", {}), source, "synthesis")
    spec = SystemSpec(
        name=name,
        source=source,
        states=states,
        inputs=inputs,
        parameters=parameters,
        dynamics={s: dyn[s] for s in states},
        domain=domain,
        metric=metric,
        synthesis=synthesis,
        raw=data,
    )
    _extract(spec)
    _check_options(spec)
    from .scenario import parse_reference, parse_simulation

    spec.simulation = parse_simulation(spec, data.get("simulation", {}))
    if "reference" in data:
        spec.reference = parse_reference(spec, data["reference"])
    return spec


# ---- helpers ------------------------------------------------------------------------------
def _check_identifier(nm, source, fld):
    if (
        not isinstance(nm, str)
        or not nm.isascii()
        or not nm.isidentifier()
        or keyword.iskeyword(nm)
    ):
        raise SpecError(source, fld, f"{nm!r} is not a valid name (ASCII letters, digits, _)")
    if nm in FUNCTIONS or nm in CONSTANTS:
        raise SpecError(source, fld, f"'{nm}' is the name of a function; choose another name")


def _names(data, key, source, required):
    val = data.get(key)
    if val is None:
        if required:
            raise SpecError(source, key, f'missing: give a list of names, e.g. {key} = ["..."]')
        return []
    if not isinstance(val, list) or not val:
        raise SpecError(source, key, "must be a non-empty list of names")
    for nm in val:
        _check_identifier(nm, source, key)
    if len(set(val)) != len(val):
        raise SpecError(source, key, "names must be unique")
    return list(val)


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _interval(v, source, fld, key):
    if not (isinstance(v, list) and len(v) == 2 and all(_number(t) for t in v)):
        raise SpecError(source, fld, f"{key} must be an interval [low, high] of two numbers")
    lo, hi = float(v[0]), float(v[1])
    if not math.isfinite(hi - lo):
        raise SpecError(
            source, fld, f"{key} = [{v[0]}, {v[1]}] is too wide (its width overflows a float)"
        )
    if not lo < hi:
        what = "empty" if lo == hi else "inverted"
        raise SpecError(
            source, fld, f"{key} = [{v[0]}, {v[1]}] is {what}; write [low, high] with low < high"
        )
    return lo, hi


def _options(cls, raw, source, fld):
    if not isinstance(raw, dict):
        raise SpecError(source, fld, "must be a table")
    defaults = cls()
    names = set(cls.__dataclass_fields__)
    for k in raw:
        if k not in names:
            raise SpecError(source, fld, f"unknown option '{k}'; known: {sorted(names)}")
    values = {}
    for k, v in raw.items():
        default = getattr(defaults, k)
        if k in ("lam", "mu"):
            if _number(v) and v > 0:
                values[k] = float(v)
            elif (
                isinstance(v, list)
                and len(v) == 2
                and all(_number(t) and t > 0 for t in v)
                and v[0] < v[1]
            ):
                values[k] = [float(v[0]), float(v[1])]
            else:
                raise SpecError(
                    source, fld, f"{k} must be a positive number or an interval [low, high]"
                )
        elif k == "parameters":
            if not (isinstance(v, list) and all(isinstance(t, str) for t in v)):
                raise SpecError(source, fld, "parameters must be a list of parameter names")
            values[k] = list(v)
        elif k == "states":
            if not (isinstance(v, list) and all(isinstance(t, str) for t in v)):
                raise SpecError(source, fld, "states must be a list of state names")
            values[k] = list(v)
        elif k == "estimation_error":
            if not (
                isinstance(v, dict)
                and all(isinstance(t, str) and _number(e) and e > 0 for t, e in v.items())
            ):
                raise SpecError(
                    source,
                    fld,
                    "estimation_error must be a table name = bound > 0, e.g. { theta3 = 0.3 }",
                )
            values[k] = {t: float(e) for t, e in v.items()}
        elif k in (
            "mode",
            "solver",
            "parameters_as",
            "objective",
            "remainders",
            "uncertainty",
            "c2",
        ):
            allowed = {
                "c2": C2_FORMS,
                "remainders": REMAINDERS,
                "uncertainty": UNCERTAINTY,
                "mode": MODES,
                "solver": SOLVERS,
                "parameters_as": PARAMETERS_AS,
                "objective": OBJECTIVES,
            }[k]
            if v not in allowed:
                raise SpecError(source, fld, f"{k} = {v!r} is not one of {list(allowed)}")
            values[k] = v
        elif isinstance(default, bool):
            if not isinstance(v, bool):
                raise SpecError(source, fld, f"{k} must be true or false")
            values[k] = v
        elif k == "multiplier_degree" and v in ("full", "auto"):
            values[k] = None if v == "full" else "auto"  # None: the largest degree
        elif (
            isinstance(default, int)
            and not isinstance(default, bool)
            or k in ("multiplier_degree", "surrogate_degree")
        ):
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                extra = ' (or "auto" or "full")' if k == "multiplier_degree" else ""
                raise SpecError(source, fld, f"{k} must be a non-negative integer{extra}")
            values[k] = v
            top = _LIMITED.get((fld, k))
            if top and v > limit(top):
                raise SpecError(source, fld, exceeded(top, v, k))
        else:
            if not (_number(v) and v >= 0):
                raise SpecError(source, fld, f"{k} must be a non-negative number")
            values[k] = float(v)
    return cls(**{**defaults.__dict__, **values})


def _parse(expr_text, spec: SystemSpec, state: str):
    names = spec.states + spec.inputs + list(spec.parameters)
    try:
        return parse(expr_text, names)
    except ExpressionError as exc:
        msg = str(exc)
        if "which is not a declared name" in msg:
            msg = msg.replace("a declared name", "a declared state, input or parameter")
        raise SpecError(spec.source, "dynamics", f"{state} {msg}") from None


def _extract(spec: SystemSpec) -> None:
    """f, D, B from the dynamics; checks affinity in u and θ and the supported structure."""
    u = sympy.symbols(spec.inputs)
    th = sympy.symbols(list(spec.parameters)) if spec.p else []
    lin = list(u) + list(th)
    f = sympy.zeros(spec.n, 1)
    D = sympy.zeros(spec.n, spec.p)
    B = sympy.zeros(spec.n, spec.m)
    for i, s in enumerate(spec.states):
        expr = sympy.expand(_parse(spec.dynamics[s], spec, s))
        _check_affine(expr, lin, spec, s)
        for j, a in enumerate(u):
            B[i, j] = sympy.diff(expr, a)
        for j, a in enumerate(th):
            D[i, j] = sympy.diff(expr, a)
        f[i] = sympy.expand(expr.subs({a: 0 for a in lin}))
    for i in range(spec.n):
        for j in range(spec.m):
            if B[i, j].free_symbols:
                raise SpecError(
                    spec.source,
                    "dynamics",
                    f"input '{spec.inputs[j]}' enters {spec.states[i]} with the state-dependent "
                    f"factor {B[i, j]}; arccm needs a constant input matrix B",
                )
    spec.f, spec.D, spec.B = f, D, B
    for j, name in enumerate(spec.inputs):
        if all(B[i, j] == 0 for i in range(spec.n)):
            raise SpecError(
                spec.source,
                "inputs",
                f"'{name}' appears in no right-hand side; remove it from inputs or use it",
            )
    for j, t in enumerate(spec.parameters):
        if all(D[i, j] == 0 for i in range(spec.n)):
            spec.warnings.append(
                f"{spec.source}: [parameters] {t} appears in no right-hand side; it has no effect"
            )
    _check_finite_on_domain(spec, f, D)
    try:
        spec.coordinates = Coordinates.for_input_matrix(np.array(B, dtype=float))
    except ValueError:
        raise SpecError(
            spec.source,
            "dynamics",
            f"the input matrix B = {B.tolist()} has dependent columns: arccm needs a constant B "
            "of full column rank; merge inputs that act alike",
        ) from None
    # the structure below is that of the coordinates in which B acts on m rows
    f, D = spec.input_coordinates.f, spec.input_coordinates.D
    for i in spec.unactuated:
        try:  # θ·g(x) too: a parameter factor's non-polynomial terms get surrogates as f's
            find_surrogates([f[i], *(D[i, j] for j in range(spec.p))], spec.states)
        except ValueError as exc:
            where = " (in z = T x, where B acts on m rows)" if spec.coordinates else ""
            raise SpecError(spec.source, "dynamics", f"{spec.states[i]}{where}: {exc}") from None
    if not spec.unactuated:
        raise SpecError(
            spec.source, "inputs", "every state is actuated; there is nothing to certify"
        )


def _check_affine(expr, lin, spec: SystemSpec, state: str) -> None:
    """``expr`` (expanded) must be affine in the inputs and parameters ``lin`` jointly: a
    polynomial of total degree at most 1 in them, with any coefficients in the states."""
    if not lin or not expr.free_symbols & set(lin):
        return
    bad = None
    try:
        poly = sympy.Poly(expr, *lin)
    except sympy.PolynomialError:
        bad = next((a for a in lin if not _polynomial_in(expr, a)), lin[0])
        pair = f"'{bad}'"
    else:
        for mono in poly.monoms():
            if sum(mono) > 1:
                used = [str(a) for a, k in zip(lin, mono, strict=True) if k]
                pair = f"'{used[0]}'" if len(used) == 1 else f"'{used[0]}' and '{used[1]}' together"
                bad = used
                break
    if bad is not None:
        raise SpecError(
            spec.source,
            "dynamics",
            f"{state} is not affine in {pair}; the dynamics must have the form "
            "f(x) + D(x)·theta + B(x)·u",
        )


def _polynomial_in(expr, symbol) -> bool:
    try:
        sympy.Poly(expr, symbol)
    except sympy.PolynomialError:
        return False
    return True


def _check_options(spec: SystemSpec) -> None:
    mp = spec.metric.parameters
    if mp is not None:
        for t in mp:
            if t not in spec.parameters:
                raise SpecError(
                    spec.source,
                    "metric",
                    f"parameters names '{t}', which is not a declared parameter",
                )
    weak = spec.metric.c2 == "weak"
    for st in spec.metric.states or []:
        if st not in spec.states:
            raise SpecError(
                spec.source, "metric", f"states names '{st}', which is not a declared state"
            )
        if spec.states.index(st) in spec.actuated and not weak:
            raise SpecError(
                spec.source,
                "metric",
                f"states names '{st}', an actuated state: under C2 in its strong form (the "
                f"default) W depends only on the unactuated states "
                f'{[spec.states[i] for i in spec.unactuated]}; c2 = "weak" lets W\'s actuated '
                "rows and columns depend on it (plain CCMs, the min-norm controller)",
            )
    if weak and spec.p:
        raise SpecError(
            spec.source,
            "metric",
            'c2 = "weak" is for plain CCMs (no [parameters]): the aRCCM certificate C1-R and '
            "its feedback need C2 in its strong form; remove c2 or the parameters",
        )
    if weak and spec.coordinates is not None:
        raise SpecError(
            spec.source,
            "metric",
            'c2 = "weak" needs B to act on m rows directly (one input per actuated state); '
            "this B acts on more rows",
        )
    for t in spec.synthesis.estimation_error or {}:
        if t not in spec.parameters:
            raise SpecError(
                spec.source,
                "synthesis",
                f"estimation_error names '{t}', which is not a declared parameter {list(spec.parameters)}",
            )
    if spec.metric.grid < 2 and spec.metric_parameters:
        raise SpecError(
            spec.source, "metric", "grid must be at least 2 points per metric parameter"
        )
    syn = spec.synthesis
    if isinstance(syn.lam, list) and isinstance(syn.mu, list) and syn.adaptation_rate is None:
        raise SpecError(
            spec.source,
            "synthesis",
            "searching both lam and mu maximises 2*lam - mu*r; give adaptation_rate = r",
        )
    if not 0 < syn.w_lo < syn.w_hi:
        raise SpecError(spec.source, "synthesis", "need 0 < w_lo < w_hi")
    if spec.metric.surrogate_tolerance is not None and not spec.metric.surrogate_tolerance > 0:
        raise SpecError(spec.source, "metric", "surrogate_tolerance must be > 0")
    for name in ("gamma_min", "margin"):
        if not getattr(syn, name) > 0:
            raise SpecError(spec.source, "synthesis", f"{name} must be > 0")
    if syn.mode == "rigorous" and not syn.max_damping > 0:
        raise SpecError(spec.source, "synthesis", "max_damping must be > 0")


def check_rates(lam, mu, adaptation_rate, source: str) -> None:
    """λ and μ given as overrides: a number > 0 or [low, high] with 0 < low < high."""
    for name, v in (("lam", lam), ("mu", mu)):
        ok = (_number(v) and v > 0) or (
            isinstance(v, list)
            and len(v) == 2
            and all(_number(t) and t > 0 for t in v)
            and v[0] < v[1]
        )
        if v is not None and not ok:
            raise SpecError(
                source,
                "synthesis",
                f"{name} = {v!r} must be a number > 0 or [low, high] with 0 < low < high",
            )
    if isinstance(lam, list) and isinstance(mu, list) and adaptation_rate is None:
        raise SpecError(
            source,
            "synthesis",
            "searching both lam and mu maximises 2*lam - mu*r; give adaptation_rate = r "
            "(or --adaptation-rate R)",
        )


def _check_finite_on_domain(spec: SystemSpec, f, D) -> None:
    """f and D must be finite on X: evaluated at the corners, the centre and 4096 points."""
    x = sympy.symbols(spec.states)
    lo = np.array([spec.domain[s][0] for s in spec.states])
    hi = np.array([spec.domain[s][1] for s in spec.states])
    rng = np.random.default_rng(0)
    corners = lo + (hi - lo) * ((np.arange(2 ** min(spec.n, 12))[:, None] >> np.arange(spec.n)) & 1)
    pts = np.vstack([corners, 0.5 * (lo + hi), lo + (hi - lo) * rng.random((4096, spec.n))])
    for i, s in enumerate(spec.states):
        for part in [f[i], *(D[i, j] for j in range(spec.p))]:
            if not part.free_symbols:
                continue
            fn = sympy.lambdify(x, part, modules="numpy")
            with np.errstate(all="ignore"):
                val = np.broadcast_to(np.asarray(fn(*pts.T), dtype=complex), pts.shape[:1])
            bad = ~np.isfinite(val) | (np.abs(val.imag) > 0)
            if bad.any():
                at = np.round(pts[np.argmax(bad)], 4).tolist()
                raise SpecError(
                    spec.source,
                    "dynamics",
                    f"{s} is not finite and real on the domain (its term {part} at x = {at}); "
                    "shrink [domain] so that every function is defined on it",
                )
