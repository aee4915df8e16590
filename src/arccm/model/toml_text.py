"""TOML text of a spec's data (the dict ``parse_spec`` reads), for ``SystemSpec.to_toml``.

Only the shapes a spec has: top-level strings and lists, then one table per section with
strings, numbers, booleans, lists and inline tables as values. ``tomllib.loads`` of the text
gives the data back exactly (floats are written with ``repr``, which round-trips).
"""

from __future__ import annotations

import json
import math
import re

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else _string(k)


def _string(text: str) -> str:
    """A TOML basic string: JSON's escapes for quotes, backslash and control characters, with
    every other character as itself (JSON's surrogate pairs are not TOML)."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(e) for e in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(e)}" for k, e in v.items()) + " }"
    raise TypeError(f"{type(v).__name__} has no TOML form here")


def dumps(data: dict) -> str:
    """The TOML text of ``data``: plain values first, then each table as a section (a table
    inside a section becomes a sub-section, ``[simulation.estimator_options]``)."""
    lines = [f"{_key(k)} = {_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for section, table in data.items():
        if isinstance(table, dict):
            lines += _section(section, table)
    return "\n".join(lines) + "\n"


def _section(name: str, table: dict) -> list[str]:
    out = ["", f"[{name}]"]
    nested = []
    for k, v in table.items():
        if isinstance(v, dict) and v and all(isinstance(e, dict) for e in v.values()):
            nested.append((k, v))
        else:
            out.append(f"{_key(k)} = {_value(v)}")
    for k, v in nested:
        out += _section(f"{name}.{_key(k)}", v)
    return out
