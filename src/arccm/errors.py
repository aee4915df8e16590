"""User-facing errors: the CLI prints them as one line and exits with code 2.

Messages quote text from files (keys, names, expressions); :func:`printable` escapes every
control character in them, so a file cannot move the cursor, clear the screen or print a
second, fake line.
"""

import difflib
import re

_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]")


def printable(text: str) -> str:
    """``text`` with every control character (newline included) as a visible escape."""
    return _CONTROL.sub(lambda m: repr(m.group())[1:-1], str(text))


def did_you_mean(word: str, choices) -> str:
    """ " (did you mean 'x'?)" for the closest of ``choices`` to a mistyped ``word``, or ""."""
    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def expect(value, kind: type, role: str, hint: str) -> None:
    """TypeError naming what ``role`` takes when ``value`` is not a ``kind`` (a spec where a
    metric belongs, or the reverse), with the way to get one."""
    if not isinstance(value, kind):
        raise TypeError(f"{role} takes a {kind.__name__}, not a {type(value).__name__}: {hint}")


class ArccmError(Exception):
    """A mistake in the user's input (spec, metric file, option) with a message naming the fix."""

    def __init__(self, message: str = ""):
        super().__init__(printable(message))


class SpecError(ArccmError):
    """A system spec that cannot be used, e.g. ``spec.toml: [dynamics] x2 uses 'b' ...``."""

    def __init__(self, source: str, field: str, message: str):
        self.source, self.field = source, field
        where = f"[{field}] " if field else ""
        super().__init__(f"{source}: {where}{message}")


class MetricFileError(ArccmError):
    """A coefficient file that is missing, corrupted, of another version or another system."""


class SynthesisFailed(ArccmError):
    """No certified metric was found (an honest negative result: exit code 1, not 2)."""


class NotWritten(ArccmError):
    """An output that could not be written (a full disk): exit code 1, as for any OSError,
    with a message saying where the work was kept."""


class Diverged(ValueError):
    """A non-finite value where a finite one is needed (a state, a reference, a point of a
    geodesic, a control): the metric, the geodesic and the compiled controller raise it, and
    the simulation loop stops the run on it — any other exception in the loop propagates."""


class Interrupted(BaseException):
    """SIGTERM or SIGHUP received: leave like Ctrl-C, with exit code 128 + ``signum``."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum
