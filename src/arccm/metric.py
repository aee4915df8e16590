"""The coefficient file (the offline/online contract) and the metric it describes.

``ContractionMetric`` evaluates the dual metric W_θ(x) (a polynomial in the unactuated
states and the metric parameters), its derivatives, M = W⁻¹ and the controller matrix

    Y_θ(x) = −B_R⁻¹ Z_θ(x),   Z = rows R of  −∂_{F_θ(x,0)}W + He(A_θ W) + 2λW + (1/γ) D Dᵀ,

with the (R, R) block halved and (c/2)I added, R the actuated rows (docs/math.md, "cancel every
term of C1 in the matched rows"); when B acts on more than m rows, in the coordinates
z = T x of :mod:`arccm.coordinates`. With this Y, C1 becomes diag(Q_UU, −cI), so C1 holds
iff its unmatched block does, which is what the synthesis certifies.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import warnings
from pathlib import Path

import numpy as np

from .dynamics import Dynamics
from .errors import ArccmError, MetricFileError
from .files import write_json_atomic
from .limits import exceeded, limit, read_bounded
from .poly import monomial_values
from .spec import SystemSpec, parse_spec

FORMAT = "arccm-metric"
VERSION = 1
CONVENTIONS = {
    "lam": "lam is the distance rate; the energy decays at 2*lam; C1 uses 2*lam",
    "C1": "-d_F W + He(A W + B Y) + 2 lam W + (1/gamma) D D^T <= 0, F = f + D theta (u = 0)",
    "C1-R": "C1 with W, Y at theta_hat and F, A at any vartheta in Theta with "
    "|theta_hat_i - vartheta_i| <= estimation_error_i (rigorous mode)",
    "C2": "W does not change along the columns of B (constant B): W is a polynomial in the "
    "unactuated coordinates; with spec metric.c2 = weak only the unactuated block W_UU is, "
    "C1 is imposed in the B_perp form (its UU block, no Y) and the feedback is min-norm",
    "C3": "-mu W <= dW/dtheta_i <= mu W for each metric parameter",
    "bounds": "w_lo I <= W <= w_hi I",
    "gamma": "gamma = alpha^2 = 1/beta",
    "Y": "Y = -B_R^{-1} (Z + c/2 [0 I]) with Z the actuated rows R of the C1 terms at theta_hat, "
    "(R,R) block halved (c = Y.matched_damping); B_R = rows R of B, invertible; with "
    "Y.coordinates (B acting on more than m rows) this holds in z = T x, Q_z = T Q T^T, and "
    "Y = Y_z T^-T; W is stored in x",
    "dW_dx": "dW_dx[..., k, i, j] = dW_ij / dx_k",
}
REQUIRED = (
    "format",
    "version",
    "spec",
    "mode",
    "variables",
    "W",
    "lam",
    "mu",
    "gamma",
    "w_lo",
    "w_hi",
)
MODES = ("rigorous", "paper")
MAX_EXPONENT = 64
Y_FORMS = ("matched_cancellation", "none")  # "none": weak C2, no Y (the min-norm feedback)


class ContractionMetric:
    """W_θ(x), Y_θ(x), M_θ(x) of an aRCCM, evaluated for one point or a batch.

    ``x`` is (n,) or (N, n); ``theta`` is the full parameter vector (p,) or (N, p), in the
    spec's order. Batched calls return arrays with a leading N axis.
    """

    def __init__(
        self,
        spec: SystemSpec,
        exps,
        coefficients,
        lam,
        mu,
        gamma,
        w_lo,
        w_hi,
        mode="paper",
        matched_damping=1.0,
        record: dict | None = None,
    ):
        self.spec = spec
        self.dynamics = Dynamics(spec)
        self.exps = np.asarray(exps, dtype=np.int64)
        self.coefficients = np.asarray(coefficients, dtype=float)
        self.lam, self.mu, self.gamma = float(lam), float(mu), float(gamma)
        self.w_lo, self.w_hi = float(w_lo), float(w_hi)
        self.mode = mode
        self.matched_damping = float(matched_damping)
        self.record = dict(record or {})
        n = spec.n
        self.n, self.m, self.p = n, spec.m, spec.p
        self.beta = 0.0 if self.gamma == 0 else 1.0 / self.gamma  # γ = 0: no parameters
        self.actuated = spec.actuated
        #: "strong" or "weak" C2 (spec [metric] c2): with weak C2 there is no Y, C1 is its
        #: B⊥ form, and only the min-norm feedback is certified
        self.c2 = spec.metric.c2
        self._flat = self.coefficients.reshape(len(self.coefficients), n * n)
        X = np.array([spec.domain[v] for v in spec.states]).T
        T = np.array([spec.parameters[t] for t in spec.parameters]).reshape(-1, 2).T
        self._lo = np.concatenate([X[0], T[0]]) - 1e-9
        self._hi = np.concatenate([X[1], T[1]]) + 1e-9
        self._warned = False
        # at(θ): the x-monomials of W and the map collapsing the θ-monomials onto them are
        # fixed; the last frozen metric is cached as one (θ, FrozenMetric) tuple, replaced
        # whole, so threads sharing this object never see another thread's θ
        x_exps, index = np.unique(self.exps[:, :n], axis=0, return_inverse=True)
        self._collapse = np.zeros((x_exps.shape[0], len(self.exps)))
        self._collapse[index.ravel(), np.arange(len(self.exps))] = 1.0
        self._frozen_structure = _FrozenStructure(x_exps, n)
        self._frozen = None
        #: whether the file's digest matched (None: not loaded from a file); see ``uncertified``
        self.uncertified: str | None = None
        self._spot = None
        self._B_R_inv = np.linalg.inv(self.dynamics.B[self.actuated, :])
        coords = spec.coordinates
        self._T = None if coords is None else coords.T
        self._T_inv_T = None if coords is None else coords.T_inv.T
        # derivative polynomials ∂W/∂v for every variable v = (x, θ)
        self._dexps, self._dcoef = [], []
        for v in range(n + self.p):
            e = self.exps[:, v]
            keep = e > 0
            de = self.exps[keep].copy()
            de[:, v] -= 1
            self._dexps.append(de)
            self._dcoef.append(self.coefficients[keep] * e[keep, None, None])

    def __repr__(self) -> str:
        return (
            f"ContractionMetric({self.spec.name!r}, mode={self.mode!r}, lam={self.lam:g}, "
            f"mu={self.mu:g}, gamma={self.gamma:.5g}, c={self.matched_damping:.4g}, "
            f"{len(self.exps)} monomials)"
        )

    @property
    def estimation_error(self) -> dict[str, float]:
        """eᵢ with |θ̂ᵢ − ϑᵢ| ≤ eᵢ covered by the C1-R certificate (default: Θ's full widths)."""
        full = {t: hi - lo for t, (lo, hi) in self.spec.parameters.items()}
        return {**full, **self.record.get("estimation_error", {})}

    @property
    def spot_check(self):
        """:func:`arccm.verify.verify` at 500 samples and up to 1500 corner and face points
        (about 0.1 s), computed once: what ``simulate`` checks before it runs."""
        if self._spot is None:
            from .verify import verify

            self._spot = verify(self, samples=500, max_structured=1500, seed=1)
        return self._spot

    @property
    def certified(self) -> bool:
        """False when the file's content does not match its digest (``uncertified`` says why)."""
        return self.uncertified is None

    def at(self, theta) -> FrozenMetric:
        """W_θ(x) for one fixed θ (e.g. the current estimate θ̂), fast for few points.

        Thread-safe: the cache is one immutable tuple, replaced whole."""
        th = self._theta(theta)
        cached = self._frozen
        if cached is not None and np.array_equal(cached[0], th):
            return cached[1]
        th_mono = (
            np.prod(th ** self.exps[:, self.n :], axis=1) if self.p else np.ones(len(self.exps))
        )
        frozen = FrozenMetric._of(
            self._frozen_structure, self._collapse @ (th_mono[:, None] * self._flat)
        )
        self._frozen = (th, frozen)
        return frozen

    def _theta(self, theta) -> np.ndarray:
        """One θ as a (p,) array: finite, the right length (warns once outside Θ)."""
        th = np.asarray(theta, dtype=float)
        if th.size != self.p or th.ndim > 1:
            raise ValueError(
                f"theta must be one vector of p = {self.p} entries {list(self.spec.parameters)}, "
                f"got shape {th.shape}"
            )
        th = th.reshape(self.p)
        if not np.isfinite(th).all():
            raise ValueError("theta must be finite (got NaN or inf)")
        self._warn_outside(th[None], slice(self.n, None))
        return th

    def _warn_outside(self, pts, columns=slice(None)) -> None:
        """Warn once if points of X × Θ (or of the ``columns`` of it) leave the box."""
        lo, hi = self._lo[columns], self._hi[columns]
        if (
            not self._warned
            and pts.size
            and ((pts.min(axis=0) < lo).any() or (pts.max(axis=0) > hi).any())
        ):
            self._warned = True
            warnings.warn(
                "x or theta lies outside X x Theta: the metric is certified only on the box",
                stacklevel=4,
            )

    # ---- evaluation ---------------------------------------------------------------------
    def _points(self, x, theta):
        """(N, n + p) points [x, θ] after checking shapes and finiteness (warns once outside
        X × Θ); the hot path of every evaluation, so a handful of numpy calls."""
        x = np.asarray(x, dtype=float)
        shape, single = x.shape, x.ndim == 1
        x = x[None] if single else x
        if x.ndim != 2 or x.shape[1] != self.n:
            raise ValueError(
                f"x must have n = {self.n} entries ({', '.join(self.spec.states)}) per point, "
                f"got shape {shape}"
            )
        th = np.asarray(theta, dtype=float)
        if self.p == 1 and th.ndim == 0:
            th = th.reshape(1)
        if self.p and th.shape[-1:] != (self.p,):
            raise ValueError(
                f"theta must have p = {self.p} entries {list(self.spec.parameters)} per point, "
                f"got shape {th.shape}"
            )
        th = th.reshape(-1, self.p) if self.p else np.zeros((1, 0))
        N = x.shape[0]
        if th.shape[0] not in (1, N):
            raise ValueError(f"x has {N} points but theta has {th.shape[0]}")
        pts = np.empty((N, self.n + self.p))
        pts[:, : self.n] = x
        pts[:, self.n :] = th
        if not np.isfinite(pts).all():
            raise ValueError("x and theta must be finite (got NaN or inf)")
        self._warn_outside(pts)
        return pts, single

    def _eval(self, exps, coef, pts):
        if exps.shape[0] == 0:
            return np.zeros((pts.shape[0], self.n, self.n))
        return np.einsum("nt,tij->nij", monomial_values(pts, exps), coef)

    def W(self, x, theta):
        """Dual metric W_θ(x): (n, n) or (N, n, n)."""
        pts, single = self._points(x, theta)
        out = self._eval(self.exps, self.coefficients, pts)
        return out[0] if single else out

    def dW_dx(self, x, theta):
        """∂W/∂x_k stacked on axis −3: (n, n, n) or (N, n, n, n)."""
        pts, single = self._points(x, theta)
        out = np.stack([self._eval(self._dexps[k], self._dcoef[k], pts) for k in range(self.n)], 1)
        return out[0] if single else out

    def dW_dtheta(self, x, theta):
        """∂W/∂θ_i stacked on axis −3: (p, n, n) or (N, p, n, n)."""
        pts, single = self._points(x, theta)
        out = (
            np.stack(
                [
                    self._eval(self._dexps[self.n + i], self._dcoef[self.n + i], pts)
                    for i in range(self.p)
                ],
                1,
            )
            if self.p
            else np.zeros((pts.shape[0], 0, self.n, self.n))
        )
        return out[0] if single else out

    def M(self, x, theta):
        """Metric M_θ(x) = W_θ(x)⁻¹."""
        return np.linalg.inv(self.W(x, theta))

    def c1_terms(self, x, theta, W=None, dW=None):
        """−∂_{F_θ(x,0)}W + He(A_θ W) + 2λW + (1/γ) D Dᵀ (C1 without the B Y terms): (N, n, n)."""
        pts, _ = self._points(x, theta)
        xs, th = pts[:, : self.n], pts[:, self.n :]
        W = self._eval(self.exps, self.coefficients, pts) if W is None else W
        dW = self.dW_dx(xs, th).reshape(-1, self.n, self.n, self.n) if dW is None else dW
        F, A, D = self.dynamics.drift_jacobian_D(xs, th)
        AW = A @ W
        Q = -np.einsum("nk,nkij->nij", F, dW) + AW + np.swapaxes(AW, 1, 2) + 2 * self.lam * W
        if self.p:
            Q = Q + self.beta * D @ np.swapaxes(D, 1, 2)
        return Q

    def Y(self, x, theta):
        """Controller matrix Y_θ(x) (m, n) or (N, m, n), including the cancellation terms."""
        x_arr = np.asarray(x, dtype=float)
        single = x_arr.ndim == 1
        Q = self.c1_terms(x, theta)
        Y = self.y_from_terms(Q)
        return Y[0] if single else Y

    def y_from_terms(self, Q):
        """Y = −B_R⁻¹ (Z + (c/2)[0 I]), Z the actuated rows R of Q with its (R, R) block halved:
        He(B Y) then cancels rows and columns R of Q and leaves −cI there."""
        if self.c2 == "weak":
            raise ArccmError(
                "this metric has C2 in its weak form: it defines no Y (no geodesic feedback); "
                "use the min-norm controller"
            )
        R, T = self.actuated, self._T
        if T is not None:  # in z = T x: Q_z = T Q Tᵀ, and Y_x = Y_z T⁻ᵀ (arccm.coordinates)
            Q = T @ Q @ T.T
        Z = Q[:, R, :].copy()
        Z[:, :, R] *= 0.5
        idx = np.arange(len(R))
        Z[:, idx, np.array(R)] += 0.5 * self.matched_damping
        Y = -np.einsum("jr,nrk->njk", self._B_R_inv, Z)
        return Y if T is None else Y @ self._T_inv_T

    # ---- file ---------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The coefficient file's content (a copy: changing it leaves the metric intact)."""
        rec = copy.deepcopy(self.record)
        rec.update(
            format=FORMAT,
            version=VERSION,
            conventions=CONVENTIONS,
            mode=self.mode,
            spec=copy.deepcopy(self.spec.raw),
            variables=self.spec.states + list(self.spec.parameters),
            W={"monomials": self.exps.tolist(), "coefficients": self.coefficients.tolist()},
            Y={"form": "none", "why": "weak C2: the min-norm feedback (no Y)"}
            if self.c2 == "weak"
            else {
                "form": "matched_cancellation",
                "matched_damping": self.matched_damping,
                "coordinates": self.spec.coordinates.record(self.spec.states)
                if self.spec.coordinates is not None
                else {
                    "method": "none: B acts on the m rows R",
                    "rows": [self.spec.states[i] for i in self.actuated],
                },
            },
            lam=self.lam,
            mu=self.mu,
            gamma=self.gamma,
            beta=self.beta,
            w_lo=self.w_lo,
            w_hi=self.w_hi,
        )
        rec.pop("digest", None)
        rec["digest"] = {"algorithm": "sha256", "value": digest(rec)}
        return rec

    def save(self, path: str | Path) -> None:
        """Write the coefficient file atomically (temp file + rename)."""
        write_json_atomic(path, self.to_dict())

    @classmethod
    def from_dict(cls, data: dict, source: str = "metric") -> ContractionMetric:
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise MetricFileError(f'{source}: not an arccm metric file (no "format": "{FORMAT}")')
        if data.get("version") != VERSION:
            raise MetricFileError(
                f"{source}: file version {data.get('version')!r}, this arccm reads version {VERSION}; "
                "re-run 'arccm synthesize' to regenerate it"
            )
        missing = [k for k in REQUIRED if k not in data]
        if missing:
            raise MetricFileError(f"{source}: missing field(s) {missing}; the file is incomplete")
        if not isinstance(data["spec"], dict):
            raise MetricFileError(f"{source}: 'spec' must be the embedded spec (an object)")
        if not isinstance(data["mode"], str):
            raise MetricFileError(f"{source}: 'mode' must be a string")
        try:
            spec = parse_spec(dict(data["spec"]), f"{source} (embedded spec)")
        except ArccmError as exc:
            raise MetricFileError(str(exc)) from None
        W = data["W"]
        try:
            if not isinstance(W, dict):
                raise TypeError("W must be an object with monomials and coefficients")
            raw = np.array(W["monomials"], dtype=float)
            if not (np.all(np.isfinite(raw)) and np.all(raw == np.round(raw))):
                raise ValueError("W monomials must be whole numbers")
            if raw.size and (raw.min() < 0 or raw.max() > MAX_EXPONENT):
                raise ValueError(f"W exponents must lie in [0, {MAX_EXPONENT}]")
            exps = raw.astype(np.int64)
            coef = np.array(W["coefficients"], dtype=float)
            for k in ("lam", "mu", "gamma", "w_lo", "w_hi"):
                if isinstance(data[k], bool) or not isinstance(data[k], int | float):
                    raise TypeError(f"{k} must be a number, got {data[k]!r}")
            scalars = {k: float(data[k]) for k in ("lam", "mu", "gamma", "w_lo", "w_hi")}
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise MetricFileError(f"{source}: malformed W or scalar fields ({exc})") from None
        nv = spec.n + spec.p
        if exps.ndim != 2 or exps.shape[1] != nv or coef.shape != (exps.shape[0], spec.n, spec.n):
            raise MetricFileError(
                f"{source}: W monomials/coefficients do not match the embedded spec"
            )
        if not np.all(np.isfinite(coef)) or not all(math.isfinite(v) for v in scalars.values()):
            raise MetricFileError(f"{source}: non-finite numbers in the coefficients or scalars")
        _check_terms(exps, coef, spec, source)
        coef = 0.5 * (coef + np.swapaxes(coef, 1, 2))  # both triangles identical from here on
        v = scalars
        if not (v["lam"] > 0 and v["mu"] >= 0 and 0 < v["w_lo"] < v["w_hi"]):
            raise MetricFileError(f"{source}: need lam > 0, mu >= 0 and 0 < w_lo < w_hi")
        if not (v["gamma"] > 0 or (spec.p == 0 and v["gamma"] == 0)):
            raise MetricFileError(f"{source}: gamma = {v['gamma']:g} must be > 0")
        if data["variables"] != spec.states + list(spec.parameters):
            raise MetricFileError(f"{source}: 'variables' does not match the embedded spec")
        if data["mode"] not in MODES:
            raise MetricFileError(f"{source}: mode {data['mode']!r} is not one of {list(MODES)}")
        Y = data.get("Y")
        if not isinstance(Y, dict) or Y.get("form") not in Y_FORMS:
            form = Y.get("form") if isinstance(Y, dict) else Y
            raise MetricFileError(
                f"{source}: Y form {form!r} is not one this arccm evaluates {list(Y_FORMS)}"
            )
        if (Y["form"] == "none") != (spec.metric.c2 == "weak"):
            raise MetricFileError(
                f"{source}: Y form {Y['form']!r} does not match the embedded spec's C2 "
                f"({spec.metric.c2}); the file is not one arccm wrote"
            )
        c = Y.get("matched_damping", 1.0 if Y["form"] == "none" else None)
        if not (
            isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) and c >= 0
        ):
            raise MetricFileError(f"{source}: Y.matched_damping must be a number >= 0, got {c!r}")
        if Y["form"] != "none":
            _check_coordinates(Y.get("coordinates"), spec.coordinates, source)
        err = data.get("estimation_error", {})
        if not (
            isinstance(err, dict)
            and set(err) <= set(spec.parameters)
            and all(
                isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in err.values()
            )
        ):
            raise MetricFileError(
                f"{source}: estimation_error must map parameters of the spec to numbers > 0"
            )
        record = {k: v for k, v in data.items() if k not in ("W", "Y")}
        metric = cls(
            spec,
            exps,
            coef,
            mode=data["mode"],
            matched_damping=float(c),
            record=record,
            **scalars,
        )
        metric.uncertified = _digest_problem(data)
        return metric


