"""Sweep files, run identity, completion checks, results table, report (no engine)."""
import hashlib
import json
import math
import textwrap

import pandas as pd
import pytest

from continuum.validate import ParameterError
from validation.batch import (MANIFEST, canonical_hash, collect_results, load_sweep, run_is_complete,
                              run_state, sweep_from_mapping, write_results)

BASE = {"geometry": {"section_length_m": 5e-3}, "output": {"snapshot_interval_s": 0.0}}


def test_grid_product_and_list_are_resolved_validated_and_hashed():
    sw = sweep_from_mapping({
        "base": BASE,
        "grid": {"geometry.aperture_m": [1.0e-3, 1.5e-3], "material.cohesion_bead_j_m3": [0.0, 1e5]},
        "runs": [{"geometry.aperture_m": 2.0e-3, "run.np": 2}],
    })
    assert len(sw.runs) == 5
    assert sw.swept_keys == ("geometry.aperture_m", "material.cohesion_bead_j_m3", "run.np")
    # resolved: defaults filled in, override applied
    r0 = sw.runs[0]
    assert r0.config["geometry"]["aperture_m"] == 1.0e-3
    assert r0.config["material"]["friction_bead"] == 0.4
    assert len({r.dirname for r in sw.runs}) == 5
    assert all(r.dirname == f"run-{r.config_hash}" and len(r.config_hash) == 12 for r in sw.runs)
    assert sw.runs[4].np == 2


def test_same_config_spelled_differently_gives_the_same_directory():
    a = sweep_from_mapping({"base": BASE, "runs": [{"geometry.aperture_m": 1.5e-3}]}).runs[0]
    b = sweep_from_mapping({"base": BASE, "runs": [{"geometry": {"aperture_m": 0.0015},
                                                     "run.label": "same physics"}]}).runs[0]
    assert a.dirname == b.dirname
    # the default aperture is 1.5 mm: the base alone is that run too
    c = sweep_from_mapping({"base": BASE}).runs[0]
    assert c.dirname == a.dirname
    # but anything that changes the physics or the launch changes it
    d = sweep_from_mapping({"base": BASE, "runs": [{"run.np": 2}]}).runs[0]
    e = sweep_from_mapping({"base": BASE, "runs": [{"run.extra_commands": ["print hi"]}]}).runs[0]
    f = sweep_from_mapping({"base": BASE, "runs": [{"material.friction_wall": 0.41}]}).runs[0]
    assert len({a.dirname, d.dirname, e.dirname, f.dirname}) == 4
    # the hash is of canonical JSON: key order does not matter
    assert canonical_hash({"a": 1, "b": {"c": 2, "d": 3}}, {}) == canonical_hash({"b": {"d": 3, "c": 2}, "a": 1}, {})


def test_a_key_added_later_at_its_legacy_value_keeps_finished_runs_finished():
    """A run hashed before a protocol key existed is the same run as one that gives the key
    the value reproducing the old behaviour (dem.config.LEGACY_PROTOCOL); any other value is
    a different run."""
    from dem.config import LEGACY_PROTOCOL

    # per key: a run, and the same run with a valid non-legacy value of the key (releases > 1
    # needs a blocked stage to reopen)
    blocked = {"protocol.blocked_s": 0.01}
    changed = {"fill_velocity_m_s": ({}, {"protocol.fill_velocity_m_s": 0.05}),
               "releases": (blocked, {**blocked, "protocol.releases": 2})}
    assert set(changed) == set(LEGACY_PROTOCOL)
    for key, legacy in LEGACY_PROTOCOL.items():
        reference, other = changed[key]
        a = sweep_from_mapping({"base": BASE, "runs": [reference]}).runs[0]
        before = {t: dict(v) for t, v in a.config.items()}
        del before["protocol"][key]                   # the resolved config of an older version
        assert canonical_hash(before, {}) == a.config_hash
        b = sweep_from_mapping({"base": BASE, "runs": [other]}).runs[0]
        assert b.config_hash != a.config_hash


