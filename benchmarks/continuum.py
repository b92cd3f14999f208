"""Speed of the paper's bubble model (continuum/bubble.py): prints figures, asserts nothing.

1. One default run (the paper's: J = 450, K = 20e-12 m², 1.4 m at 2 mm, 27 ms) after JIT
   warm-up: best and median of 9, wall time. Target ≤ 30 ms (median).
2. The 11 J × 8 K grid (J 0…500, K 0.5…4 × 20e-12 m²; 88 runs) through
   ``run_bubble_batch`` (what continuum.sweep uses: numba prange over runs, longest first,
   one run at a time per thread) on all cores, and the same call with numba limited to one
   thread: the two alternate, N times each, and the speed-up is best/best and
   median/median. Targets: ≤ 2 s wall (best of N) on 2 cores and a speed-up ≥ 1.8.
   Beside them, the cores each side kept busy (CPU time / wall time): on a shared machine
   the threads get less than the cores, and the speed-up can be no better than that.
   For the record of why threads: the same grid through a 2-process
   ``concurrent.futures.ProcessPoolExecutor`` (start-up included), N times.
3. The baseline: the same explicit Euler step written as plain vectorised numpy (below,
   :func:`numpy_step`), run for the whole default run in the same process, alternating
   with the kernel's run N times; its result is checked against the kernel's and the
   ratio printed as best/best and median/median.

The JIT compilation (or numba-cache load) is done before any timing: every timed call is a
warm one, as a sweep's runs after its first are.

Run:  python3 benchmarks/continuum.py [N]     (N repetitions of 2 and 3, default 5)
"""
from __future__ import annotations

import concurrent.futures
import os
import sys
import time

# This script is named continuum.py, so when run as a file its own directory (first on
# sys.path) would shadow the continuum package: drop it before importing.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import numba  # noqa: E402
import numpy as np  # noqa: E402

from continuum.bubble import (front_speed, initial_profiles, run_bubble,  # noqa: E402
                              run_bubble_batch)
from continuum.params import BubbleParams  # noqa: E402


def _koren_faces(q, ghost, nf, limited=True):
    """Upwind face values q_f of faces 1…nf−1 (κ = 1/3, Koren-limited if ``limited``), the
    front face nf extrapolated; face 0 is the ghost. Vectorised twin of the kernel's."""
    up = np.concatenate(([ghost], q[:nf - 2]))          # q_{k−2} for faces k = 1…nf−1
    cell = q[:nf - 1]                                     # q_{k−1}
    down = q[1:nf]                                        # q_k
    d_up, d_down = cell - up, down - cell
    mag = np.minimum(np.minimum(2.0 * np.abs(d_up), np.abs(d_up + 2.0 * d_down) / 3.0),
                     2.0 * np.abs(d_down))
    slope = (np.where(d_up * d_down > 0.0, np.sign(d_up) * mag, 0.0) if limited
             else (d_up + 2.0 * d_down) / 3.0)
    front = 1.5 * q[nf - 1] - 0.5 * q[nf - 2]
    return np.concatenate(([ghost], cell + 0.5 * slope, [front]))


def numpy_step(c, v, p, v_bf, nf, dxi, dt, J, k_over_eta, c_max, gamma, diff_const, g, rho):
    """One explicit Euler step of the bubble model in vectorised numpy (the baseline).

    The same discretisation as ``continuum.bubble.euler_step`` with the default
    ``"second_order"`` scheme, constant D and diffusion everywhere: κ = 1/3 face fluxes of
    c (Koren-limited) and v above the front, eq. 4 on the nodes with centred advection, the air
    jump condition at the front node. Returns new arrays.
    """
    c_f = _koren_faces(c, c_max, nf)
    w_f = _koren_faces(v, 0.0, nf, limited=False) - v_bf
    flux_c = c_f * w_f
    flux_v = 0.5 * w_f * w_f
    c_new = c.copy()
    v_new = v.copy()
    c_new[:nf] = c[:nf] - dt / dxi * np.diff(flux_c)
    grad_p = np.diff(p[:nf + 1]) / dxi
    v_new[:nf] = (v[:nf] - dt / dxi * np.diff(flux_v)
                  + dt * J * (c_max - c[:nf]) * (g - grad_p / (rho * c[:nf])))
    c_node = 0.5 * (c[:-1] + c[1:])
    w_node = 0.5 * (v[:-1] + v[1:]) - v_bf
    pj = p[1:-1]
    advection = 0.5 * w_node * (p[2:] - p[:-2])
    rate = (-advection / dxi - gamma * pj / (1.0 - c_node) * np.diff(v) / dxi
            + diff_const * (p[2:] - 2.0 * pj + p[:-2]) / dxi ** 2)
    p_new = p.copy()
    p_new[1:-1] = pj + dt * rate
    v_plus = 1.5 * v_new[nf - 1] - 0.5 * v_new[nf - 2]
    p_new[nf] = (4.0 * p_new[nf - 1] + 4.0 * p_new[nf + 1] - p_new[nf - 2] - p_new[nf + 2]
                 + 2.0 * dxi * v_plus / k_over_eta) / 6.0
    return c_new, v_new, p_new


