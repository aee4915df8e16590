"""arccm: adaptive robust control contraction metrics (Gessow & Lopez)."""

__version__ = "0.1.0"