@pytest.mark.parametrize("data, name_part", [
    ({"base": BASE, "grid": {"geometry.apertur_m": [1e-3]}}, "apertur_m"),
    ({"base": BASE, "grid": {"geometry.aperture_m": [1e-3, 9e-3]}}, "geometry.aperture_m"),
    ({"base": BASE, "grid": {"geometry.aperture_m": 1e-3}}, "grid.geometry.aperture_m"),
    ({"base": BASE, "runs": [{"nonsense.key": 1}]}, "nonsense.key"),
    ({"base": BASE, "runs": [{"run.np": 0}]}, "run.np"),
    ({"base": BASE, "runs": [{"run.color": "red"}]}, "run.color"),
    ({"base": BASE, "grids": {}}, "grids"),
    ({"base": BASE, "runs": [{"geometry.aperture_m": 1e-3}, {"geometry.aperture_m": 0.001}]}, "run 1"),
])
def test_bad_sweeps_fail_before_anything_runs_naming_the_key(data, name_part):
    with pytest.raises(ParameterError) as info:
        sweep_from_mapping(data)
    assert name_part in str(info.value)


def test_base_config_from_a_file_relative_to_the_sweep(tmp_path):
    (tmp_path / "section.toml").write_text("[geometry]\nsection_length_m = 0.005\n")
    (tmp_path / "sweep.toml").write_text(textwrap.dedent("""
        base = "section.toml"
        [grid]
        "protocol.flow_s" = [0.01, 0.02]
    """))
    sw = load_sweep(tmp_path / "sweep.toml")
    assert [r.config["protocol"]["flow_s"] for r in sw.runs] == [0.01, 0.02]
    assert all(r.config["geometry"]["section_length_m"] == 0.005 for r in sw.runs)
    (tmp_path / "bad.toml").write_text('base = "missing.toml"\n')
    with pytest.raises(ParameterError, match="base"):
        load_sweep(tmp_path / "bad.toml")


def _fake_done_run(run_dir, config_hash, metrics):
    run_dir.mkdir(parents=True)
    summary = json.dumps({"outlet": {"mean_q_m_s": metrics.get("q_m_s")}})
    (run_dir / "summary.json").write_text(summary)
    sha = hashlib.sha256(summary.encode()).hexdigest()
    (run_dir / "result.json").write_text(json.dumps({"config_hash": config_hash, "summary_sha256": sha,
                                                     "metrics": metrics}))
    (run_dir / "status.json").write_text(json.dumps({"state": "done"}))


def test_completion_is_verified_by_the_result_files_not_by_the_status(tmp_path):
    run = tmp_path / "run-x"
    _fake_done_run(run, "abc", {"q_m_s": 0.01})
    assert run_is_complete(run, "abc") and run_state(run, "abc") == "done"
    assert not run_is_complete(run, "abd")                       # another config's result
    (run / "summary.json").write_text('{"outlet": {"mean_q_m_s": 0.02}}')   # summary replaced
    assert not run_is_complete(run, "abc")
    assert run_state(run, "abc") == "interrupted"                # status says done: not trusted
    _fake_done_run(tmp_path / "run-y", "y", {})
    (tmp_path / "run-y" / "result.json").write_text('{"config_hash": "y", "summ')   # truncated
    assert not run_is_complete(tmp_path / "run-y", "y")
    (tmp_path / "run-z").mkdir()
    (tmp_path / "run-z" / "status.json").write_text('{"state": "failed", "error": "boom"}')
    assert run_state(tmp_path / "run-z", "z") == "failed"


def _fake_batch(tmp_path):
    sw = sweep_from_mapping({"base": BASE, "grid": {"geometry.aperture_m": [1.0e-3, 1.5e-3, 2.0e-3],
                                                     "material.cohesion_bead_j_m3": [0.0, 1e5]}})
    (tmp_path / MANIFEST).write_text(json.dumps(sw.to_dict()))
    for i, r in enumerate(sw.runs):
        a = r.config["geometry"]["aperture_m"]
        coh = r.config["material"]["cohesion_bead_j_m3"]
        if i == 5:
            (tmp_path / r.dirname).mkdir()
            (tmp_path / r.dirname / "status.json").write_text(json.dumps(
                {"state": "failed", "error_line": "ERROR: Lost atoms", "log_tail": "..."}))
            continue
        q = 0.01 * (a / 1e-3) ** 2.5 / (1 + coh / 1e5)
        _fake_done_run(tmp_path / r.dirname, r.config_hash, {
            "q_m_s": q, "packing_fraction": 0.58, "j": 1.0 + a * 100, "j_ci_lo": 0.9, "j_ci_hi": 1.3,
            "blockage_speed_m_s": 20 * q, "blockage_ci_lo_m_s": 18 * q, "blockage_ci_hi_m_s": 22 * q,
            "decompaction_speed_m_s": 5.0, "regime_number": 0.3, "notes": []})
    return sw


