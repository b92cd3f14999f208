"""Step hooks: how coupling/ (or any measurement) plugs into dem's run loop.

The contract (granpipe team notes, dem ↔ coupling):

- before a stage, dem issues every hook's :meth:`StepHook.commands` once; the next ``run``
  then uses ``pre yes`` (the engine does this automatically after any fix change);
- dem calls :meth:`StepHook.start` once per stage, then advances the engine in chunks
  ``engine.run(n, pre=False, post=False)`` and calls :meth:`StepHook.after_steps` after each
  chunk. The chunk length is the greatest common divisor of all active hooks'
  ``interval_steps`` (capped by the progress chunk), and each hook is called only when its own
  interval has elapsed since the stage started;
- after the last stage dem calls :meth:`StepHook.finish`; the returned dict is merged into
  ``summary.json`` under the hook's ``name`` (class name if it has none).

Stages dem exposes, in order: ``"settle"`` (only when the packing is not cached),
``"static"`` (settled bed, outlet plugged), ``"flow"`` (after the plug is removed) and
``"blocked"`` (only with ``protocol.blocked_s`` > 0: the plug put back); with
``protocol.releases`` > 1, "flow" and "blocked" then repeat that many times in all.
Optional: a hook with a ``stage_started(stage, time_s)`` method is told when each stage it
is active in begins (after ``start`` for the first one; "flow" begins right after opening).
Optional: a hook with an ``after_commands(engine)`` method is called right after dem issued
the hooks' commands, in a fresh and in a resumed run, before any ``run`` (to bind what a
command created, e.g. ``Engine.bind_linear_force``).
Optional: a hook with ``in_run = True`` may be called from inside LIGGGHTS' runs, on the same
schedule, through one ``fix external pf/callback`` (:mod:`dem.callback`; dem falls back to
chunks where the callback shim cannot be built, or with ``GRANPIPE_IN_RUN=0``). It is then
called from a step's ``post_force``: positions are those of the step's end time t,
velocities those at t − dt/2, and per-atom force fields it writes act in that same step. It must not issue
LIGGGHTS commands from ``after_steps``.
A hook may declare ``stages`` (a set of stage names) to be active only there; default:
``{"static", "flow", "blocked"}``. Hooks are constructed inside the worker process or MPI rank
(:func:`build_section`), by a ``setup`` function the caller names (:mod:`dem.launcher`).

Engine object passed to hooks: :class:`dem.engine.Engine` (``positions()``,
``velocities()``, ``forces()``, ``radii()``, ``ids()``, ``types()``, ``masses()``,
``natoms``, ``nlocal``, ``extract_fix_peratom(fix_id)``, ``command``, ``commands``,
``comm``, ``time_s``, ``step``, ``dt_s``). Views must be fetched again on each call.

Coordinates are LIGGGHTS' (z up, gravity −z, see :mod:`dem.geometry`); the section geometry
the hook needs (tube radius, z of the cone top, z of the top of the section) is in
``section_config.geometry`` and in the ``layout`` dict given by ``run_dir/layout.json``
(written before ``start``).
"""
from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

__all__ = ["StepHook", "PassiveHook", "load_object", "hook_name", "hook_stages",
           "build_section", "DEFAULT_STAGES"]

DEFAULT_STAGES = frozenset({"static", "flow", "blocked"})


@runtime_checkable
class StepHook(Protocol):
    """Something dem calls every ``interval_steps`` DEM steps during a stage."""

    interval_steps: int
    """Call :meth:`after_steps` every this many DEM steps (1 = every step)."""

    def commands(self) -> list[str]:
        """LIGGGHTS commands issued once before each stage the hook is active in
        (fix property/atom, variables, fix addforce, …). Must be idempotent per stage or
        use ``unfix``-safe ids; dem issues them before the first stage only."""
        ...

    def start(self, engine, time_s: float, run_dir: Path) -> None:
        """Called once when the first stage the hook is active in begins."""
        ...

    def after_steps(self, engine, step: int, time_s: float) -> None:
        """Called after every ``interval_steps`` steps; ``step``/``time_s`` are the engine's."""
        ...

    def finish(self, run_dir: Path) -> dict:
        """Called once at the end; returns entries for summary.json."""
        ...


