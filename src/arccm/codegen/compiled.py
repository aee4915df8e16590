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
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ArccmError
from ..files import write_atomic
from ..online.geodesic import GeodesicSolver
from ..registry import CONTROLLERS
from . import c_source

FLAGS = ["-std=c99", "-O2", "-Wall", "-Werror", "-fPIC", "-shared"]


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


@dataclass
class CompiledGeodesic:
    """What the simulation reads of a geodesic the compiled controller solved."""

    energy: float
    residual: float
    iterations: int
    fallback: bool
    points: np.ndarray  # the node points (QN, n)
    status: int


_DOUBLES = ctypes.POINTER(ctypes.c_double)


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
        self.lib = ctypes.CDLL(str(build(metric, self.name, degree, nodes)))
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
        self.decrease = np.nan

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
        status = self.lib.arccm_control_info(*self._args)
        if status & c_source.STATUS["ARCCM_NOT_FINITE"]:
            raise ValueError("the compiled controller met a non-finite value")
        self.decrease = float(self._info[2])
        geo = CompiledGeodesic(
            energy=float(self._energy.value),
            residual=float(self._info[1]),
            iterations=int(self._info[0]),
            fallback=bool(status & c_source.STATUS["ARCCM_FALLBACK"]),
            points=self._nodes.copy(),
            status=status,
        )
        return self._u.copy(), geo


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_DOUBLES)
