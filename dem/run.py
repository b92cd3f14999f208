"""The section protocol, in-process: fill → settle → static (plugged) → open → flow (SPEC §6).

:func:`run_section_inprocess` drives an :class:`dem.engine.Engine` through the stages of
:mod:`dem.deck`, calls step hooks (:mod:`dem.hooks`) — from inside the runs for ``in_run`` hooks
(:class:`_InRunHooks`, :mod:`dem.callback`), else between ``run N`` chunks — samples the
outlet mass flow and writes the run directory (:mod:`dem.output`). It runs in whatever process calls it: use
:func:`dem.worker.run_section` to run it in a child process so a LIGGGHTS crash becomes an
exception (the default for the CLI and tests); call it directly under ``mpirun`` with a
communicator.

Settling criterion, checked every ``settle_check_s`` of simulated time after ``settle_min_s``:

- the rms speed of the **bulk**, v_bulk = √(2 E_kin,bulk / M_bulk) over the beads below
  z_bulk = z_section_top − 0.1 L_s − 3 d_max (the expected free surface less the ±10 % the
  real packing may differ from ``packing_estimate``, less 3 diameters), is below
  ``settle_velocity_m_s``; and
- the rms speed of the beads above z_bulk (the loose top layer) is below
  min(10 × ``settle_velocity_m_s``, 0.02 m/s) (``dem.deck.SURFACE_SPEED_FACTOR``,
  ``MAX_SURFACE_SPEED_M_S``; 0.02 m/s is a third of √(2 g d̄), the speed of a bead that has
  fallen one diameter): no rain of beads from the loose fill is still landing (they move at
  ≈ 0.1–0.3 m/s), while a few rattlers are tolerated (an illustration, not a measurement:
  one bead at 0.8 m/s among 29k would alone give the 4.6 mm/s all-bead plateau observed on
  the 20 mm bed, and 13 mm/s over its ≈ 3.6k top-layer beads, under the cap); and
- no bead is above z_ceiling = z_section_top + 0.1 L_s + 3 d_max (nothing left high up).

Why not the rms speed of all beads: a 20 mm bed's v_rms plateaued at 4.6 mm/s, above the
2 mm/s criterion, from a few rattlers in the loose top layer whose kinetic energy dominates
the sum while the bulk under them is at rest. The same LIGGGHTS variables (``v_vrms_bulk``,
``v_z_max``, thresholds rounded as the deck prints them, :meth:`dem.deck.Deck.settle_test`)
and the same chunks drive the file deck's loop, hence the same bed. A bed that has not
settled by ``settle_max_s`` is an error. A dense preparation (dem/config.py) meets the
criterion twice: at its reduced friction, then, after ``Deck.settle_finish``, with the
material's, from the first check on; so does a staged time step
(``protocol.settle_rayleigh_fraction``: first at the settling dt, then at the run's). With a
staged dt the clock ``Engine.time_s`` = ntimestep · dt continues at the run's dt from the
step count, so its origin moves; every stage after settling measures from its own start
(``settle_time_s`` is the simulated settling time). After settling, a cohesive config switches sjkr on
(``Deck.cohesion_on``; dem/config.py explains why the bed is poured dry).

Settled packings are cached as LIGGGHTS restart files named by
:meth:`SectionConfig.packing_key` (material, geometry, dt, fill/settle protocol, seed,
deck version, number of ranks); the cache directory is ``cache_dir`` or
``$GRANPIPE_CACHE`` or ``~/.cache/granpipe/packings``.

Outlet flow: each bead leaving the aperture wraps through the periodic z boundary, which
decrements its z image count, so the mass that has wrapped is −Σ m_i n_z,i exactly; the mass
that has left through the aperture is that plus the mass of the beads below the aperture plane
(z < 0) not yet wrapped, M_out = Σ m_i (−n_z,i + [z_i < 0]) — continuous across a wrap, and
without the fall time through the drop gap (≈ 15 ms for 2 mm) as a delay.
F_m is its increase over a sample interval divided by the interval, q = F_m / (ρ π R²).

Measurements of the settled bed (kernels in this module, pure numpy):
- packing fraction of the tube interior: bead volume inside z ∈ [z_cone_top + 3 d̄,
  z_top − 3 d̄] (spherical caps cut exactly at both planes) over π R² Δz;
- base load: −(F_z on cone + plug) from ``fix mesh/surface/stress``; apparent-mass ratio
  = base load / (M g) (Janssen: < 1 once the column is longer than λ = R / (2 μ_w K_J)).
"""
from __future__ import annotations

import json
import math
import os
import pickle
import time
from pathlib import Path

import numpy as np

from continuum import files
from dem.config import SectionConfig, to_toml
from dem.deck import GRAVITY_M_S2, Deck, build_deck
from dem.hooks import hook_name, hook_stages
from dem.output import (atomic_write_json, atomic_write_text, superficial_velocity_m_s,
                        write_flow_csv, write_pvd, write_vtu_snapshot)

__all__ = ["run_section_inprocess", "default_cache_dir", "packing_fraction_slab",
           "column_top_m", "SettleError", "BlowUpError", "DECK_VERSION", "MPI_BALANCE_ENV"]

DECK_VERSION = 6            # bump when deck generation changes what a packing looks like
BLOWUP_SPEED_M_S = 20.0     # a granular column under gravity never gets near this
BLOWUP_CHECK_STEPS = 50     # a blow-up does not heal: checking every 50 steps catches it
IN_RUN_ENV = "GRANPIPE_IN_RUN"   # "0": drive in_run hooks with `run N` chunks anyway (comparisons)
RUN_TIMEOUT_ENV = "GRANPIPE_RUN_TIMEOUT_S"   # default wall-time limit of an in-process run
MPI_BALANCE_ENV = "GRANPIPE_MPI_BALANCE"     # "0": equal slabs of the unshifted box (comparisons)
HARD_LIMIT_GRACE_S = 60.0        # then faulthandler ends a run stuck inside one LIGGGHTS call


class _hard_limit:
    """``faulthandler.dump_traceback_later(timeout + grace, exit=True)`` while the run goes:
    the soft limit (Engine.deadline) is only checked between chunks."""

    def __init__(self, timeout_s):
        self.timeout_s = timeout_s

    def __enter__(self):
        if self.timeout_s is not None:
            import faulthandler
            faulthandler.dump_traceback_later(self.timeout_s + HARD_LIMIT_GRACE_S, exit=True)
        return self

    def __exit__(self, *exc):
        if self.timeout_s is not None:
            import faulthandler
            faulthandler.cancel_dump_traceback_later()


class SettleError(RuntimeError):
    """The bed did not reach the kinetic-energy criterion by settle_max_s."""


class BlowUpError(RuntimeError):
    """Bead speeds far beyond anything gravity can produce: a time-step/overlap blow-up."""


def default_cache_dir() -> Path:
    """The settled-packing cache: ``$GRANPIPE_CACHE``, else ``~/.cache/granpipe/packings``."""
    return files.cache_dir("packings")


# ----------------------------------------------------------------------------- kernels
def packing_fraction_slab(z_m: np.ndarray, radius_m: np.ndarray, z_lo_m: float, z_hi_m: float,
                          tube_radius_m: float) -> float:
    """Volume fraction of spheres within the slab z_lo < z < z_hi of a tube of radius R.

    Spheres are cut exactly by both planes (cap volume π h² (3r − h)/3); all bead centres
    are inside the tube, so radially every bead is whole. Shapes: z_m, radius_m (n,).
    """
    z = np.asarray(z_m, float)
    r = np.asarray(radius_m, float)

    def below(plane):
        # volume of each sphere below z = plane
        h = np.clip(plane - (z - r), 0.0, 2 * r)
        return np.pi * h * h * (3 * r - h) / 3.0

    volume = below(z_hi_m) - below(z_lo_m)
    return float(volume.sum() / (math.pi * tube_radius_m ** 2 * (z_hi_m - z_lo_m)))


def column_top_m(z_m: np.ndarray, radius_m: np.ndarray, tube_radius_m: float, z_floor_m: float) -> float:
    """Height of the free surface: the top of the bead column where the beads above it would
    fill a layer of one mean diameter at φ≈0.3 — robust to a few loose beads on top."""
    z = np.sort(np.asarray(z_m, float)[np.asarray(z_m) > z_floor_m])[::-1]
    if z.size == 0:
        return z_floor_m
    d = 2.0 * float(np.mean(radius_m))
    n_layer = int(0.3 * math.pi * tube_radius_m ** 2 * d / (math.pi / 6 * d ** 3))
    return float(z[min(n_layer, z.size - 1)])


# ----------------------------------------------------------------------------- helpers
class _Clock:
    def __init__(self, progress, n_beads):
        self.progress = progress
        self.n_beads = n_beads
        self.t_wall = time.perf_counter()

    def report(self, stage, done_steps, total_steps, time_s, t_stage_wall, steps_since):
        if self.progress is None:
            return
        elapsed = time.perf_counter() - t_stage_wall
        rate = done_steps / elapsed if elapsed > 0 else float("nan")
        # past total_steps only the settle criterion can end a stage: no honest ETA then
        eta = ((total_steps - done_steps) / rate
               if rate and rate > 0 and total_steps and done_steps <= total_steps else float("nan"))
        self.progress({"stage": stage, "time_s": time_s, "done_steps": done_steps,
                       "total_steps": total_steps, "particle_steps_per_s": rate * self.n_beads,
                       "eta_s": eta})


