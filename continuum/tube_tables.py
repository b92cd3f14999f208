"""The comparison of the full-tube model with the experiment (SPEC §2): a fixed set of runs
(:data:`COMPARISON_CASES`), one flat row each (:func:`comparison_row`), and the Markdown tables
that ``granpipe continuum tube --compare`` writes.
"""
from __future__ import annotations

import math

import numpy as np

from continuum.tube import TubeResult

__all__ = ["COMPARISON_CASES", "comparison_row", "observations_table", "cycle_table", "cases_table"]

# ------------------------------------------------------------------------------------------
# Comparison with the experiment (SPEC §2): a fixed set of runs, one row each
# ------------------------------------------------------------------------------------------
# (name, sweep, changes to the base TubeParams). Nothing here is fitted: the base is SPEC's
# defaults (J = 450, Carman–Kozeny K, c_max = 0.63) with a 1.5 mm aperture and the air outlet
# law (ℓ_o = δ, orifice area (δ/2R)², no restart threshold); each sweep moves one parameter.
# ℓ_m (mobility_length_m), ℓ_o, the orifice area and the restart threshold are not from SPEC
# or DEM; their runs are labelled. The "beverloo" cases are the pressure-blind outlet.
COMPARISON_CASES = (
    ("base", "aperture", {}),
    ("aperture_1.25mm", "aperture", {"outlet_aperture_m": 1.25e-3}),
    ("aperture_2.0mm", "aperture", {"outlet_aperture_m": 2.0e-3}),
    ("aperture_2.5mm", "aperture", {"outlet_aperture_m": 2.5e-3}),
    ("J_100", "J", {"mobility_prefactor": 100.0}),
    ("J_1000", "J", {"mobility_prefactor": 1000.0}),
    ("K_x0.1", "K", {"permeability_scale": 0.1}),
    ("K_x10", "K", {"permeability_scale": 10.0}),
    ("ell_o_0.5delta", "outlet_length", {"outlet_pressure_length_m": 0.75e-3}),
    ("ell_o_2delta", "outlet_length", {"outlet_pressure_length_m": 3.0e-3}),
    ("orifice_area_0.05", "orifice_area", {"outlet_area_fraction": 0.05}),
    ("orifice_area_0.01", "orifice_area", {"outlet_area_fraction": 0.01}),
    ("J_100_K_x10_aperture_1.25mm", "phase_locked",
     {"mobility_prefactor": 100.0, "permeability_scale": 10.0, "outlet_aperture_m": 1.25e-3}),
    ("restart_0.5", "hysteresis", {"outlet_restart_g_ratio": 0.5}),
    ("restart_1.1", "hysteresis", {"outlet_restart_g_ratio": 1.1}),
    ("restart_1.15", "hysteresis", {"outlet_restart_g_ratio": 1.15}),
    ("restart_2.0", "hysteresis", {"outlet_restart_g_ratio": 2.0}),
    ("lm_20mm", "mobility_length", {"mobility_length_m": 20e-3}),
    ("forced_0.25s", "forcing", {"forcing_amplitude_m_s": 0.01, "forcing_period_s": 0.25}),
    ("beverloo", "outlet_law", {"outlet_law": "beverloo"}),
    ("beverloo_lm_20mm", "outlet_law", {"outlet_law": "beverloo", "mobility_length_m": 20e-3}),
    ("dz_4mm", "grid", {"cell_size_m": 4e-3}),
    ("dz_1mm", "grid", {"cell_size_m": 1e-3}),
    # the self-excited wave train: a wide aperture, so the
    # outlet does not cap the flux, and K scaled ×0.1 (NAMED: not Carman–Kozeny's value),
    # so the air cannot drain across a flowing band. Real K at the same aperture for contrast.
    ("aperture_3.0mm", "aperture_wide", {"outlet_aperture_m": 3.0e-3}),
    ("waves_K_x0.1_aperture_3mm", "wave_train",
     {"permeability_scale": 0.1, "outlet_aperture_m": 3.0e-3}),
    ("waves_K_x0.3_aperture_3mm", "wave_train",
     {"permeability_scale": 0.3, "outlet_aperture_m": 3.0e-3}),
    ("waves_K_x0.1_aperture_2mm", "wave_train",
     {"permeability_scale": 0.1, "outlet_aperture_m": 2.0e-3}),
    ("waves_K_x0.1_aperture_3mm_lm_20mm", "wave_train",
     {"permeability_scale": 0.1, "outlet_aperture_m": 3.0e-3, "mobility_length_m": 20e-3}),
    ("waves_K_x0.1_aperture_3mm_dz_4mm", "wave_train_grid",
     {"permeability_scale": 0.1, "outlet_aperture_m": 3.0e-3, "cell_size_m": 4e-3}),
    ("waves_K_x0.1_aperture_3mm_dz_1mm", "wave_train_grid",
     {"permeability_scale": 0.1, "outlet_aperture_m": 3.0e-3, "cell_size_m": 1e-3}),
    # the whole-tube cycle (found in the J × K × δ × ℓ_m scans, `--scan`): a lower J than the
    # paper's 450 (J is SPEC's adjustable parameter, to come from DEM), K ×0.1 (NAMED
    # scaling), ℓ_m = 20 mm (NAMED), a wide aperture. One band per period, tube static between.
    ("cycle_J60_K_x0.1_lm20_3mm", "cycle",
     {"mobility_prefactor": 60.0, "permeability_scale": 0.1, "mobility_length_m": 20e-3,
      "outlet_aperture_m": 3.0e-3}),
    ("cycle_J60_K_x0.1_lm20_2.75mm", "cycle",
     {"mobility_prefactor": 60.0, "permeability_scale": 0.1, "mobility_length_m": 20e-3,
      "outlet_aperture_m": 2.75e-3}),
    ("cycle_J30_K_x0.2_lm20_3mm", "cycle",
     {"mobility_prefactor": 30.0, "permeability_scale": 0.2, "mobility_length_m": 20e-3,
      "outlet_aperture_m": 3.0e-3}),
    ("cycle_J60_K_x0.1_lm0_3mm", "cycle_variant",
     {"mobility_prefactor": 60.0, "permeability_scale": 0.1, "outlet_aperture_m": 3.0e-3}),
    ("cycle_J60_K_x1_lm20_3mm", "cycle_variant",
     {"mobility_prefactor": 60.0, "mobility_length_m": 20e-3, "outlet_aperture_m": 3.0e-3}),
    # persistence: the same case run 10× longer (30 s at the default 3 s) and analysed over
    # its last tenth (after ≈ 3 (L/2)²/D at K ×0.1); keys starting with "_" are run options
    ("cycle_J60_K_x0.1_lm20_3mm_late", "cycle_late",
     {"mobility_prefactor": 60.0, "permeability_scale": 0.1, "mobility_length_m": 20e-3,
      "outlet_aperture_m": 3.0e-3, "_duration_factor": 10.0, "_analyse_last_fraction": 0.1}),
    ("cycle_J60_K_x0.1_lm20_3mm_dz_4mm", "cycle_grid",
     {"mobility_prefactor": 60.0, "permeability_scale": 0.1, "mobility_length_m": 20e-3,
      "outlet_aperture_m": 3.0e-3, "cell_size_m": 4e-3}),
    ("cycle_J60_K_x0.1_lm20_3mm_dz_1mm", "cycle_grid",
     {"mobility_prefactor": 60.0, "permeability_scale": 0.1, "mobility_length_m": 20e-3,
      "outlet_aperture_m": 3.0e-3, "cell_size_m": 1e-3}),
)


