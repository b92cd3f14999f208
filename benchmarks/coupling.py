"""Speed of the air coupling (issue 4 targets), measured against a baseline in the same run.

Prints:
- coupled / uncoupled time per step of the plugged dense stage of the default 20 mm section
  (≈ 30k beads, same cached bed), measured INSIDE ONE RUN: the coupling (refresh and force)
  is switched on and off in alternate blocks of ``--block-steps`` steps and the median of the
  adjacent blocks' ratios is taken. Target ≤ 1.02 with the fields refreshed every step
  (N = 1), ≤ 1.005 at N = 10 (issue 17). This is the headline figure: this VM's speed wanders
  by tens of % within seconds, which the separate runs below cannot average out. With
  LIGGGHTS' implicit force fix (no compiled force) only the refresh can be switched inside a
  run: the figure then leaves the force out, and no verdict is printed against the target;
- the same ratios from separate interleaved runs (best round against best round, and the
  median of each round's own ratio), and a run with the force fix but no coupling work;
- peak memory (max RSS of the worker process) coupled / uncoupled: the largest round against
  the largest round, and the median of the rounds' own ratios; target ≤ 1.5;

Every ratio is printed with the load average (1 min, ``os.getloadavg``) at the start and end
of what it measured: on a shared machine a ratio means little without it.
- one exact binning pass, one per-bead force split and one air solve on that bed, against a
  plain numpy linear-hat binning of the same beads.

Usage: ``python3 benchmarks/coupling.py [--steps 600] [--rounds 3] [--section-length-m 0.02]
[--same-run-steps 6000] [--block-steps 10] [--same-run-only]``.
The first run settles and caches the bed (minutes); later runs reuse it.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# Run as a script, this file's directory is sys.path[0], and its siblings (coupling.py, dem.py)
# would shadow the granpipe packages of the same names: drop it.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]


# targets (issue 17): coupled / uncoupled time per step
TARGET_N1, TARGET_N10 = 1.02, 1.005
TARGET_MEMORY = 1.5


def _load() -> float:
    """The 1-minute load average."""
    return os.getloadavg()[0]


def _verdict(value, target) -> str:
    return f"target <= {target}: {'met' if value <= target else 'NOT met'}"


def _timed_run(cfg_mapping, run_dir, air_mapping, label):
    from dem.worker import call_in_worker

    t0 = time.perf_counter()
    s = call_in_worker("coupling.benchrun:bench_child", cfg_mapping, str(run_dir), air_mapping,
                       log_files=(Path(run_dir) / "log.liggghts",))
    rate = s["particle_steps_per_s"]["static"]
    print(f"  {label:<22s} {rate:.4g} particle-steps/s, max RSS {s['memory']['max_rss_kib'] / 1024:.0f} MiB "
          f"({time.perf_counter() - t0:.1f} s incl. start-up; load average {_load():.1f})",
          file=sys.stderr, flush=True)
    return s


def kernel_timings(run_dir, bin_width_m=0.525e-3, repeats=200):
    """Exact binning, force split, air step vs numpy linear-hat, on a settled bed's beads."""
    from coupling.air import AirColumn
    from coupling.binning import bin_particles, linear_hat_binning_numpy, split_to_particles
    from coupling.params import AirParams

    bed = np.load(Path(run_dir) / "settled.npz")
    layout = json.loads((Path(run_dir) / "layout.json").read_text())
    x = np.ascontiguousarray(bed["positions_m"])
    r = np.ascontiguousarray(bed["radii_m"])
    v = np.zeros_like(x)
    z_top = layout["z_section_top_m"]
    length = z_top - layout["z_cone_top_m"]
    n_bins = int(round(length / bin_width_m))
    h = length / n_bins
    slot, lower = np.empty(len(r), dtype=np.intp), np.empty(len(r))
    out_a, out_b = np.empty(len(r)), np.empty(len(r))

    def best(fn):
        fn()
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return float(np.median(times))

    t_exact = best(lambda: bin_particles(x, v, r, z_top, h, n_bins, slot, lower))
    t_hat = best(lambda: linear_hat_binning_numpy(x, v, r, z_top, h, n_bins))
    coef = np.ones(n_bins)
    t_split = best(lambda: split_to_particles(slot, lower, r, coef, coef, out_a, out_b))
    vol, _ = bin_particles(x, v, r, z_top, h, n_bins, slot, lower)
    c = vol / (np.pi * layout["tube_radius_m"] ** 2 * h)
    col = AirColumn(AirParams(), n_bins, c, bin_width_m=h)
    t_air = best(lambda: col.step(1.28e-6, c, np.zeros(n_bins)))
    return {"n_beads": int(len(r)), "n_bins": n_bins, "exact_binning_s": t_exact,
            "numpy_linear_hat_s": t_hat, "force_split_s": t_split, "air_step_s": t_air}


