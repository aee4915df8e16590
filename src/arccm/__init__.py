"""arccm: adaptive robust control contraction metrics (Gessow & Lopez).

Offline: :func:`synthesize` a metric from a spec (:func:`load_spec`) and :func:`verify` it.
Online: :func:`load_metric`, then :func:`simulate` (or use :class:`ArccmController`).
"""

from .metric.contraction import ContractionMetric, load_metric
from .metric.report import VerificationReport
from .metric.verify import verify
from .model.spec import SystemSpec, load_spec, parse_spec
from .model.system import System, with_options
from .online.controller import ArccmController
from .online.geodesic import GeodesicSolver
from .simulation.run_options import RunOptions
from .simulation.simulate import SimulationResult, packaged_metric_path, simulate
from .synthesis import SynthesisResult, synthesize
from .version import __version__ as __version__

__all__ = [
    "ArccmController",
    "ContractionMetric",
    "GeodesicSolver",
    "RunOptions",
    "SimulationResult",
    "SynthesisResult",
    "System",
    "SystemSpec",
    "VerificationReport",
    "load_metric",
    "load_spec",
    "packaged_metric_path",
    "parse_spec",
    "simulate",
    "synthesize",
    "verify",
    "with_options",
]
