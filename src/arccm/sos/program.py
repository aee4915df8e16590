"""Sum-of-squares programs: decision polynomials, (matrix) SOS constraints on boxes, solving.

A constraint P(v) ⪰ 0 on the box B = {v : lo ≤ v ≤ hi} is certified (Putinar) by

    yᵀ P(v) y = (y⊗z₀)ᵀ Q₀ (y⊗z₀) + Σ_k g_k(t) (y⊗z_k)ᵀ Q_k (y⊗z_k),   Q_• ⪰ 0,

in the unit-box coordinates t = (v − c)/r, with g_k(t) = 1 − t_k² (order one on B). The
bases z are multipartite (one per row of P) and reduced by degree bounds, the Newton
polytope and diagonal consistency (:mod:`arccm.sos.basis`). Coefficient matching is one
sparse equality block per constraint: G·svec(Q) = coefficients of P (affine in d).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..errors import ArccmError
from ..poly import PolyMatrix
from . import basis as gb
from . import symmetry
from .conic import ConicProblem, SolverError, SolverOutput, smat, svec_indices, svec_size

BACKENDS = ("clarabel", "scs", "cvxpy")


@dataclass
class GramBlock:
    """One Gram matrix Q ⪰ 0 over ``basis`` (joint exponents), times ``multiplier``."""

    basis: np.ndarray
    multiplier: str | None  # None for σ₀, else the box variable of g_k
    column: int = -1  # first column of svec(Q) in the conic problem

    @property
    def size(self) -> int:
        return self.basis.shape[0]


@dataclass
class _Template:
    """Everything about a constraint that depends only on its support (cached)."""

    blocks: list[tuple[np.ndarray, str | None]]
    monomials: np.ndarray  # (M, k + n) joint exponents of the matching rows
    G: sp.csr_array  # (M, Σ svec sizes): Gram entries -> coefficients
    index: dict  # joint exponent tuple -> row


@dataclass
class SOSConstraint:
    """A (matrix) SOS constraint after formulation."""

    name: str
    size: int
    variables: tuple[str, ...]
    center: np.ndarray
    radius: np.ndarray
    blocks: list[GramBlock]
    monomials: np.ndarray
    G: sp.csr_array
    P: sp.csr_array  # (M, 1 + ndec) coefficients of yᵀPy in the rows of ``monomials``
    margin: float = 0.0  # P ⪰ margin·I is what was asked; the certificate is checked against it
    unboxed: tuple[str, ...] = ()  # variables P depends on that have no box
    auxiliary: bool = False  # a bound on decision values only (e.g. β ≥ 0), not a certificate
    # constraints that certify one condition together ((group, part)): see Verdict in
    # arccm.synthesis.acceptance; None for a constraint that stands alone
    group: tuple[str, str] | None = None

    @property
    def n_rows(self) -> int:
        return self.monomials.shape[0]


@dataclass
class SOSResult:
    """Outcome of :meth:`SOSProgram.solve`."""

    program: SOSProgram
    output: SolverOutput
    build_time: float
    timings: dict = field(default_factory=dict)

    @property
    def status(self) -> str:
        return self.output.status

    @property
    def ok(self) -> bool:
        return self.output.status == "optimal"

    def require_optimal(self, context: str = "") -> SOSResult:
        if not self.ok:
            raise SolverError(self.output, context)
        return self

    @property
    def decision_values(self) -> np.ndarray:
        """d at the solver's answer (also for 'inaccurate': check its certificates)."""
        if self.output.x is None:
            self.require_optimal()
        return self.output.x[: self.program.ndec]

    def value(self, poly: PolyMatrix) -> PolyMatrix:
        """The numeric polynomial ``poly`` at the solution."""
        return poly.with_ndec(self.program.ndec).substitute_decisions(self.decision_values)

    def scalar(self, poly: PolyMatrix) -> float:
        """Value of a constant 1×1 affine expression."""
        return float(self.value(poly).coefficients().sum())

    def gram(self, constraint: SOSConstraint) -> list[tuple[GramBlock, np.ndarray]]:
        """Gram matrices (in unit-box coordinates) of a constraint."""
        x = self.output.x
        if x is None:
            self.require_optimal()
        return [
            (b, smat(x[b.column : b.column + svec_size(b.size)], b.size)) for b in constraint.blocks
        ]

    def certificate(self, constraint: SOSConstraint) -> dict:
        """Smallest Gram eigenvalue, largest coefficient-matching residual, and the verdict.

        ``certified`` is true when the deficit is at most the constraint's own margin and
        every variable the constraint depends on has a box (the deficit bound needs it).
        """
        grams = self.gram(constraint)
        q = np.concatenate(
            [self.output.x[b.column : b.column + svec_size(b.size)] for b, _ in grams]
        )
        d = np.concatenate([[1.0], self.decision_values])
        P = constraint.P
        P = sp.hstack([P, sp.csr_array((P.shape[0], 1 + self.program.ndec - P.shape[1]))])
        residual = constraint.G @ q - P @ d
        mins = [float(np.linalg.eigvalsh(Q)[0]) if Q.size else 0.0 for _, Q in grams]
        # On the unit box with |y| = 1 every monomial is at most 1 in size and a multipartite
        # basis vector v = (y_i z_i(t))_i has |v|² = Σ y_i² |z_i|² <= max_i N_i (N_i monomials
        # of row i; 0 <= g_k <= 1 for the multipliers), so P − margin·I ⪰ −deficit·I with
        # deficit = Σ_blocks max_i N_i · max(0, −λ_min) + Σ|residual|.
        k = constraint.size
        deficit = sum(
            _largest_row(b.basis, k) * max(0.0, -m) for (b, _), m in zip(grams, mins, strict=True)
        )
        deficit += float(np.abs(residual).sum())
        return {
            "name": constraint.name,
            "min_gram_eig": min(mins) if mins else 0.0,
            "max_residual": float(np.abs(residual).max()) if residual.size else 0.0,
            "deficit": deficit,
            "margin": constraint.margin,
            "certified": bool(deficit <= constraint.margin and not constraint.unboxed),
            "unboxed": list(constraint.unboxed),
            "gram_sizes": [b.size for b, _ in grams],
        }