def _gather(engine, arrays):
    """Arrays of all atoms sorted by id (gathered over ranks if a communicator is set)."""
    ids = np.array(engine.ids())
    arrays = [np.array(a) for a in arrays]
    if engine.comm is not None and engine.comm.Get_size() > 1:
        ids = np.concatenate(engine.comm.allgather(ids))
        arrays = [np.concatenate(engine.comm.allgather(a)) for a in arrays]
    order = np.argsort(ids)
    return ids[order], [a[order] for a in arrays]


class _OutletSampler:
    """Outlet mass flow from the periodic-image counts (module docstring)."""

    def __init__(self, engine, interval_steps, density, tube_radius):
        self.interval_steps = interval_steps
        self.density = density
        self.tube_radius = tube_radius
        self.rows_t, self.rows_m, self.rows_load = [], [], []
        self.sample(engine)

    def mass_out(self, engine) -> float:
        iz = engine.images()[:, 2]
        m = np.asarray(engine.masses())
        # wrapped beads, plus those already below the aperture plane (z = 0) and still falling
        below = engine.positions()[:, 2] < 0.0
        return float(engine.allreduce_sum(-float(np.dot(m, iz)) + float(np.sum(m[below]))))

    def sample(self, engine):
        self.rows_t.append(engine.time_s)
        self.rows_m.append(self.mass_out(engine))
        self.rows_load.append(engine.variable("base_load_n"))

    def series(self):
        t = np.array(self.rows_t)
        m = np.array(self.rows_m) - self.rows_m[0]
        f = np.zeros_like(m)
        if len(t) > 1:
            f[1:] = np.diff(m) / np.diff(t)
        return t, m, f, superficial_velocity_m_s(f, self.density, self.tube_radius)


class _InRunHooks:
    """Calls the stage's ``in_run`` hooks from inside LIGGGHTS' runs (:mod:`dem.callback`).

    One ``fix external pf/callback 1 …`` calls :meth:`__call__` from a step's ``post_force``
    on the steps where some hook is due (the shim's gate skips the others in C++: every
    gcd(intervals) steps from the stage's start); a hook is called when its own interval has
    elapsed since the stage started, the same schedule as the chunked loop, but without a
    ``run`` per refresh. Inside a step, positions are those of the step's end time t and
    velocities those at t − dt/2.
    """

    FIX_ID = "granpipe_in_run"
    # called every step; its own (zero) force array applied only every 10⁹ steps: adding
    # 30k zeros to the forces every step would cost ≈ 1 % of a dense section's step
    COMMAND = f"fix {FIX_ID} all external pf/callback 1 1000000000"

    def __init__(self, engine):
        self.engine = engine
        self.active = []
        self.stage_start_step = 0
        self.last_step = None
        self.dt_s = engine.dt_s
        self.wall_s = 0.0                           # time spent in the hooks (summary)
        self.calls = 0
        engine.on_step = self

    def begin(self, hooks, stage_start_step):
        self.active = [(h, max(1, int(h.interval_steps))) for h in hooks]
        self.stage_start_step = int(stage_start_step)
        self.last_step = self.engine.step           # already handled (or the stage's start)
        self.dt_s = self.engine.dt_s
        every = math.gcd(*[interval for _, interval in self.active]) if self.active else 0
        self.engine.set_step_schedule(every, self.stage_start_step)

    def end(self):
        self.active = []
        self.engine.set_step_schedule(0, 0)

    def __call__(self, step):
        if step == self.last_step:                 # a run's setup repeats the current step
            return
        self.last_step = step
        k = step - self.stage_start_step
        if k <= 0:
            return
        for hook, interval in self.active:
            if k % interval == 0:
                t0 = time.perf_counter()
                hook.after_steps(self.engine, step, step * self.dt_s)
                self.wall_s += time.perf_counter() - t0
                self.calls += 1


def _in_run(hook) -> bool:
    return bool(getattr(hook, "in_run", False))


def _after_commands(hooks, engine) -> None:
    """The optional hook method ``after_commands(engine)``, right after dem issued the hooks'
    commands and before any run (dem/hooks.py)."""
    for h in hooks:
        after = getattr(h, "after_commands", None)
        if callable(after):
            after(engine)


class _Snapshots:
    def __init__(self, run_dir, interval_steps, rank0):
        self.run_dir = Path(run_dir)
        self.interval_steps = interval_steps
        self.entries = []
        self.rank0 = rank0

    def sample(self, engine):
        ids, (x, v, r, typ) = _gather(engine, [engine.positions(), engine.velocities(),
                                              engine.radii(), engine.types()])
        if self.rank0:
            rel = f"snapshots/particles_{engine.step:09d}.vtu"
            write_vtu_snapshot(self.run_dir / rel, x, v, r, ids, typ)
            self.entries.append((engine.time_s, rel))
            write_pvd(self.run_dir / "particles.pvd", self.entries)


