"""The generated C controller, compiled once per metric and called through ctypes.

:func:`export_c` writes ``arccm_controller.h`` and ``arccm_controller.c`` for a metric;
:class:`CompiledController` builds them into a shared library in a cache folder (keyed by
the source's hash, so a metric is compiled once) and offers the call of
:class:`arccm.ArccmController`: ``u, geodesic = ctrl(x, x_d, u_d, theta_hat)``.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import hashlib
import hmac
import os
import shlex
import shutil
import signal
import stat
import subprocess
import tempfile
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ArccmError, Diverged
from ..files import staged
from ..limits import LIMITS, limit
from ..metric.verify import spot_check
from ..online.geodesic import GeodesicSolver
from ..online.reference import SpecReference
from ..progress import logger
from ..registry import CONTROLLERS
from . import c_source
from .c_estimator import exported_estimator

# -O3: no change to the floating-point semantics (no -ffast-math, no FMA contraction under
# -std=c99), so the library computes what the exported -O2 source does, 1.3-1.5x faster
FLAGS = ["-std=c99", "-O3", "-Wall", "-Werror", "-fPIC", "-shared"]


def supported_controller(metric) -> str:
    """The feedback law the metric's certificate supports: min-norm for weak C2."""
    return "min-norm" if metric.c2 == "weak" else "geodesic"


def export_c(
    metric,
    out: Path,
    controller: str | None = None,
    estimator: str | None = None,
    estimator_options: dict | None = None,
) -> list[Path]:
    """Write the C controller of ``metric`` into the folder ``out``: both files staged and
    renamed into place together, so a failure leaves the earlier pair as it was.

    Parameters
    ----------
    metric : ContractionMetric
        The metric (its embedded spec gives the true dynamics). Refused when its file failed
        its digest or its spot check of the conditions fails (what ``simulate`` checks).
    out : Path
        The folder (created if missing).
    controller : {"geodesic", "min-norm"}, optional
        Default: the one the metric supports.
    estimator : str, optional
        The parameter estimator exported with it (``arccm_estimator_step``; frozen, schedule,
        gradient or set-membership); default the spec's ``[simulation] estimator``, left out
        with a warning when that one cannot be built (the schedule without θ*) and for a
        metric without parameters.
    estimator_options : dict, optional
        Its options; default the spec's when the estimator is the spec's.

    Returns
    -------
    list of Path
        The header and the source written.
    """
    controller = _check_controller(metric, controller)
    if not metric.certified:
        raise ArccmError(
            f"the metric is uncertified ({metric.uncertified}); re-run 'arccm synthesize' "
            "before exporting its controller"
        )
    if not spot_check(metric).ok:
        raise ArccmError(
            "the metric fails the spot check of its conditions (run 'arccm verify' on it); "
            "re-run 'arccm synthesize' before exporting its controller"
        )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        exported = exported_estimator(metric, estimator, estimator_options) if metric.p else None
    except ArccmError as exc:
        if estimator is not None:
            raise
        logger.warning("warning: no estimator exported (%s)", exc)
        exported = None
    header, source = c_source.generate(metric, controller, estimator=exported)
    files = {out / "arccm_controller.h": header, out / "arccm_controller.c": source}
    with staged() as stage:
        for path, text in files.items():
            stage.write(path, lambda tmp, text=text: tmp.write_text(text))
    return list(files)


def _check_controller(metric, controller: str | None) -> str:
    if not metric.m:
        raise ArccmError(
            "this metric is a contraction analysis (no inputs): it has no controller to export "
            "or compile; simulate it on the python backend"
        )
    controller = controller or supported_controller(metric)
    CONTROLLERS.get(controller)
    if metric.c2 == "weak" and controller != "min-norm":
        raise ArccmError("this metric has weak C2: it supports the min-norm controller only (no Y)")
    return controller


def compiler() -> list[str] | None:
    """The system's C compiler as a command: ``$CC`` (split as a shell would, so
    ``CC="gcc -m64"`` keeps its flags), else cc, gcc or clang; None when there is none."""
    try:
        words = shlex.split(os.environ.get("CC", ""))
    except ValueError:
        words = []
    if words and shutil.which(words[0]):
        return words
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return [name]
    return None


