"""Analysis of a full-tube run (:mod:`continuum.tube`): the quantities the experiment measured
(SPEC §2) — flowing episodes per height, the cycle period, pressure and compaction swings, the
first decompaction front — as a JSON-ready dict (:func:`analyse_tube`).
"""
from __future__ import annotations

import numpy as np

from continuum import relations as rel
from continuum.fronts import first_above, fit_front
from continuum.tube import TubeResult

__all__ = ["analyse_tube", "PROBE_HEIGHTS_M", "C_PROBE_HEIGHT_M"]

# ------------------------------------------------------------------------------------------
# Analysis: the quantities the experiment measured (SPEC §2), from a recorded run
# ------------------------------------------------------------------------------------------
PROBE_HEIGHTS_M = (0.200, 0.450, 0.700, 0.950)   # pressure sensors below the hopper (SPEC §1)
C_PROBE_HEIGHT_M = 0.450                          # capacitance probe height (our choice)


def _episodes(flowing: np.ndarray, time_s: np.ndarray):
    """Onset and stop times of the True runs of a boolean series (interior runs only)."""
    f = flowing.astype(np.int8)
    d = np.diff(f)
    onsets = time_s[1:][d == 1]
    stops = time_s[1:][d == -1]
    return onsets, stops


def _matched_lag(events_low, events_high, max_lag_s):
    """Lags from each event at the lower height to the first event at the upper one."""
    lags = []
    for t in events_low:
        j = np.searchsorted(events_high, t)
        if j < events_high.size and events_high[j] - t <= max_lag_s:
            lags.append(events_high[j] - t)
    return np.asarray(lags)


def _spectral_period(time_s: np.ndarray, signal: np.ndarray) -> float:
    """Period (s) of the strongest peak of the power spectrum of a uniformly sampled signal.

    Frequencies below 2/span (fewer than two periods in the window) are excluded; the peak is
    refined by a parabola through the log power of its neighbours. NaN for a flat signal.
    """
    x = np.asarray(signal, dtype=float) - np.mean(signal)
    if x.size < 16 or not np.any(x):
        return float("nan")
    dt = float(time_s[1] - time_s[0])
    power = np.abs(np.fft.rfft(x * np.hanning(x.size))) ** 2
    freq = np.fft.rfftfreq(x.size, dt)
    ok = freq >= 2.0 / (x.size * dt)
    if ok.sum() < 3:
        return float("nan")
    idx = np.nonzero(ok)[0]
    k = int(idx[np.argmax(power[idx])])
    f = freq[k]
    if 0 < k < power.size - 1 and np.all(power[k - 1:k + 2] > 0):
        a, b, c3 = np.log(power[k - 1:k + 2])
        den = a - 2.0 * b + c3
        if den < 0:
            f = freq[k] + 0.5 * (a - c3) / den * (freq[1] - freq[0])
    return float(1.0 / f) if f > 0 else float("nan")


