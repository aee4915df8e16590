"""Old spellings of the public API: each warns once per process with its new spelling."""

from __future__ import annotations

import warnings

_warned: set[str] = set()


def deprecated(old: str, new: str, stacklevel: int = 3) -> None:
    """Warn (FutureWarning, shown by default) that ``old`` is deprecated in favour of
    ``new`` — the first time only."""
    if old in _warned:
        return
    _warned.add(old)
    warnings.warn(
        f"{old} is deprecated and will be removed in arccm 1.0; use {new}",
        FutureWarning,
        stacklevel=stacklevel,
    )