class SOSProgram:
    """A sum-of-squares program in the indeterminates ``variables``."""

    def __init__(self, variables, symmetric: bool = True):
        self.variables = tuple(variables)
        self.symmetric = symmetric  # split Gram blocks by sign symmetry (lossless)
        self.ndec = 0
        self.constraints: list[SOSConstraint] = []
        self.equalities: list[tuple[str, sp.csr_array]] = []
        self._objective = sp.csr_array((1, 1))
        self._sense = 1.0
        self._templates: dict[bytes, _Template] = {}

    # ---- decision variables ----------------------------------------------------------
    def new_poly(self, monomials, shape=(1, 1), symmetric: bool = False, mask=None) -> PolyMatrix:
        """A free polynomial matrix Σ_t v^{α_t} D_t (new decision variables; ``mask`` (T, r, c)
        keeps only some entries)."""
        poly, count = PolyMatrix.decision(
            monomials, shape, self.variables, self.ndec, symmetric, mask
        )
        self.ndec += count
        return poly

    def new_scalar(self) -> PolyMatrix:
        """A free scalar decision variable as a constant 1×1 polynomial."""
        return self.new_poly(np.zeros((1, len(self.variables)), dtype=np.int64))

    # ---- objective and constraints -------------------------------------------------
    def minimize(self, expr: PolyMatrix) -> None:
        """Minimise a constant 1×1 expression affine in the decision variables."""
        self._set_objective(expr, 1.0)

    def maximize(self, expr: PolyMatrix) -> None:
        self._set_objective(expr, -1.0)

    def _set_objective(self, expr: PolyMatrix, sense: float) -> None:
        if expr.shape != (1, 1) or np.any(expr.exps):
            raise ValueError("the objective must be a constant 1×1 affine expression")
        self._objective = sp.csr_array(np.asarray(expr.coef.sum(axis=0)).reshape(1, -1)) * sense
        self._sense = sense

    def add_equality(self, P: PolyMatrix, name: str = "") -> None:
        """Every coefficient of P equals zero."""
        self.equalities.append((name or f"eq{len(self.equalities)}", P.coef.copy()))

    def add_sos(
        self,
        P: PolyMatrix,
        domain: dict[str, tuple[float, float]] | None = None,
        margin: float = 0.0,
        name: str = "",
        multiplier_degree: int | None = None,
        auxiliary: bool = False,
        group: tuple[str, str] | None = None,
    ) -> SOSConstraint:
        """P(v) − margin·I ⪰ 0 for all v in ``domain`` (a box; None: everywhere).

        ``multiplier_degree`` fixes the degree of the Putinar multipliers σ_k in v: a number,
        None (the largest that keeps the certificate's degree, per row of P) or "auto" (per
        row of degree d: 2·max(1, ⌊d/4⌋), at most that).
        ``auxiliary`` marks a bound on decision values that is not part of a certificate.
        """
        if P.shape[0] != P.shape[1]:
            raise ValueError(f"an SOS constraint needs a square matrix, got {P.shape}")
        if P.variables != self.variables:
            P = P.with_variables(self.variables)
        k, n = P.shape[0], len(self.variables)
        if margin:
            P = P - PolyMatrix.constant(margin * np.eye(k), self.variables)
        domain = dict(domain or {})
        unknown = [v for v in domain if v not in self.variables]
        if unknown:
            raise ValueError(f"domain names unknown variables {unknown}")
        # a box variable P does not depend on needs no multiplier: setting it to 0 in any
        # certificate that uses one gives a certificate without it (lossless)
        used = set(np.nonzero(P.exps.any(axis=0))[0])
        domain = {v: b for v, b in domain.items() if self.variables.index(v) in used}
        center, radius = np.zeros(n), np.ones(n)
        for v, (lo, hi) in domain.items():
            if not hi > lo:
                raise ValueError(f"domain of {v} is empty: [{lo}, {hi}]")
            i = self.variables.index(v)
            center[i], radius[i] = 0.5 * (lo + hi), 0.5 * (hi - lo)
        used = np.nonzero(P.exps.any(axis=0))[0]
        unboxed = tuple(self.variables[i] for i in used if self.variables[i] not in domain)
        P = P.scale_variables(center, radius)
        joint_exps, joint_coef = _joint(P)
        box = [self.variables.index(v) for v in domain]
        active = sorted(set(np.nonzero(P.exps.any(axis=0))[0]) | set(box))
        key = b"|".join(
            [
                joint_exps.tobytes(),
                np.array(box).tobytes(),
                bytes(f"{k},{n},{multiplier_degree},{self.symmetric}", "ascii"),
            ]
        )
        template = self._templates.get(key)
        if template is None:
            template = _template(
                joint_exps, k, n, active, box, self.variables, multiplier_degree, self.symmetric
            )
            self._templates[key] = template
        rows = np.array([template.index[tuple(e)] for e in joint_exps], dtype=np.int64)
        sel = sp.csr_array(
            (np.ones(rows.size), (rows, np.arange(rows.size))),
            shape=(template.monomials.shape[0], rows.size),
        )
        blocks = [GramBlock(b, m) for b, m in template.blocks]
        con = SOSConstraint(
            name=name or f"sos{len(self.constraints)}",
            size=k,
            variables=self.variables,
            center=center,
            radius=radius,
            blocks=blocks,
            monomials=template.monomials,
            G=template.G,
            P=sp.csr_array(sel @ joint_coef),
            margin=float(margin),
            unboxed=unboxed,
            auxiliary=auxiliary,
            group=group,
        )
        self.constraints.append(con)
        return con

    # ---- assembly and solution --------------------------------------------------------
    def layout(self) -> int:
        """Assign each Gram block its columns in x = [d; svec(Q_1); ...]; returns len(x)."""
        col = self.ndec
        for con in self.constraints:
            for b in con.blocks:
                b.column = col
                col += svec_size(b.size)
        return col

    def size(self) -> dict:
        """Rows, columns and PSD blocks of the conic problem, without building it."""
        cols = self.layout()
        sizes = [b.size for con in self.constraints for b in con.blocks]
        rows = sum(c.n_rows for c in self.constraints) + sum(E.shape[0] for _, E in self.equalities)
        return {
            "rows": int(rows + cols - self.ndec),
            "columns": int(cols),
            "psd_blocks": len(sizes),
            "largest_block": max(sizes, default=0),
        }

    def memory_estimate(self) -> float:
        """Bytes an interior-point solve needs: each PSD block of side N is a dense
        N(N+1)/2-square block of the KKT system; 7× that (factor, workspace) matches the
        peak memory measured with Clarabel on the example (3.3 GB and 8.8 GB runs)."""
        return (
            7.0
            * 8.0
            * sum(float(svec_size(b.size)) ** 2 for con in self.constraints for b in con.blocks)
        )

    def build(self) -> ConicProblem:
        """The conic problem: x = [d; svec(Q_1); svec(Q_2); ...]."""
        nd = self.ndec
        nx = self.layout()
        rows, cols, vals, b_parts = [], [], [], []
        r0 = 0
        for con in self.constraints:
            P = sp.coo_array(con.P)
            dec = P.col > 0
            rows.append(r0 + P.row[dec])
            cols.append(P.col[dec] - 1)
            vals.append(-P.data[dec])
            bvec = np.zeros(con.n_rows)
            np.add.at(bvec, P.row[~dec], P.data[~dec])
            b_parts.append(bvec)
            G = sp.coo_array(con.G)
            offsets = np.concatenate([[0], np.cumsum([svec_size(b.size) for b in con.blocks])])
            starts = np.array([b.column for b in con.blocks])
            blk = np.searchsorted(offsets, G.col, side="right") - 1
            rows.append(r0 + G.row)
            cols.append(starts[blk] + G.col - offsets[blk])
            vals.append(G.data)
            r0 += con.n_rows
        for _, E in self.equalities:
            E = sp.coo_array(E)
            dec = E.col > 0
            rows.append(r0 + E.row[dec])
            cols.append(E.col[dec] - 1)
            vals.append(E.data[dec])
            bvec = np.zeros(E.shape[0])
            np.add.at(bvec, E.row[~dec], -E.data[~dec])
            b_parts.append(bvec)
            r0 += E.shape[0]
        n_zero = r0
        n_psd = nx - nd
        rows.append(n_zero + np.arange(n_psd))
        cols.append(nd + np.arange(n_psd))
        vals.append(-np.ones(n_psd))
        b_parts.append(np.zeros(n_psd))
        A = sp.csc_array(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(n_zero + n_psd, nx),
        )
        c = np.zeros(nx)
        obj = sp.coo_array(self._objective)
        mask = (obj.col > 0) & (obj.col <= nd)
        c[obj.col[mask] - 1] = obj.data[mask]
        offset = float(obj.data[obj.col == 0].sum())
        sizes = [b.size for con in self.constraints for b in con.blocks]
        return ConicProblem(A, np.concatenate(b_parts), c, n_zero, sizes, offset)

    def best_margin(self, solver: str = "clarabel", cap: float = 1.0, **options) -> float | None:
        """Phase one: the largest t ≤ ``cap`` with every certificate constraint holding as
        P − margin·I ⪰ t I (the objective ignored). t < 0 means the program is infeasible
        (at these degrees); t ≥ 0 that it is feasible, so a failed solve of it was numerical.
        None if this solve fails too. A strictly feasible problem for any t, so an
        interior-point method handles it well."""
        problem = self.build()
        A = sp.csc_array(problem.A)
        rows, r0 = [], 0
        for con in self.constraints:
            if not con.auxiliary:
                y, v = con.monomials[:, : con.size], con.monomials[:, con.size :]
                diagonal = (y.max(axis=1) == 2) & ~v.any(axis=1)
                rows.append(r0 + np.nonzero(diagonal)[0])
            r0 += con.n_rows
        rows = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
        m, n = A.shape
        col = sp.csc_array(
            (np.ones(rows.size), (rows, np.zeros(rows.size, dtype=np.int64))), shape=(m, 1)
        )
        cap_row = sp.csc_array(np.concatenate([np.zeros(n), [1.0]])[None, :])
        A1 = sp.vstack([sp.hstack([A, col]), cap_row]).tocsc()
        c = np.zeros(n + 1)
        c[-1] = -1.0
        phase = ConicProblem(
            A1, np.concatenate([problem.b, [cap]]), c, problem.n_zero, problem.psd_sizes + [1]
        )
        backend = _backend(solver if solver != "cvxpy" else "clarabel")
        out = _interruptible(lambda: backend.solve(phase, **options))
        return float(out.x[-1]) if out.x is not None else None

    def solve(
        self, solver: str = "clarabel", verbose: bool = False, progress=None, **options
    ) -> SOSResult:
        """Build and solve. The result's status is never 'optimal' unless the solver said so.
        ``progress`` receives a line every HEARTBEAT_S seconds of a long solve."""
        if solver not in BACKENDS:
            raise ValueError(f"unknown solver '{solver}'; choose one of {BACKENDS}")
        need, have = self.memory_estimate(), _available_memory()
        if have and need > 0.9 * have:
            largest = max((b.size for c in self.constraints for b in c.blocks), default=0)
            raise MemoryError(
                f"the SOS program needs about {need / 2**30:.1f} GB "
                f"({sum(len(c.blocks) for c in self.constraints)} PSD blocks, the largest "
                f"{largest}x{largest}) but {have / 2**30:.1f} GB are available; lower the "
                "degrees, the multiplier degree or the number of grid points"
            )
        t0 = time.perf_counter()
        if solver == "cvxpy":
            from . import cvxpy_backend

            output, build_time = cvxpy_backend.solve(self, verbose=verbose, **options)
        else:
            problem = self.build()
            build_time = time.perf_counter() - t0
            backend = _backend(solver)
            output = _interruptible(
                lambda: backend.solve(problem, verbose=verbose, **options), progress
            )
        if output.x is not None and self._sense < 0:
            output.objective = -output.objective
        return SOSResult(self, output, build_time)