def numpy_run(prm: BubbleParams):
    """The default run with :func:`numpy_step` and the kernel's time-step rule.

    Returns (final front z, m; final p profile; number of steps).
    """
    c, v, p = initial_profiles(prm)
    nf, dxi = prm.n_cells_above, prm.mesh_m
    k_over_eta = prm.permeability_m2 / prm.air_viscosity_pa_s
    diff = prm.diffusivity_m2_s
    stops = sorted(set(prm.snapshot_times_s) | {prm.duration_s})
    t, z, steps = 0.0, 0.0, 0
    for stop in stops:
        while t < stop - 1e-15:
            v_bf = front_speed(1.5 * c[nf - 1] - 0.5 * c[nf - 2],
                               1.5 * v[nf - 1] - 0.5 * v[nf - 2], prm.c_max)
            defmax = max(float(np.max(prm.c_max - c[:nf])), 0.0)
            a2 = (prm.gamma * prm.J / prm.grain_density_kg_m3 * float(np.max(p)) * defmax
                  / ((1.0 - prm.c_max) * (prm.c_max - defmax)))
            w_max = max(abs(max(float(np.max(v[:nf])), 0.0) - v_bf),
                        abs(min(float(np.min(v[:nf])), 0.0) - v_bf))
            dt = prm.safety_factor / (2.0 * diff / dxi ** 2 + (w_max + np.sqrt(a2)) / dxi)
            dt = min(dt, prm.safety_factor * 2.0 * diff / (w_max + np.sqrt(a2)) ** 2)
            landed = t + dt >= stop * (1.0 - 1e-13)
            if landed:
                dt = stop - t
            c, v, p = numpy_step(c, v, p, v_bf, nf, dxi, dt, prm.J, k_over_eta, prm.c_max,
                                 prm.gamma, diff, prm.gravity_m_s2, prm.grain_density_kg_m3)
            z += v_bf * dt
            t = stop if landed else t + dt
            steps += 1
    return z, p, steps


def _serial_chunk(params_list):
    return [run_bubble(prm).summary()["amplification_pa_per_m"] for prm in params_list]


def _load() -> str:
    return "load " + "/".join(f"{x:.2f}" for x in os.getloadavg())


def _verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def _timed(fn, *args):
    start = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - start, out