# Long by design: one flat JSON-ready dict, built section by section (first front, outlet, cycle, fronts, pressure).
def analyse_tube(result: TubeResult, transient_s: float | None = None,
                 flow_velocity_m_s: float = 1e-3, probe_heights_m=PROBE_HEIGHTS_M,
                 c_probe_height_m: float = C_PROBE_HEIGHT_M) -> dict:
    """Experiment-like measurements of a run (SPEC §2), as a JSON-ready dict.

    A height counts as flowing while its grain velocity exceeds ``flow_velocity_m_s``.
    Statistics of the cycle use t ≥ ``transient_s`` (default: a third of the run, at most
    1 s), which excludes the first decompaction wave from the opening of the outlet; that
    wave is measured separately ("first_front").

    Keys (SI): ``oscillates`` (bool: stop-and-go at mid heights, coherent lags between the
    outer probes, and a swing > 0.5 of the flowing fraction of the tube) and its evidence
    (``phase_locked_probes`` without the swing test, ``tube_flowing_swing``); ``q_mean_m_s`` (q̄ at the outlet),
    ``c_mean``; ``first_front`` (speed of the first decompaction front, m/s, negative =
    upward, from a fit of the highest flowing height against time between 0.1 L and 0.9 L,
    and the pressure minimum at each probe during it); ``decompaction_front_speed_m_s`` and
    ``blockage_front_speed_m_s`` (median speeds of cycle fronts between the 950 and 200 mm
    probes, NaN if < 3 matched events); ``period_s`` and ``flowing_time_s`` per height;
    ``pressure_drop_pa`` (1st percentile of δp per probe after the transient),
    ``pressure_overshoot_pa`` (99th percentile), ``pressure_mean_pa`` (time-averaged δp);
    ``darcy_flux_top_mean_m_s`` and ``darcy_flux_mean_over_tube_m_s`` (time-averaged Darcy
    flux relative to the grains), ``air_inlet_ratio`` = ⟨Q_a/(πR²)⟩ / (q̄/c̄) (SPEC §2: 1);
    ``diffusion_length_m`` √(D T) against ``half_length_m`` L/2.
    """
    prm = result.params
    t = result.time_s
    dur = t[-1] - t[0]
    if transient_s is None:
        transient_s = min(1.0, dur / 3.0)
    late = t >= t[0] + transient_s
    z = result.z_m
    L = prm.tube_length_m
    c = result.particle_fraction
    v = result.grain_velocity_m_s
    dp = result.pressure_pa - prm.p0_pa
    flowing = v > flow_velocity_m_s
    out: dict = {"transient_s": float(transient_s), "flow_velocity_m_s": flow_velocity_m_s}

    # first decompaction front (from the opening of the outlet)
    first = first_above(v, flow_velocity_m_s, axis=1)         # z ascending: the highest cell
    ztop = np.where(first >= 0, z[np.maximum(first, 0)], np.nan)
    ok = np.isfinite(ztop) & (ztop > 0.1 * L) & (ztop < 0.9 * L)
    # only the first upward sweep: until the front first reaches 0.1 L
    reached = np.nonzero(np.isfinite(ztop) & (ztop <= 0.1 * L))[0]
    if reached.size:
        ok &= np.arange(t.size) <= reached[0]
    fit = fit_front(ztop[ok], t[ok], robust=False) if ok.sum() >= 3 else None
    first_speed = fit.velocity_m_s if fit is not None else float("nan")
    t_first_end = t[reached[0]] if reached.size else t[-1]
    first_mask = t <= t_first_end + 0.05
    probe_idx = [int(np.clip(np.searchsorted(z, h), 0, z.size - 1)) for h in probe_heights_m]
    out["first_front"] = {
        "speed_m_s": first_speed,
        "arrival_at_top_s": float(t_first_end) if reached.size else float("nan"),
        "pressure_min_pa": {f"{h * 1e3:.0f}mm": float(dp[first_mask, k].min())
                            for h, k in zip(probe_heights_m, probe_idx)},
    }

    # outlet, mean state
    q_mean = float(result.q_outlet_m_s[late].mean()) if late.any() else float("nan")
    c_mean = float(c[late].mean()) if late.any() else float("nan")
    out["q_mean_m_s"] = q_mean
    # the outlet: blockages (q_out = 0) and the pressure drop across the orifice
    qo_late = result.q_outlet_m_s[late]
    out["outlet_blocked_fraction"] = float((qo_late <= 0.0).mean()) if late.any() else float("nan")
    out["outlet_blockages"] = int(result.info.get("outlet_blockages", 0))
    out["outlet_blocked_time_s"] = float(result.info.get("outlet_blocked_time_s", 0.0))
    out["outlet_throttle"] = q_mean / prm.q_outlet_max_m_s if prm.q_outlet_max_m_s > 0 else float("nan")
    out["outlet_stop_depression_pa"] = (prm.grain_density_kg_m3 * prm.c_max * prm.gravity_m_s2
                                        * prm.orifice_length_m)
    # relaxation time of the bottom cell's pressure through the orifice (Darcy leak to p_out):
    # τ = dz ℓ_eff (1 − c) η_a / (γ p₀ K), ℓ_eff = dz/2 + ℓ_o πR²/A_o (air law) or dz/2
    K_b = float(prm.permeability_at(np.array([prm.c_max]))[0])
    l_eff = 0.5 * prm.dz_m + (prm.orifice_length_m / prm.orifice_area_fraction
                              if prm.outlet_law == "air" else 0.0)
    out["orifice_relaxation_time_s"] = (prm.dz_m * l_eff * (1.0 - prm.c_max) * prm.air_viscosity_pa_s
                                        / (prm.gamma * prm.p0_pa * K_b))
    out["outlet_longest_blockage_s"] = float(result.info.get("outlet_longest_blockage_s", 0.0))
    out["outlet_blocked_at_end"] = bool(result.info.get("outlet_blocked_at_end", False))
    # g_eff/g at the orifice from the recorded frames (air law): the arch-hysteresis option
    # can only restart a blocked outlet if this reaches outlet_restart_g_ratio
    if prm.outlet_law == "air":
        r_or = prm.orifice_length_m / prm.orifice_area_fraction
        phi = r_or / (0.5 * prm.dz_m + r_or)
        g_ratio = 1.0 + phi * dp[:, -1] / (prm.grain_density_kg_m3 * c[:, -1] * prm.gravity_m_s2
                                           * prm.orifice_length_m)
        gl = g_ratio[late] if late.any() else g_ratio
        out["outlet_g_ratio_min"] = float(gl.min())
        out["outlet_g_ratio_max"] = float(gl.max())
    else:
        out["outlet_g_ratio_min"] = out["outlet_g_ratio_max"] = float("nan")
    # the air force against the weight in the column, (∂p/∂z)/(ρ c g) on interior faces: the
    # J closure decelerates grains only where it exceeds 1 (SPEC §4.10), so a blockage front
    # driven by air needs it
    cf = 0.5 * (c[:, 1:] + c[:, :-1])
    grad_ratio = np.diff(result.pressure_pa, axis=1) / prm.dz_m / (prm.grain_density_kg_m3 * cf
                                                                  * prm.gravity_m_s2)
    gr = grad_ratio[late] if late.any() else grad_ratio
    out["air_gradient_over_weight_max"] = float(gr.max())
    out["air_gradient_over_weight_p99"] = float(np.percentile(gr, 99))
    out["air_gradient_over_weight_exceeded_fraction"] = float((gr > 1.0).mean())
    dp_bottom = dp[late, -1] if late.any() else dp[:, -1]
    out["bottom_pressure_mean_pa"] = float(dp_bottom.mean())
    out["bottom_pressure_std_pa"] = float(dp_bottom.std())
    out["c_mean"] = c_mean
    out["q_outlet_max_m_s"] = prm.q_outlet_max_m_s
    out["deficit_max_late"] = float((prm.c_max - c[late]).max()) if late.any() else float("nan")
    # the same at the capacitance-probe slice (what the experiment measured, SPEC §1)
    k_probe = int(np.clip(np.searchsorted(z, c_probe_height_m), 0, z.size - 1))
    out["deficit_max_at_c_probe"] = (float((prm.c_max - c[late, k_probe]).max()) if late.any()
                                     else float("nan"))

    # per-height cycle statistics
    tl = t[late]
    span = tl[-1] - tl[0] if tl.size > 1 else float("nan")
    per_height = {}
    events = {}
    for h, k in zip(probe_heights_m, probe_idx):
        fl = flowing[late, k]
        on, off = _episodes(fl, tl)
        events[h] = (on, off)
        n_ep = max(on.size, off.size)
        frac = float(fl.mean()) if fl.size else float("nan")
        per_height[f"{h * 1e3:.0f}mm"] = {
            "z_m": float(z[k]),
            "flowing_fraction": frac,
            "n_flow_episodes": int(n_ep),
            "period_s": float(span / n_ep) if n_ep else float("nan"),
            "flowing_time_s": float(frac * span / n_ep) if n_ep else float("nan"),
            "pressure_drop_pa": float(np.percentile(dp[late, k], 1)),
            "pressure_overshoot_pa": float(np.percentile(dp[late, k], 99)),
            "pressure_mean_pa": float(dp[late, k].mean()),
            "pressure_std_pa": float(dp[late, k].std()),
        }
    out["per_height"] = per_height
    # flowing time against height along the whole tube (every 10th cell)
    kk = np.arange(0, z.size, max(1, z.size // 60))
    tf_z = []
    for k in kk:
        on, off = _episodes(flowing[late, k], tl)
        n_ep = max(on.size, off.size)
        tf_z.append(float(flowing[late, k].mean() * span / n_ep) if n_ep else float("nan"))
    out["flowing_time_profile"] = {"z_m": z[kk].tolist(), "flowing_time_s": tf_z}

    # fronts of the cycles: lag of events from the lowest to the highest probe
    h_lo, h_hi = max(probe_heights_m), min(probe_heights_m)
    dz_probe = h_lo - h_hi
    lag_on = _matched_lag(events[h_lo][0], events[h_hi][0], 0.3)
    lag_off = _matched_lag(events[h_lo][1], events[h_hi][1], 0.3)

    def _front(lags):
        # a front that spans the tube gives the same lag cycle after cycle; random stops
        # at the two heights give scattered lags (relative spread > 30 %)
        if lags.size < 3:
            return float("nan"), False
        med = float(np.median(lags))
        spread = float(np.median(np.abs(lags - med)))
        return (float(-dz_probe / med) if med > 0 else float("nan")), bool(med > 0 and spread < 0.3 * med)

    lag_speed_on, on_coherent = _front(lag_on)
    lag_speed_off, off_coherent = _front(lag_off)
    # a front speed is reported only for events that form whole-tube fronts; the raw lag
    # speeds (events matched between the probes whatever their coherence) are kept apart
    out["decompaction_front_speed_m_s"] = lag_speed_on if on_coherent else float("nan")
    out["blockage_front_speed_m_s"] = lag_speed_off if off_coherent else float("nan")
    out["onset_event_lag_speed_m_s"] = lag_speed_on
    out["stop_event_lag_speed_m_s"] = lag_speed_off
    out["n_matched_onsets"] = int(lag_on.size)
    out["n_matched_stops"] = int(lag_off.size)

    # does it oscillate? The flow must stop and restart at mid-tube heights, repeatedly,
    # with whole-tube fronts linking the lowest and highest probes, AND the tube as a whole
    # must go from mostly static to mostly flowing: the fraction of the column between the
    # outer probes that flows must swing (10th to 90th percentile over time) by more than a
    # half. Cell-scale stop-and-go can phase-lock between the probes (equal periods give a
    # constant lag that passes the coherence test) while that fraction stays constant.
    lo_k, hi_k = min(probe_idx), max(probe_idx)
    tube_flowing = flowing[late, lo_k:hi_k + 1].mean(axis=1) if late.any() else np.zeros(1)
    swing = float(np.percentile(tube_flowing, 90) - np.percentile(tube_flowing, 10))
    out["tube_flowing_fraction_p10"] = float(np.percentile(tube_flowing, 10))
    out["tube_flowing_fraction_p90"] = float(np.percentile(tube_flowing, 90))
    out["tube_flowing_swing"] = swing
    mid = [per_height[f"{h * 1e3:.0f}mm"] for h in probe_heights_m[1:3]]
    stop_go = all(m["n_flow_episodes"] >= 3 and 0.02 < m["flowing_fraction"] < 0.95 for m in mid)
    coherent = on_coherent and off_coherent
    out["phase_locked_probes"] = bool(stop_go and coherent)
    out["oscillates"] = bool(stop_go and coherent and swing > 0.5)
    out["stop_and_go_at_mid_heights"] = bool(stop_go)
    out["fronts_span_tube"] = bool(coherent)
    kc = int(np.clip(np.searchsorted(z, c_probe_height_m), 0, z.size - 1))
    T = per_height[f"{probe_heights_m[1] * 1e3:.0f}mm"]["period_s"]
    out["period_s"] = T
    # the period from the pressure signal (insensitive to cell-scale flicker of the flowing
    # test): the strongest peak of the δp power spectrum at the c-probe height, at least two
    # periods inside the analysed window
    out["pressure_period_s"] = _spectral_period(tl, dp[late, kc]) if late.sum() > 16 else float("nan")
    # speeds of flowing bands between ADJACENT probes (250 mm apart), events matched within
    # half a pressure period: when several bands are in the tube at once (T shorter than the
    # transit time) the 950 → 200 mm matching above pairs different bands
    Tp = out["pressure_period_s"]
    heights = sorted(probe_heights_m, reverse=True)                 # bottom first
    band = {"onset": [], "stop": []}
    if np.isfinite(Tp):
        for lo_h, hi_h in zip(heights[:-1], heights[1:]):
            for key, idx in (("onset", 0), ("stop", 1)):
                lags = _matched_lag(events[lo_h][idx], events[hi_h][idx], 0.5 * Tp)
                if lags.size >= 3 and np.median(lags) > 0:
                    band[key].append(-(lo_h - hi_h) / float(np.median(lags)))
    out["band_onset_speed_m_s"] = float(np.median(band["onset"])) if band["onset"] else float("nan")
    out["band_stop_speed_m_s"] = float(np.median(band["stop"])) if band["stop"] else float("nan")
    K_mean = float(prm.permeability_at(np.array([c_mean if np.isfinite(c_mean) else prm.c_max]))[0])
    D = float(rel.pressure_diffusivity(K_mean, c_mean, prm.p0_pa, prm.gamma, prm.air_viscosity_pa_s))
    out["pressure_diffusivity_m2_s"] = D
    out["diffusion_length_m"] = float(rel.diffusion_length(D, T)) if np.isfinite(T) else float("nan")
    out["half_length_m"] = 0.5 * L
    v_flow = v[late, kc][flowing[late, kc]]
    out["mean_speed_while_flowing_m_s"] = float(v_flow.mean()) if v_flow.size else float("nan")
    # air: Darcy flux relative to the grains, and the hopper inlet
    out["darcy_flux_top_mean_m_s"] = float(result.darcy_top_m_s[late].mean()) if late.any() else float("nan")
    out["darcy_flux_mean_over_tube_m_s"] = float(result.mean_darcy_flux_m_s.mean())
    vbar = q_mean / c_mean if c_mean > 0 else float("nan")
    out["mean_grain_speed_m_s"] = vbar
    qa = float(result.hopper_inlet_flux_m_s[late].mean()) if late.any() else float("nan")
    out["air_inlet_flux_mean_m_s"] = qa
    out["air_inlet_ratio"] = qa / vbar if vbar > 0 else float("nan")
    # δp–δc at the c-probe height (SPEC §2, §4.6): least-squares slope after the transient
    dc = c[late, kc] - c[late, kc].mean()
    dpp = dp[late, kc] - dp[late, kc].mean()
    out["c_probe_z_m"] = float(z[kc])
    out["dp_dc_slope_pa"] = float(np.polyfit(dc, dpp, 1)[0]) if dc.std() > 0 else float("nan")
    # the same during the first decompaction wave (from rest, so δ is relative to c_max, p₀)
    first = t <= t_first_end
    dc1 = c[first, kc] - prm.c_max
    out["dp_dc_slope_first_wave_pa"] = (float(np.polyfit(dc1, dp[first, kc], 1)[0])
                                        if dc1.std() > 0 else float("nan"))
    out["isentropic_slope_consistent_pa"] = float(rel.isentropic_slope_consistent(c_mean, prm.p0_pa, prm.gamma))
    out["isentropic_slope_paper_pa"] = float(rel.isentropic_slope_paper(c_mean, prm.p0_pa, prm.gamma))
    return out
