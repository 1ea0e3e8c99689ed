"""Small helpers for the static report pages: one page skeleton, escaping, number formats.

Pages use no external resource (inline CSS and JS, images by relative link),
so they open from disk without a server.

>>> fmt(0.000123456), fmt(None), fmt(12345.678), fmt(True)
('0.000123', '–', '1.23e+04', 'yes')
"""

from __future__ import annotations

import html
import math
from collections.abc import Iterable, Sequence
from typing import Any

__all__ = ["CSS", "Raw", "esc", "fmt", "page", "table"]

CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px;
       color: #222; padding: 0 1em; }
h1 { font-size: 1.5em; } h2 { font-size: 1.15em; margin-top: 1.6em;
     border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.ok { color: #1b7a2e; font-weight: bold; } .failed, .audit_failed { color: #b00020;
      font-weight: bold; }
.error { background: #fdecea; border: 1px solid #b00020; padding: 0.6em; white-space: pre-wrap; }
.side { display: flex; gap: 1em; flex-wrap: wrap; } .side figure { flex: 1 1 45%; margin: 0; }
img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #555; }
.bar { display: inline-block; height: 0.8em; background: #4a7bb7; }
code { font-size: 0.9em; }
"""


def esc(value: Any) -> str:
    """HTML-escaped text of ``value``."""
    return html.escape(str(value), quote=True)


def fmt(value: Any, digits: int = 3) -> str:
    """A compact human form of a number (3 significant digits), '–' for None."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.{digits}g}"
    return str(value)


def table(headers: Sequence[str], rows: Iterable[Sequence[Any]], *,
          numeric: Sequence[bool] | None = None, attrs: str = "",
          show_headers: bool = True) -> str:
    """An HTML table; cells are escaped unless wrapped in ``Raw``."""
    numeric = numeric or [False] * len(headers)
    head = "".join(f"<th>{esc(h)}</th>" for h in headers) if show_headers else ""
    body = []
    for row in rows:
        cells = []
        for value, num in zip(row, numeric, strict=True):
            text = value.html if isinstance(value, Raw) else esc(fmt(value))
            attrs_td = ' class="num"' if num else ""
            if isinstance(value, Raw) and value.sort is not None:
                attrs_td += f' data-v="{esc(value.sort)}"'
            cells.append(f"<td{attrs_td}>{text}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    thead = f"<thead><tr>{head}</tr></thead>" if head else ""
    return f"<table {attrs}>{thead}<tbody>{''.join(body)}</tbody></table>"


class Raw:
    """Markup to put in a table cell as it is, with an optional sort key (``data-v``)."""

    def __init__(self, markup: str, sort: str | None = None) -> None:
        self.html = markup
        self.sort = sort


def page(title: str, body: str, script: str = "") -> str:
    """A complete HTML document with the shared style."""
    js = f"<script>{script}</script>" if script else ""
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{esc(title)}</title><style>{CSS}</style></head>"
            f"<body>{body}{js}</body></html>\n")