def _run_stage(engine, stage, n_steps, hooks, samplers, clock, progress_steps, run_dir, started,
               start_done=0, announce=True, in_run=None):
    """Advance a stage to ``n_steps`` steps from ``start_done`` (> 0 when resuming a checkpoint),
    calling hooks/samplers when their interval elapses (event-driven chunks, counted from the
    stage's start so intervals stay aligned across a resume). With ``in_run`` (an
    :class:`_InRunHooks`), the ``in_run`` hooks are called from inside the runs instead."""
    active = [h for h in hooks if stage in hook_stages(h)]
    for h in active:
        if id(h) not in started:
            started.add(id(h))
            h.start(engine, engine.time_s, run_dir)
    if announce and start_done == 0:   # a resumed hook heard it before its checkpoint
        for h in active:
            if hasattr(h, "stage_started"):
                h.stage_started(stage, engine.time_s)
    inside = [h for h in active if in_run is not None and _in_run(h)]
    events = [(h, max(1, int(h.interval_steps)), True) for h in active if h not in inside]
    events += [(s, max(1, int(s.interval_steps)), False) for s in samplers]
    done = int(start_done)
    if in_run is not None:
        in_run.begin(inside, engine.step - done)
    t_wall = time.perf_counter()
    next_report = done + progress_steps
    next_blowup_check = done
    while done < n_steps:
        due = [iv - done % iv for _, iv, _ in events]
        chunk = min([n_steps - done, next_report - done] + due)
        engine.run(chunk, pre=False)
        done += chunk
        if done >= next_blowup_check or done >= n_steps:
            # every BLOWUP_CHECK_STEPS, not every chunk: with a hook refreshed every step the
            # scan of all velocities would cost ≈ 1 % of a dense section's step
            next_blowup_check = done + BLOWUP_CHECK_STEPS
            v = engine.velocities()
            if v.size and float(np.abs(v).max()) > BLOWUP_SPEED_M_S:
                raise BlowUpError(f"stage {stage}: bead speed {float(np.abs(v).max()):.3g} m/s > "
                                  f"{BLOWUP_SPEED_M_S} m/s at step {engine.step} (time step too "
                                  "large or overlapping insertion)")
        for obj, iv, is_hook in events:
            if done % iv == 0:
                if is_hook:
                    obj.after_steps(engine, engine.step, engine.time_s)
                else:
                    obj.sample(engine)
        if done >= next_report:
            clock.report(stage, done, n_steps, engine.time_s, t_wall, chunk)
            next_report = done + progress_steps
    if in_run is not None:
        in_run.end()
    return time.perf_counter() - t_wall


def _settle(engine, deck: Deck, hooks, clock, run_dir, started):
    """Settle loop identical to the file deck's: run chunk, test vrms after min checks."""
    active = [h for h in hooks if "settle" in hook_stages(h)]
    for h in active:
        started.add(id(h))
        h.start(engine, engine.time_s, run_dir)
        if hasattr(h, "stage_started"):
            h.stage_started("settle", engine.time_s)
    t_wall = time.perf_counter()
    t_start = engine.time_s
    if deck.settle_finish:
        # dense preparation and/or staged dt: settle, restore friction and dt, settle again
        first = _settle_loop(engine, deck, active, clock, run_dir, started, t_wall,
                             deck.settle_min_checks, deck.settle_first_chunk_steps, "first settle")
        first_time = engine.time_s - t_start
        engine.commands(deck.settle_finish)        # takes effect at the next run (pre yes)
        t_finish = engine.step * deck.dt_s
        out = _settle_loop(engine, deck, active, clock, run_dir, started, t_wall, 1,
                           deck.settle_chunk_steps, "settle", steps_before=first["settle_steps"])
        out.update(settle_first_steps=first["settle_steps"], settle_finish_steps=out["settle_steps"],
                   settle_first_bulk_vrms_m_s=first["settled_bulk_vrms_m_s"],
                   settle_time_s=first_time + engine.time_s - t_finish)
        out["settle_steps"] += first["settle_steps"]
    else:
        out = _settle_loop(engine, deck, active, clock, run_dir, started, t_wall,
                           deck.settle_min_checks, deck.settle_chunk_steps, "settle")
        out["settle_time_s"] = engine.time_s - t_start
    engine.commands(deck.cohesion_on)              # takes effect at the next run (pre yes)
    out["settle_wall_s"] = time.perf_counter() - t_wall
    return out


