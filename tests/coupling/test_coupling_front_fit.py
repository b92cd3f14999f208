"""The decompaction-front fit of `granpipe verify` (coupling/verify.py), on synthetic arrivals;
and check 4's samples, read through the one fields reader.

A straight arrival line must stay one line (no break is invented from noise), and a bent one
(a front near the outlet, the slow growth of a screened column above it) must be split at its
bend with the outlet branch's speed recovered. Noise: 2 µs rms on arrival times, about half
a sample interval of the verify runs (4 steps ≈ 5 µs)."""
import numpy as np
import pytest

from coupling.verify import front_arrival_regimes, front_speed_from_displacements

DEPTHS = np.arange(3.25e-3, 17.0e-3, 0.5e-3)      # the 15–85 % range of a 20 mm column


def test_a_straight_line_stays_one_line():
    rng = np.random.default_rng(1)
    speed = 15.0
    arrival = (20e-3 - DEPTHS) / speed + rng.normal(0.0, 2e-6, DEPTHS.size)
    out = front_arrival_regimes(DEPTHS, arrival)
    assert out["two_regimes"] is False
    assert out["front_m_s"] == pytest.approx(speed, rel=0.03)


def test_a_bent_curve_is_split_at_its_bend():
    rng = np.random.default_rng(2)
    fast, slow, d_break = 14.0, 4.0, 9.5e-3
    height = 20e-3 - DEPTHS                           # above the cone
    t_break = (20e-3 - d_break) / fast
    arrival = np.where(DEPTHS >= d_break, height / fast,
                       t_break + (d_break - DEPTHS) / slow) + rng.normal(0.0, 2e-6, DEPTHS.size)
    out = front_arrival_regimes(DEPTHS, arrival)
    assert out["two_regimes"] is True
    assert out["front_m_s"] == pytest.approx(fast, rel=0.05)
    assert out["upper_branch_m_s"] == pytest.approx(slow, rel=0.05)
    assert abs(out["break_depth_m"] - d_break) <= 0.5e-3
    assert out["single_line_m_s"] < 0.8 * fast         # what one line over the range reports


def test_a_travelling_front_is_timed_from_the_displacements():
    """Mean displacements of a front moving up at 12 m/s, each depth starting to move as
    g (t − t_arrival)²/2 after it passes (free fall), with noise: the threshold fit gives its speed."""
    rng = np.random.default_rng(3)
    speed, dt = 12.0, 5e-6
    depth = np.arange(0.25e-3, 20e-3, 0.5e-3)
    t = np.arange(-20, 400) * dt
    lag = np.clip(t[:, None] - (20e-3 - depth[None, :]) / speed, 0.0, None)
    disp = 0.5 * 9.81 * lag ** 2 + rng.normal(0.0, 5e-10, (t.size, depth.size))   # free fall
    v, detail = front_speed_from_displacements(t, disp, depth, 0.0)
    assert v == pytest.approx(speed, rel=0.03)
    reg = detail["regimes"]
    if reg["two_regimes"]:     # the 5 µs sampling steps the arrivals; no real bend may appear
        assert reg["upper_branch_m_s"] == pytest.approx(reg["front_m_s"], rel=0.1)


def test_isentropic_samples_read_the_run_through_load_fields(tmp_path):
    """check 4's samples come from the one fields reader (a run directory or its .npz)."""
    from continuum.fields import save_fields
    from coupling.verify import isentropic_samples
    from validation.synthetic import SyntheticParams, synthetic_fields

    f = synthetic_fields(SyntheticParams())
    save_fields(tmp_path, f)
    dc, dp, c_bar = isentropic_samples(tmp_path, 2e-3)
    i0 = int(np.searchsorted(f.time_s, f.outlet_open_time_s - 1e-12))
    sel = (f.time_s >= f.outlet_open_time_s) & (f.time_s <= f.outlet_open_time_s + 2e-3)
    inner = (f.z_m >= 0.15 * f.section_length_m) & (f.z_m <= 0.85 * f.section_length_m)
    np.testing.assert_array_equal(dc, (f.particle_fraction[sel][:, inner]
                                       - f.particle_fraction[i0, inner]).ravel())
    np.testing.assert_array_equal(dp, (f.pressure_pa[sel][:, inner]
                                       - f.pressure_pa[i0, inner]).ravel())
    assert c_bar == pytest.approx(float(np.mean(f.particle_fraction[i0, inner])))
    same = isentropic_samples(tmp_path / "fields.npz", 2e-3)
    np.testing.assert_array_equal(same[0], dc)
