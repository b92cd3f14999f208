"""Implicit compressible Darcy air (coupling/air.py) against analytic solutions (SPEC §4)."""
import numpy as np
import pytest

from continuum.relations import pressure_diffusivity, isentropic_slope_consistent
from coupling.air import AirColumn
from coupling.params import AirParams

P0 = 1.0e5


def _params(**kw):
    base = dict(permeability="fixed", permeability_m2=1e-11, bin_width_m=0.25e-3)
    base.update(kw)
    return AirParams(**base)


def test_pressure_bump_diffuses_with_D():
    """Small Gaussian bump, static packing: variance grows as σ0² + 2 D t, D = γ p K/((1−c) η)."""
    params = _params()
    n, c = 400, 0.6
    h = params.bin_width_m
    z = (np.arange(n) + 0.5) * h
    length, sigma0 = n * h, 8 * h
    bump = 20.0 * np.exp(-(z - length / 2) ** 2 / (2 * sigma0 ** 2))
    col = AirColumn(params, n, np.full(n, c), P0 + bump)
    d_expected = pressure_diffusivity(1e-11, c, P0)
    t_end = 3 * sigma0 ** 2 / (2 * d_expected)        # variance grows fourfold
    steps = 400
    for _ in range(steps):
        col.step(t_end / steps, np.full(n, c), np.zeros(n))
    w = col.pressure_pa - P0
    var = np.sum(w * (z - length / 2) ** 2) / np.sum(w)
    d_fit = (var - np.sum(bump * (z - length / 2) ** 2) / np.sum(bump)) / (2 * t_end)
    assert d_fit == pytest.approx(d_expected, rel=0.02)


def test_steady_isothermal_permeation_p_squared_linear():
    params = _params(thermodynamics="isothermal", top_pressure_pa=1.3e5, bottom_pressure_pa=1.0e5,
                     bin_width_m=0.5e-3)
    n, c, k, eta = 40, 0.62, 1e-11, params.viscosity_pa_s
    col = AirColumn(params, n, np.full(n, c))
    for _ in range(200):                                 # implicit: big steps reach steady state
        col.step(1e-3, np.full(n, c), np.zeros(n))
    length = n * params.bin_width_m
    z = np.concatenate([[0.0], col.params.bin_width_m * (np.arange(n) + 0.5), [length]])
    p = np.concatenate([[1.3e5], col.pressure_pa, [1.0e5]])
    fit = np.polyfit(z, p ** 2, 1)
    assert np.max(np.abs(np.polyval(fit, z) - p ** 2)) / (1.3e5 ** 2 - 1e10) < 1e-6
    # mass flux F = (K ρ_ref/(η p_ref)) (p_a² − p_b²) / (2 L)
    f_exact = k * col.rho_ref_kg_m3 / (eta * P0) * (1.3e5 ** 2 - 1.0e5 ** 2) / (2 * length)
    np.testing.assert_allclose(col.face_flux_kg_m2_s, f_exact, rtol=1e-3)
    q_top = col.top_volume_flux_m_s()
    assert q_top == pytest.approx(f_exact / col.density(1.3e5), rel=1e-3)


def test_steady_isentropic_permeation_flux():
    """ρ ∝ p^{1/γ}: F = (K/η) ρ_ref p_ref^{-1/γ} (p_a^m − p_b^m)/(m L), m = 1 + 1/γ (within 1 %)."""
    params = _params(top_pressure_pa=1.2e5, bin_width_m=0.5e-3)
    n, c, k = 40, 0.6, 1e-11
    col = AirColumn(params, n, np.full(n, c))
    for _ in range(200):
        col.step(1e-3, np.full(n, c), np.zeros(n))
    m = 1 + 1 / 1.4
    f_exact = (k / params.viscosity_pa_s * col.rho_ref_kg_m3 * P0 ** (-1 / 1.4)
               * (1.2e5 ** m - 1e5 ** m) / (m * n * params.bin_width_m))
    np.testing.assert_allclose(col.face_flux_kg_m2_s, f_exact, rtol=0.01)


def test_air_mass_conserved_closed_ends_with_moving_grains():
    params = _params(top_boundary="closed", bottom_boundary="closed", permeability="carman_kozeny",
                     permeability_m2=None, bin_width_m=0.5e-3)
    n = 30
    rng = np.random.default_rng(2)
    c = 0.6 + 0.01 * rng.standard_normal(n)
    col = AirColumn(params, n, c)
    m0 = col.total_mass_kg_m2
    for _ in range(500):
        c = np.clip(c + 1e-4 * rng.standard_normal(n), 0.5, 0.64)
        col.step(2e-6, c, 0.3 * rng.standard_normal(n))
    assert abs(col.total_mass_kg_m2 - m0) / m0 < 1e-13


