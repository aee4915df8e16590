"""The options of a simulation, spelled once (:class:`RunOptions`): each field's name, default,
type and help. :func:`arccm.simulate` takes them as keywords — its signature and the
Parameters of its docstring are made from these fields (:func:`signature`,
:func:`parameters_doc`) — and a campaign builds one per run and runs it
(:func:`arccm.simulation.simulate.run_with`)."""

from __future__ import annotations

import inspect
import textwrap
from dataclasses import dataclass, field, fields, replace

from ..online.geodesic import GeodesicSolver
from ..online.reference import SpecReference


def _option(default, kind: str, help: str, internal: bool = False):
    """A field with its numpydoc type ``kind`` and ``help`` (``internal``: not a keyword of
    simulate)."""
    return field(default=default, metadata={"kind": kind, "help": help, "internal": internal})


@dataclass(frozen=True)
class RunOptions:
    """The options of one simulation; an unknown name is a ``TypeError``, and
    :meth:`filled` gives the spec's ``[simulation]`` and ``[reference]`` where one is not given.

    Attributes
    ----------
    {fields}
    """

    reference: object = _option(
        None,
        "Reference, optional",
        "x_d, u_d for the current model (:class:`arccm.online.reference.Reference`); default "
        "the spec's ``[reference]``.",
    )
    estimator: object = _option(
        None,
        "str or Estimator, optional",
        'θ̂(t) of the adaptive run: "schedule" (from the midpoint of Θ, linear to θ* on the '
        '``schedule`` window), "frozen", "gradient" (:class:`arccm.online.estimators.Gradient`), '
        '"set-membership", or any object of the :class:`arccm.online.estimators.Estimator` '
        "protocol; default ``[simulation] estimator``.",
    )
    estimator_options: dict | None = _option(
        None,
        "dict, optional",
        'For "gradient": ``gain``, ``tau``, ``rate`` (default ``[simulation.estimator_options]``).',
    )
    theta_true: object = _option(
        None, "dict or sequence, optional", "θ* of the plant (default ``[simulation] theta_true``)."
    )
    x0: object = _option(
        None, "sequence, optional", "The initial state (default ``[simulation] x0``)."
    )
    x_offset: object = _option(
        None,
        "sequence, optional",
        "The initial state as x_d(0) + offset (default ``[simulation] x0_offset``).",
    )
    t_final: float | None = _option(None, "float, optional", "Seconds simulated.")
    rate: float | None = _option(
        None, "float, optional", "Control rate in Hz (RK4 with zero-order hold on u)."
    )
    reference_initial: dict | None = _option(
        None, "dict, optional", "x_d(0) of integrated reference states by name."
    )
    degree: int = _option(6, "int", "Chebyshev degree of the geodesic.")
    nodes: int | None = _option(
        None, "int, optional", "The geodesic's quadrature nodes (default degree + 2)."
    )
    adapt_start: float | None = _option(
        None, "float, optional", "Override the start of the schedule's window."
    )
    adapt_end: float | None = _option(
        None, "float, optional", "Override the end of the schedule's window."
    )
    runs: tuple | None = _option(
        None,
        "tuple of str, optional",
        'The runs: ``"adaptive"`` (the estimator\'s θ̂) and/or ``"frozen"`` (θ̂ at the '
        'midpoint); default both, and ``("adaptive",)`` alone for a metric without parameters '
        "(a plain CCM, where the two would be the same run). ``controller`` is the feedback "
        "law each run uses.",
    )
    progress: object = _option(
        None,
        "callable, optional",
        "Receives the progress lines (default: the ``arccm`` logger and a progress bar).",
    )
    geodesic_solver: type = _option(
        GeodesicSolver,
        "type",
        "The geodesic solver class (default :class:`arccm.GeodesicSolver`).",
    )
    check_domain: bool = _option(
        True, "bool", "False lets x(0) lie outside X (a warning instead of an error)."
    )
    noise: float = _option(
        0.0,
        "float",
        "Measurement noise uniform in [−noise, noise] per state on the x the controller and the "
        "estimator see.",
    )
    seed: int = _option(0, "int", "The seed of the noise and of random disturbances.")
    uncertified: bool = _option(
        False,
        "bool",
        "Run a metric whose file fails its digest or whose spot check fails (refused "
        "otherwise); the summary says so.",
    )
    controller: str | None = _option(
        None,
        "str, optional",
        'The feedback law (:mod:`arccm.online.controller`): "geodesic" (u = u_d + ∫K γ_s ds) '
        'or "min-norm" (the pointwise min-norm feedback); default ``[simulation] controller``.',
    )
    verbose: bool = _option(
        True,
        "bool",
        "Progress bars and INFO lines; False: silent (warnings still reach the logger).",
    )
    backend: str | None = _option(
        None,
        '{"compiled", "python"}, optional',
        "The controller's implementation: the generated C code (:mod:`arccm.codegen`, compiled "
        "once per metric and cached) or the Python one; default compiled where a C compiler "
        "exists. ``summary.json`` records which ran.",
    )
    disturbance: object = _option(
        None,
        "dict or str, optional",
        'w(t) on the plant: ``{name: "expression in t"}``, or "zero", "sine" (w̄ᵢ sin(t)), '
        '"random" (a value uniform in the box, held 0.5 s, from ``seed``) or "worst"; default '
        "``[simulation] disturbance`` (else zero). Needs declared ``[disturbances]``.",
    )
    checked: bool = _option(
        False,
        "bool",
        "The caller has run check_metric on this metric already (a campaign, once for all "
        "its runs).",
        internal=True,
    )

    def filled(self, spec) -> RunOptions:
        """These options with the spec's ``[simulation]`` and ``[reference]`` where one is
        not given (the schedule's window included).

        Parameters
        ----------
        spec : SystemSpec
            The metric's spec.
        """
        sim = spec.simulation
        given = {f.name: getattr(self, f.name) for f in fields(self)}
        if self.x0 is None and self.x_offset is None:
            given["x0"], given["x_offset"] = sim.x0, sim.x0_offset
        defaults = {
            "adapt_start": sim.schedule[0],
            "adapt_end": sim.schedule[1],
            # without parameters the frozen run is the same run
            "runs": ("adaptive", "frozen") if spec.p else ("adaptive",),
            "estimator_options": sim.estimator_options,
            "estimator": sim.estimator,
            "disturbance": sim.disturbance,
        }
        for name, value in defaults.items():
            if given[name] is None:
                given[name] = value
        if self.reference is None:
            given["reference"] = SpecReference(spec)
        return replace(self, **given)

    @property
    def window(self) -> tuple:
        """(adapt_start, adapt_end): the schedule estimator's window."""
        return self.adapt_start, self.adapt_end


def public() -> list:
    """The fields :func:`arccm.simulate` takes as keywords."""
    return [f for f in fields(RunOptions) if not f.metadata["internal"]]


def parameters_doc(indent: str, internal: bool = False) -> str:
    """The numpydoc lines of :func:`public`'s fields (with ``internal``, of every field), each
    line starting with ``indent``."""
    lines = []
    for f in fields(RunOptions) if internal else public():
        lines.append(f"{indent}{f.name} : {f.metadata['kind']}")
        inner = indent + "    "
        lines += textwrap.wrap(
            f.metadata["help"], 96, initial_indent=inner, subsequent_indent=inner
        )
    return "\n".join(lines)


def signature(first: list[inspect.Parameter], extra: list[inspect.Parameter], returns):
    """A signature of the parameters ``first``, every public field as a keyword-only
    parameter with its default, then ``extra``."""
    keyword = inspect.Parameter.KEYWORD_ONLY
    options = [
        inspect.Parameter(f.name, keyword, default=f.default, annotation=f.type) for f in public()
    ]
    return inspect.Signature(first + options + extra, return_annotation=returns)


RunOptions.__doc__ = RunOptions.__doc__.replace("    {fields}", parameters_doc("    ", True))
