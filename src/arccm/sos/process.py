"""A solve in a child process: prompt interruption, no orphaned solver, progress and
memory reports during long solves, and the memory estimate that refuses a solve too big."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import resource
import signal
import sys
import time

from ..errors import ArccmError
from ..registry import SOLVERS
from .conic import svec_size


def kkt_memory(block_sizes, decisions: int = 0) -> float:
    """Bytes an interior-point solve needs for PSD blocks of these sides: each block of side N
    is a dense N(N+1)/2-square block of the KKT system, and the ``decisions`` shared by the
    constraints (W's coefficients, the dominators) become a dense block once the PSD blocks
    are eliminated; 7× that (factor, workspace) matches the peak memory measured with Clarabel
    (3.3 GB and 8.8 GB runs of the paper's example; a 6-state aRCCM, 1.58 GB against 0.73 GB
    without the decisions' block, 1.7 GB with it)."""
    dense = sum(float(svec_size(n)) ** 2 for n in block_sizes) + float(decisions) ** 2
    return 7.0 * 8.0 * dense


def first_order(solver: str) -> bool:
    """Whether ``solver`` is a first-order one (its registry entry's ``memory``), which
    projects the Gram blocks instead of factoring them."""
    return SOLVERS[solver].settings.get("memory") == "first-order"


def first_order_solver() -> str | None:
    """The registry's first first-order solver (what a memory refusal suggests), or None."""
    return next((name for name in SOLVERS.names() if first_order(name)), None)


def block_memory(size: int, solver: str) -> float:
    """Bytes one Gram block of side ``size`` costs ``solver``: :func:`kkt_memory` for an
    interior-point solver; 4·size² numbers for a first-order one, which projects the block
    by an eigendecomposition instead of factoring it."""
    if first_order(solver):
        return 4.0 * 8.0 * float(size) ** 2
    return kkt_memory([size])


def first_order_memory(problem) -> float:
    """Bytes a first-order (SCS) solve of the conic ``problem`` needs. It factors the sparse
    KKT matrix [I Aᵀ; A −I] once and projects each PSD block by an eigendecomposition, so no
    block is dense in the factor. Counted: the data three times (ours, the solver's copy, the
    KKT matrix), the factor (the fill of SuperLU's minimum-degree LDLᵀ of the same pattern,
    doubled for the solver's own ordering), 40 iterate vectors (Anderson acceleration keeps
    20) and 4N² numbers per block; the solver's peak above the interpreter's 0.09 GB measured
    2.4–2.6× that sum on the 6- and 10-state aRCCMs of bench_scaling (0.10 and 0.29 GB, where
    :func:`kkt_memory` counts 1.3 and 10.4 GB), so the estimate is 3× it."""
    import numpy as np
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    A = sp.csc_array(problem.A)
    m, n = A.shape
    K = sp.bmat([[sp.identity(n), A.T], [A, -sp.identity(m)]], format="csc")
    lu = splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    data = 3.0 * 12.0 * (A.nnz + m + n)
    factor = 2.0 * 12.0 * (lu.L.nnz + lu.U.nnz)
    vectors = 40.0 * 8.0 * (m + n)
    blocks = 4.0 * 8.0 * float(np.sum(np.square(np.asarray(problem.psd_sizes, float))))
    return 3.0 * (data + factor + vectors + blocks)


def available_cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def available_memory() -> float:
    """The memory this process may still use, in bytes (0 when unknown): MemAvailable from
    /proc/meminfo, lowered to the address-space limit (``ulimit -v``, less what the process
    maps already) and to the cgroup's limit (memory.max, less memory.current) when they are
    tighter."""
    have = []
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    have.append(float(line.split()[1]) * 1024)
    except OSError:
        pass
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        have.append(max(float(soft) - _mapped_bytes(), 0.0))
    limit, used = _cgroup_file("memory.max"), _cgroup_file("memory.current")
    if limit is not None:
        have.append(max(limit - (used or 0.0), 0.0))
    return min(have) if have else 0.0


def _mapped_bytes() -> float:
    """The process's virtual size (what RLIMIT_AS counts)."""
    try:
        with open("/proc/self/statm") as fh:
            return float(fh.read().split()[0]) * resource.getpagesize()
    except (OSError, ValueError, IndexError):
        return 0.0


def _cgroup_file(name: str) -> float | None:
    """A number of this process's cgroup (v2) file, or None ("max", or no cgroup v2)."""
    try:
        with open("/proc/self/cgroup") as fh:
            path = next((ln.split(":", 2)[2].strip() for ln in fh if ln.startswith("0::")), None)
        if path is None:
            return None
        with open(f"/sys/fs/cgroup{path}/{name}") as fh:
            text = fh.read().strip()
    except (OSError, StopIteration):
        return None
    return float(text) if text.isdigit() else None


def _die_with_parent() -> None:
    """In the solver child: be killed by the kernel when its parent (the fork server) dies
    (Linux PR_SET_PDEATHSIG), so a SIGKILLed arccm leaves no solver behind: the fork server
    exits when arccm's end of its pipe closes. The child is named ``arccm-solver`` (what ps
    and top show)."""
    parent = os.getppid()
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        libc.prctl(15, b"arccm-solver", 0, 0, 0)  # PR_SET_NAME = 15
    except (OSError, AttributeError):
        pass  # not Linux: the parent still kills the child on every signal it handles
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)


#: seconds between two progress lines of a running solve
HEARTBEAT_S = 30.0

#: in a solver child: where report_iterate sends (iteration, relative gap, primal and dual
#: residual) for the parent's heartbeat (None elsewhere)
ITERATE = None


def report_iterate(iteration: int, gap: float, res_primal: float, res_dual: float) -> None:
    """Called by a backend once per solver iteration; cheap, and a no-op outside a child."""
    if ITERATE is not None:
        ITERATE((float(iteration), float(gap), float(res_primal), float(res_dual)))


def _iterate_text(state) -> str:
    """', iteration k (gap g, residuals p/d)' once the solver has reported one."""
    if state is None:
        return ""
    k, gap, rp, rd = state
    return f", iteration {k:.0f} (gap {gap:.1e}, residuals {rp:.1e}/{rd:.1e})"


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


#: the start method of the solver process: a fork server where the platform has one (a clean
#: single-threaded process that forks each solver: no BLAS, Dask, tqdm or Jupyter threads are
#: copied mid-operation, the hazard Python 3.12+ warns about with plain fork), else spawn
START_METHOD = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"

#: imported once by the fork server, so that each solver child starts with them loaded
PRELOAD = ["numpy", "scipy.sparse", "arccm.sos.clarabel_backend"]


def _context():
    """The multiprocessing context of solver children (PRELOAD set before the server starts)."""
    ctx = multiprocessing.get_context(START_METHOD)
    if START_METHOD == "forkserver":
        ctx.set_forkserver_preload(PRELOAD)
    return ctx


def warm_up() -> None:
    """Start the fork server now, so that its start (a new interpreter importing PRELOAD,
    about a second) overlaps the formulation instead of delaying the first solve; a no-op
    without a fork server or in a daemonic process (which solves in-process)."""
    if START_METHOD == "forkserver" and not multiprocessing.current_process().daemon:
        from multiprocessing import forkserver

        _context()
        with _main_hidden():
            forkserver.ensure_running()


@contextlib.contextmanager
def _main_hidden():
    """While a child starts, the caller's ``__main__`` shows no file and no spec: spawn and
    the fork server re-import the main module in every child, so a user's script without an
    ``if __name__ == "__main__"`` guard would run again there. The child needs only
    ``function``'s own module."""
    main = sys.modules.get("__main__")
    if main is None:
        yield
        return
    saved = {k: main.__dict__[k] for k in ("__file__", "__spec__") if k in main.__dict__}
    main.__dict__.pop("__file__", None)
    main.__dict__["__spec__"] = None
    try:
        yield
    finally:
        main.__dict__.pop("__spec__", None)
        main.__dict__.update(saved)


def _child(send, function, args, kwargs) -> None:
    """The solver child: ignore Ctrl-C (the parent handles it), die with the parent, run
    ``function(*args, **kwargs)`` and send its value or exception, with every iteration's
    progress before it."""
    global ITERATE
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    _die_with_parent()
    ITERATE = lambda state: send.send(("iterate", state))  # noqa: E731
    try:
        value = function(*args, **kwargs)
        send.send(("ok", (value, _peak_bytes())))
    except BaseException as exc:  # noqa: BLE001 - handed to the parent
        send.send(("error", exc))


def _peak_bytes() -> float:
    """This process's peak resident memory (ru_maxrss: KB on Linux, bytes on macOS)."""
    peak = float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    return peak if os.uname().sysname == "Darwin" else 1024.0 * peak


def run_interruptible(function, *args, progress=None, **kwargs):
    """``function(*args, **kwargs)`` in a child process (:func:`run_measured` without the
    child's peak memory)."""
    return run_measured(function, *args, progress=progress, **kwargs)[0]


def run_measured(function, *args, progress=None, **kwargs):
    """(``function(*args, **kwargs)``, the child's peak resident bytes), run in a child process
    so that Ctrl-C reaches the caller within 0.2 s.

    Solvers keep the interpreter lock during their set-up, so a thread would not do. The
    child comes from a fork server (:data:`START_METHOD`), so ``function`` and its arguments
    must pickle (a module-level function, plain data). It ignores SIGINT and dies with its
    parent (:func:`_die_with_parent`); the parent polls, and on KeyboardInterrupt, SIGTERM or
    SIGHUP (:class:`arccm.errors.Interrupted`) kills the child and lets the exception
    propagate (nothing is written after it). In a daemonic process (a Dask worker, which may
    not have children) it runs in-process. ``progress`` gets a line with the elapsed time,
    the solver's last iteration (what the backend passed to :func:`report_iterate`) and its
    memory every HEARTBEAT_S seconds. The peak is the child's own (a fork server's child is no
    child of the caller, so the caller's RUSAGE_CHILDREN and ``/usr/bin/time`` miss it); None
    when it ran in-process.
    """
    if multiprocessing.current_process().daemon:
        return function(*args, **kwargs), None
    ctx = _context()
    receive, send = ctx.Pipe(duplex=False)
    worker = ctx.Process(
        target=_child, args=(send, function, args, kwargs), name="arccm-solver", daemon=True
    )
    with _main_hidden():
        worker.start()
    send.close()  # the child holds its own end: EOF here once it is gone
    state = None
    t0 = next_beat = time.perf_counter()
    next_beat += HEARTBEAT_S
    try:
        kind = "iterate"
        while kind == "iterate":
            if receive.poll(0.2):
                try:
                    kind, value = receive.recv()
                except EOFError:  # the child is gone without an answer
                    raise _died(worker) from None
                if kind == "iterate":
                    state = value
            if kind == "iterate" and progress is not None and time.perf_counter() >= next_beat:
                gb = _resident_gb(worker.pid)
                progress(
                    f"  solver running: {time.perf_counter() - t0:.0f} s"
                    + _iterate_text(state)
                    + (f", {gb:.2f} GB resident" if gb is not None else "")
                )
                next_beat += HEARTBEAT_S
            if kind == "iterate" and not worker.is_alive() and not receive.poll(0):
                raise _died(worker)
    except BaseException:
        worker.kill()
        worker.join(5)  # reap it: no zombie is left behind
        raise
    finally:
        receive.close()
    worker.join()
    if kind == "error":
        raise value
    return value


def _died(worker) -> ArccmError:
    """The error for a solver child that ended without an answer (killed, out of memory)."""
    worker.join(5)
    return ArccmError(
        f"the solver process died (exit code {worker.exitcode}"
        + (", most likely out of memory" if worker.exitcode in (-6, -9) else "")
        + "); lower [metric] degree or the number of vertex variables"
    )