class PassiveHook:
    """Do-nothing defaults of the StepHook methods, for hooks that only watch or measure:
    no commands, nothing to set up, never called between stages (a huge interval, so no run
    chunks either), an empty summary entry. Subclasses override what they use."""

    stages = DEFAULT_STAGES
    interval_steps = 10 ** 9

    def commands(self) -> list[str]:
        return []

    def start(self, engine, time_s, run_dir) -> None:
        pass

    def after_steps(self, engine, step, time_s) -> None:
        pass

    def finish(self, run_dir) -> dict:
        return {}


def load_object(dotted: str) -> Any:
    """Import ``"package.module:Attribute"`` and return the attribute."""
    if ":" not in dotted:
        raise ValueError(f"dotted path {dotted!r} must look like 'package.module:Name'")
    module_name, attr = dotted.split(":", 1)
    module = importlib.import_module(module_name)
    try:
        return getattr(module, attr)
    except AttributeError as err:
        raise ImportError(f"{module_name!r} has no attribute {attr!r}") from err


def build_section(cfg_mapping, setup: str | None = None, setup_kwargs=None, hook_paths=()):
    """The config and the hooks of one run, built where the run happens (worker, MPI rank).

    Parameters
    ----------
    cfg_mapping : mapping
        :meth:`dem.config.SectionConfig.to_mapping` of the run's config.
    setup : str or None
        ``"module:function"`` that the caller (a higher layer) passes in:
        ``function(cfg_mapping, **setup_kwargs)`` returns ``(SectionConfig, list of hooks)``.
        This is how coupling reaches dem without dem naming it. None: dem's own tables only,
        no hooks.
    hook_paths : sequence of str
        Extra hooks as ``"module:Class"``, constructed as ``Class(section_config)``.

    Returns
    -------
    (SectionConfig, list)
    """
    if setup is None:
        from dem.config import config_from_mapping

        cfg, hooks = config_from_mapping(cfg_mapping), []
    else:
        cfg, hooks = load_object(setup)(cfg_mapping, **dict(setup_kwargs or {}))
    hooks = list(hooks) + [load_object(path)(cfg) for path in hook_paths]
    return cfg, hooks


def hook_name(hook) -> str:
    """Key of a hook's entries in summary.json."""
    return str(getattr(hook, "name", type(hook).__name__))


def hook_stages(hook) -> frozenset:
    """Stages a hook is active in (``hook.stages`` if defined, else :data:`DEFAULT_STAGES`)."""
    stages = getattr(hook, "stages", None)
    return frozenset(stages) if stages is not None else DEFAULT_STAGES


class StageRecorder:
    """A minimal StepHook: records when it is called and the bed's mean height and speed.

    Useful to check a run's stage timing (and the hook contract itself, tests/dem). Constructed
    by the worker as ``StageRecorder(section_config)``; summary entry ``"StageRecorder"``.
    """

    stages = frozenset({"static", "flow", "blocked"})

    def __init__(self, section_config=None, interval_steps: int = 100):
        self.interval_steps = int(interval_steps)
        self.calls: list[tuple] = []
        self.stage_starts: list[tuple] = []
        self.started_at = None

    def commands(self) -> list[str]:
        return ["variable granpipe_recorder_natoms equal atoms"]

    def start(self, engine, time_s, run_dir) -> None:
        self.started_at = (engine.step, float(time_s))

    def stage_started(self, stage, time_s) -> None:
        self.stage_starts.append((stage, float(time_s)))

    def after_steps(self, engine, step, time_s) -> None:
        import numpy as np

        z = engine.positions()[:, 2]
        v = engine.velocities()
        self.calls.append((int(step), float(time_s), int(engine.variable("granpipe_recorder_natoms")),
                           float(np.mean(z)), float(np.sqrt(np.mean(np.einsum("ij,ij->i", v, v))))))

    def finish(self, run_dir) -> dict:
        return {"started_at": self.started_at, "stage_starts": self.stage_starts,
                "calls": self.calls, "interval_steps": self.interval_steps}
