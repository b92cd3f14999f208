"""Figures of a run: the paper's pictures (SPEC §1 line camera and sensors, §2, §4.6).

- spatio-temporal diagrams of c, v and δp = p − p₀: time on x, depth z on y **growing
  downward** (z = 0, the top of the section, at the top of the picture, as the paper draws the
  tube), with the outlet opening (vertical line), the top of the outlet cone and the probe
  heights (horizontal lines) marked, and the detected fronts overlaid;
- pressure traces δp(t) at the probes (linear interpolation between bin centres);
- the δp–δc loop at each probe, c averaged over a 2 mm slice around the probe (the
  capacitance probe of SPEC §1), with both isentropic lines: the consistent slope
  γp₀/(c̄(1−c̄)) and the paper's γp₀/(1−c̄) (SPEC §4.6, continuum/relations.py);
- the J regression (a against X), its residuals, the free monotonic fit;
- front crossing times with their robust fits, and the mass-balance prediction;
- J under subsampling/rebinning.

Every function takes analysis results (arrays, dataclasses) and returns a matplotlib Figure;
nothing here computes physics beyond interpolation for display. Callers close the figures.
"""
from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from continuum.fields import Fields
from continuum.relations import GAMMA_AIR, isentropic_slope_consistent, isentropic_slope_paper

__all__ = ["spacetime_figure", "pressure_traces_figure", "loop_figure", "closure_figure",
           "fronts_figure", "stability_figure", "continuum_figure", "probe_pressure",
           "slice_fraction"]

SLICE_THICKNESS_M = 2.0e-3   # SPEC §1 capacitance probe


def _interp_weights(z_m, z0):
    """Index and weight of linear interpolation at z0 between bin centres (clamped)."""
    j = int(np.clip(np.searchsorted(z_m, z0) - 1, 0, z_m.size - 2))
    w = float(np.clip((z0 - z_m[j]) / (z_m[j + 1] - z_m[j]), 0.0, 1.0))
    return j, w


def probe_pressure(fields: Fields, z0: float) -> np.ndarray:
    """p(t) at depth z0, Pa, linearly interpolated between bin centres."""
    j, w = _interp_weights(fields.z_m, z0)
    return (1.0 - w) * fields.pressure_pa[:, j] + w * fields.pressure_pa[:, j + 1]


def slice_fraction(fields: Fields, z0: float, thickness_m: float = SLICE_THICKNESS_M):
    """c(t) averaged over the bins overlapping a slice of ``thickness_m`` centred at z0."""
    half = 0.5 * fields.bin_width_m
    lo, hi = z0 - 0.5 * thickness_m, z0 + 0.5 * thickness_m
    overlap = np.clip(np.minimum(fields.z_m + half, hi) - np.maximum(fields.z_m - half, lo),
                      0.0, None)
    if overlap.sum() == 0.0:
        j, _ = _interp_weights(fields.z_m, z0)
        return fields.particle_fraction[:, j]
    return fields.particle_fraction @ (overlap / overlap.sum())


def _mark_outlet(ax, fields: Fields):
    """Every opening of the outlet (solid) and every closing by the arch (dash-dot)."""
    opens, closes = fields.outlet_times_s()
    for t in opens:
        ax.axvline(t * 1e3, color="k", lw=1.0, ls="-")
    for t in closes:
        ax.axvline(t * 1e3, color="k", lw=1.0, ls="-.")


def _mark(ax, fields: Fields, probes=True):
    _mark_outlet(ax, fields)
    ax.axhline(fields.outlet_z_m * 1e3, color="k", lw=1.0, ls=":")
    if probes:
        for zp in fields.probe_z_m:
            ax.axhline(zp * 1e3, color="0.3", lw=0.6, ls="--")