def main() -> None:
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    prm = BubbleParams()
    threads = numba.get_num_threads()
    _warm(prm)
    print(f"cores visible: {os.cpu_count()}, numba threads: {threads} "
          f"({numba.threading_layer()} layer); {_load()} before "
          f"(shared machine: a load above the core count slows every wall time below)")

    # 1. one default run after warm-up
    times, cpu = [], []
    for _ in range(9):
        start, start_cpu = time.perf_counter(), time.process_time()
        res = run_bubble(prm)
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    n_steps = res.time_s.size - 1
    best, median = min(times), float(np.median(times))
    print(f"default run (J=450, 700 cells, {n_steps} steps), 9 runs: wall best "
          f"{best * 1e3:.1f} ms, median {median * 1e3:.1f} ms; CPU best {min(cpu) * 1e3:.1f} ms; "
          f"{best / n_steps * 1e6:.2f} µs/step  [target median <= 30 ms: "
          f"{_verdict(median <= 0.030)}; {_load()}]")

    # 2. the 88-run grid, all threads against one thread, alternating
    grid = [prm.replace(J=float(j), permeability_m2=float(k))
            for j in np.linspace(0.0, 500.0, 11) for k in np.linspace(0.5, 4.0, 8) * 20e-12]
    par, ser, par_cpu, ser_cpu = [], [], [], []
    for _ in range(reps):
        numba.set_num_threads(threads)
        start_cpu = time.process_time()
        wall, results = _timed(run_bubble_batch, grid)
        par.append(wall)
        par_cpu.append(time.process_time() - start_cpu)
        numba.set_num_threads(1)
        start_cpu = time.process_time()
        wall, serial = _timed(run_bubble_batch, grid)
        ser.append(wall)
        ser_cpu.append(time.process_time() - start_cpu)
    numba.set_num_threads(threads)
    steps = sum(r.time_s.size - 1 for r in results)
    k_par, k_ser = int(np.argmin(par)), int(np.argmin(ser))
    print(f"11 J x 8 K sweep (88 runs, {steps} steps in all), run_bubble_batch, {reps} runs "
          f"each, alternating:")
    print(f"  {threads} threads: wall best {min(par):.2f} s, median {np.median(par):.2f} s; "
          f"CPU (all threads) {par_cpu[k_par]:.2f} s in the best, i.e. "
          f"{par_cpu[k_par] / par[k_par]:.2f} cores busy  [target best <= 2 s: "
          f"{_verdict(min(par) <= 2.0)}; median: {_verdict(np.median(par) <= 2.0)}]")
    print(f"  1 thread:  wall best {min(ser):.2f} s, median {np.median(ser):.2f} s; CPU "
          f"{ser_cpu[k_ser]:.2f} s in the best, {ser_cpu[k_ser] / ser[k_ser]:.2f} cores busy "
          f"(below {threads} resp. 1: other work had the cores)")
    up_best, up_med = min(ser) / min(par), float(np.median(ser) / np.median(par))
    print(f"  parallel speed-up: best/best {up_best:.2f}x, median/median {up_med:.2f}x  "
          f"[target >= 1.8x: {_verdict(up_best >= 1.8)} (best), {_verdict(up_med >= 1.8)} "
          f"(median); {_load()}]")
    busy = (par_cpu[k_par] / par[k_par]) / (ser_cpu[k_ser] / ser[k_ser])
    print(f"  (for reading it: the best {threads}-thread run had {busy:.2f}x the cores busy "
          f"of the best 1-thread run, so the speed-up per core it got is "
          f"{up_best / busy:.2f}; no target)")
    same = all(np.array_equal(a.front_z_m, b.front_z_m) and
               np.array_equal(a.pressure_pa, b.pressure_pa) for a, b in zip(results, serial))
    print(f"  results of {threads} threads identical to 1 thread's: {same}")
    pool = []
    # longest first (the step count follows K), dealt out one run at a time as the threads do
    order = sorted(range(len(grid)), key=lambda i: -grid[i].permeability_m2)
    for _ in range(reps):
        start = time.perf_counter()
        with concurrent.futures.ProcessPoolExecutor(max_workers=threads) as ex:
            amps = list(ex.map(_serial_chunk, [[grid[i]] for i in order]))
        pool.append(time.perf_counter() - start)
    pool_same = all(amps[q][0] == results[i].amplification_pa_per_m
                    for q, i in enumerate(order))
    print(f"  same 88 runs through a {threads}-process ProcessPoolExecutor (start-up "
          f"included): best {min(pool):.2f} s, median {np.median(pool):.2f} s "
          f"(threads/processes, best: {min(par) / min(pool):.2f}); same ΔA_p/Δz: {pool_same}")

    # 3. numpy baseline, same process, alternating with the kernel
    kern, nump = [], []
    for _ in range(reps):
        wall, res = _timed(run_bubble, prm)
        kern.append(wall)
        wall, (z_np, p_np, steps_np) = _timed(numpy_run, prm)
        nump.append(wall)
    dz = abs(z_np - res.front_z_m[-1]) / abs(res.front_z_m[-1])
    dp = np.max(np.abs(p_np - res.pressure_pa[-1])) / abs(res.pressure_min_pa[-1])
    print(f"vectorised-numpy baseline of the same step, {reps} runs each, alternating: numpy "
          f"best {min(nump) * 1e3:.0f} ms, median {np.median(nump) * 1e3:.0f} ms "
          f"({min(nump) / steps_np * 1e6:.1f} µs/step); kernel best {min(kern) * 1e3:.1f} ms, "
          f"median {np.median(kern) * 1e3:.1f} ms")
    print(f"  numba kernel / numpy: {min(nump) / min(kern):.1f}x faster (best/best), "
          f"{np.median(nump) / np.median(kern):.1f}x (median/median)  [{_load()}]; "
          f"agreement: front z {dz:.1e}, p {dp:.1e} (relative)")
    print(f"{_load()} after")


def _warm(prm) -> None:
    """Compile (or load from the numba cache) both kernels before any timing."""
    run_bubble(prm)
    run_bubble_batch([prm, prm.replace(J=0.0)])


if __name__ == "__main__":
    main()
