"""Worker-side helpers of benchmarks/coupling.py (importable in dem's worker process).

:func:`bench_child` runs dem's protocol with the air hook (or without) plus :class:`PeakMemory`,
which reports the worker's peak resident memory, so coupled and uncoupled runs of the same
bed can be compared.
"""
from __future__ import annotations

from dem.hooks import PassiveHook

__all__ = ["PeakMemory", "FixesOnly", "StepClock", "toggled_air_coupling", "bench_child",
           "same_run_child", "block_ratios"]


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
    """Issues the air hook's LIGGGHTS commands (the compiled CFD-coupling force fix) and is
    called from inside the run every step like the air hook, doing nothing: isolates the
    per-step cost of the force path and of the in-run callback (dem/callback.py), without the
    coupling's Python work. Without the callback shim dem would call it with `run 1` chunks."""

    name = "fixes_only"
    interval_steps = 1
    in_run = True

    def commands(self):
        from coupling.hook import AirCoupling

        return AirCoupling.commands(None)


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
    (LIGGGHTS' step plus the hooks called in it), s, with its step number."""

    name = "step_clock"
    stages = frozenset({"static"})
    interval_steps = 1
    in_run = True

    def __init__(self):
        self.steps, self.stamps = [], []

    def after_steps(self, engine, step, time_s):
        import time

        self.steps.append(int(step))
        self.stamps.append(time.perf_counter())

    def finish(self, run_dir):
        return {"steps": self.steps, "stamps_s": self.stamps}


def toggled_air_coupling(air_params, section_config, block_steps):
    """An AirCoupling whose refresh is on and off in alternate blocks of ``block_steps`` steps
    (on first): the same run then holds coupled and uncoupled steps side by side, a few
    hundred milliseconds apart, immune to the drift of a shared machine's speed. Off, the
    last fields keep acting (the force fixes' own cost is the same on and off)."""
    from coupling.hook import AirCoupling

    class ToggledAirCoupling(AirCoupling):
        def after_steps(self, engine, step, time_s):
            if ((step - self.first_step) // block_steps) % 2 == 0:
                super().after_steps(engine, step, time_s)

        def start(self, engine, time_s, run_dir):
            self.first_step = engine.step + 1
            super().start(engine, time_s, run_dir)

    return ToggledAirCoupling(air_params, section_config, record=False)


def same_run_child(cfg_mapping, run_dir, air_mapping, block_steps):
    """Worker side of the same-run measurement: a toggled air hook, then the step clock."""
    from coupling.params import AirParams
    from dem.config import config_from_mapping
    from dem.run import run_section_inprocess

    cfg = config_from_mapping(cfg_mapping)
    hooks = [toggled_air_coupling(AirParams.from_mapping(air_mapping), cfg, block_steps),
             StepClock()]
    s = run_section_inprocess(cfg, run_dir, hooks=hooks)
    s["block_steps"] = int(block_steps)
    s["first_step"] = hooks[0].first_step
    return s


def block_ratios(steps, stamps_s, first_step, block_steps, skip=2):
    """Per pair of adjacent blocks (refresh on, then off): mean step time on / off.

    Step k's time is the stamp at k minus the stamp at k − 1. The first ``skip`` steps of each
    block are left out (the step that switches pays for the air advancing over the whole
    preceding off block). Returns the array of pair ratios.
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
