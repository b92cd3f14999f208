"""Figures of a full-tube run (continuum/tube.py), in the experiment's terms (SPEC §2).

Every function takes a :class:`continuum.tube.TubeResult` (and the analysis dict of
:func:`continuum.tube_analysis.analyse_tube` where needed), draws with matplotlib's Agg backend and
writes one PNG atomically (temporary file in the same directory, then ``os.replace``).
Nothing here computes physics beyond selecting and averaging recorded arrays.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from continuum.files import atomic_target  # noqa: E402


__all__ = ["plot_spatiotemporal", "plot_probe_traces", "plot_front_and_heights",
           "plot_dp_dc_loop", "plot_darcy_flux", "plot_outlet", "write_all_figures",
           "plot_sweep", "plot_mechanisms", "write_comparison_html"]


def _save(fig, path) -> Path:
    path = Path(path)
    with atomic_target(path, ".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def plot_spatiotemporal(result, path) -> Path:
    """Spatio-temporal diagrams (time on x, height on z, top up) of c_max − c, v and δp."""
    prm = result.params
    t, z = result.time_s, result.z_m
    ext = [t[0], t[-1], z[-1] + 0.5 * prm.dz_m, 0.0]
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True, constrained_layout=True)
    deficit = prm.c_max - result.particle_fraction
    panels = [
        (deficit, "c_max − c", "viridis", 0.0, max(1e-4, float(np.percentile(deficit, 99.5)))),
        (result.grain_velocity_m_s, "v (m/s, down +)", "magma", 0.0,
         max(1e-4, float(np.percentile(result.grain_velocity_m_s, 99.5)))),
        (result.pressure_pa - prm.p0_pa, "δp (Pa)", "RdBu_r", None, None),
    ]
    for ax, (field, label, cmap, lo, hi) in zip(axes, panels):
        if lo is None:
            m = max(1.0, float(np.percentile(np.abs(field), 99.5)))
            lo, hi = -m, m
        im = ax.imshow(field.T, aspect="auto", extent=ext, cmap=cmap, vmin=lo, vmax=hi,
                       interpolation="nearest")
        ax.set_ylabel("z below hopper (m)")
        fig.colorbar(im, ax=ax, label=label)
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(f"full tube: J = {prm.mobility_prefactor:g}, q_B = {prm.q_outlet_max_m_s:.4g} m/s,"
                      f" ℓ_m = {prm.mobility_length_m * 1e3:g} mm, dz = {prm.dz_m * 1e3:g} mm")
    return _save(fig, path)


def plot_probe_traces(result, analysis, path) -> Path:
    """Pressure at the four sensors, c at the probe slice, Q_a/(πR²) at the top, q at the outlet."""
    from continuum.tube_analysis import PROBE_HEIGHTS_M
    prm = result.params
    t, z = result.time_s, result.z_m
    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True, constrained_layout=True)
    for h in PROBE_HEIGHTS_M:
        k = int(np.clip(np.searchsorted(z, h), 0, z.size - 1))
        axes[0].plot(t, result.pressure_pa[:, k] - prm.p0_pa, lw=0.8, label=f"{h * 1e3:.0f} mm")
    axes[0].axhline(0.0, color="k", lw=0.5)
    axes[0].set_ylabel("δp (Pa)")
    axes[0].legend(ncol=4, fontsize=8)
    kc = int(np.clip(np.searchsorted(z, analysis["c_probe_z_m"]), 0, z.size - 1))
    axes[1].plot(t, result.particle_fraction[:, kc], lw=0.8)
    axes[1].axhline(prm.c_max, color="k", lw=0.5, ls="--")
    axes[1].set_ylabel(f"c at {z[kc] * 1e3:.0f} mm\n({prm.dz_m * 1e3:g} mm slice)")
    axes[2].plot(t, result.hopper_inlet_flux_m_s, lw=0.8, label="Q_a/(πR²) hopper inlet")
    axes[2].plot(t, result.darcy_top_m_s, lw=0.8, label="Darcy part at the top")
    axes[2].set_ylabel("air flux (m/s)")
    axes[2].legend(fontsize=8)
    axes[3].plot(t, result.q_outlet_m_s, lw=0.8, label="q at the outlet")
    axes[3].plot(t, result.q_top_m_s, lw=0.8, alpha=0.7, label="q out of the hopper")
    axes[3].set_ylabel("q (m/s)")
    axes[3].set_xlabel("time (s)")
    axes[3].legend(fontsize=8)
    for ax in axes:
        ax.axvline(result.time_s[0] + analysis["transient_s"], color="0.6", lw=0.6, ls=":")
    return _save(fig, path)


def plot_front_and_heights(result, analysis, path) -> Path:
    """Flowing time T_f against height, pressure drop against height, first front's track."""
    prm = result.params
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), constrained_layout=True)
    prof = analysis["flowing_time_profile"]
    axes[0].plot(np.asarray(prof["flowing_time_s"]), prof["z_m"], "o-", ms=3)
    axes[0].invert_yaxis()
    axes[0].set_xlabel("mean flowing time T_f (s)")
    axes[0].set_ylabel("z below hopper (m)")
    ph = analysis["per_height"]
    zs = [ph[k]["z_m"] for k in ph]
    axes[1].plot([-ph[k]["pressure_drop_pa"] for k in ph], zs, "o-", label="cycles (1st pct of δp)")
    axes[1].plot([-v for v in analysis["first_front"]["pressure_min_pa"].values()], zs, "s--",
                 label="first wave")
    axes[1].invert_yaxis()
    axes[1].set_xlabel("pressure drop −δp (Pa)")
    axes[1].legend(fontsize=8)
    # track of the highest flowing height
    t = result.time_s
    flowing = result.grain_velocity_m_s > analysis["flow_velocity_m_s"]
    ztop = np.where(flowing.any(axis=1), np.where(flowing, result.z_m[None, :], np.inf).min(axis=1),
                    np.nan)
    axes[2].plot(t, ztop, lw=0.8)
    axes[2].invert_yaxis()
    axes[2].set_xlabel("time (s)")
    axes[2].set_ylabel("highest flowing height (m)")
    axes[2].set_title(f"first front {analysis['first_front']['speed_m_s']:.3g} m/s", fontsize=9)
    axes[2].set_ylim(prm.tube_length_m, 0.0)
    return _save(fig, path)


