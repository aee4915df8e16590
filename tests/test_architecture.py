"""The layout's rule (docs/architecture.md): every import of every module, at the top or inside a
function, points to its own room or to a room below it, and no module outgrows its room."""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "arccm"
SHARED = {"errors", "limits", "files", "registry", "cluster", "version", "progress", "display"}
#: room -> the rooms it may import (besides itself and the shared ground)
ALLOWED = {
    "shared": set(),
    "model": set(),
    "sos": set(),
    "metric": {"model", "sos"},
    "synthesis": {"model", "sos", "metric"},
    "online": {"model", "metric"},
    "codegen": {"model", "metric", "online"},
    "simulation": {"model", "metric", "online", "codegen"},
    "cli": {"model", "sos", "metric", "synthesis", "online", "codegen", "simulation", "package"},
    "package": {"model", "sos", "metric", "synthesis", "online", "codegen", "simulation", "cli"},
}


def _room(parts: tuple[str, ...]) -> str:
    """The room of module arccm.<parts>."""
    if not parts or parts[0] in ("__init__", "__main__"):
        return "package"
    return "shared" if parts[0] in SHARED else parts[0]


def _imports(path: Path):
    """(line, module parts below arccm) of every arccm import in ``path``."""
    rel = path.relative_to(SRC).with_suffix("").parts
    package = rel[:-1]  # the package a relative import starts from
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                target = base + tuple(node.module.split(".") if node.module else ())
            elif node.module and node.module.split(".")[0] == "arccm":
                target = tuple(node.module.split(".")[1:])
            else:
                continue
            names = [a.name for a in node.names]
            if not node.module:  # from . import x: x is a module of that package
                for name in names:
                    yield node.lineno, target + (name,)
            else:
                yield node.lineno, target
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "arccm":
                    yield node.lineno, tuple(a.name.split(".")[1:])


MODULES = sorted(SRC.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_imports_point_down_the_pipeline(path):
    room = _room(path.relative_to(SRC).with_suffix("").parts)
    for line, target in _imports(path):
        other = _room(target)
        assert other == room or other == "shared" or other in ALLOWED[room], (
            f"{path.relative_to(SRC)}:{line} ({room}) imports arccm.{'.'.join(target)} ({other})"
        )


def test_the_checker_sees_an_upward_import(tmp_path):
    """The rule can fail: a model module importing the simulation is reported."""
    fake = tmp_path / "arccm" / "model" / "bad.py"
    fake.parent.mkdir(parents=True)
    fake.write_text("from ..simulation import simulate\n")
    global SRC
    real, SRC = SRC, tmp_path / "arccm"
    try:
        with pytest.raises(AssertionError, match="imports arccm.simulation"):
            test_imports_point_down_the_pipeline(fake)
    finally:
        SRC = real


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_no_module_outgrows_its_room(path):
    """One concept per module: at most ~500 lines (poly.py, the polynomial type, is 515)."""
    assert len(path.read_text().splitlines()) <= 520


def test_the_documented_exports_are_arccm_s_exports():
    """docs/architecture.md names every entry point `import arccm` re-exports, and no other."""
    import re

    import arccm

    text = (SRC.parents[1] / "docs" / "architecture.md").read_text()
    listed = text.split("re-exports the public entry points:")[1].split("(`arccm.__all__`")[0]
    assert set(re.findall(r"`(\w+)`", listed)) == set(arccm.__all__)
