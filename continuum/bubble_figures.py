"""Figures of the paper's bubble model (SPEC §5): PNG (matplotlib Agg) with CSV beside.

- :func:`plot_profiles` — the three-panel figure: δp, c and v against height at the
  snapshot times (default 0, 9, 15, 21, 27 ms), in the lab frame (z down from the initial
  front, so the bubble is seen rising), the front marked on each profile.
- :func:`plot_front` — front speed |v_bf| against time and the pressure amplitude
  |A_p| = −min δp against the distance the front has risen, with the post-transient fit
  whose slope is ΔA_p/Δz.
- :func:`plot_isentrope` — δp against c − c_max along the bubble at each snapshot, with the
  consistent isentropic slope γp₀/(c(1−c)) and the paper's γp₀/(1−c̄) (SPEC §4.6).
- :func:`plot_sweep` — ΔA_p/Δz and |v_bf| against J and against K, one line per fixed
  value of the other parameters (c_max = 0.61 beside 0.63 when swept).

Every function writes its PNG and a CSV holding exactly the plotted data, atomically (temp
file in the same directory, then ``os.replace``), and returns the paths written. Plotting
is kept out of continuum/: these functions only read result objects.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from continuum.files import atomic_write  # noqa: E402

__all__ = ["plot_profiles", "plot_front", "plot_isentrope", "plot_sweep", "write_atomic"]


write_atomic = atomic_write   # the name bubble_cli imports


def _save_figure(fig, path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return write_atomic(path, buf.getvalue())


def _write_csv(path, header, rows) -> Path:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return write_atomic(path, buf.getvalue())


def plot_profiles(result, out_dir, stem="bubble_profiles") -> list:
    """Three panels (δp in Pa, c, v in m/s) against lab height z at each snapshot time.

    Parameters
    ----------
    result : continuum.bubble.BubbleResult
    out_dir : directory for ``<stem>.png`` and ``<stem>.csv`` (long format: time_s,
        quantity, xi_m, z_m, value; z_m = ξ + z_f(t), downward from the initial front).
    """
    out_dir = Path(out_dir)
    prm = result.params
    fig, axes = plt.subplots(1, 3, figsize=(12, 6), sharey=True)
    colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(result.snapshot_times_s)))
    rows = []
    span_top = None
    span_bottom = None
    for k, (t, zf) in enumerate(zip(result.snapshot_times_s, result.snapshot_front_z_m)):
        z_node = result.xi_node_m + zf
        z_cell = result.xi_cell_m + zf
        dp = result.pressure_pa[k] - prm.p0_pa
        c = result.particle_fraction[k]
        v = result.grain_velocity_m_s[k]
        label = f"{t * 1e3:.0f} ms"
        axes[0].plot(dp, z_node, color=colors[k], label=label)
        axes[1].plot(c, z_cell, color=colors[k])
        axes[2].plot(v, z_cell, color=colors[k])
        for ax in axes:
            ax.axhline(zf, color=colors[k], lw=0.6, ls=":")
        # plotted window: where anything differs from the far field, plus margin
        live = np.nonzero(np.abs(dp) > 1e-3 * max(np.max(np.abs(dp)), 1e-300))[0]
        if live.size:
            top, bottom = z_node[live[0]], z_node[live[-1]]
            span_top = top if span_top is None else min(span_top, top)
            span_bottom = bottom if span_bottom is None else max(span_bottom, bottom)
        rows += [(t, "delta_p_pa", x, z, val) for x, z, val in zip(result.xi_node_m, z_node, dp)]
        rows += [(t, "particle_fraction", x, z, val)
                 for x, z, val in zip(result.xi_cell_m, z_cell, c)]
        rows += [(t, "grain_velocity_m_s", x, z, val)
                 for x, z, val in zip(result.xi_cell_m, z_cell, v)]
    axes[0].set_xlabel("δp = p − p₀ (Pa)")
    axes[1].set_xlabel("particle fraction c")
    axes[2].set_xlabel("grain velocity v (m/s, downward +)")
    axes[0].set_ylabel("z (m, downward; 0 = initial front)")
    if span_top is not None:
        margin = 0.05 * (span_bottom - span_top)
        axes[0].set_ylim(span_bottom + margin, span_top - margin)
    else:
        axes[0].invert_yaxis()
    axes[0].legend(title="t", loc="lower left")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"Rising bubble, lab frame: J = {prm.J:g}, K = {prm.permeability_m2:.3g} m², "
                 f"c_max = {prm.c_max:g} (dotted: blockage front)")
    fig.tight_layout()
    png = _save_figure(fig, out_dir / f"{stem}.png")
    csv_path = _write_csv(out_dir / f"{stem}.csv", ("time_s", "quantity", "xi_m", "z_m", "value"),
                          rows)
    return [png, csv_path]


def plot_front(result, out_dir, stem="bubble_front") -> list:
    """|v_bf| against time and |A_p| against distance risen, with the ΔA_p/Δz fit line."""
    out_dir = Path(out_dir)
    prm = result.params
    t = result.time_s
    dist = result.distance_series_m
    amp = -result.pressure_min_pa
    speed = np.abs(result.front_velocity_m_s)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 4.8))
    ax0.plot(t * 1e3, speed, color="C0")
    ax0.set_xlabel("t (ms)")
    ax0.set_ylabel("|v_bf| (m/s)")
    ax0.grid(alpha=0.3)
    ax1.plot(dist, amp, color="C1", label="|A_p| = −min δp")
    mask = t >= prm.transient_s
    if np.count_nonzero(mask) >= 2 and np.isfinite(result.amplification_pa_per_m):
        s0 = dist[mask][0]
        a0 = np.interp(s0, dist[mask], amp[mask]) if prm.amplification_definition != "fit" \
            else np.polyval(np.polyfit(dist[mask] - s0, amp[mask], 1), 0.0)
        s_line = np.array([s0, dist[-1]])
        ax1.plot(s_line, a0 + result.amplification_pa_per_m * (s_line - s0), "k--",
                 label=f"ΔA_p/Δz = {result.amplification_pa_per_m:.3g} Pa/m "
                       f"({prm.amplification_definition}, t ≥ {prm.transient_s * 1e3:g} ms)")
    ax1.set_xlabel("distance the front has risen (m)")
    ax1.set_ylabel("|A_p| (Pa)")
    ax1.set_ylim(bottom=0.0)
    ax1.legend(loc="best")
    ax1.grid(alpha=0.3)
    fig.tight_layout()
    png = _save_figure(fig, out_dir / f"{stem}.png")
    rows = zip(t, result.front_z_m, result.front_velocity_m_s, dist, result.pressure_min_pa)
    csv_path = _write_csv(out_dir / f"{stem}.csv",
                          ("time_s", "front_z_m", "front_velocity_m_s", "distance_m",
                           "pressure_min_pa"), rows)
    return [png, csv_path]


def plot_isentrope(result, out_dir, stem="bubble_isentrope") -> list:
    """δp against c − c_max along the bubble, with both isentropic slopes of SPEC §4.6."""
    from continuum import relations

    out_dir = Path(out_dir)
    prm = result.params
    nf = prm.n_cells_above
    fig, ax = plt.subplots(figsize=(6.5, 5))
    colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(result.snapshot_times_s)))
    rows = []
    lo = 0.0
    for k, t in enumerate(result.snapshot_times_s):
        c = result.particle_fraction[k, :nf]
        p_cell = 0.5 * (result.pressure_pa[k, :nf] + result.pressure_pa[k, 1:nf + 1])
        dc = c - prm.c_max
        dp = p_cell - prm.p0_pa
        ax.plot(dc, dp, ".", ms=2, color=colors[k], label=f"{t * 1e3:.0f} ms")
        lo = min(lo, float(np.min(dc)))
        rows += [(t, x, y) for x, y in zip(dc, dp)]
    c_mean = prm.c_max - 0.5 * prm.deficit_amplitude
    dcs = np.array([lo, 0.0])
    ax.plot(dcs, relations.isentropic_slope_consistent(c_mean, prm.p0_pa, prm.gamma) * dcs,
            "k-", lw=1, label="γp₀/(c(1−c)) (consistent)")
    ax.plot(dcs, relations.isentropic_slope_paper(c_mean, prm.p0_pa, prm.gamma) * dcs,
            "k--", lw=1, label="γp₀/(1−c̄) (paper's line)")
    ax.set_xlabel("c − c_max")
    ax.set_ylabel("δp (Pa)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    png = _save_figure(fig, out_dir / f"{stem}.png")
    csv_path = _write_csv(out_dir / f"{stem}.csv", ("time_s", "c_minus_c_max", "delta_p_pa"),
                          rows)
    return [png, csv_path]


def _line_label(line) -> str:
    parts = []
    for key, val in line.fixed.items():
        parts.append(f"K = {val:.3g} m²" if key == "K" else f"{key} = {val:g}")
    return ", ".join(parts)


def plot_sweep(sweep, out_dir, stem="bubble_sweep") -> list:
    """ΔA_p/Δz and |v_bf| (final) against each swept axis; one PNG + CSV per axis.

    Grids with many lines per axis plot every line (one colour per fixed value).
    """
    out_dir = Path(out_dir)
    written = []
    for axis in ("J", "K", "c_max"):
        lines = [ln for ln in sweep.lines if ln.axis == axis]
        if not lines:
            continue
        scale, unit = (1e12, " (×1e-12 m²)") if axis == "K" else (1.0, "")
        fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 4.8))
        rows = []
        for ln in lines:
            x = np.asarray(ln.values) * scale
            amp = ln.column("amplification_pa_per_m")
            speed = ln.column("front_speed_final_m_s")
            label = _line_label(ln)
            ax0.plot(x, amp, "o-", ms=3, label=label)
            ax1.plot(x, speed, "o-", ms=3, label=label)
            for zc in ln.amplification_zero_crossings:
                ax0.axvline(zc * scale, color="0.6", lw=0.6, ls=":")
            fixed = [ln.fixed.get(k, np.nan) for k in ("J", "K", "c_max")]
            for xv, s in zip(ln.values, ln.summaries):
                point = dict(zip(("J", "K", "c_max"), fixed))
                point[axis] = xv
                rows.append((axis, point["J"], point["K"], point["c_max"],
                             s["amplification_pa_per_m"], s["front_speed_final_m_s"],
                             s["front_speed_mean_m_s"], s["velocity_ratio"],
                             s["pressure_ratio"], s["deficit_ratio"], s["distance_m"]))
        ax0.axhline(0.0, color="k", lw=0.8)
        # symmetric log: at small J the front hardly moves and |ΔA_p/Δz| is 30× the rest
        ax0.set_yscale("symlog", linthresh=100.0)
        ax0.set_xlabel(f"{axis}{unit}")
        ax0.set_ylabel("ΔA_p/Δz (Pa/m, symlog; dotted: sign changes)")
        ax1.set_xlabel(f"{axis}{unit}")
        ax1.set_ylabel("|v_bf| at the end (m/s)")
        for ax in (ax0, ax1):
            ax.grid(alpha=0.3)
        if len(lines) <= 12:
            ax1.legend(fontsize=6, loc="best", ncol=2 if len(lines) > 4 else 1)
        fig.tight_layout()
        written.append(_save_figure(fig, out_dir / f"{stem}_{axis}.png"))
        written.append(_write_csv(
            out_dir / f"{stem}_{axis}.csv",
            ("axis", "J", "K_m2", "c_max", "amplification_pa_per_m", "front_speed_final_m_s",
             "front_speed_mean_m_s", "velocity_ratio", "pressure_ratio", "deficit_ratio",
             "distance_m"), rows))
    return written
