"""The controller of a metric file as dependency-free C99 (``arccm export METRIC --lang c``).

The generated ``arccm_controller.c`` evaluates W_θ(x) from the file's coefficients, the true
dynamics F, A = ∂F/∂x and D from the embedded spec (sympy's C printer), solves the geodesic
exactly as :class:`arccm.GeodesicSolver` does (Chebyshev curve, Gauss–Legendre nodes, BFGS with
the same line search, warm start with linear extrapolation, fallback to the straight line),
and applies the feedback the metric supports: the geodesic integral u = u_d + Σ_q w_q Y(γ_q) m_q
(strong C2) or the pointwise min-norm law (weak C2), and the exported estimator
(:mod:`.c_estimator`). It includes only ``<math.h>`` and ``<string.h>``, and allocates
nothing: contexts come from a fixed pool.
"""

from __future__ import annotations

import hashlib
import re
from importlib import resources

import numpy as np
import sympy

from ..metric.file_format import digest
from ..model import state_coordinates
from ..model.expressions import parse
from ..model.scenario import TIME
from ..online.estimators import theta_hat0
from ..online.geodesic import GeodesicSolver
from ..online.reference import SpecReference
from ..version import __version__
from .c_estimator import (
    estimator_bytes,
    estimator_header,
    estimator_source,
    estimator_stack_doubles,
    estimator_tables,
)
from .c_tables import (
    array,
    c_body,
    c_comment,
    c_string,
    controller_tables,
    geodesic_tables,
    metric_tables,
    number,
    tube_defines,
)

POOL = 8  # contexts arccm_new can hand out at once (ARCCM_POOL, overridable when compiling)
#: arccm_control's status bits (0: the geodesic converged)
STATUS = {
    "ARCCM_NOT_CONVERGED": 1,  # BFGS stopped early; the curve still beats the straight line
    "ARCCM_FALLBACK": 2,  # the straight line was used (the solve failed or did not beat it)
    "ARCCM_OUTSIDE": 4,  # x, x_d or theta_hat lies outside X x Theta (not certified there)
    "ARCCM_NOT_FINITE": 8,  # a non-finite input or result; u is u_d
    "ARCCM_BAD_ARGUMENT": 16,  # a required pointer is NULL (or ctx is not from arccm_new)
}


def _state_names(spec) -> dict:
    """The spec's states and parameters as the C arrays x[i] and th[j]."""
    x, th = spec.symbols
    names = {s: sympy.Symbol(f"x[{i}]") for i, s in enumerate(x)}
    names.update({t: sympy.Symbol(f"th[{j}]") for j, t in enumerate(th)})
    return names


def stack_bytes(metric, solver: GeodesicSolver, source_text: str, estimator=None) -> int:
    """An upper bound of the generated controller's stack use: every local array and every
    generated temporary (counted in ``source_text``) of every function at once — the call
    graph has no recursion, so any chain of calls uses less — plus 256 bytes of frame for
    each function."""
    spec = metric.spec
    n, m, p = metric.n, metric.m, max(metric.p, 1)
    exps = np.asarray(metric.exps)
    used = max(int((exps[:, :n] > 0).any(axis=0).sum()), 1)
    maxdeg = int(exps.max()) if exps.size else 0
    nt, deg = n * (n + 1) // 2, solver.N
    doubles = (
        2 * (used * (maxdeg + 1) + nt)  # eval_W, arccm_W
        + n * (n + 1)  # solve_k
        + n  # evaluate
        + 7 * n
        + 2 * n * n
        + n * p
        + (n + 1) * metric.spec.q  # first_variation
        + n
        + 5 * n * n
        + n * p
        + 3 * m * n  # feedback
        + n * (deg + 1)
        + 2 * m  # arccm_control_info
        + 5 * n  # arccm_plant_rk4
        + (2 * (m * m + m) if spec.input_map is not None else 0)  # plant_rate, arccm_input
        + len(re.findall(r"const double t\d+ = ", source_text))  # the dynamics' temporaries
        + estimator_stack_doubles(estimator, n, metric.p)
    )
    if spec.reference is not None:
        ref = SpecReference(spec)
        flat = sum(len(part) for part in ref.output_parts)
        doubles += flat + len(ref.solved) + 5 * max(len(ref.integ), 1)
    functions = len(re.findall(r"^(?:static )?\w[\w *]*\(", source_text, flags=re.M))
    return 8 * doubles + 256 * functions