def plot_dp_dc_loop(result, analysis, path) -> Path:
    """δp against δc at the probe slice (SPEC §2), with both isentropic lines (SPEC §4.6)."""
    prm = result.params
    z = result.z_m
    kc = int(np.clip(np.searchsorted(z, analysis["c_probe_z_m"]), 0, z.size - 1))
    # all frames, relative to the static state (c_max, p₀): the first wave starts there
    c = result.particle_fraction[:, kc]
    dp = result.pressure_pa[:, kc] - prm.p0_pa
    dc = c - prm.c_max
    fig, ax = plt.subplots(figsize=(6, 5), constrained_layout=True)
    sc = ax.scatter(dc, dp, c=result.time_s, s=2, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="time (s)")
    span = np.array([dc.min(), dc.max()]) if dc.size else np.array([-1e-3, 1e-3])
    ax.plot(span, analysis["isentropic_slope_consistent_pa"] * span, "k-",
            label="γp₀/(c(1−c)) (consistent)")
    ax.plot(span, analysis["isentropic_slope_paper_pa"] * span, "k--", label="γp₀/(1−c̄) (paper)")
    ax.set_xlabel("δc = c − c_max")
    ax.set_ylabel("δp (Pa)")
    ax.set_title(f"z = {z[kc] * 1e3:.0f} mm; fitted slope: first wave "
                 f"{analysis['dp_dc_slope_first_wave_pa']:.3g} Pa, developed flow "
                 f"{analysis['dp_dc_slope_pa']:.3g} Pa", fontsize=9)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_darcy_flux(result, analysis, path) -> Path:
    """Time-averaged Darcy flux (relative to the grains) along the tube."""
    fig, ax = plt.subplots(figsize=(6, 4.5), constrained_layout=True)
    ax.plot(result.mean_darcy_flux_m_s, result.z_faces_m, lw=1.0)
    ax.axvline(0.0, color="k", lw=0.5)
    ax.invert_yaxis()
    ax.set_xlabel("⟨Darcy flux⟩ (m/s, down +)")
    ax.set_ylabel("z below hopper (m)")
    ax.set_title(f"q̄/c̄ = {analysis['mean_grain_speed_m_s']:.3g} m/s; "
                 f"⟨Q_a⟩/(πR²)/(q̄/c̄) = {analysis['air_inlet_ratio']:.3f}", fontsize=9)
    return _save(fig, path)