def test_trapped_air_compresses_isentropically():
    """Closed ends, uniform compaction c 0.58 → 0.62: p = p0 (φ0/φ)^γ, i.e. p ∝ ρ_a^γ."""
    params = _params(top_boundary="closed", bottom_boundary="closed")
    n = 20
    col = AirColumn(params, n, np.full(n, 0.58))
    for c in np.linspace(0.58, 0.62, 101)[1:]:
        col.step(1e-5, np.full(n, c), np.zeros(n))
    np.testing.assert_allclose(col.pressure_pa, P0 * (0.42 / 0.38) ** 1.4, rtol=1e-12)
    rho_a = col.mass_kg_m2 / (col.phi * params.bin_width_m)
    np.testing.assert_allclose(col.pressure_pa / rho_a ** 1.4,
                               P0 / col.rho_ref_kg_m3 ** 1.4, rtol=1e-12)
    # small-amplitude slope dp/dc of trapped air = γ p / (1 − c) per unit porosity change
    # (with grains carrying their air, SPEC §4.6's γ p/(c(1−c)); here the air is held in place)


def test_trapped_slope_with_air_carried_by_grains():
    """Grain flux in a closed column with K → 0: the air carried by the grains gives
    dp/dc = γ p/(c(1 − c)) (SPEC §4.6, the consistent slope), not γ p₀/(1 − c̄)."""
    params = _params(top_boundary="closed", bottom_boundary="closed", permeability_m2=1e-22)
    n, h = 40, 0.25e-3
    c0 = 0.6
    col = AirColumn(params, n, np.full(n, c0))
    # grains leave the lower half downward (v > 0 below mid-column, 0 above): decompaction of
    # the upper... here: a uniform extension ∂v/∂z = s over the column, the grain volume
    # equation gives ∂c/∂t = −c s
    s, dt, steps = 2.0, 1e-6, 200
    z = (np.arange(n) + 0.5) * h
    c = np.full(n, c0)
    for _ in range(steps):
        v = s * (z - z.mean())
        c = c * (1 - s * dt)                   # ∂c/∂t = −c ∂v/∂z (uniform)
        col.step(dt, c, v)
    inner = slice(5, n - 5)                    # away from the closed-end boundary layers
    dp = col.pressure_pa[inner] - P0
    dc = c[inner] - c0
    slope = np.mean(dp / dc)
    assert slope == pytest.approx(isentropic_slope_consistent(c0, P0), rel=0.02)


def test_unconditionally_stable_and_bounded():
    """Huge steps and rough porosity: no growth, p stays within its initial/boundary range."""
    params = _params(permeability="carman_kozeny", permeability_m2=None, bin_width_m=1e-4)
    n = 100
    rng = np.random.default_rng(5)
    c = 0.55 + 0.05 * rng.random(n)
    col = AirColumn(params, n, c, P0 + 500 * rng.standard_normal(n))
    lo, hi = col.pressure_pa.min(), col.pressure_pa.max()
    for dt in (1e-2, 1.0, 10.0):
        col.step(dt, c, np.zeros(n))
        assert np.all(np.isfinite(col.pressure_pa))
        assert col.pressure_pa.min() >= lo - 1e-6 and col.pressure_pa.max() <= hi + 1e-6
    np.testing.assert_allclose(col.pressure_pa, P0, rtol=1e-6)


