"""Run a LIGGGHTS engine in a child process, so that its crashes become Python exceptions.

Why a child process (and not signal handlers, atexit or a C-level hook)
-----------------------------------------------------------------------
LIGGGHTS 3.8.0 has no exceptions mode. Measured (LIGGGHTS-NOTES and tests/dem):

- an input error or a lost atom → ``Error::all`` → ``MPI_Finalize`` + ``exit(1)``: the calling
  process ends with status 1, ``atexit`` handlers do not run, unflushed output is lost;
- other paths (neighbor-list overflow, ``Error::one``) → ``MPI_Abort``: killed, message on
  screen only;
- bad memory access → SIGSEGV.

``exit`` cannot be intercepted from Python without replacing libc's ``exit`` for the whole
process, and after ``MPI_Finalize`` MPI cannot be used again anyway — so the only robust
boundary is a process. :func:`call_in_worker` starts a fresh interpreter (no inherited MPI
or LIGGGHTS state, no fork of a threaded parent), runs the target there and talks to it over
pipes (progress records, then the result or a pickled Python exception).
If the child dies instead, the parent reads the LIGGGHTS log and screen files of the run
(``thermo_modify flush yes`` keeps their tails current), extracts the ``ERROR:`` line and
raises :class:`EngineError` with the exit status and the log tail. A batch that calls this
survives any engine failure; results already written (atomically) stay intact.

Cost: one interpreter start + import (≈ 0.5 s) per run — nothing next to a DEM run.

Under ``mpirun`` (a communicator with several ranks) a child process cannot join the MPI
job; there :func:`dem.run.run_section_inprocess` runs in the rank processes directly and an
engine failure ends the MPI job, which the batch layer sees as the ``mpirun`` exit status of
its subprocess.
"""
from __future__ import annotations

import re
import traceback
from pathlib import Path

__all__ = ["EngineError", "call_in_worker", "run_commands", "log_error_line"]

_ERROR_RE = re.compile(r"^(ERROR.*)$", re.MULTILINE)


class EngineError(RuntimeError):
    """LIGGGHTS failed (process exit, abort, crash, or an error raised inside the run).

    Attributes
    ----------
    error_line : str or None
        The ``ERROR: ...`` line of the LIGGGHTS log/screen, if any.
    log_tail : str
        Last lines of the LIGGGHTS log (and screen).
    exitcode : int or None
        Exit status of the worker (negative: killed by that signal); None if it raised.
    """

    def __init__(self, message, error_line=None, log_tail="", exitcode=None):
        self.error_line = error_line
        self.log_tail = log_tail
        self.exitcode = exitcode
        detail = f"{message}"
        if error_line:
            detail += f"\n  LIGGGHTS: {error_line}"
        if log_tail:
            detail += "\n  --- log tail ---\n" + "\n".join("  " + ln for ln in log_tail.splitlines())
        super().__init__(detail)


def _tail(path: Path, n_lines: int) -> str:
    try:
        with open(path, "rb") as fh:
            fh.seek(0, 2)
            size = fh.tell()
            fh.seek(max(0, size - 200 * n_lines))
            text = fh.read().decode(errors="replace")
    except OSError:
        return ""
    return "\n".join(text.splitlines()[-n_lines:])


def log_error_line(*paths) -> str | None:
    """Last ``ERROR...`` line found in the given log/screen files (None if none)."""
    found = None
    for p in paths:
        text = _tail(Path(p), 400)
        hits = _ERROR_RE.findall(text)
        if hits:
            found = hits[-1].strip()
    return found


def _die_with_parent() -> None:
    """Linux: have the kernel SIGKILL this worker if its parent dies (no orphaned engines)."""
    import ctypes
    import os
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:          # the parent died before prctl took effect
        os._exit(1)


def _child_entry(in_fd: int, out_fd: int) -> None:
    """Child side: read (target, args, kwargs) from ``in_fd``, send records to ``out_fd``."""
    from multiprocessing.connection import Connection

    from dem.hooks import load_object

    _die_with_parent()
    with Connection(in_fd, writable=False) as inp:
        target, args, kwargs = inp.recv()
    conn = Connection(out_fd, readable=False)
    try:
        func = load_object(target) if isinstance(target, str) else target

        def progress(record):
            conn.send(("progress", record))

        if kwargs.pop("_progress", False):
            kwargs["progress"] = progress
        result = func(*args, **kwargs)
        conn.send(("result", result))
    except BaseException as err:  # noqa: BLE001 — everything must reach the parent
        tb = traceback.format_exc()
        try:
            conn.send(("exception", (err, tb)))
        except Exception:  # unpicklable exception: send its text
            conn.send(("exception", (RuntimeError(f"{type(err).__name__}: {err}"), tb)))
    finally:
        conn.close()


