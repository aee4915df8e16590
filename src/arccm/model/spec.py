"""System specs (TOML): ẋ = f(x) + D(x)θ + B u + B_w(x) w, the state box X, outputs
z = C x + D_z u, metric and synthesis options.

Reading a spec extracts f, D and B symbolically (docs/math.md) and checks everything a later
step relies on, so that a mistake is reported once, as one line naming the file, the field
and the fix.
"""

from __future__ import annotations

import functools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import sympy

from ..errors import SpecError, did_you_mean
from ..limits import exceeded, limit, read_bounded
from . import input_map, state_coordinates, toml_text
from .coordinates import Coordinates
from .expressions import ExpressionError, check_identifier, parse
from .option_checks import check_options
from .options import MetricOptions, SynthesisOptions, is_number, read_options
from .outputs import read_disturbances, read_outputs
from .surrogates import find as find_surrogates


@dataclass
class SystemSpec:
    """A parsed, validated system spec (from :func:`load_spec`, :func:`parse_spec` or
    :class:`arccm.System`).

    Attributes
    ----------
    name, source : str
        The system's name and where it came from (a file name, or ``System('name')``).
    states, inputs : list of str
        The state and input names, in order.
    parameters : dict
        ``{name: (low, high)}``: Θ.
    dynamics : dict
        ``{state: expression text}`` as given.
    domain : dict
        ``{state: (low, high)}``: X.
    metric, synthesis : MetricOptions, SynthesisOptions
        The ``[metric]`` and ``[synthesis]`` options (docs/spec.md).
    raw : dict
        The spec's data as read (what :meth:`to_toml` writes).
    warnings : list of str
        What reading it noticed (printed by the CLI).
    reference, simulation : ReferenceSpec, SimulationOptions
        The ``[reference]`` and ``[simulation]`` sections.
    f, D, B : sympy.Matrix
        ẋ = f(x) + D(x)θ + B u (+ B_w(x) w).
    disturbances : dict
        ``{name: w̄}``: the box |wᵢ| ≤ w̄ᵢ of the external disturbances (``[disturbances]``).
    Bw : sympy.Matrix
        B_w(x), n × (number of disturbances): the column of each disturbance.
    outputs : dict
        ``{name: expression text or list of them}``: the outputs z = C x + D_z u whose tubes
        are certified (a list is one channel).
    output_matrices : dict
        ``{name: (C, D_z)}``: each output's rows, (k, n) and (k, m) arrays.
    input_map : sympy.Matrix or None
        G(x) when the inputs enter as B(x) u = [0; G(x)] u (:mod:`arccm.model.input_map`):
        then ``B`` is [0; I], the input of v = G(x) u.
    coordinates : Coordinates or None
        z = T x when B acts on more than m rows.
    transformed_by : Coordinates or None
        On a spec already in z: the change it came from.
    """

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
    input_map: sympy.Matrix = field(repr=False, default=None)  # G(x) of B(x) = [0; G(x)]
    # z = T x when B acts on more than m rows (arccm.model.coordinates), else None
    coordinates: object = field(repr=False, default=None)
    # on a spec already transformed to z: the Coordinates it came from (the bounds on W hold
    # for W_x = T⁻¹ W T⁻ᵀ)
    transformed_by: object = field(repr=False, default=None)
    disturbances: dict[str, float] = field(default_factory=dict)
    Bw: sympy.Matrix = field(repr=False, default=None)
    outputs: dict[str, str] = field(default_factory=dict)
    output_matrices: dict = field(repr=False, default_factory=dict)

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
    def q(self) -> int:
        """The number of external disturbances."""
        return len(self.disturbances)

    @property
    def disturbance_norm(self) -> float:
        """w̄ = max |w|₂ over the disturbance box (its corner)."""
        return math.sqrt(sum(b * b for b in self.disturbances.values()))

    @property
    def symbols(self):
        """(x, θ) sympy symbols in spec order."""
        return sympy.symbols(self.states), sympy.symbols(list(self.parameters)) if self.p else []

    @property
    def actuated(self) -> list[int]:
        """The m rows R the inputs act on (in the coordinates z = T x when B acts on more
        rows, :mod:`arccm.model.coordinates`)."""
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

    def to_toml(self) -> str:
        """The spec as TOML text: ``load_spec`` of it gives this system back."""
        return toml_text.dumps(self.raw)

    def drift(self, theta) -> sympy.Matrix:
        """F_θ(x) = f(x) + D(x)θ for these θ.

        Parameters
        ----------
        theta : sequence of sympy expressions
            One per parameter (symbols, or expressions such as θ̂ + δ).
        """
        return self.f + self.D * sympy.Matrix(list(theta)) if self.p else self.f

    def uncertain_term(self, theta) -> sympy.Matrix:
        """D(x)θ for these θ (a zero column without parameters).

        Parameters
        ----------
        theta : sequence of sympy expressions
            One per parameter.
        """
        return self.D * sympy.Matrix(list(theta)) if self.p else sympy.zeros(self.n, 1)

    @property
    def feedback(self) -> str:
        """Y's form: "none" (weak C2), "polynomial" or "matched_cancellation" ([metric]
        feedback; by default polynomial when an output contains an input and it can be)."""
        if self.metric.c2 == "weak":
            return "none"
        can = self.synthesis.mode == "rigorous" and self.coordinates is None
        inputs = can and any(d.any() for _, d in self.output_matrices.values())
        return self.metric.feedback or ("polynomial" if inputs else "matched_cancellation")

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
        z = T x (:mod:`arccm.model.coordinates`), computed once."""
        return self.coordinates.transform(self) if self.coordinates is not None else self


def load_spec(path: str | Path) -> SystemSpec:
    """Read and validate a spec file.

    Parameters
    ----------
    path : str or Path
        A TOML spec (docs/spec.md).

    Returns
    -------
    SystemSpec

    Raises
    ------
    SpecError
        One line naming the file, the field and the fix.
    """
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
    """Validate a spec given as a dict (the TOML document) and extract f, D, B.

    Parameters
    ----------
    data : dict
        The spec's content, as ``tomllib`` reads it.
    source : str
        What the error messages call it.

    Returns
    -------
    SystemSpec
    """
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
        "disturbances",
        "outputs",
        "coordinates",
    }
    if extra := sorted(set(data) - known):
        hint = did_you_mean(extra[0], known)
        raise SpecError(source, "", f"unknown key '{extra[0]}'{hint}; known keys: {sorted(known)}")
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
        check_identifier(k, source, "parameters")
    disturbances = read_disturbances(data.get("disturbances", {}), source)
    seen: dict[str, str] = {}
    for kind, names in (
        ("state", states),
        ("input", inputs),
        ("parameter", list(parameters)),
        ("disturbance", list(disturbances)),
    ):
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
    metric = read_options(MetricOptions, data.get("metric", {}), source, "metric")
    synthesis = read_options(SynthesisOptions, data.get("synthesis", {}), source, "synthesis")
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
        disturbances=disturbances,
    )
    if (in_z := _extract(spec)) is not None:
        rewritten = parse_spec(in_z, source)
        rewritten.warnings.insert(0, state_coordinates.notice(rewritten))
        return rewritten
    read_outputs(spec, data.get("outputs", {}))
    state_coordinates.check_record(spec, data.get("coordinates"))
    check_options(spec)
    from .scenario import parse_reference, parse_simulation

    spec.simulation = parse_simulation(spec, data.get("simulation", {}))
    if "reference" in data:
        spec.reference = parse_reference(spec, data["reference"])
    return spec


# ---- helpers ------------------------------------------------------------------------------
def _names(data, key, source, required):
    val = data.get(key)
    if val is None:
        if required:
            raise SpecError(source, key, f'missing: give a list of names, e.g. {key} = ["..."]')
        return []
    if not isinstance(val, list) or (not val and key != "inputs"):
        raise SpecError(source, key, "must be a non-empty list of names")
    for nm in val:
        check_identifier(nm, source, key)
    if len(set(val)) != len(val):
        raise SpecError(source, key, "names must be unique")
    return list(val)


def _interval(v, source, fld, key):
    if not (isinstance(v, list) and len(v) == 2 and all(is_number(t) for t in v)):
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


def _parse(expr_text, spec: SystemSpec, state: str):
    names = spec.states + spec.inputs + list(spec.parameters) + list(spec.disturbances)
    try:
        return parse(expr_text, names)
    except ExpressionError as exc:
        msg = str(exc)
        if "which is not a declared name" in msg:
            kinds = (
                "state, input, parameter or disturbance" if spec.q else "state, input or parameter"
            )
            msg = msg.replace("a declared name", f"a declared {kinds}")
        raise SpecError(spec.source, "dynamics", f"{state} {msg}") from None


def _extract(spec: SystemSpec) -> dict | None:
    """f, D, B from the dynamics; checks affinity in u and θ and the supported structure. The
    spec's data in z instead when B(x) acts on more rows than inputs (:mod:`.state_coordinates`)."""
    u = sympy.symbols(spec.inputs)
    th = sympy.symbols(list(spec.parameters)) if spec.p else []
    w = sympy.symbols(list(spec.disturbances)) if spec.q else []
    lin = list(u) + list(th) + list(w)
    f = sympy.zeros(spec.n, 1)
    D = sympy.zeros(spec.n, spec.p)
    B = sympy.zeros(spec.n, spec.m)
    Bw = sympy.zeros(spec.n, spec.q)
    for i, s in enumerate(spec.states):
        expr = sympy.expand(_parse(spec.dynamics[s], spec, s))
        _check_affine(expr, lin, spec, s)
        for j, a in enumerate(u):
            B[i, j] = sympy.diff(expr, a)
        for j, a in enumerate(th):
            D[i, j] = sympy.diff(expr, a)
        for j, a in enumerate(w):
            Bw[i, j] = sympy.diff(expr, a)
        f[i] = sympy.expand(expr.subs({a: 0 for a in lin}))
    B_x = B
    spec.f, spec.D, spec.Bw = f, D, Bw
    if any(b.free_symbols for b in B):  # B(x) = [0; G(x)]: the input v = G(x) u
        if (in_z := state_coordinates.rewrite(spec, B)) is not None:
            return in_z
        B, spec.input_map = input_map.split(spec, B)
    spec.B = B
    for field_, names, M, fix in (
        ("inputs", spec.inputs, B, "remove it from inputs or use it"),
        ("disturbances", list(spec.disturbances), Bw, "remove it or add it to [dynamics]"),
    ):
        for j, name in enumerate(names):
            if all(M[i, j] == 0 for i in range(spec.n)):
                raise SpecError(
                    spec.source, field_, f"'{name}' appears in no right-hand side; {fix}"
                )
    for j, t in enumerate(spec.parameters):
        if all(D[i, j] == 0 for i in range(spec.n)):
            spec.warnings.append(
                f"{spec.source}: [parameters] {t} appears in no right-hand side; it has no effect"
            )
    _check_finite_on_domain(spec, f, sympy.Matrix.hstack(D, Bw, B_x))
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
    Bw = spec.input_coordinates.Bw
    for i in spec.unactuated:
        try:  # θ·g(x) too: a parameter factor's non-polynomial terms get surrogates as f's
            parts = [f[i], *(D[i, j] for j in range(spec.p)), *(Bw[i, j] for j in range(spec.q))]
            find_surrogates(parts, spec.states)
        except ValueError as exc:
            where = " (in z = T x, where B acts on m rows)" if spec.coordinates else ""
            raise SpecError(spec.source, "dynamics", f"{spec.states[i]}{where}: {exc}") from None
    if not spec.unactuated:
        raise SpecError(
            spec.source, "inputs", "every state is actuated; there is nothing to certify"
        )


