"""The first decompaction front of the full-tube model (continuum/tube.py): a pulled front.

With the paper's local closure the front into static packing is selected by the steepest
leading edge the grid holds, so its speed scales like √dz (documented in tube.py); with a
mobility length ℓ_m the speed is a property of the model and converges with the mesh."""
import numpy as np
import pytest

from continuum.tube import TubeParams, run_tube
from continuum.tube_analysis import analyse_tube


def test_first_front_with_mobility_length_converges_with_mesh():
    coarse = TubeParams(cell_size_m=4e-3, mobility_length_m=0.02)
    fine = TubeParams(cell_size_m=2e-3, mobility_length_m=0.02)
    s4 = -analyse_tube(run_tube(coarse, 0.15, 1e-3))["first_front"]["speed_m_s"]
    s2 = -analyse_tube(run_tube(fine, 0.15, 1e-3))["first_front"]["speed_m_s"]
    assert s4 > 5.0
    assert s2 == pytest.approx(s4, rel=0.02)


def test_first_front_of_local_closure_is_set_by_the_mesh():
    s4 = -analyse_tube(run_tube(TubeParams(cell_size_m=4e-3), 0.5, 2e-3))["first_front"]["speed_m_s"]
    s2 = -analyse_tube(run_tube(TubeParams(cell_size_m=2e-3), 0.5, 2e-3))["first_front"]["speed_m_s"]
    # pulled front with a grid-scale leading edge: s ∝ √dz
    assert s4 / s2 == pytest.approx(np.sqrt(2.0), rel=0.05)
