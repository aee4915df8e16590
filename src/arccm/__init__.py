"""arccm: adaptive robust control contraction metrics (Gessow & Lopez).

Offline: :func:`synthesize` a metric from a spec (:func:`load_spec`) and :func:`verify` it.
Online: :func:`load_metric`, then :func:`simulate` (or use :class:`ArccmController`).
"""

from .controller import ArccmController
from .geodesic import GeodesicSolver
from .metric import ContractionMetric, load_metric
from .simulate import SimulationResult, simulate
from .spec import load_spec, parse_spec
from .synthesis import SynthesisResult, synthesize
from .verify import VerificationReport, verify

__version__ = "0.1.0"
__all__ = [
    "ArccmController",
    "ContractionMetric",
    "GeodesicSolver",
    "SimulationResult",
    "SynthesisResult",
    "VerificationReport",
    "load_metric",
    "load_spec",
    "parse_spec",
    "simulate",
    "synthesize",
    "verify",
]
