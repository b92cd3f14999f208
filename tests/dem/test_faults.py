"""Faults with real processes: signals, a killed parent, two batches on one directory, a
full disk. Nothing of a run may be left running, a rerun resumes with nothing lost, and no
half-written result file is left.

Every test drives the real ``granpipe`` command in its own session (so a signal reaches only
the process it is sent to, as a user's ``kill PID`` would) on a 1.5 mm section (≈ 3.3k beads)
whose settled packing is cached once per module. Processes are found as descendants of the
``granpipe`` process while it runs (``/proc``), and must all be gone after it ends.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.engine, pytest.mark.slow]

CONFIG = """\
[material]
youngs_modulus_pa = 1.0e6
wall_youngs_modulus_pa = 1.0e6

[geometry]
section_length_m = 1.5e-3
aperture_m = 1.5e-3
headroom_m = 2e-3

[protocol]
flow_s = 0.012
static_s = 2e-3
settle_min_s = 0.01

[output]
snapshot_interval_s = 0.0
"""
EVERY_S = "0.002"        # checkpoint interval, simulated s (≈ 500 steps)


def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def granpipe(*args, **kw):
    """Start ``granpipe ARGS`` in a new session; stdout/stderr to files beside ``cwd``."""
    cwd = Path(kw.pop("cwd"))
    tag = kw.pop("tag", "p")
    out = open(cwd / f"{tag}.stdout", "wb")
    err = open(cwd / f"{tag}.stderr", "wb")
    env = kw.pop("env", None) or _env()
    return subprocess.Popen([sys.executable, "-m", "validation.cli", *map(str, args)], cwd=cwd,
                            stdout=out, stderr=err, env=env, start_new_session=True, **kw)


def _proc_table():
    table = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        rest = stat[stat.rindex(")") + 2:].split()
        table[int(entry)] = (rest[0], int(rest[1]), cmd)      # state, ppid, command line
    return table


def descendants(pid):
    """{pid: command line} of every live descendant of ``pid``."""
    table = _proc_table()
    children = {}
    for p, (_state, ppid, _cmd) in table.items():
        children.setdefault(ppid, []).append(p)
    out, todo = {}, [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            if table[c][0] != "Z":
                out[c] = table[c][2]
            todo.append(c)
    return out


def alive(pids):
    table = _proc_table()
    return {p: table[p][2] for p in pids if p in table and table[p][0] != "Z"}


def wait_for(predicate, timeout_s, what):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def wait_gone(pids, timeout_s=20.0):
    t0 = time.monotonic()
    while alive(pids) and time.monotonic() - t0 < timeout_s:
        time.sleep(0.2)
    return alive(pids)


def checkpoint_step(run_dir):
    try:
        return json.loads((Path(run_dir) / "checkpoint" / "checkpoint.json").read_text())["step"]
    except (OSError, ValueError, KeyError):
        return None


def watch_engine_processes(proc, want, timeout_s=90.0):
    """Descendants of ``proc`` once ``want(descendants)`` holds (all of them, gathered over
    time: a short-lived one is remembered too)."""
    seen = {}

    def ready():
        d = descendants(proc.pid)
        seen.update(d)
        assert proc.poll() is None, f"granpipe exited early ({proc.returncode})"
        return want(d)

    wait_for(ready, timeout_s, "the engine processes")
    return seen


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """Module directory with the config, a settled packing cache (serial), and a reference
    uninterrupted checkpointed run."""
    d = tmp_path_factory.mktemp("faults")
    (d / "fault.toml").write_text(CONFIG)
    ref = granpipe("dem", "run", "fault.toml", "--out", "ref", "--cache-dir", "cache", "--quiet",
                   "--json", "--checkpoint-every-s", EVERY_S, cwd=d, tag="ref")
    assert ref.wait(timeout=280) == 0, (d / "ref.stderr").read_text()[-3000:]
    return d


def _summary(run_dir):
    return json.loads((Path(run_dir) / "summary.json").read_text())


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_to_dem_run_leaves_nothing_and_resume_loses_nothing(work, sig):
    name = f"sig{int(sig)}"
    p = granpipe("dem", "run", "fault.toml", "--out", name, "--cache-dir", "cache", "--quiet",
                 "--checkpoint-every-s", EVERY_S, cwd=work, tag=name)
    kids = watch_engine_processes(p, lambda d: d and checkpoint_step(work / name))
    assert any("_child_entry" in c for c in kids.values()), kids     # the LIGGGHTS worker
    p.send_signal(sig)
    assert p.wait(timeout=30) == 128 + int(sig)
    assert not wait_gone(kids), f"left running: {alive(kids)}"
    err = (work / f"{name}.stderr").read_text()
    assert f"interrupted by {sig.name}" in err and "Traceback" not in err, err[-2000:]
    assert not (work / name / "summary.json").exists()
    assert not list((work / name).glob("**/.*tmp*")), "half-written temp files left"
    # the rerun resumes from the checkpoint and ends exactly where the uninterrupted run did
    r = granpipe("dem", "run", "fault.toml", "--out", name, "--cache-dir", "cache", "--quiet",
                 "--resume", "--checkpoint-every-s", EVERY_S, cwd=work, tag=name + "-resume")
    assert r.wait(timeout=200) == 0, (work / f"{name}-resume.stderr").read_text()[-3000:]
    s, ref = _summary(work / name), _summary(work / "ref")
    assert s["resumed_from_step"] > 0
    assert s["outlet"]["mass_out_total_kg"] == ref["outlet"]["mass_out_total_kg"]
    assert s["n_beads_end"] == ref["n_beads_end"]


def test_sigkill_of_dem_run_kills_its_worker(work):
    p = granpipe("dem", "run", "fault.toml", "--out", "kill1", "--cache-dir", "cache", "--quiet",
                 cwd=work, tag="kill1")
    kids = watch_engine_processes(p, lambda d: any("_child_entry" in c for c in d.values())
                                  and (work / "kill1" / "log.liggghts").exists())
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=10)
    assert not wait_gone(kids), f"orphans: {alive(kids)}"


def _mpi_available():
    import shutil
    return shutil.which("mpirun") is not None


def _ranks(d):
    return [pid for pid, c in d.items() if "dem.mpirun" in c and "mpirun " not in c.split("python")[0]]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_signal_to_np2_run_leaves_no_mpirun_and_no_rank(work, sig):
    if not _mpi_available():
        pytest.skip("needs mpirun (installed in CI, where this skip fails the run)")
    name = f"np2-{int(sig)}"
    p = granpipe("dem", "run", "fault.toml", "--out", name, "--cache-dir", "cache", "--quiet",
                 "--np", "2", "--checkpoint-every-s", EVERY_S, cwd=work, tag=name)
    # both ranks up and LIGGGHTS running (a log exists)
    kids = watch_engine_processes(
        p, lambda d: sum(1 for c in d.values() if "-m dem.mpirun" in c and "--allow-run-as-root" not in c) >= 2
        and (work / name / "log.liggghts").exists(), timeout_s=120)
    assert any("mpirun" in c and "--allow-run-as-root" in c for c in kids.values()), kids
    p.send_signal(sig)
    p.wait(timeout=30)
    if sig == signal.SIGTERM:
        assert p.returncode == 128 + int(sig)
    assert not wait_gone(kids), f"left running: {alive(kids)}"


def test_resume_of_an_interrupted_np2_run(work):
    if not _mpi_available():
        pytest.skip("needs mpirun (installed in CI, where this skip fails the run)")
    p = granpipe("dem", "run", "fault.toml", "--out", "np2r", "--cache-dir", "cache", "--quiet",
                 "--np", "2", "--checkpoint-every-s", EVERY_S, cwd=work, tag="np2r")
    kids = watch_engine_processes(p, lambda d: checkpoint_step(work / "np2r"), timeout_s=200)
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=30) == 128 + signal.SIGTERM
    assert not wait_gone(kids), f"left running: {alive(kids)}"
    step = checkpoint_step(work / "np2r")
    r = granpipe("dem", "run", "fault.toml", "--out", "np2r", "--cache-dir", "cache", "--quiet",
                 "--np", "2", "--resume", cwd=work, tag="np2r-resume")
    assert r.wait(timeout=200) == 0, (work / "np2r-resume.stderr").read_text()[-3000:]
    s = _summary(work / "np2r")
    assert s["resumed_from_step"] >= step
    assert s["n_beads_end"] == _summary(work / "ref")["n_beads_end"]


SWEEP = """\
[batch]
cache_dir = "{cache}"
analyse = false

