"""Every bad input of issue 15's table ends with one line naming what the user typed, its
value and what is allowed; exit status 2, no traceback, before any long run, nothing
half-written. Each case runs the real ``granpipe`` front in a subprocess (a few seconds each;
none reaches LIGGGHTS)."""
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def granpipe(*args, cwd, timeout=120):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "validation.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "afile").write_text("x\n")
    (d / "adir").mkdir()
    (d / "not_utf8.toml").write_bytes(b"\xff\xfe\x00[geometry]\n")
    (d / "malformed.toml").write_text("[geometry\naperture_m = 1\n")
    (d / "unknown_key.toml").write_text("[geometry]\napertur_m = 1.5e-3\n")
    tiny = "[geometry]\nsection_length_m = 3e-3\n[protocol]\nflow_s = 0.03\n"
    (d / "tiny.toml").write_text(tiny)
    airs = {"air_bin0": "bin_width_m = 0.0", "air_unknown": "bogus = 1",
            "air_fixed_no_k": 'permeability = "fixed"', "air_thermo": 'thermodynamics = "adiabatic"',
            "air_interval0": "coupling_interval_steps = 0", "air_wide_bin": "bin_width_m = 0.05",
            "air_long_sample": "sample_interval_s = 1.0", "air_probe": "probe_depths_m = [0.5]"}
    for name, line in airs.items():
        (d / f"{name}.toml").write_text(tiny + f"[air]\n{line}\n")
    for name in ("empty", "truncated", "corrupt"):
        (d / name).mkdir()
    (d / "empty" / "fields.npz").write_bytes(b"")
    import numpy as np
    np.savez(d / "good.npz", time_s=np.arange(20000.0))
    blob = (d / "good.npz").read_bytes()
    (d / "truncated" / "fields.npz").write_bytes(blob[: len(blob) // 2])
    bad = bytearray(blob)
    bad[300:600] = b"x" * 300
    (d / "corrupt" / "fields.npz").write_bytes(bytes(bad))
    base = '[base]\ngeometry = {section_length_m = 1e-3}\n'
    (d / "sweep_ok.toml").write_text(base + '[grid]\n"geometry.aperture_m" = [1.0e-3, 1.5e-3]\n')
    (d / "sweep_np_two.toml").write_text(base + '[[runs]]\n"run.np" = "two"\n')
    ten = "[" + ", ".join(str(x) for x in range(1, 11)) + "]"
    (d / "sweep_1e6.toml").write_text(base + "[grid]\n" + "".join(
        f'"{k}" = {ten}\n' for k in ("protocol.seed", "output.thermo_interval_s",
                                     "output.flow_sample_interval_s", "material.friction_bead",
                                     "material.friction_wall", "material.rolling_friction_bead")))
    return d


# (case id, argv, what the one line must contain, paths that must not exist afterwards)
CASES = [
    # outputs, checked before any work
    ("continuum-run-out-file", ["continuum", "run", "--out", "afile"], ["'--out'", "existing file"], []),
    ("continuum-run-out-unwritable", ["continuum", "run", "--out", "/proc/granpipe/out"],
     ["'--out'", "cannot be written"], []),
    ("tube-out-file", ["continuum", "tube", "--out", "afile"], ["'--out'", "existing file"], []),
    ("report-out-dir", ["report", "empty", "--out", "adir"], ["'--out'", "existing directory"], []),
    ("report-out-unwritable", ["report", "empty", "--out", "/proc/granpipe/r.html"],
     ["'--out'", "cannot be written"], []),
    ("batch-out-file", ["batch", "sweep_ok.toml", "--out", "afile"], ["'--out'", "existing file"], []),
    # files that are not TOML text
    ("config-not-utf8", ["dem", "run", "not_utf8.toml", "--out", "r1"], ["'CONFIG'", "not UTF-8"], ["r1"]),
    ("config-is-dir", ["dem", "run", "adir", "--out", "r2"], ["'CONFIG'", "is a directory"], ["r2"]),
    ("sweep-not-utf8", ["batch", "not_utf8.toml", "--out", "b1"], ["'SWEEP'", "not UTF-8"], ["b1"]),
    ("sweep-is-dir", ["batch", "adir", "--out", "b2"], ["'SWEEP'", "is a directory"], ["b2"]),
    ("config-malformed", ["dem", "deck", "malformed.toml", "--out", "d0"], ["'CONFIG'", "not valid TOML"], ["d0"]),
    ("config-missing", ["dem", "deck", "missing.toml", "--out", "d0"], ["'CONFIG'", "does not exist"], ["d0"]),
    ("config-unknown-key", ["dem", "deck", "unknown_key.toml", "--out", "d0"],
     ["geometry.apertur_m", "not a known key"], ["d0"]),
    # fields files
    ("closure-empty-npz", ["closure", "empty"], ["fields.npz", "not a complete fields file"], []),
    ("closure-truncated-npz", ["closure", "truncated"], ["fields.npz", "not a complete fields file"], []),
    ("closure-corrupt-npz", ["closure", "corrupt"], ["fields.npz", "not a complete fields file"], []),
    ("report-corrupt-npz", ["report", "corrupt"], ["fields.npz", "not a complete fields file"], []),
    ("report-missing-run", ["report", "no_such_run"], ["'RUN_DIR'", "does not exist"], []),
    ("closure-window-4", ["closure", "empty", "--window", "4"], ["'--window' = 4", "[5, 10001]"], []),
    ("closure-deficit-length", ["closure", "empty", "--deficit-length-m", "-1"],
     ["'--deficit-length-m' = -1.0", "[0.0, 10.0]"], []),
    # continuum model inputs
    ("tube-aperture-0", ["continuum", "tube", "--aperture", "0"], ["'--aperture' = 0.0"], []),
    ("tube-compare-scan", ["continuum", "tube", "--compare", "--scan"], ["'--scan'", "--compare"], []),
    ("run-J-K-too-stiff", ["continuum", "run", "--J", "10000", "--K", "1e-8"],
     ["'--max-steps'", "--K 1e-08", "fewer steps than the run needs"], []),
    ("run-mesh-1e-7", ["continuum", "run", "--mesh-m", "1e-7"],
     ["'--mesh-m' = 1e-07", "too large", "--allow-large"], []),
    ("sweep-1e8-runs", ["continuum", "sweep", "--J", "0:500:100000", "--K", "1e-12:1e-10:1000"],
     ["too many runs", "--allow-large"], []),
    ("sweep-range-two-parts", ["continuum", "sweep", "--J", "0:1"], ["--J", "lo:hi:count"], []),
    ("sweep-range-not-numbers", ["continuum", "sweep", "--J", "a:b:c"], ["--J", "lo:hi:count"], []),
    ("sweep-range-count-0", ["continuum", "sweep", "--K", "1e-12:1e-11:0"], ["--K", "count must be >= 1"], []),
    ("sweep-range-count-huge", ["continuum", "sweep", "--J", "0:1:1000000000"], ["--J", "count must be <="], []),
    # dem deck with a bad [air] table: refused like dem run, no deck written
    ("deck-air-bin0", ["dem", "deck", "air_bin0.toml", "--out", "d1"], ["'air.bin_width_m' = 0.0"], ["d1"]),
    ("deck-air-unknown", ["dem", "deck", "air_unknown.toml", "--out", "d1"], ["'air.bogus'", "not a known key"], ["d1"]),
    ("deck-air-fixed-no-K", ["dem", "deck", "air_fixed_no_k.toml", "--out", "d1"],
     ["'air.permeability_m2'", "is missing", "fixed"], ["d1"]),
    ("deck-air-thermo", ["dem", "deck", "air_thermo.toml", "--out", "d1"],
     ["'air.thermodynamics' = 'adiabatic'", "not one of the choices"], ["d1"]),
    ("deck-air-interval0", ["dem", "deck", "air_interval0.toml", "--out", "d1"],
     ["'air.coupling_interval_steps' = 0"], ["d1"]),
    # [air] against the section: refused before any settle
    ("run-air-bin-wider-than-column", ["dem", "run", "air_wide_bin.toml", "--out", "r3"],
     ["'air.bin_width_m' = 0.05", "wider than the air column"], ["r3"]),
    ("run-air-sample-longer-than-flow", ["dem", "run", "air_long_sample.toml", "--out", "r3"],
     ["'air.sample_interval_s' = 1.0", "longer than the run"], ["r3"]),
    ("run-air-probe-outside", ["dem", "run", "air_probe.toml", "--out", "r3"],
     ["'air.probe_depths_m'", "outside the air column"], ["r3"]),
    # dem run arguments
    ("run-np-4096", ["dem", "run", "tiny.toml", "--out", "r4", "--np", "4096"],
     ["'--np' = 4096", "more ranks than cores", "--oversubscribe"], ["r4"]),
    ("run-np-0", ["dem", "run", "tiny.toml", "--out", "r4", "--np", "0"], ["'--np' = 0", ">= 1"], ["r4"]),
    ("run-checkpoint-0", ["dem", "run", "tiny.toml", "--out", "r4", "--checkpoint-every-s", "0"],
     ["'--checkpoint-every-s' = 0.0"], ["r4"]),
    ("run-checkpoint-negative", ["dem", "run", "tiny.toml", "--out", "r4", "--checkpoint-every-s", "-1"],
     ["'--checkpoint-every-s' = -1.0"], ["r4"]),
    # demo and verify: arguments and outputs before the first settle
    ("demo-releases-0", ["demo", "--releases", "0", "--out", "dm"], ["'--releases' = 0"], ["dm"]),
    ("demo-permeability-0", ["demo", "--permeability-scale", "0", "--out", "dm"],
     ["'--permeability-scale' = 0.0"], ["dm"]),
    ("demo-out-file", ["demo", "--out", "afile"], ["'--out'", "existing file"], []),
    ("verify-out-file", ["verify", "--quick", "--out", "afile"], ["'--out'", "existing file"], []),
    # batch
    ("batch-np-two", ["batch", "sweep_np_two.toml", "--out", "b3"],
     ["'runs[0].run.np' = 'two'", "not an integer"], ["b3"]),
    ("batch-1e6-dry-run", ["batch", "sweep_1e6.toml", "--out", "b4", "--dry-run"],
     ["has 1000000 runs", "--allow-large"], ["b4"]),
    ("batch-workers-0", ["batch", "sweep_ok.toml", "--out", "b5", "--workers", "0"], ["'--workers' = 0"], ["b5"]),
    ("batch-scheduler-not-an-address", ["batch", "sweep_ok.toml", "--out", "b6", "--scheduler", "notanaddress"],
     ["'--scheduler' = 'notanaddress'", "not an address"], ["b6"]),
]

NOT_RANGE = {"config-malformed", "config-missing", "config-unknown-key", "config-not-utf8",
             "config-is-dir", "sweep-not-utf8", "sweep-is-dir", "deck-air-unknown",
             "report-missing-run"}


@pytest.mark.parametrize("case, argv, needles, absent", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2(files, case, argv, needles, absent):
    proc = granpipe(*argv, cwd=files)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    last = lines[-1]
    assert last.startswith("granpipe") and "error:" in last, proc.stderr
    for needle in needles:
        assert needle in last, (needle, last)
    assert any(w in last for w in ("allowed", "expected", "(see granpipe")), last
    if case in NOT_RANGE:
        assert "out of range" not in last, last
    for name in absent:
        assert not (files / name).exists(), f"{name} written by a refused command"


def test_an_unreachable_scheduler_is_one_line_and_writes_nothing(files):
    proc = granpipe("batch", "sweep_ok.toml", "--out", "b7", "--scheduler", "tcp://127.0.0.1:9",
                    cwd=files)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    last = proc.stderr.strip().splitlines()[-1]
    assert "'--scheduler' = 'tcp://127.0.0.1:9' cannot be reached within 10 s" in last, last
    assert not (files / "b7").exists()


def test_batch_dry_run_json_prints_one_json_object(files):
    import json
    proc = granpipe("batch", "sweep_ok.toml", "--out", "b8", "--dry-run", "--json", cwd=files)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["dry_run"] and out["n_runs"] == 2 and len(out["runs"]) == 2
    assert out["swept_keys"] == ["geometry.aperture_m"]
    assert not (files / "b8" / "batch.json").exists()


def test_parameter_error_survives_pickling_and_the_worker_pipe(tmp_path):
    from continuum.validate import ParameterError
    from dem.worker import call_in_worker

    err = ParameterError("air.probe_depths_m", [0.5], "depths in [0, 0.003] m", "is outside")
    back = pickle.loads(pickle.dumps(err))
    assert (back.name, back.value, back.allowed, back.problem) == (err.name, err.value,
                                                                   err.allowed, err.problem)
    assert str(back) == str(err)
    with pytest.raises(ParameterError) as info:
        call_in_worker("validation.sections:config_from_mapping",
                       {"geometry": {"section_length_m": 3e-3}, "air": {"probe_depths_m": [0.5]}})
    assert info.value.name == "air.probe_depths_m" and "outside the air column" in str(info.value)


def test_renamed_keeps_everything_but_the_name():
    from continuum.validate import ParameterError
    err = ParameterError("outlet_aperture_m", 0.0, "[0.000175, 0.003]").renamed(
        {"outlet_aperture_m": "--aperture"})
    assert str(err) == "parameter '--aperture' = 0.0 is out of range: allowed [0.000175, 0.003]"
