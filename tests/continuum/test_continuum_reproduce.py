"""The paper's experiment reproduced (continuum/reproduce.py, calibrate.py, reproduce_cli.py)."""
import json
import math

import numpy as np
import pytest

from continuum.calibrate import TARGETS, calibrate, choices_to_params, cost
from continuum.params import PRESETS, BubbleParams
from continuum.reproduce import (ROWS, UNREACHABLE, comparison_table, preset_params,
                                 run_experiment, sized)
from validation.cli import main


@pytest.fixture(scope="module")
def paper_experiment():
    return run_experiment(preset_params("paper"))


def test_sized_domain_holds_the_taper_and_keeps_the_paper_domain():
    assert sized(BubbleParams()) == BubbleParams()            # W = 0.05 m: the 1.4 m domain
    wide = preset_params("physical", profile_width_m=0.1, velocity_width_m=0.1,
                         profile_centre_m=0.05)
    # the taper ends where sech = 1e-7: centre + W acosh(1e7) = 1.73 m above the front
    assert wide.domain_above_front_m == pytest.approx(1.8)
    assert wide.domain_length_m - wide.domain_above_front_m == pytest.approx(0.5)
    with pytest.raises(Exception, match="preset"):
        preset_params("nonsense")


def test_the_paper_preset_is_only_open_choices():
    # a preset must not touch the physics or what the paper states
    stated = {"J", "permeability_m2", "c_max", "deficit_amplitude", "velocity_amplitude_m_s",
              "mesh_m", "duration_s", "gamma", "p0_pa", "air_viscosity_pa_s", "gravity_m_s2",
              "grain_density_kg_m3", "snapshot_times_s"}
    for name, choices in PRESETS.items():
        assert not stated & set(choices), name
    prm = preset_params("paper")
    assert (prm.J, prm.permeability_m2, prm.c_max) == (450.0, 20e-12, 0.63)


def test_experiment_runs_the_paper_comparisons(paper_experiment):
    exp = paper_experiment
    # Carman–Kozeny K at c_max 0.63 and 0.61 for 175 µm beads: the paper's "22 → 27e-12"
    assert exp.ck_permeability_m2[0] == pytest.approx(21.7e-12, rel=0.01)
    assert exp.ck_permeability_m2[1] == pytest.approx(27.1e-12, rel=0.01)
    assert [r.params.c_max for r in exp.cmax_ck] == [0.63, 0.61]
    assert [r.params.permeability_m2 for r in exp.cmax_fixed] == [20e-12, 20e-12]
    assert exp.j_values[0] == 0.0 and exp.j_values[-1] == 500.0
    assert min(exp.k_values_m2) == pytest.approx(10e-12)
    # every run conserves the grain deficit (the model's invariant)
    for r in (exp.base,) + exp.j_runs + exp.k_runs + exp.cmax_fixed + exp.cmax_ck:
        assert r.summary()["deficit_conservation_error"] < 1e-8
    np.testing.assert_allclose(np.asarray(exp.base.snapshot_times_s),
                               [0.0, 9e-3, 15e-3, 21e-3, 27e-3])


def test_table_rows_and_verdicts(paper_experiment):
    m = paper_experiment.metrics()
    rows = comparison_table(m)
    assert [r["key"] for r in rows] == [row[0] for row in ROWS]
    for r in rows:
        assert r["verdict"] in ("within", "outside", "unreachable", "info")
        if r["verdict"] == "unreachable":
            assert r["key"] in UNREACHABLE and r["reason"]
        if r["relative_difference"] is not None and r["paper_value"]:
            assert r["relative_difference"] == pytest.approx(
                r["model_value"] / r["paper_value"] - 1.0)
    verdict = {r["key"]: r["verdict"] for r in rows}
    # the calibrated preset reproduces the paper's headline numbers within tolerance
    for key in ("J_zero", "K_zero", "cmax_ck", "amplification_J0", "front_speed_K"):
        assert verdict[key] == "within", key
    # the sign of the c_max effect depends on how K follows c_max: both ways reported
    assert m["cmax_change_carman_kozeny"] < 0.0 < m["cmax_change_fixed_K"]


def test_metric_definitions_change_only_the_amplification(paper_experiment):
    a = paper_experiment.metrics(transient_s=3e-3)
    b = paper_experiment.metrics(transient_s=13.5e-3)
    assert a["front_speed_mean_m_s"] == b["front_speed_mean_m_s"]
    assert a["J_zero_crossings"] != b["J_zero_crossings"]


def test_cost_is_zero_at_the_paper_values_and_penalises_missing_zeros():
    exact = {key: ([paper] if "zero" in key else paper) for key, paper, _w in TARGETS}
    assert cost(exact) == 0.0
    missing = dict(exact, J_zero_crossings=[])
    weight = next(w for k, _p, w in TARGETS if k == "J_zero_crossings")
    assert cost(missing) == pytest.approx(9.0 * weight)
    doubled = dict(exact, front_speed_mean_m_s=25.0)
    assert cost(doubled) == pytest.approx(math.log(2.0) ** 2)


def test_choices_resolve_against_the_width():
    prm = choices_to_params({"profile_width_m": 0.08, "velocity_width_ratio": 0.5,
                             "centre_ratio": 0.5, "pressure_below_ratio": 0.25})
    assert (prm.velocity_width_m, prm.profile_centre_m, prm.pressure_below_width_m) == \
        pytest.approx((0.04, 0.04, 0.02))


def test_tiny_calibration_picks_the_lower_cost():
    res = calibrate(run_grid={"profile_width_m": (0.05, 0.08)},
                    metric_grid={"transient_s": (13.5e-3,), "amplification_definition": ("fit",)},
                    refine={"pressure_below_ratio": (0.5,)})
    costs = [r["cost"] for r in res.ranking]
    assert costs == sorted(costs) and len(costs) == 2
    assert res.best["choices"]["profile_width_m"] == 0.08       # J zero 190 → ≈ 75
    assert [s["changed"] for s in res.sensitivity] == ["profile_width_m"]
    assert set(res.reach) == {k for k, _p, _w in TARGETS}


def test_reproduce_cli_writes_one_html_page(tmp_path, capsys):
    status = main(["continuum", "reproduce", "--out", str(tmp_path), "--json"])
    assert status == 0
    out = json.loads(capsys.readouterr().out)
    assert out["preset"] == "paper" and out["other_preset"]["preset"] == "physical"
    assert len(out["table"]) == len(ROWS)
    page = (tmp_path / "reproduce.html").read_text()
    assert page.count("data:image/png;base64,") == 5
    assert "src='http" not in page and "<script" not in page          # self-contained
    saved = json.loads((tmp_path / "reproduce.json").read_text())
    assert saved["table"] == out["table"]


def test_reproduce_bad_preset_is_one_line(tmp_path, capsys):
    status = main(["continuum", "reproduce", "--out", str(tmp_path), "--preset", "nope"])
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'preset' = 'nope'" in err[0]
    assert not any(tmp_path.iterdir())