[base]
material = {{youngs_modulus_pa = 1.0e6, wall_youngs_modulus_pa = 1.0e6}}
geometry = {{section_length_m = 1.5e-3, headroom_m = 2e-3}}
protocol = {{flow_s = 0.05, static_s = 2e-3, settle_min_s = 0.01}}
output = {{snapshot_interval_s = 0.0}}

[grid]
"geometry.aperture_m" = [1.4e-3, 1.5e-3]
"run.checkpoint_interval_s" = [0.002]
"""
# flow_s: long enough that the engines are still running when the signal comes, after the
# second batch's refusal has been checked (with 12 ms of flow an unloaded machine finished
# both engines within that check, and the rerun had no checkpoint to resume from)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_to_batch_with_2_workers_and_a_second_batch_refused(work, sig):
    name = f"batch{int(sig)}"
    (work / f"{name}.toml").write_text(SWEEP.format(cache=work / "bcache"))
    out = work / name
    p = granpipe("batch", f"{name}.toml", "--out", name, "--workers", "2", "--no-report",
                 cwd=work, tag=name)

    def both_running(d):
        return sum(1 for c in d.values() if "_child_entry" in c) >= 2 and any(
            checkpoint_step(r) for r in out.glob("run-*"))

    kids = watch_engine_processes(p, both_running, timeout_s=240)
    # a second batch on the same directory is refused, and touches nothing of the first's
    # (the first keeps writing meanwhile: compare what only a batch start would write)
    before = [(out / n).read_bytes() for n in ("batch.json", "batch.lock")]
    second = subprocess.run([sys.executable, "-m", "validation.cli", "batch", f"{name}.toml",
                             "--out", name, "--workers", "2"], cwd=work, env=_env(),
                            capture_output=True, text=True, timeout=60)
    assert second.returncode == 2, second.stderr[-2000:]
    assert "is in use by granpipe batch pid" in second.stderr.strip().splitlines()[-1]
    assert [(out / n).read_bytes() for n in ("batch.json", "batch.lock")] == before
    assert f"pid {p.pid} " in (out / "batch.lock").read_text()
    p.send_signal(sig)
    assert p.wait(timeout=60) == 128 + int(sig), (work / f"{name}.stderr").read_text()[-3000:]
    assert not wait_gone(kids, 30), f"left running: {alive(kids)}"
    # rerun: both runs finish, resuming what had a checkpoint
    r = granpipe("batch", f"{name}.toml", "--out", name, "--workers", "2", "--no-report",
                 "--json", cwd=work, tag=name + "-again")
    assert r.wait(timeout=280) == 0, (work / f"{name}-again.stderr").read_text()[-3000:]
    outcome = json.loads((work / f"{name}-again.stdout").read_text())
    assert outcome["n_done"] == 2 and outcome["n_failed"] == 0
    statuses = [json.loads((d / "status.json").read_text()) for d in out.glob("run-*")]
    assert any(s.get("resumed_from_checkpoint") for s in statuses), statuses


def test_disk_full_mid_run_is_one_line_and_writes_no_half_file(work):
    """RLIMIT_FSIZE stands in for a full disk (EFBIG where ENOSPC would be; the same write
    path): the run dies at its first large write (the snapshots) with one line, exit 1, and
    neither summary.json nor a temp file is left."""
    import resource

    # 12 segments: the cone's ASCII STL is ≈ 70 kB (280 kB at the default 48), so the deck,
    # meshes and settled.npz (≈ 120 kB) fit under the limit and the first VTU snapshot
    # (≈ 200 kB, written right after the settle) does not
    cfg = CONFIG.replace("snapshot_interval_s = 0.0", "snapshot_interval_s = 0.002").replace(
        "headroom_m = 2e-3", "headroom_m = 2e-3\nmesh_segments = 12")
    (work / "full.toml").write_text(cfg)
    limit = 150_000          # bytes per file

    def small_disk():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)     # write() fails with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    # PMIx's shared-memory store is a file of several 100 kB that the limit would refuse to
    # MPI_Init (the library initialises MPI even in serial): keep it in memory
    p = granpipe("dem", "run", "full.toml", "--out", "full", "--cache-dir", "cache", "--quiet",
                 "--no-cache", cwd=work, tag="full", preexec_fn=small_disk,
                 env=dict(_env(), PMIX_MCA_gds="hash"))
    assert p.wait(timeout=120) == 1, (work / "full.stderr").read_text()[-3000:]
    err = (work / "full.stderr").read_text()
    assert "Traceback" not in err, err[-3000:]
    last = err.strip().splitlines()[-1]
    assert last.startswith("granpipe: error: File too large"), last
    assert "snapshots/particles_" in last, last          # mid-run, after the settle
    assert (work / "full" / "settled.npz").exists()
    assert not (work / "full" / "summary.json").exists()
    assert not [f for f in (work / "full").rglob("*") if ".tmp" in f.name], \
        sorted(str(f) for f in (work / "full").rglob("*"))


def test_dem_run_json_from_a_cached_packing_prints_exactly_one_json_object(work):
    """LIGGGHTS' banner ("version 3 8") and screen output must not reach stdout."""
    p = granpipe("dem", "run", "fault.toml", "--out", "json1", "--cache-dir", "cache", "--quiet",
                 "--json", cwd=work, tag="json1")
    assert p.wait(timeout=200) == 0, (work / "json1.stderr").read_text()[-3000:]
    text = (work / "json1.stdout").read_text()
    summary = json.loads(text)                 # the whole of stdout is one JSON object
    assert text.strip().count("\n") == 0
    assert summary["from_cache"] is True and summary["n_beads_end"] > 0
