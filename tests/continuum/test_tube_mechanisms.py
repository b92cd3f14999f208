"""Candidate mechanisms of a whole-tube cycle in the full-tube model (continuum/tube.py, issue 7).

(a) the arch at the constriction as a hysteretic outlet (``outlet_restart_g_ratio``): its
    limit r → 0 is the plain air outlet, and its hold time is bimodal — a blocked outlet
    either restarts within milliseconds or never, because a blocked (static) column relaxes
    to p₀ and g_eff/g → 1;
(c) the J closure's own air-driven instability when the air cannot drain across a band (K
    scaled down) and the outlet does not cap the flux (wide aperture): at J = 450 a train of
    bands, at J = 60 (first seconds) the whole-tube cycle; periods and front speeds are
    properties of the model (same under dz refinement), the pressure drop grows toward the
    top, and both disappear at the Carman–Kozeny permeability.
Plus the spectral period estimator the analysis uses for it."""
import numpy as np
import pytest

from continuum.tube import TubeParams, run_tube
from continuum.tube_analysis import _spectral_period, analyse_tube


def test_spectral_period_recovers_a_noisy_periodic_signal():
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 2.0, 1e-3)
    # a non-sinusoidal pulse train (like the pressure dips of passing bands) plus noise
    signal = -np.exp(-((t % 0.037) / 0.004) ** 2) + 0.05 * rng.standard_normal(t.size)
    assert _spectral_period(t, signal) == pytest.approx(0.037, rel=0.01)
    assert np.isnan(_spectral_period(t, np.zeros_like(t)))


def test_restart_threshold_to_zero_gives_back_the_plain_air_outlet():
    base = run_tube(TubeParams(tube_length_m=0.4), 0.3, 2e-3)
    tiny = run_tube(TubeParams(tube_length_m=0.4, outlet_restart_g_ratio=1e-6), 0.3, 2e-3)
    small = run_tube(TubeParams(tube_length_m=0.4, outlet_restart_g_ratio=0.05), 0.3, 2e-3)
    assert base.info["outlet_blockages"] > 10                  # the plain outlet does stop
    # r → 0: a blocked outlet restarts as soon as g_eff > 0. Not bit for bit the plain law:
    # that one restarts whenever the orifice's flux law gives q > 0, which counts the
    # inflow's momentum, so on the rare steps where the inflow pushes a bed at g_eff ≤ 0 the
    # two differ, and an intermittent flow carries a difference on. The discharge agrees.
    assert tiny.grain_volume_out_m == pytest.approx(base.grain_volume_out_m, rel=0.005)
    assert abs(tiny.info["outlet_blockages"] - base.info["outlet_blockages"]) \
        <= 0.2 * base.info["outlet_blockages"]
    # a small threshold changes the discharged volume only slightly
    assert small.grain_volume_out_m == pytest.approx(base.grain_volume_out_m, rel=0.01)


def test_arch_hysteresis_holds_for_milliseconds_or_for_ever():
    L = 0.4
    low = run_tube(TubeParams(tube_length_m=L, outlet_restart_g_ratio=0.5), 0.4, 2e-3)
    a_low = analyse_tube(low)
    assert a_low["outlet_blockages"] > 10 and not a_low["outlet_blocked_at_end"]
    # every hold is far shorter than a blockage front needs to cross the tube (L/60 m/s)
    assert a_low["outlet_longest_blockage_s"] < 0.1 * L / 60.0
    high_params = TubeParams(tube_length_m=L, outlet_restart_g_ratio=1.5)
    high = run_tube(high_params, 0.4, 2e-3)
    a_high = analyse_tube(high)
    assert a_high["outlet_blockages"] == 1 and a_high["outlet_blocked_at_end"]
    # the blocked column relaxes to p₀ (pressure diffusion, L²/D ≈ 0.3 s), so g_eff/g → 1 < r
    assert np.abs(high.pressure_pa[-1] - high_params.p0_pa).max() < 1.0
    assert a_high["outlet_g_ratio_max"] < 1.5
    assert a_high["outlet_g_ratio_min"] == pytest.approx(1.0, abs=0.01)
    # and nowhere does the air hold the grains against their weight
    assert a_high["air_gradient_over_weight_exceeded_fraction"] == 0.0


def test_wave_train_at_low_permeability_has_a_mesh_independent_period():
    runs = {}
    for k_scale, dz in ((0.1, 4e-3), (0.1, 2e-3), (1.0, 4e-3)):
        prm = TubeParams(permeability_scale=k_scale, outlet_aperture_m=3e-3, cell_size_m=dz)
        runs[(k_scale, dz)] = analyse_tube(run_tube(prm, 1.0, 1e-3))
    periods = []
    for dz in (4e-3, 2e-3):
        a = runs[(0.1, dz)]
        ph = a["per_height"]
        assert a["stop_and_go_at_mid_heights"]
        # static most of the time: measured 0.22 (dz 4 mm), 0.33 (2 mm)
        assert ph["450mm"]["flowing_fraction"] < 0.4
        # the pressure drop grows toward the top and reaches kPa (SPEC §2: up to ≈ 3000 Pa);
        # measured at 950 mm −3.2 / −3.6 kPa, at 200 mm −8.1 / −6.0 kPa (dz 4 / 2 mm): bounds
        # at ≈ 80 % of the smaller magnitude (the dz dependence is ≈ 25 % at 200 mm)
        assert ph["200mm"]["pressure_drop_pa"] < ph["950mm"]["pressure_drop_pa"] < -2500.0
        assert ph["200mm"]["pressure_drop_pa"] < -5000.0
        periods.append(a["pressure_period_s"])
    # measured 41.1 ms (dz 4 mm) and 37.4 ms (2 mm) (42.9 / 41.2 before the upwind air
    # transport): a deterministic model, so the bound is the mesh dependence (≈ 10 %) with
    # room for round-off shifting a chaotic train (±20 % around 39 ms)
    assert 0.031 < periods[0] < 0.047
    assert periods[1] == pytest.approx(periods[0], rel=0.15)
    # with the Carman–Kozeny permeability the air drains across a band: no train, the
    # column flows most of the time (measured 0.90)
    assert runs[(1.0, 4e-3)]["per_height"]["450mm"]["flowing_fraction"] > 0.85


def test_whole_tube_cycle_at_lower_j_and_k_is_reproducible_under_mesh_refinement():
    # J = 60 (SPEC's adjustable J, below the paper's 450), K ×0.1 and ℓ_m = 20 mm (named
    # parameters), δ = 3 mm: the model produces the intermittent cycle by itself
    results, runs = {}, {}
    for dz in (4e-3, 2e-3):
        prm = TubeParams(mobility_prefactor=60.0, permeability_scale=0.1, mobility_length_m=0.02,
                         outlet_aperture_m=3e-3, cell_size_m=dz)
        runs[dz] = run_tube(prm, 2.0, 1e-3)
        results[dz] = analyse_tube(runs[dz])
    for dz, a in results.items():
        ph = a["per_height"]
        # the tube stops as a whole: swing measured 0.86 (dz 4 mm), 0.79 (2 mm)
        assert a["oscillates"] and a["tube_flowing_swing"] > 0.7
        # not an outlet trigger: the outlet runs (measured 0 blockages at both dz)
        assert a["outlet_blockages"] <= 3
        # flow starts at the bottom: both fronts run UP, the blockage front faster
        assert a["band_onset_speed_m_s"] < 0.0 and a["band_stop_speed_m_s"] < 0.0
        # measured onset −7.8 m/s, stop −20.8 / −18.5 m/s: the ratio is 2.4–2.7
        assert abs(a["band_stop_speed_m_s"]) > 2.0 * abs(a["band_onset_speed_m_s"])
        # pressure drop grows toward the top; flowing time shorter near the top (SPEC §2)
        drops = [ph[k]["pressure_drop_pa"] for k in ("950mm", "700mm", "450mm", "200mm")]
        assert all(b < a_ for a_, b in zip(drops[:-1], drops[1:]))
        tf = [ph[k]["flowing_time_s"] for k in ("950mm", "700mm", "450mm", "200mm")]
        assert all(b < a_ for a_, b in zip(tf[:-1], tf[1:]))
        # δp–δc follows the isentropic slope of air carried by the grains (SPEC §4.6)
        # measured 3.9 % and 4.3 % below (dz 4 / 2 mm): the fit over flowing and static samples
        assert a["dp_dc_slope_pa"] == pytest.approx(a["isentropic_slope_consistent_pa"], rel=0.06)
        # only transients move air relative to the grains (SPEC §2: slope 1 ± 0.02). One
        # window of ≈ 10 cycles moves by ±5 % with its start (a partial cycle: 1.01–1.10 at
        # 2 mm for starts 0.5–0.8 s), so the ratio is averaged over starts spanning two
        # periods (measured 2026-12: 2 mm 1.054, upwind air transport 1.045; 4 mm ≈ 0.99)
        ratios = [analyse_tube(runs[dz], transient_s=t0)["air_inlet_ratio"]
                  for t0 in (0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8)]
        assert np.mean(ratios) == pytest.approx(1.0, abs=0.06)
    # the limit of the mechanism: at the Carman–Kozeny permeability the air drains across a
    # band and the same column flows continuously (no cycle)
    drained = analyse_tube(run_tube(TubeParams(mobility_prefactor=60.0, mobility_length_m=0.02,
                                               outlet_aperture_m=3e-3, cell_size_m=4e-3), 2.0, 1e-3))
    assert not drained["oscillates"] and drained["tube_flowing_swing"] < 0.1
    assert drained["per_height"]["450mm"]["flowing_fraction"] > 0.9
    a4, a2 = results[4e-3], results[2e-3]
    # measured 148 ms (dz 4 mm) and 140 ms (2 mm); ±20 % as for the train above
    assert 0.11 < a2["pressure_period_s"] < 0.17
    assert a2["pressure_period_s"] == pytest.approx(a4["pressure_period_s"], rel=0.1)
    assert a2["band_onset_speed_m_s"] == pytest.approx(a4["band_onset_speed_m_s"], rel=0.1)
    assert a2["band_stop_speed_m_s"] == pytest.approx(a4["band_stop_speed_m_s"], rel=0.15)
