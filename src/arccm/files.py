"""Atomic file writes: a temporary file beside the target, renamed into place when complete."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def write_atomic(path: str | Path, write: Callable[[Path], object]) -> None:
    """Call ``write(tmp)`` on a temporary path next to ``path``, then rename it over ``path``.

    Nothing already at ``path`` is lost or half-overwritten if ``write`` fails.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(Path(tmp))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the usual permissions
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def check_output_file(path: str | Path) -> None:
    """Raise ArccmError unless a file can be written at ``path`` (checked before any work)."""
    from .errors import ArccmError

    text = str(path)
    p = Path(path)
    if not text.strip():
        raise ArccmError("the output path is empty; give a file name, e.g. -o metric.json")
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


def check_output_dir(path: str | Path) -> None:
    """Raise ArccmError unless ``path`` is (or can become) a writable folder."""
    from .errors import ArccmError

    p = Path(path)
    if not str(path).strip():
        raise ArccmError("the output folder is empty; give a name, e.g. --out out")
    if str(p.resolve()).startswith(("/proc/", "/sys/", "/dev/")):
        raise ArccmError(f"{p}: refusing to write under /proc, /sys or /dev")
    if p.exists() and not p.is_dir():
        raise ArccmError(f"{p} exists and is not a folder; choose another --out")
    probe = p
    while not probe.exists():
        probe = probe.parent
    if not os.access(probe, os.W_OK):
        raise ArccmError(f"{p}: {probe} is not writable")


def write_json_atomic(path: str | Path, data: dict) -> None:
    write_atomic(path, lambda tmp: tmp.write_text(json.dumps(data, indent=1) + "\n"))