def _check_affine(expr, lin, spec: SystemSpec, state: str) -> None:
    """``expr`` (expanded) must be affine in the inputs and parameters ``lin`` jointly: a
    polynomial of total degree at most 1 in them, with any coefficients in the states (checked
    term by term, in time linear in the expression's size)."""
    if not lin or not expr.free_symbols & set(lin):
        return
    lin_set = set(lin)
    for term in sympy.Add.make_args(expr):
        used = []
        for factor in sympy.Mul.make_args(term):
            base, power = factor.as_base_exp()
            if base in lin_set and power.is_Integer and power > 0:
                used += [str(base)] * int(power)
            elif factor.free_symbols & lin_set:  # u inside a function, a root, a quotient
                bad = sorted(map(str, factor.free_symbols & lin_set))[0]
                _not_affine(spec, state, f"'{bad}'")
        if len(used) > 1:
            used.sort(key=[str(a) for a in lin].index)  # inputs first, in the spec's order
            pair = (
                f"'{used[0]}'" if len(set(used)) == 1 else f"'{used[0]}' and '{used[1]}' together"
            )
            _not_affine(spec, state, pair)


def _not_affine(spec: SystemSpec, state: str, what: str):
    raise SpecError(
        spec.source,
        "dynamics",
        f"{state} is not affine in {what}; the dynamics must have the form "
        "f(x) + D(x)·theta + B(x)·u" + (" + B_w(x)·w" if spec.q else ""),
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
        for part in [f[i], *(D[i, j] for j in range(D.shape[1]))]:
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