def cache_dir() -> Path:
    """Where compiled controllers are kept: ``$ARCCM_CACHE`` (when set and not empty) or
    ``~/.cache/arccm``, else ``arccm-cache-<uid>`` in the temporary folder. A folder is used
    only if it is this user's and nobody else may write it (created 0700); when neither is, a
    private folder of this process (removed at exit), with a warning."""
    env = os.environ.get("ARCCM_CACHE", "")
    preferred = Path(env) if env.strip() else Path.home() / ".cache" / "arccm"
    fallback = Path(tempfile.gettempdir()) / f"arccm-cache-{os.getuid()}"
    problems = []
    for path in (preferred, fallback):
        path = path.absolute()
        problem = _private_problem(path)
        if problem is None:
            return path
        problems.append(problem)
    global _PROCESS_CACHE
    if _PROCESS_CACHE is None:
        _PROCESS_CACHE = Path(tempfile.mkdtemp(prefix="arccm-cache-"))  # 0700, new
        atexit.register(shutil.rmtree, _PROCESS_CACHE, True)
        logger.warning(
            "warning: no usable cache for compiled controllers (%s); building into %s for "
            "this process only (set ARCCM_CACHE to a folder of yours)",
            "; ".join(problems),
            _PROCESS_CACHE,
        )
    return _PROCESS_CACHE


_PROCESS_CACHE: Path | None = None


