"""The DEM section beside its continuum twin, cycle by cycle, as one self-contained HTML page.

Reads a :class:`validation.twin.TwinComparison` and writes ``twin.html``: the twin's set-up
(each parameter and where it came from), the per-cycle table (front speeds, T_f, flow rate,
pressure amplitudes; DEM beside twin, each row labelled with the regime number L·v_sound/D of
SPEC §7), the one-term-at-a-time variants of the twin, the attribution line of each
disagreement (validation/twin.py says how it is drawn) and the figures: spatio-temporal
grain-velocity diagrams of both, the outlet rate and the probe pressure against time, and
the per-cycle quantities. Figures are matplotlib (Agg) PNGs embedded as base64; writes are
atomic.
"""
from __future__ import annotations

import html
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from continuum.files import atomic_write_text  # noqa: E402
from continuum.html import REPORT_CSS, img_tag, png_base64  # noqa: E402

from .twin import VARIANTS, TwinComparison  # noqa: E402

__all__ = ["write_twin_report", "twin_figures", "TWIN_FILENAME"]

TWIN_FILENAME = "twin.html"


def _png(fig, dpi=85) -> str:
    return png_base64(fig, dpi)


_img = img_tag

def _f(x, scale=1.0, digits=3) -> str:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return "—"
    return f"{x * scale:.{digits}g}" if math.isfinite(x) else "—"


def _ci(ci, scale=1.0) -> str:
    if ci is None or not all(math.isfinite(float(v)) for v in ci):
        return ""
    return f" [{_f(ci[0], scale)}, {_f(ci[1], scale)}]"