def _settle_loop(engine, deck: Deck, active, clock, run_dir, started, t_wall, min_checks,
                 chunk_steps, what, steps_before=0):
    """One settle loop of the file deck's (``Deck._settle_loop``): chunks of ``chunk_steps``
    until the criterion holds from the ``min_checks``-th check on."""
    for i in range(1, deck.settle_max_checks + 1):
        if active:
            _run_stage(engine, "settle", chunk_steps, active, [], clock,
                       chunk_steps, run_dir, started, announce=False)
        else:
            engine.check_deadline()
            engine.command(f"run {chunk_steps}")   # exactly the deck's command
        vrms = engine.variable("vrms")
        vrms_bulk = engine.variable("vrms_bulk")
        vrms_top = engine.variable("vrms_top")
        z_max = engine.variable("z_max")
        clock.report("settle", steps_before + i * chunk_steps,
                     deck.settle_min_checks * chunk_steps, engine.time_s, t_wall, 0)
        if not math.isfinite(vrms) or vrms > BLOWUP_SPEED_M_S:
            raise BlowUpError(f"settle: rms bead speed {vrms:.3g} m/s at step {engine.step}")
        if i >= min_checks and deck.settle_test(vrms_bulk, vrms_top, z_max):
            return {"settle_steps": i * chunk_steps, "settled_vrms_m_s": vrms,
                    "settled_bulk_vrms_m_s": vrms_bulk, "settled_top_vrms_m_s": vrms_top,
                    "settled_z_max_m": z_max}
    raise SettleError(f"bed not settled ({what}) after "
                      f"{deck.settle_max_checks * chunk_steps} steps "
                      f"({deck.settle_max_checks * chunk_steps * engine.dt_s:.3g} s): "
                      f"bulk v_rms = {vrms_bulk:.3g} m/s (protocol.settle_velocity_m_s = "
                      f"{deck.settle_velocity_m_s}), top-layer v_rms = {vrms_top:.3g} m/s, "
                      f"highest bead at z = {z_max:.4g} m (ceiling "
                      f"{deck.settle_ceiling_m:.4g} m)")


def settled_measurements(engine, cfg: SectionConfig, deck: Deck) -> dict:
    """Packing fraction, column top, base load of the current (settled) bed."""
    _, (x, r, m) = _gather(engine, [engine.positions(), engine.radii(), engine.masses()])
    lay = deck.layout
    d_mean = 2.0 * float(r.mean()) if r.size else float("nan")
    top = column_top_m(x[:, 2], r, lay.tube_radius_m, lay.z_box_bottom_m)
    z_lo = lay.z_cone_top_m + 3 * d_mean
    z_hi = top - 3 * d_mean
    phi = packing_fraction_slab(x[:, 2], r, z_lo, z_hi, lay.tube_radius_m) if z_hi > z_lo + d_mean else float("nan")
    base = engine.variable("base_load_n")   # current only if the last run computed forces
    weight = float(m.sum()) * GRAVITY_M_S2
    return {"n_beads": int(x.shape[0]), "packing_fraction": phi,
            "packing_slab_m": [z_lo, z_hi], "column_top_m": top,
            "column_length_m": top - lay.z_cone_top_m, "base_load_n": base,
            "bed_weight_n": weight, "apparent_mass_ratio": base / weight if weight else float("nan"),
            "mean_diameter_m": d_mean}