def _tf_at(analysis: dict, z_m: float) -> float:
    prof = analysis["flowing_time_profile"]
    z = np.asarray(prof["z_m"])
    tf = np.asarray(prof["flowing_time_s"], dtype=float)
    ok = np.isfinite(tf)
    return float(np.interp(z_m, z[ok], tf[ok])) if ok.sum() >= 2 else float("nan")


def comparison_row(name: str, sweep: str, result: TubeResult, analysis: dict) -> dict:
    """One flat row of the comparison table (SI units)."""
    prm = result.params
    ph = analysis["per_height"]
    return {
        "case": name, "sweep": sweep,
        "J": prm.mobility_prefactor, "K_scale": prm.permeability_scale,
        "mobility_length_m": prm.mobility_length_m, "aperture_m": prm.outlet_aperture_m,
        "cell_size_m": prm.dz_m, "forcing_amplitude_m_s": prm.forcing_amplitude_m_s,
        "outlet_law": prm.outlet_law, "orifice_length_m": prm.orifice_length_m,
        "orifice_area_fraction": prm.orifice_area_fraction,
        "outlet_restart_g_ratio": prm.outlet_restart_g_ratio,
        "outlet_throttle": analysis["outlet_throttle"],
        "outlet_blockages": analysis["outlet_blockages"],
        "outlet_blocked_time_s": analysis["outlet_blocked_time_s"],
        "outlet_mean_blockage_s": (analysis["outlet_blocked_time_s"] / analysis["outlet_blockages"]
                                   if analysis["outlet_blockages"] else 0.0),
        "outlet_longest_blockage_s": analysis["outlet_longest_blockage_s"],
        "outlet_blocked_at_end": analysis["outlet_blocked_at_end"],
        "outlet_g_ratio_min": analysis["outlet_g_ratio_min"],
        "outlet_g_ratio_max": analysis["outlet_g_ratio_max"],
        "air_gradient_over_weight_max": analysis["air_gradient_over_weight_max"],
        "air_gradient_over_weight_p99": analysis["air_gradient_over_weight_p99"],
        "air_gradient_over_weight_exceeded_fraction": analysis["air_gradient_over_weight_exceeded_fraction"],
        "outlet_stop_depression_pa": analysis["outlet_stop_depression_pa"],
        "orifice_relaxation_time_s": analysis["orifice_relaxation_time_s"],
        "bottom_pressure_mean_pa": analysis["bottom_pressure_mean_pa"],
        "bottom_pressure_std_pa": analysis["bottom_pressure_std_pa"],
        "pressure_diffusivity_m2_s": analysis["pressure_diffusivity_m2_s"],
        "q_outlet_max_m_s": prm.q_outlet_max_m_s, "q_mean_m_s": analysis["q_mean_m_s"],
        "c_mean": analysis["c_mean"], "deficit_max": analysis["deficit_max_late"],
        "deficit_max_at_c_probe": analysis["deficit_max_at_c_probe"],
        "oscillates": analysis["oscillates"],
        "phase_locked_probes": analysis["phase_locked_probes"],
        "tube_flowing_swing": analysis["tube_flowing_swing"],
        "stop_and_go": analysis["stop_and_go_at_mid_heights"],
        "fronts_span_tube": analysis["fronts_span_tube"],
        "flowing_fraction_450mm": ph["450mm"]["flowing_fraction"],
        "first_front_speed_m_s": analysis["first_front"]["speed_m_s"],
        "decompaction_front_speed_m_s": analysis["decompaction_front_speed_m_s"],
        "blockage_front_speed_m_s": analysis["blockage_front_speed_m_s"],
        "period_s": analysis["period_s"],
        "pressure_period_s": analysis["pressure_period_s"],
        "band_onset_speed_m_s": analysis["band_onset_speed_m_s"],
        "band_stop_speed_m_s": analysis["band_stop_speed_m_s"],
        "Tf_250mm_s": _tf_at(analysis, 0.25), "Tf_600mm_s": _tf_at(analysis, 0.60),
        "Tf_over_T_200mm": (ph["200mm"]["flowing_time_s"] / ph["200mm"]["period_s"]
                            if ph["200mm"]["n_flow_episodes"] else float("nan")),
        "dp_first_wave_200mm_pa": analysis["first_front"]["pressure_min_pa"]["200mm"],
        "dp_first_wave_950mm_pa": analysis["first_front"]["pressure_min_pa"]["950mm"],
        "dp_drop_200mm_pa": ph["200mm"]["pressure_drop_pa"],
        "dp_drop_950mm_pa": ph["950mm"]["pressure_drop_pa"],
        "dp_overshoot_200mm_pa": ph["200mm"]["pressure_overshoot_pa"],
        "dp_mean_max_abs_pa": max(abs(ph[k]["pressure_mean_pa"]) for k in ph),
        "air_inlet_ratio": analysis["air_inlet_ratio"],
        "darcy_flux_top_mean_m_s": analysis["darcy_flux_top_mean_m_s"],
        "mean_grain_speed_m_s": analysis["mean_grain_speed_m_s"],
        "mean_speed_while_flowing_m_s": analysis["mean_speed_while_flowing_m_s"],
        "Tf_200mm_s": ph["200mm"]["flowing_time_s"], "Tf_700mm_s": ph["700mm"]["flowing_time_s"],
        "diffusion_length_m": analysis["diffusion_length_m"],
        "half_length_m": analysis["half_length_m"],
        "dp_dc_slope_pa": analysis["dp_dc_slope_pa"],
        "dp_dc_slope_first_wave_pa": analysis["dp_dc_slope_first_wave_pa"],
        "onset_event_lag_speed_m_s": analysis["onset_event_lag_speed_m_s"],
        "stop_event_lag_speed_m_s": analysis["stop_event_lag_speed_m_s"],
        "isentropic_slope_consistent_pa": analysis["isentropic_slope_consistent_pa"],
        "isentropic_slope_paper_pa": analysis["isentropic_slope_paper_pa"],
        "wall_time_s": result.wall_time_s, "sim_time_s": float(result.time_s[-1]),
        "analysed_from_s": float(result.time_s[0] + analysis["transient_s"]),
    }