def _private_problem(path: Path) -> str | None:
    """None if ``path`` is (or was just made) a folder of this user that no one else may
    write, else what is wrong with it."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.mkdir(mode=0o700, exist_ok=True)
        st = os.stat(path)
    except OSError as exc:
        return f"{path}: {exc.strerror or exc}"
    if not stat.S_ISDIR(st.st_mode):
        return f"{path} is not a folder"
    if st.st_uid != os.geteuid():
        return f"{path} belongs to another user (uid {st.st_uid})"
    if st.st_mode & 0o022:
        return f"{path} may be written by others (mode {stat.S_IMODE(st.st_mode):o})"
    if not os.access(path, os.W_OK | os.X_OK):
        return f"{path} is not writable"
    return None


#: metric -> {(controller, degree, nodes): library}: the source is generated once per metric
_BUILT: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def build(metric, controller: str | None = None, degree: int = 6, nodes: int | None = None) -> Path:
    """The shared library of ``metric``'s controller, compiled once: cached under the hash of
    its source, beside the SHA-256 of the library's bytes, which is checked before every load
    (a library that does not match is built again)."""
    key = (controller or supported_controller(metric), degree, nodes)
    known = _BUILT.setdefault(metric, {})
    if key in known and _intact(known[key]):
        return known[key]
    known[key] = _build(metric, *key)
    return known[key]


class BuildError(ArccmError):
    """The generated controller could not be compiled or cached (the python backend runs)."""


def _build(metric, controller: str, degree: int, nodes: int | None) -> Path:
    cc = compiler()
    if cc is None:
        raise BuildError("no C compiler found (cc, gcc or clang; or set CC): use --backend python")
    controller = _check_controller(metric, controller)
    solver = GeodesicSolver(metric.n, degree=degree, nodes=nodes)
    header, source = c_source.generate(metric, controller, solver)
    key = hashlib.sha256((header + source + " ".join(cc + FLAGS)).encode()).hexdigest()[:20]
    folder = cache_dir()
    lib = folder / f"arccm_{key}.so"
    if _intact(lib):
        return lib
    try:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            (tmp / "arccm_controller.h").write_text(header)
            (tmp / "arccm_controller.c").write_text(source)
            target = tmp / "lib.so"
            _compile(cc + [*FLAGS, str(tmp / "arccm_controller.c"), "-o", str(target), "-lm"])
            data = target.read_bytes()
    except OSError as exc:  # the temporary folder is full or gone
        raise BuildError(
            f"the controller cannot be built in the temporary folder ({exc.strerror or exc}); "
            "free space there or set TMPDIR"
        ) from None
    try:
        _install(lib, data)
    except OSError as exc:
        raise BuildError(
            f"the compiled controller cannot be written to the cache {folder} "
            f"({exc.strerror or exc}); free space there or set ARCCM_CACHE"
        ) from None
    return lib


def _compile(command: list[str]) -> None:
    """Run the compiler in a session of its own, killed whole (its children too) when it takes
    longer than the ``compile_seconds`` limit or arccm is interrupted."""
    seconds = limit("compile_seconds")
    proc = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        _, err = proc.communicate(timeout=seconds)
    except subprocess.TimeoutExpired:
        raise BuildError(
            f"the C compiler ({command[0]}) did not finish in {seconds:g} s ("
            f"{LIMITS['compile_seconds'].variable} raises the limit)"
        ) from None
    finally:
        if proc.returncode is None:  # timed out or interrupted: the compiler and its children
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    if proc.returncode != 0:
        raise BuildError(f"compiling the generated controller failed: {err.strip()[-800:]}")


def _sidecar(lib: Path) -> Path:
    return lib.with_suffix(".sha256")


def _install(lib: Path, data: bytes) -> None:
    """Write the library and, after it, the SHA-256 of its bytes beside it; each through a new
    file (O_EXCL: never through a name someone planted) renamed into place."""
    for path, content in ((lib, data), (_sidecar(lib), hashlib.sha256(data).hexdigest().encode())):
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(content)
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise


def _intact(lib: Path) -> bool:
    """Whether ``lib`` is a regular file of this user's, not writable by others, whose bytes
    have the SHA-256 recorded beside it."""
    try:
        fd = os.open(lib, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return False
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode) or st.st_uid != os.geteuid() or st.st_mode & 0o022:
            return False
        actual = hashlib.sha256(fh.read()).hexdigest()
    try:
        recorded = _sidecar(lib).read_text().strip()
    except (OSError, UnicodeDecodeError):
        return False
    return hmac.compare_digest(actual, recorded)


def library(metric, controller: str | None = None, degree: int = 6, nodes=None) -> ctypes.CDLL:
    """The compiled library of ``metric`` (built once, see :func:`build`), loaded by its
    absolute path (never looked up on the loader's search path)."""
    return ctypes.CDLL(str(build(metric, controller, degree, nodes).absolute()))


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
            raise ArccmError(
                f"the compiled controller has no free context (at most {self.lib.arccm_pool()} "
                "at once); free one, or use the python backend"
            )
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

    def _load(self, x, u=None, theta=None, x_d=None) -> None:
        """Copy the arguments into the call's buffers, each checked for its length (the C reads
        exactly n, m, p doubles through each pointer)."""
        _fill(self._x, x, "x")
        if x_d is not None:
            _fill(self._xd, x_d, "x_d")
        if u is not None:
            _fill(self._ud, u, "u")
        if self.p:
            _fill(self._th, theta, "theta")

    def plant_step(self, x, u, theta, h: float) -> np.ndarray:
        """One RK4 step of the true plant ẋ = F_θ(x) + B u (u held), in C."""
        self._load(x, u, theta)
        self.lib.arccm_plant_rk4(*self._plant_args[:3], float(h), self._plant_args[3])
        return self._next.copy()

    def W(self, x, theta) -> tuple[np.ndarray, int]:
        """(W_θ(x), status) from the compiled evaluator."""
        W = np.zeros((self.n, self.n))
        self._load(x, theta=theta)
        status = self.lib.arccm_W(_ptr(self._x), _ptr(self._th), _ptr(W))
        return W, status

    def __call__(self, x, x_d, u_d, theta_hat):
        """The control u and its geodesic's figures, as :class:`arccm.ArccmController` gives."""
        self._load(x, u_d, theta_hat, x_d)
        t0 = time.perf_counter()
        status = self.lib.arccm_control_info(*self._args)
        self.call_ms = 1e3 * (time.perf_counter() - t0)
        if status & _NOT_FINITE:
            raise Diverged("the compiled controller met a non-finite value")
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


def _fill(buffer: np.ndarray, value, name: str) -> None:
    """``buffer[:] = value`` when ``value`` has exactly ``buffer``'s length, else ValueError."""
    a = np.asarray(value, dtype=float)
    if a.shape != buffer.shape:
        raise ValueError(
            f"{name} has shape {a.shape}; the compiled controller needs {buffer.shape}"
        )
    buffer[:] = a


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
