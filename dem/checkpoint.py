"""Checkpoints of a section run, and resuming a killed run from the last one.

Every ``every_steps`` DEM steps of the static and flow stages a checkpoint is written into
``run_dir/checkpoint/``:

1. ``restart.<step>`` — LIGGGHTS ``write_restart`` (positions, velocities, angular
   velocities, contact and wall history, per-atom ``fix property/atom`` vectors), written
   under a temporary name and renamed;
2. ``state.<step>.r<rank>.pkl`` — the Python side of each rank: the step hooks (the air column
   of coupling/ — pressures, air masses, recorder samples — is a plain attribute of the hook,
   so the hook object *is* the air state), the outlet sampler and the snapshot list;
3. ``checkpoint.json`` — the commit record (stage, steps done in it, summary so far, file
   names), replaced atomically by rank 0 **last**, after a barrier. A checkpoint exists only
   once its commit record names it, so a kill at any instant leaves the previous complete
   checkpoint; older files are removed only after the new commit.

Resuming (LIGGGHTS-NOTES: after ``read_restart`` re-issue newton/communicate/neighbor, every
``property/global``, pair style, walls with the same IDs, gravity, integrator and timestep):
the deck's restart header reads the checkpoint, then the deck's physics is issued again —
with the plug and the two-mesh wall left out if the outlet was already open, the cone-only
``meshwall`` (and, in the blocked stage, the arch's integrator) being re-created *after* the
hooks' fixes exactly where the opening/closing put it in the uninterrupted run, so fixes run
in the same order — then the hooks' own commands (:func:`resume_commands`). ``read_restart`` does NOT restore the values of the hooks'
``fix property/atom`` vectors (measured: all zero after it), so each restored hook re-derives
them (:func:`restore_hook`). Each
checkpoint in the uninterrupted run is followed by a re-setup (``run 0 pre yes``: atom sort +
neighbour rebuild), which is what the resumed run starts with; the two trajectories then agree
bit for bit in serial runs (tests/dem/test_dem_checkpoint.py checks positions exactly).

Settling is not checkpointed: it is cached as a packing (dem/run.py), so a run killed while
settling simply starts again.

The runner is dem/run.py's :func:`dem.run.run_section_inprocess` itself (its
``checkpoint_every_s`` and ``resume`` arguments), reached through the one launcher
(:mod:`dem.launcher`): this module holds the checkpointer, the commit record and the command
replay of a resume, and imports nothing that runs a section.
"""
from __future__ import annotations

import json
import os
import pickle
import time
from pathlib import Path

from dem.config import SectionConfig
from continuum.files import atomic_write
from dem.output import atomic_write_json

__all__ = ["CHECKPOINT_DIR", "COMMIT_FILE", "DEFAULT_INTERVAL_S", "Checkpointer", "has_checkpoint",
           "read_checkpoint", "resume_commands", "restore_hook", "config_digest"]

CHECKPOINT_DIR = "checkpoint"
COMMIT_FILE = "checkpoint.json"
FORMAT_VERSION = 2                  # 2: stage marks (open/close) in one record
DEFAULT_INTERVAL_S = 0.01           # simulated seconds between checkpoints


def config_digest(cfg: SectionConfig, extra_commands=()) -> str:
    """Identity of what a checkpoint may be resumed into (config + extra commands)."""
    import hashlib
    blob = json.dumps({"cfg": cfg.to_mapping(), "extra": list(extra_commands)}, sort_keys=True,
                      default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:20]


def read_checkpoint(run_dir) -> dict | None:
    """The commit record of ``run_dir``'s last complete checkpoint, or None."""
    path = Path(run_dir) / CHECKPOINT_DIR / COMMIT_FILE
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if rec.get("version") != FORMAT_VERSION:
        return None
    ck = path.parent
    if not (ck / rec["restart"]).exists() or not all((ck / s).exists() for s in rec["states"]):
        return None
    return rec


def has_checkpoint(run_dir) -> bool:
    """True if ``run_dir`` holds a complete checkpoint."""
    return read_checkpoint(run_dir) is not None


