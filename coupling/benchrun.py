"""Worker-side helpers of benchmarks/coupling.py (importable in dem's worker process).

:func:`bench_child` runs dem's protocol with the air hook (or without) plus :class:`PeakMemory`,
which reports the worker's peak resident memory, so coupled and uncoupled runs of the same
bed can be compared.
"""
from __future__ import annotations

__all__ = ["PeakMemory", "FixesOnly", "bench_child"]


class PeakMemory:
    """Hook that only measures: the worker's peak RSS, and the CPU time (user + sys, less
    sensitive than wall time to other jobs on a shared machine) and wall time from the start of
    the first hooked stage to the end. Its interval is huge, so it adds no run chunks."""

    name = "memory"
    stages = frozenset({"static", "flow", "blocked"})
    interval_steps = 10 ** 9

    def __init__(self, section_config=None):
        pass

    def commands(self):
        return []

    def start(self, engine, time_s, run_dir):
        import resource
        import time

        ru = resource.getrusage(resource.RUSAGE_SELF)
        self._cpu0 = ru.ru_utime + ru.ru_stime
        self._wall0 = time.perf_counter()
        self._step0 = engine.step
        self._natoms = engine.natoms

    def after_steps(self, engine, step, time_s):
        pass

    def finish(self, run_dir):
        import resource
        import time

        ru = resource.getrusage(resource.RUSAGE_SELF)
        return {"max_rss_kib": ru.ru_maxrss, "cpu_s": ru.ru_utime + ru.ru_stime - self._cpu0,
                "wall_s": time.perf_counter() - self._wall0, "natoms": self._natoms}


class FixesOnly:
    """Issues the air hook's LIGGGHTS commands (the compiled CFD-coupling force fix) and is
    called from inside the run every step like the air hook, doing nothing: isolates the
    per-step cost of the force path and of the in-run callback (dem/callback.py), without the
    coupling's Python work. Without the callback shim dem would call it with `run 1` chunks."""

    name = "fixes_only"
    stages = frozenset({"static", "flow", "blocked"})
    interval_steps = 1
    in_run = True

    def commands(self):
        from coupling.hook import AirCoupling

        return AirCoupling.commands(None)

    def start(self, engine, time_s, run_dir):
        pass

    def after_steps(self, engine, step, time_s):
        pass

    def finish(self, run_dir):
        return {}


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
