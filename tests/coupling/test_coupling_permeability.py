"""Carman–Kozeny has one formula (continuum.relations.carman_kozeny); the coupling's per-bin
kernel is its compiled twin and must give the same numbers, floor and scale included."""
import numpy as np
import pytest

from continuum import relations as rel
from coupling._kernels_air import carman_kozeny_bins


def test_per_bin_kernel_is_the_relations_formula():
    c = np.array([0.05, 0.2, 0.45, 0.58, 0.63, 0.7])
    c_floor, d, scale = 0.3, 175e-6, 0.01
    expected = rel.permeability_m2(np.maximum(c, c_floor), None, scale, d)
    assert np.allclose(carman_kozeny_bins(c, c_floor, d, scale), expected, rtol=1e-14, atol=0.0)


def test_permeability_choice_fixed_or_carman_kozeny_times_scale():
    c = np.array([0.55, 0.6])
    assert np.array_equal(rel.permeability_m2(c, 2e-12, 0.5), [1e-12, 1e-12])
    assert rel.permeability_m2(c, None, 0.5, 175e-6) == pytest.approx(
        0.5 * (1 - c) ** 3 * 175e-6 ** 2 / (180 * c ** 2), rel=1e-14)
