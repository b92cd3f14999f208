"""The one launcher of a section run: how it runs (here, in a worker, under MPI, checkpointed).

Every command, the batch and the demo run a section through :func:`launch_section`; what
differs between them is only a :class:`Launch` value. The run itself is always
:func:`dem.run.run_section_inprocess`; the launcher decides where it executes:

- ``Launch(in_process=True)``: in this process, with hooks built here (tests, benchmarks that
  time the loop itself);
- ``Launch()`` (default): in a child interpreter (:func:`dem.worker.call_in_worker`), so a
  LIGGGHTS crash becomes :class:`dem.worker.EngineError` instead of killing the caller;
- ``Launch(np=N)`` with N > 1: under ``mpirun`` (:func:`dem.mpirun.run_section_mpi`);
- ``checkpoint_every_s`` / ``resume`` with any of the above: checkpoints and resuming
  (:mod:`dem.checkpoint`).

Hooks are built where the run happens, by :func:`dem.hooks.build_section` from the config
mapping and the ``setup`` path the caller passes in (the application's hook builder, or none):
dem never names the packages above it.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from continuum.validate import ParameterError
from dem.checkpoint import DEFAULT_INTERVAL_S

__all__ = ["Launch", "launch_section"]


@dataclasses.dataclass(frozen=True)
class Launch:
    """How a section runs (module docstring).

    Attributes
    ----------
    np : int
        MPI ranks; > 1 runs under ``mpirun``.
    in_process : bool
        Run in this process instead of a worker (np = 1 only).
    checkpoint_every_s : float or None
        Simulated seconds between checkpoints; None: no checkpoints, unless ``resume``
        (which implies :data:`dem.checkpoint.DEFAULT_INTERVAL_S`).
    resume : bool
        Continue the run directory's last complete checkpoint if it has one.
    timeout_s : float or None
        Wall-clock limit of a worker or MPI run.
    """

    np: int = 1
    in_process: bool = False
    checkpoint_every_s: float | None = None
    resume: bool = False
    timeout_s: float | None = None

    def __post_init__(self):
        if not isinstance(self.np, int) or isinstance(self.np, bool) or self.np < 1:
            raise ParameterError("--np", self.np, "an integer >= 1")
        if self.checkpoint_every_s is not None and not self.checkpoint_every_s > 0:
            raise ParameterError("--checkpoint-every-s", self.checkpoint_every_s,
                                 "a positive number of seconds")
        if self.in_process and self.np > 1:
            raise ParameterError("np", self.np, "1 for an in-process run")

    @property
    def mode(self) -> str:
        """``"mpi"``, ``"inprocess"`` or ``"worker"``."""
        return "mpi" if self.np > 1 else "inprocess" if self.in_process else "worker"

    @property
    def interval_s(self) -> float | None:
        """The checkpoint interval actually used (None: no checkpoints)."""
        if self.checkpoint_every_s is None and self.resume:
            return DEFAULT_INTERVAL_S
        return self.checkpoint_every_s


def launch_section(cfg, run_dir, how: Launch = Launch(), *, setup: str | None = None,
                   setup_kwargs=None, hook_paths=(), cache_dir=None, use_cache: bool = True,
                   extra_commands=(), progress=None) -> dict:
    """Run the section ``cfg`` into ``run_dir`` the way ``how`` says; return its summary.

    Parameters
    ----------
    cfg : dem.config.SectionConfig
    run_dir : path
    how : Launch
    setup, setup_kwargs : str or None, dict
        ``"module:function"`` building ``(config, hooks)`` from the config mapping where the
        run happens (:func:`dem.hooks.build_section`); None: dem's tables only, no hooks.
    hook_paths : sequence of str
        Extra hooks as ``"module:Class"``, constructed as ``Class(section_config)``.
    cache_dir, use_cache : settled-packing cache (:func:`dem.run.default_cache_dir`)
    extra_commands : sequence of str
        LIGGGHTS commands issued right after the deck's physics.
    progress : callable(dict) or None
        Progress records (worker and in-process runs; an MPI run writes ``progress.json``).

    Returns
    -------
    dict
        The run's summary (also ``run_dir/summary.json``), with NaN where JSON has null.

    Raises
    ------
    dem.worker.EngineError
        LIGGGHTS failed, crashed or timed out (worker and MPI runs).
    """
    from dem.hooks import build_section

    run_dir = Path(run_dir).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    cache = str(cache_dir) if cache_dir else None
    checkpoint = {} if how.interval_s is None else {"checkpoint_every_s": float(how.interval_s),
                                                    "resume": bool(how.resume)}
    if how.mode == "mpi":
        from dem.mpirun import run_section_mpi

        summary = run_section_mpi(cfg, run_dir, np=how.np, cache_dir=cache, use_cache=use_cache,
                                  extra_commands=tuple(extra_commands), setup=setup,
                                  setup_kwargs=setup_kwargs, hook_paths=tuple(hook_paths),
                                  timeout_s=how.timeout_s, resume=how.resume,
                                  checkpoint_every_s=how.interval_s)
        return _nan_for_null(summary)
    if how.mode == "inprocess":
        from dem.run import run_section_inprocess

        cfg, hooks = build_section(cfg.to_mapping(), setup, setup_kwargs, hook_paths)
        return run_section_inprocess(cfg, run_dir, cache_dir=cache, use_cache=use_cache, hooks=hooks,
                                     progress=progress, extra_commands=tuple(extra_commands),
                                     **checkpoint)
    from dem.worker import call_in_worker

    return call_in_worker(_section_child, cfg.to_mapping(), str(run_dir), setup=setup,
                          setup_kwargs=dict(setup_kwargs or {}), hook_paths=tuple(hook_paths),
                          cache_dir=cache, use_cache=use_cache, extra_commands=tuple(extra_commands),
                          log_files=(run_dir / "log.liggghts", run_dir / "screen.txt"),
                          progress=progress, timeout_s=how.timeout_s, **checkpoint)


def _section_child(cfg_mapping, run_dir, setup=None, setup_kwargs=None, hook_paths=(), cache_dir=None,
                   use_cache=True, extra_commands=(), progress=None, **checkpoint):
    """Worker side of :func:`launch_section`: build config and hooks here, then run."""
    from dem.hooks import build_section
    from dem.run import run_section_inprocess

    cfg, hooks = build_section(cfg_mapping, setup, setup_kwargs, hook_paths)
    return run_section_inprocess(cfg, run_dir, cache_dir=cache_dir, use_cache=use_cache, hooks=hooks,
                                 progress=progress, extra_commands=extra_commands, **checkpoint)


def _nan_for_null(obj):
    """summary.json read back: JSON's null where the run had NaN, restored to NaN."""
    if isinstance(obj, dict):
        return {k: _nan_for_null(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_for_null(v) for v in obj]
    return math.nan if obj is None else obj
