"""Progress of long work (synthesis, simulation, campaigns) for scripts and notebooks.

Lines go to the caller's ``progress`` callable when one is given (the CLI prints them), else to
the logger ``arccm`` — at INFO, warnings at WARNING — so a notebook shows them only when it
asks (``logging.basicConfig(level=logging.INFO)``) and can silence or redirect them like any
library's. Long work also shows a tqdm progress bar (a widget in Jupyter, a line in a
terminal) unless ``verbose=False`` or a ``progress`` callable takes the lines instead.
"""

from __future__ import annotations

import logging

logger = logging.getLogger("arccm")


def lines(progress=None, verbose: bool = True):
    """The sink of a job's lines: ``progress``, else the ``arccm`` logger (progress lines only
    with ``verbose``; warnings always)."""
    if progress is not None:
        return progress

    def log(line: str) -> None:
        text = line.strip()
        if text.startswith("warning:"):
            logger.warning(text)
        elif verbose:
            logger.info(text)

    return log


class _NoBar:
    """What a progress bar offers, doing nothing."""

    def update(self, n=1) -> None:
        pass

    def set_postfix_str(self, s: str) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        pass


def bar(total: float, desc: str, unit: str, progress=None, verbose: bool = True):
    """A tqdm bar for a job of ``total`` units, or one that does nothing (``verbose=False``, or
    a ``progress`` callable that takes the lines instead)."""
    if progress is not None or not verbose:
        return _NoBar()
    try:  # a widget in Jupyter needs ipywidgets; without it, the terminal bar
        import ipywidgets  # noqa: F401
        from tqdm.auto import tqdm
    except ImportError:
        from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False, dynamic_ncols=True)