def spacetime_figure(fields: Fields, fronts=None, max_columns: int = 1500) -> Figure:
    """Spatio-temporal diagrams of c, v and δp (time on x, z down on y)."""
    stride = max(1, int(math.ceil(fields.nt / max_columns)))
    t = fields.time_s[::stride] * 1e3
    z = fields.z_m * 1e3
    c = fields.particle_fraction[::stride]
    v = fields.grain_velocity_m_s[::stride]
    dp = fields.pressure_pa[::stride] - fields.p0_pa
    c_hi = float(np.percentile(c, 99.5))
    c_lo = float(np.percentile(c, 0.5))
    v_abs = float(np.percentile(np.abs(v), 99.5)) or 1e-9
    p_abs = float(np.percentile(np.abs(dp), 99.5)) or 1e-9
    panels = [(c.T, "particle fraction c", "viridis", c_lo, c_hi),
              (v.T, "grain velocity v\n(m/s, down > 0)", "RdBu_r", -v_abs, v_abs),
              (dp.T, "δp = p − p₀ (Pa)", "RdBu_r", -p_abs, p_abs)]
    before = fields.before_opening()
    if before.sum() >= 2:
        # c against each bin's own static packing: a DEM bed's frozen packing structure
        # (bin-to-bin stripes in c) hides the small flowing deficits; this shows them
        rel = c - np.median(fields.particle_fraction[before], axis=0)[None, :]
        r_abs = float(np.percentile(np.abs(rel), 99.5)) or 1e-9
        panels.insert(1, (rel.T, "c − c_static(z)", "PuOr", -r_abs, r_abs))
    fig = Figure(figsize=(11, 3 * len(panels)))
    axes = fig.subplots(len(panels), 1, sharex=True)
    fig.subplots_adjust(left=0.07, right=0.9, bottom=0.05, top=0.96, hspace=0.08)
    for ax, (data, label, cmap, lo, hi) in zip(axes, panels):
        # imshow of the (uniformly sampled) fields: one pixel per sample and bin, row 0 = top
        half_t = 0.5 * (t[1] - t[0]) if t.size > 1 else 0.5
        half_z = 0.5 * fields.bin_width_m * 1e3
        mesh = ax.imshow(data, aspect="auto", origin="upper", interpolation="nearest",
                         cmap=cmap, vmin=lo, vmax=hi,
                         extent=(t[0] - half_t, t[-1] + half_t, z[-1] + half_z, z[0] - half_z))
        fig.colorbar(mesh, ax=ax, label=label, pad=0.01, fraction=0.04, format="%.3g")
        _mark(ax, fields)
        if fronts is not None:
            for fit in fronts.decompaction:
                ax.plot(fit.time_s * 1e3, fit.z_m * 1e3, ".", color="orange", ms=2)
            for fit in fronts.blockage:
                ax.plot(fit.time_s * 1e3, fit.z_m * 1e3, ".", color="magenta", ms=2)
        ax.set_ylim(z.max() + 0.5 * fields.bin_width_m * 1e3, 0.0)   # z grows downward
        ax.set_ylabel("depth z (mm)")
    axes[0].set_title("spatio-temporal diagrams — solid: outlet opens; dash-dot: arch closes it;\n"
                      "dotted: top of the outlet cone; dashed: probes; orange/magenta: "
                      "decompaction/blockage crossings", fontsize=9)
    axes[-1].set_xlabel("time (ms)")
    return fig


def pressure_traces_figure(fields: Fields) -> Figure:
    """δp(t) at every probe height."""
    fig = Figure(figsize=(11, 3.8))
    ax = fig.subplots()
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.14, top=0.92)
    t = fields.time_s * 1e3
    for zp in fields.probe_z_m:
        ax.plot(t, probe_pressure(fields, zp) - fields.p0_pa, lw=1.0, label=f"z = {zp*1e3:.1f} mm")
    _mark_outlet(ax, fields)
    ax.axhline(0.0, color="0.5", lw=0.5)
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("δp = p − p₀ (Pa)")
    ax.set_title("pressure at the probes", fontsize=10)
    if fields.probe_z_m.size:
        ax.legend(fontsize=8, ncol=4)
    return fig