def context_bytes(metric, solver: GeodesicSolver, estimator=None) -> int:
    """sizeof(arccm_ctx) (8-byte doubles, 4-byte ints): its three ints padded to 16 bytes, its
    doubles (the warm start, BFGS's arrays, the frozen coefficients, two node sets) and the
    estimator's state."""
    n, q = metric.n, solver.w.size
    exps = np.asarray(metric.exps)
    used = max(int((exps[:, :n] > 0).any(axis=0).sum()), 1)
    tx = len(np.unique(exps[:, :n], axis=0))
    nt, nz = n * (n + 1) // 2, max(n * solver.Z.shape[1], 1)
    nodes = q * (3 * n + 1 + n * n + used * n * n)
    doubles = 11 * nz + nz * nz + tx * nt + used * nt + 2 * nodes
    return 16 + 8 * doubles + estimator_bytes(estimator, n, metric.p)


def _dynamics(spec) -> str:
    """F_θ(x) (n), A_θ(x) = ∂F/∂x (n×n, row-major) and D(x) (n×p) as one C function."""
    x, th = spec.symbols
    F = spec.drift(th)
    A = F.jacobian(sympy.Matrix(x))
    D = spec.D if spec.p else sympy.zeros(spec.n, 0)
    n, p = spec.n, spec.p
    targets = [f"F[{i}]" for i in range(n)]
    targets += [f"A[{i * n + j}]" for i in range(n) for j in range(n)]
    targets += [f"D[{i * p + j}]" for i in range(n) for j in range(p)]
    body = c_body(list(F) + list(A) + list(D), targets, _state_names(spec))
    return (
        "/* F = f(x) + D(x) th, A = dF/dx, D(x): the spec's true dynamics */\n"
        "static void dynamics(const double *x, const double *th, double *F, double *A, "
        "double *D) {\n    (void)th; (void)D;\n" + body + "\n}\n"
    )


def _disturbance_matrix(spec) -> str:
    """B_w(x) (n×q, row-major) of ``[disturbances]``: the min-norm law's worst-case term."""
    if not spec.q:
        return "#define QD 0"
    q = spec.q
    targets = [f"Bw[{i * q + j}]" for i in range(spec.n) for j in range(q)]
    body = c_body(list(spec.Bw), targets, _state_names(spec))
    return (
        f"#define QD {q}\n/* B_w(x): the disturbances' input matrix */\n"
        "static void disturbance_matrix(const double *x, double *Bw) {\n" + body + "\n}\n"
    )


def _input_map(spec) -> str:
    """G(x) (m×m, row-major) of a state-dependent B(x) = [0; G(x)]
    (:mod:`arccm.model.input_map`): the controller's input is v = G(x) u."""
    if spec.input_map is None:
        return "#define HAS_INPUT_MAP 0"
    m = spec.m
    targets = [f"G[{i * m + j}]" for i in range(m) for j in range(m)]
    body = c_body(list(spec.input_map), targets, _state_names(spec))
    return (
        "#define HAS_INPUT_MAP 1\n/* G(x): B(x) = [0; G(x)], the input v = G(x) u */\n"
        "static void input_map(const double *x, double *G) {\n" + body + "\n}\n"
    )


def _to_z(spec) -> str:
    """``arccm_to_z`` of a spec rewritten in z (:mod:`arccm.model.state_coordinates`), from the
    file's ``[coordinates]`` record: the controller's states are z(x) of the robot's x."""
    table = state_coordinates.record(spec)
    if not table:
        return ""
    original = table["states"]
    names = {sympy.Symbol(s): sympy.Symbol(f"x[{k}]") for k, s in enumerate(original)}
    exprs = [
        parse(table["z"][s], original) if s in table["z"] else sympy.Symbol(s) for s in spec.states
    ]
    body = c_body(exprs, [f"z[{i}]" for i in range(spec.n)], names)
    return (
        "int arccm_to_z(const double *x, double *z) {\n"
        "    if (!x || !z) return ARCCM_BAD_ARGUMENT;\n" + body + "\n    return 0;\n}\n"
    )


