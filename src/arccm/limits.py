"""Resource limits, checked before any work, all in one place.

Every count a user controls — the size of an expression, a degree, a grid, a number of
samples, steps or workers, the size of a file read — is checked against a named limit here
before anything is allocated or computed. A limit is changed with the environment variable
``ARCCM_LIMIT_<NAME>`` (e.g. ``ARCCM_LIMIT_W_DEGREE=14``); the error says which.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from .errors import ArccmError


@dataclass(frozen=True)
class Limit:
    name: str
    default: float
    what: str

    @property
    def variable(self) -> str:
        return f"ARCCM_LIMIT_{self.name.upper()}"

    @property
    def value(self) -> float:
        text = os.environ.get(self.variable)
        if text is None:
            return self.default
        try:
            v = float(text)
        except ValueError:
            raise ArccmError(f"{self.variable} = {text!r} is not a number") from None
        if not (math.isfinite(v) and v > 0):
            raise ArccmError(f"{self.variable} = {text!r} must be a finite number > 0")
        return v


LIMITS = {
    lim.name: lim
    for lim in (
        Limit("expression_chars", 100_000, "the length of an expression (characters)"),
        Limit("expression_nodes", 20_000, "the number of syntax nodes of an expression"),
        Limit("expression_depth", 100, "the nesting depth of an expression"),
        Limit("exponent", 64, "the exponent of a power of a state, parameter or t"),
        Limit("expression_degree", 20, "the polynomial degree of an expression"),
        Limit("expression_terms", 100_000, "the number of terms of an expression once expanded"),
        Limit("spec_bytes", 64 * 2**20, "the size of a spec file (bytes)"),
        Limit("metric_bytes", 64 * 2**20, "the size of a metric file (bytes)"),
        Limit("campaign_bytes", 256 * 2**20, "the size of a campaign's runs.csv (bytes)"),
        Limit("metric_monomials", 20_000, "the number of monomials of W in a metric file"),
        Limit("states", 64, "the number of states"),
        Limit("parameters", 64, "the number of parameters"),
        Limit("disturbances", 64, "the number of disturbances"),
        Limit("outputs", 64, "the number of outputs (each is an SOS program of its own)"),
        Limit("w_degree", 12, "[metric] degree of W in the states"),
        Limit("parameter_degree", 8, "[metric] parameter_degree of W"),
        Limit("multiplier_degree", 16, "[synthesis] multiplier_degree"),
        Limit("dominator_degree", 16, "[synthesis] dominator_degree"),
        Limit("surrogate_degree", 20, "[metric] surrogate_degree"),
        Limit("grid_points", 10_000, "the number of grid points of the metric parameters"),
        Limit("bisection_steps", 60, "[synthesis] bisection_steps"),
        Limit("sweep_points", 200, "the number of points of a lam sweep"),
        Limit("samples", 10_000_000, "the number of samples of a verification"),
        Limit(
            "simulation_steps",
            2_000_000,
            "the number of control steps of a simulation (t_final * rate)",
        ),
        Limit("campaign_runs", 1_000_000, "the number of runs of a campaign"),
        Limit("compile_seconds", 300, "the time the C compiler may take (seconds)"),
        Limit(
            "workers",
            max(os.cpu_count() or 1, 1),
            "the number of local Dask workers (default: the cores)",
        ),
    )
}


class LimitError(ArccmError):
    """A count beyond its limit; the message names the limit and how to change it."""


def limit(name: str) -> float:
    """The current value of limit ``name``."""
    return LIMITS[name].value


def exceeded(name: str, value, what: str | None = None) -> str:
    """The message for ``value`` beyond limit ``name``: the quantity, its value, the limit and
    the variable that changes it."""
    lim = LIMITS[name]
    shown = f"{value:.6g}" if isinstance(value, float) else str(value)
    return (
        f"{what or lim.what} = {shown} exceeds the limit of {lim.value:.6g} (lower it, or set "
        f"{lim.variable} to raise the limit)"
    )


def check(name: str, value: float, what: str | None = None) -> None:
    """Raise LimitError if ``value`` exceeds limit ``name``; ``what`` names the quantity."""
    if value > LIMITS[name].value:
        raise LimitError(exceeded(name, value, what))


def read_bounded(path, name: str, binary: bool = False):
    """The content of ``path`` (text, UTF-8), refusing more than limit ``name`` bytes.

    Reads at most limit + 1 bytes, so ``/dev/zero`` or a huge file costs no more than that.
    """
    top = int(limit(name))
    with open(path, "rb") as fh:
        data = fh.read(top + 1)
    if len(data) > top:
        lim = LIMITS[name]
        raise LimitError(
            f"{path}: {lim.what} exceeds the limit of {top}; is it the right file? (set "
            f"{lim.variable} to raise the limit)"
        )
    return data if binary else data.decode("utf-8")
