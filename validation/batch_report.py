"""Comparison report of a batch directory: one self-contained HTML file (figures embedded).

Figures (matplotlib Agg, PNG base64-embedded through validation/report.py's helpers):

- for every swept parameter: J (SPEC §4.10) with its confidence interval, the decompaction and
  blockage front speeds with their intervals (SPEC §2, §4.8), the outlet superficial velocity
  q = F_m/(ρπR²) (SPEC §1) and the settled packing fraction φ, against that parameter — one
  series per combination of the other swept parameters;
- |v_bf| against q, as in the paper's figure (blockage-front speed grows with the discharge
  rate), each point labelled with its regime number L·v_sound/D (SPEC §7: a short-section
  front speed is a property of its regime), and the mass-balance prediction
  |v_bf| = v⁺c⁺/(c_max − c⁺) of validation/fronts.py where it exists.

Then the results table itself (validation/batch.py), failed runs with their LIGGGHTS error.
Nothing here computes physics: it draws the columns of ``results.csv``.
"""
from __future__ import annotations

import html
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["write_batch_report", "parameter_figures", "vbf_against_q_figure"]

_PANELS = (("j", "j_ci_lo", "j_ci_hi", "J (closure prefactor)"),
           ("decompaction_speed_m_s", "decompaction_ci_lo_m_s", "decompaction_ci_hi_m_s",
            "|v_df| decompaction front (m/s)"),
           ("blockage_speed_m_s", "blockage_ci_lo_m_s", "blockage_ci_hi_m_s",
            "|v_bf| blockage front (m/s)"),
           ("q_m_s", None, None, "q outlet superficial velocity (m/s)"),
           ("packing_fraction", None, None, "settled packing fraction φ"))


def _numeric(series):
    import pandas as pd
    return pd.to_numeric(series, errors="coerce")


def _errbar(ax, x, y, lo, hi, label, marker="o"):
    y = np.asarray(y, float)
    if lo is not None:
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        ok = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(y)
        yerr = np.vstack([np.where(ok, y - lo, 0.0), np.where(ok, hi - y, 0.0)])
        ax.errorbar(x, y, yerr=np.clip(yerr, 0, None), fmt=marker + "-", capsize=3, label=label)
    else:
        ax.plot(x, y, marker + "-", label=label)


def parameter_figures(table, swept_keys) -> dict:
    """{key: base64 PNG} of the metrics against each numeric swept parameter."""
    from validation.report import _png

    figs = {}
    done = table[table["status"] == "done"]
    for key in swept_keys:
        if key.startswith("run.") and key != "run.np":
            continue
        x_all = _numeric(done[key]) if key in done else None
        if x_all is None or x_all.notna().sum() == 0:
            continue
        others = [k for k in swept_keys if k != key and k in done
                  and (not k.startswith("run.") or k == "run.np")]
        groups = done.groupby([done[k].astype(str) for k in others]) if others else [("", done)]
        fig, axes = plt.subplots(1, len(_PANELS), figsize=(4.0 * len(_PANELS), 3.4),
                                 constrained_layout=True, sharex=True)
        for gkey, sub in groups:
            sub = sub.assign(_x=_numeric(sub[key])).sort_values("_x")
            gk = gkey if isinstance(gkey, tuple) else (gkey,)
            label = ", ".join(f"{k.split('.')[-1]}={v}" for k, v in zip(others, gk)) if others else None
            for ax, (col, lo, hi, _) in zip(axes, _PANELS):
                _errbar(ax, sub["_x"], _numeric(sub[col]),
                        _numeric(sub[lo]) if lo else None, _numeric(sub[hi]) if hi else None, label)
        for ax, (_, _, _, ylabel) in zip(axes, _PANELS):
            ax.set_xlabel(key)
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
        if others and axes[0].get_legend_handles_labels()[1]:
            axes[0].legend(fontsize=7)
        figs[key] = _png(fig)
        plt.close(fig)
    return figs


