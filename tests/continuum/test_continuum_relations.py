"""continuum/relations.py against values computed by hand (SPEC §4)."""
import math

import numpy as np
import pytest

from continuum import relations


def test_sound_speed_at_c_0615_matches_hand_value():
    # v² = γ p₀ / (ρ c (1 − c)) = 1.4e5 / (2500 · 0.615 · 0.385) = 1.4e5 / 591.94 = 236.51 m²/s²,
    # v = 15.379 m/s (worked by hand; not the formula re-evaluated)
    assert relations.mixture_sound_speed(0.615) == pytest.approx(15.379, abs=5e-4)


def test_carman_kozeny_at_c_063_matches_hand_value():
    # K = 0.37³ · (175e-6)² / (180 · 0.63²) = 0.050653 · 3.0625e-8 / 71.442 = 2.1713e-11 m²
    # (worked by hand; not the formula re-evaluated)
    assert relations.carman_kozeny_permeability(0.63) == pytest.approx(2.1713e-11, rel=1e-4)


def test_pressure_diffusivity_at_paper_defaults():
    # D = 1.4 · 1e5 · 20e-12 / (0.37 · 1.85e-5) = 2.8e-6 / 6.845e-6 = 0.40906 m²/s
    assert relations.pressure_diffusivity(20e-12, 0.63) == pytest.approx(0.40906, rel=1e-4)


def test_isentropic_slopes_and_the_600_pa_reading():
    # consistent: γ p₀/(c(1−c)) · δc = 1.4e5/(0.63 · 0.37) · 1e-3 = 600.6 Pa ≈ the paper's 600
    assert relations.isentropic_slope_consistent(0.63) * 1e-3 == pytest.approx(600.6, abs=0.1)
    # the paper's line γ p₀/(1 − c̄) gives only 378 Pa: smaller by the factor c
    assert relations.isentropic_slope_paper(0.63) * 1e-3 == pytest.approx(378.4, abs=0.1)
    ratio = relations.isentropic_slope_consistent(0.63) / relations.isentropic_slope_paper(0.63)
    assert ratio == pytest.approx(1.5873, rel=1e-4)          # 1 / 0.63


def test_blockage_front_speed_from_mass_balance():
    # v⁺ = 3e-3 m/s, c⁺ = 0.629: |v_bf| = 3e-3 · 0.629 / 0.001 = 1.887 m/s
    assert relations.blockage_front_speed(3e-3, 0.629, 0.63) == pytest.approx(1.887, rel=1e-9)


def test_diffusion_length_and_vectorisation():
    assert relations.diffusion_length(0.4, 0.025) == pytest.approx(0.1, rel=1e-12)   # √(0.4 · 0.025)
    c = np.array([0.6, 0.615, 0.63])
    assert relations.mixture_sound_speed(c).shape == (3,)