def _table(rows, header, cls=None) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = []
    for i, r in enumerate(rows):
        c = f' class="{cls[i]}"' if cls and cls[i] else ""
        body.append(f"<tr{c}>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in r) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


# ---------------------------------------------------------------------------- figures
def _smooth(y, n):
    if n <= 1 or y.size < n:
        return y
    return np.convolve(y, np.ones(n) / n, mode="same")


def twin_figures(cmp_: TwinComparison) -> dict:
    """base64 PNGs: ``spacetime`` (v(z, t), DEM and twin), ``traces`` (outlet q, probe δp,
    the forcing) and ``cycles`` (the per-cycle quantities, DEM beside twin)."""
    figs = {}
    dem, tw = cmp_.dem_fields, cmp_.twin.fields
    t_open = dem.outlet_open_time_s
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.6), sharey=True)
    vmax = float(np.percentile(np.abs(dem.grain_velocity_m_s[dem.time_s >= t_open]), 99)) or 1e-3
    for ax, f, name in ((axes[0], dem, "DEM"), (axes[1], tw, "twin")):
        after = f.time_s >= t_open - 0.002
        im = ax.imshow(f.grain_velocity_m_s[after].T * 1e3, aspect="auto", origin="upper",
                       cmap="viridis", vmin=0.0, vmax=vmax * 1e3,
                       extent=[(f.time_s[after][0] - t_open) * 1e3,
                               (f.time_s[after][-1] - t_open) * 1e3,
                               (f.z_m[-1] + 0.5 * f.bin_width_m) * 1e3,
                               (f.z_m[0] - 0.5 * f.bin_width_m) * 1e3])
        for c in (cmp_.dem_cycles if f is dem else cmp_.twin.cycles):
            ax.axvline((c.start_s - t_open) * 1e3, color="w", lw=0.6, ls=":")
        ax.set_title(f"{name}: grain velocity v (mm/s)")
        ax.set_xlabel("time since opening (ms)")
        fig.colorbar(im, ax=ax)
    axes[0].set_ylabel("depth z below the section top (mm)")
    figs["spacetime"] = _png(fig)

    fig, axes = plt.subplots(3, 1, figsize=(12, 7.5), sharex=True)
    p = cmp_.twin.setup.params
    tt = dem.time_s - t_open
    axes[0].plot(tt * 1e3, p.outlet_pressure_pa(np.maximum(tt, 0)) - p.p0_pa, "k-", lw=1)
    axes[0].set_ylabel("outlet δp_out (Pa)")
    axes[0].set_title("the forcing (the same on both sides)")
    for f, name, col in ((dem, "DEM", "tab:blue"), (tw, "twin", "tab:red")):
        t = f.probes.get("time_s")
        q = f.probes.get("q_m_s")
        if t is not None and q is not None:
            t = np.asarray(t)
            q = np.asarray(q)
            ok = np.isfinite(q)
            n = 25 if f is dem else 1
            axes[1].plot((t[ok] - t_open) * 1e3, _smooth(q[ok], n) * 1e3, color=col, lw=1,
                         label=name + (" (25-sample mean)" if n > 1 else ""))
        dp = np.array([np.interp(cmp_.z_probe_m, f.z_m, row) for row in f.pressure_pa]) - f.p0_pa
        axes[2].plot((f.time_s - t_open) * 1e3, dp, color=col, lw=1, label=name)
    axes[1].axhline(p.q_outlet_max_m_s * 1e3, color="tab:red", ls=":", lw=1,
                    label="twin's q_B (Beverloo)")
    axes[1].set_ylabel("outlet q (mm/s)")
    axes[1].legend(fontsize=8, loc="upper right")
    axes[2].set_ylabel(f"δp at z = {cmp_.z_probe_m * 1e3:.3g} mm (Pa)")
    axes[2].set_xlabel("time since opening (ms)")
    axes[2].legend(fontsize=8, loc="upper right")
    for ax in axes:
        ax.set_xlim(-1, tt[-1] * 1e3)
    figs["traces"] = _png(fig)

    pairs = cmp_.pairs()
    k = np.array([d.cycle for d, _ in pairs])
    panels = [("decompaction_m_s", "decompaction front (m/s)", 1.0, "decompaction_ci_m_s"),
              ("blockage_m_s", "blockage front (m/s)", 1.0, "blockage_ci_m_s"),
              ("flow_time_top_s", "T_f top quarter (ms)", 1e3, None),
              ("flow_time_bottom_s", "T_f bottom quarter (ms)", 1e3, None),
              ("q_mean_m_s", "q̄ per cycle (mm/s)", 1e3, None),
              ("dp_flow_min_pa", "flow part of δp, min (Pa)", 1.0, None)]
    fig, axes = plt.subplots(2, 3, figsize=(12, 6))
    for ax, (key, label, scale, ci) in zip(axes.ravel(), panels):
        d = np.array([getattr(a, key) for a, _ in pairs], dtype=float) * scale
        t = np.array([getattr(b, key) if b is not None else np.nan for _, b in pairs],
                     dtype=float) * scale
        if ci:
            lo = np.array([getattr(a, ci)[0] for a, _ in pairs], dtype=float) * scale
            hi = np.array([getattr(a, ci)[1] for a, _ in pairs], dtype=float) * scale
            err = np.vstack([np.clip(d - lo, 0, None), np.clip(hi - d, 0, None)])
            err = np.where(np.isfinite(err), err, 0.0)
            ax.errorbar(k - 0.08, d, yerr=err, fmt="o", color="tab:blue", label="DEM", ms=5)
        else:
            ax.plot(k - 0.08, d, "o", color="tab:blue", label="DEM")
        if key.endswith("_m_s") and key != "q_mean_m_s":
            ax.set_yscale("log")
        ax.plot(k + 0.08, t, "s", color="tab:red", label="twin")
        for name, run in cmp_.variants.items():
            by = {c.cycle: c for c in run.cycles}
            v = np.array([getattr(by[x], key) if x in by else np.nan for x in k],
                         dtype=float) * scale
            ax.plot(k + 0.2, v, ".", ms=5, alpha=0.6, label=f"twin, {VARIANTS[name][0]}")
        ax.set_xlabel("cycle")
        ax.set_title(label, fontsize=10)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    figs["cycles"] = _png(fig)
    return figs


# ---------------------------------------------------------------------------- page
def _held_text(windows) -> str:
    """The twin's arch windows in ms since the opening ("never" without any)."""
    if not windows:
        return "never"
    return ", ".join(f"{a * 1e3:.4g}–{'end' if b == math.inf else f'{b * 1e3:.4g}'} ms"
                     for a, b in windows)