def vbf_against_q_figure(table) -> str | None:
    """|v_bf| against q (paper's figure), with the mass-balance prediction; base64 PNG."""
    from validation.report import _png

    done = table[table["status"] == "done"]
    q = _numeric(done["q_m_s"]).to_numpy()
    v = _numeric(done["blockage_speed_m_s"]).to_numpy()
    ok = np.isfinite(q) & np.isfinite(v)
    fig, ax = plt.subplots(figsize=(6.0, 4.4), constrained_layout=True)
    if ok.any():
        lo = _numeric(done["blockage_ci_lo_m_s"]).to_numpy()
        hi = _numeric(done["blockage_ci_hi_m_s"]).to_numpy()
        yerr = np.vstack([np.nan_to_num(v - lo), np.nan_to_num(hi - v)])[:, ok]
        ax.errorbar(q[ok] * 1e3, v[ok], yerr=np.clip(yerr, 0, None), fmt="o", capsize=3,
                    label="DEM blockage front")
        mb = _numeric(done["mass_balance_blockage_speed_m_s"]).to_numpy()
        okm = ok & np.isfinite(mb)
        if okm.any():
            ax.plot(q[okm] * 1e3, mb[okm], "x", color="k", label="mass balance v⁺c⁺/(c_max−c⁺)")
        regime = _numeric(done["regime_number"]).to_numpy()
        for qi, vi, ri in zip(q[ok], v[ok], regime[ok]):
            if math.isfinite(ri):
                ax.annotate(f"L·v_s/D={ri:.2g}", (qi * 1e3, vi), fontsize=7,
                            xytext=(3, 3), textcoords="offset points")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no run with both a blockage front and a discharge rate",
                ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("q (mm/s)")
    ax.set_ylabel("|v_bf| (m/s)")
    ax.set_title("blockage-front speed against discharge rate")
    ax.grid(alpha=0.3)
    out = _png(fig)
    plt.close(fig)
    return out


def write_batch_report(batch_dir, out=None) -> Path:
    """Write ``batch_dir/report.html`` (or ``out``) for a batch directory; returns its path."""
    from validation.batch import MANIFEST, collect_results, write_results
    from validation.report import _CSS, _fmt, _table, atomic_write_text

    batch_dir = Path(batch_dir)
    manifest = json.loads((batch_dir / MANIFEST).read_text())
    table = collect_results(batch_dir)
    write_results(table, batch_dir)
    swept = [k for k in manifest.get("swept_keys", []) if k in table.columns]
    figs = parameter_figures(table, swept)
    vbf = vbf_against_q_figure(table)
    counts = table["status"].value_counts().to_dict()
    title = f"granpipe batch: {manifest.get('name', batch_dir.name)}"

    def img(b64, alt):
        return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}">' if b64 else ""

    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>",
             f"<p>{len(table)} runs: " + ", ".join(f"{v} {html.escape(str(k))}" for k, v in counts.items())
             + f". Swept: {html.escape(', '.join(swept) or 'nothing')}. Source: "
             f"{html.escape(str(manifest.get('source')))}.</p>",
             "<p class='note'>Front speeds from short sections are properties of their regime "
             "(SPEC §7): compare runs at equal L·v_sound/D; below ≈ 10 the air drains and fronts "
             "run at the grain-skeleton speed of the softened beads. J is the SPEC §4.10 closure "
             "slope with its block-bootstrap interval (validation/closure.py).</p>"]
    for key, b64 in figs.items():
        parts.append(f"<h2>Against {html.escape(key)}</h2>")
        parts.append(img(b64, f"metrics against {key}"))
    parts.append("<h2>|v_bf| against q</h2>")
    parts.append(img(vbf, "blockage front speed against discharge rate"))
    parts.append("<h2>Results table</h2>")
    cols = ["run", "status"] + swept + ["j", "j_ci_lo", "j_ci_hi", "decompaction_speed_m_s",
                                        "blockage_speed_m_s", "regime_number", "q_m_s",
                                        "packing_fraction", "twin_q_m_s",
                                        "twin_decompaction_speed_m_s", "twin_blockage_speed_m_s",
                                        "twin_disagreements", "wall_time_s", "notes"]
    rows = [[_fmt(r[c]) if c in r else "" for c in cols] for _, r in table.iterrows()]
    parts.append(_table(rows, cols))
    parts.append("<p class='note'>twin_*: the section's continuum twin (validation/twin.py), "
                 "medians over its cycles; twin_disagreements counts the quantities (of q̄, T_f "
                 "top and bottom, the two fronts and the flow part of δp) outside ×1.3 of the "
                 "DEM's. Each run directory holds its twin.html, cycle by cycle.</p>")
    failed = table[table["status"] == "failed"]
    if len(failed):
        parts.append("<h2>Failed runs</h2>")
        for _, r in failed.iterrows():
            status = {}
            try:
                status = json.loads((batch_dir / r["run"] / "status.json").read_text())
            except (OSError, ValueError):
                pass
            parts.append(f"<h3 class='err'>{html.escape(r['run'])}: {html.escape(str(r['error']))}</h3>")
            tail = status.get("log_tail") or ""
            if tail:
                parts.append(f"<pre>{html.escape(tail[-3000:])}</pre>")
    parts.append("</body></html>")
    path = Path(out) if out else batch_dir / "report.html"
    atomic_write_text(path, "\n".join(parts))
    return path