def digest(data: dict) -> str:
    """SHA-256 of the file's content without its ``digest`` field, as canonical JSON (sorted
    keys, no spaces, floats in shortest round-trip form). It ties the certified figures to W,
    Y and the spec: an edit that does not recompute it makes the file "uncertified". It is an
    integrity check, not a signature (anyone can recompute it)."""
    body = {k: v for k, v in data.items() if k != "digest"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def _digest_problem(data: dict) -> str | None:
    """None if the file's digest matches its content, else why the file is uncertified."""
    recorded = data.get("digest")
    if recorded is None:
        return "it has no digest (written by an older arccm, or by hand)"
    if not isinstance(recorded, dict) or recorded.get("algorithm") != "sha256":
        return "its digest is not a sha256 record"
    try:
        actual = digest(data)
    except (TypeError, ValueError):
        return "its content cannot be digested (non-finite numbers?)"
    if recorded.get("value") != actual:
        return "its content does not match its digest: it was changed after synthesis"
    return None


def _check_terms(exps, coef, spec, source: str) -> None:
    """W's terms: not too many, no monomial twice, symmetric coefficients, and (B acting on m
    rows) no actuated state in any monomial — C2 in its strong form, exactly."""
    if len(exps) > limit("metric_monomials"):
        raise MetricFileError(f"{source}: W {exceeded('metric_monomials', len(exps))}")
    if len(np.unique(exps, axis=0)) != len(exps):
        raise MetricFileError(
            f"{source}: W lists a monomial more than once; the file is not one arccm wrote"
        )
    scale = float(np.abs(coef).max(initial=0.0))
    asym = float(np.abs(coef - np.swapaxes(coef, 1, 2)).max(initial=0.0))
    if asym > 1e-9 * (1.0 + scale):
        raise MetricFileError(
            f"{source}: W is not symmetric (its coefficients differ from their transposes by "
            f"{asym:.3g}); the file is corrupted"
        )
    if spec.coordinates is None and spec.actuated:
        moves = exps[:, spec.actuated].any(axis=1)
        U = spec.unactuated
        if spec.metric.c2 == "weak":  # only W_UU must not depend on the actuated states
            moves &= np.abs(coef[:, U][:, :, U]).max(axis=(1, 2), initial=0.0) > 0
        if moves.any():
            state = spec.states[spec.actuated[int(np.nonzero(exps[moves][0, spec.actuated])[0][0])]]
            block = "W's unactuated block depends" if spec.metric.c2 == "weak" else "W depends"
            raise MetricFileError(
                f"{source}: {block} on the actuated state {state}, which C2 forbids; the "
                "file is not one arccm wrote"
            )


def _check_coordinates(recorded, coords, source: str) -> None:
    """Y.coordinates must carry the T the embedded spec's B needs (none when B acts on m rows;
    the key is absent in files written before it existed)."""
    recorded = {} if recorded is None else recorded
    try:
        ok = isinstance(recorded, dict) and ("T" in recorded) == (coords is not None)
        if ok and coords is not None:
            T = np.array(recorded["T"], dtype=float)
            ok = T.shape == coords.T.shape and np.allclose(T, coords.T, atol=1e-12)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise MetricFileError(
            f"{source}: Y.coordinates does not match the change of coordinates the embedded "
            "spec's B needs; re-run 'arccm synthesize'"
        )


class _FrozenStructure:
    """The monomials of W(x) and of each ∂W/∂x_k, stacked: (1 + n)·T exponent rows and the
    factors from differentiation (shared, read-only, by every FrozenMetric of a metric)."""

    def __init__(self, exps, n: int):
        self.exps = np.asarray(exps, dtype=np.int64)
        T = self.exps.shape[0]
        self.n, self.T = n, T
        self.deg = int(self.exps.max()) if T else 0
        blocks, factors = [self.exps], [np.ones(T)]
        for k in range(n):
            e = self.exps.copy()
            factors.append(e[:, k].astype(float))
            e[:, k] = np.maximum(e[:, k] - 1, 0)
            blocks.append(e)
        self.all = np.vstack(blocks)
        self.factor = np.concatenate(factors)
        self.used = [j for j in range(n) if np.any(self.all[:, j])]


class FrozenMetric:
    """W(x) = Σ_t x^{α_t} C_t and ∂W/∂x for a fixed θ, evaluated in one product per call."""

    def __init__(self, exps, coef):
        coef = np.asarray(coef, dtype=float)
        self._init(_FrozenStructure(exps, coef.shape[1]), coef)

    @classmethod
    def _of(cls, structure: _FrozenStructure, coef) -> FrozenMetric:
        """A frozen metric sharing ``structure`` (no monomial work)."""
        self = cls.__new__(cls)
        self._init(structure, coef)
        return self

    def _init(self, structure, coef):
        self._s = structure
        self.n = structure.n
        self._C = np.asarray(coef, dtype=float).reshape(structure.T, self.n * self.n)

    def W_dW(self, points):
        """W (Q, n, n) and ∂W/∂x (Q, n, n, n) at points (Q, n)."""
        s = self._s
        pts = np.asarray(points, dtype=float)
        Q = pts.shape[0]
        pw = np.ones((Q, pts.shape[1], s.deg + 1))
        for e in range(1, s.deg + 1):
            pw[:, :, e] = pw[:, :, e - 1] * pts
        mono = np.ones((Q, s.all.shape[0]))
        for j in s.used:
            mono *= pw[:, j, s.all[:, j]]
        mono *= s.factor
        out = (mono.reshape(Q * (1 + self.n), s.T) @ self._C).reshape(Q, 1 + self.n, self.n, self.n)
        return out[:, 0], out[:, 1:]

    def W(self, points):
        return self.W_dW(np.atleast_2d(points))[0]


def load_metric(path: str | Path) -> ContractionMetric:
    """Load a coefficient file written by ``arccm synthesize``; clear errors for bad files.

    A file whose content does not match its digest loads with ``metric.certified`` False
    (``metric.uncertified`` says why): ``verify`` runs on it, ``simulate`` refuses it unless
    told ``uncertified=True``."""
    path = Path(path)
    try:
        text = read_bounded(path, "metric_bytes")
    except FileNotFoundError:
        raise MetricFileError(f"{path}: metric file not found") from None
    except UnicodeDecodeError:
        raise MetricFileError(
            f"{path}: not a text file (not UTF-8); is it a metric file?"
        ) from None
    except IsADirectoryError:
        raise MetricFileError(f"{path} is a folder, not a metric file") from None
    except OSError as exc:
        raise MetricFileError(f"{path}: cannot be read ({exc.strerror})") from None
    try:
        data = json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise MetricFileError(
            f"{path}: corrupted (not valid JSON: {exc.msg} at line {exc.lineno})"
        ) from None
    except (RecursionError, MemoryError):
        raise MetricFileError(f"{path}: nested too deeply to be a metric file") from None
    except _DuplicateKey as exc:
        raise MetricFileError(
            f"{path}: the key '{exc.args[0]}' appears twice in one object; the file is not one "
            "arccm wrote"
        ) from None
    return ContractionMetric.from_dict(data, str(path))


class _DuplicateKey(ValueError):
    pass


def _unique_keys(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out