def _setup_rows(cmp_: TwinComparison) -> list:
    s = cmp_.twin.setup
    p = s.params
    forcing = p.outlet_forcing
    if forcing in ("square", "sine"):
        wave = (f"{forcing}: offset {p.outlet_offset_pa:g} Pa, amplitude {p.outlet_amplitude_pa:g}"
                f" Pa, period {p.outlet_period_s * 1e3:g} ms"
                + (f", duty {p.outlet_duty:g}" if forcing == "square" else "")
                + f", phase {p.outlet_phase:g}")
    elif forcing == "table":
        wave = (f"table of {len(p.outlet_table_time_s)} points, offset {p.outlet_offset_pa:g} Pa"
                + (f", repeated every {p.outlet_period_s * 1e3:g} ms" if p.outlet_period_s
                   else ""))
    else:
        wave = "none (p_out = p₀)"
    K = float(p.permeability_at(p.c_max))
    return [
        ("length L (the cylindrical section)", f"{p.tube_length_m * 1e3:.4g} mm",
         "fields.npz outlet_z_m"),
        ("orifice: length ℓ_o, open area fraction (Darcy resistance ℓ_o/area)",
         f"{p.orifice_length_m * 1e3:.3g} mm, {p.orifice_area_fraction:.3g} "
         f"({p.orifice_length_m / p.orifice_area_fraction * 1e3:.3g} mm of tube)",
         "the cone (height, δ/2R)" if s.column_length_m > p.tube_length_m + 1e-9
         else "tube model defaults"),
        ("air column (top to the forcing)", f"{s.column_length_m * 1e3:.4g} mm",
         "fields.npz aperture_z_m"),
        ("cells", f"{p.n_cells} × {p.dz_m * 1e3:.3g} mm", "the DEM's bin width"),
        ("outlet aperture δ, law", f"{p.outlet_aperture_m * 1e3:.3g} mm, {p.outlet_law}",
         "config.toml [geometry] aperture_m"),
        ("outlet q_B", f"{p.q_outlet_max_m_s * 1e3:.3g} mm/s",
         "given" if p.outlet_flux_max_m_s is not None else "Beverloo at δ"),
        ("outlet forcing", wave, "config.toml [air]"),
        ("outlet held by an arch (no grain out, air through)", _held_text(p.outlet_held_s),
         "the DEM's closings and openings (summary.json)"),
        ("permeability", f"{s.permeability_model} × {p.permeability_scale:g} (K(c_max) = "
         f"{K:.3g} m²)", "config.toml [air]"),
        ("c_max", f"{p.c_max:.4f}", s.c_max_source),
        ("J", f"{s.j:.4g}", s.j_source),
        ("p₀, γ, d, η_a", f"{p.p0_pa:g} Pa, {p.gamma:g}, {p.grain_diameter_m * 1e6:.4g} µm, "
         f"{p.air_viscosity_pa_s:.3g} Pa·s", "config.toml [air]"),
        ("regime number L·v_sound/D", f"{s.regime_number:.3g}", "fields.npz regime_number"),
        ("simulated", f"{s.duration_s * 1e3:.4g} ms after the opening, sampled every "
         f"{s.sample_interval_s * 1e6:.3g} µs; twin wall time {cmp_.twin.wall_time_s:.2g} s",
         "the DEM's record"),
        ("top", "hopper at c_max and p₀ (the DEM's top is a free surface)", "validation/twin.py"),
    ]


def _cycle_rows(cmp_: TwinComparison) -> list:
    reg = cmp_.twin.setup.regime_number
    rows = []
    for d, t in cmp_.pairs():
        def pair(key, scale=1.0, ci=None):
            a = _f(getattr(d, key), scale) + (_ci(getattr(d, ci), scale) if ci else "")
            b = _f(getattr(t, key), scale) if t is not None else "no cycle"
            return a, b
        cells = [d.cycle, f"{reg:.3g}"]
        for key, scale, ci in (("decompaction_m_s", 1.0, "decompaction_ci_m_s"),
                               ("blockage_m_s", 1.0, "blockage_ci_m_s"),
                               ("flow_time_top_s", 1e3, None), ("flow_time_bottom_s", 1e3, None),
                               ("q_mean_m_s", 1e3, None), ("outlet_stop_s", 1e3, None),
                               ("v_peak_m_s", 1e3, None),
                               ("dp_flow_min_pa", 1.0, None)):
            cells.extend(pair(key, scale, ci))
        dr = f"{_f(d.dp_min_pa)} … {_f(d.dp_max_pa)}"
        tr = f"{_f(t.dp_min_pa)} … {_f(t.dp_max_pa)}" if t is not None else "—"
        cells.extend([dr, tr])
        rows.append(cells)
    return rows


CYCLE_HEADER = ("cycle", "regime L·v_s/D",
                "decompaction DEM (m/s) [95 %]", "twin",
                "blockage DEM (m/s) [95 %]", "twin",
                "T_f top DEM (ms)", "twin", "T_f bottom DEM (ms)", "twin",
                "q̄ DEM (mm/s)", "twin", "outlet stop after injection DEM (ms)", "twin",
                "peak v DEM (mm/s)", "twin",
                "δp flow part min DEM (Pa)", "twin", "δp range DEM (Pa)", "twin")


def _median(values):
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    return float(np.median(v)) if v.size else math.nan


