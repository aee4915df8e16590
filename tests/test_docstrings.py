"""Every public name exported by ``arccm`` has a docstring, and every parameter of every public
function and method is documented in its numpydoc ``Parameters`` section (a class's in its
``Parameters`` or, for a record, ``Attributes`` section; python-control's docstrings_test is the
model)."""

import inspect
import re

import pytest

import arccm

SECTION = re.compile(
    r"^\s*(?:Parameters|Attributes)\s*\n\s*-{3,}\s*\n(.*?)(?:\n\s*\n\s*[A-Z][a-z]+\s*\n\s*-{3,}|\Z)",
    re.S | re.M,
)


def documented_parameters(doc: str) -> set[str]:
    """The names the docstring's Parameters section describes (``a, b : type`` lines)."""
    names = set()
    for match in SECTION.finditer(doc or ""):
        names |= _names(match.group(1))
    return names


def _names(section: str) -> set[str]:
    names = set()
    for line in section.splitlines():
        head = re.match(r"^\s{0,8}([A-Za-z_*][\w*]*(?:\s*,\s*[A-Za-z_*][\w*]*)*)\s*(?::|$)", line)
        if head and not line.startswith(" " * 9):
            names |= {n.strip().lstrip("*") for n in head.group(1).split(",")}
    return names


def public_callables():
    """(qualified name, object) for each export and each public method of exported classes."""
    for name in arccm.__all__:
        obj = getattr(arccm, name)
        yield name, obj
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if attr.startswith("_") and attr != "__call__":  # __init__: the class's doc
                    continue
                if isinstance(member, (classmethod, staticmethod)):
                    member = member.__func__
                if inspect.isfunction(member):
                    yield f"{name}.{attr}", member


def _parameters(obj):
    target = obj.__init__ if inspect.isclass(obj) else obj
    try:
        sig = inspect.signature(target)
    except (TypeError, ValueError):
        return []
    return [
        p.name
        for p in sig.parameters.values()
        if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    ]


CASES = list(public_callables())


def test_the_parser_reads_numpydoc():
    doc = """Do it.

    Parameters
    ----------
    a, b : int
        Numbers.
    c : str, optional
        Text.

    Returns
    -------
    x : float
    """
    assert documented_parameters(doc) == {"a", "b", "c"}
    assert documented_parameters("No sections.") == set()


@pytest.mark.parametrize("name, obj", CASES, ids=[c[0] for c in CASES])
def test_every_public_parameter_is_documented(name, obj):
    doc = inspect.getdoc(obj)
    assert doc, f"{name} has no docstring"
    params = _parameters(obj)
    if inspect.isclass(obj):
        doc = (doc or "") + "\n\n" + (inspect.getdoc(obj.__init__) or "")
    if not params:
        return
    missing = [p for p in params if p not in documented_parameters(doc)]
    assert not missing, f"{name}: parameters {missing} are not in its Parameters section"
