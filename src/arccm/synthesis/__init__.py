"""Offline synthesis: conditions C1 (or C1-R), C2, C3 and the bounds stated as SOS programs.

One formulation per mode (:mod:`.paper`, :mod:`.rigorous`, on :mod:`.base`), the treatment
of multi-affine uncertain variables (:mod:`.uncertainty`), the (λ, μ) search (:mod:`.search`),
whether a solve counts (:mod:`.acceptance`), the driver that runs them (:mod:`.driver`), what
it returns (:mod:`.result`) and the λ sweep on Dask (:mod:`.sweep`).
"""

from .base import Formulation, Program
from .driver import formulation, synthesize
from .result import SynthesisResult

__all__ = ["Formulation", "Program", "SynthesisResult", "formulation", "synthesize"]
