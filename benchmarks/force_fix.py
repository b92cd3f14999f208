"""What the air force's fixes cost per DEM step, against the uncoupled deck, in one process.

Prints, for the plugged default 20 mm section (≈ 30k beads, cached bed), the time per step of
three force configurations alternated inside ONE LIGGGHTS process (coupling.benchrun.ForceFixAB:
rounds of short runs, the order reversed every other round, so the VM's drift cancels):

- ``gravity``: the deck's own ``fix gravity`` (the uncoupled baseline);
- ``folded``: the compiled linear force a e_z − b v with the weight folded in, which replaces
  ``fix gravity`` in a coupled run (coupling/hook.py, dem/callback.py);
- ``implicit``: LIGGGHTS' ``couple/cfd/force/implicit`` beside ``fix gravity`` (the fallback
  without a C++ compiler, or with GRANPIPE_NATIVE=0).

The ratios folded/gravity and implicit/gravity are the force path's share of the coupling's
cost (benchmarks/coupling.py measures the whole coupling). Usage:
``python3 benchmarks/force_fix.py [--rounds 10] [--steps 200]``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

# Run as a script, this file's directory is sys.path[0], and its siblings (coupling.py, dem.py)
# would shadow the granpipe packages of the same names: drop it.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--steps", type=int, default=200, help="steps per run")
    ap.add_argument("--section-length-m", type=float, default=20e-3)
    ap.add_argument("--out", default=None, help="run directory (default: a temporary one)")
    args = ap.parse_args(argv)

    import tempfile

    from dem.config import config_from_mapping
    from dem.worker import call_in_worker

    dt = config_from_mapping({"geometry": {"section_length_m": args.section_length_m}}).timestep_s
    cfg = {"geometry": {"section_length_m": args.section_length_m},
           "protocol": {"static_s": 2 * dt, "flow_s": dt},
           "output": {"snapshot_interval_s": 0.0, "flow_sample_interval_s": 1.0,
                      "thermo_interval_s": 1.0}}
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="granpipe-forcefix-"))
    s = call_in_worker("coupling.benchrun:force_fix_child", cfg, str(out / "run"), args.rounds,
                       args.steps, log_files=(out / "run" / "log.liggghts",))
    per = {k: np.array(v) for k, v in s["force_fix_ab"]["per_step_s"].items()}
    base = per["gravity"]
    print(f"beads: {s['settled']['n_beads']}, {args.rounds} rounds of {args.steps}-step runs per config")
    print(f"gravity (uncoupled): median {np.median(base) * 1e3:.3f} ms/step")
    for key in ("folded", "implicit"):
        r = per[key] / base
        q1, med, q3 = np.percentile(r, [25, 50, 75])
        print(f"{key}: median {np.median(per[key]) * 1e3:.3f} ms/step; per-round ratio to gravity "
              f"{med:.4f} (quartiles {q1:.4f}–{q3:.4f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
