"""The generated C controller, compiled once per metric and called through ctypes.

:func:`export_c` writes ``arccm_controller.h`` and ``arccm_controller.c`` for a metric;
:class:`CompiledController` builds them into a shared library in a cache folder (keyed by
the source's hash, so a metric is compiled once) and offers the call of
:class:`arccm.ArccmController`: ``u, geodesic = ctrl(x, x_d, u_d, theta_hat)``.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ArccmError
from ..files import write_atomic
from ..online.geodesic import GeodesicSolver
from ..online.reference import SpecReference
from ..registry import CONTROLLERS
from . import c_source

# -O3: no change to the floating-point semantics (no -ffast-math, no FMA contraction under
# -std=c99), so the library computes what the exported -O2 source does, 1.3-1.5x faster
FLAGS = ["-std=c99", "-O3", "-Wall", "-Werror", "-fPIC", "-shared"]


def supported_controller(metric) -> str:
    """The feedback law the metric's certificate supports: min-norm for weak C2."""
    return "min-norm" if metric.c2 == "weak" else "geodesic"


def export_c(metric, out: Path, controller: str | None = None) -> list[Path]:
    """Write the C controller of ``metric`` into the folder ``out`` (atomically, each file).

    Parameters
    ----------
    metric : ContractionMetric
        The metric (its embedded spec gives the true dynamics).
    out : Path
        The folder (created if missing).
    controller : {"geodesic", "min-norm"}, optional
        Default: the one the metric supports.

    Returns
    -------
    list of Path
        The header and the source written.
    """
    controller = _check_controller(metric, controller)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = {
        out / "arccm_controller.h": c_source.header(metric, controller),
        out / "arccm_controller.c": c_source.source(metric, controller),
    }
    for path, text in files.items():
        write_atomic(path, lambda tmp, text=text: tmp.write_text(text))
    return list(files)


def _check_controller(metric, controller: str | None) -> str:
    controller = controller or supported_controller(metric)
    CONTROLLERS.get(controller)
    if metric.c2 == "weak" and controller != "min-norm":
        raise ArccmError("this metric has weak C2: it supports the min-norm controller only (no Y)")
    return controller


def compiler() -> str | None:
    """The system's C compiler (``$CC``, else cc, gcc or clang), or None."""
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return name
    return None


def cache_dir() -> Path:
    """Where compiled controllers are kept: ``$ARCCM_CACHE`` or ``~/.cache/arccm``, and the
    temporary folder when that cannot be written."""
    path = Path(os.environ.get("ARCCM_CACHE", Path.home() / ".cache" / "arccm"))
    try:
        path.mkdir(parents=True, exist_ok=True)
        if os.access(path, os.W_OK):
            return path
    except OSError:
        pass
    return Path(tempfile.gettempdir()) / f"arccm-cache-{os.getuid()}"


#: metric -> {(controller, degree, nodes): library}: the source is generated once per metric
_BUILT: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def build(metric, controller: str | None = None, degree: int = 6, nodes: int | None = None) -> Path:
    """The shared library of ``metric``'s controller, compiled once (cached by source hash)."""
    key = (controller or supported_controller(metric), degree, nodes)
    known = _BUILT.setdefault(metric, {})
    if key in known and known[key].exists():
        return known[key]
    known[key] = _build(metric, *key)
    return known[key]


def _build(metric, controller: str, degree: int, nodes: int | None) -> Path:
    cc = compiler()
    if cc is None:
        raise ArccmError("no C compiler found (cc, gcc or clang; or set CC): use --backend python")
    controller = _check_controller(metric, controller)
    header = c_source.header(metric, controller)
    solver = GeodesicSolver(metric.n, degree=degree, nodes=nodes)
    source = c_source.source(metric, controller, solver)
    key = hashlib.sha256((header + source + " ".join(FLAGS)).encode()).hexdigest()[:20]
    lib = cache_dir() / f"arccm_{key}.so"
    if lib.exists():
        return lib
    lib.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "arccm_controller.h").write_text(header)
        (tmp / "arccm_controller.c").write_text(source)
        target = tmp / "lib.so"
        res = subprocess.run(
            [cc, *FLAGS, str(tmp / "arccm_controller.c"), "-o", str(target), "-lm"],
            capture_output=True,
            text=True,
        )
        if res.returncode != 0:
            raise ArccmError(f"compiling the generated controller failed: {res.stderr[-800:]}")
        staged = lib.with_name(f".{lib.name}.{os.getpid()}")
        shutil.copyfile(target, staged)
        os.replace(staged, lib)
    return lib


