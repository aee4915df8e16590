"""Code generation: the controller of a metric file as dependency-free C (:mod:`.c_source`),
its estimator in C (:mod:`.c_estimator`), and the same code compiled and called through
ctypes (:mod:`.compiled`)."""

from .compiled import CompiledController, export_c

__all__ = ["CompiledController", "export_c"]
