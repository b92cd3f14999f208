"""Sweeps over J, K and c_max (continuum/sweep.py) and their figures."""
import numpy as np
import pytest

from continuum.params import BubbleParams
from continuum.sweep import paper_sweep, run_sweep, zero_crossings
from continuum.validate import ParameterError

SHORT = BubbleParams(duration_s=12e-3, snapshot_times_s=(0.0, 12e-3), transient_s=4e-3)


def test_zero_crossings_by_linear_interpolation():
    assert zero_crossings([0, 1, 2], [-1.0, 1.0, 3.0]) == [0.5]
    assert zero_crossings([0, 10], [2.0, -2.0]) == [5.0]
    assert zero_crossings([0, 1, 2], [1.0, 2.0, 3.0]) == []
    assert zero_crossings([0, 1, 2], [-1.0, 0.0, 1.0]) == [1.0]
    assert zero_crossings([0, 1, 2], [np.nan, -1.0, 1.0]) == [1.5]


def test_j_sweep_lines_runs_and_crossing():
    res = run_sweep(SHORT, J=[0.0, 250.0, 500.0])
    assert len(res.lines) == 1 and res.lines[0].axis == "J"
    amp = res.lines[0].column("amplification_pa_per_m")
    assert amp[0] < 0.0 < amp[-1]
    (crossing,) = res.lines[0].amplification_zero_crossings
    assert 0.0 < crossing < 500.0
    d = res.to_dict()
    assert d["n_runs"] == 3 and {"J", "K_m2", "c_max", "summary"} <= set(d["runs"][0])


def test_grid_gives_lines_both_ways_and_shares_runs():
    res = run_sweep(SHORT, J=[0.0, 450.0], K=[20e-12, 40e-12], c_max=[0.63, 0.61])
    axes = [ln.axis for ln in res.lines]
    assert axes.count("J") == 4 and axes.count("K") == 4
    assert len(res.runs) == 8                      # 2 × 2 × 2 distinct runs, each once


def test_paper_sweep_structure():
    res = paper_sweep(SHORT, c_max=(0.63,))
    (j_line,) = [ln for ln in res.lines if ln.axis == "J"]
    (k_line,) = [ln for ln in res.lines if ln.axis == "K"]
    assert len(j_line.values) == 11 and len(k_line.values) == 8
    assert k_line.values[0] == pytest.approx(10e-12) and k_line.values[-1] == pytest.approx(80e-12)
    assert len(res.runs) == 18                     # (J = 450, K = 20e-12) is shared


def test_bad_sweep_values_are_named():
    with pytest.raises(ParameterError, match="c_max"):
        run_sweep(SHORT, J=[100.0], c_max=[1.5])
    with pytest.raises(ParameterError, match="permeability_m2"):
        run_sweep(SHORT, K=[-1e-12])
    with pytest.raises(ParameterError):
        run_sweep(SHORT)


def test_sweep_figures_write_png_and_csv(tmp_path):
    from continuum.bubble_figures import plot_sweep

    res = run_sweep(SHORT, J=[0.0, 450.0], K=[20e-12, 40e-12])
    files = plot_sweep(res, tmp_path)
    names = sorted(p.name for p in files)
    assert names == ["bubble_sweep_J.csv", "bubble_sweep_J.png", "bubble_sweep_K.csv",
                     "bubble_sweep_K.png"]
    text = (tmp_path / "bubble_sweep_J.csv").read_text().splitlines()
    assert text[0].startswith("axis,J,K_m2,c_max,amplification_pa_per_m")
    assert len(text) == 1 + 4
    assert (tmp_path / "bubble_sweep_J.png").read_bytes()[:4] == b"\x89PNG"