def _fmt(x, spec=".3g"):
    if isinstance(x, bool):
        return "yes" if x else "no"
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return format(x, spec)


def _linear_slope(x, y):
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2:
        return float("nan"), float("nan")
    k, b = np.polyfit(x[ok], y[ok], 1)
    return float(k), float(b)


def _wave_verdict(waves: list, wide) -> str:
    """The verdict of the wave-train row, from the measured rows (nothing hard-coded)."""
    periods = [r["pressure_period_s"] for r in waves if math.isfinite(r["pressure_period_s"])]
    speeds = [abs(r["band_stop_speed_m_s"]) for r in waves if math.isfinite(r["band_stop_speed_m_s"])]
    grows = sum(1 for r in waves if r["dp_drop_200mm_pa"] < r["dp_drop_950mm_pa"])
    whole = sum(1 for r in waves if r["oscillates"])
    k_scales = sorted({r["K_scale"] for r in waves})
    parts = [f"δp grows toward the top in {grows}/{len(waves)} runs"]
    if periods:
        parts.append(f"T = {_fmt(min(periods))}–{_fmt(max(periods))} s "
                     f"(experiment 0.25 s: {_fmt(0.25 / max(periods))}–{_fmt(0.25 / min(periods))}× longer)")
    parts.append("band stop fronts between adjacent probes "
                 + (f"{_fmt(min(speeds))}–{_fmt(max(speeds))} m/s" if speeds else "not resolved (—)"))
    parts.append(f"whole tube static between bands in {whole}/{len(waves)} runs (swing test)")
    parts.append("only with K scaled ×" + ", ×".join(_fmt(k) for k in k_scales)
                 + " (named: not Carman–Kozeny)")
    if wide is not None:
        parts.append(f"at Carman–Kozeny K the same aperture flows {_fmt(wide['flowing_fraction_450mm'])} "
                     "of the time at 450 mm")
    return ("partly: " if grows and periods else "no: ") + "; ".join(parts)