def _to_z_header(spec) -> str:
    table = state_coordinates.record(spec)
    if not table:
        return ""
    return f"""
/* z := z(x). The spec's B(x) acts on more rows than it has inputs, so arccm works in the
 * coordinates z (docs/math.md, "B(x) on more rows than inputs"): every x of this API is z,
 * the states above. Give the controller arccm_to_z of the robot's measured
 * x = ({c_comment(", ".join(table["states"]))}) and of its reference. x: n, z: n (not NULL).
 * Returns 0 or ARCCM_BAD_ARGUMENT. */
int arccm_to_z(const double *x, double *z);
"""


def _drift(spec) -> str:
    """F_θ(x) alone (the plant's right-hand side without u)."""
    _, th = spec.symbols
    body = c_body(list(spec.drift(th)), [f"F[{i}]" for i in range(spec.n)], _state_names(spec))
    return (
        "static void drift(const double *x, const double *th, double *F) {\n    (void)th;\n"
        + body
        + "\n}\n"
    )


def _f_D(spec) -> str:
    """f(x) (n) and D(x) (n×p, row-major): the dynamics' parts for the estimators."""
    n, p = spec.n, spec.p
    D = list(spec.D) if p else []
    targets = [f"f[{i}]" for i in range(n)] + [f"D[{i}]" for i in range(n * p)]
    body = c_body(list(spec.f) + D, targets, _state_names(spec))
    return (
        "int arccm_f_D(const double *x, double *f, double *D) {\n"
        "    if (!x || !f || (P > 0 && !D)) return ARCCM_BAD_ARGUMENT;\n    (void)D;\n"
        + body
        + "\n    return 0;\n}\n"
    )


def _reference(spec) -> str:
    """The spec's ``[reference]`` (:class:`arccm.online.reference.SpecReference`): its output
    terms and the integrated states' ż as C functions of (t, z, θ̂), with the index tables
    that assemble x_d, u_d from them; ``HAS_REFERENCE 0`` without one."""
    if spec.reference is None:
        return "#define HAS_REFERENCE 0"
    ref = SpecReference(spec)
    _, th = spec.symbols
    names = {TIME: sympy.Symbol("tt")}
    names.update({z: sympy.Symbol(f"z[{k}]") for k, z in enumerate(ref.z_symbols)})
    names.update({t: sympy.Symbol(f"th[{j}]") for j, t in enumerate(th)})
    flat = [e for part in ref.output_parts for e in part]
    tables = [
        "#define HAS_REFERENCE 1",
        f"#define R_PRE {len(ref.pre)}",
        f"#define R_GIVEN {len(ref.given)}",
        f"#define R_Z {len(ref.integ)}",
        f"#define R_SOLVED {len(ref.solved)}",
        f"#define R_TERMS {len(flat)}",
        array("R_PRE_IDX", ref.pre or [0], "int"),
        array("R_GIVEN_IDX", ref.given or [0], "int"),
        array("R_Z_IDX", ref.integ or [0], "int"),
    ]
    if ref.solved:
        tables += [
            array("R_SOLVED_IDX", ref.solved, "int"),
            array("R_ROW_IDX", ref.solved_rows, "int"),  # the solved rows, as states
            array("R_ROW_PRE", [ref.pre.index(r) for r in ref.solved_rows], "int"),
            # the inverse of B's block at (solved rows, solved inputs)
            array("R_SOLVE", ref.solve_matrix),
        ]
    terms = c_body(flat, [f"v[{k}]" for k in range(len(flat))], names)
    rhs = c_body(ref.rhs_rows, [f"dz[{k}]" for k in range(len(ref.integ))], names)
    return "\n".join(
        [
            *tables,
            "/* the reference's output terms (x_d, u_d given, their t and theta derivatives, F at",
            " * the solved rows) and the integrated states' rate, of (t, z, theta_hat) */",
            "static void ref_terms(double tt, const double *z, const double *th, double *v) {",
            "    (void)tt; (void)z; (void)th; (void)v;",
            terms,
            "}",
            "static void ref_rate(double tt, const double *z, const double *th, double *dz) {",
            "    (void)tt; (void)z; (void)th; (void)dz;",
            rhs,
            "}",
        ]
    )


