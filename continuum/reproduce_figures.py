"""Figures and the HTML page of ``granpipe continuum reproduce`` (continuum/reproduce.py).

Drawn like the paper's: δp, c and v profiles against height at 0/9/15/21/27 ms (the bubble
rising, z down from the initial front); A_p against the front position z_f and the front
speed; ΔA_p/Δz and |v_bf| against J and against K (the paper's values marked); A_p against
z_f for c_max = 0.63 and 0.61, K fixed and K from Carman–Kozeny. :func:`write_page` puts the
comparison table, the figures (base64 PNG) and the notes in one self-contained HTML file.
Matplotlib's Agg backend only; this module reads results, it computes nothing.
"""
from __future__ import annotations

import base64
import html
import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from continuum.files import atomic_write  # noqa: E402

__all__ = ["figures", "write_page"]

_COLOURS = ("#1b4f72", "#2e86c1", "#28b463", "#f39c12", "#c0392b")


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _profiles(exp):
    r = exp.base
    fig, axes = plt.subplots(1, 3, figsize=(11, 4.6), sharey=True)
    for k, t in enumerate(r.snapshot_times_s):
        zf = r.snapshot_front_z_m[k]
        col = _COLOURS[k % len(_COLOURS)]
        z_node = r.xi_node_m + zf
        z_cell = r.xi_cell_m + zf
        axes[0].plot(r.pressure_pa[k] - r.params.p0_pa, z_node, color=col,
                     label=f"{t * 1e3:.0f} ms")
        axes[1].plot(1e3 * (r.params.c_max - r.particle_fraction[k]), z_cell, color=col)
        axes[2].plot(r.grain_velocity_m_s[k], z_cell, color=col)
        for ax in axes:
            ax.axhline(zf, color=col, lw=0.5, ls=":")
    axes[0].set_xlabel("δp = p − p₀ (Pa)")
    axes[1].set_xlabel("c_max − c (×1e-3)")
    axes[2].set_xlabel("v (m/s, down +)")
    axes[0].set_ylabel("z (m, down from the initial front)")
    axes[0].set_ylim(0.3, -0.8)
    axes[0].legend(fontsize=8)
    fig.suptitle("profiles at 0/9/15/21/27 ms (dotted: the lower front)", fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _front(exp):
    r = exp.base
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    a1.plot(-r.front_z_m, -r.pressure_min_pa, color=_COLOURS[0])
    a1.axvline(-np.interp(r.params.transient_s, r.time_s, r.front_z_m), color="grey", ls="--",
               lw=0.8, label=f"transient cut {r.params.transient_s * 1e3:g} ms")
    a1.set_xlabel("distance the front rose, −z_f (m)")
    a1.set_ylabel("|A_p| = −min δp (Pa)")
    a1.set_title(f"ΔA_p/Δz = {r.amplification_pa_per_m:.4g} Pa/m", fontsize=10)
    a1.legend(fontsize=8)
    a2.plot(r.time_s * 1e3, np.abs(r.front_velocity_m_s), color=_COLOURS[1])
    a2.axhline(12.5, color="k", ls=":", lw=0.8, label="paper ≈ 12.5 m/s")
    a2.set_xlabel("t (ms)")
    a2.set_ylabel("|v_bf| (m/s)")
    a2.legend(fontsize=8)
    fig.tight_layout()
    return _png(fig)


def _sweep(exp, metrics, axis):
    if axis == "J":
        x = np.array(exp.j_values)
        amp, speed = metrics["j_amplification_pa_per_m"], metrics["j_front_speed_m_s"]
        paper_zero, label = 40.0, "J"
    else:
        x = np.array(exp.k_values_m2) * 1e12
        amp, speed = metrics["k_amplification_pa_per_m"], metrics["k_front_speed_m_s"]
        paper_zero, label = 80.0, "K (1e-12 m²)"
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    a1.plot(x, amp, "o-", color=_COLOURS[0], ms=4)
    a1.axhline(0.0, color="k", lw=0.6)
    a1.axvline(paper_zero, color="#c0392b", ls="--", lw=0.8, label=f"paper: zero at {paper_zero:g}")
    if axis == "K":
        a1.axvspan(80.0, x.max(), color="0.9", label="beyond the paper's range")
    a1.set_xlabel(label)
    a1.set_ylabel("ΔA_p/Δz (Pa/m)")
    a1.legend(fontsize=8)
    a2.plot(x, speed, "s-", color=_COLOURS[1], ms=4)
    a2.set_ylim(0.0, None)
    a2.set_xlabel(label)
    a2.set_ylabel("mean |v_bf| (m/s)")
    fig.suptitle(f"the paper's {axis} sweep", fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _cmax(exp):
    fig, ax = plt.subplots(figsize=(7, 4))
    for runs, ls, what in ((exp.cmax_fixed, "-", "K fixed 20e-12"),
                           (exp.cmax_ck, "--", "K Carman–Kozeny")):
        for r, col in zip(runs, (_COLOURS[0], _COLOURS[4])):
            ax.plot(-r.front_z_m, -r.pressure_min_pa, ls=ls, color=col,
                    label=f"c_max {r.params.c_max:g}, {what} ({r.params.permeability_m2 * 1e12:.1f}e-12)")
    ax.set_xlabel("distance the front rose (m)")
    ax.set_ylabel("|A_p| (Pa)")
    ax.legend(fontsize=8)
    ax.set_title("c_max 0.63 → 0.61, both ways", fontsize=10)
    fig.tight_layout()
    return _png(fig)


def figures(exp, metrics) -> list:
    """[(caption, base64 PNG)] of one experiment."""
    return [("Profiles of δp, c and v (as the paper's profile figure).", _profiles(exp)),
            ("A_p against the front position and the front speed.", _front(exp)),
            ("ΔA_p/Δz and |v_bf| against J (K = 20e-12, c_max = 0.63); |v_bf| is the mean over "
             "the run, start-up included.",
             _sweep(exp, metrics, "J")),
            ("ΔA_p/Δz and |v_bf| against K (J = 450, c_max = 0.63).",
             _sweep(exp, metrics, "K")),
            ("The c_max comparison, K fixed and K from Carman–Kozeny.", _cmax(exp))]


_CSS = """body{font-family:sans-serif;max-width:1150px;margin:1em auto;color:#222}
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #bbb;padding:3px 6px;
vertical-align:top}th{background:#eee}.within{background:#d5f5e3}.outside{background:#fadbd8}
.unreachable{background:#fdebd0}.info{background:#eaf2f8}img{max-width:100%}
code{background:#f4f4f4}"""


def _fmt_rel(rel):
    return "" if rel is None else f"{100 * rel:+.0f} %"


def write_page(path, title, command, sections, notes) -> None:
    """One self-contained HTML page.

    sections : list of (heading, preset name, choices dict, table rows, other-preset rows or
        None, figures) — the comparison table of continuum.reproduce.comparison_table, an
        optional second preset's rows shown as an extra column, and [(caption, base64)].
    notes : list of HTML-escaped-on-write paragraphs.
    """
    e = html.escape
    out = [f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)}</title>"
           f"<style>{_CSS}</style></head><body><h1>{e(title)}</h1>",
           f"<p>Reproduce with <code>{e(command)}</code></p>"]
    for heading, preset, choices, rows, other, figs in sections:
        out.append(f"<h2>{e(heading)}</h2><p>preset <b>{e(preset)}</b>: "
                   + ", ".join(f"{e(k)} = {e(repr(v))}" for k, v in choices.items())
                   + "</p>")
        head = ("<tr><th>result (SPEC §5)</th><th>paper</th><th>model</th><th>rel. diff.</th>"
                "<th>verdict</th><th>tolerance / reason</th>"
                + ("<th>other preset (model, verdict)</th>" if other else "") + "</tr>")
        out.append("<table>" + head)
        for k, row in enumerate(rows):
            reason = row.get("reason", row["tolerance"])
            cells = [row["result"], row["paper"], row["model"],
                     _fmt_rel(row["relative_difference"]), row["verdict"], reason]
            tds = "".join(f"<td>{e(str(c))}</td>" for c in cells[:4])
            tds += f"<td class='{row['verdict']}'>{e(row['verdict'])}</td><td>{e(reason)}</td>"
            if other:
                o = other[k]
                tds += f"<td class='{o['verdict']}'>{e(o['model'])} ({e(o['verdict'])})</td>"
            out.append(f"<tr>{tds}</tr>")
        out.append("</table>")
        for caption, b64 in figs:
            out.append(f"<figure><img alt='{e(caption)}' src='data:image/png;base64,{b64}'>"
                       f"<figcaption>{e(caption)}</figcaption></figure>")
    out.append("<h2>Notes</h2>" + "".join(f"<p>{e(n)}</p>" for n in notes))
    out.append("</body></html>")
    atomic_write(path, "\n".join(out).encode("utf-8"))
