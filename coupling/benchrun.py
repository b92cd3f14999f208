"""Worker-side helpers of benchmarks/coupling.py (importable in dem's worker process).

:func:`bench_child` runs dem's protocol with the air hook (or without) plus :class:`PeakMemory`,
which reports the worker's peak resident memory, so coupled and uncoupled runs of the same
bed can be compared.
"""
from __future__ import annotations

from dem.hooks import PassiveHook

__all__ = ["PeakMemory", "FixesOnly", "StepClock", "toggled_air_coupling", "bench_child",
           "same_run_child", "block_ratios", "ForceFixAB", "force_fix_child"]


class PeakMemory(PassiveHook):
    """Hook that only measures: the worker's peak RSS, and the CPU time (user + sys, less
    sensitive than wall time to other jobs on a shared machine) and wall time from the start of
    the first hooked stage to the end. Its interval is huge, so it adds no run chunks."""

    name = "memory"

    def __init__(self, section_config=None):
        pass

    def start(self, engine, time_s, run_dir):
        import resource
        import time

        ru = resource.getrusage(resource.RUSAGE_SELF)
        self._cpu0 = ru.ru_utime + ru.ru_stime
        self._wall0 = time.perf_counter()
        self._step0 = engine.step
        self._natoms = engine.natoms

    def finish(self, run_dir):
        import resource
        import time

        ru = resource.getrusage(resource.RUSAGE_SELF)
        return {"max_rss_kib": ru.ru_maxrss, "cpu_s": ru.ru_utime + ru.ru_stime - self._cpu0,
                "wall_s": time.perf_counter() - self._wall0, "natoms": self._natoms}


class FixesOnly(PassiveHook):
    """Issues the air hook's LIGGGHTS commands (its compiled force fix, with zero fields) and is
    called from inside the run every step like the air hook, doing nothing: isolates the
    per-step cost of the force path and of the in-run callback (dem/callback.py), without the
    coupling's Python work. Without the callback shim dem would call it with `run 1` chunks."""

    name = "fixes_only"
    interval_steps = 1
    in_run = True

    def __init__(self):
        self.native_force = False

    def commands(self):
        from coupling.hook import air_force_commands, native_force_available

        self.native_force = native_force_available()
        return air_force_commands(self.native_force)

    def after_commands(self, engine):
        from coupling.hook import bind_air_force

        if self.native_force:
            bind_air_force(engine)


def bench_child(cfg_mapping, run_dir, air_mapping):
    from coupling.hook import AirCoupling
    from coupling.params import AirParams
    from dem.config import config_from_mapping
    from dem.run import run_section_inprocess

    cfg = config_from_mapping(cfg_mapping)
    hooks = []
    if air_mapping == "fixes_only":
        hooks.append(FixesOnly())
    elif air_mapping is not None:
        hook = AirCoupling(AirParams.from_mapping(air_mapping), cfg, record=True)
        hooks.append(hook)
    # last, so its clock starts after the other hooks' start(): the air hook's one-time set-up
    # is not a per-step cost; the "incl. start-up" wall time printed by the benchmark keeps it
    from coupling.native import WorkerImports

    hooks += [WorkerImports(), PeakMemory()]
    return run_section_inprocess(cfg, run_dir, hooks=hooks)


class StepClock(PassiveHook):
    """In-run hook called every step, after the other hooks: the wall time of every step
    (LIGGGHTS' step plus the hooks called in it), s, with its step number. With ``toggle`` (a
    :func:`toggled_air_coupling` hook) it also switches the coupling on and off in alternate
    blocks of ``block_steps`` steps (on first), deciding at step k − 1 for step k, so step k's
    refresh and force are both on or both off."""

    name = "step_clock"
    stages = frozenset({"static"})
    interval_steps = 1
    in_run = True

    def __init__(self, toggle=None, block_steps=100):
        self.steps, self.stamps = [], []
        self.toggle, self.block_steps = toggle, int(block_steps)
        self.first_step = None

    def start(self, engine, time_s, run_dir):
        self.first_step = engine.step + 1

    def after_steps(self, engine, step, time_s):
        import time

        self.steps.append(int(step))
        self.stamps.append(time.perf_counter())
        if self.toggle is not None:
            block = (int(step) + 1 - self.first_step) // self.block_steps
            self.toggle.set_coupled(engine, block % 2 == 0)

    def finish(self, run_dir):
        return {"steps": self.steps, "stamps_s": self.stamps, "first_step": self.first_step}


def toggled_air_coupling(air_params, section_config):
    """An AirCoupling that :class:`StepClock` switches off and on inside one run: off, it
    neither refreshes nor (with the compiled linear force, coupling/hook.py) applies its
    force, so the same run holds coupled and uncoupled steps side by side, a few hundred
    milliseconds apart, immune to the drift of a shared machine's speed. With LIGGGHTS'
    implicit fix instead, only the refresh is switched (that fix cannot be switched off
    inside a run): the figure then leaves out the force's own cost."""
    from coupling.hook import FORCE_FIX, AirCoupling

    class ToggledAirCoupling(AirCoupling):
        coupled = True

        def set_coupled(self, engine, on):
            if on != self.coupled:
                self.coupled = on
                if self.native_force:
                    engine.enable_linear_force(FORCE_FIX, on)

        def after_steps(self, engine, step, time_s):
            if self.coupled:
                super().after_steps(engine, step, time_s)

    return ToggledAirCoupling(air_params, section_config, record=False)


