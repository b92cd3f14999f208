"""Pure kernels of dem/ (no engine): slab packing fraction, free surface, Janssen relations."""
import math

import numpy as np
import pytest

from dem.janssen import (apparent_mass_ratio, fit_janssen_base_loads, janssen_length_from_ratio,
                         janssen_stress_pa, slab_stress_profile)
from dem.output import superficial_velocity_m_s
from dem.run import column_top_m, packing_fraction_slab


def test_slab_cuts_spheres_exactly():
    r, R = 1e-4, 1e-3
    # one sphere cut through its centre: half its volume in the slab
    # hand numbers (worked out, not the kernel's formula re-evaluated):
    # one sphere cut through its centre: half its volume, (2/3) π r³ = 2.0944e-12 m³, over a
    # 1 m slab of π R² = 3.1416e-6 m²: φ = (2/3) r³ / R² = 6.6667e-7
    phi = packing_fraction_slab(np.array([0.0]), np.array([r]), -1.0, 0.0, R)
    assert phi == pytest.approx(6.6667e-7, rel=1e-4)
    # cap of height h = r/2 = 50 µm: π h² (3r − h)/3 = π · 2.5e-9 · 2.5e-4 / 3 = 6.5450e-13 m³,
    # over π R² (1 − r/2) = 3.14143e-6 m³: φ = 2.0834e-7
    phi = packing_fraction_slab(np.array([0.0]), np.array([r]), r / 2, 1.0, R)
    assert phi == pytest.approx(2.0834e-7, rel=1e-4)
    # a column of touching spheres on the axis, spacing 2r: φ = (4/3 π r³)/(π R² 2r) in any slab
    # spanning whole periods
    z = np.arange(200) * 2 * r
    # spanning whole periods: (4/3) r³ / (2 r R²) = (2/3)(r/R)² = 6.6667e-3
    phi = packing_fraction_slab(z, np.full(z.size, r), 20 * r + 0.3 * r, 120 * r + 0.3 * r, R)
    assert phi == pytest.approx(6.6667e-3, rel=1e-4)


def test_column_top_ignores_a_few_loose_beads():
    rng = np.random.default_rng(1)
    R, r = 1.5e-3, 87.5e-6
    z = rng.uniform(0.0, 10e-3, 20000)
    z_loose = np.array([12e-3, 13e-3, 14e-3])
    top = column_top_m(np.concatenate([z, z_loose]), np.full(z.size + 3, r), R, -1.0)
    assert 9.5e-3 < top < 10e-3


def test_janssen_relations():
    lam = 2e-3
    assert apparent_mass_ratio(1e-6, lam) == pytest.approx(1.0, rel=1e-3)       # H ≪ λ: hydrostatic
    assert apparent_mass_ratio(100 * lam, lam) == pytest.approx(0.01, rel=1e-6)  # H ≫ λ: λ/H
    for H in (0.5e-3, 3e-3, 10e-3):
        assert janssen_length_from_ratio(float(apparent_mass_ratio(H, lam)), H) == pytest.approx(lam, rel=1e-8)
    # hand numbers: H = 3 mm, λ = 2 mm → (2/3)(1 − e^{−1.5}) = (2/3)(0.77687) = 0.51791;
    # H = 0.5 mm → 4 (1 − e^{−0.25}) = 4 · 0.22120 = 0.88480
    assert float(apparent_mass_ratio(3e-3, lam)) == pytest.approx(0.51791, rel=1e-4)
    assert float(apparent_mass_ratio(0.5e-3, lam)) == pytest.approx(0.88480, rel=1e-4)
    H = np.array([1e-3, 2e-3, 4e-3, 8e-3])
    rho_b, R = 1450.0, 1.5e-3
    # base loads F = ρ_b g π R² λ (1 − e^{−H/λ}) worked by hand for λ = 2 mm
    # (ρ_b g π R² λ = 1450 · 9.81 · 7.0686e-6 · 2e-3 = 2.0110e-4 N; × 0.39347, 0.63212, 0.86466, 0.98168)
    F = np.array([7.9124e-5, 1.27116e-4, 1.73879e-4, 1.97411e-4])
    assert fit_janssen_base_loads(H, F, rho_b, R) == pytest.approx(lam, rel=1e-3)
    # σ(h) saturates at ρ_b g λ = 1450 · 9.81 · 2e-3 = 28.449 Pa
    assert janssen_stress_pa(1.0, rho_b, lam) == pytest.approx(28.449, rel=1e-4)


def test_slab_stress_profile_sign_and_volume():
    z = np.array([0.5e-3, 0.5e-3, 1.5e-3])
    s = np.zeros((3, 6))
    s[:, 2] = -1e-9            # stress/atom is minus the virial: compression negative
    s[:, 0] = s[:, 1] = -0.5e-9
    zc, szz, srr = slab_stress_profile(z, s, 0.0, 2e-3, 2, 1e-3)
    # slab volume π (1 mm)² · 1 mm = 3.1416e-9 m³: σ_zz = 2e-9 / 3.1416e-9 = 0.63662 Pa (two
    # beads) and 0.31831 Pa (one); σ_rr = half of that
    assert np.allclose(zc, [0.5e-3, 1.5e-3])
    assert np.allclose(szz, [0.63662, 0.31831], rtol=1e-4)
    assert np.allclose(srr, [0.31831, 0.15915], rtol=1e-4)


def test_superficial_velocity():
    # q = F_m / (ρ π R²): 1 g/s through the 3 mm tube of glass ≈ 56.6 mm/s
    # 1e-3 / (2500 · π · 2.25e-6) = 1e-3 / 1.76715e-2 = 0.056588 m/s
    assert superficial_velocity_m_s(1e-3, 2500.0, 1.5e-3) == pytest.approx(0.056588, rel=1e-4)