def test_results_table_has_every_swept_parameter_metrics_and_status(tmp_path):
    sw = _fake_batch(tmp_path)
    table = collect_results(tmp_path)
    assert len(table) == 6
    for col in ("geometry.aperture_m", "material.cohesion_bead_j_m3", "status", "j", "j_ci_lo", "j_ci_hi",
                "decompaction_speed_m_s", "blockage_speed_m_s", "q_m_s", "packing_fraction", "error"):
        assert col in table.columns
    assert (table["status"] == "done").sum() == 5
    failed = table[table["status"] == "failed"].iloc[0]
    assert failed["error"] == "ERROR: Lost atoms" and math.isnan(failed["j"])
    assert table.loc[0, "geometry.aperture_m"] == sw.runs[0].config["geometry"]["aperture_m"]
    csv, pq = write_results(table, tmp_path)
    back = pd.read_csv(csv)
    assert list(back["run"]) == list(table["run"])
    assert pq is not None and pd.read_parquet(pq)["q_m_s"].notna().sum() == 5


def test_batch_report_is_one_self_contained_html(tmp_path):
    from validation.batch_report import write_batch_report
    from validation.cli import main

    _fake_batch(tmp_path)
    path = write_batch_report(tmp_path)
    text = path.read_text()
    assert text.count("data:image/png;base64,") == 3        # 2 swept parameters + |v_bf| vs q
    assert "ERROR: Lost atoms" in text and "src=\"http" not in text
    # `granpipe report DIR` on a batch directory dispatches to the batch report
    path.unlink()
    assert main(["report", str(tmp_path)]) == 0
    assert path.exists()


def test_cli_dry_run_lists_runs_and_bad_sweep_is_one_line_error(tmp_path, capsys):
    from validation.cli import main

    sweep = tmp_path / "s.toml"
    sweep.write_text('[base.geometry]\nsection_length_m = 0.005\n[grid]\n"geometry.aperture_m" = [1e-3, 2e-3]\n')
    assert main(["batch", str(sweep), "--out", str(tmp_path / "out"), "--dry-run"]) == 0
    err = capsys.readouterr().err
    assert err.count("run-") == 2
    sweep.write_text('[grid]\n"geometry.aperture_m" = [5e-3]\n')
    assert main(["batch", str(sweep), "--out", str(tmp_path / "out")]) == 2
    assert "geometry.aperture_m" in capsys.readouterr().err


def test_mpi_run_wider_than_the_local_cluster_is_refused_before_anything_runs(tmp_path):
    from validation.batch import run_batch
    sw = sweep_from_mapping({"base": BASE, "runs": [{"run.np": 1}, {"run.np": 3}]})
    with pytest.raises(ParameterError, match=r"runs\[1\]\.run\.np"):
        run_batch(sw, tmp_path / "b", workers=2)
    assert not any((tmp_path / "b").glob("run-*"))          # no run was started


def test_runs_are_ordered_longest_first_by_expected_cost():
    """The batch submits the runs in order of expected cost (beads × steps / ranks)."""
    from validation.batch import expected_cost

    sw = sweep_from_mapping({
        "base": BASE,
        "runs": [{"protocol.flow_s": 0.1}, {"protocol.flow_s": 0.4},
                 {"protocol.flow_s": 0.4, "geometry.section_length_m": 10e-3},
                 {"protocol.flow_s": 0.4, "run.np": 2}]})
    cost = [expected_cost(r) for r in sw.runs]
    assert cost[1] > cost[0]                      # longer flow
    assert cost[2] > cost[1]                      # more beads
    assert cost[3] == pytest.approx(cost[1] / 2)  # two ranks share the steps
    order = sorted(sw.runs, key=expected_cost, reverse=True)
    assert [r.index for r in order] == [2, 1, 3, 0]


def test_every_example_sweep_loads():
    """The sweep files in examples/ (the J campaign, the contact-model comparison, …) resolve
    and validate every run, as `granpipe batch --dry-run` would."""
    import tomllib
    from pathlib import Path

    examples = Path(__file__).resolve().parents[2] / "examples"
    sweeps = [p for p in sorted(examples.glob("*.toml"))
              if {"grid", "runs"} & set(tomllib.loads(p.read_text()))]
    assert {"campaign_j.toml", "contact_model.toml"} <= {p.name for p in sweeps}
    for path in sweeps:
        assert load_sweep(path).runs, path.name
