"""A state-dependent change of coordinates that makes B⊥ constant (docs/math.md §2,
"B(x) on more rows than inputs").

When the inputs enter k > m rows A through B_A(x), pick m of them, R, with B_R invertible on X
and call the others P. If K(x) = B_P B_R⁻¹ depends only on the states outside A (an
underactuated mechanical system in its natural coordinates: the cart-pole, the acrobot),

    z_P = x_P − K(x) x_R,   every other state unchanged,

takes the inputs out of the P rows exactly: ż_P = ẋ_P − K ẋ_R − K̇ x_R, whose input terms
B_P − K B_R cancel and K̇ = Σ ∂K/∂xᵢ ẋᵢ runs over rows without inputs. In z the inputs act on
the rows R only, through B_R: the form B = [0; G] of :mod:`.input_map`, where B⊥ is constant
and C2 holds by construction. C1 and C2 are coordinate-free (W_x = J⁻¹ W_z J⁻ᵀ, J = ∂z/∂x,
maps each term by the same congruence), so the certificate in z is one for the original B(x).

The spec is rewritten as text: z's dynamics (rational numbers, sin/cos reduced modulo
sin² + cos² = 1), the interval hull of z(X), the scenario mapped, and a ``[coordinates]``
record of the map. Everything downstream works with the system in z.
"""

from __future__ import annotations

import itertools

import numpy as np
import sympy

from ..errors import SpecError
from . import input_map, intervals
from .expressions import ExpressionError, parse, to_text

#: at most this many choices of the rows R are tried
MAX_CHOICES = 64


def rewrite(spec, B: sympy.Matrix) -> dict | None:
    """The spec's data in z (above), or None when B(x) is not of that form."""
    A = [i for i in range(spec.n) if any(B[i, j] != 0 for j in range(spec.m))]
    if len(A) <= spec.m:
        return None
    B = B.applyfunc(_rational)  # the numbers as written, so that the inputs cancel exactly
    x = sympy.symbols(spec.states)
    found = _rows(spec, B, A, x)
    if found is None:
        return None
    R, K = found
    P = [i for i in A if i not in R]
    taken = set(spec.states) | set(spec.inputs) | set(spec.parameters) | set(spec.disturbances)
    names = {}
    for i in P:
        name = f"z_{spec.states[i]}"
        while name in taken:
            name += "_"
        names[i] = name
        taken.add(name)
    z = {i: sympy.Symbol(names[i]) for i in P}
    xR = sympy.Matrix([x[r] for r in R])
    maps = {i: x[i] - (K[k, :] * xR)[0] for k, i in enumerate(P)}  # z_P(x)
    back = {x[i]: z[i] + (K[k, :] * xR)[0] for k, i in enumerate(P)}  # x_P(z)
    rows = _rows_of(spec, B)
    dK = K.applyfunc(lambda e: sum(sympy.diff(e, x[i]) * rows[i] for i in range(spec.n)))
    dynamics = {}
    for i, s in enumerate(spec.states):
        if i in z:
            k = P.index(i)
            expr = rows[i] - (K[k, :] * sympy.Matrix([rows[r] for r in R]))[0]
            expr -= (dK[k, :] * xR)[0]
            _check_no_inputs(spec, expr, names[i])
            expr = expr.subs({u: 0 for u in sympy.symbols(spec.inputs)})
        else:
            expr = rows[i]
        dynamics[names.get(i, s)] = to_text(_simplified(expr.xreplace(back), spec))
    return _data(spec, names, maps, dynamics, back)


def notice(spec) -> str:
    """What the reader tells the user about a rewrite (printed by the CLI)."""
    maps = ", ".join(f"{z} = {x}" for z, x in record(spec)["z"].items())
    return (
        f"{spec.source}: the inputs enter more rows than there are inputs, with factors that "
        f"depend on the state; arccm works in {maps}, where they leave those rows "
        '(docs/math.md, "B(x) on more rows than inputs"): the file, the figures and the C '
        "export are in these coordinates"
    )