# Long by design: the protocol's stages in order around one engine, hook set and sampler set.
def run_section_inprocess(cfg: SectionConfig, run_dir, *, cache_dir=None, use_cache: bool = True,
                          hooks=(), progress=None, comm=None, extra_commands=(),
                          checkpoint_every_s: float | None = None, resume: bool = False,
                          timeout_s: float | None = None) -> dict:
    """Run a section in this process and write its run directory; return the summary dict.

    Stages: settle (unless the packing is cached) → static (plugged) → open → flow → and, with
    ``protocol.blocked_s`` > 0, close → blocked (an arch arrests the beads in the aperture:
    a blockage at the constriction, whose front then runs up the column); with
    ``protocol.releases`` > 1 the arch is released (reopen) and flow → blocked repeat.

    Parameters
    ----------
    cfg : SectionConfig
    run_dir : path
    cache_dir : path or None
        Settled-packing cache (default :func:`default_cache_dir`).
    use_cache : bool
        Read and write the cache. Hooks active in the "settle" stage disable it.
    hooks : sequence of StepHook
    progress : callable(dict) or None
        Called with progress records (stage, time_s, particle_steps_per_s, eta_s, ...).
    comm : mpi4py communicator or None
    extra_commands : sequence of str
        Issued right after the deck's physics commands (tests, experiments).
    checkpoint_every_s : float or None
        Write a checkpoint every this much simulated time of the static, flow and blocked
        stages (:mod:`dem.checkpoint`); None: none.
    resume : bool
        Continue from ``run_dir``'s last complete checkpoint if it exists and belongs to this
        config (same config and extra commands, same number of ranks); otherwise start afresh.
    timeout_s : float or None
        Wall-time limit of the whole run (default ``$GRANPIPE_RUN_TIMEOUT_S``, else none):
        checked before every ``run`` chunk (:class:`dem.engine.RunTimeout`); a hang inside one
        LIGGGHTS call is ended by ``faulthandler`` 60 s later (traceback on stderr, exit 1).
    """
    from continuum.validate import require_positive
    from dem.checkpoint import (CHECKPOINT_DIR, Checkpointer, config_digest, read_checkpoint,
                                restore_hook, resume_commands)
    from dem.engine import Engine

    if checkpoint_every_s is not None:
        require_positive("checkpoint_every_s", checkpoint_every_s)
    t0 = time.perf_counter()
    run_dir = Path(run_dir).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    rank0 = comm is None or comm.Get_rank() == 0
    nprocs = 1 if comm is None else comm.Get_size()
    deck = build_deck(cfg, mesh_dir=str(run_dir))
    hooks = list(hooks)
    if any("settle" in hook_stages(h) for h in hooks):
        use_cache = False
    digest = config_digest(cfg, extra_commands)
    ck = read_checkpoint(run_dir) if resume else None
    if ck is not None and (ck["digest"] != digest or ck["nprocs"] != nprocs):
        ck = None                       # another config's checkpoint: start afresh, delete nothing
    if rank0:
        atomic_write_text(run_dir / "config.toml", to_toml(cfg.to_mapping()))
        build_deck(cfg, mesh_dir=".").write(run_dir)
        atomic_write_json(run_dir / "layout.json", deck.layout.to_dict())
        if ck is not None and (run_dir / "log.liggghts").exists():
            # keep the log of the killed segment next to the new one
            n = len(list(run_dir.glob("log.part*.liggghts"))) + 1
            os.replace(run_dir / "log.liggghts", run_dir / f"log.part{n}.liggghts")
    if comm is not None:
        comm.Barrier()

    checkpointer = None
    if checkpoint_every_s is not None:
        checkpointer = Checkpointer(run_dir, max(1, int(round(checkpoint_every_s / deck.dt_s))),
                                    comm, digest)
    started: set = set()
    o, g, mat = cfg.output, cfg.geometry, cfg.material
    progress_steps = max(1, round(max(0.002, 0.02 * cfg.protocol.flow_s) / deck.dt_s))

    if timeout_s is None and os.environ.get(RUN_TIMEOUT_ENV):
        timeout_s = float(os.environ[RUN_TIMEOUT_ENV])
    if timeout_s is not None:
        require_positive("timeout_s", timeout_s)
    with Engine(run_dir / "log.liggghts", comm=comm) as engine, _hard_limit(timeout_s):
        if timeout_s is not None:
            engine.deadline = time.monotonic() + timeout_s
        clock = _Clock(progress, deck.n_beads)
        # hooks refreshed inside the runs when the callback shim is available (dem/callback.py)
        wants_in_run = any(_in_run(h) for h in hooks)
        use_in_run = (wants_in_run and os.environ.get(IN_RUN_ENV, "1") != "0"
                      and engine.step_callbacks_available())
        if wants_in_run and nprocs > 1:    # all ranks in-run, or none
            use_in_run = engine.allreduce_sum(int(use_in_run)) == nprocs
        if ck is None:
            cache_dir_ = Path(cache_dir) if cache_dir else default_cache_dir()
            key = cfg.packing_key({"deck_version": DECK_VERSION, "nprocs": nprocs})
            cached = cache_dir_ / f"{key}.restart"
            meta_path = cache_dir_ / f"{key}.json"
            summary = {"packing_key": key, "dt_s": deck.dt_s, "rayleigh_time_s": cfg.rayleigh_time_s,
                       "n_beads_requested": deck.n_beads, "layout": deck.layout.to_dict()}
            from_cache = use_cache and cached.exists() and meta_path.exists()
            if from_cache:
                engine.commands(deck.restart_header(str(cached)))
                engine.commands(deck.physics)
                engine.commands(extra_commands)
                engine.run(0, pre=True)   # set up, so variables/computes are current
                summary.update(json.loads(meta_path.read_text()))
            else:
                engine.commands(deck.header)
                engine.commands(deck.physics)
                engine.commands(extra_commands)
                engine.commands(deck.fill)
                clock.n_beads = engine.natoms
                summary.update(_settle(engine, deck, hooks, clock, run_dir, started))
                if use_cache:
                    cache_dir_.mkdir(parents=True, exist_ok=True)
                    # one name on every rank (LIGGGHTS writes the file collectively, so
                    # continuum.files' per-process temp names cannot be used here)
                    pid = os.getpid() if comm is None else comm.bcast(os.getpid(), root=0)
                    tmp = cache_dir_ / f".{key}.restart.tmp{pid}"
                    engine.command(f"write_restart {tmp}")
                    if rank0:
                        os.replace(tmp, cached)
                        atomic_write_json(meta_path, {k: summary[k] for k in
                                                      ("settle_steps", "settled_vrms_m_s", "settle_wall_s",
                                                       "settled_bulk_vrms_m_s", "settled_top_vrms_m_s",
                                                       "settled_z_max_m", "settle_time_s", "settle_first_steps",
                                                       "settle_first_bulk_vrms_m_s",
                                                       "settle_finish_steps") if k in summary})
            summary["from_cache"] = bool(from_cache)
            clock.n_beads = engine.natoms
            summary["settled"] = settled_measurements(engine, cfg, deck)
            ids, (x, r) = _gather(engine, [engine.positions(), engine.radii()])
            if rank0:
                files.atomic_save_npz(run_dir / "settled.npz", ids=ids, positions_m=x, radii_m=r,
                                      time_s=engine.time_s)
            # on several ranks the periodic window moves so the equal slabs get equal work
            # of this bed (Deck.balance_shift_m); one rank: shift 0, the same commands
            shift = 0.0
            if nprocs > 1 and os.environ.get(MPI_BALANCE_ENV, "1") != "0":
                shift = deck.balance_shift_m(x[:, 2], nprocs)
            if comm is not None:
                shift = comm.bcast(shift, root=0)
            engine.commands(deck.tighten_shifted(shift))
            engine.commands(deck.flow_thermo)
            if comm is not None:
                engine.run(0, pre=True)          # re-decompose the tightened box
                summary["beads_per_rank"] = [int(n) for n in comm.allgather(engine.nlocal)]
                summary["window_shift_m"] = shift
            # hooks' commands, once, before the first stage they are active in; the in-run
            # callback's fix first (the resume path re-creates it in the same place)
            if use_in_run:
                engine.command(_InRunHooks.COMMAND)
            for h in hooks:
                engine.commands(h.commands())
            _after_commands(hooks, engine)
            sampler = _OutletSampler(engine, max(1, round(o.flow_sample_interval_s / deck.dt_s)),
                                     mat.density_kg_m3, g.tube_radius_m)
            snaps = None
            if o.snapshot_interval_s > 0:
                snaps = _Snapshots(run_dir, max(1, round(o.snapshot_interval_s / deck.dt_s)), rank0)
                snaps.sample(engine)
            stage, done, wall, marks = "static", 0, {}, {}
        else:
            rank = 0 if comm is None else comm.Get_rank()
            ckdir = run_dir / CHECKPOINT_DIR
            with open(ckdir / ck["states"][rank], "rb") as fh:
                state = pickle.load(fh)
            hooks, sampler, snaps = state["hooks"], state["sampler"], state["snaps"]
            summary = dict(ck["summary"], resumed_from_step=ck["step"])
            stage, done, wall, marks = ck["stage"], int(ck["done_steps"]), dict(ck["wall"]), dict(ck["marks"])
            started = {id(hooks[i]) for i in ck["started_hooks"]}
            engine.commands(deck.restart_header(str(ckdir / ck["restart"])))
            engine.commands(resume_commands(
                deck, stage, done, ([[_InRunHooks.COMMAND]] if use_in_run else [])
                + [h.commands() for h in hooks], extra_commands))
            _after_commands(hooks, engine)
            engine.run(0, pre=True)
            clock.n_beads = engine.natoms
            for h in hooks:
                restore_hook(h, engine)

        in_run = _InRunHooks(engine) if use_in_run else None
        summary["hooks_in_run"] = bool(use_in_run)
        samplers = [sampler] + ([snaps] if snaps is not None else [])
        ctx = {"hooks": hooks, "sampler": sampler, "snaps": snaps, "summary": summary,
               "started": started, "wall": wall, "marks": marks, "stage": stage,
               "stage_start_step": engine.step - done, "t0": t0,
               "wall_prior_s": 0.0 if ck is None else float(ck.get("wall_elapsed_s", 0.0))}
        if checkpointer is not None:
            checkpointer.ctx = ctx
            samplers.append(checkpointer)

        def run_stage(name, n_steps, start_done):
            if n_steps and start_done < n_steps:
                engine.run(0, pre=True)
                wall[name] = wall.get(name, 0.0) + _run_stage(
                    engine, name, n_steps, hooks, samplers, clock, progress_steps, run_dir,
                    started, start_done=start_done, in_run=in_run)

        def enter(name):
            ctx.update(stage=name, stage_start_step=engine.step)
            return name, 0

        if stage == "static":
            if deck.static_steps and done == 0:
                engine.commands(deck.static_begin)
            run_stage("static", deck.static_steps, done)
            if deck.static_steps:
                engine.commands(deck.static_end)
            marks["mass_static"] = sampler.rows_m[-1] - sampler.rows_m[0]
            if len(sampler.rows_load) > 1:
                # the mesh forces are current only after a run: skip the first (setup) sample and
                # average the last quarter of the stage (the load relaxes when the wall slides)
                loads = sampler.rows_load[1:]
                load = float(np.mean(loads[len(loads) * 3 // 4:]))
                st = summary["settled"]
                st["base_load_n"] = load
                st["apparent_mass_ratio"] = load / st["bed_weight_n"]
            engine.commands(deck.open)
            marks.update(open_time_s=engine.time_s, n_open_row=len(sampler.rows_t) - 1)
            summary["outlet_open_time_s"] = engine.time_s
            summary["outlet_open_times_s"] = [engine.time_s]
            stage, done = enter("flow")
        # flow → close → blocked, protocol.releases times (reopen between them); the release
        # in progress is in the summary, which every checkpoint carries
        release = int(summary.get("release", 0))
        while stage in ("flow", "blocked"):
            if stage == "flow":
                run_stage("flow", deck.flow_steps, done)
                if not deck.blocked_steps:
                    break
                engine.commands(deck.close_for(release))
                radius, z_lo, z_hi = deck.arch_zone
                x = engine.positions()
                in_arch = ((x[:, 0] ** 2 + x[:, 1] ** 2 <= radius ** 2)
                           & (x[:, 2] >= z_lo) & (x[:, 2] <= z_hi))
                engine.omegas()[in_arch] = 0.0           # arrested: no spin either
                n_arch = int(engine.allreduce_sum(int(np.count_nonzero(in_arch))))
                if release == 0:
                    summary["arch_beads"] = n_arch
                    marks.update(close_time_s=engine.time_s, n_close_row=len(sampler.rows_t) - 1)
                    summary["outlet_close_time_s"] = engine.time_s
                summary.setdefault("outlet_close_times_s", []).append(engine.time_s)
                stage, done = enter("blocked")
            run_stage("blocked", deck.blocked_steps, done)
            if release + 1 >= deck.releases:
                break
            release += 1
            summary["release"] = release
            engine.commands(deck.reopen)
            summary.setdefault("outlet_open_times_s", []).append(engine.time_s)
            stage, done = enter("flow")
        for h in hooks:
            summary[hook_name(h)] = h.finish(run_dir)
        stage_steps = {"static": deck.static_steps, "flow": deck.flow_steps * deck.releases,
                       "blocked": deck.blocked_steps * deck.releases}
        summary["n_beads_end"] = int(engine.natoms)    # recycling keeps N: tests compare it
        summary["particle_steps_per_s"] = {k: engine.natoms * stage_steps[k] / v
                                           for k, v in wall.items() if v > 0}
        if in_run is not None:
            summary["in_run_hooks"] = {"calls": in_run.calls, "wall_s": in_run.wall_s}
        if checkpointer is not None:
            summary["checkpoints"] = {"interval_steps": checkpointer.interval_steps,
                                      "written": checkpointer.n_written}

    t, m_out, f_m, q = sampler.series()
    flow = {"mass_out_while_plugged_kg": marks.get("mass_static"),
            "mass_out_total_kg": float(m_out[-1]) if m_out.size else 0.0}
    n_open = marks.get("n_open_row")
    n_end = marks.get("n_close_row", len(t) - 1)
    if deck.flow_steps and n_open is not None and n_end > n_open + 2:
        # steady-state estimate: slope of M_out over the second half of the flow stage
        sel = slice(n_open + (n_end - n_open) // 2, n_end + 1)
        tt, mm = t[sel], m_out[sel]
        slope = float(np.polyfit(tt, mm, 1)[0]) if len(tt) >= 2 else float("nan")
        flow.update({"mean_mass_flow_kg_s": slope,
                     "mean_q_m_s": float(superficial_velocity_m_s(slope, mat.density_kg_m3, g.tube_radius_m)),
                     "averaging_window_s": [float(tt[0]), float(tt[-1])]})
    summary["outlet"] = flow
    summary["wall_time_s"] = time.perf_counter() - t0 + ctx["wall_prior_s"]
    if rank0:
        write_flow_csv(run_dir / "outlet_flow.csv", t, m_out, f_m, q, sampler.rows_load)
        atomic_write_json(run_dir / "summary.json", summary)
    return summary
