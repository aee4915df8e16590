"""The numbers and text of the generated C (:mod:`.c_source`): the metric's, the geodesic's and
the controller's tables as static arrays and defines, each number checked finite, expressions
as C statements (:func:`c_body`), and the only two ways a file's text reaches the C
(:func:`c_string`, :func:`c_comment`)."""

from __future__ import annotations

import numpy as np
import sympy

from ..errors import ArccmError
from ..online.geodesic import GeodesicSolver

# Text of a file reaches the generated C only through these two functions; every other piece
# of the source is a number (checked finite), an index, arccm's own identifier or sympy's
# printing of an expression whose every symbol is one of arccm's array names (c_body).
_C_SAFE = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789 _.,:;+-=()[]")


def c_string(text: str) -> str:
    """``text`` as a C string literal: its UTF-8 bytes, every byte outside a small safe set
    (quotes, backslash, ``?`` of trigraphs, ``*``, ``/``, control bytes, NUL, non-ASCII) as a
    three-digit octal escape, so no text can end the literal, splice a line or form a token."""
    body = "".join(chr(b) if chr(b) in _C_SAFE else f"\\{b:03o}" for b in str(text).encode("utf-8"))
    return f'"{body}"'


def c_comment(text: str, limit: int = 72) -> str:
    """``text`` fit for a C comment: the safe characters kept, every other one as ``_`` (no
    ``*/``, newline or backslash can end the comment), cut to ``limit`` characters."""
    clean = "".join(c if c in _C_SAFE else "_" for c in str(text))
    return clean if len(clean) <= limit else clean[: limit - 3] + "..."


def number(v) -> str:
    """A finite double as C source (repr round-trips exactly)."""
    v = float(v)
    if not np.isfinite(v):
        raise ArccmError(f"a number of the metric is not finite ({v}); the file is corrupted")
    return repr(v)


def array(name: str, values, ctype: str = "double") -> str:
    flat = np.asarray(values, dtype=float if ctype == "double" else int).ravel()
    size = max(flat.size, 1)
    body = ", ".join(number(v) if ctype == "double" else str(int(v)) for v in flat) or "0"
    return f"static const {ctype} {name}[{size}] = {{{body}}};"


def metric_tables(metric) -> str:
    """W's monomials and coefficients, grouped for the frozen evaluation at one θ."""
    n, p = metric.n, metric.p
    exps = np.asarray(metric.exps)
    x_exps, index = np.unique(exps[:, :n], axis=0, return_inverse=True)
    used = [j for j in range(n) if x_exps[:, j].any()]
    upper = metric.coefficients[:, *np.triu_indices(n)]  # W is symmetric: its upper triangles
    lines = [
        f"#define T_TERMS {len(exps)}",
        f"#define TX_TERMS {len(x_exps)}",
        f"#define MAXDEG {int(exps.max()) if exps.size else 0}",
        array("W_COEF", upper),
        array("TH_EXP", exps[:, n:] if p else np.zeros((len(exps), 1)), "int"),
        array("X_EXP", x_exps, "int"),
        array("TERM_X", index.ravel(), "int"),
        f"#define NUSED {len(used)}",
        array("USED", used or [0], "int"),  # the states W depends on
    ]
    # per x-monomial, the entries of the upper triangle some coefficient reaches (CSR); the
    # evaluation skips the others when most are never reached (measured: with 54 % reached the
    # dense loop is 10-20 % faster, with 15 % reached the sparse one 18 %)
    reach = [
        np.flatnonzero(np.abs(upper[index.ravel() == t]).sum(axis=0)) for t in range(len(x_exps))
    ]
    ptr = np.cumsum([0] + [len(r) for r in reach])
    sparse = ptr[-1] < 0.35 * len(x_exps) * upper.shape[1]
    lines.append(f"#define SPARSE_W {int(sparse)}")
    if sparse:
        lines += [array("REACH_PTR", ptr, "int"), array("REACH", np.concatenate(reach), "int")]
    return "\n".join(lines)


def geodesic_tables(solver: GeodesicSolver) -> str:
    return "\n".join(
        [
            f"#define DEG {solver.N}",
            f"#define QN {solver.w.size}",
            f"#define NZC {solver.Z.shape[1]}",
            array("WQ", solver.w),
            array("CHV", solver.cheb_values),
            array("CHS", solver.cheb_slopes),
            array("VZ", solver.values_Z),
            array("SZ", solver.slopes_Z),
            array("ZM", solver.Z),
        ]
    )


