"""The coupling kernels' start-up, speed and memory: AOT extension (numba.pycc) vs numba's JIT.

Each case runs in a fresh ``python`` process that imports the coupling, builds a 30k-bead
bed of random beads in a 20 mm column (38 bins) and does what the air hook does per refresh
(coupling/hook.py): bin the beads and their face fluxes, average per bin, then one fused call
for the implicit air step, the pressure gradient, the force coefficients, and the split of the
force to the beads. It prints:

- first-call latency: from the start of the process to the end of the first refresh, with
  an empty cache (AOT: the extension is built; JIT: numba compiles and writes its cache) and
  with a warm one (AOT: the extension is loaded; JIT: numba loads its cached machine code);
- the per-refresh time (median of ``--repeats`` refreshes after the first);
- the process's resident memory (VmRSS after the refreshes, VmHWM its peak), against a
  process that imports numpy and the coupling's parameters only.

Then ``--rounds`` more warm-cache processes of each kind, interleaved, give the spread.

Usage: ``python3 benchmarks/kernels.py [--repeats 300] [--rounds 4] [--modes aot,jit]``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_HERE = Path(__file__).resolve().parent
_ROOT = _HERE.parent

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import numpy as np
mode, repeats = sys.argv[1], int(sys.argv[2])

def status():
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            k, _, v = line.partition(":")
            if k in ("VmRSS", "VmHWM"):
                out[k] = int(v.split()[0]) / 1024.0
    return out

if mode == "baseline":
    import coupling.params  # noqa: F401
    print(json.dumps({"first_s": time.perf_counter() - t0, **status()}))
    sys.exit(0)
from coupling.air import AirColumn
from coupling.binning import bin_fields, bin_particles_and_faces
from coupling.hook import air_refresh
from coupling.params import AirParams

n, length, nb = 30_000, 20e-3, 38
h = length / nb
rng = np.random.default_rng(1)
x = rng.uniform(-2e-3, 2e-3, (n, 3)); x[:, 2] = rng.uniform(0.0, length, n)
v = rng.normal(0.0, 0.01, (n, 3)); r = rng.uniform(75e-6, 100e-6, n)
slot, lower = np.empty(n, dtype=np.intp), np.empty(n)
out_a, out_b = np.zeros(n), np.zeros(n)
area_m2 = np.pi * 2e-3 ** 2
c, vbar, w, grad = np.zeros(nb), np.zeros(nb), np.zeros(nb + 1), np.zeros(nb)
ones = np.ones(nb + 1)
col = substeps = None

def refresh():
    # AirCoupling.after_steps (coupling/hook.py): the binning, bin_fields, one fused call
    global col, substeps
    vol, mom, area, flux = bin_particles_and_faces(x, v, r, length, h, nb, slot, lower)
    bin_fields(vol, mom, area, flux, 1, 0, area_m2 * h, area_m2, ones[:nb], ones, c, vbar, w)
    if col is None:
        col = AirColumn(AirParams(), nb, c, bin_width_m=h)
        substeps = np.full((3, 1), float(col.bot_p_pa))
    air_refresh(1.28e-6, substeps, float(col.bot_p_pa), c, vbar, w, 1, *col.kernel_state(),
                grad, x, r, slot, lower, 1, length, out_a, out_b)

refresh()
first = time.perf_counter() - t0
times = []
for _ in range(repeats):
    s = time.perf_counter(); refresh(); times.append(time.perf_counter() - s)
times.sort()
print(json.dumps({"first_s": first, "refresh_s": times[len(times) // 2],
                  "numba_loaded": "numba" in sys.modules, **status()}))
"""


def _child(mode, env, repeats):
    proc = subprocess.run([sys.executable, "-c", CHILD, mode, str(repeats)], env=env, cwd=_ROOT,
                          capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-3000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=300, help="timed refreshes per process")
    ap.add_argument("--modes", default="aot,jit", help="comma-separated: aot, jit")
    ap.add_argument("--rounds", type=int, default=4, help="interleaved warm-cache rounds")
    args = ap.parse_args(argv)
    base_env = dict(os.environ)
    base_env["PYTHONPATH"] = os.pathsep.join([str(_ROOT)] + ([base_env["PYTHONPATH"]]
                                                            if base_env.get("PYTHONPATH") else []))
    rows = []
    with tempfile.TemporaryDirectory(prefix="granpipe-kernels-") as tmp:
        base = _child("baseline", base_env, 0)
        rows.append(("numpy + coupling.params only", None, base))
        envs = {}
        for mode in args.modes.split(","):
            env = dict(base_env, GRANPIPE_NATIVE_CACHE=str(Path(tmp) / f"native-{mode}"),
                       NUMBA_CACHE_DIR=str(Path(tmp) / f"numba-{mode}"))
            if mode == "jit":
                env["GRANPIPE_NATIVE"] = "0"
            for cache in ("empty cache", "warm cache"):
                rows.append((f"{mode.upper()}, {cache}", mode, _child("run", env, args.repeats)))
            envs[mode] = env
        # warm rounds, interleaved: this shared machine's speed drifts between processes
        warm = {mode: [] for mode in envs}
        for r in range(args.rounds):
            for mode in (list(envs) if r % 2 == 0 else list(envs)[::-1]):
                warm[mode].append(_child("run", envs[mode], args.repeats))
    print(f"{'case':<30s} {'first call s':>12s} {'refresh ms':>10s} {'RSS MiB':>8s} "
          f"{'peak MiB':>8s}  numba imported")
    for label, mode, r in rows:
        refresh = f"{r['refresh_s'] * 1e3:10.3f}" if "refresh_s" in r else f"{'':>10s}"
        print(f"{label:<30s} {r['first_s']:12.2f} {refresh} {r['VmRSS']:8.0f} {r['VmHWM']:8.0f}  "
              f"{r.get('numba_loaded', '')}")
    for mode, runs in warm.items():
        first = sorted(r["first_s"] for r in runs)
        refresh = sorted(r["refresh_s"] * 1e3 for r in runs)
        rss = sorted(r["VmRSS"] for r in runs)
        print(f"{mode.upper()}, warm cache, {len(runs)} interleaved rounds: first call "
              f"{first[0]:.2f}-{first[-1]:.2f} s, refresh {refresh[0]:.3f}-{refresh[-1]:.3f} ms "
              f"(median {refresh[len(refresh) // 2]:.3f}), RSS {rss[0]:.0f}-{rss[-1]:.0f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