def _backend(solver: str):
    if solver == "clarabel":
        from . import clarabel_backend as backend
    else:
        from . import scs_backend as backend
    return backend


def _available_memory() -> float:
    """MemAvailable from /proc/meminfo in bytes (0 when unknown)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    return 0.0


def _die_with_parent(parent: int) -> None:
    """In the solver child: be killed by the kernel when the parent dies (Linux
    PR_SET_PDEATHSIG), so a SIGKILLed arccm leaves no solver behind."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass  # not Linux: the parent still kills the child on every signal it handles
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)


#: seconds between two progress lines of a running solve
HEARTBEAT_S = 30.0


def _resident_gb(pid: int) -> float | None:
    """Resident memory of process ``pid`` in GB (Linux /proc; None elsewhere)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 2**20
    except OSError:
        return None
    return None


def _interruptible(solve, progress=None):
    """Run ``solve()`` in a forked child so that Ctrl-C reaches the caller within 0.2 s.

    Solvers keep the interpreter lock during their set-up, so a thread would not do: the
    child ignores SIGINT (and dies with its parent, :func:`_die_with_parent`), the parent
    polls; on KeyboardInterrupt, SIGTERM or SIGHUP (:class:`arccm.errors.Interrupted`) the
    child is killed and the exception propagates (nothing is written after it). Without
    ``fork``, or in a daemonic process (a Dask worker, which may not have children), it runs
    in-process. ``progress`` gets a line with the elapsed time and the solver's memory every
    HEARTBEAT_S seconds.
    """
    if "fork" not in multiprocessing.get_all_start_methods() or (
        multiprocessing.current_process().daemon
    ):
        return solve()
    ctx = multiprocessing.get_context("fork")
    receive, send = ctx.Pipe(duplex=False)
    parent = os.getpid()

    def child():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGHUP, signal.SIG_DFL)
        _die_with_parent(parent)
        try:
            send.send(("ok", solve()))
        except BaseException as exc:  # noqa: BLE001 - handed to the parent
            send.send(("error", exc))

    worker = ctx.Process(target=child, name="arccm-solver", daemon=True)
    worker.start()
    t0 = next_beat = time.perf_counter()
    next_beat += HEARTBEAT_S
    try:
        while not receive.poll(0.2):
            if progress is not None and time.perf_counter() >= next_beat:
                gb = _resident_gb(worker.pid)
                progress(
                    f"  solver running: {time.perf_counter() - t0:.0f} s"
                    + (f", {gb:.2f} GB resident" if gb is not None else "")
                )
                next_beat += HEARTBEAT_S
            if not worker.is_alive():
                raise ArccmError(
                    f"the solver process died (exit code {worker.exitcode}"
                    + (", most likely out of memory" if worker.exitcode in (-6, -9) else "")
                    + "); lower [metric] degree or the number of vertex variables"
                )
        kind, value = receive.recv()
    except BaseException:
        worker.kill()
        worker.join(5)  # reap it: no zombie is left behind
        raise
    finally:
        send.close()
    worker.join()
    if kind == "error":
        raise value
    return value


def _largest_row(basis: np.ndarray, k: int) -> int:
    """The largest number of basis monomials that belong to one row y_i."""
    if basis.shape[0] == 0:
        return 0
    return int(np.bincount(np.argmax(basis[:, :k], axis=1), minlength=k).max())


def _joint(P: PolyMatrix):
    """Exponents and coefficients of yᵀP(v)y (symmetric part): rows (k + n), (·, 1 + ndec)."""
    k = P.shape[0]
    iu, ju = np.triu_indices(k)
    T = P.nterms
    t = np.repeat(np.arange(T), iu.size)
    pi, pj = np.tile(iu, T), np.tile(ju, T)
    out = np.arange(t.size)
    src_a = t * k * k + pi * k + pj
    src_b = t * k * k + pj * k + pi
    off = pi != pj
    S = sp.csr_array(
        (
            np.concatenate([np.ones(t.size), np.ones(int(off.sum()))]),
            (np.concatenate([out, out[off]]), np.concatenate([src_a, src_b[off]])),
        ),
        shape=(t.size, T * k * k),
    )
    coef = sp.csr_array(S @ P.coef)
    coef.eliminate_zeros()
    keep = np.diff(coef.indptr) > 0
    y = np.zeros((t.size, k), dtype=np.int64)
    np.add.at(y, (np.arange(t.size), pi), 1)
    np.add.at(y, (np.arange(t.size), pj), 1)
    exps = np.hstack([y, P.exps[t]])
    return exps[keep], coef[np.nonzero(keep)[0]]


def _pure_powers(zb, k, n, v, mult_deg, var_deg) -> np.ndarray:
    """σ_v's basis with the powers y_i t_v^a beyond the "auto" degree that a row's top degree
    in t_v needs: a term t_v^d of a sign the Gram part σ₀ cannot give (a data term such as
    β D Dᵀ with D = θ·sin) is carried only by σ_v (1 − t_v²) with t_v^((d−2)/2) in σ_v."""
    extra = []
    for i in range(k):
        for a in range(int(mult_deg[i]) + 1, (int(var_deg[i, v]) - 2) // 2 + 1):
            z = np.zeros(k + n, dtype=np.int64)
            z[i], z[k + v] = 1, a
            extra.append(z)
    return np.vstack([zb, *extra]) if extra else zb


def _template(joint_exps, k, n, active, box, variables, multiplier_degree, symmetric=True):
    """Choose the Gram bases and the matching matrix G for a support: degree bounds, the
    Newton polytope, diagonal consistency, and one block per sign-symmetry class
    (:mod:`arccm.sos.symmetry`) when ``symmetric``."""
    row_deg = np.full(k, -1)
    var_deg = np.zeros((k, n), dtype=np.int64)  # per row, the largest degree of each variable
    for e in joint_exps:
        d = int(e[k:].sum())
        for i in np.nonzero(e[:k])[0]:
            row_deg[i] = max(row_deg[i], d)
            var_deg[i] = np.maximum(var_deg[i], e[k:])
    half = np.where(row_deg >= 0, (row_deg + 1) // 2, -1)
    if multiplier_degree is None:  # "full": the largest that keeps the certificate's degree
        mult_deg = half - 1
    elif multiplier_degree == "auto":  # about half of that: σ_k of degree 2·max(1, ⌊d/4⌋)
        mult_deg = np.where(row_deg >= 0, np.minimum(half - 1, np.maximum(1, row_deg // 4)), -1)
    else:
        mult_deg = np.where(row_deg >= 0, multiplier_degree // 2, -1)
    generators = (
        symmetry.nullspace_gf2(joint_exps, k + n)
        if symmetric
        else np.zeros((0, k + n), dtype=np.uint8)
    )
    blocks: list[tuple[np.ndarray, str | None]] = []
    support = [joint_exps]
    for v in box:
        zb = gb.candidates(k, n, mult_deg, active)
        if multiplier_degree == "auto":
            zb = _pure_powers(zb, k, n, v, mult_deg, var_deg)
        if zb.shape[0] == 0:
            continue
        for part in symmetry.split(zb, generators):
            blocks.append((part, variables[v]))
            sums = gb.pair_sums(part)
            g2 = sums.copy()
            g2[:, k + v] += 2
            support += [sums, g2]
    support = np.vstack(support)
    z0 = gb.newton_filter(gb.candidates(k, n, half, active), support)
    parts = [gb.diagonal_consistency(z, support) for z in symmetry.split(z0, generators)]
    blocks[:0] = [(z, None) for z in parts if z.shape[0]]
    mons, cols, wts = [], [], []
    offset = 0
    for z, mult in blocks:
        N = z.shape[0]
        a, b = svec_indices(N)
        prod = z[a] + z[b]
        w = np.where(a == b, 1.0, np.sqrt(2.0))
        pos = offset + np.arange(a.size)
        if mult is None:
            mons.append(prod)
            cols.append(pos)
            wts.append(w)
        else:
            v = variables.index(mult)
            shifted = prod.copy()
            shifted[:, k + v] += 2
            mons += [prod, shifted]
            cols += [pos, pos]
            wts += [w, -w]
        offset += a.size
    allm = np.vstack([joint_exps] + mons)
    uniq, inv = np.unique(allm, axis=0, return_inverse=True)
    inv = inv.ravel()
    g_rows = inv[joint_exps.shape[0] :]
    G = sp.csr_array(
        (np.concatenate(wts), (g_rows, np.concatenate(cols))), shape=(uniq.shape[0], offset)
    )
    index = {tuple(e): i for i, e in enumerate(uniq)}
    return _Template(blocks, uniq, G, index)