def record(spec) -> dict:
    """The ``[coordinates]`` table a rewritten spec carries (empty on any other spec)."""
    return spec.raw.get("coordinates", {})


def replaced_states(spec, z: np.ndarray) -> dict[str, np.ndarray]:
    """The states the rewrite replaced, x_P(z), at the rows of ``z`` (N × n, the spec's
    states); empty for any other spec."""
    table = record(spec)
    z = np.atleast_2d(np.asarray(z, dtype=float))
    out = {}
    for name, text in table.get("x", {}).items():
        fn = sympy.lambdify(sympy.symbols(spec.states), parse(text, spec.states), "numpy")
        out[name] = np.broadcast_to(fn(*z.T), z.shape[:1]).astype(float)
    return out


def _rows(spec, B, A, x):
    """(R, K): of the choices of m rows R of A with B_R proven invertible on X and
    K = B_P B_R⁻¹ free of the states in A, the one whose z_P have the tightest box (the least
    product of width(z_P) / width(x_P) over P: the certificate holds on that box); None if
    there is none."""
    A_symbols, best = {x[i] for i in A}, None
    for R in itertools.islice(itertools.combinations(A, spec.m), MAX_CHOICES):
        G = B.extract(list(R), list(range(spec.m)))
        if sympy.simplify(G.det()) == 0 or not input_map.proven_invertible(spec, G):
            continue
        P = [i for i in A if i not in R]
        K = (B.extract(P, list(range(spec.m))) * G.inv()).applyfunc(_rational)
        if any(e.free_symbols & A_symbols for e in K):
            continue
        xR = sympy.Matrix([x[r] for r in R])
        growth = 1.0
        for k, i in enumerate(P):
            lo, hi = intervals.bound(x[i] - (K[k, :] * xR)[0], spec.domain)
            growth *= (hi - lo) / (spec.domain[spec.states[i]][1] - spec.domain[spec.states[i]][0])
        if best is None or growth < best[0]:
            best = (growth, list(R), K)
    return None if best is None else best[1:]


def _rows_of(spec, B) -> list:
    """ẋᵢ = fᵢ + Dᵢθ + Bᵢ(x)u + B_wᵢw, the spec's rows as read."""
    th = sympy.Matrix(sympy.symbols(list(spec.parameters))) if spec.p else None
    w = sympy.Matrix(sympy.symbols(list(spec.disturbances))) if spec.q else None
    u = sympy.Matrix(sympy.symbols(spec.inputs))
    out = spec.f + B * u
    if th is not None:
        out += spec.D * th
    if w is not None:
        out += spec.Bw * w
    return [sympy.nsimplify(e, rational=True) for e in out]


def _rational(expr) -> sympy.Expr:
    return sympy.cancel(sympy.nsimplify(expr, rational=True))


def _check_no_inputs(spec, expr, name: str) -> None:
    for u in sympy.symbols(spec.inputs):
        if sympy.cancel(sympy.together(sympy.diff(expr, u))) != 0:
            raise SpecError(spec.source, "dynamics", f"{u} does not cancel from {name}'s row")


def _simplified(expr, spec) -> sympy.Expr:
    """``expr`` with its numbers made rational, sines and cosines of sums expanded and each
    sin/cos pair reduced modulo sin² + cos² = 1, if the result agrees with ``expr`` at sample points of X (else
    ``expr`` cancelled)."""
    exact = sympy.expand_trig(sympy.nsimplify(expr, rational=True))  # sin(a + b) into sin a…
    try:
        out = _reduce_trig(exact)
    except sympy.PolynomialError:
        out = sympy.cancel(sympy.together(exact))
    names = sorted(out.free_symbols | expr.free_symbols, key=str)
    pts = np.random.default_rng(1).uniform(-1.0, 1.0, (16, len(names)))
    f, g = (sympy.lambdify(names, e, modules="numpy") for e in (expr, out))
    with np.errstate(all="ignore"):
        a, b = np.broadcast_to(f(*pts.T), 16), np.broadcast_to(g(*pts.T), 16)
    ok = np.isfinite(a)
    if not np.allclose(a[ok], b[ok], rtol=1e-9, atol=1e-9):  # pragma: no cover
        return sympy.cancel(sympy.together(exact))
    return out


