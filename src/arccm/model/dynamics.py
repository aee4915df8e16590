"""Numeric dynamics F_θ(x, u) = f(x) + D(x)θ + B u (+ B_w(x) w) of a spec, vectorised over
points; with a state-dependent B(x) = [0; G(x)] (:mod:`arccm.model.input_map`), u is the input
v = G(x) u of the constant B = [0; I], and :meth:`Dynamics.input_of` gives the plant's u."""

from __future__ import annotations

import numpy as np
import sympy

from .spec import SystemSpec


def _lambdify_matrix(expr: sympy.Matrix, args):
    """A function of (N, k) arrays returning (N, r, c); constant entries are broadcast."""
    r, c = expr.shape
    fn = sympy.lambdify(args, list(expr), modules="numpy")
    const = [not e.free_symbols for e in expr]

    def evaluate(*arrays):
        N = arrays[0].shape[0]
        cols = [a[:, i] for a in arrays for i in range(a.shape[1])]
        vals = fn(*cols)
        dtype = np.result_type(*arrays, float)
        out = np.empty((N, r * c), dtype=dtype)
        for k, v in enumerate(vals):
            out[:, k] = v if not const[k] else complex(v) if dtype.kind == "c" else float(v)
        return out.reshape(N, r, c)

    return evaluate


class Dynamics:
    """f, D, B, B_w, F and the Jacobian A_θ(x) = ∂F/∂x of a spec (docs/math.md)."""

    def __init__(self, spec: SystemSpec):
        self.spec = spec
        x, th = spec.symbols
        self.n, self.m, self.p, self.q = spec.n, spec.m, spec.p, spec.q
        self._Bw = _lambdify_matrix(spec.Bw, list(x)) if spec.q else None
        self.B = np.array(spec.B, dtype=float)
        G = spec.input_map
        self._G = None if G is None else sympy.lambdify(list(x), G.tolist(), modules="numpy")
        self._G_batch = None if G is None else _lambdify_matrix(G, list(x))
        F0 = spec.drift(th)
        self._D = _lambdify_matrix(spec.D, list(x)) if spec.p else None
        args = list(x) + list(th)
        self._F0 = _lambdify_matrix(F0, args)
        self._F0_point = sympy.lambdify(args, list(F0), modules="numpy")
        Dm0 = spec.D if spec.p else sympy.zeros(spec.n, 0)
        self._fD_point = sympy.lambdify(list(x), list(spec.f) + list(Dm0), modules="numpy")
        Dm = spec.D if spec.p else sympy.zeros(spec.n, 0)
        self._FAD = _lambdify_matrix(
            sympy.Matrix.hstack(F0, F0.jacobian(sympy.Matrix(x)), Dm), args
        )
        self._A = _lambdify_matrix(F0.jacobian(sympy.Matrix(x)), args)

    @staticmethod
    def _batch(a, width):
        a = np.asarray(a)
        if a.dtype.kind not in "fc":
            a = a.astype(float)
        return (
            np.atleast_2d(a).reshape(-1, width)
            if width
            else np.zeros((np.atleast_2d(a).shape[0], 0))
        )

    def D(self, x) -> np.ndarray:
        """D(x): (N, n, p)."""
        x = self._batch(x, self.n)
        if not self.p:
            return np.zeros((x.shape[0], self.n, 0))
        return self._D(x)

    def Bw(self, x) -> np.ndarray:
        """B_w(x): (N, n, q) (q = 0 without disturbances)."""
        x = self._batch(x, self.n)
        if not self.q:
            return np.zeros((x.shape[0], self.n, 0))
        return self._Bw(x)

    def drift(self, x, theta, w=None) -> np.ndarray:
        """F_θ(x, 0) = f(x) + D(x)θ (+ B_w(x) w with disturbances ``w``): (N, n)."""
        x = self._batch(x, self.n)
        th = np.broadcast_to(self._batch(theta, self.p), (x.shape[0], self.p))
        F = self._F0(x, th)[:, :, 0]
        if w is not None and self.q:
            w = np.broadcast_to(self._batch(w, self.q), (x.shape[0], self.q))
            F = F + np.einsum("nij,nj->ni", self._Bw(x), w)
        return F

    def drift_point(self, x, theta) -> np.ndarray:
        """F_θ(x, 0) at a single point (n,): the fast path for integrating the plant."""
        return np.array(self._F0_point(*x, *theta), dtype=float)

    def f_D_point(self, x):
        """(f(x) (n,), D(x) (n, p)) at a single point in one call (the estimators' fast path)."""
        v = np.array(self._fD_point(*x), dtype=float)
        return v[: self.n], v[self.n :].reshape(self.n, self.p)

    def F(self, x, theta, u) -> np.ndarray:
        """F_θ(x, u): (N, n)."""
        u = np.atleast_2d(np.asarray(u, dtype=float)).reshape(-1, self.m)
        return self.drift(x, theta) + u @ self.B.T

    def input_of(self, x, v) -> np.ndarray:
        """The plant's input u = G(x)⁻¹ v at one point x (n,) for the input v of B (m,):
        v itself when B is constant."""
        if self._G is None:
            return np.asarray(v, dtype=float)
        return np.linalg.solve(np.array(self._G(*x), dtype=float), v)

    def input_matrix(self, x) -> np.ndarray:
        """The true input matrix B(x) at points (N, n): (N, n, m); B itself when constant."""
        x = self._batch(x, self.n)
        if self._G_batch is None:
            return np.broadcast_to(self.B, (x.shape[0], self.n, self.m))
        return self.B[None] @ self._G_batch(x)

    def applied(self, x, u) -> np.ndarray:
        """B(x) u at one point (n,): the plant's input term, with the true B(x) = [0; G(x)]."""
        if self._G is None:
            return self.B @ u
        return self.B @ (np.array(self._G(*x), dtype=float) @ u)

    def A(self, x, theta) -> np.ndarray:
        """A_θ(x) = ∂F_θ/∂x (symbolic Jacobian): (N, n, n)."""
        x = self._batch(x, self.n)
        th = np.broadcast_to(self._batch(theta, self.p), (x.shape[0], self.p))
        return self._A(x, th)

    def drift_jacobian_D(self, x, theta):
        """(F_θ(x, 0), A_θ(x), D(x)) in one call: (N, n), (N, n, n), (N, n, p)."""
        x = self._batch(x, self.n)
        th = np.broadcast_to(self._batch(theta, self.p), (x.shape[0], self.p))
        out = self._FAD(x, th)
        return out[:, :, 0], out[:, :, 1 : 1 + self.n], out[:, :, 1 + self.n :]

    def A_complex_step(self, x, theta, h: float = 1e-30, w=None) -> np.ndarray:
        """∂F/∂x (with disturbances ``w``: of F + B_w(x) w) by complex-step differentiation
        (exact to rounding, independent of sympy's)."""
        x = self._batch(x, self.n).astype(float)
        N = x.shape[0]
        th = np.broadcast_to(self._batch(theta, self.p), (N, self.p))
        out = np.empty((N, self.n, self.n))
        for j in range(self.n):
            xc = x.astype(complex)
            xc[:, j] += 1j * h
            out[:, :, j] = self.drift(xc, th.astype(complex), w).imag / h
        return out


def rk4(f, t: float, x: np.ndarray, h: float) -> np.ndarray:
    """One classical Runge–Kutta step of ẋ = f(t, x) from (t, x) over h (the one integrator of
    the plant and the reference)."""
    k1 = f(t, x)
    k2 = f(t + h / 2, x + h / 2 * k1)
    k3 = f(t + h / 2, x + h / 2 * k2)
    k4 = f(t + h, x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
