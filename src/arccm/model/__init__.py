"""What the user's system is: the spec reader (:mod:`.spec`, :mod:`.expressions`), the
scenario sections (:mod:`.scenario`), the dynamics f, D, B and their Jacobians
(:mod:`.dynamics`), surrogates of non-polynomial functions with remainder bounds
(:mod:`.surrogates`, :mod:`.intervals`) and the change of input coordinates
(:mod:`.coordinates`)."""

from .spec import SystemSpec, load_spec, parse_spec

__all__ = ["SystemSpec", "load_spec", "parse_spec"]