def plot_outlet(result, analysis, path) -> Path:
    """The constriction: q at the outlet and the bottom cell's δp against the depression that
    stops the air outlet law (ρ c_max g ℓ_o / φ, φ the orifice's share of the drop), over the
    whole run and over a 60 ms window after the transient."""
    prm = result.params
    t = result.time_s
    q = result.q_outlet_m_s
    dp_b = result.pressure_pa[:, -1] - prm.p0_pa
    r_o = prm.orifice_length_m / prm.orifice_area_fraction
    phi = r_o / (0.5 * prm.dz_m + r_o)
    stop = -analysis["outlet_stop_depression_pa"] / phi
    t_win = t[0] + analysis["transient_s"]
    win = (t >= t_win) & (t <= t_win + 0.06)
    fig, axes = plt.subplots(2, 2, figsize=(12, 6.5), sharex="col", constrained_layout=True)
    for col, sel in ((0, slice(None)), (1, win)):
        axes[0, col].plot(t[sel], q[sel], lw=0.7, label="q at the outlet (1-frame mean)")
        axes[0, col].axhline(prm.q_outlet_max_m_s, color="k", ls="--", lw=0.6, label="q_B")
        axes[0, col].set_ylabel("q (m/s)")
        axes[1, col].plot(t[sel], dp_b[sel], lw=0.7, label="δp, bottom cell")
        if prm.outlet_law == "air":
            axes[1, col].axhline(stop, color="r", ls="--", lw=0.6,
                                 label=f"outlet stops below {stop:.3g} Pa")
        axes[1, col].set_ylabel("δp (Pa)")
        axes[1, col].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8)
    axes[0, 0].set_title(f"outlet law '{prm.outlet_law}', ℓ_o = {prm.orifice_length_m * 1e3:.3g} mm, "
                         f"A_o/πR² = {prm.orifice_area_fraction:.3g}; q̄/q_B = "
                         f"{analysis['outlet_throttle']:.3f}, {analysis['outlet_blockages']} stops, "
                         f"blocked {analysis['outlet_blocked_time_s']:.3g} s", fontsize=9)
    axes[0, 1].set_title("60 ms after the transient", fontsize=9)
    return _save(fig, path)


def write_all_figures(result, analysis, out_dir, prefix: str = "tube") -> list:
    """Write every figure of one run into ``out_dir``; return the paths."""
    out_dir = Path(out_dir)
    return [
        plot_spatiotemporal(result, out_dir / f"{prefix}_spatiotemporal.png"),
        plot_probe_traces(result, analysis, out_dir / f"{prefix}_probes.png"),
        plot_front_and_heights(result, analysis, out_dir / f"{prefix}_heights.png"),
        plot_dp_dc_loop(result, analysis, out_dir / f"{prefix}_dp_dc_loop.png"),
        plot_darcy_flux(result, analysis, out_dir / f"{prefix}_darcy_flux.png"),
        plot_outlet(result, analysis, out_dir / f"{prefix}_outlet.png"),
    ]


