"""Batch and MPI speed figures (issue 6): printed, not asserted.

1. **Batch on 2 workers vs one after another.** Four equal runs (same small coupled section,
   seeds 1–4, so each settles its own bed: equal work) are run (a) one after another by this
   process through the same per-run code the Dask task uses (:func:`validation.batch.execute_run`:
   one engine child process per run), then (b) as a batch on a LocalCluster of 2 worker
   processes (:func:`validation.batch.run_batch`: Dask start-up, scheduling and the results
   table included). Same machine, same process tree. Target ratio (b)/(a) ≤ 0.6.
2. **MPI np = 2 speed-up** on a dense section (default 20 mm ≈ 29k beads, E = 1e7 Pa,
   dt = 1.28 µs): the bed is settled once on one rank (cached in --cache), both runs start
   from that same restart, and the plugged static stage (``--steps`` steps, no air) is timed
   by dem's own particle-steps/s of that stage. Target speed-up ≥ 1.6.

The batch pays a fixed ≈ 3.5 s (LocalCluster start-up, the workers' imports), so the ratio
depends on the length of the runs: measured idle, 0.70 with runs of 5 s (flow 0.05 s), 0.63
with 9.5 s (0.2 s), 0.54 with 19 s (0.5 s, the default: a real section run is minutes).

The machine's load average is printed with the figures: on a shared 2-core machine other
processes take cores from both measurements (unequally, so ratios are noisy).

Usage:  python3 benchmarks/batch.py [--only batch|mpi] [--section-mm 20] [--steps 2000]
                                    [--cache DIR] [--batch-flow-s 0.5]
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


def bench_batch(work: Path, flow_s: float) -> None:
    from validation.batch import execute_run, load_sweep, run_batch

    work.mkdir(parents=True, exist_ok=True)
    sweep_path = work / "sweep.toml"
    sweep_path.write_text(BATCH_SWEEP.format(flow_s=flow_s))
    sweep = load_sweep(sweep_path)
    print(f"[batch] load average before: {_load()}")
    seq = work / "sequential"
    t = time.perf_counter()
    for r in sweep.runs:
        res = execute_run(r.to_dict(), str(seq), str(seq / "packings"))
        assert res["state"] == "done", res
    t_seq = time.perf_counter() - t
    print(f"[batch] 4 runs one after another : {t_seq:7.1f} s wall (load {_load()})")
    t = time.perf_counter()
    out = run_batch(sweep, work / "parallel", workers=2, stream=open(os.devnull, "w"))
    t_par = time.perf_counter() - t
    assert out.n_done == 4, out
    print(f"[batch] 4 runs on 2 Dask workers  : {t_par:7.1f} s wall (load {_load()})")
    print(f"[batch] ratio parallel/sequential = {t_par / t_seq:.3f}   (target <= 0.6)")


def bench_mpi(work: Path, section_mm: float, steps: int, cache: Path) -> None:
    from dem.config import config_from_mapping
    from dem.launcher import Launch, launch_section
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
    print(f"[mpi] load average before: {_load()}")
    t = time.perf_counter()
    s1 = launch_section(cfg, work / "np1", cache_dir=cache)
    w1 = time.perf_counter() - t
    t = time.perf_counter()
    s2 = launch_section(cfg, work / "np2", Launch(np=2), cache_dir=cache)
    w2 = time.perf_counter() - t
    r1, r2 = s1["particle_steps_per_s"]["static"], s2["particle_steps_per_s"]["static"]
    n = s1["settled"]["n_beads"]
    print(f"[mpi] np=1: {r1:10.4g} particle-steps/s ({n / r1 * 1e3:.2f} ms/step), run wall {w1:.1f} s")
    print(f"[mpi] np=2: {r2:10.4g} particle-steps/s ({n / r2 * 1e3:.2f} ms/step), run wall {w2:.1f} s "
          f"(load {_load()})")
    print(f"[mpi] speed-up np=2/np=1 = {r2 / r1:.3f}   (target >= 1.6; wall-time ratio {w1 / w2:.3f})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", choices=("batch", "mpi"), default=None)
    ap.add_argument("--section-mm", type=float, default=20.0)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch-flow-s", type=float, default=0.5,
                    help="flow time of each run (0.5 s: ≈ 19 s of wall per run here)")
    ap.add_argument("--cache", default=None, help="packing cache for the MPI bed (default: temp dir)")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="granpipe-bench-batch-"))
    print(f"work directory {work}; {os.cpu_count()} cores")
    if args.only in (None, "batch"):
        bench_batch(work / "batch", args.batch_flow_s)
    if args.only in (None, "mpi"):
        cache = Path(args.cache) if args.cache else work / "cache"
        bench_mpi(work / "mpi", args.section_mm, args.steps, cache)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
