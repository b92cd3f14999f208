"""The pieces every granpipe report shares: one stylesheet and the HTML/Markdown table writers.

The base layer owns them so that continuum's own reports (``granpipe continuum tube
--compare``) and validation's run and batch reports look the same without continuum
importing validation.
"""
from __future__ import annotations

import html

__all__ = ["REPORT_CSS", "html_table", "md_table"]

REPORT_CSS = """body{font-family:sans-serif;max-width:1250px;margin:1em auto;color:#222}
table{border-collapse:collapse;font-size:13px;margin:.5em 0}td,th{border:1px solid #bbb;
padding:3px 6px;text-align:left;vertical-align:top}th{background:#eee}img{max-width:100%}
h2{border-bottom:2px solid #446;margin-top:1.6em}.note{color:#555;font-size:13px}
.err{color:#a00}"""


def html_table(rows, header) -> str:
    """An HTML ``<table>`` of ``rows`` (iterables of cells) under ``header``, cells escaped."""
    out = ["<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header) + "</tr>"]
    for row in rows:
        out.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def md_table(rows, header) -> str:
    """A Markdown table of ``rows`` under ``header`` (``|`` in cells escaped)."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        out.append("| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |")
    return "\n".join(out)