def plot_sweep(rows, path) -> Path:
    """First-front speed, whole-tube front speeds and period T against q̄ over the aperture
    sweeps of the comparison (local closure, and ℓ_m = 20 mm)."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), constrained_layout=True)
    series = (("ℓ_m = 0", [r for r in rows if r.get("sweep") == "aperture"]),
              ("ℓ_m = 20 mm", [r for r in rows if r.get("sweep") == "aperture_lm20"
                               or r.get("case") == "lm_20mm"]))
    for label, sel in series:
        if not sel:
            continue
        sel = sorted(sel, key=lambda r: r["q_mean_m_s"])
        q = np.array([r["q_mean_m_s"] for r in sel])
        axes[0].plot(q, [abs(r["first_front_speed_m_s"]) for r in sel], "o-",
                     label=f"first front, {label}")
        axes[0].plot(q, [abs(r["decompaction_front_speed_m_s"]) for r in sel], "s--",
                     label=f"whole-tube onsets, {label}")
        axes[1].plot(q, [abs(r["blockage_front_speed_m_s"]) for r in sel], "o-", label=label)
        axes[2].plot(q, [r["period_s"] for r in sel], "o-", label=label)
    axes[0].axhline(11.0, color="k", lw=0.6, ls=":", label="experiment 11 m/s")
    axes[0].set_ylabel("|v_df| (m/s)")
    axes[1].axhspan(20.0, 60.0, color="0.9", label="experiment 20–60 m/s")
    if not any(np.isfinite(r["blockage_front_speed_m_s"]) for _, sel in series for r in sel):
        axes[1].text(0.5, 0.5, "no whole-tube blockage front\nin these runs", ha="center",
                     va="center", transform=axes[1].transAxes)
    axes[1].set_ylabel("|v_bf|, whole-tube stops (m/s)")
    axes[2].axhline(0.25, color="k", lw=0.6, ls=":", label="experiment ≈ 0.25 s")
    axes[2].set_ylabel("period T at 450 mm (s)")
    for ax in axes:
        ax.set_xlabel("q̄ (m/s)")
        ax.legend(fontsize=7)
    return _save(fig, path)


def plot_mechanisms(rows, path) -> Path:
    """The candidate mechanisms of a whole-tube cycle over the comparison rows:
    (a) longest single outlet stop against the arch restart threshold r (log scale; blocked
    at the end of the run marked), (b)/(c) period from the δp spectrum and pressure drop at
    950 and 200 mm for the ℓ_m, wave-train and cycle cases against the experiment."""
    # rows may come back from JSON, where NaN was written as null
    rows = [{k: (float("nan") if v is None else v) for k, v in r.items()} for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), constrained_layout=True)
    hyst = sorted([r for r in rows if r.get("sweep") == "hysteresis"],
                  key=lambda r: r["outlet_restart_g_ratio"])
    base = next((r for r in rows if r.get("case") == "base"), None)
    if base is not None:
        hyst = [base] + hyst
    if hyst:
        rr = [r["outlet_restart_g_ratio"] for r in hyst]
        hold = [max(r["outlet_longest_blockage_s"], 1e-7) for r in hyst]
        axes[0].semilogy(rr, hold, "o-", label="longest single stop")
        stuck = [(x, h) for x, h, r in zip(rr, hold, hyst) if r["outlet_blocked_at_end"]]
        if stuck:
            axes[0].semilogy(*zip(*stuck), "rx", ms=10, label="blocked at the end of the run")
        axes[0].axhline(1.25 / 40.0, color="k", ls=":", lw=0.7, label="L/|v_bf| (40 m/s)")
        axes[0].axhspan(0.1, 0.2, color="0.9", label="experiment T − T_f")
    axes[0].set_xlabel("arch restart threshold r = g_eff/g")
    axes[0].set_ylabel("hold time (s)")
    axes[0].set_title("(a) hysteretic outlet", fontsize=9)
    sel = [r for r in rows if r.get("sweep") in ("wave_train", "wave_train_grid", "cycle",
                                                 "cycle_variant", "cycle_grid")
           or r.get("case") in ("base", "lm_20mm", "aperture_3.0mm")]
    names = [r["case"].replace("waves_", "w_").replace("_aperture", "") for r in sel]
    x = np.arange(len(sel))
    # whole-tube cycles (swing test of analyse_tube) in red; elsewhere the spectral peak is
    # that of a wave train or of noise
    axes[1].bar(x, [r["pressure_period_s"] for r in sel],
                color=["C3" if r.get("oscillates") else "C1" for r in sel])
    axes[1].plot([], [], "s", color="C3", label="whole-tube cycle")
    axes[1].axhline(0.25, color="k", ls=":", lw=0.7, label="experiment ≈ 0.25 s")
    axes[1].set_ylabel("period from the δp spectrum at 450 mm (s)")
    axes[1].set_title("(b, c) period", fontsize=9)
    axes[2].plot(x, [r["dp_drop_950mm_pa"] for r in sel], "o", label="950 mm")
    axes[2].plot(x, [r["dp_drop_200mm_pa"] for r in sel], "s", label="200 mm")
    axes[2].axhline(-3000.0, color="k", ls=":", lw=0.7, label="experiment ≈ −3000 Pa (top)")
    axes[2].set_ylabel("δp, 1st percentile after the transient (Pa)")
    axes[2].set_title("(b, c) pressure drop toward the top", fontsize=9)
    for ax in axes[1:]:
        ax.set_xticks(x)
        ax.set_xticklabels(names, rotation=60, ha="right", fontsize=7)
    for ax in axes:
        ax.legend(fontsize=7)
    return _save(fig, path)


def _markdown_table_rows(md: str):
    """Header and rows of the first Markdown table in ``md`` (cells unescaped)."""
    lines = [ln for ln in md.splitlines() if ln.startswith("|")]
    split = [[c.strip().replace("\\|", "|") for c in
              ln.strip()[1:-1].replace("\\|", "\x00").split("|")] for ln in lines]
    split = [[c.replace("\x00", "|") for c in row] for row in split]
    return split[0], [r for r in split[2:]]


def write_comparison_html(path, title: str, intro: str, sections) -> Path:
    """Self-contained HTML report of the comparison (figures embedded as base64 PNG).

    ``sections`` is a list of (heading, paragraph text, markdown table or None, list of PNG
    paths). Shares the reports' stylesheet and table writer (continuum/html.py).
    """
    import base64
    import html
    from continuum.files import atomic_write_text
    from continuum.html import REPORT_CSS, html_table
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
             f"</title><style>{REPORT_CSS}</style></head><body>", f"<h1>{html.escape(title)}</h1>",
             f"<p>{html.escape(intro)}</p>"]
    for heading, text, md_table, pngs in sections:
        parts.append(f"<h2>{html.escape(heading)}</h2>")
        if text:
            parts.append(f"<p>{html.escape(text)}</p>")
        if md_table:
            header, rows = _markdown_table_rows(md_table)
            parts.append(html_table(rows, header))
        for png in pngs:
            png = Path(png)
            if png.exists():
                data = base64.b64encode(png.read_bytes()).decode("ascii")
                parts.append(f'<figure><img alt="{html.escape(png.name)}" style="max-width:100%" '
                             f'src="data:image/png;base64,{data}"><figcaption>{html.escape(png.name)}'
                             f'</figcaption></figure>')
    parts.append("</body></html>")
    atomic_write_text(Path(path), "\n".join(parts))
    return Path(path)