def _reduce_trig(expr) -> sympy.Expr:
    """sin(a), cos(a) as symbols s, c; numerator and denominator reduced modulo
    c² + s² − 1; cancelled; back to sin and cos."""
    args = {f.args[0] for f in expr.atoms(sympy.sin, sympy.cos)}
    pairs = {a: (sympy.Dummy("s"), sympy.Dummy("c")) for a in args}
    sub = {}
    for a, (s, c) in pairs.items():
        sub[sympy.sin(a)], sub[sympy.cos(a)] = s, c
    num, den = sympy.fraction(sympy.cancel(sympy.together(expr.xreplace(sub))))
    for s, c in pairs.values():
        circle = sympy.Poly(c**2 + s**2 - 1, c)
        num = sympy.Poly(num, c).rem(circle).as_expr()
        den = sympy.Poly(den, c).rem(circle).as_expr()
    num, den = sympy.fraction(sympy.cancel(sympy.expand(num) / sympy.expand(den)))
    content, den = sympy.expand(den).as_content_primitive()  # one form per denominator
    out = sympy.expand(num / content) / den
    return out.xreplace({v: k for k, v in sub.items()})


def _data(spec, names, maps, dynamics, back) -> dict:
    """The rewritten spec data: states, dynamics, domain, metric states, scenario, record."""
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in spec.raw.items()}
    rename = {spec.states[i]: n for i, n in names.items()}
    data["states"] = [rename.get(s, s) for s in spec.states]
    data["dynamics"] = dynamics
    domain = {s: list(spec.domain[s]) for s in spec.states}
    for i, name in names.items():
        del domain[spec.states[i]]
        domain[name] = list(intervals.bound(maps[i], spec.domain))
    data["domain"] = {rename.get(s, s): domain[rename.get(s, s)] for s in spec.states}
    metric = dict(data.get("metric", {}))
    if isinstance(metric.get("states"), list):
        metric["states"] = [rename.get(s, s) for s in metric["states"]]
        data["metric"] = metric
    for name, texts in dict(data.get("outputs", {})).items():
        used = [s for s in rename for t in np.atleast_1d(texts) if s in _names_in(str(t), spec)]
        if used:
            raise SpecError(
                spec.source,
                "outputs",
                f"{name} uses {used[0]}, which arccm replaces by {rename[used[0]]} (the inputs "
                "enter more rows than there are inputs, docs/math.md §2); give outputs in "
                "the other states",
            )
    xd0 = None
    if "reference" in data:
        data["reference"], xd0 = _reference(spec, data["reference"], names, maps)
    if "simulation" in data:
        data["simulation"] = _simulation(spec, dict(data["simulation"]), maps, xd0)
    data["coordinates"] = {
        "states": list(spec.states),
        "z": {names[i]: to_text(maps[i]) for i in names},
        "x": {str(k): to_text(v) for k, v in back.items()},
    }
    return data


def _names_in(text: str, spec) -> set[str]:
    """The declared names an expression uses (none if it does not parse: the spec reader
    reports that)."""
    names = spec.states + spec.inputs + list(spec.parameters) + list(spec.disturbances)
    try:
        return {str(v) for v in parse(text, names).free_symbols}
    except ExpressionError:
        return set()


