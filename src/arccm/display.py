"""How results show: one HTML table per object in a notebook (``_repr_html_``), and as a
pandas DataFrame (``to_pandas``)."""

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


def data_frame(records: list[dict]):
    """``pandas.DataFrame(records)`` — pandas is optional: a clear error without it."""
    try:
        import pandas
    except ImportError:
        raise ImportError(
            "to_pandas needs pandas, which arccm does not install: pip install pandas "
            "(or use to_dict / to_records, which need nothing)"
        ) from None
    return pandas.DataFrame(records)
