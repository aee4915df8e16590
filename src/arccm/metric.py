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
import json
import math
import warnings
from pathlib import Path

import numpy as np

from .dynamics import Dynamics
from .errors import ArccmError, MetricFileError
from .files import write_json_atomic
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
    "unactuated coordinates",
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
Y_FORMS = ("matched_cancellation",)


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
        self._flat = self.coefficients.reshape(len(self.coefficients), n * n)
        X = np.array([spec.domain[v] for v in spec.states]).T
        T = np.array([spec.parameters[t] for t in spec.parameters]).reshape(-1, 2).T
        self._lo = np.concatenate([X[0], T[0]]) - 1e-9
        self._hi = np.concatenate([X[1], T[1]]) + 1e-9
        self._warned = False
        self._frozen = None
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

    def at(self, theta) -> FrozenMetric:
        """W_θ(x) for one fixed θ (e.g. the current estimate θ̂), fast for few points."""
        th = np.asarray(theta, dtype=float).reshape(self.p)
        if self._frozen is None:
            x_exps, index = np.unique(self.exps[:, : self.n], axis=0, return_inverse=True)
            self._collapse = np.zeros((x_exps.shape[0], len(self.exps)))
            self._collapse[index.ravel(), np.arange(len(self.exps))] = 1.0
            self._frozen = FrozenMetric(x_exps, np.zeros((x_exps.shape[0], self.n, self.n)))
            self._frozen_theta = None
        if self._frozen_theta is None or not np.array_equal(th, self._frozen_theta):
            th_mono = (
                np.prod(th ** self.exps[:, self.n :], axis=1) if self.p else np.ones(len(self.exps))
            )
            self._frozen = copy.copy(self._frozen)  # shares the monomial structure
            self._frozen._C = self._collapse @ (th_mono[:, None] * self._flat)
            self._frozen_theta = th.copy()
        return self._frozen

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
        if self.p and th.shape[-1:] != (self.p,):
            names = list(self.spec.parameters)
            raise ValueError(
                f"theta must have p = {self.p} entries ({names[0]}..{names[-1]}), "
                f"got {th.shape[-1] if th.ndim else 1}"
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
        if not self._warned and (
            (pts.min(axis=0) < self._lo).any() or (pts.max(axis=0) > self._hi).any()
        ):
            self._warned = True
            warnings.warn(
                "x or theta lies outside X x Theta: the metric is certified only on the box",
                stacklevel=3,
            )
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
            Y={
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
        c = Y.get("matched_damping")
        if not (
            isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) and c >= 0
        ):
            raise MetricFileError(f"{source}: Y.matched_damping must be a number >= 0, got {c!r}")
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
        return cls(
            spec,
            exps,
            coef,
            mode=data["mode"],
            matched_damping=float(c),
            record=record,
            **scalars,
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


class FrozenMetric:
    """W(x) = Σ_t x^{α_t} C_t and ∂W/∂x for a fixed θ, evaluated in one product per call."""

    def __init__(self, exps, coef):
        self.exps = np.asarray(exps, dtype=np.int64)
        T, n, _ = coef.shape
        self.n = n
        self.deg = int(self.exps.max()) if T else 0
        # stacked monomials of W and of each ∂W/∂x_k: exponents (1+n)·T and factors
        blocks, factors = [self.exps], [np.ones(T)]
        for k in range(n):
            e = self.exps.copy()
            factors.append(e[:, k].astype(float))
            e[:, k] = np.maximum(e[:, k] - 1, 0)
            blocks.append(e)
        self._all = np.vstack(blocks)
        self._factor = np.concatenate(factors)
        self._used = [j for j in range(n) if np.any(self._all[:, j])]
        self._C = coef.reshape(T, n * n)
        self._T = T

    def W_dW(self, points):
        """W (Q, n, n) and ∂W/∂x (Q, n, n, n) at points (Q, n)."""
        pts = np.asarray(points, dtype=float)
        Q = pts.shape[0]
        pw = np.ones((Q, pts.shape[1], self.deg + 1))
        for e in range(1, self.deg + 1):
            pw[:, :, e] = pw[:, :, e - 1] * pts
        mono = np.ones((Q, self._all.shape[0]))
        for j in self._used:
            mono *= pw[:, j, self._all[:, j]]
        mono *= self._factor
        out = (mono.reshape(Q * (1 + self.n), self._T) @ self._C).reshape(
            Q, 1 + self.n, self.n, self.n
        )
        return out[:, 0], out[:, 1:]

    def W(self, points):
        return self.W_dW(np.atleast_2d(points))[0]


def load_metric(path: str | Path) -> ContractionMetric:
    """Load a coefficient file written by ``arccm synthesize``; clear errors for bad files."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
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
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MetricFileError(
            f"{path}: corrupted (not valid JSON: {exc.msg} at line {exc.lineno})"
        ) from None
    return ContractionMetric.from_dict(data, str(path))