def library(metric, controller: str | None = None, degree: int = 6, nodes=None) -> ctypes.CDLL:
    """The compiled library of ``metric`` (built once, see :func:`build`), loaded."""
    return ctypes.CDLL(str(build(metric, controller, degree, nodes)))


@dataclass
class CompiledGeodesic:
    """What the simulation reads of a geodesic the compiled controller solved."""

    energy: float
    residual: float
    iterations: int
    fallback: bool
    points: np.ndarray  # the node points (QN, n)
    status: int
    left_domain: bool  # a node lies outside X (by more than 1e-9)


_DOUBLES = ctypes.POINTER(ctypes.c_double)
_NOT_FINITE, _FALLBACK = c_source.STATUS["ARCCM_NOT_FINITE"], c_source.STATUS["ARCCM_FALLBACK"]


class CompiledController:
    """The generated controller through ctypes: ``u, geodesic = ctrl(x, x_d, u_d, theta_hat)``.

    Parameters
    ----------
    metric : ContractionMetric
        The metric (compiled on first use, then loaded from the cache).
    controller : {"geodesic", "min-norm"}, optional
        Default: the one the metric supports.
    degree, nodes : int, optional
        The geodesic's Chebyshev degree and quadrature nodes (as :class:`arccm.GeodesicSolver`).
    """

    def __init__(self, metric, controller: str | None = None, degree: int = 6, nodes=None):
        self.name = controller or supported_controller(metric)
        self.lib = library(metric, self.name, degree, nodes)
        self.lib.arccm_new.restype = ctypes.c_void_p
        self.lib.arccm_free.argtypes = [ctypes.c_void_p]
        self.lib.arccm_reset.argtypes = [ctypes.c_void_p]
        self.lib.arccm_control_info.argtypes = [ctypes.c_void_p] + [_DOUBLES] * 8
        self.lib.arccm_W.argtypes = [_DOUBLES] * 3
        self.lib.arccm_plant_rk4.argtypes = [_DOUBLES] * 3 + [ctypes.c_double, _DOUBLES]
        n, m, p = (ctypes.c_int() for _ in range(3))
        self.lib.arccm_dims(ctypes.byref(n), ctypes.byref(m), ctypes.byref(p))
        self.n, self.m, self.p = n.value, m.value, p.value
        self.q = self.lib.arccm_nodes()
        self.ctx = self.lib.arccm_new()
        if not self.ctx:
            raise ArccmError("the compiled controller has no free context (at most 8 at once)")
        # the call's buffers and their pointers, made once (a ctypes cast costs microseconds)
        self._x, self._xd = np.zeros(self.n), np.zeros(self.n)
        self._ud, self._u = np.zeros(self.m), np.zeros(self.m)
        self._th, self._info = np.zeros(max(self.p, 1)), np.zeros(4)
        self._nodes, self._next = np.zeros((self.q, self.n)), np.zeros(self.n)
        self._energy = ctypes.c_double()
        self._args = [
            self.ctx,
            *(_ptr(a) for a in (self._x, self._xd, self._ud, self._th, self._u)),
            ctypes.byref(self._energy),
            _ptr(self._info),
            _ptr(self._nodes),
        ]
        self._plant_args = [_ptr(a) for a in (self._x, self._ud, self._th, self._next)]
        self.decrease = self.call_ms = np.nan  # of the last call; call_ms: the C alone

    def __del__(self):
        lib, ctx = getattr(self, "lib", None), getattr(self, "ctx", None)
        if lib is not None and ctx:
            lib.arccm_free(ctx)

    def reset(self) -> None:
        """Forget the warm start."""
        self.lib.arccm_reset(self.ctx)

    def plant_step(self, x, u, theta, h: float) -> np.ndarray:
        """One RK4 step of the true plant ẋ = F_θ(x) + B u (u held), in C."""
        self._x[:], self._ud[:] = x, u
        if self.p:
            self._th[:] = theta
        self.lib.arccm_plant_rk4(*self._plant_args[:3], float(h), self._plant_args[3])
        return self._next.copy()

    def W(self, x, theta) -> tuple[np.ndarray, int]:
        """(W_θ(x), status) from the compiled evaluator."""
        W = np.zeros((self.n, self.n))
        x = np.ascontiguousarray(x, dtype=float)
        th = np.ascontiguousarray(theta if self.p else [0.0], dtype=float)
        status = self.lib.arccm_W(_ptr(x), _ptr(th), _ptr(W))
        return W, status

    def __call__(self, x, x_d, u_d, theta_hat):
        """The control u and its geodesic's figures, as :class:`arccm.ArccmController` gives."""
        self._x[:], self._xd[:], self._ud[:] = x, x_d, u_d
        if self.p:
            self._th[:] = theta_hat
        t0 = time.perf_counter()
        status = self.lib.arccm_control_info(*self._args)
        self.call_ms = 1e3 * (time.perf_counter() - t0)
        if status & _NOT_FINITE:
            raise ValueError("the compiled controller met a non-finite value")
        iterations, residual, self.decrease, left = self._info.tolist()
        geo = CompiledGeodesic(
            energy=self._energy.value,
            residual=residual,
            iterations=int(iterations),
            fallback=bool(status & _FALLBACK),
            points=self._nodes.copy(),
            status=status,
            left_domain=bool(left),
        )
        return self._u.copy(), geo


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_DOUBLES)