def header(
    metric, controller: str, solver: GeodesicSolver, *, source_text: str, pair: str, estimator=None
) -> str:
    """arccm_controller.h: the interface (the names are a contract), with every pointer's
    length and NULL rule, each return value, the stack bound and the pool's static RAM."""
    spec = metric.spec
    n, m, p = metric.n, metric.m, metric.p
    sha = metric.file_digest or digest(metric.to_dict())
    status = "\n".join(f"#define {k} {v}" for k, v in STATUS.items())
    ctx = context_bytes(metric, solver, estimator)
    stack = stack_bytes(metric, solver, source_text, estimator)
    names = {
        "system": c_comment(spec.name),
        "states": c_comment(", ".join(spec.states)),
        "inputs": c_comment(", ".join(spec.inputs)),
        "params": c_comment(", ".join(spec.parameters) or "(none)"),
    }
    return f"""/* arccm_controller.h: the {c_comment(controller)} controller of an arccm metric, generated by
 * arccm {c_comment(__version__)} (arccm export). C99, every number a double; the .c includes only
 * <math.h> and <string.h> and allocates nothing.
 *   system:  {names["system"]}  (exactly: ARCCM_SYSTEM)
 *   metric:  sha256 {sha}
 *   states:  {names["states"]}
 *   inputs:  {names["inputs"]}
 *   params:  {names["params"]}
 *
 * Lengths: n = {n} states, m = {m} inputs, p = {p} parameters (ARCCM_N, ARCCM_M, ARCCM_P).
 * Arrays are row-major doubles; theta is the full parameter vector in the spec's order (with
 * p = 0 it is never read and may be NULL). A required pointer that is NULL makes a function
 * return ARCCM_BAD_ARGUMENT without computing anything.
 *
 * Memory: the controller's state lives in a static pool of ARCCM_POOL contexts (default
 * {POOL}; compile with -DARCCM_POOL=K to change it) of {ctx} bytes each ({POOL * ctx} bytes of
 * static RAM at the default). The stack use of any call is at most ARCCM_STACK_BYTES
 * ({stack}): every local array of every function counted at once.
 * Threads: arccm_new and arccm_free may be called from several threads (the pool's slots are
 * taken atomically, with GCC or Clang; other compilers need -DARCCM_SINGLE_THREAD and one
 * thread); a context is used by one thread at a time; arccm_W and arccm_plant_rk4 keep no
 * state and may be called from any thread.
 */
#ifndef ARCCM_CONTROLLER_H
#define ARCCM_CONTROLLER_H

#define ARCCM_SYSTEM {c_string(spec.name)}
#define ARCCM_VERSION {c_string(__version__)}
#define ARCCM_METRIC_SHA256 {c_string(sha)}
#define ARCCM_CONTROLLER {c_string(controller)}
#define ARCCM_SOURCE_ID {pair} /* the arccm_controller.c of this export */
#define ARCCM_N {n}
#define ARCCM_M {m}
#define ARCCM_INPUT_MAP {int(spec.input_map is not None)} /* 1: B(x) = [0; G(x)], see arccm_input */
#define ARCCM_P {p}
#define ARCCM_STACK_BYTES {stack}
#ifndef ARCCM_POOL
#define ARCCM_POOL {POOL}
#endif
{tube_defines(metric)}

/* the status the functions return: 0 when all is well (for arccm_control: the geodesic
 * converged), else an OR of these bits. On ARCCM_NOT_FINITE and ARCCM_BAD_ARGUMENT,
 * arccm_control writes u = u_d (when u and u_d are not NULL; a non-finite u_d is copied as
 * it is) and energy = NAN; on the other bits u is the feedback. */
{status}

typedef struct arccm_ctx arccm_ctx;

/* *n, *m, *p := n, m, p (each pointer may be NULL); returns 0 */
int arccm_dims(int *n, int *m, int *p);
/* a context from the pool (its warm start empty), or NULL when all ARCCM_POOL are in use */
arccm_ctx *arccm_new(void);
/* gives ctx back to the pool; NULL, or a pointer not from arccm_new, is ignored */
void arccm_free(arccm_ctx *ctx);
/* forget ctx's warm start (the next solve starts from the straight line); NULL is ignored */
void arccm_reset(arccm_ctx *ctx);
int arccm_nodes(void);      /* QN, the geodesic's quadrature nodes */
int arccm_pool(void);       /* ARCCM_POOL as compiled */
int arccm_ctx_bytes(void);  /* sizeof(arccm_ctx) */

/* W := W_theta(x), the dual metric. x: n (not NULL), theta: p, W: n*n (not NULL).
 * Returns 0, or ARCCM_OUTSIDE (x or theta outside X x Theta: W is computed but not
 * certified there), ARCCM_NOT_FINITE (an entry of W is not finite), ARCCM_BAD_ARGUMENT. */
int arccm_W(const double *x, const double *theta, double *W);

/* the feedback u = u_d + k(x_d, x, theta_hat) and the geodesic energy E (the squared
 * Riemannian distance from x_d to x, whose certified decrease is Edot <= -2 lam E).
 * ctx: from arccm_new; x, x_d: n; u_d, u: m; theta_hat: p; energy: 1 or NULL.
 * The caller guarantees what the certificate assumes: x, x_d in X, theta_hat in Theta (else
 * ARCCM_OUTSIDE: u is computed, not certified) and theta_hat's rate within the bound of the
 * certificate. Returns 0 (the geodesic converged) or an OR of the status bits. */
int arccm_control(arccm_ctx *ctx, const double *x, const double *x_d, const double *u_d,
                  const double *theta_hat, double *u, double *energy);

/* arccm_control with diagnostics. info: 4 or NULL; info[0] iterations, info[1] optimality
 * residual, info[2] Edot + 2 lam E under the model at theta_hat (<= 0: the nominal
 * decrease), info[3] 1 if a geodesic node left X. nodes: QN*n or NULL, the curve's node
 * points. Returns as arccm_control. */
int arccm_control_info(arccm_ctx *ctx, const double *x, const double *x_d, const double *u_d,
                       const double *theta_hat, double *u, double *energy, double *info,
                       double *nodes);

/* u := G(x)^-1 v, the plant's input for the controller's input v. With ARCCM_INPUT_MAP 1 the
 * inputs enter as B(x) u = [0; G(x)] u, and arccm_control, arccm_reference and the estimator
 * work with v = G(x) u (their u and u_d are v: the certificate's input, B = [0; I]): apply
 * arccm_input(x, v, u) to the robot, with the x the controller was given. With
 * ARCCM_INPUT_MAP 0, u := v. x: n, v, u: m (none NULL). Returns 0, ARCCM_NOT_FINITE (G(x)
 * singular or u not finite; u := v) or ARCCM_BAD_ARGUMENT. */
int arccm_input(const double *x, const double *v, double *u);

/* x_next := one RK4 step of length h of the true plant xdot = F_theta(x) + B(x) u with the
 * plant's input u held (for simulations). x, x_next: n (not NULL); u: m (not NULL); theta: p.
 * Returns 0, ARCCM_NOT_FINITE (x_next not finite) or ARCCM_BAD_ARGUMENT. */
int arccm_plant_rk4(const double *x, const double *u, const double *theta, double h,
                    double *x_next);

/* f := f(x) (n) and D := D(x) (n*p, row-major) of xdot = f(x) + D(x) theta + B u, for
 * estimators. x, f: not NULL; D: may be NULL when p = 0. Returns 0 or ARCCM_BAD_ARGUMENT. */
int arccm_f_D(const double *x, double *f, double *D);
{_reference_header(spec)}{_to_z_header(spec)}{estimator_header(estimator)}{_scenario(metric)}
#endif
"""