def controller_tables(metric, controller: str) -> str:
    spec = metric.spec
    coords = spec.coordinates
    lines = [
        f"#define LAM {metric.lam!r}",
        f"#define BETA {metric.beta!r}",
        f"#define DAMPING {metric.matched_damping!r}",
        f"#define MIN_NORM {1 if controller == 'min-norm' else 0}",
        f"#define HAS_Y {0 if metric.c2 == 'weak' else 1}",
        f"#define MISMATCH {1 if metric.c2 == 'weak' and spec.p else 0}",
        f"#define TRANSFORM {0 if coords is None else 1}",
        array("BMAT", metric.dynamics.B),
        f"#define POLY_Y {0 if metric.Y_terms is None else 1}",
    ]
    if metric.Y_terms is not None:  # Y = sum_t (x, theta)^e_t C_t, C_t m x n
        exps, coef = metric.Y_terms
        lines += [
            f"#define Y_TERMS {len(exps)}",
            array("Y_EXP", exps, "int"),
            array("Y_COEF", coef),
        ]
    elif metric.c2 != "weak":  # Y cancels C1's actuated rows (strong C2): the geodesic feedback
        B_R_inv = np.linalg.inv(metric.dynamics.B[metric.actuated, :])
        lines += [array("ACT", metric.actuated, "int"), array("BR_INV", B_R_inv)]
    if coords is not None:
        lines += [array("TMAT", coords.T), array("TINVT", coords.T_inv.T)]
    lines += [
        array("X_LO", [spec.domain[s][0] for s in spec.states]),
        array("X_HI", [spec.domain[s][1] for s in spec.states]),
        array("TH_LO", [spec.parameters[t][0] for t in spec.parameters] or [0.0]),
        array("TH_HI", [spec.parameters[t][1] for t in spec.parameters] or [0.0]),
    ]
    if metric.c2 == "weak" and spec.p:  # the estimation error e of mismatch_allowance
        lines.append(array("TH_ERR", [metric.estimation_error[t] for t in spec.parameters]))
    return "\n".join(lines)


def tube_defines(metric) -> str:
    """ARCCM_STATE_GAINS and, per output z, ARCCM_GAIN_z, ARCCM_ALPHA_z, ARCCM_TUBE_z (§4b)."""
    states = metric.spec.states
    gains = [number(metric.state_gains.get(s, metric.w_hi)) for s in states]
    lines = [f"#define ARCCM_STATE_GAINS {{{', '.join(gains)}}} /* |x_i - x_d,i| <= sqrt(g E) */"]
    for name, t in metric.tubes.items():  # |z - z_d| <= sqrt(gain E), <= tube
        safe = name.isascii() and name.isidentifier()  # a C name as it stands
        keys = [k for k in ("gain", "alpha", "tube") if k in t and safe]
        lines += [f"#define ARCCM_{k.upper()}_{name} {number(t[k])}" for k in keys]
    return "\n".join(lines)


def c_body(exprs, targets, names: dict) -> str:
    """C statements assigning ``exprs`` (sympy expressions, never text) to ``targets``, each
    symbol written as ``names`` says, with common subexpressions hoisted."""
    # C99 has no sech: 1/cosh
    exprs = [e.replace(sympy.sech, lambda a: 1 / sympy.cosh(a)).xreplace(names) for e in exprs]
    allowed = set(names.values())
    stray = set().union(*(e.free_symbols for e in exprs)) - allowed if exprs else set()
    if stray:  # every symbol must have become one of arccm's arrays: no text reaches the C
        raise ArccmError(
            f"the dynamics use {sorted(map(str, stray))!r}, which is not a declared name; the "
            "spec or file is corrupted"
        )
    temps, reduced = sympy.cse(exprs, symbols=sympy.numbered_symbols("t"))
    lines = [f"    const double {t} = {ccode(e)};" for t, e in temps]
    lines += [f"    {t} = {ccode(e)};" for t, e in zip(targets, reduced, strict=True)]
    return "\n".join(lines)


def ccode(expr) -> str:
    """sympy's C99 printing of ``expr``, refused where sympy cannot print it as C."""
    text = sympy.ccode(expr, standard="c99")
    if "Not supported" in text or "\n" in text:
        raise ArccmError(f"'{expr}' has no C99 form; arccm cannot export these dynamics")
    return text