# ----------------------------------------------------------------------------- checkpointer
class Checkpointer:
    """A sampler (``interval_steps``, ``sample(engine)``) that writes checkpoints."""

    def __init__(self, run_dir: Path, every_steps: int, comm, digest: str):
        self.dir = Path(run_dir) / CHECKPOINT_DIR
        self.interval_steps = int(every_steps)
        self.comm = comm
        self.rank = 0 if comm is None else comm.Get_rank()
        self.nprocs = 1 if comm is None else comm.Get_size()
        self.digest = digest
        self.ctx = None               # set by the runner: references to everything saved
        self.n_written = 0
        if self.rank == 0:
            self.dir.mkdir(parents=True, exist_ok=True)
        self._barrier()

    def _barrier(self):
        if self.comm is not None:
            self.comm.Barrier()

    def sample(self, engine) -> None:
        ctx = self.ctx
        step = engine.step
        restart = f"restart.{step}"
        tmp = self.dir / f".{restart}.tmp"
        engine.command(f"write_restart {tmp}")
        self._barrier()
        if self.rank == 0:
            os.replace(tmp, self.dir / restart)
        state_name = f"state.{step}.r{self.rank}.pkl"
        blob = pickle.dumps({"hooks": ctx["hooks"], "sampler": ctx["sampler"], "snaps": ctx["snaps"]},
                            protocol=pickle.HIGHEST_PROTOCOL)
        atomic_write(self.dir / state_name, blob)
        self._barrier()
        if self.rank == 0:
            stage = ctx["stage"]
            record = {"version": FORMAT_VERSION, "digest": self.digest, "step": step,
                      "time_s": engine.time_s, "stage": stage,
                      "done_steps": step - ctx["stage_start_step"], "nprocs": self.nprocs,
                      "restart": restart,
                      "states": [f"state.{step}.r{r}.pkl" for r in range(self.nprocs)],
                      "summary": ctx["summary"], "marks": ctx["marks"], "wall": ctx["wall"],
                      "wall_elapsed_s": time.perf_counter() - ctx["t0"] + ctx["wall_prior_s"],
                      "started_hooks": [i for i, h in enumerate(ctx["hooks"]) if id(h) in ctx["started"]]}
            atomic_write_json(self.dir / COMMIT_FILE, record)
            keep = {restart, *record["states"], COMMIT_FILE}
            for p in self.dir.iterdir():
                if p.name not in keep and not p.name.startswith("."):
                    p.unlink(missing_ok=True)
        self._barrier()
        self.n_written += 1
        # Re-setup (atom sort + neighbour rebuild) here, exactly what a resumed run starts with.
        engine.run(0, pre=True)


# ----------------------------------------------------------------------------- resuming
def restore_hook(hook, engine) -> None:
    """Re-derive a restored hook's per-atom engine state after ``read_restart``.

    ``read_restart`` leaves ``fix property/atom`` fields at zero, so a hook that keeps per-atom
    engine state defines ``resume(engine)`` (coupling's AirCoupling re-splits its force fields
    from its restored air column, idempotent at the checkpoint step). Hooks without per-atom
    state need nothing.
    """
    resume = getattr(hook, "resume", None)
    if callable(resume):
        resume(engine)


def resume_commands(deck, stage: str, done_steps: int, hook_commands, extra_commands=()) -> list[str]:
    """Commands after the restart header that rebuild the run's fixes at a checkpoint of
    ``stage`` (module docstring): physics, extra commands, hooks' commands, then what the
    stage transitions so far left behind, in the order the uninterrupted run created it."""
    def is_plug_wall(c):
        return c.startswith("fix plug ") or c.startswith("fix meshwall ")

    opened = stage in ("flow", "blocked")
    lines = [c for c in deck.physics if not (opened and is_plug_wall(c))]
    lines += list(deck.flow_thermo)
    lines += list(extra_commands)
    for cmds in hook_commands:
        lines += list(cmds)
    if stage == "static" and done_steps > 0:
        lines += list(deck.static_begin)          # the static stage's wall, mid-stage
    elif opened and deck.static_steps:
        # static_begin + static_end leave the tube wall re-created after the hooks' fixes,
        # where the uninterrupted run has it after the static stage
        lines += list(deck.static_begin) + list(deck.static_end)
    if opened:
        lines += [c for c in deck.open if not c.startswith("unfix ")]
    if stage == "blocked":
        # the arch's integrator (its region, groups and zeroed velocities are in the restart)
        lines += [c for c in deck.close if c.startswith(("unfix integr", "fix integr "))]
    return lines
