"""The SOS layer: knows polynomials and cones, nothing about control."""

from .conic import ConicProblem, SolverError, SolverOutput
from .program import GramBlock, SOSConstraint, SOSProgram, SOSResult

__all__ = [
    "ConicProblem",
    "GramBlock",
    "SOSConstraint",
    "SOSProgram",
    "SOSResult",
    "SolverError",
    "SolverOutput",
]
