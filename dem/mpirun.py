"""One section run under ``mpirun``: LIGGGHTS domain decomposition along z, coupling summed.

``run_section_mpi(cfg, run_dir, np=N)`` launches::

    mpirun --allow-run-as-root --bind-to none -np N python3 -m dem.mpirun RUN_DIR

Every rank opens LIGGGHTS on ``MPI.COMM_WORLD`` (``lammps_open`` with the mpi4py
communicator, dem/library.py) and runs :func:`dem.run.run_section_inprocess` — or, with
checkpoints, the same function with ``checkpoint_every_s`` — with ``comm`` set. The deck
says ``processors 1 1 *`` (``protocol.processors_z`` ranks along z, default all), so each rank
owns a slab of the tube; there is no ``balance`` command in LIGGGHTS 3.8.0 (and
``processors`` only chooses the grid, never where it cuts), hence slabs of equal height. To
give the ranks equal work anyway, dem/run.py moves the periodic z window after settling
(:meth:`dem.deck.Deck.balance_shift_m`): same period, so the same recycling and physics, but
cuts where the settled bed's beads (a bead in the cone counted with the mesh wall's extra
cost) split evenly; ``summary.json`` records ``beads_per_rank`` and ``window_shift_m``
(``GRANPIPE_MPI_BALANCE=0``: the unshifted box, for comparisons). The air coupling
(coupling/hook.py) bins each rank's own beads and sums the bins with ``Allreduce`` before
solving the (tiny, replicated) 1D air column, then applies forces to its own beads: identical
physics to a serial run, up to floating-point summation order.

Failures: a LIGGGHTS error ends every rank (``Error::all`` → exit, ``Error::one`` →
``MPI_Abort``); a Python exception on any rank is printed and turned into ``MPI_Abort``, so
the job never hangs with one rank dead. The parent sees the ``mpirun`` exit status and raises
:class:`dem.worker.EngineError` with the ``ERROR:`` line and the tails of the LIGGGHTS log,
screen and ``mpirun.out`` (all ranks' stdout/stderr).

Priority: mpirun's session gets the caller's autogroup nice value (:func:`keep_autogroup_nice`),
so the ranks run at the priority of the process that launched them.

Signals: mpirun runs in its own session (a Ctrl-C in the terminal reaches the parent only,
which then stops the job), behind an exec wrapper that sets ``PR_SET_PDEATHSIG`` = SIGTERM
(:func:`die_with_parent`), so even a SIGKILLed parent takes mpirun and its ranks with it; an
interrupted parent SIGTERMs mpirun's process group and SIGKILLs it 5 s later
(tests/dem/test_faults.py).

The job description is ``RUN_DIR/mpi_job.json`` (config mapping, cache, extra commands,
hooks, checkpoint settings), written atomically before the launch.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["run_section_mpi", "mpirun_command", "JOB_FILE"]

JOB_FILE = "mpi_job.json"
MPIRUN_OUT = "mpirun.out"


def mpirun_command(np_: int, run_dir, mpirun: str | None = None) -> list[str]:
    """The launch command line for ``np_`` ranks (oversubscribes only beyond the core count)."""
    exe = mpirun or shutil.which("mpirun") or "mpirun"
    # yield when idle: on a shared machine a rank busy-polling in a collective steals the
    # core its partner needs (many times slower per step under load; README).
    cmd = [exe, "--allow-run-as-root", "--bind-to", "none", "--mca", "mpi_yield_when_idle", "1",
           "-np", str(int(np_))]
    if int(np_) > (os.cpu_count() or 1):
        cmd.append("--oversubscribe")
    return cmd + [sys.executable, "-m", "dem.mpirun", str(run_dir)]


# exec'd in front of mpirun: the kernel sends mpirun SIGTERM when the process that launched it
# dies, even by SIGKILL (PR_SET_PDEATHSIG survives execve), and mpirun then ends its ranks; so
# a killed `granpipe dem run --np N` or batch worker leaves no orphan mpirun and no ranks
_DIE_WITH_PARENT = (
    "import ctypes, os, signal, sys\n"
    "ppid = int(sys.argv[1])\n"
    "ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)\n"
    "if os.getppid() != ppid:\n"
    "    sys.exit(1)\n"
    "os.execvp(sys.argv[2], sys.argv[2:])\n")


def die_with_parent(cmd: list[str]) -> list[str]:
    """``cmd`` prefixed so that it is sent SIGTERM when this process dies (Linux)."""
    return [sys.executable, "-c", _DIE_WITH_PARENT, str(os.getpid())] + list(cmd)


def autogroup_nice(pid="self") -> int | None:
    """The nice value of ``pid``'s scheduler autogroup (Linux ``/proc/PID/autogroup``); None
    without autogroups.

    A process still in the boot-time default group (never in a new session since boot, as
    under some container runtimes) reads an empty file: that group is the root task group,
    whose weight is nice 0's."""
    try:
        text = Path(f"/proc/{pid}/autogroup").read_text()
    except OSError:
        return None
    if not text.strip():
        return 0
    try:
        return int(text.split("nice")[1])
    except (IndexError, ValueError):
        return None


def keep_autogroup_nice(pid: int) -> None:
    """Give the new session of ``pid`` this process's autogroup nice value.

    With autogroup scheduling (Linux) every session is one scheduling group, and a new one
    starts at nice 0: mpirun's own session (for signals, above) would otherwise run the ranks
    at a priority the caller never chose, above a niced batch or below a prioritised one.
    Best effort: without autogroups or the permission, nothing changes."""
    mine = autogroup_nice()
    if mine is None or mine == autogroup_nice(pid):
        return
    try:
        Path(f"/proc/{pid}/autogroup").write_text(str(mine))
    except OSError:
        pass


def run_section_mpi(cfg, run_dir, *, np: int, cache_dir=None, use_cache: bool = True,
                    extra_commands=(), setup: str | None = None, setup_kwargs=None, hook_paths=(),
                    timeout_s=None, resume: bool = False,
                    checkpoint_every_s: float | None = None) -> dict:
    """Run ``cfg`` on ``np`` MPI ranks into ``run_dir``; return summary.json's contents.

    Parameters
    ----------
    np : int
        Number of ranks (≥ 1).
    setup, setup_kwargs, hook_paths
        How every rank builds its config and hooks (:func:`dem.hooks.build_section`).
    checkpoint_every_s : float or None
        Simulated seconds between checkpoints (dem/checkpoint.py); None: no checkpoints
        (unless ``resume`` finds one, which implies the default interval).
    resume : bool
        Continue from the run directory's checkpoint (same np only).

    Raises
    ------
    EngineError
        mpirun exited non-zero (LIGGGHTS error, abort, crash) or timed out.
    """
    from continuum.validate import require_range
    from dem.output import atomic_write_json
    from dem.worker import EngineError, _log_tails, log_error_line

    require_range("--np", np, 1, 4096)
    run_dir = Path(run_dir).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    if resume and checkpoint_every_s is None:
        from dem.checkpoint import DEFAULT_INTERVAL_S
        checkpoint_every_s = DEFAULT_INTERVAL_S
    atomic_write_json(run_dir / JOB_FILE, {
        "config": cfg.to_mapping(), "cache_dir": str(cache_dir) if cache_dir else None,
        "use_cache": bool(use_cache), "extra_commands": list(extra_commands),
        "setup": setup, "setup_kwargs": dict(setup_kwargs or {}),
        "hook_paths": list(hook_paths), "checkpoint_every_s": checkpoint_every_s,
        "resume": bool(resume)})
    summary_path = run_dir / "summary.json"
    t_launch = time.time()
    log_files = (run_dir / "log.liggghts", run_dir / "screen.txt", run_dir / MPIRUN_OUT)
    with open(run_dir / MPIRUN_OUT, "wb") as out:
        proc = subprocess.Popen(die_with_parent(mpirun_command(np, run_dir)), stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)
        keep_autogroup_nice(proc.pid)
        try:
            rc = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            raise EngineError(f"mpirun (np={np}) timed out after {timeout_s} s",
                              log_error_line(*log_files), _log_tails(log_files), None) from None
        except BaseException:
            _stop_group(proc)                       # never leave ranks behind
            raise
    if rc != 0:
        raise EngineError(f"mpirun (np={np}) exited with status {rc}", log_error_line(*log_files),
                          _log_tails(log_files), rc)
    if not summary_path.exists() or summary_path.stat().st_mtime < t_launch - 1:
        raise EngineError(f"mpirun (np={np}) finished without writing {summary_path}",
                          log_error_line(*log_files), _log_tails(log_files), rc)
    return json.loads(summary_path.read_text())


def _stop_group(proc, grace_s: float = 5.0) -> None:
    """SIGTERM mpirun's process group (mpirun forwards it to the ranks), SIGKILL after
    ``grace_s``; reap mpirun."""
    for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, None)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=wait_s)
            # the ranks share mpirun's group: make sure none outlived it
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            break
        except subprocess.TimeoutExpired:
            continue
    proc.wait()


def _rank_main(run_dir: str) -> int:
    """Body of every rank (``python -m dem.mpirun RUN_DIR``)."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    try:
        from dem.hooks import build_section
        from dem.output import atomic_write_json
        from dem.run import run_section_inprocess

        run_dir = Path(run_dir)
        job = json.loads((run_dir / JOB_FILE).read_text())
        cfg, hooks = build_section(job["config"], job["setup"], job["setup_kwargs"], job["hook_paths"])
        progress = None
        if comm.Get_rank() == 0:
            last = [0.0]

            def progress(rec):
                if time.monotonic() - last[0] >= 1.0:
                    last[0] = time.monotonic()
                    atomic_write_json(run_dir / "progress.json", dict(rec, nprocs=comm.Get_size()))
        kwargs = dict(cache_dir=job["cache_dir"], use_cache=job["use_cache"], hooks=hooks,
                      progress=progress, comm=comm, extra_commands=tuple(job["extra_commands"]))
        if job.get("checkpoint_every_s"):
            run_section_inprocess(cfg, run_dir, checkpoint_every_s=job["checkpoint_every_s"],
                                  resume=job["resume"], **kwargs)
        else:
            run_section_inprocess(cfg, run_dir, **kwargs)
    except BaseException:  # noqa: BLE001 — one dead rank must end the whole job
        import traceback
        traceback.print_exc()
        sys.stderr.flush()
        comm.Abort(1)
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print("usage: mpirun -np N python3 -m dem.mpirun RUN_DIR", file=sys.stderr)
        raise SystemExit(2)
    raise SystemExit(_rank_main(sys.argv[1]))