def _reference_header(spec) -> str:
    if spec.reference is None:
        return ""
    return """
/* the spec's [reference] (for simulations): x_d(t), u_d(t) for the model at theta_hat, with
 * z the integrated states' reference values (arccm_reference_states() of them), and z over
 * [t, t + h] by one RK4 step with theta_hat held. z: arccm_reference_states() (may be NULL
 * when that is 0); theta_hat, theta_hat_dot: p; x_d: n; u_d: m. Each returns 0,
 * ARCCM_NOT_FINITE (a result not finite) or ARCCM_BAD_ARGUMENT. */
int arccm_reference_states(void);
int arccm_reference(double t, const double *z, const double *theta_hat,
                    const double *theta_hat_dot, double *x_d, double *u_d);
int arccm_reference_rk4(double t, double h, const double *theta_hat, double *z);
"""


def _scenario(metric) -> str:
    """The spec's ``[simulation]`` scenario as defines, for a closed loop in C (examples/c):
    t_final, the control rate, θ* of the plant and x(0) as ``arccm simulate`` takes it."""
    spec = metric.spec
    if spec.reference is None:
        return ""
    sim, ref = spec.simulation, SpecReference(spec)
    mid = theta_hat0(spec)
    xd0, _ = ref.output(0.0, mid, np.zeros_like(mid))
    x0 = np.asarray(sim.x0 if sim.x0 is not None else xd0 + np.asarray(sim.x0_offset or 0.0))
    given = sim.theta_true if isinstance(sim.theta_true, dict) else {}
    theta = [given.get(t, m) for t, m in zip(spec.parameters, mid, strict=True)]
    z0 = ref.z if len(ref.integ) else [0.0]

    def values(v) -> str:
        return "{" + ", ".join(number(a) for a in np.ravel(v)) + "}"

    return f"""
/* the spec's [simulation] scenario, for a closed loop on the exported plant (examples/c):
 * x(0) (n), theta of the plant (p; the midpoint of Theta where the spec gives none), the
 * reference's integrated states at t = 0 (arccm_reference_states()), t_final and the rate */
#define ARCCM_SIM_X0 {values(x0)}
#define ARCCM_SIM_THETA_TRUE {values(theta or [0.0])}
#define ARCCM_SIM_Z0 {values(z0)}
#define ARCCM_SIM_T_FINAL {number(sim.t_final)}
#define ARCCM_SIM_RATE {number(sim.rate)}
"""


