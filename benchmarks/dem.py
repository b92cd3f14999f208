"""DEM speed figures (issue 3): printed, not asserted.

1. Wall time of a run that settles a dense 20 mm section (default config, ≈ 30k beads,
   E = 1e7 Pa, dt = 1.28 µs) versus the same run starting from the cached packing.
2. Particle-steps per second on that settled bed (plugged, static): in-process (library in a
   worker process, one ``run N``), the same with hook-sized chunks (``run k pre no`` × N/k),
   and the plain ``liggghts`` binary on the same restart + physics deck, same N. Ratio
   binary_time / in-process_time (target ≥ 0.97).

3. With ``--settle-compare``: settling the same section from an empty cache with today's
   protocol and with the staged one (``FAST_SETTLE``: a larger settling dt, then the run's dt
   for the final rest check; issue 17), one after the other in this run, each followed by
   the plugged static stage that measures the base load. Prints both wall times, their ratio
   (target >= 3), the load average around each, the packing fractions (target |Δφ| <= 0.005),
   the base loads over the weight (target within 5 %) and the rest criterion each met.

Usage:  python3 benchmarks/dem.py [--section-mm 20] [--steps 2000] [--cache DIR]
        python3 benchmarks/dem.py --settle-compare [--section-mm 20]
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# this file is benchmarks/dem.py: keep its directory off sys.path so `dem` is the package
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]


def _loop_times(log_text):
    return [float(x) for x in re.findall(r"Loop time of ([0-9.eE+-]+) on", log_text)]


# the staged settle measured against today's protocol (README, "Settling")
FAST_SETTLE = {"settle_rayleigh_fraction": 0.5}


def settle_compare(section_mm: float, work: Path, fast: dict) -> int:
    """Part 3 of the module docstring: today's settle against the staged one, one run."""
    from dem.config import config_from_mapping
    from dem.launcher import launch_section

    rows = []
    for name, protocol in (("today", {}), ("staged", dict(fast))):
        cfg = config_from_mapping({"geometry": {"section_length_m": section_mm * 1e-3},
                                   "protocol": {"flow_s": 0.0, "static_s": 2e-3, **protocol},
                                   "output": {"snapshot_interval_s": 0.0}}, load_extensions=False)
        load_before = os.getloadavg()[0]
        t = time.perf_counter()
        s = launch_section(cfg, work / f"settle-{name}", use_cache=False)
        wall = time.perf_counter() - t
        st = s["settled"]
        rows.append({"name": name, "protocol": protocol, "wall": wall, "settle_wall": s["settle_wall_s"],
                     "load": (load_before, os.getloadavg()[0]), "steps": s["settle_steps"],
                     "t_settle": s["settle_time_s"], "phi": st["packing_fraction"],
                     "mass_ratio": st["apparent_mass_ratio"], "base": st["base_load_n"],
                     "bulk": s["settled_bulk_vrms_m_s"], "top": s["settled_top_vrms_m_s"],
                     "n": st["n_beads"]})
        r = rows[-1]
        print(f"{name:7s} {protocol or '(defaults)'}: {r['n']} beads, settled in {r['steps']} steps "
              f"({r['t_settle'] * 1e3:.1f} ms simulated), settle {r['settle_wall']:.1f} s wall of "
              f"{r['wall']:.1f} s, load average {r['load'][0]:.2f} -> {r['load'][1]:.2f}; "
              f"φ = {r['phi']:.4f}, base load {r['base'] * 1e3:.4f} mN = {r['mass_ratio']:.4f} × weight, "
              f"bulk v_rms {r['bulk'] * 1e3:.3f} mm/s, top {r['top'] * 1e3:.2f} mm/s", flush=True)
    a, b = rows
    print(f"settle wall-time ratio today/staged: {a['settle_wall'] / b['settle_wall']:.2f} "
          f"(whole runs {a['wall'] / b['wall']:.2f}; target >= 3)")
    print(f"packing fraction: {a['phi']:.4f} -> {b['phi']:.4f}, Δφ = {b['phi'] - a['phi']:+.4f} (target ±0.005)")
    print(f"base load: {b['base'] / a['base']:.4f} of today's (target within 5 %)")
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--section-mm", type=float, default=20.0)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--chunk", type=int, default=50, help="hook-style chunk length, steps")
    ap.add_argument("--cache", default=None, help="packing cache dir (default: a fresh temp dir)")
    ap.add_argument("--settle-velocity", type=float, default=2e-3,
                    help="protocol.settle_velocity_m_s (rms bead speed that counts as settled)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="alternate binary / in-process this many times; report the fastest of each "
                         "(the machine is shared: the minimum is the least disturbed figure)")
    ap.add_argument("--settle-compare", action="store_true",
                    help="only part 3: today's settle against the staged one (FAST_SETTLE)")
    args = ap.parse_args(argv)
    if args.settle_compare:
        return settle_compare(args.section_mm, Path(tempfile.mkdtemp(prefix="granpipe-settle-")),
                              FAST_SETTLE)

    from dem.config import config_from_mapping
    from dem.deck import build_deck
    from dem.launcher import launch_section
    from dem.worker import call_in_worker

    work = Path(tempfile.mkdtemp(prefix="granpipe-bench-"))
    cache = Path(args.cache) if args.cache else work / "cache"
    cfg = config_from_mapping({"geometry": {"section_length_m": args.section_mm * 1e-3},
                               "protocol": {"flow_s": 0.0, "static_s": 0.0,
                                            "settle_velocity_m_s": args.settle_velocity},
                               "output": {"snapshot_interval_s": 0.0}}, load_extensions=False)
    t = time.perf_counter()
    s1 = launch_section(cfg, work / "settle", cache_dir=cache)
    t_settle = time.perf_counter() - t
    t = time.perf_counter()
    s2 = launch_section(cfg, work / "cached", cache_dir=cache)
    t_cached = time.perf_counter() - t
    n = s1["settled"]["n_beads"]
    print(f"section {args.section_mm:g} mm: {n} beads, packing fraction {s1['settled']['packing_fraction']:.4f}, "
          f"settled in {s1.get('settle_steps')} steps ({s1.get('settle_time_s', float('nan')):.4f} s simulated)")
    print(f"run that settles: {t_settle:8.1f} s wall (from_cache={s1['from_cache']})")
    print(f"cached start    : {t_cached:8.1f} s wall (from_cache={s2['from_cache']})  "
          f"speed-up {t_settle / t_cached:.1f}x")

    restart = next(cache.glob(f"{s1['packing_key']}.restart"))
    deck = build_deck(cfg, mesh_dir=str(work / "settle"))
    header = deck.restart_header(str(restart))
    bench_in = work / "binary" / "bench.in"
    bench_in.parent.mkdir(parents=True, exist_ok=True)
    bench_in.write_text("\n".join([*header, *deck.physics, "run 0", f"run {args.steps}"]) + "\n")
    t_bins, t_ins, t_chunks = [], [], []
    for i in range(args.repeats):
        subprocess.run(["liggghts", "-in", "bench.in", "-log", "log.liggghts", "-screen", "screen.txt"],
                       cwd=bench_in.parent, check=True)
        t_bins.append(_loop_times((bench_in.parent / "log.liggghts").read_text())[-1])
        res = call_in_worker("dem.bench:time_runs", str(restart), header, list(deck.physics), args.steps,
                             args.chunk, str(work / "inproc" / "log.liggghts"))
        t_ins.append(res["one_run_s"])
        t_chunks.append(res["chunked_s"])
        print(f"  repeat {i + 1}: binary {t_bins[-1]:.2f} s, in-process {t_ins[-1]:.2f} s, "
              f"chunked {t_chunks[-1]:.2f} s (load {os.getloadavg()[0]:.2f})", flush=True)
    t_bin, t_in = min(t_bins), min(t_ins)
    res["chunked_s"] = min(t_chunks)
    t_bin_wall = float("nan")
    ps = lambda sec: n * args.steps / sec  # noqa: E731
    print(f"binary `liggghts` : {t_bin:7.2f} s for {args.steps} steps  {ps(t_bin):.3e} particle-steps/s "
          f"({t_bin / args.steps * 1e3:.2f} ms/step, LIGGGHTS loop time)")
    print(f"in-process, 1 run : {t_in:7.2f} s  {ps(t_in):.3e} particle-steps/s")
    print(f"in-process, run {args.chunk} pre no ×{args.steps // args.chunk}: {res['chunked_s']:7.2f} s  "
          f"{ps(res['chunked_s']):.3e} particle-steps/s")
    print(f"ratio binary/in-process: one run {t_bin / t_in:.3f}, chunked {t_bin / res['chunked_s']:.3f} "
          f"(best/best; median/median {np.median(t_bins) / np.median(t_ins):.3f}; target >= 0.97; "
          f"load {os.getloadavg()[0]:.2f})")
    print(f"work dir: {work}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
