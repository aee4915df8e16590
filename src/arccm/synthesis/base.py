"""What every formulation shares: W, the treatment of θ, C3, the bounds, vertices and boxes.

A formulation turns the spec into one SOS program per (λ, μ) (:meth:`Formulation.program`).
The shared parts (docs/math.md):

* W_θ(x): a symmetric polynomial in the unactuated states x_U (degree ``degree``) and the
  metric parameters (degree ``parameter_degree``), so C2 holds by construction;
* the metric parameters either on a grid (every condition at every grid point) or as SOS
  indeterminates on Θ with their own Putinar multipliers ("continuous": every θ ∈ Θ);
* C3: μW ∓ ∂W/∂θᵢ ⪰ εI and the bounds (w_lo + ε)I ⪯ W ⪯ (w_hi − ε)I;
* a C1-type condition C(v) ⪯ 0 multi-affine in some variables (actuated states, parameters
  at vertices) is imposed at the vertices of their box — exact, because λ_max of a matrix
  affine in one variable is convex in it — and as a matrix SOS in the others.

Subclasses say what C1 is (:meth:`Formulation.c1_conditions`).
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np
import sympy

from ..errors import ArccmError
from ..metric.conditions import c1_terms
from ..model import surrogates
from ..model.spec import SystemSpec
from ..sos import SOSProgram
from ..sos.poly import PolyMatrix, from_sympy, monomials
from . import symmetry, uncertainty
from .size import check_size


@dataclass
class Program:
    """An SOS program for fixed (λ, μ) and the decision polynomials a metric is read from."""

    sos: SOSProgram
    W: PolyMatrix
    beta: PolyMatrix | None  # β = 1/γ (None: no unmatched uncertainty)
    damping: PolyMatrix | float  # c (a decision variable in rigorous mode)
    w_hi: PolyMatrix | float  # upper bound of W (a decision variable for "condition")
    objective: str  # "gamma" (max β), "condition" (min w_hi, w_lo fixed) or "tube" (min α)
    margins: dict  # ε of each kind of constraint ("bounds", "C1", "C3")
    alpha: PolyMatrix | None = None  # α ≥ 1/β and C W Cᵀ ⪯ 2λα I per output ("tube")
    Y: PolyMatrix | None = None  # the feedback's Y with [metric] feedback = "polynomial"


class Parameters:
    """How the metric parameters are covered: a grid of points, or continuously on Θ."""

    def __init__(self, spec: SystemSpec, how: str, grid: int):
        self.how = how
        self.names = spec.metric_parameters
        self.box = {t: spec.parameters[t] for t in self.names}
        if how == "grid":
            axes = [np.linspace(*spec.parameters[t], grid) for t in self.names]
            self.points = [
                dict(zip(self.names, pt, strict=True)) for pt in itertools.product(*axes)
            ]
            self.points_per_parameter = grid
        else:
            self.points = [{}]  # one "point": θ stays an indeterminate
            self.points_per_parameter = None

    @property
    def domain(self) -> dict:
        """Extra box of the SOS indeterminates: Θ for the metric parameters when continuous."""
        return dict(self.box) if self.how == "continuous" else {}

    def describe(self) -> str:
        if self.how == "continuous" or not self.names:
            return "all theta in Theta"
        return f"the {len(self.points)} grid points of ({', '.join(self.names)})"

    def record(self) -> dict:
        rec = {"parameters": self.names, "parameters_as": self.how}
        if self.how == "grid":
            rec["points_per_parameter"] = self.points_per_parameter
            rec["values"] = {t: sorted({p[t] for p in self.points}) for t in self.names}
        return rec


class Formulation:
    """Base of the formulations: variables, W, C3, bounds and the vertex/box logic."""

    mode = ""

    def __init__(self, spec: SystemSpec, parameters: Parameters, extra_variables=(), lam=None):
        self.spec = spec
        self.parameters = parameters
        self.U, self.R = spec.unactuated, spec.actuated
        self.metric_params = spec.metric_parameters
        check_size(self)  # before any monomial is enumerated
        m = spec.metric
        lam = spec.synthesis.lam if lam is None else lam
        #: the surrogates' tolerance: given, or 1 % of the largest λ asked for
        self.surrogate_tolerance = m.surrogate_tolerance or 1e-2 * float(np.max(lam))
        self.surrogates = []
        try:
            terms = surrogates.find(self.surrogate_sources(), spec.states)
        except ValueError as exc:  # a term of two states in a matched row (rigorous mode)
            raise ArccmError(f"{spec.source}: [dynamics] {exc}") from None
        for term, st in terms:
            try:
                self.surrogates.append(
                    surrogates.build(
                        term, st, spec.domain[st], m.surrogate_degree, self.surrogate_tolerance
                    )
                )
            except ValueError as exc:
                raise ArccmError(f"{spec.source}: [metric] no surrogate: {exc}") from None
        self.remainders = [
            v for sur in self.surrogates for v in (sur.value_variable, sur.derivative_variable)
        ]
        self.vars = spec.states + list(spec.parameters) + list(extra_variables) + self.remainders
        self.other_params = [t for t in spec.parameters if t not in self.metric_params]
        idx = {v: i for i, v in enumerate(self.vars)}
        w_states = (
            [spec.states.index(st) for st in spec.metric.states] if spec.metric.states else self.U
        )
        mx = monomials(len(self.vars), spec.metric.degree, only=w_states)
        mp = (
            monomials(
                len(self.vars),
                spec.metric.parameter_degree,
                only=[idx[t] for t in self.metric_params],
            )
            if self.metric_params
            else mx[:1] * 0
        )
        self.W_monomials = (mx[:, None, :] + mp[None, :, :]).reshape(-1, len(self.vars))
        self.polynomial_Y = spec.feedback == "polynomial"
        if self.polynomial_Y:  # Y(x_W, θ_metric) of its own degree, as W's variables
            my = monomials(len(self.vars), m.feedback_degree or m.degree, only=w_states)
            self.Y_monomials = (my[:, None, :] + mp[None, :, :]).reshape(-1, len(self.vars))
        x, th = spec.symbols
        F = spec.drift(th)
        self.F_U, self.A_U = self.drift_and_jacobian(F.extract(self.U, [0]))
        # the channel d = (θ̃, w) of EB1: D_aug = [D, B_w] (one β = 1/γ for both)
        D_aug = sympy.Matrix.hstack(spec.D, spec.Bw) if spec.q else spec.D
        DU = D_aug.extract(self.U, list(range(D_aug.shape[1]))) if D_aug.shape[1] else None
        self.DDt = self.outer_bound(DU) if DU is not None and any(DU) else None
        if self.polynomial_Y:  # C1's actuated rows stay: f, A and D Dᵀ in every row
            self.F_all, self.A_all = self.drift_and_jacobian(F)
            self.DDt_all = self.outer_bound(D_aug) if D_aug.shape[1] and any(D_aug) else None
            if self.DDt_all is not None:  # one bound of D Dᵀ for the whole matrix
                self.DDt = self.DDt_all[self.U, self.U]
        #: the states' boxes the conditions are SOS in: the unactuated states (and, with weak
        #: C2, the actuated states W depends on)
        boxed = sorted(set(self.U) | set(w_states))
        self.box_U = {spec.states[i]: spec.domain[spec.states[i]] for i in boxed}
        self.uncertainty = spec.synthesis.uncertainty
        self.treatments: dict[str, dict] = {}  # condition -> how its affine variables are covered
        #: boxes of every variable that may be put at vertices or become an indeterminate
        self.boxes = {**spec.domain, **spec.parameters}
        for sur in self.surrogates:
            self.boxes[sur.value_variable] = (-sur.bound, sur.bound)
            self.boxes[sur.derivative_variable] = (-sur.derivative_bound, sur.derivative_bound)

    def surrogate_sources(self) -> list:
        """The expressions whose non-polynomial terms get surrogates: the unactuated rows of f,
        of D (θ·g(x) terms) and of B_w; every row with a polynomial Y (nothing is cancelled)."""
        D = sympy.Matrix.hstack(self.spec.D, self.spec.Bw) if self.spec.q else self.spec.D
        rows = range(self.spec.n) if self.spec.feedback == "polynomial" else self.U
        return [self.spec.f[i] for i in rows] + [D[i, j] for i in rows for j in range(D.shape[1])]

    def outer_bound(self, D: sympy.Matrix) -> PolyMatrix:
        """A polynomial upper bound of D Dᵀ (in the Loewner order) for every admissible
        remainder. Without surrogates in D it is D Dᵀ. With D = D₀ + Σ_r ρ_r D_r (affine in
        the remainders ρ_r ∈ [−ε_r, ε_r]), (Σ_r ρ_r D_r)(Σ_r ρ_r D_r)ᵀ ⪯ K Σ_r ε_r² D_r D_rᵀ
        (Cauchy–Schwarz over the K terms), so
        D Dᵀ ⪯ D₀D₀ᵀ + Σ_r ρ_r (D₀D_rᵀ + D_rD₀ᵀ) + K Σ_r ε_r² D_r D_rᵀ — affine in ρ, as C1
        needs, at a cost O(ε²). A D not affine in ρ keeps the exact product."""
        if not self.surrogates:
            return self.poly(D * D.T)
        Ds = surrogates.replace_values(D, self.surrogates)
        rho = [sympy.Symbol(s.value_variable) for s in self.surrogates]
        bounds = [s.bound for s in self.surrogates]
        parts = [(r, e, Ds.diff(r)) for r, e in zip(rho, bounds, strict=True)]
        parts = [(r, e, Dr) for r, e, Dr in parts if any(Dr)]
        if not parts or any(any(Dr.diff(q) for q in rho) for _, _, Dr in parts):
            return self.poly(sympy.expand(Ds * Ds.T))
        D0 = Ds.subs({r: 0 for r in rho})
        out = D0 * D0.T
        for r, e, Dr in parts:
            out += r * (D0 * Dr.T + Dr * D0.T) + len(parts) * e**2 * (Dr * Dr.T)
        return self.poly(sympy.expand(out))

    @functools.cached_property
    def generators(self) -> np.ndarray:
        """Generators of the sign group of the data (:mod:`.symmetry`): a variable may flip
        only if its box is symmetric about 0 (and, on a grid, no metric parameter)."""
        if not self.spec.synthesis.symmetry:
            return np.zeros((0, len(self.vars)), dtype=np.uint8)
        fixed = [
            v
            for v in self.vars
            if v not in self.boxes
            or abs(sum(self.boxes[v])) > 1e-12 * max(1.0, *map(abs, self.boxes[v]))
            or (self.parameters.how == "grid" and v in self.metric_params)
        ]
        vectors, matrices = self.symmetry_data()
        T = self.spec.transformed_by.T if self.spec.transformed_by is not None else None
        shape = None if T is None else T @ T.T
        return symmetry.group(
            self.vars, self.spec.states, vectors, matrices, fixed=fixed, shape=shape
        )

    def symmetry_data(self):
        """([(state index, drift row)], [(matrix, row states, column states)]) whose
        equivariance defines the sign group."""
        n, U = self.spec.n, self.U
        vectors = list(zip(U, self.F_U, strict=True))
        matrices = [(self.A_U, U, list(range(n)))]
        if self.DDt is not None:
            matrices.append((self.DDt, U, U))
        return vectors, matrices

    def new_feedback(self, prog) -> PolyMatrix:
        """Y = B_R⁻¹ Y_v with Y_v = B_R Y the decision polynomial (m × n): in the inputs
        v = B_R u the actuated rows transform like states, so Y_v keeps the invariant entries
        of the sign group as W does (Y_v(σ∘x) = σ_R Y_v(x) σ)."""
        R, every = self.R, list(range(self.spec.n))
        invariant = symmetry.mask(
            self.Y_monomials, self.generators, R, every, self.vars, states=self.spec.states
        )
        Yv = self.unit(prog.new_poly(self.Y_monomials, (len(R), self.spec.n), mask=invariant))
        B_R = np.array(self.spec.B, dtype=float)[R, :]
        return PolyMatrix.constant(np.linalg.inv(B_R), self.vars) @ Yv

    def unit(self, poly: PolyMatrix) -> PolyMatrix:
        """A decision polynomial written in the unit-box variables s = (v − c)/r of the
        variables with a box, as a polynomial in v: P(v) = P̃((v − c)/r). The solver then sees
        decision variables of one scale whatever the boxes (conditioning)."""
        centre, radius = np.zeros(len(self.vars)), np.ones(len(self.vars))
        for i, v in enumerate(self.vars):
            if v in self.boxes and poly.exps[:, i].max(initial=0):
                lo, hi = self.boxes[v]
                c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
                centre[i], radius[i] = -c / r, 1.0 / r
        return poly.scale_variables(centre, radius)

    def drift_and_jacobian(self, FU: sympy.Matrix):
        """Polynomials of the unactuated rows F_U and of their Jacobian A_U, with every
        surrogate's remainder as a bounded variable (:mod:`arccm.model.surrogates`)."""
        if self.surrogates:
            F, A = surrogates.substitute(FU, self.surrogates, self.spec.states)
        else:
            F, A = FU, FU.jacobian(sympy.Matrix(self.spec.symbols[0]))
        return [self.poly(F[k]) for k in range(F.shape[0])], self.poly(A)

    def poly(self, expr) -> PolyMatrix:
        return from_sympy(expr, self.vars)

    def unmatched_block(self, W, A_U, F_U, point, *, lam, beta) -> PolyMatrix:
        """−Σ_{k∈U} ∂W_UU/∂x_k F_k + He(A_U W_{:,U}) + 2λW_UU + β D_U D_Uᵀ at θ = ``point``."""
        U = self.U
        dW_F = sum(F_U[k].subs(point) * W.diff(self.vars[j])[U, U] for k, j in enumerate(U))
        DDt = beta * self.DDt if beta is not None and self.DDt is not None else None
        return c1_terms(W[U, U], A_U.subs(point) @ W[:, U], dW_F, lam, DDt)

    # ---- the interface ------------------------------------------------------------------
    def c1_conditions(
        self, W, point, lam, beta, *, damping, Y=None
    ) -> list[tuple[str, PolyMatrix, list]]:
        """(name, C, rows) with C(v) ⪯ 0 to certify at θ = ``point`` (empty: continuous);
        ``rows`` are the states of C's rows; ``Y`` the polynomial feedback, if any."""
        raise NotImplementedError

    def new_damping(self, prog: SOSProgram, opts):
        """c of the matched block: a number, or a decision variable."""
        return float(opts.matched_damping)

    def certificate_basis(self) -> str:
        """What the certificate proves, in words (recorded in the file)."""
        if self.spec.metric.c2 == "weak" and not self.spec.p:
            return (
                "C1 in its B_perp form with weak C2 (W's unactuated block independent of the "
                "actuated states; a plain CCM: the min-norm feedback) and bounds, for all x in X"
            )
        if self.spec.metric.c2 == "weak":
            return self.describe_basis().replace(
                "C1-R (", "C1-R in its B_perp form with weak C2 (the min-norm feedback less the "
                "mismatch allowance; ", 1,
            )  # fmt: skip
        w = ", ".join(f"|{k}| <= {b:g}" for k, b in self.spec.disturbances.items())
        if not self.spec.p:
            if self.spec.q:
                return (
                    f"C1-R of a robust CCM (dynamics at every disturbance {w}, channel gain "
                    "gamma) and bounds, for all x in X"
                )
            return "C1 (a plain CCM: no parameters) and bounds, for all x in X"
        return self.describe_basis() + (f", and every disturbance {w}" if self.spec.q else "")

    def describe_basis(self) -> str:
        raise NotImplementedError

    def record(self) -> dict:
        opts = self.spec.synthesis
        rec = {
            "grid": self.parameters.record(),
            "uncertainty": dict(self.treatments),
            "symmetry": [
                [v for v, g in zip(self.vars, gen, strict=True) if g] for gen in self.generators
            ],
            "multiplier_degree": {None: "full"}.get(opts.multiplier_degree, opts.multiplier_degree),
            "c2": self.spec.metric.c2,
        }
        if self.surrogates:
            rec["surrogates"] = [s.record() for s in self.surrogates]
            rec["surrogate_tolerance"] = self.surrogate_tolerance
        return rec

    # ---- the program --------------------------------------------------------------------
    def objective_name(self, opts) -> str:
        """``objective`` of the spec: default "tube" with disturbances and outputs, "gamma"
        with parameters or disturbances, else "condition"."""
        spec = self.spec
        uncertain = spec.p > 0 or spec.q > 0
        tube_outputs = self.tube_outputs()
        default = "tube" if spec.q and tube_outputs else "gamma" if uncertain else "condition"
        name = opts.objective or default
        if name == "tube" and not (spec.q and tube_outputs):
            raise ArccmError(
                f'{spec.source}: objective = "tube" needs [disturbances] and [outputs] in the '
                "states (the tube is the outputs' peak gain from the disturbances); declare "
                'them or use objective = "gamma"'
            )
        if name == "gamma" and not uncertain:
            raise ArccmError(
                f'{self.spec.source}: objective = "gamma" needs parameters (gamma bounds '
                'their effect); use objective = "condition"'
            )
        if name == "condition" and uncertain:
            raise ArccmError(
                f'{self.spec.source}: objective = "condition" with parameters or disturbances '
                'is not supported (gamma must be bounded too); use "gamma"'
            )
        return name

    def tube_outputs(self) -> dict:
        """``{output: (C_z, D_z)}`` whose tube the "tube" objective bounds, C_z in the
        coordinates of the formulation (C T⁻¹ when z = T x): the outputs in the states alone,
        and those with inputs too when Y is a decision polynomial."""
        spec = self.spec
        T = spec.transformed_by
        return {
            name: (C if T is None else C @ T.T_inv, d)
            for name, (C, d) in spec.output_matrices.items()
            if self.polynomial_Y or not np.any(d)
        }

    def program(self, lam: float, mu: float, opts, progress=None, bound=None) -> Program:
        """The SOS program for fixed (λ, μ).

        With ``bound``, the primary objective is constrained (β ≥ bound, or w_hi ≤ bound)
        and the matched damping c is minimised instead.
        """
        spec = self.spec
        prog = SOSProgram(self.vars, symmetric=spec.synthesis.symmetry)
        everything = list(range(spec.n))
        invariant = symmetry.mask(
            self.W_monomials, self.generators, everything, everything, self.vars,
            states=spec.states,
        )  # fmt: skip
        if spec.metric.c2 == "weak":  # W_UU independent of the actuated states: weak C2
            moves = self.W_monomials[:, self.R].any(axis=1)
            unactuated = np.zeros((spec.n, spec.n), dtype=bool)
            unactuated[np.ix_(self.U, self.U)] = True
            invariant = invariant & ~(moves[:, None, None] & unactuated[None])
        W = self.unit(
            prog.new_poly(self.W_monomials, (spec.n, spec.n), symmetric=True, mask=invariant)
        )
        objective = self.objective_name(opts)
        Y = self.new_feedback(prog) if self.polynomial_Y else None
        # β = 1/γ whenever there are parameters: the D δθ term of EB1 needs it in every row
        # (Y cancels its actuated rows with the same β); None only for a plain CCM
        beta = prog.new_scalar() if self.spec.p or self.spec.q else None
        damping = self.new_damping(prog, opts)
        md = opts.multiplier_degree
        margins = self.margins(opts, lam, mu)
        eps = margins["C1"]
        # w_lo I ⪯ W ⪯ w_hi I, in x: in z = T x that is w_lo T Tᵀ ⪯ W_z ⪯ w_hi T Tᵀ
        T = spec.transformed_by.T if spec.transformed_by is not None else np.eye(spec.n)
        shape = T @ T.T
        lo = PolyMatrix.constant(opts.w_lo * shape, self.vars)
        if objective == "condition":
            w_hi = prog.new_scalar()
            hi = w_hi * PolyMatrix.constant(shape, self.vars)
        else:
            w_hi = float(opts.w_hi)
            hi = PolyMatrix.constant(w_hi * shape, self.vars)
        dW = [W.diff(t) for t in self.metric_params]
        box = {**self.box_U, **self.parameters.domain}
        points = self.parameters.points
        for g, point in enumerate(points):
            at = f"@{g}" if len(points) > 1 else ""
            Wg = W.subs(point)
            Yg = Y.subs(point) if Y is not None else None
            for name, C, rows in self.c1_conditions(Wg, point, lam, beta, damping=damping, Y=Yg):
                uncertainty.impose(self, prog, C, rows, box, name=f"{name}{at}", eps=eps, md=md)
            eb = margins["bounds"]
            # P ⪰ εI as −P ⪯ −εI: W affine in θ is then checked at Θ's vertices, in x alone
            uncertainty.impose(
                self, prog, lo - Wg, everything, box, name=f"W>=w_lo{at}", eps=eb, md=md
            )
            uncertainty.impose(
                self, prog, Wg - hi, everything, box, name=f"W<=w_hi{at}", eps=eb, md=md
            )
            for t, dWt in zip(self.metric_params, dW, strict=True):
                dg = dWt.subs(point)
                for sign, label in ((-1.0, "+"), (1.0, "-")):
                    uncertainty.impose(
                        self,
                        prog,
                        -(mu * Wg + sign * dg),
                        everything,
                        box,
                        name=f"C3{label}{t}{at}",
                        eps=margins["C3"],
                        md=md,
                    )
            if progress and len(points) > 1 and (g + 1) % max(1, len(points) // 10) == 0:
                progress(f"  formulated grid point {g + 1}/{len(points)}")
        if beta is not None:
            prog.add_sos(beta, name="beta>=0", auxiliary=True)
            prog.add_sos(
                PolyMatrix.constant(1.0 / opts.gamma_min, self.vars) - beta,
                name="beta<=1/gamma_min",
                auxiliary=True,
            )
        program = Program(prog, W, beta, damping, w_hi, objective, margins, Y=Y)
        if objective == "tube":
            program.alpha = self.tube_constraints(prog, W, beta=beta, lam=lam, box=box, Y=Y)
        self.set_objective(program, bound)
        return program

    def tube_constraints(self, prog, W, *, beta, lam, box, Y=None) -> PolyMatrix:
        """α with α ≥ 1/β (as [α 1; 1 β] ⪰ 0) and R W⁻¹ Rᵀ ⪯ 2λα I on X × Θ for every output
        of :meth:`tube_outputs`, R = C W + D_z Y (C W Cᵀ ⪯ 2λα I without inputs; with them the
        Schur form [2λα I, R; Rᵀ, W] ⪰ 0), so |z − z_d|² ≤ λ_max(RW⁻¹Rᵀ)·γw̄²/(2λ) ≤ α²w̄²
        (docs/math.md §4b; w_hi stays fixed, it bounds the gain). Auxiliary: the file's tubes
        are certified afterwards with W, Y fixed (:mod:`arccm.metric.tubes`)."""
        alpha = prog.new_scalar()
        one = PolyMatrix.constant(1.0, self.vars)
        prog.add_sos(
            PolyMatrix.block([[alpha, one], [one, beta]]), name="alpha>=1/beta", auxiliary=True
        )
        for name, (C, Dz) in self.tube_outputs().items():
            cc = PolyMatrix.constant(np.atleast_2d(C), self.vars)
            k = cc.shape[0]
            bound = 2.0 * lam * alpha * PolyMatrix.constant(np.eye(k), self.vars)
            if np.any(Dz):
                R = cc @ W + PolyMatrix.constant(np.atleast_2d(Dz), self.vars) @ Y
                P = PolyMatrix.block([[bound, R], [R.T, W]])
            else:
                P = bound - cc @ W @ cc.T
            prog.add_sos(
                P,
                domain=box,
                name=f"tube:{name}",
                multiplier_degree=self.spec.synthesis.multiplier_degree,
                auxiliary=True,
            )
        return alpha

    def margins(self, opts, lam: float, mu: float) -> dict[str, float]:
        """ε of each kind of constraint (P ⪰ εI), relative to the scale it protects: the
        bounds w_lo, C1 (and its dominance constraints) 2λ·w_lo, C3 μ·w_lo — so the margin
        costs a fraction ``margin`` of the rate at W's smallest eigenvalue, whatever w_lo."""
        rel, w = opts.margin, opts.w_lo
        return {"bounds": rel * w, "C1": rel * 2 * lam * w, "C3": rel * max(mu, 1e-3) * w}

    def set_objective(self, program: Program, bound=None) -> None:
        """Maximise β = 1/γ ("gamma"), minimise w_hi ("condition") or α ("tube"); with
        ``bound``, keep that objective within it and minimise c."""
        prog = program.sos
        primary = {"gamma": program.beta, "condition": program.w_hi, "tube": program.alpha}[
            program.objective
        ]
        if bound is None or isinstance(program.damping, float):
            (prog.maximize if program.objective == "gamma" else prog.minimize)(primary)
            return
        limit = PolyMatrix.constant(bound, self.vars)
        keep = primary - limit if program.objective == "gamma" else limit - primary
        prog.add_sos(keep, name="objective within bound", auxiliary=True)
        prog.minimize(program.damping)