def _reference(spec, ref: dict, names, maps):
    """[reference] in z: z_P(x_d(t)) prescribed when x_d is, z_P(x_d(0)) when integrated;
    also x_d(0) when every state is a number (else None)."""
    ref = dict(ref)
    numbers = all(isinstance(ref.get(s), int | float) for s in spec.states)
    xd0 = [float(ref[s]) for s in spec.states] if numbers else None
    for i, name in names.items():
        need = sorted(maps[i].free_symbols, key=str)
        if missing := [str(v) for v in need if str(v) not in ref]:
            raise SpecError(
                spec.source,
                "reference",
                f"gives nothing for {missing[0]}: a string (prescribed x_d) or a number "
                "(its x_d(0), integrated)",
            )
        kinds = {isinstance(ref[str(v)], str) for v in need}
        if kinds == {True}:
            sub = {v: _prescribed(spec, ref[str(v)]) for v in need}
            value = to_text(_simplified(maps[i].xreplace(sub), spec))
        elif kinds == {False}:
            value = float(maps[i].xreplace({v: float(ref[str(v)]) for v in need}))
        else:
            raise SpecError(
                spec.source,
                "reference",
                f"arccm works in {name} = {to_text(maps[i])} (docs/math.md §2), so "
                f"{', '.join(str(v) for v in need)} must all be prescribed (strings) or all "
                "be numbers",
            )
        del ref[spec.states[i]]
        ref[name] = value
    return ref, xd0


def _prescribed(spec, text: str) -> sympy.Expr:
    try:
        return parse(text, ["t", *spec.parameters])
    except ExpressionError as exc:
        raise SpecError(spec.source, "reference", f"{text!r}: {exc}") from None


def _simulation(spec, sim: dict, maps, xd0) -> dict:
    """x0 mapped to z; x0_offset too when x_d(0) is known (every reference state a number)."""
    x = sympy.symbols(spec.states)

    def to_z(point):
        values = dict(zip(x, point, strict=True))
        return [float(maps[i].xreplace(values)) if i in maps else point[i] for i in range(spec.n)]

    for key in ("x0", "x0_offset"):
        given = sim.get(key)
        if not (isinstance(given, list) and len(given) == spec.n):
            continue  # the spec reader reports it
        point = [float(v) for v in given]
        if key == "x0":
            sim[key] = to_z(point)
        elif xd0 is None:
            raise SpecError(
                spec.source,
                "simulation",
                "x0_offset is an offset from x_d(0), which is not known before the run here "
                "(arccm works in z = z(x), docs/math.md §2): give x0 instead",
            )
        else:
            start = to_z([a + b for a, b in zip(xd0, point, strict=True)])
            sim[key] = [a - b for a, b in zip(start, to_z(xd0), strict=True)]
    return sim


def check_record(spec, table) -> None:
    """A ``[coordinates]`` table must be the record :func:`rewrite` writes: the original
    states, z_P(x) for states of this spec, x_P(z) for the others, each the other's inverse."""
    if table is None:
        return
    src, fld = spec.source, "coordinates"
    if not (isinstance(table, dict) and set(table) == {"states", "z", "x"}):
        raise SpecError(
            src,
            fld,
            "is arccm's record of a change of coordinates: a table of "
            "states, z and x as arccm writes it; remove it from a spec you write",
        )
    original, z, x = table["states"], table["z"], table["x"]
    ok = isinstance(original, list) and all(isinstance(s, str) for s in original)
    ok = ok and isinstance(z, dict) and isinstance(x, dict) and len(z) == len(x)
    ok = ok and set(z) <= set(spec.states) and set(x) <= set(original) - set(spec.states)
    if not ok:
        raise SpecError(src, fld, "does not match the spec's states; remove it or restore it")
    try:
        z_of = {s: parse(e, original) for s, e in z.items()}
        x_of = {s: parse(e, spec.states) for s, e in x.items()}
    except (ExpressionError, TypeError) as exc:
        raise SpecError(src, fld, f"has an expression arccm cannot read ({exc})") from None
    rng = np.random.default_rng(2)
    for _ in range(8):
        point = {sympy.Symbol(s): rng.uniform(-1, 1) for s in original}
        zs = {
            sympy.Symbol(s): float(z_of[s].xreplace(point))
            if s in z_of
            else point.get(sympy.Symbol(s), 0.0)
            for s in spec.states
        }
        for s, e in x_of.items():
            if abs(float(e.xreplace(zs)) - point[sympy.Symbol(s)]) > 1e-9:
                raise SpecError(src, fld, f"x = {x[s]} is not the inverse of z; restore it")