def call_in_worker(target, *args, log_files=(), progress=None, timeout_s=None, **kwargs):
    """Call ``target(*args, **kwargs)`` in a fresh child interpreter and return its result.

    The child is ``python -c 'from dem.worker import _child_entry; ...'`` connected by two
    pipes (multiprocessing Connections): unlike multiprocessing's ``spawn`` it does not
    re-import the caller's ``__main__``, so scripts without a ``__main__`` guard work.

    Parameters
    ----------
    target : str or callable
        ``"module:function"`` or a module-level function importable in the child.
    log_files : sequence of path
        LIGGGHTS log/screen files of the engine the target uses (read if the child dies).
    progress : callable(dict) or None
        Receives progress records; passed to the target as its ``progress`` keyword.
    timeout_s : float or None
        Kill the child after this wall time (EngineError).

    Raises
    ------
    EngineError
        The child died (LIGGGHTS exit/abort/crash), timed out, or raised an engine-side error.
    ParameterError
        Re-raised from the child as is (bad input found there, e.g. by coupling's parser).
    """
    import os
    import subprocess
    import sys
    import time as _time
    from multiprocessing.connection import Connection

    from continuum.validate import ParameterError

    if progress is not None:
        kwargs["_progress"] = True
    in_r, in_w = os.pipe()
    out_r, out_w = os.pipe()
    code = f"from dem.worker import _child_entry; _child_entry({in_r}, {out_w})"
    # the child's stdout (LIGGGHTS prints its banner, e.g. "version 3 8", and screen output
    # there) goes to our stderr: the parent's stdout carries only what the CLI prints (one
    # JSON object with --json)
    proc = subprocess.Popen([sys.executable, "-c", code], pass_fds=(in_r, out_w),
                            stdout=_stderr_fd())
    os.close(in_r)
    os.close(out_w)
    to_child = Connection(in_w, readable=False)
    from_child = Connection(out_r, writable=False)
    outcome, result = None, None
    t_start = _time.monotonic()
    try:
        try:
            to_child.send((target, args, kwargs))
        except BrokenPipeError:
            pass
        to_child.close()
        while True:
            if timeout_s is not None and _time.monotonic() - t_start > timeout_s:
                proc.kill()
                proc.wait()
                raise EngineError(f"worker timed out after {timeout_s} s", log_error_line(*log_files),
                                  _log_tails(log_files), proc.returncode)
            if from_child.poll(0.5):
                try:
                    kind, payload = from_child.recv()
                except EOFError:          # child closed its end: it is exiting or dead
                    break
                if kind == "progress":
                    if progress is not None:
                        progress(payload)
                    continue
                outcome, result = kind, payload
                break
            if proc.poll() is not None and not from_child.poll(0):
                break
    except BaseException:
        # interrupted (SIGTERM/SIGINT → KeyboardInterrupt in the CLI) or failing here: the
        # child must not outlive the call
        _stop_child(proc)
        from_child.close()
        raise
    try:
        proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    finally:
        from_child.close()
    if outcome == "result":
        return result
    if outcome == "exception":
        err, tb = result
        if isinstance(err, (ParameterError, KeyboardInterrupt, OSError)):
            # bad input, an interrupt, or the machine (disk full, run directory gone): as is
            raise err
        raise EngineError(f"worker raised {type(err).__name__}: {err}\n{tb}", log_error_line(*log_files),
                          _log_tails(log_files), None) from err
    status = proc.returncode
    how = f"killed by signal {-status}" if status is not None and status < 0 else f"exit status {status}"
    raise EngineError(f"LIGGGHTS worker died ({how})", log_error_line(*log_files),
                      _log_tails(log_files), status)


def _stderr_fd():
    """File descriptor 2 if this process has one open, else None (inherit stdout)."""
    import os
    try:
        os.fstat(2)
        return 2
    except OSError:
        return None


def _stop_child(proc, grace_s: float = 5.0) -> None:
    """SIGTERM the child, SIGKILL it after ``grace_s``, and reap it."""
    import subprocess
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _log_tails(files, n_lines: int = 25) -> str:
    parts = []
    for f in files:
        text = _tail(Path(f), n_lines)
        if text:
            parts.append(f"[{Path(f).name}]\n{text}")
    return "\n".join(parts)


def _run_commands_child(commands, log_path):
    from dem.engine import Engine

    with Engine(log_path) as engine:
        engine.commands(commands)
        return {"natoms": engine.natoms, "step": engine.step}


def run_commands(commands, run_dir, timeout_s=None) -> dict:
    """Issue ``commands`` to a fresh engine in a worker; return natoms and step at the end."""
    run_dir = Path(run_dir).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    log = run_dir / "log.liggghts"
    return call_in_worker(_run_commands_child, list(commands), str(log),
                          log_files=(log, run_dir / "screen.txt"), timeout_s=timeout_s)