def _variant_rows(cmp_: TwinComparison) -> list:
    keys = (("decompaction_m_s", 1.0), ("blockage_m_s", 1.0), ("flow_time_top_s", 1e3),
            ("flow_time_bottom_s", 1e3), ("q_mean_m_s", 1e3), ("dp_flow_min_pa", 1.0))
    rows = [["DEM", len(cmp_.dem_cycles)] + [_f(_median(getattr(c, k) for c in cmp_.dem_cycles),
                                                 s) for k, s in keys]]
    runs = [("twin", cmp_.twin)] + [(VARIANTS[n][0], r) for n, r in cmp_.variants.items()]
    for label, run in runs:
        rows.append([label if label == "twin" else f"twin, {label}", len(run.cycles)]
                    + [_f(_median(getattr(c, k) for c in run.cycles), s) for k, s in keys])
    return rows


def write_twin_report(cmp_: TwinComparison, out=None, title: str | None = None) -> Path:
    """Write the comparison page; returns its path (default ``RUN_DIR/twin.html``)."""
    out = Path(out) if out is not None else Path(cmp_.run_dir) / TWIN_FILENAME
    figs = twin_figures(cmp_)
    title = title or f"DEM section and its continuum twin — {cmp_.run_dir}"
    reg = cmp_.twin.setup.regime_number
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
             f"</title><style>{REPORT_CSS}\ntr.warn td{{background:#fff4e6}}"
             f"tr.ok td{{background:#eef8ee}}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>",
             "<p class='note'>The lab-frame continuum model (continuum/tube.py: grain and air "
             "mass, Darcy, the J closure, the air outlet law) set up as this section's twin — "
             "the same column, outlet, outlet forcing, K, c_max and the DEM's J — and run on "
             "the DEM's clock; both records are read by the same front and cycle analysis "
             "(validation/fronts.py, validation/cycles.py). Every comparison is labelled with "
             f"the section's regime number L·v_sound/D = {reg:.3g} (SPEC §7: ≳ 10 the air is "
             "trapped and controls the fronts; ≪ 1 it drains and a DEM front runs at the grain "
             "skeleton's speed).</p>"]
    parts.append("<h2 id='setup'>The twin</h2>")
    parts.append(_table(_setup_rows(cmp_), ("parameter", "value", "from")))
    parts.append("<h2 id='cycles'>Cycle by cycle</h2>")
    parts.append("<p class='note'>Cycle k of the twin beside cycle k of the DEM (one per "
                 "forcing period for a square wave). q̄: mean outlet rate from the cycle's start "
                 "to the next; outlet stop: from the injection's onset to the outlet rate "
                 "(0.5 ms mean) falling below a quarter of its peak in the cycle; peak v: median "
                 "over the bed bins of each bin's peak speed; flow part of δp at z = "
                 f"{cmp_.z_probe_m * 1e3:.3g} mm: δp minus the twin's column held "
                 "static under the same forcing (its drained response, edges of the square wave "
                 "left out); δp range: min … max of δp there.</p>")
    parts.append(_table(_cycle_rows(cmp_), CYCLE_HEADER))
    parts.append(_img(figs["cycles"], "per-cycle quantities"))
    parts.append("<h2 id='attribution'>Where they disagree, and which term is responsible</h2>")
    parts.append("<p class='note'>Medians over the matched cycles; agreement within a factor "
                 "1.3. The evidence is the twin rerun with one term changed at a time (table "
                 "below) and the regime number.</p>")
    att = cmp_.attribution
    parts.append(_table([(a["quantity"], _f(a["dem"]), _f(a["twin"]),
                          "yes" if a["agrees"] else ("—" if a["agrees"] is None else "no"),
                          a["set_by"], ", ".join(a["closed_by"]) or "—", a["line"]) for a in att],
                        ("quantity", "DEM (SI)", "twin (SI)", "agrees", "the twin moves with",
                         "one change that closes the gap", "evidence"),
                        cls=["ok" if a["agrees"] else ("warn" if a["agrees"] is False else "")
                             for a in att]))
    parts.append("<h2 id='variants'>The twin with one term changed at a time</h2>")
    parts.append(_table(_variant_rows(cmp_), ("run", "cycles", "decompaction (m/s)",
                                              "blockage (m/s)", "T_f top (ms)",
                                              "T_f bottom (ms)", "q̄ (mm/s)",
                                              "δp flow part min (Pa)")))
    parts.append("<h2 id='diagrams'>Spatio-temporal diagrams</h2>")
    parts.append("<p class='note'>Dotted lines: each cycle's start.</p>")
    parts.append(_img(figs["spacetime"], "grain velocity diagrams, DEM and twin"))
    parts.append("<h2 id='traces'>Outlet rate and pressure</h2>")
    parts.append(_img(figs["traces"], "forcing, outlet rate, probe pressure"))
    parts.append("</body></html>")
    atomic_write_text(out, "\n".join(parts))
    return out
