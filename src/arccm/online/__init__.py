"""What runs at the control rate, knowing nothing of SOS: the geodesic (:mod:`.geodesic`),
the feedback laws (:mod:`.controller`), the estimators of θ (:mod:`.estimators`), the
reference (:mod:`.reference`) and the energy bounds (:mod:`.bounds`)."""

from .controller import ArccmController, MinNormController
from .geodesic import Geodesic, GeodesicSolver

__all__ = ["ArccmController", "Geodesic", "GeodesicSolver", "MinNormController"]
