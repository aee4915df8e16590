"""Atomic file writes: temporary files beside their targets, renamed into place when complete.

A set of outputs (a simulation's summary, trajectory and figures) is *staged*: every file is
written to a temporary name first, and only when all are complete are they renamed into place,
with SIGINT, SIGTERM and SIGHUP held back for those few renames — so a folder never holds a
mix of two runs, and an interruption or a full disk leaves the earlier files as they were.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import tempfile
from collections.abc import Callable
from pathlib import Path

from .errors import ArccmError

_HELD = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}


def _name_max(folder: Path) -> int:
    try:
        return int(os.pathconf(folder, "PC_NAME_MAX"))
    except (OSError, ValueError):
        return 255


def _temporary(path: Path) -> Path:
    """A new empty file beside ``path`` whose name fits the filesystem's limit."""
    folder = path.parent
    suffix = path.suffix if len(path.suffix) <= 16 else ""
    room = _name_max(folder) - len(suffix) - 10  # "." + name + "." + 8 random characters
    fd, tmp = tempfile.mkstemp(
        dir=folder, prefix=f".{path.name[: max(room - 1, 1)]}.", suffix=suffix
    )
    os.close(fd)
    return Path(tmp)


class Staging:
    """Files written to temporary names, renamed into place together by :meth:`commit`."""

    def __init__(self):
        self._files: list[tuple[Path, Path]] = []

    def write(self, path: str | Path, write: Callable[[Path], object]) -> None:
        """Call ``write(tmp)`` on a temporary path beside ``path`` (renamed at commit)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = _temporary(path)
        self._files.append((tmp, path))
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the usual permissions

    def commit(self, remove=()) -> None:
        """Rename every staged file into place and delete ``remove`` (stale outputs of an
        earlier run), with interrupting signals held back meanwhile."""
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
        try:
            for tmp, path in self._files:
                os.replace(tmp, path)
            self._files = []
            for p in remove:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(p)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)

    def discard(self) -> None:
        for tmp, _ in self._files:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        self._files = []


@contextlib.contextmanager
def staged(remove=()):
    """``with staged() as s: s.write(...)`` — all files land together, or none does."""
    stage = Staging()
    try:
        yield stage
        stage.commit(remove)
    finally:
        stage.discard()


def write_atomic(path: str | Path, write: Callable[[Path], object]) -> None:
    """Call ``write(tmp)`` on a temporary path next to ``path``, then rename it over ``path``.

    Nothing already at ``path`` is lost or half-overwritten if ``write`` fails.
    """
    with staged() as stage:
        stage.write(path, write)


def write_json_atomic(path: str | Path, data: dict) -> None:
    write_atomic(path, lambda tmp: tmp.write_text(json.dumps(data, indent=1) + "\n"))


def _check_names(p: Path) -> None:
    top = _name_max(_existing(p))
    long = next((part for part in p.parts if len(part) > top), None)
    if long is not None:
        raise ArccmError(
            f"{p}: the name {long[:40]}... has {len(long)} characters; the filesystem allows "
            f"{top}; choose a shorter name"
        )


def _existing(p: Path) -> Path:
    """The nearest folder at or above ``p`` that exists (without touching a name that may be
    too long to ask about)."""
    for probe in (p if p.is_absolute() else Path.cwd() / p).parents:
        try:
            if probe.is_dir():
                return probe
        except OSError:
            continue
    return Path("/")


def check_output_file(path: str | Path) -> None:
    """Raise ArccmError unless a file can be written at ``path`` (checked before any work)."""
    text = str(path)
    p = Path(path)
    if not text.strip():
        raise ArccmError("the output path is empty; give a file name, e.g. -o metric.json")
    _check_names(p)
    if p.is_dir():
        raise ArccmError(f"{p} is a directory; give a file name, e.g. -o {p / 'metric.json'}")
    parent = p.parent if str(p.parent) else Path(".")
    if str(p.resolve()).startswith(("/proc/", "/sys/", "/dev/")):
        raise ArccmError(f"{p}: refusing to write under /proc, /sys or /dev")
    if not parent.is_dir():
        raise ArccmError(f"{p}: the folder {parent} does not exist; create it first")
    if not os.access(parent, os.W_OK):
        raise ArccmError(f"{p}: the folder {parent} is not writable")
    if p.exists() and not os.access(p, os.W_OK):
        raise ArccmError(f"{p} exists and is not writable")


def check_output_dir(path: str | Path, flag: str = "--out") -> None:
    """Raise ArccmError unless ``path`` is (or can become) a writable folder (``flag``: the
    option the messages name)."""
    p = Path(path)
    if not str(path).strip():
        raise ArccmError(f"the output folder is empty; give a name, e.g. {flag} out")
    _check_names(p)
    if str(p.resolve()).startswith(("/proc/", "/sys/", "/dev/")):
        raise ArccmError(f"{p}: refusing to write under /proc, /sys or /dev")
    if p.is_symlink() and not p.exists():
        raise ArccmError(f"{p} is a link to nothing; choose another {flag}")
    if p.exists() and not p.is_dir():
        raise ArccmError(f"{p} exists and is not a folder; choose another {flag}")
    probe = p
    while not probe.exists():
        probe = probe.parent
    if not os.access(probe, os.W_OK):
        raise ArccmError(f"{p}: {probe} is not writable")