# Long by design: one table row per SPEC §2 observation, each a few lines of its own arithmetic.
def observations_table(rows: list) -> str:
    """The Markdown table beside SPEC §2's observations, computed from the case rows."""
    by = {r["case"]: r for r in rows}
    base = by.get("base", rows[0])
    osc = [r["case"] for r in rows if r["oscillates"]]
    stopgo = [r["case"] for r in rows if r["stop_and_go"]]
    ap = [r for r in rows if r["sweep"] == "aperture"]
    ap20 = [r for r in rows if r["sweep"] == "aperture_lm20" or r["case"] == "lm_20mm"]
    outlet_rows = [r for r in rows if r["sweep"] in ("aperture", "outlet_length", "orifice_area",
                                                     "hysteresis") and r["outlet_law"] == "air"]
    def _spread(sel):
        speeds = [abs(r["first_front_speed_m_s"]) for r in sel if math.isfinite(r["first_front_speed_m_s"])]
        return (max(speeds) - min(speeds)) / min(speeds) if len(speeds) >= 2 else float("nan")

    lines = ["| SPEC §2 observation | experiment | model (this run set) | reproduced? |",
             "|---|---|---|---|"]

    def add(obs, exp, model, verdict):
        cells = [str(x).replace("|", "\\|") for x in (obs, exp, model, verdict)]
        lines.append("| " + " | ".join(cells) + " |")

    locked = [r["case"] for r in rows if r["phase_locked_probes"] and not r["oscillates"]]
    add("intermittent compact flow arises by itself", "yes, q̄ = 0.01–0.08 m/s",
        f"whole-tube stop-and-go in: {', '.join(osc) or 'no case'}; cell-scale stop-and-go "
        f"phase-locked between the probes (flowing fraction of the tube constant) in: "
        f"{', '.join(locked) or 'no case'}; stop-and-go at 450/700 mm "
        f"in: {', '.join(stopgo) or 'no case'}; base flowing fraction at 450 mm "
        f"{_fmt(base['flowing_fraction_450mm'])}",
        ("no" if not osc else
         "yes, transiently (first seconds; see the cycle table's persistence row)"
         if any(r["sweep"] == "cycle_late" and not r["oscillates"] for r in rows) else "yes"))
    add("outlet blocks and restarts by itself (ticking hourglass: air depression at the orifice)",
        "blockage starts at the outlet",
        "air law, outlet stops / time blocked / q̄/q_B: " + "; ".join(
            f"{r['case']} {r['outlet_blockages']} / {_fmt(r['outlet_blocked_time_s'])} s / "
            f"{_fmt(r['outlet_throttle'], '.3f')}" for r in outlet_rows)
        + f"; bottom-cell ⟨δp⟩ {_fmt(base['bottom_pressure_mean_pa'])} ± "
        f"{_fmt(base['bottom_pressure_std_pa'])} Pa vs stopping depression "
        f"{_fmt(base['outlet_stop_depression_pa'])} Pa (base)",
        "no: the outlet throttles (q̄ < q_B) but its stops are flickers of mean length "
        + ", ".join(f"{_fmt(1e3 * r['outlet_mean_blockage_s'])}" for r in outlet_rows
                    if r["outlet_mean_blockage_s"] < 0.01)
        + f" ms (whole-tube blockage needs ≳ L/|v_bf| ≈ 30 ms; the bottom cell refills through "
        f"the orifice in τ = {_fmt(1e3 * base['orifice_relaxation_time_s'])} ms, base)"
        + ("; blocked for good (never restarts) in " + ", ".join(
            r["case"] for r in outlet_rows if r["outlet_mean_blockage_s"] >= 0.01)
           if any(r["outlet_mean_blockage_s"] >= 0.01 for r in outlet_rows) else ""))
    add("deficit below c_max", "≤ 0.02–0.03",
        f"max c_max − c after the transient {_fmt(base['deficit_max'])} (base)",
        "yes" if base["deficit_max"] <= 0.03 else "no")
    add("decompaction front |v_df| ≈ 11 m/s, independent of q̄", "11 m/s",
        "first front: " + ", ".join(f"{r['case']} {_fmt(abs(r['first_front_speed_m_s']))}" for r in ap)
        + "; ℓ_m = 20 mm: " + ", ".join(f"{_fmt(abs(r['first_front_speed_m_s']))}" for r in ap20)
        + " m/s", f"speed: only with ℓ_m = 20 mm (named, not from SPEC); q̄-independence: no, "
        f"{_fmt(_spread(ap))} relative change (ℓ_m = 0) over q̄ "
        f"{_fmt(min(r['q_mean_m_s'] for r in ap))}–{_fmt(max(r['q_mean_m_s'] for r in ap))} m/s")
    add("blockage front |v_bf| = 20–60 m/s, linear in q̄", "20–60 m/s",
        "whole-tube blockage fronts (coherent stops 950→200 mm): " + ", ".join(
            f"{r['case']} {_fmt(abs(r['blockage_front_speed_m_s']))}" for r in ap + ap20)
        + " m/s (— = none); wave train (stop events between adjacent probes): " + ", ".join(
            f"{r['case']} {_fmt(abs(r['band_stop_speed_m_s']))} (q̄ {_fmt(r['q_mean_m_s'])})"
            for r in rows if r["sweep"] == "wave_train") + " m/s",
        "no: no whole-tube blockage front in the aperture sweeps"
        if not any(math.isfinite(r["blockage_front_speed_m_s"]) for r in ap + ap20)
        else ("in range" if all(20.0 <= abs(r["blockage_front_speed_m_s"]) <= 60.0 for r in ap + ap20
                                if math.isfinite(r["blockage_front_speed_m_s"])) else "no (out of range)"))
    add("pressure drop up to ≈ 3000 Pa, growing toward the top", "≈ 3000 Pa at top",
        f"first wave {_fmt(base['dp_first_wave_950mm_pa'])} Pa at 950 mm → "
        f"{_fmt(base['dp_first_wave_200mm_pa'])} Pa at 200 mm; cycles (1st pct) "
        f"{_fmt(base['dp_drop_950mm_pa'])} → {_fmt(base['dp_drop_200mm_pa'])} Pa (base)",
        "growth toward top: " + ("yes" if base["dp_first_wave_200mm_pa"] < base["dp_first_wave_950mm_pa"] else "no")
        + "; size: " + ("yes" if base["dp_first_wave_200mm_pa"] < -1500 else "no (smaller)"))
    add("overshoot above p₀ after blockage", "yes, slow relaxation",
        f"99th pct of δp at 200 mm {_fmt(base['dp_overshoot_200mm_pa'])} Pa (base)",
        "partly" if base["dp_overshoot_200mm_pa"] > 20 else "no")
    add("time-averaged pressure within 25 Pa of p₀", "≤ 25 Pa",
        "max |⟨δp⟩| over probes: " + ", ".join(f"{r['case']} {_fmt(r['dp_mean_max_abs_pa'])}" for r in rows[:4]) + " Pa",
        "yes" if base["dp_mean_max_abs_pa"] <= 25 else "no")
    tf_ratio = (base["Tf_250mm_s"] / base["Tf_600mm_s"]
                if base["Tf_600mm_s"] and math.isfinite(base["Tf_600mm_s"]) else float("nan"))
    add("T_f ≈ 40 % shorter at 250 mm than at 600 mm", "ratio ≈ 0.6",
        f"T_f(250)/T_f(600) = {_fmt(tf_ratio)} (base)",
        "yes" if 0.5 <= tf_ratio <= 0.7 else "no")
    add("T_f grows with q̄, T falls with q̄ (T ≈ 0.25 s)", "T ≈ 0.25 s",
        "T at 450 mm: " + ", ".join(f"q̄={_fmt(r['q_mean_m_s'])}: {_fmt(r['period_s'])} s" for r in ap)
        + "; wave train T from the δp spectrum: " + ", ".join(
            f"q̄={_fmt(r['q_mean_m_s'])}: {_fmt(r['pressure_period_s'])} s"
            for r in rows if r["sweep"] == "wave_train"),
        "no intrinsic period" if not osc else "see values")
    add("near the top T_f ≈ 10 % of T", "0.1", f"T_f/T at 200 mm {_fmt(base['Tf_over_T_200mm'])} (base)",
        "yes" if 0.05 <= base["Tf_over_T_200mm"] <= 0.2 else "no")
    k, _ = _linear_slope([r["mean_grain_speed_m_s"] for r in rows],
                         [r["air_inlet_ratio"] * r["mean_grain_speed_m_s"] for r in rows])
    add("⟨Q_a/(πR²)⟩ against q̄/c̄ has slope 1 ± 0.02 (mean Darcy flux nil)", "1 ± 0.02",
        f"slope over all cases {_fmt(k, '.4f')}; per-case ratio "
        f"{_fmt(min(r['air_inlet_ratio'] for r in rows), '.3f')}–{_fmt(max(r['air_inlet_ratio'] for r in rows), '.3f')}",
        "yes" if abs(k - 1) <= 0.02 else "no")
    add("period against air diffusion over L/2", "√(D T) vs L/2",
        f"√(D T) = {_fmt(base['diffusion_length_m'])} m vs L/2 = {_fmt(base['half_length_m'])} m "
        f"(base, T at 450 mm = {_fmt(base['period_s'])} s); (L/2)²/D = "
        f"{_fmt(base['half_length_m'] ** 2 / base['pressure_diffusivity_m2_s'])} s with D = "
        f"{_fmt(base['pressure_diffusivity_m2_s'])} m²/s; experiment T ≈ 0.25 s gives √(D T) = "
        f"{_fmt(math.sqrt(base['pressure_diffusivity_m2_s'] * 0.25))} m",
        "— (no whole-tube period)" if not osc else "see values")
    for r in (r for r in rows if r["sweep"] == "wave_train" and math.isfinite(r["pressure_period_s"])):
        add(f"period against air diffusion over L/2, wave train {r['case']}", "√(D T) vs L/2",
            f"√(D T) = {_fmt(math.sqrt(r['pressure_diffusivity_m2_s'] * r['pressure_period_s']))} m "
            f"(D = {_fmt(r['pressure_diffusivity_m2_s'])} m²/s, T = {_fmt(r['pressure_period_s'])} s) "
            f"vs L/2 = {_fmt(r['half_length_m'])} m",
            "no (≪ L/2)" if math.sqrt(r["pressure_diffusivity_m2_s"] * r["pressure_period_s"])
            < 0.5 * r["half_length_m"] else "comparable")
    add("δp–δc loop around an isentropic line", "loop, slope γp₀/(1−c̄) drawn",
        f"fitted slope at 450 mm: developed flow {_fmt(base['dp_dc_slope_pa'])} Pa, first wave "
        f"{_fmt(base['dp_dc_slope_first_wave_pa'])} Pa; consistent γp₀/(c(1−c)) "
        f"{_fmt(base['isentropic_slope_consistent_pa'])} Pa, paper γp₀/(1−c̄) "
        f"{_fmt(base['isentropic_slope_paper_pa'])} Pa (base)",
        "first wave: " + ("yes" if 0.3 < base["dp_dc_slope_first_wave_pa"] / base["isentropic_slope_consistent_pa"] < 3 else "no")
        + "; developed flow: " + ("yes" if 0.3 < base["dp_dc_slope_pa"] / base["isentropic_slope_consistent_pa"] < 3 else "no"))
    # the three candidate mechanisms of a whole-tube cycle, each with its evidence
    hyst = sorted([r for r in rows if r["sweep"] == "hysteresis"], key=lambda r: r["outlet_restart_g_ratio"])
    if hyst:
        restarting = [r for r in hyst if not r["outlet_blocked_at_end"]]
        stuck = [r for r in hyst if r["outlet_blocked_at_end"]]
        add("(a) arch at the constriction as a hysteretic outlet: stops at g_eff ≤ 0, "
            "restarts at g_eff/g ≥ r (r = outlet_restart_g_ratio, not from SPEC)",
            "outlet blocked ≈ T − T_f ≈ 0.1–0.2 s, then restarts",
            "r → longest single stop / blocked at the end: " + "; ".join(
                f"{_fmt(r['outlet_restart_g_ratio'], '.3g')} → {_fmt(1e3 * r['outlet_longest_blockage_s'])} ms"
                f" / {_fmt(r['outlet_blocked_at_end'])}" for r in hyst)
            + f"; g_eff/g at the orifice while flowing {_fmt(base['outlet_g_ratio_min'])}–"
            f"{_fmt(base['outlet_g_ratio_max'])} (base)",
            "no: bimodal — the outlet either restarts within "
            + _fmt(1e3 * max([r["outlet_longest_blockage_s"] for r in restarting] or [float("nan")]))
            + " ms or never (" + (", ".join(f"r = {_fmt(r['outlet_restart_g_ratio'])}" for r in stuck) or "none")
            + "): once blocked, the static column's pressure relaxes monotonically to p₀, so "
            "g_eff/g → 1 and no slow restart clock exists")
    lm = by.get("lm_20mm")
    if lm is not None:
        add("(b) a closure with a flowing state (ℓ_m = 20 mm, not from SPEC): the whole "
            "column flows, then jams by the air (J closure decelerates where ∂p/∂z > ρcg)",
            "whole column flows, then a blockage front",
            f"flowing fraction at 450 mm {_fmt(lm['flowing_fraction_450mm'])}; swing "
            f"{_fmt(lm['tube_flowing_swing'])}; face-frames with ∂p/∂z > ρcg "
            f"{_fmt(100 * lm['air_gradient_over_weight_exceeded_fraction'])} % (99th pct of "
            f"(∂p/∂z)/(ρcg) {_fmt(lm['air_gradient_over_weight_p99'])}); q̄/q_B "
            f"{_fmt(lm['outlet_throttle'], '.3f')}",
            ("yes" if lm["oscillates"] else
             "no at J = " + _fmt(lm["J"]) + ", Carman–Kozeny K: the column flows continuously at "
             "the outlet's rate; the depression it builds (δp 1st pct "
             + _fmt(lm["dp_drop_200mm_pa"]) + " Pa at 200 mm) stays below the gradient that "
             "would stop it (see the cycle table for lower J and K)"))
    waves = [r for r in rows if r["sweep"] in ("wave_train", "wave_train_grid")]
    wide = by.get("aperture_3.0mm")
    if waves:
        add("(c) self-excited train of flowing bands from the outlet up (wide aperture, low K)",
            "one band per cycle, T ≈ 0.25 s, tube static between",
            "case: T (δp spectrum) / |v_bf| between adjacent probes / T_f/T at 200 mm / δp 1st pct 950→200 mm / "
            "swing: " + "; ".join(
                f"{r['case']}: {_fmt(r['pressure_period_s'])} s / "
                f"{_fmt(abs(r['band_stop_speed_m_s']))} m/s / {_fmt(r['Tf_over_T_200mm'])} / "
                f"{_fmt(r['dp_drop_950mm_pa'], '.0f')}→{_fmt(r['dp_drop_200mm_pa'], '.0f')} Pa / "
                f"{_fmt(r['tube_flowing_swing'])}" for r in waves)
            + (f"; real K at δ = 3 mm: flowing fraction at 450 mm {_fmt(wide['flowing_fraction_450mm'])}, "
               f"T {_fmt(wide['pressure_period_s'])} s" if wide is not None else ""),
            _wave_verdict(waves, wide))
    forced = by.get("forced_0.25s")
    if forced is not None:
        add("intermittency forced by periodic air injection/suction near the outlet", "yes",
            f"forced at 0.25 s: oscillates {_fmt(forced['oscillates'])}, T at 450 mm {_fmt(forced['period_s'])} s",
            "yes" if forced["oscillates"] else "no")
    return "\n".join(lines)


