"""Build the API reference (HTML) from the docstrings with pdoc.

    python scripts/api_docs.py [OUT]      # default: docs/api (not committed)

pdoc, not mkdocstrings: it needs no configuration or site generator, reads numpydoc
docstrings and type hints as they are, and renders the package's public names (``__all__``)
and submodules. Any warning pdoc raises (a broken reference, an unrenderable docstring) makes
this script fail, and a test runs it.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def build(out: Path) -> list[str]:
    """Render the reference into ``out``; returns the warnings pdoc raised."""
    import pdoc
    import pdoc.render

    pdoc.render.configure(docformat="numpy", show_source=False, search=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pdoc.pdoc(*modules(), output_directory=out)
    return [str(w.message) for w in caught]


def modules() -> list[str]:
    """arccm and every module below it but the CLI's (whose reference is docs/cli.md)."""
    import pkgutil

    import arccm

    names = ["arccm"]
    for info in pkgutil.walk_packages(arccm.__path__, "arccm."):
        if not info.name.startswith("arccm.cli") and info.name != "arccm.__main__":
            names.append(info.name)
    return names


def main(argv) -> int:
    out = Path(argv[0]) if argv else ROOT / "docs" / "api"
    problems = build(out)
    for p in problems:
        print(f"api_docs: warning: {p}", file=sys.stderr)
    print(f"api_docs: wrote {out / 'arccm.html'} ({len(list(out.rglob('*.html')))} pages)")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
