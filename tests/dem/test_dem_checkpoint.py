"""A coupled run killed mid-way (SIGKILL) — in the flow stage, in the blocked stage after the
arch closed the outlet, or in the flow stage after the arch was released again — resumes from
its checkpoint to the same final state.

LIGGGHTS-NOTES: resuming from write_restart/read_restart is bit-identical in serial runs, so
the comparison is exact (positions of the last snapshot, every recorded air field, the outlet
series), not statistical.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import meshio
import numpy as np
import pytest

from dem.checkpoint import COMMIT_FILE, read_checkpoint

TINY = """
[material]
diameters_m = [0.5e-3, 0.55e-3]
number_weights = [0.5, 0.5]
[geometry]
section_length_m = 4e-3
aperture_m = 2.6e-3
[time]
rayleigh_fraction = 0.3
[protocol]
settle_min_s = 0.005
settle_velocity_m_s = 0.02
static_s = 0.002
flow_s = 0.03
blocked_s = 0.015
[output]
snapshot_interval_s = 0.01
[air]
bin_width_m = 1e-3
"""
EVERY_S = 0.005


def _run(cfg, out, cache, resume=False, **popen):
    cmd = [sys.executable, "-m", "validation.cli", "dem", "run", str(cfg), "--out", str(out), "--quiet",
           "--checkpoint-every-s", str(EVERY_S), "--cache-dir", str(cache)] + (["--resume"] if resume else [])
    return subprocess.Popen(cmd, start_new_session=True, **popen)


@pytest.mark.engine
@pytest.mark.slow
@pytest.mark.parametrize("kill_stage, release", [("flow", 0), ("blocked", 0), ("flow", 1)])
def test_killed_coupled_run_resumes_bit_identically(tmp_path, kill_stage, release):
    """(``release`` 1: the second flow stage of a run with protocol.releases = 2, after the
    arch was released again.)"""
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY if not release else
                   TINY.replace("blocked_s = 0.015", "blocked_s = 0.015\nreleases = 2"))
    cache = tmp_path / "cache"
    a, b = tmp_path / "uninterrupted", tmp_path / "killed"
    assert _run(cfg, a, cache).wait() == 0          # settles and caches the bed, then runs
    assert json.loads((a / "summary.json").read_text())["checkpoints"]["written"] >= 5

    proc = _run(cfg, b, cache)
    commit = b / "checkpoint" / COMMIT_FILE
    rec = None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            rec = json.loads(commit.read_text())
            if (rec["stage"] == kill_stage and rec["done_steps"] > 0
                    and rec["summary"].get("release", 0) == release):
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.02)
    assert proc.poll() is None, "run finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)             # the CLI process and its engine child
    proc.wait()
    assert not (b / "summary.json").exists()
    ck = read_checkpoint(b)                         # the last commit is complete and consistent
    assert ck is not None and ck["stage"] == kill_stage and ck["step"] >= rec["step"]
    # the commit's files are there; anything else is an earlier checkpoint's, which the kill
    # caught between the commit and the clean-up that follows it (the next commit removes it)
    names = {p.name for p in (b / "checkpoint").iterdir() if not p.name.startswith(".")}
    committed = {COMMIT_FILE, ck["restart"], *ck["states"]}
    assert committed <= names
    assert all(int(n.split(".")[1]) < ck["step"] for n in names - committed), names - committed

    assert _run(cfg, b, cache, resume=True).wait() == 0
    sa = json.loads((a / "summary.json").read_text())
    sb = json.loads((b / "summary.json").read_text())
    assert sb["resumed_from_step"] == ck["step"]
    assert (b / "log.part1.liggghts").exists()      # the killed segment's log is kept
    # identical final state: last particle snapshot, every air field, the outlet series
    last = sorted(p.name for p in (a / "snapshots").glob("*.vtu"))[-1]
    pa, pb = meshio.read(a / "snapshots" / last), meshio.read(b / "snapshots" / last)
    assert np.array_equal(pa.points, pb.points)
    assert np.array_equal(pa.point_data["velocity_m_s"], pb.point_data["velocity_m_s"])
    with np.load(a / "fields.npz") as fa, np.load(b / "fields.npz") as fb:
        for key in ("time_s", "particle_fraction", "grain_velocity_m_s", "pressure_pa", "air_flux_m_s"):
            assert np.array_equal(fa[key], fb[key]), key
    # outlet series: row 0 is the setup sample, whose base load depends on whether the bed
    # was just settled (run a) or read from the packing cache (run b) — dem/run.py skips it
    rows_a = (a / "outlet_flow.csv").read_text().splitlines()
    rows_b = (b / "outlet_flow.csv").read_text().splitlines()
    assert rows_a[0] == rows_b[0] and rows_a[2:] == rows_b[2:] and len(rows_a) > 20
    assert (a / "probes.csv").read_text() == (b / "probes.csv").read_text()
    assert sa["outlet"] == sb["outlet"]
    assert sa["air"]["pressure_min_pa"] == sb["air"]["pressure_min_pa"]


@pytest.mark.engine
def test_checkpointed_runner_reproduces_dems_own_run(tmp_path):
    """dem/checkpoint.py runs dem/run.py's protocol with checkpoints added; with none due it
    must write exactly what dem's own runner writes (guards against the two drifting apart)."""
    from validation.sections import Launch, load_config, run_section

    cfg_path = tmp_path / "tiny.toml"
    cfg_path.write_text(TINY)
    cfg = load_config(cfg_path)
    cache = tmp_path / "cache"
    run_section(cfg, tmp_path / "warm", cache_dir=cache)           # both below start from the cache
    sd = run_section(cfg, tmp_path / "dem", cache_dir=cache)
    sc = run_section(cfg, tmp_path / "ck", Launch(checkpoint_every_s=1e3), cache_dir=cache)
    assert sc["checkpoints"]["written"] == 0
    volatile = {"wall_time_s", "particle_steps_per_s", "checkpoints", "settle_wall_s", "in_run_hooks"}
    assert set(sd) == set(sc) - {"checkpoints"}
    for key in set(sd) - volatile:
        assert sd[key] == sc[key], key
    for name in ("outlet_flow.csv", "probes.csv", "config.toml", "deck.liggghts", "layout.json"):
        assert (tmp_path / "dem" / name).read_text() == (tmp_path / "ck" / name).read_text(), name
    with np.load(tmp_path / "dem" / "fields.npz") as fa, np.load(tmp_path / "ck" / "fields.npz") as fb:
        assert set(fa.files) == set(fb.files)
        for key in fa.files:
            assert np.array_equal(fa[key], fb[key], equal_nan=True), key