def generate(
    metric, controller: str, solver: GeodesicSolver | None = None, estimator=None
) -> tuple[str, str]:
    """(arccm_controller.h, arccm_controller.c) for ``metric`` with the given feedback law and
    the estimator (:func:`.c_estimator.exported_estimator`; None: none exported)."""
    solver = solver or GeodesicSolver(metric.n)
    body = source(metric, controller, solver, estimator)
    pair = f"0x{hashlib.sha256(body.encode()).hexdigest()[:15]}"  # < 2^63: #if arithmetic
    check = (
        f"#if !defined(ARCCM_SOURCE_ID) || ARCCM_SOURCE_ID != {pair}\n"
        '#error "arccm_controller.h belongs to another export: write both files again"\n'
        "#endif\n"
    )
    text = body.replace(_CHECK_MARK, check, 1)
    return header(
        metric, controller, solver, source_text=text, pair=pair, estimator=estimator
    ), text


_CHECK_MARK = "/* arccm: the header check */"


def source(metric, controller: str, solver: GeodesicSolver, estimator=None) -> str:
    """arccm_controller.c for ``metric`` with the given feedback law. It refuses to compile
    beside a header of another metric (two files of two exports mixed)."""
    n, m, p = metric.n, metric.m, metric.p
    parts = [
        "/* arccm_controller.c: generated by arccm export; see arccm_controller.h */",
        "#include <math.h>",
        "#include <string.h>",
        '#include "arccm_controller.h"',
        "",
        _CHECK_MARK,
        "/* sympy's C printer writes pi and e as M_PI and M_E, which strict C99 does not define */",
        "#ifndef M_PI",
        "#define M_PI 3.14159265358979323846",
        "#endif",
        "#ifndef M_E",
        "#define M_E 2.71828182845904523536",
        "#endif",
        "",
        f"#define N {n}",
        f"#define M {m}",
        f"#define P {p}",
        f"#define PP {max(p, 1)}",
        f"#define TOL {solver.tol!r}",
        f"#define MAX_ITER {solver.max_iter}",
        f"#define COLD_ITER {solver.cold_iter}",
        metric_tables(metric),
        geodesic_tables(solver),
        controller_tables(metric, controller),
        "",
        _dynamics(metric.spec),
        _drift(metric.spec),
        _disturbance_matrix(metric.spec),
        _input_map(metric.spec),
        _f_D(metric.spec),
        _reference(metric.spec),
        estimator_tables(estimator, metric),
        _runtime(),
        _to_z(metric.spec),
        estimator_source(estimator),
    ]
    return "\n".join(parts)


def _runtime() -> str:
    """runtime.c: the same algorithm as arccm.online.geodesic and arccm.online.controller."""
    return (resources.files("arccm.codegen") / "runtime.c").read_text()