# Long by design: one table row per cycle observation, each a few lines of its own arithmetic.
def cycle_table(rows: list) -> str:
    """The Markdown table of the self-sustained whole-tube cycle (the "cycle" rows) beside
    SPEC §2's observations; empty string if the run set has no cycle rows.

    Every number is computed from the rows; the parameters that are not from SPEC (K scale,
    ℓ_m) and the J used are named in the first row.
    """
    cyc = [r for r in rows if r["sweep"] == "cycle"]
    if not cyc:
        return ""
    grid = sorted([r for r in rows if r["sweep"] in ("cycle", "cycle_grid")
                   and r["J"] == cyc[0]["J"] and r["K_scale"] == cyc[0]["K_scale"]
                   and r["mobility_length_m"] == cyc[0]["mobility_length_m"]
                   and r["aperture_m"] == cyc[0]["aperture_m"]], key=lambda r: -r["cell_size_m"])
    variants = [r for r in rows if r["sweep"] == "cycle_variant"]
    main = cyc[0]
    # the aperture series of the main (J, K, ℓ_m): q̄ dependence of the fronts and the period
    series = sorted([r for r in cyc if r["J"] == main["J"] and r["K_scale"] == main["K_scale"]
                     and r["mobility_length_m"] == main["mobility_length_m"]],
                    key=lambda r: r["q_mean_m_s"])
    lines = ["| SPEC §2 observation | experiment | model: whole-tube cycle | reproduced? |",
             "|---|---|---|---|"]

    def add(obs, exp, model, verdict):
        cells = [str(x).replace("|", "\\|") for x in (obs, exp, model, verdict)]
        lines.append("| " + " | ".join(cells) + " |")

    def name(r):
        return (f"J = {_fmt(r['J'])}, K ×{_fmt(r['K_scale'])}, ℓ_m = {_fmt(1e3 * r['mobility_length_m'])} mm, "
                f"δ = {_fmt(1e3 * r['aperture_m'])} mm, dz = {_fmt(1e3 * r['cell_size_m'])} mm")

    every = list({r["case"]: r for r in cyc + variants + grid}.values())
    osc = [r for r in every if r["oscillates"]]
    add("intermittent flow arises by itself (parameters)", "yes",
        "whole-tube cycle (swing test) in: " + "; ".join(
            f"{name(r)} (swing {_fmt(r['tube_flowing_swing'])})" for r in osc)
        + "; not in: " + ("; ".join(f"{name(r)} (swing {_fmt(r['tube_flowing_swing'])})"
                                   for r in every if not r["oscillates"]) or "—")
        + f". Outlet stops in {name(main)}: {main['outlet_blockages']} (the outlet keeps running; "
        f"the grains above it stop), face-frames with ∂p/∂z > ρcg "
        f"{_fmt(100 * main['air_gradient_over_weight_exceeded_fraction'])} %",
        "yes, with named parameters: K scaled ×" + _fmt(main["K_scale"]) + " (not Carman–Kozeny), ℓ_m = "
        + _fmt(1e3 * main["mobility_length_m"]) + " mm (not from SPEC), J = " + _fmt(main["J"])
        + " (SPEC's adjustable J; paper 450), δ = " + _fmt(1e3 * main["aperture_m"])
        + " mm circular-orifice equivalent (q_B = " + _fmt(main["q_outlet_max_m_s"]) + " m/s)")
    add("deficit below c_max", "≤ 0.02–0.03 (capacitance probe)",
        f"max c_max − c at the 450 mm probe slice {_fmt(main['deficit_max_at_c_probe'])}; anywhere "
        f"in the tube {_fmt(main['deficit_max'])}",
        "at the probe: " + ("yes" if main["deficit_max_at_c_probe"] <= 0.03 else "no")
        + "; anywhere: " + ("yes" if main["deficit_max"] <= 0.03 else "no"))
    vdf = [(r["q_mean_m_s"], abs(r["band_onset_speed_m_s"])) for r in series
           if math.isfinite(r["band_onset_speed_m_s"])]
    spread = ((max(v for _, v in vdf) - min(v for _, v in vdf)) / min(v for _, v in vdf)
              if len(vdf) >= 2 else float("nan"))
    add("decompaction front from the bottom up, |v_df| ≈ 11 m/s, independent of q̄", "11 m/s",
        "band onsets between adjacent probes: " + ", ".join(f"q̄ {_fmt(q)}: {_fmt(v)} m/s" for q, v in vdf)
        + f"; coherent 950→200 mm: {_fmt(abs(main['decompaction_front_speed_m_s']))} m/s",
        ("independent of q̄ (spread " + _fmt(spread, ".2g") + "; lags resolved to ≈ 3 % by the "
         "1 ms frames)" if math.isfinite(spread) and spread < 0.1 else "q̄ dependence " + _fmt(spread))
        + "; speed " + (_fmt(vdf[-1][1] / 11.0) + "× the experiment's" if vdf else "—"))
    vbf = [(r["q_mean_m_s"], abs(r["band_stop_speed_m_s"])) for r in series
           if math.isfinite(r["band_stop_speed_m_s"])]
    k, _ = _linear_slope([q for q, _ in vbf], [v for _, v in vbf])
    add("blockage front from the bottom up, |v_bf| = 20–60 m/s, growing linearly with q̄", "20–60 m/s",
        "band stops between adjacent probes: " + ", ".join(f"q̄ {_fmt(q)}: {_fmt(v)} m/s" for q, v in vbf)
        + f"; slope d|v_bf|/dq̄ = {_fmt(k)} s⁻¹·m/m",
        ("grows with q̄" if math.isfinite(k) and k > 0 else "does not grow with q̄")
        + "; " + ("in range" if vbf and all(20 <= v <= 60 for _, v in vbf) else "partly below 20 m/s"
                  if vbf and any(v < 20 for _, v in vbf) else "—"))
    add("grains move at a few 0.1 m/s", "few 0.1 m/s",
        f"mean speed while flowing at 450 mm {_fmt(main['mean_speed_while_flowing_m_s'])} m/s; "
        f"v̄ = q̄/c̄ = {_fmt(main['mean_grain_speed_m_s'])} m/s",
        "yes" if 0.05 <= main["mean_speed_while_flowing_m_s"] <= 1.0 else "no")
    add("pressure drops while grains flow, up to ≈ 3000 Pa near the top, growing upward", "≈ 3000 Pa",
        f"1st percentile of δp: {_fmt(main['dp_drop_950mm_pa'], '.0f')} Pa at 950 mm → "
        f"{_fmt(main['dp_drop_200mm_pa'], '.0f')} Pa at 200 mm",
        "growth: " + ("yes" if main["dp_drop_200mm_pa"] < main["dp_drop_950mm_pa"] else "no")
        + f"; size: {_fmt(main['dp_drop_200mm_pa'] / -3000.0)}× the experiment's")
    add("after blockage the pressure overshoots above p₀ and relaxes slowly", "yes",
        f"99th percentile of δp at 200 mm {_fmt(main['dp_overshoot_200mm_pa'], '.0f')} Pa",
        "yes" if main["dp_overshoot_200mm_pa"] > 100 else "no")
    add("time-averaged pressure within 25 Pa of p₀", "≤ 25 Pa",
        f"max |⟨δp⟩| over the probes {_fmt(main['dp_mean_max_abs_pa'], '.0f')} Pa",
        "yes" if main["dp_mean_max_abs_pa"] <= 25 else "no (mean depression)")
    ratio = main["Tf_250mm_s"] / main["Tf_600mm_s"] if main["Tf_600mm_s"] else float("nan")
    add("T_f ≈ 40 % shorter at 250 mm than at 600 mm", "T_f(250)/T_f(600) ≈ 0.6",
        f"T_f(250)/T_f(600) = {_fmt(ratio)}; T_f at 200/700 mm {_fmt(main['Tf_200mm_s'])}/"
        f"{_fmt(main['Tf_700mm_s'])} s",
        "shorter near the top: " + ("yes" if ratio < 1 else "no")
        + ("; size yes" if 0.5 <= ratio <= 0.7 else "; size no"))
    add("near the top T_f ≈ 10 % of T", "0.1", f"T_f/T at 200 mm {_fmt(main['Tf_over_T_200mm'])}",
        "yes" if 0.05 <= main["Tf_over_T_200mm"] <= 0.2 else "no (longer)")
    add("period T ≈ 0.25 s, falling with q̄", "T ≈ 0.25 s",
        "T (flow episodes at 450 mm / δp spectrum): " + ", ".join(
            f"q̄ {_fmt(r['q_mean_m_s'])}: {_fmt(r['period_s'])} / {_fmt(r['pressure_period_s'])} s"
            for r in series),
        f"T (δp spectrum) = {_fmt(main['pressure_period_s'] / 0.25)}× the experiment's; with q̄: "
        + ("falls" if len(series) >= 2 and series[-1]["pressure_period_s"] < series[0]["pressure_period_s"]
           else "grows (experiment: falls)"))
    T_main = main["pressure_period_s"]
    dl = math.sqrt(main["pressure_diffusivity_m2_s"] * T_main) if math.isfinite(T_main) else float("nan")
    add("period against air diffusion over L/2", "√(D T) vs L/2",
        f"√(D T) = {_fmt(dl)} m (D = {_fmt(main['pressure_diffusivity_m2_s'])} m²/s with K ×"
        f"{_fmt(main['K_scale'])}, T = {_fmt(T_main)} s) vs L/2 = {_fmt(main['half_length_m'])} m; "
        f"with Carman–Kozeny D ({_fmt(main['pressure_diffusivity_m2_s'] / main['K_scale'])} m²/s) "
        f"√(D T) would be {_fmt(math.sqrt(main['pressure_diffusivity_m2_s'] / main['K_scale'] * T_main))} m",
        "no (≪ L/2)" if dl < 0.3 * main["half_length_m"] else "comparable")
    add("mean Darcy flux nil: ⟨Q_a/(πR²)⟩ = q̄/c̄", "ratio 1 ± 0.02",
        f"⟨Q_a/(πR²)⟩/(q̄/c̄) = {_fmt(main['air_inlet_ratio'], '.4f')}",
        "yes" if abs(main["air_inlet_ratio"] - 1) <= 0.02 else "no")
    add("δp–δc loop around an isentropic line", "loop",
        f"fitted slope at 450 mm {_fmt(main['dp_dc_slope_pa'])} Pa; γp₀/(c(1−c)) "
        f"{_fmt(main['isentropic_slope_consistent_pa'])} Pa",
        "near the line" if 0.3 < main["dp_dc_slope_pa"] / main["isentropic_slope_consistent_pa"] < 3 else "off the line")
    for late in (r for r in rows if r["sweep"] == "cycle_late"):
        add("the cycle persists (statistically steady state)", "yes",
            f"{late['case']} (t = {_fmt(late['analysed_from_s'])}–{_fmt(late['sim_time_s'])} s) against "
            f"{main['case']} (first seconds): swing {_fmt(late['tube_flowing_swing'])} vs "
            f"{_fmt(main['tube_flowing_swing'])}, T (δp spectrum) {_fmt(late['pressure_period_s'])} vs "
            f"{_fmt(main['pressure_period_s'])} s, q̄ {_fmt(late['q_mean_m_s'])} vs {_fmt(main['q_mean_m_s'])} m/s, "
            f"max |⟨δp⟩| {_fmt(late['dp_mean_max_abs_pa'], '.0f')} vs {_fmt(main['dp_mean_max_abs_pa'], '.0f')} Pa, "
            f"c̄ {_fmt(late['c_mean'], '.4f')} vs {_fmt(main['c_mean'], '.4f')}; (L/2)²/D = "
            f"{_fmt(late['half_length_m'] ** 2 / late['pressure_diffusivity_m2_s'])} s",
            "yes" if late["oscillates"] else
            "no: a transient of the first seconds — as the mean depression relaxes (over ≈ (L/2)²/D) "
            "and the column decompacts, it becomes a train of several bands at once")
    if len(grid) >= 2:
        add("mesh: the cycle under dz refinement", "—",
            "; ".join(f"dz {_fmt(1e3 * r['cell_size_m'])} mm: T (δp spectrum) {_fmt(r['pressure_period_s'])} s, v_df "
                      f"{_fmt(abs(r['band_onset_speed_m_s']))}, v_bf {_fmt(abs(r['band_stop_speed_m_s']))} m/s, "
                      f"T_f/T(200) {_fmt(r['Tf_over_T_200mm'])}, oscillates {_fmt(r['oscillates'])}" for r in grid),
            "period change " + ", ".join(
                f"{_fmt(1e3 * a['cell_size_m'])}→{_fmt(1e3 * b['cell_size_m'])} mm "
                f"{_fmt(100 * (b['pressure_period_s'] / a['pressure_period_s'] - 1), '.2g')} %"
                for a, b in zip(grid[:-1], grid[1:])))
    return "\n".join(lines)


