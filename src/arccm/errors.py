"""User-facing errors: the CLI prints them as one line and exits with code 2."""


class ArccmError(Exception):
    """A mistake in the user's input (spec, metric file, option) with a message naming the fix."""


class SpecError(ArccmError):
    """A system spec that cannot be used, e.g. ``spec.toml: [dynamics] x2 uses 'b' ...``."""

    def __init__(self, source: str, field: str, message: str):
        self.source, self.field = source, field
        where = f"[{field}] " if field else ""
        super().__init__(f"{source}: {where}{message}")


class MetricFileError(ArccmError):
    """A coefficient file that is missing, corrupted, of another version or another system."""