def _translate_beads_and_solve(binning, steps=1500, seed=11, permeability_scale=1.0,
                               jitter_m_s=0.01):
    """Beads of a random packing translating down at 0.1 m/s with ±0.01 m/s jitter; returns
    the rms pressure fluctuation (Pa) of the air driven by the binned c and v̄."""
    from coupling.binning import bin_particles, face_fluxes
    rng = np.random.default_rng(seed)
    params = AirParams(permeability_scale=permeability_scale)   # CK, open ends, isentropic
    h = params.bin_width_m
    n_bins, area, r = 20, np.pi * 1.5e-3 ** 2, 87.5e-6
    length = n_bins * h
    extra = 2e-3                                          # packing continues above the column
    n_beads = int(0.6 * area * (length + extra) / (4 / 3 * np.pi * r ** 3))
    x = np.zeros((n_beads, 3))
    x[:, 2] = rng.uniform(0.0, length + extra, n_beads)
    radius = np.full(n_beads, r)
    dt = 1.28e-6
    slot, lower = np.empty(n_beads, dtype=np.intp), np.empty(n_beads)
    col, out = None, []
    # each bead keeps its own velocity (0.1 m/s down ± 0.01 m/s): DEM velocities are smooth
    # over a step; white per-step noise would be unphysical
    v = np.zeros((n_beads, 3))
    v[:, 2] = -0.1 + jitter_m_s * rng.standard_normal(n_beads)
    for k in range(steps):
        x[:, 2] += v[:, 2] * dt                         # beads enter the top, leave the bottom
        w = None
        if binning == "exact":
            vol, mom = bin_particles(x, v, radius, length, h, n_bins, slot, lower)
            cut, flux = face_fluxes(slot, lower, x, v, radius, length, h, n_bins)
            w = (1 - cut / area) * flux / cut            # (1 − c_f) v_f at each plane
        else:                                             # centre-point count
            j = np.clip(((length - x[:, 2]) / h).astype(int), 0, n_bins - 1)
            bead = 4 / 3 * np.pi * r ** 3
            vol = np.bincount(j, np.full(n_beads, bead), n_bins)
            mom = np.bincount(j, -v[:, 2] * bead, n_bins)
        c = vol / (area * h)
        vbar = mom / vol
        if col is None:
            col = AirColumn(params, n_bins, c)
        col.step(dt, c, vbar, w)
        if k > 200:
            out.append(col.pressure_pa.copy())
    out = np.array(out)
    return float(np.std(out - out.mean(axis=0)))


def test_porosity_noise_does_not_drive_pressure_noise():
    """Discreteness noise of c (beads crossing bin faces) must not show up as pressure noise.

    A random packing moving down at 0.1 m/s (a typical grain speed in flow) through bins of
    3 d; the air should ride along (p ≈ p₀). Measured rms pressure fluctuations:
    - exact volume split + exact plane-cut advection (what the hook does), each bead with its
      own ±0.01 m/s deviation (genuine local deformation), physical K: ≈ 0.18 Pa;
    - the same, air trapped (K × 1e-4, regime number ≈ 1e3), rigid translation: ≈ 1.5 Pa
      (a deforming packing would give real isentropic pressures there, so rigid motion only);
    - a centre-point count (c jumps by ≈ 1e-3 per crossing), physical K: ≈ 39 Pa.
    The smallest coupled-DEM signal (the 20 mm section's dip at real K) is ≈ 40 Pa (SPEC §7).
    """
    exact = _translate_beads_and_solve("exact")
    trapped = _translate_beads_and_solve("exact", steps=800, permeability_scale=1e-4,
                                         jitter_m_s=0.0)
    centre = _translate_beads_and_solve("centre")
    print(f"pressure noise: exact {exact:.3g} Pa, exact trapped {trapped:.3g} Pa, "
          f"centre count {centre:.3g} Pa")
    assert exact < 0.5
    assert trapped < 5.0
    assert centre > 50 * exact


def test_permeability_per_bin_is_carman_kozeny_at_the_floored_fraction():
    """The compiled per-bin permeability (coupling/_kernels_air.py) is SPEC §4.5's formula
    (continuum.relations) at max(c, c_floor), times the scale, to round-off."""
    from continuum.relations import carman_kozeny_permeability
    from coupling.air import permeability_per_bin
    from coupling.params import AirParams

    params = AirParams(permeability_scale=0.01)
    c = np.array([0.0, 0.01, 0.2, 0.55, 0.62, 0.9])
    expected = carman_kozeny_permeability(np.maximum(c, params.c_floor),
                                          params.grain_diameter_m) * 0.01
    np.testing.assert_allclose(permeability_per_bin(c, params), expected, rtol=1e-14)


def test_fixed_permeability_is_the_same_in_every_bin_and_the_column_uses_it():
    """permeability = "fixed": K × scale in every bin, whatever c, from the same kernel the
    column's step fills its bins with."""
    from coupling.air import AirColumn, permeability_per_bin
    from coupling.params import AirParams

    params = AirParams(permeability="fixed", permeability_m2=3e-11, permeability_scale=0.5)
    c = np.array([0.0, 0.3, 0.58, 0.62])
    assert np.array_equal(permeability_per_bin(c, params), np.full(4, 3e-11 * 0.5))
    col = AirColumn(params, 4, c)
    col.step(1e-7, c, np.zeros(4))
    assert np.array_equal(col.permeability_m2, np.full(4, 3e-11 * 0.5))
