"""Batch and MPI speed figures (issue 6, issue 17): printed, not asserted.

First the compiled caches are warmed (the coupling's kernels, dem's callback shim), so no
timed run pays a compile.

1. **Batch on 2 workers vs one after another.** Four equal runs (same small coupled section,
   seeds 1–4, so each settles its own bed: equal work) are run (a) one after another by this
   process through the same per-run code the Dask task uses (:func:`validation.batch.execute_run`:
   one engine child process per run, then the run's analysis), then (b) as a batch on a
   LocalCluster of 2 worker processes (:func:`validation.batch.run_batch`: Dask start-up,
   scheduling and the results table included). Same machine, same process tree. Target
   ratio (b)/(a) ≤ 0.55. Then the breakdown of (b), from every run's ``status.json``: start-up
   until the first run starts, each run's engine wall two at a time against one at a time,
   the rest of a task (its analysis), the idle tail (one worker done, the other still
   running) and what follows the last run.
2. **MPI np = 2 speed-up** on a dense section (default 20 mm ≈ 30k beads, E = 1e7 Pa,
   dt = 1.28 µs): the bed is settled once on one rank (cached in --cache), every run starts
   from that same restart, and the plugged static stage (``--steps`` steps, no air) is timed
   by dem's own particle-steps/s of that stage. np = 1, np = 2 with the balanced window
   (dem/run.py) and np = 2 with the box's uniform slabs (``GRANPIPE_MPI_BALANCE=0``)
   alternate, ``--repeats`` runs of each; printed as best/best and median/median, with the
   beads of every rank. Target speed-up ≥ 1.85.

The batch pays a fixed start-up and each task an analysis, so the ratio depends on the length
of the runs (README, "Batches"). The machine's load average is printed beside every figure:
on a shared 2-core machine other processes take cores from both measurements (unequally, so
ratios are noisy); run it under a high priority.

Usage:  python3 benchmarks/batch.py [--only batch|mpi] [--section-mm 20] [--steps 2000]
                                    [--cache DIR] [--batch-flow-s 0.5] [--repeats 3]
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

# this file is benchmarks/batch.py: keep its directory off sys.path so packages import cleanly
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

BATCH_SWEEP = """
[batch]
name = "benchmark: 4 equal runs"
[base.material]
diameters_m = [0.5e-3, 0.55e-3]
number_weights = [0.5, 0.5]
[base.geometry]
section_length_m = 10e-3
aperture_m = 2.4e-3
[base.time]
rayleigh_fraction = 0.3
[base.protocol]
settle_min_s = 0.005
settle_velocity_m_s = 0.02
flow_s = {flow_s}
[base.output]
snapshot_interval_s = 0.0
[base.air]
bin_width_m = 0.5e-3
coupling_interval_steps = 10
[grid]
"protocol.seed" = [1, 2, 3, 4]
"""


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def warm_caches() -> None:
    """Build, once, what a first run would otherwise compile inside a timed run: the
    coupling's compiled kernels (coupling.native) and dem's LIGGGHTS callback shim."""
    import ctypes

    from coupling.native import ensure_built
    from dem.callback import load_shim, shim_error
    from dem.library import LIBRARY_NAME

    t = time.perf_counter()
    ensure_built()
    # the shim links the loaded LIGGGHTS library: load it here (no instance) to build it
    if load_shim(ctypes.CDLL(LIBRARY_NAME, mode=ctypes.RTLD_GLOBAL)) is None:
        print(f"[warm] callback shim unavailable: {shim_error()}")
    print(f"[warm] compiled caches ready in {time.perf_counter() - t:.1f} s")


def _status(run_dir: Path) -> dict:
    import json

    return json.loads((run_dir / "status.json").read_text())


def bench_batch(work: Path, flow_s: float) -> None:
    import statistics

    from validation.batch import execute_run, load_sweep, run_batch

    work.mkdir(parents=True, exist_ok=True)
    sweep_path = work / "sweep.toml"
    sweep_path.write_text(BATCH_SWEEP.format(flow_s=flow_s))
    sweep = load_sweep(sweep_path)
    print(f"[batch] load average before: {_load()}")
    seq = work / "sequential"
    t = time.perf_counter()
    seq_call, seq_engine = [], []
    for r in sweep.runs:
        t1 = time.perf_counter()
        res = execute_run(r.to_dict(), str(seq), str(seq / "packings"))
        assert res["state"] == "done", res
        seq_call.append(time.perf_counter() - t1)
        seq_engine.append(float(res["wall_s"]))
    t_seq = time.perf_counter() - t
    print(f"[batch] 4 runs one after another : {t_seq:7.1f} s wall (load {_load()})")
    par = work / "parallel"
    t_epoch, t = time.time(), time.perf_counter()
    out = run_batch(sweep, par, workers=2, stream=open(os.devnull, "w"))
    t_par = time.perf_counter() - t
    t_end_epoch = t_epoch + t_par
    assert out.n_done == 4, out
    print(f"[batch] 4 runs on 2 Dask workers  : {t_par:7.1f} s wall (load {_load()})")
    print(f"[batch] ratio parallel/sequential = {t_par / t_seq:.3f}   (target <= 0.55)")

    # where the parallel wall goes (status.json of every run: start, end, engine wall, worker)
    st = [_status(par / r.dirname) for r in sweep.runs]
    starts = sorted(x["started_epoch_s"] for x in st)
    ends = [x["finished_epoch_s"] for x in st]
    engine = [float(x["wall_s"]) for x in st]
    task = [e - b for b, e in zip((x["started_epoch_s"] for x in st), ends)]
    last_by_worker = {}
    for x in st:
        last_by_worker[x["pid"]] = max(last_by_worker.get(x["pid"], 0.0), x["finished_epoch_s"])
    tail = max(ends) - min(last_by_worker.values()) if len(last_by_worker) > 1 else 0.0
    busy = sum(task)
    print("[batch] breakdown of the parallel wall:")
    print(f"[batch]   start-up (call -> first run starts)   {starts[0] - t_epoch:6.1f} s "
          f"(second worker's first run {starts[1] - t_epoch:.1f} s)")
    print(f"[batch]   engine wall per run, sequential     {statistics.mean(seq_engine):6.1f} s "
          f"(min {min(seq_engine):.1f}, max {max(seq_engine):.1f})")
    print(f"[batch]   engine wall per run, 2 at a time    {statistics.mean(engine):6.1f} s "
          f"(min {min(engine):.1f}, max {max(engine):.1f}): x{statistics.mean(engine) / statistics.mean(seq_engine):.3f}")
    print(f"[batch]   rest of a task (analysis, files)    seq {statistics.mean(seq_call) - statistics.mean(seq_engine):5.1f} s, "
          f"parallel {statistics.mean(task) - statistics.mean(engine):5.1f} s")
    print(f"[batch]   tasks' busy time / 2 workers        {busy / 2:6.1f} s "
          f"({len(last_by_worker)} worker process(es) ran tasks)")
    print(f"[batch]   idle tail (one worker done)         {tail:6.1f} s")
    print(f"[batch]   after the last run (results table, cluster close) {t_end_epoch - max(ends):5.1f} s")
    print(f"[batch]   ideal (sequential / 2)              {t_seq / 2:6.1f} s -> ratio 0.500")
    # the two runs sharing the machine slow each other (caches, memory): with no start-up,
    # no idle tail and nothing after the last run, the batch would still take the tasks'
    # busy time over 2 workers
    print(f"[batch]   floor at this contention (busy / 2) {busy / 2:6.1f} s -> ratio "
          f"{busy / 2 / t_seq:.3f}")


def _mpi_once(cfg, work: Path, np_: int, cache: Path, balance: bool) -> dict:
    from dem.launcher import Launch, launch_section
    from dem.run import MPI_BALANCE_ENV

    os.environ[MPI_BALANCE_ENV] = "1" if balance else "0"
    try:
        tag = f"np{np_}" + ("" if balance or np_ == 1 else "-uniform")
        t = time.perf_counter()
        s = launch_section(cfg, work / f"{tag}-{time.monotonic_ns()}", Launch(np=np_), cache_dir=cache)
        s["bench_wall_s"] = time.perf_counter() - t
        s["bench_load"] = _load()
        return s
    finally:
        os.environ.pop(MPI_BALANCE_ENV, None)


def bench_mpi(work: Path, section_mm: float, steps: int, cache: Path, repeats: int) -> None:
    import statistics

    from dem.config import config_from_mapping
    from dem.launcher import launch_section
    from dem.run import DECK_VERSION

    work.mkdir(parents=True, exist_ok=True)
    base = {"geometry": {"section_length_m": section_mm * 1e-3},
            "protocol": {"flow_s": 0.0, "static_s": 0.0}, "output": {"snapshot_interval_s": 0.0}}
    cfg0 = config_from_mapping(base, load_extensions=False)
    t = time.perf_counter()
    s0 = launch_section(cfg0, work / "settle", cache_dir=cache)      # settles once (cached afterwards)
    print(f"[mpi] {s0['settled']['n_beads']} beads, φ = {s0['settled']['packing_fraction']:.4f}; "
          f"bed {'from cache' if s0['from_cache'] else 'settled'} in {time.perf_counter() - t:.1f} s")
    static_s = steps * s0["dt_s"]
    cfg = config_from_mapping(dict(base, protocol={"flow_s": 0.0, "static_s": static_s}),
                              load_extensions=False)
    # same bed for both: the packing key ignores static_s; offer the 1-rank bed to 2 ranks
    k1 = cfg.packing_key({"deck_version": DECK_VERSION, "nprocs": 1})
    k2 = cfg.packing_key({"deck_version": DECK_VERSION, "nprocs": 2})
    for ext in (".restart", ".json"):
        shutil.copy(cache / f"{k1}{ext}", cache / f"{k2}{ext}")
    n = s0["settled"]["n_beads"]
    print(f"[mpi] {steps} static steps per run; np=1, np=2 balanced and np=2 uniform slabs "
          f"alternate, {repeats} of each; load average before: {_load()}")
    kinds = [(1, True), (2, True), (2, False)]
    rates = {k: [] for k in kinds}
    for i in range(repeats):
        order = kinds if i % 2 == 0 else kinds[::-1]
        for np_, balance in order:
            s = _mpi_once(cfg, work, np_, cache, balance)
            r = s["particle_steps_per_s"]["static"]
            rates[(np_, balance)].append(r)
            what = "np=1        " if np_ == 1 else ("np=2 balanced" if balance else "np=2 uniform ")
            extra = ""
            if np_ > 1:
                extra = (f", beads per rank {s['beads_per_rank']}, window shift "
                         f"{1e3 * s.get('window_shift_m', 0.0):+.3f} mm")
            print(f"[mpi]   {what}: {r:10.4g} particle-steps/s ({n / r * 1e3:.2f} ms/step), "
                  f"run wall {s['bench_wall_s']:.1f} s (load {s['bench_load']}){extra}")
    r1, r2, r2u = rates[(1, True)], rates[(2, True)], rates[(2, False)]
    print(f"[mpi] speed-up np=2/np=1, balanced: best/best {max(r2) / max(r1):.3f}, "
          f"median/median {statistics.median(r2) / statistics.median(r1):.3f}   (target >= 1.85)")
    print(f"[mpi] speed-up np=2/np=1, uniform slabs: best/best {max(r2u) / max(r1):.3f}, "
          f"median/median {statistics.median(r2u) / statistics.median(r1):.3f}   (load {_load()})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", choices=("batch", "mpi"), default=None)
    ap.add_argument("--section-mm", type=float, default=20.0)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch-flow-s", type=float, default=0.5,
                    help="flow time of each run (0.5 s: ≈ 19 s of wall per run here)")
    ap.add_argument("--cache", default=None, help="packing cache for the MPI bed (default: temp dir)")
    ap.add_argument("--repeats", type=int, default=3, help="MPI: runs of each kind, alternated")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="granpipe-bench-batch-"))
    print(f"work directory {work}; {os.cpu_count()} cores")
    warm_caches()
    if args.only in (None, "batch"):
        bench_batch(work / "batch", args.batch_flow_s)
    if args.only in (None, "mpi"):
        cache = Path(args.cache) if args.cache else work / "cache"
        bench_mpi(work / "mpi", args.section_mm, args.steps, cache, args.repeats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
