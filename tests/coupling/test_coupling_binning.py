"""Exact sphere-volume binning (coupling/binning.py): conservation and analytic cap volumes."""
import math

import numpy as np
import pytest

from coupling.binning import (bin_particles, bin_particles_and_faces, bin_particles_general,
                              cap_volume, face_fluxes,
                              linear_hat_binning_numpy, split_to_particles,
                              split_to_particles_general)


def _beads(n, length, seed=1, r_lo=75e-6, r_hi=100e-6):
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 3))
    x[:, 0] = rng.uniform(-1e-3, 1e-3, n)
    x[:, 2] = rng.uniform(r_hi, length - r_hi, n)
    v = rng.normal(0.0, 0.1, (n, 3))
    r = rng.uniform(r_lo, r_hi, n)
    return x, v, r


def _run(x, v, r, z_top, h, nb):
    slot = np.empty(len(r), dtype=np.intp)
    lower = np.empty(len(r))
    vol, mom = bin_particles(x, v, r, z_top, h, nb, slot, lower)
    return vol, mom, slot, lower


def test_total_volume_conserved_to_round_off():
    length, h = 0.01, 0.5e-3
    x, v, r = _beads(5000, length)
    vol, mom, _, _ = _run(x, v, r, length, h, 20)
    exact = np.sum(4.0 / 3.0 * np.pi * r ** 3)
    assert abs(vol.sum() - exact) / exact < 1e-13
    assert abs(mom.sum() - np.sum(4.0 / 3.0 * np.pi * r ** 3 * -v[:, 2])) < 1e-12 * exact


def test_sphere_straddling_a_face_matches_cap_volumes():
    h, r = 0.5e-3, 0.1e-3
    # centre 0.03 mm below the face at depth 0.5 mm (z_top = 1 mm, so z = 0.47 mm)
    x = np.array([[0.0, 0.0, 1e-3 - 0.53e-3]])
    v = np.array([[0.0, 0.0, -2.0]])                 # moving down at 2 m/s
    vol, mom, _, _ = _run(x, v, np.array([r]), 1e-3, h, 2)
    t_above = r - 0.03e-3                            # cap height above the face
    cap = math.pi * t_above ** 2 * (3 * r - t_above) / 3
    total = 4 / 3 * math.pi * r ** 3
    assert vol[0] == pytest.approx(cap, rel=1e-12)
    assert vol[1] == pytest.approx(total - cap, rel=1e-12)
    assert mom[1] == pytest.approx(2.0 * (total - cap), rel=1e-12)   # downward positive


def test_cap_volume_limits():
    r = 1.0
    assert cap_volume(0.0, r) == 0.0
    assert cap_volume(2.0, r) == pytest.approx(4 / 3 * math.pi)
    assert cap_volume(1.0, r) == pytest.approx(2 / 3 * math.pi)


def test_parts_outside_the_column_are_dropped():
    h, r = 0.5e-3, 0.1e-3
    x = np.array([[0, 0, 1e-3 + 0.05e-3], [0, 0, 5e-3], [0, 0, -4e-3]])  # straddles top; far above; far below
    vol, _, _, _ = _run(x, np.zeros((3, 3)), np.full(3, r), 1e-3, h, 2)
    t_in = r - 0.05e-3
    assert vol.sum() == pytest.approx(math.pi * t_in ** 2 * (3 * r - t_in) / 3, rel=1e-12)


def test_fast_kernel_agrees_with_general_kernel():
    length, h = 0.01, 0.4e-3
    x, v, r = _beads(3000, length, seed=4)
    x[:50, 2] = np.linspace(-3e-4, length + 3e-4, 50)      # some beads crossing the ends
    vol, mom, slot, lower = _run(x, v, r, length, h, 25)
    vol_g, mom_g = bin_particles_general(x, v, r, length, h, 25)
    np.testing.assert_allclose(vol, vol_g, rtol=1e-12, atol=1e-25)
    np.testing.assert_allclose(mom, mom_g, rtol=1e-10, atol=1e-24)
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=25), rng.normal(size=25)
    out_a, out_b, ga, gb = (np.empty(len(r)) for _ in range(4))
    split_to_particles(slot, lower, r, a, b, out_a, out_b)
    split_to_particles_general(x, r, length, h, a, b, ga, gb)
    np.testing.assert_allclose(out_a, ga, rtol=1e-9, atol=1e-22)
    np.testing.assert_allclose(out_b, gb, rtol=1e-9, atol=1e-22)