def same_run_child(cfg_mapping, run_dir, air_mapping, block_steps):
    """Worker side of the same-run measurement: a toggled air hook, then the step clock."""
    from coupling.params import AirParams
    from dem.config import config_from_mapping
    from dem.run import run_section_inprocess

    cfg = config_from_mapping(cfg_mapping)
    air = toggled_air_coupling(AirParams.from_mapping(air_mapping), cfg)
    clock = StepClock(toggle=air, block_steps=block_steps)
    s = run_section_inprocess(cfg, run_dir, hooks=[air, clock])
    s["block_steps"] = int(block_steps)
    s["first_step"] = clock.first_step
    s["force_switched"] = bool(air.native_force)
    return s


def block_ratios(steps, stamps_s, first_step, block_steps, skip=2):
    """Per pair of adjacent blocks (coupling on, then off): mean step time on / off.

    Step k's time is the stamp at k minus the stamp at k − 1. The first ``skip`` steps of each
    block are left out (transients of the switch); with a refresh every N > 1 steps and blocks
    of whole refresh periods use ``skip=0``, or the refresh weighs more than 1/N. Returns the
    array of pair ratios.
    """
    import numpy as np

    steps = np.asarray(steps)
    dt = np.diff(np.asarray(stamps_s))
    steps = steps[1:]
    block = (steps - first_step) // block_steps
    within = (steps - first_step) % block_steps
    keep = within >= skip
    ratios = []
    for b in range(0, int(block.max()), 2):
        on = dt[keep & (block == b)]
        off = dt[keep & (block == b + 1)]
        if on.size and off.size:
            ratios.append(float(np.mean(on) / np.mean(off)))
    return np.array(ratios)


class ForceFixAB(PassiveHook):
    """The air force's fixes against the uncoupled deck, inside one process (benchmarks/
    force_fix.py): at the start of the plugged stage it alternates, in ``rounds`` rounds of
    ``steps``-step runs (the order reversed every other round), the deck's own ``fix gravity``
    ("gravity", uncoupled), the compiled linear force with gravity folded in ("folded",
    coupling/hook.py) and LIGGGHTS' ``couple/cfd/force/implicit`` beside ``fix gravity``
    ("implicit", the fallback). The fields are zero: the per-bead arithmetic costs the same
    at any value. The bed is plugged and at rest, so the configs step the same physics."""

    name = "force_fix_ab"
    stages = frozenset({"static"})

    def __init__(self, rounds=10, steps=200):
        self.rounds, self.steps = int(rounds), int(steps)
        self.per_step_s = {"gravity": [], "folded": [], "implicit": []}

    def start(self, engine, time_s, run_dir):
        import time

        from coupling.hook import (FIELD_DRAG, FIELD_FORCE_UP, FORCE_FIX, air_force_commands,
                                   bind_air_force)
        from dem.deck import GRAVITY_FIX, GRAVITY_M_S2

        gravity = f"fix {GRAVITY_FIX} all gravity {GRAVITY_M_S2:.10g} vector 0.0 0.0 -1.0"
        switch_on = {"gravity": [], "folded": air_force_commands(True),
                     "implicit": air_force_commands(False)}
        # unfixing couple/cfd/force/implicit also deletes the fields it registered
        switch_off = {"gravity": [],
                      "folded": [f"unfix {FORCE_FIX}", f"unfix {FIELD_DRAG}",
                                 f"unfix {FIELD_FORCE_UP}", gravity],
                      "implicit": [f"unfix {FORCE_FIX}", "unfix air_coupling"]}
        order = ("gravity", "folded", "implicit")
        engine.run(self.steps, pre=True)          # warm-up: the first run's neighbour build
        for r in range(self.rounds):
            for config in (order if r % 2 == 0 else order[::-1]):
                engine.commands(switch_on[config])
                if config == "folded":
                    bind_air_force(engine)
                engine.run(0, pre=True)
                t0 = time.perf_counter()
                engine.run(self.steps, pre=False)
                self.per_step_s[config].append((time.perf_counter() - t0) / self.steps)
                engine.commands(switch_off[config])

    def finish(self, run_dir):
        return {"per_step_s": self.per_step_s, "steps": self.steps}


def force_fix_child(cfg_mapping, run_dir, rounds, steps):
    from dem.config import config_from_mapping
    from dem.run import run_section_inprocess

    return run_section_inprocess(config_from_mapping(cfg_mapping), run_dir,
                                 hooks=[ForceFixAB(rounds, steps)])
