"""The pieces every granpipe report shares: one stylesheet and the HTML/Markdown table writers.

The base layer owns them so that continuum's own reports (``granpipe continuum tube
--compare``) and validation's run and batch reports look the same without continuum
importing validation.
"""
from __future__ import annotations

import base64
import html
import io

__all__ = ["REPORT_CSS", "html_table", "md_table", "png_base64", "img_tag"]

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


def png_base64(fig, dpi: int = 90) -> str:
    """A matplotlib figure as a base64 PNG (tight bounding box), the figure then closed:
    what a self-contained page embeds."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def img_tag(b64: str, alt: str) -> str:
    """An ``<img>`` of a base64 PNG, its alt text escaped."""
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}">'
