"""Sum-of-squares programs: decision polynomials, (matrix) SOS constraints on boxes, solving.

A constraint P(v) ⪰ 0 on the box B = {v : lo ≤ v ≤ hi} is certified (Putinar) by

    yᵀ P(v) y = (y⊗z₀)ᵀ Q₀ (y⊗z₀) + Σ_k g_k(t) (y⊗z_k)ᵀ Q_k (y⊗z_k),   Q_• ⪰ 0,

in the unit-box coordinates t = (v − c)/r, with g_k(t) = 1 − t_k² (order one on B). The
bases z are multipartite (one per row of P) and reduced by degree bounds, the Newton
polytope and diagonal consistency (:mod:`arccm.sos.basis`). Coefficient matching is one
sparse equality block per constraint: G·svec(Q) = coefficients of P (affine in d).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..registry import SOLVERS
from . import basis as gb
from . import certificates
from .conic import ConicProblem, SolverError, SolverOutput, smat, svec_size
from .poly import PolyMatrix
from .process import (
    available_memory,
    first_order,
    first_order_memory,
    first_order_solver,
    kkt_memory,
    run_interruptible,
    run_measured,
)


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
        self._templates: dict[bytes, gb.Template] = {}

    def scratch(self) -> SOSProgram:
        """An empty program over the same variables and symmetry that shares this one's Gram
        basis cache: a cost probe whose bases the real program then reuses."""
        probe = SOSProgram(self.variables, symmetric=self.symmetric)
        probe._templates = self._templates
        return probe

    @property
    def objective_row(self) -> sp.csr_array:
        """The objective c as a row over (1, decision variables), the sense applied
        (minimised): c[0] the constant, c[1 + i] decision variable i's coefficient."""
        return self._objective

    # ---- decision variables ----------------------------------------------------------
    def new_poly(self, monomials, shape=(1, 1), symmetric: bool = False, mask=None) -> PolyMatrix:
        """A free polynomial matrix Σ_t v^{α_t} D_t (new decision variables; ``mask`` (T, r, c)
        keeps only some entries)."""
        poly, count = PolyMatrix.decision(
            monomials, shape, self.variables, first=self.ndec, symmetric=symmetric, mask=mask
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
        *,
        multiplier_degree: int | None = None,
        auxiliary: bool = False,
        group: tuple[str, str] | None = None,
        certificate: tuple | None = None,
    ) -> SOSConstraint:
        """P(v) − margin·I ⪰ 0 for all v in ``domain`` (a box; None: everywhere).

        ``multiplier_degree`` fixes the degree of the Putinar multipliers σ_k in v: a number,
        None (the largest that keeps the certificate's degree, per row of P) or "auto" (per
        row of degree d: 2·max(1, ⌊d/4⌋), at most that).
        ``auxiliary`` marks a bound on decision values that is not part of a certificate.
        ``certificate`` is the certificate's kinds (:mod:`arccm.sos.certificates`; default
        :func:`~arccm.sos.certificates.default` of ``multiplier_degree`` and the program's
        ``symmetric``).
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
        kinds = (
            certificates.default(multiplier_degree, self.symmetric)
            if certificate is None
            else tuple(certificate)
        )
        key = b"|".join(
            [joint_exps.tobytes(), np.array(box).tobytes(), bytes(f"{k},{n},{kinds!r}", "utf-8")]
        )
        template = self._templates.get(key)
        if template is None:
            template = gb.template(
                joint_exps, k, n, active, box, variables=self.variables, kinds=kinds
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

    def memory_estimate(
        self, solver: str = "clarabel", problem: ConicProblem | None = None
    ) -> float:
        """Bytes a solve of this program needs: :func:`kkt_memory` for an interior-point
        solver, :func:`first_order_memory` of the conic data (``problem``, built when not
        given) for a first-order one."""
        if first_order(solver):
            return first_order_memory(problem if problem is not None else self.build())
        return kkt_memory((b.size for con in self.constraints for b in con.blocks), self.ndec)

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

    def _check_memory(self, solver: str, problem: ConicProblem | None) -> None:
        """Refuse a solve whose :meth:`memory_estimate` exceeds 90 % of the free memory,
        naming the first-order solver when it would fit."""
        need, have = self.memory_estimate(solver, problem), available_memory()
        if not have or need <= 0.9 * have:
            return
        largest = max((b.size for c in self.constraints for b in c.blocks), default=0)
        hint = ""
        lighter = first_order_solver()
        if lighter and not first_order(solver):
            light = first_order_memory(problem if problem is not None else self.build())
            if light <= 0.9 * have:
                hint = (
                    f', or [synthesis] solver = "{lighter}" (first order: about '
                    f"{light / 2**30:.2g} GB, many more iterations, lower accuracy)"
                )
        raise MemoryError(
            f"the SOS program needs about {need / 2**30:.1f} GB with {solver} "
            f"({sum(len(c.blocks) for c in self.constraints)} PSD blocks, the largest "
            f"{largest}x{largest}) but {have / 2**30:.1f} GB are available; lower the "
            f"degrees, the multiplier degree or the number of grid points{hint}"
        )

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
        if SOLVERS.get(solver).settings.get("input") == "program":
            solver = "clarabel"  # phase one is a conic problem of our own
        solve_with = SOLVERS.get(solver).load()
        out = run_interruptible(solve_with, phase, **options)
        return float(out.x[-1]) if out.x is not None else None

    def solve(
        self, solver: str = "clarabel", verbose: bool = False, progress=None, **options
    ) -> SOSResult:
        """Build and solve. The result's status is never 'optimal' unless the solver said so.
        ``progress`` receives a line every HEARTBEAT_S seconds of a long solve."""
        if solver not in SOLVERS:
            raise ValueError(f"unknown solver '{solver}'; choose one of {SOLVERS.names(False)}")
        plugin = SOLVERS[solver]
        solve_with = plugin.load()
        t0 = time.perf_counter()
        problem = None if plugin.settings.get("input") == "program" else self.build()
        build_time = time.perf_counter() - t0
        self._check_memory(solver, problem)
        if problem is None:  # the plug-in builds its own model from the program
            output, build_time = solve_with(self, verbose=verbose, **options)
        else:
            output, peak = run_measured(
                solve_with, problem, progress=progress, verbose=verbose, **options
            )
            if peak is not None:
                output.info["peak_gb"] = peak / 2**30  # the solver process's own peak
        if output.x is not None and self._sense < 0:
            output.objective = -output.objective
        return SOSResult(self, output, build_time)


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
