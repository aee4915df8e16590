"""How results show in a notebook: one HTML table per object (``_repr_html_``)."""

from __future__ import annotations

import html


def html_table(title: str, rows, header=None) -> str:
    """A small HTML table: a caption, an optional header row and rows of cells."""
    cells = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in rows
    )
    head = (
        "<tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in header) + "</tr>"
        if header
        else ""
    )
    return f"<table><caption>{html.escape(title)}</caption>{head}{cells}</table>"