def cases_table(rows: list) -> str:
    """Markdown table of the case rows (the main numbers of each run)."""
    cols = [("case", "case", None), ("outlet", "outlet_law", None), ("J", "J", ".4g"),
            ("K×", "K_scale", ".3g"),
            ("ℓ_m mm", "mobility_length_m", None), ("δ mm", "aperture_m", None),
            ("ℓ_o mm", "orifice_length_m", None), ("A_o/πR²", "orifice_area_fraction", ".3g"),
            ("restart g/g", "outlet_restart_g_ratio", ".2g"),
            ("dz mm", "cell_size_m", None),
            ("q_B m/s", "q_outlet_max_m_s", ".3g"), ("q̄ m/s", "q_mean_m_s", ".3g"),
            ("q̄/q_B", "outlet_throttle", ".3f"), ("outlet stops", "outlet_blockages", None),
            ("outlet blocked s", "outlet_blocked_time_s", ".3g"),
            ("mean stop s", "outlet_mean_blockage_s", ".2g"),
            ("⟨δp⟩ bottom", "bottom_pressure_mean_pa", ".3g"),
            ("σ(δp) bottom", "bottom_pressure_std_pa", ".3g"),
            ("osc", "oscillates", None), ("phase-locked", "phase_locked_probes", None),
            ("swing", "tube_flowing_swing", ".2f"),
            ("flow frac 450", "flowing_fraction_450mm", ".2f"),
            ("v_df first", "first_front_speed_m_s", ".3g"),
            ("v_df cyc", "decompaction_front_speed_m_s", ".3g"),
            ("v_bf cyc", "blockage_front_speed_m_s", ".3g"), ("T s", "period_s", ".3g"),
            ("T(δp) s", "pressure_period_s", ".3g"),
            ("band v_df", "band_onset_speed_m_s", ".3g"), ("band v_bf", "band_stop_speed_m_s", ".3g"),
            ("longest stop s", "outlet_longest_blockage_s", ".3g"),
            ("blocked at end", "outlet_blocked_at_end", None),
            ("∂p/∂z>ρcg", "air_gradient_over_weight_exceeded_fraction", ".2%"),
            ("δp₁ 200", "dp_first_wave_200mm_pa", ".4g"), ("δp₁ 950", "dp_first_wave_950mm_pa", ".4g"),
            ("max abs ⟨δp⟩", "dp_mean_max_abs_pa", ".3g"), ("Q_a ratio", "air_inlet_ratio", ".4f"),
            ("wall s", "wall_time_s", ".3g")]
    head = "| " + " | ".join(c[0] for c in cols) + " |"
    sep = "|" + "---|" * len(cols)
    out = [head, sep]
    for r in rows:
        cells = []
        for _, key, spec in cols:
            val = r[key]
            if key in ("mobility_length_m", "aperture_m", "orifice_length_m", "cell_size_m"):
                cells.append(_fmt(val * 1e3, ".3g"))
            elif spec is None:
                cells.append(_fmt(val) if not isinstance(val, (str, int)) or isinstance(val, bool)
                             else str(val))
            else:
                cells.append(_fmt(val, spec))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)