def test_split_is_the_transpose_of_the_binning():
    """Σ_i A_i = Σ_j a_j (Σ_i V_ij): what the force split relies on."""
    length, h = 0.01, 0.5e-3
    x, v, r = _beads(4000, length, seed=7)
    vol, _, slot, lower = _run(x, v, r, length, h, 20)
    a = np.linspace(1.0, 2.0, 20)
    out_a, out_b = np.empty(len(r)), np.empty(len(r))
    split_to_particles(slot, lower, r, a, a, out_a, out_b)
    assert out_a.sum() == pytest.approx(np.dot(a, vol), rel=1e-13)


def test_exact_binning_is_smoother_than_a_centre_count():
    """A bead sliding across a face changes c continuously (no jump of a whole bead)."""
    h, r = 0.5e-3, 87.5e-6
    depths = np.linspace(0.3e-3, 0.7e-3, 81)
    x = np.zeros((len(depths), 3))
    x[:, 2] = 2e-3 - depths
    first = []
    for k in range(len(depths)):
        vol, _, _, _ = _run(x[k:k + 1], np.zeros((1, 3)), np.array([r]), 2e-3, h, 4)
        first.append(vol[0])
    jumps = np.abs(np.diff(first)) / (4 / 3 * math.pi * r ** 3)
    assert jumps.max() < 0.05            # ≤ 5 % of a bead per 5 µm step; a centre count jumps by 1


def test_linear_hat_baseline_conserves_volume_inside():
    length, h = 0.01, 0.5e-3
    x, v, r = _beads(2000, length, seed=3)
    x[:, 2] = np.clip(x[:, 2], h, length - h)
    vol, _ = linear_hat_binning_numpy(x, v, r, length, h, 20)
    assert vol.sum() == pytest.approx(np.sum(4 / 3 * np.pi * r ** 3), rel=1e-12)


def test_face_fluxes_are_the_rate_of_change_of_bin_volumes():
    """Σ π(r² − s²) v through each face: bins' grain volumes change by the flux differences."""
    length, h, nb = 0.005, 0.5e-3, 10
    x, v, r = _beads(3000, length, seed=9)
    x[:40, 2] = np.linspace(-2e-4, length + 2e-4, 40)
    vol0, _, slot, lower = _run(x, v, r, length, h, nb)
    area, flux = face_fluxes(slot, lower, x, v, r, length, h, nb)
    both = bin_particles_and_faces(x, v, r, length, h, nb, slot.copy(), lower.copy())
    np.testing.assert_allclose(both[0], vol0, rtol=1e-13)
    np.testing.assert_allclose(both[2], area, rtol=1e-13)
    np.testing.assert_allclose(both[3], flux, rtol=1e-12, atol=1e-22)
    dt = 1e-8
    x2 = x.copy()
    x2[:, 2] += v[:, 2] * dt
    vol1, _, _, _ = _run(x2, v, r, length, h, nb)
    rate = (vol1 - vol0) / dt
    np.testing.assert_allclose(rate, -(flux[1:] - flux[:-1]), rtol=1e-4,
                               atol=1e-4 * np.abs(flux).max())


def test_bin_averages_of_the_binned_sums():
    """c = V/V_bin, v̄ = ΣVv/V (0 in an empty bin), face advection (1 − min(c_f, 0.95)) v_f
    (0 through a face no bead cuts), as the hook used to compute them with numpy."""
    from coupling.binning import bin_averages

    v_bin, area_tube = 2.0e-9, 7.0e-6
    vol = np.array([1.2e-9, 0.0, 1e-19, 0.9e-9])
    mom = np.array([2.4e-12, 0.0, 1e-22, -0.45e-12])
    area = np.array([0.0, 3.5e-6, 0.0, 7.0e-6, 1.0e-6])
    flux = np.array([0.0, 7.0e-9, 0.0, 1.4e-8, -1.0e-9])
    c, v, w = bin_averages(vol, mom, area, flux, v_bin, area_tube)
    np.testing.assert_array_equal(c, vol / v_bin)
    np.testing.assert_allclose(v, [2e-3, 0.0, 0.0, -0.5e-3], rtol=1e-15)   # ≤ 1e-9 V_bin: 0
    np.testing.assert_allclose(w, [0.0, 0.5 * 2e-3, 0.0, 0.05 * 2e-3, (1 - 1 / 7) * -1e-3],
                               rtol=1e-15)
