"""Batches of tiny real LIGGGHTS runs on a Dask LocalCluster: completion, crash isolation,
SIGKILL of the batch process and rerun."""
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from validation.batch import collect_results, load_sweep, run_batch, run_state

# ≈ 260 beads of 0.5 mm in a 5 mm section: seconds per run. The air table makes them coupled
# (fields.npz); p0 is swept because it does not change the packing, so runs share one bed.
# Bins wider than the largest bead (0.6 > 0.55 mm), so every rank bins with the two-bin kernel
# (coupling/hook.py now makes that choice once for all ranks; test_coupling_mpi covers the
# mixed case).
TINY_BASE = """
[base.material]
diameters_m = [0.5e-3, 0.55e-3]
number_weights = [0.5, 0.5]
[base.geometry]
section_length_m = 5e-3
aperture_m = 2.4e-3
[base.time]
rayleigh_fraction = 0.3
[base.protocol]
settle_min_s = 0.005
settle_velocity_m_s = 0.02
flow_s = {flow_s}
[base.output]
snapshot_interval_s = 0.0
[base.air]
bin_width_m = 0.6e-3
coupling_interval_steps = 10
"""


def _sweep(tmp_path, body, flow_s=0.01):
    path = tmp_path / "sweep.toml"
    path.write_text(TINY_BASE.format(flow_s=flow_s) + body)
    return path


def _sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _all_result_files_parse(out):
    for run in Path(out).glob("run-*"):
        for name in ("summary.json", "result.json", "status.json", "run.json"):
            if (run / name).exists():
                json.loads((run / name).read_text())
        if (run / "fields.npz").exists():
            with np.load(run / "fields.npz") as f:
                assert f["pressure_pa"].ndim == 2


@pytest.mark.engine
@pytest.mark.slow
def test_batch_completes_and_a_crashing_run_fails_alone(tmp_path):
    sweep = load_sweep(_sweep(tmp_path, """
[grid]
"air.p0_pa" = [0.8e5, 1.2e5]
[[runs]]
"air.p0_pa" = 1.0e5
"run.np" = 2
[[runs]]
"air.p0_pa" = 1.0e5
"run.extra_commands" = ["fix bogus all no_such_fix_style"]
"""))
    out = tmp_path / "out"
    res = run_batch(sweep, out, workers=2)
    assert (res.n_runs, res.n_done, res.n_failed) == (4, 3, 1)
    table = collect_results(out)
    bad = sweep.runs[3]
    assert list(table["status"]) == ["done", "done", "done", "failed"]
    mpi_run = out / sweep.runs[2].dirname                       # a batch mixes MPI and serial runs
    assert "1 by 1 by 2 MPI processor grid" in (mpi_run / "log.liggghts").read_text()
    assert list(table["run.np"]) == [1, 1, 2, 1]
    status = json.loads((out / bad.dirname / "status.json").read_text())
    assert status["state"] == "failed"
    assert "Invalid fix style" in status["error_line"]          # the LIGGGHTS ERROR line
    assert "no_such_fix_style" in status["log_tail"]            # and the log tail
    assert status["exitcode"] == 1                              # Error::all → exit(1) in the child
    good = table[table["status"] == "done"]
    assert good["packing_fraction"].between(0.4, 0.7).all()
    assert good["n_beads"].min() > 100
    assert (out / "results.csv").exists() and (out / "results.parquet").exists()
    _all_result_files_parse(out)

    # rerun: nothing recomputed; the failed run is skipped unless asked
    stamps = {r.dirname: _sha(out / r.dirname / "result.json") for r in sweep.runs[:3]}
    res2 = run_batch(sweep, out, workers=1)
    assert (res2.n_skipped, res2.n_done, res2.n_failed) == (3, 3, 1)
    assert stamps == {r.dirname: _sha(out / r.dirname / "result.json") for r in sweep.runs[:3]}
    res3 = run_batch(sweep, out, workers=1, retry_failed=True)
    status = json.loads((out / bad.dirname / "status.json").read_text())
    assert res3.n_failed == 1 and len(status["attempts"]) == 1  # retried, history kept

    # --reanalyse: the metrics of complete runs recomputed without the engine (summary.json
    # untouched), the run still complete; the same code gives back the same metrics
    first = out / sweep.runs[0].dirname
    result = json.loads((first / "result.json").read_text())
    kept = result["metrics"]
    summary_sha = _sha(first / "summary.json")
    (first / "result.json").write_text(json.dumps(dict(result, metrics={"j": -1.0})))
    res4 = run_batch(sweep, out, workers=1, reanalyse=True)
    assert (res4.n_skipped, res4.n_done) == (3, 3)
    again = json.loads((first / "result.json").read_text())
    assert "reanalysed" in again and _sha(first / "summary.json") == summary_sha
    assert run_state(first, sweep.runs[0].config_hash) == "done"
    assert json.dumps(again["metrics"], sort_keys=True) == json.dumps(kept, sort_keys=True)


def _session_pids(sid):
    pids = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if os.getsid(int(p.name)) == sid:
                    pids.append(int(p.name))
            except (ProcessLookupError, PermissionError):
                pass
    return pids


@pytest.mark.engine
@pytest.mark.slow
def test_batch_killed_with_sigkill_and_rerun_loses_nothing(tmp_path):
    path = _sweep(tmp_path, """
[grid]
"air.p0_pa" = [0.8e5, 1.0e5, 1.2e5, 1.4e5]
""", flow_s=0.02)
    sweep = load_sweep(path)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "validation.cli", "batch", str(path), "--out", str(out),
                             "--workers", "2", "--no-report"], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        states = [run_state(out / r.dirname, r.config_hash) for r in sweep.runs]
        if states.count("done") >= 1 and states.count("interrupted") >= 1:
            break
        assert proc.poll() is None, "batch finished before it could be killed"
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)                 # the batch process only, as a user's kill
    proc.wait()
    states = {r.dirname: run_state(out / r.dirname, r.config_hash) for r in sweep.runs}
    done_before = [d for d, s in states.items() if s == "done"]
    assert 1 <= len(done_before) < 4 and "interrupted" in states.values()
    # the Dask workers and engine children die with it (no orphan keeps writing)
    t_end = time.monotonic() + 30
    while _session_pids(proc.pid) and time.monotonic() < t_end:
        time.sleep(0.5)
    assert _session_pids(proc.pid) == []
    _all_result_files_parse(out)
    stamps = {d: (_sha(out / d / "result.json"), _sha(out / d / "summary.json"),
                  (out / d / "summary.json").stat().st_mtime_ns) for d in done_before}

    res = run_batch(sweep, out, workers=2)
    assert res.n_skipped == len(done_before) and res.n_done == 4 and res.n_failed == 0
    assert stamps == {d: (_sha(out / d / "result.json"), _sha(out / d / "summary.json"),
                          (out / d / "summary.json").stat().st_mtime_ns) for d in done_before}
    assert all(run_state(out / r.dirname, r.config_hash) == "done" for r in sweep.runs)
    _all_result_files_parse(out)
    table = collect_results(out)
    assert (table["status"] == "done").all() and table["q_m_s"].notna().all()