def loop_figure(fields: Fields) -> tuple[Figure, list]:
    """δp against δc at each probe, with both isentropic lines; returns (figure, rows).

    δc = c_slice − c_ref with c_ref the slice's median before the outlet opens (or its
    maximum if there is no such sample); each row holds the probe depth, c̄ (time mean of
    the slice) and the two slopes, Pa per unit c.
    """
    n = max(1, fields.probe_z_m.size)
    fig = Figure(figsize=(3.2 * n + 1, 3.6))
    axes = np.atleast_1d(fig.subplots(1, n))
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.16, top=0.9, wspace=0.35)
    before = fields.before_opening()
    rows = []
    for ax, zp in zip(axes, fields.probe_z_m):
        cs = slice_fraction(fields, zp)
        ref = float(np.median(cs[before])) if before.sum() > 0 else float(cs.max())
        dc = cs - ref
        dp = probe_pressure(fields, zp) - fields.p0_pa
        c_bar = float(np.mean(cs))
        s_cons = float(isentropic_slope_consistent(c_bar, fields.p0_pa, GAMMA_AIR))
        s_pap = float(isentropic_slope_paper(c_bar, fields.p0_pa, GAMMA_AIR))
        ax.plot(dc, dp, lw=0.6, color="C0")
        span = np.array([min(dc.min(), -1e-4), max(dc.max(), 1e-4)])
        ax.plot(span, s_cons * span, "r-", lw=1, label="γp₀/(c̄(1−c̄))")
        ax.plot(span, s_pap * span, "g--", lw=1, label="γp₀/(1−c̄) (paper)")
        lim = 1.2 * max(np.abs(dp).max(), 1.0)
        ax.set_ylim(-lim, lim)
        ax.set_title(f"z = {zp*1e3:.1f} mm", fontsize=9)
        ax.set_xlabel("δc")
        ax.xaxis.set_major_locator(MaxNLocator(3))
        rows.append({"probe_z_m": float(zp), "c_mean": c_bar, "slope_consistent_pa": s_cons,
                     "slope_paper_pa": s_pap})
    axes[0].set_ylabel("δp (Pa)")
    axes[0].legend(fontsize=7)
    return fig, rows


def closure_figure(closure, max_points: int = 20000, seed: int = 0) -> Figure:
    """a vs X with the J line; residuals; free monotone φ(c_max − c) vs J (c_max − c)."""
    fig = Figure(figsize=(13, 4))
    ax1, ax2, ax3 = fig.subplots(1, 3)
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.14, top=0.92, wspace=0.28)
    X, a = closure.regressor_m_s2, closure.acceleration_m_s2
    idx = np.arange(X.size)
    if X.size > max_points:
        idx = np.random.default_rng(seed).choice(X.size, max_points, replace=False)
    ax1.plot(X[idx], a[idx], ",", color="C0", alpha=0.5)
    xs = np.array([min(0.0, X.min()), X.max()])
    ax1.plot(xs, closure.j_closure * xs, "r-",
             label=f"J = {closure.j_closure:.4g} [{closure.j_ci[0]:.4g}, {closure.j_ci[1]:.4g}]")
    ax1.set_xlabel("X = (c_max − c)(g − ∂p/∂z/(ρc))  (m/s²)")
    ax1.set_ylabel("a = ∂v/∂t + v∂v/∂z  (m/s²)")
    ax1.set_title(f"J regression, R² = {closure.r2:.3f}", fontsize=10)
    ax1.legend(fontsize=8)
    ax2.plot(X[idx], closure.residual_m_s2[idx], ",", color="C1", alpha=0.5)
    ax2.axhline(0.0, color="k", lw=0.6)
    ax2.set_xlabel("X (m/s²)")
    ax2.set_ylabel("a − J X (m/s²)")
    ax2.set_title("residuals", fontsize=10)
    d, phi = closure.isotonic_deficit, closure.isotonic_phi
    step = max(1, d.size // 5000)
    ax3.plot(d[::step], phi[::step], "-", color="C2", label="free monotone φ (isotonic)")
    ax3.plot(d, closure.j_closure * d, "r--", label="J (c_max − c)")
    ax3.set_xlabel("c_max − c")
    ax3.set_ylabel("φ (a / forcing)")
    ax3.set_title(f"monotone closure, R² = {closure.r2_isotonic:.3f}", fontsize=10)
    ax3.legend(fontsize=8)
    return fig


def fronts_figure(fronts, fields: Fields) -> Figure:
    """Crossing times z(t) with the Theil–Sen lines; mass-balance predictions per bin."""
    fig = Figure(figsize=(12, 4))
    ax1, ax2 = fig.subplots(1, 2)
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.14, top=0.92, wspace=0.22)
    for fits, color, name in ((fronts.decompaction, "orange", "decompaction"),
                              (fronts.blockage, "magenta", "blockage")):
        for fit in fits:
            ax1.plot(fit.time_s * 1e3, fit.z_m * 1e3, "o", ms=3, color=color)
            tt = np.linspace(fit.time_s.min(), fit.time_s.max(), 2)
            ax1.plot(tt * 1e3, (fit.intercept_m + fit.velocity_m_s * tt) * 1e3, "-", color=color,
                     label=f"{name} #{fit.cycle}: {fit.speed_m_s:.3g} m/s "
                           f"[{fit.speed_ci_m_s[0]:.3g}, {fit.speed_ci_m_s[1]:.3g}]")
    ax1.set_ylim(fields.z_m.max() * 1e3 + 0.5, 0.0)
    ax1.set_xlabel("time (ms)")
    ax1.set_ylabel("depth z (mm)")
    ax1.set_title("front crossings and robust (Theil–Sen) fits", fontsize=10)
    ax1.legend(fontsize=7)
    for mb in fronts.mass_balance:
        ax2.plot(mb.z_m * 1e3, mb.predicted_speed_m_s, "o", ms=3,
                 label=f"v⁺c⁺/(c_max−c⁺), cycle {mb.cycle}: median {mb.median_m_s:.3g} m/s")
    for fit in fronts.blockage:
        ax2.axhline(fit.speed_m_s, color="magenta", lw=1, ls="--")
    if not fronts.mass_balance:
        ax2.text(0.5, 0.5, "no blockage front detected", ha="center", va="center",
                 transform=ax2.transAxes)
    ax2.set_xlabel("depth z (mm)")
    ax2.set_ylabel("|v_bf| (m/s)")
    ax2.set_title("mass-balance prediction (dashed: detected)", fontsize=10)
    if fronts.mass_balance:
        ax2.legend(fontsize=7)
    return fig