def same_run(cfg, out, args):
    """N = 1 and N = 10 measured inside one run each: the coupling (refresh and force) is
    switched on and off in alternate blocks, and the ratio of mean step times is taken within
    each adjacent pair of blocks (coupling.benchrun.block_ratios). This is the robust figure on
    a machine whose speed drifts. Off, the only coupling work left is two calls per step into
    Python (the step clock and the idle hook), which makes the ratio ≈ 0.1 % too small."""
    from coupling.benchrun import block_ratios
    from dem.worker import call_in_worker

    block = args.block_steps
    cfg = {k: dict(v) for k, v in cfg.items()}
    cfg["protocol"]["static_s"] = args.same_run_steps * cfg["protocol"]["flow_s"]
    for interval in (1, 10):
        run_dir = out / f"same_run_n{interval}"
        load0 = _load()
        s = call_in_worker("coupling.benchrun:same_run_child", cfg, str(run_dir),
                           {"coupling_interval_steps": interval}, block,
                           log_files=(run_dir / "log.liggghts",))
        clock = s["step_clock"]
        # N > 1 with blocks of whole refresh periods: every step counts (each on block holds
        # its one refresh per N steps at its steady weight); N = 1: the first two steps of a
        # block are left out (the first refresh after an off block starts from a cold cache,
        # which a run refreshed every step never does)
        skip = 2 if interval == 1 or block % interval else 0
        r = block_ratios(clock["steps"], clock["stamps_s"], s["first_step"], block, skip=skip)
        q1, med, q3 = np.percentile(r, [25, 50, 75])
        target = TARGET_N1 if interval == 1 else TARGET_N10
        if s["force_switched"]:
            what, verdict = "refresh and force switched", _verdict(med, target)
        else:
            # LIGGGHTS' implicit fix stays on in the off blocks: only the refresh is measured
            what = "refresh only switched: LIGGGHTS' implicit force fix stays on"
            verdict = (f"the force's cost is NOT in this figure, so no verdict against the "
                       f"target <= {target} (see the separate runs)")
        print(f"[same run] N={interval}: coupled / uncoupled {med:.3f} ({what}; median of "
              f"{r.size} pairs of {block}-step blocks, quartiles {q1:.3f}–{q3:.3f}; load average "
              f"{load0:.1f} → {_load():.1f}; {verdict})")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=600, help="plugged-stage steps per run")
    ap.add_argument("--section-length-m", type=float, default=20e-3)
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best of)")
    ap.add_argument("--out", default=None, help="directory for the run directories")
    ap.add_argument("--same-run-steps", type=int, default=6000,
                    help="steps of each same-run on/off measurement")
    ap.add_argument("--block-steps", type=int, default=10,
                    help="steps per on or off block (a multiple of 10: N = 10 refreshes once a block)")
    ap.add_argument("--same-run-only", action="store_true",
                    help="only the same-run on/off measurement (no separate runs, no memory)")
    args = ap.parse_args(argv)

    from coupling.native import ensure_built
    from dem.config import config_from_mapping

    ensure_built()     # a first build of the compiled kernels must not land in a timed run
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="granpipe-bench-"))
    probe = config_from_mapping({"geometry": {"section_length_m": args.section_length_m}})
    dt = probe.timestep_s
    cfg = {"geometry": {"section_length_m": args.section_length_m},
           "protocol": {"static_s": args.steps * dt, "flow_s": dt},
           "output": {"snapshot_interval_s": 0.0, "flow_sample_interval_s": 1.0,
                      "thermo_interval_s": 1.0}}
    print(f"benchmark: {args.steps} plugged steps per run, section {args.section_length_m * 1e3:g} mm "
          f"(run dirs in {out})", file=sys.stderr, flush=True)
    same_run(cfg, out, args)
    if args.same_run_only:
        return 0
    # Rounds of interleaved runs, best of each (the minimum is the run least disturbed by
    # other processes on a shared machine; interleaving spreads slow drifts over all configs).
    configs = (("uncoupled", None, "uncoupled"), ("n1", {"coupling_interval_steps": 1}, "coupled N=1"),
               ("n10", {"coupling_interval_steps": 10}, "coupled N=10"),
               ("fixes", "fixes_only", "force fix, no coupling work"))
    trials = {key: [] for key, _, _ in configs}
    load0 = _load()
    for r in range(args.rounds):
        # every other round in reverse order: a drift of the machine's speed within a round
        # (this VM's speed wanders by tens of %) then biases no config
        for key, air, label in (configs if r % 2 == 0 else configs[::-1]):
            trials[key].append(_timed_run(cfg, out / f"{key}_{r}", air, f"{label} (round {r + 1})"))
    load = f"load average {load0:.1f} → {_load():.1f} over the rounds"
    steps = args.steps
    n_beads = trials["n1"][0]["settled"]["n_beads"]

    def per_step(key, what):
        return min(t["memory"][what] for t in trials[key]) / steps

    print(f"beads: {n_beads}, {steps} steps per run, best of {args.rounds} interleaved rounds; CPU "
          "time = user + sys of the worker over the stepping (robust to other jobs), wall "
          f"alongside; {load}")
    for what in ("cpu_s", "wall_s"):
        base = per_step("uncoupled", what)
        times = [t["memory"][what] / steps for t in trials["uncoupled"]]
        print(f"[{what[:-2]}] uncoupled {base * 1e3:.3f} ms/step (rounds spread "
              f"{(max(times) / min(times) - 1) * 100:.1f} %)")
        print(f"[{what[:-2]}] the force fix with zero fields and the in-run dispatcher (no "
              f"coupling work): {per_step('fixes', what) * 1e3:.3f} ms/step, ratio "
              f"{per_step('fixes', what) / base:.3f}; {load}")
        for key, target in (("n1", TARGET_N1), ("n10", TARGET_N10)):
            ratio = per_step(key, what) / base
            # the same ratio within each round, where the runs are minutes apart at most
            paired = float(np.median([a["memory"][what] / b["memory"][what]
                                      for a, b in zip(trials[key], trials["uncoupled"])]))
            print(f"[{what[:-2]}] coupled {key.upper()}: {per_step(key, what) * 1e3:.3f} ms/step, "
                  f"ratio {ratio:.3f} ({_verdict(ratio, target)}); median of the "
                  f"{args.rounds} rounds' own ratios {paired:.3f}; {load}")
    for key in ("n1", "n10"):
        # the hook's own time (timed inside the run) against the whole step's extra time
        walls = [t["in_run_hooks"]["wall_s"] for t in trials[key] if "in_run_hooks" in t]
        hook_ms = min(walls) * 1e3 / steps if len(walls) == len(trials[key]) else float("nan")
        extra_ms = (per_step(key, "wall_s") - per_step("uncoupled", "wall_s")) * 1e3
        print(f"{key.upper()}: the coupling's own work {hook_ms:.3f} ms/step (best round) of "
              f"{extra_ms:.3f} ms/step extra wall time; the rest is LIGGGHTS running slower "
              "beside it (its fixes, and caches the coupling's arrays evicted)")
    runs = {key: trials[key][0] for key in trials}
    imports = runs["n1"].get("worker_imports", {})
    print(f"coupled worker: numba loaded {imports.get('numba')}, pandas loaded "
          f"{imports.get('pandas')}, kernels from {imports.get('native_extension') or 'numba JIT'}; "
          f"hooks called inside LIGGGHTS' run: {runs['n1'].get('hooks_in_run')}")
    def peak_kib(key):
        return [t["memory"]["max_rss_kib"] for t in trials[key]]

    base_mem = max(peak_kib("uncoupled"))
    for key in ("n1", "n10"):
        # the same statistic on both sides: the largest round each, and each round's own ratio
        mem = max(peak_kib(key)) / base_mem
        paired = float(np.median([a / b for a, b in zip(peak_kib(key), peak_kib("uncoupled"))]))
        print(f"peak memory {key.upper()}: {max(peak_kib(key)) / 1024:.0f} MiB vs "
              f"{base_mem / 1024:.0f} MiB (largest of {args.rounds} rounds each), ratio {mem:.3f} "
              f"({_verdict(mem, TARGET_MEMORY)}); median of the rounds' own ratios {paired:.3f}")
    k = kernel_timings(out / "n1_0")
    print(f"kernels on {k['n_beads']} beads, {k['n_bins']} bins: exact binning {k['exact_binning_s'] * 1e3:.3f} ms, "
          f"numpy linear-hat {k['numpy_linear_hat_s'] * 1e3:.3f} ms "
          f"(exact is {k['numpy_linear_hat_s'] / k['exact_binning_s']:.1f}x faster), force split "
          f"{k['force_split_s'] * 1e3:.3f} ms, one air step {k['air_step_s'] * 1e3:.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