class CompiledReference:
    """A spec's :class:`~arccm.online.reference.SpecReference` evaluated by the generated C
    (``arccm_reference``, ``arccm_reference_rk4``): the same output and RK4 advance, with the
    Python reference kept for ``reset``. :meth:`wrap` leaves any other reference as it is."""

    def __init__(self, lib: ctypes.CDLL, reference: SpecReference):
        self.reference, self.lib = reference, lib
        spec = reference.spec
        self._p, self._nz = spec.p, len(reference.integ)  # read every step
        self._z = np.zeros(max(self._nz, 1))
        self._th, self._thd = np.zeros(max(spec.p, 1)), np.zeros(max(spec.p, 1))
        self._xd, self._ud = np.zeros(spec.n), np.zeros(spec.m)
        lib.arccm_reference.argtypes = [ctypes.c_double] + [_DOUBLES] * 5
        lib.arccm_reference_rk4.argtypes = [ctypes.c_double, ctypes.c_double] + [_DOUBLES] * 2
        self._out = [_ptr(a) for a in (self._z, self._th, self._thd, self._xd, self._ud)]
        self._z[: self._nz] = reference.z

    @classmethod
    def wrap(cls, lib: ctypes.CDLL, reference, spec):
        """The compiled form of ``spec``'s own reference; any other reference unchanged."""
        if isinstance(reference, SpecReference) and reference.spec is spec:
            return cls(lib, reference)
        return reference

    @property
    def z(self) -> np.ndarray:
        return self._z[: self._nz].copy()

    def reset(self, initial: dict | None = None) -> None:
        self.reference.reset(initial)
        self._z[: self._nz] = self.reference.z

    def output(self, t, theta_hat, theta_hat_dot):
        if self._p:
            self._th[:], self._thd[:] = theta_hat, theta_hat_dot
        self.lib.arccm_reference(float(t), *self._out)
        return self._xd.copy(), self._ud.copy()

    def advance(self, t, h, theta_hat) -> None:
        if self._p:
            self._th[:] = theta_hat
        self.lib.arccm_reference_rk4(float(t), float(h), self._out[1], self._out[0])


class CompiledDynamics:
    """``metric.dynamics`` with ``f_D_point``, which the estimators call every step, in the
    generated C (``arccm_f_D``); every other attribute is the Python dynamics'."""

    def __init__(self, lib: ctypes.CDLL, dynamics):
        self._dynamics, self.lib = dynamics, lib
        n, self._p = dynamics.n, dynamics.p
        self._x, self._f, self._D = np.zeros(n), np.zeros(n), np.zeros((n, max(self._p, 1)))
        lib.arccm_f_D.argtypes = [_DOUBLES] * 3
        self._fD = [_ptr(a) for a in (self._x, self._f, self._D)]

    def __getattr__(self, name):
        return getattr(self._dynamics, name)

    def f_D_point(self, x):
        """(f(x) (n,), D(x) (n, p)) at one point."""
        self._x[:] = x
        self.lib.arccm_f_D(*self._fD)
        return self._f.copy(), self._D[:, : self._p].copy()