def stability_figure(rows) -> Figure:
    """J with its interval for each (time stride, bin factor)."""
    fig = Figure(figsize=(7, 3.5))
    ax = fig.subplots()
    fig.subplots_adjust(left=0.12, right=0.98, bottom=0.2, top=0.9)
    labels = []
    for k, row in enumerate(rows):
        J, (lo, hi) = row["j_closure"], row["j_ci"]
        if math.isfinite(J):
            ax.errorbar([k], [J], yerr=[[J - lo], [hi - J]], fmt="o", color="C0", capsize=3)
        labels.append(f"Δt×{row['stride']}\nh×{row['bin_factor']}")
    ax.set_xticks(range(len(rows)))
    ax.set_xticklabels(labels, fontsize=8)
    ax.set_ylabel("J")
    ax.set_title("J under subsampling (Δt) and rebinning (h)", fontsize=10)
    return fig


def continuum_figure(comparison) -> Figure:
    """Continuum (with the DEM's J, c_max, K) beside DEM: front speeds and amplification."""
    fig = Figure(figsize=(11, 3.8))
    ax1, ax2 = fig.subplots(1, 2)
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.14, top=0.92, wspace=0.22)
    res = comparison.bubble
    if res is not None:
        ax1.plot(res.time_s * 1e3, np.abs(res.front_velocity_m_s), "-", color="C0",
                 label="continuum |v_bf|(t)")
        ax2.plot(-res.front_z_m * 1e3, res.pressure_min_pa, "-", color="C0",
                 label="continuum A_p vs front rise")
    for name, val, color in (("DEM blockage", comparison.dem_blockage_speed_m_s, "magenta"),
                             ("DEM decompaction", comparison.dem_decompaction_speed_m_s,
                              "orange")):
        if val is not None and math.isfinite(val):
            ax1.axhline(val, color=color, ls="--", label=f"{name}: {val:.3g} m/s")
    ax1.set_xlabel("time (ms)")
    ax1.set_ylabel("front speed (m/s)")
    ax1.legend(fontsize=7)
    ax1.set_title("front speeds", fontsize=10)
    if comparison.dem_amplitude_z_m is not None and comparison.dem_amplitude_z_m.size:
        rise = (comparison.dem_amplitude_z_m.max() - comparison.dem_amplitude_z_m) * 1e3
        ax2.plot(rise, comparison.dem_amplitude_pa, "o", ms=3, color="k",
                 label="DEM min δp per bin vs height above the lowest bin")
    ax2.set_xlabel("rise (mm)")
    ax2.set_ylabel("A_p = min δp (Pa)")
    ax2.legend(fontsize=7)
    ax2.set_title("amplification of the pressure dip", fontsize=10)
    return fig
