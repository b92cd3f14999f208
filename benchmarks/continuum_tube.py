"""Benchmark: one simulated second of the full 1.25 m tube at 2 mm cells (issue 7 target:
< 2 s wall on one core after JIT).

Prints the wall time of the kernel for the second second of the default run (air outlet law;
the first second includes the opening transient; both are printed), the cost per cell-step,
the same second with the pressure-blind outlet law (the cost of the air law), the same
second of the whole-tube cycle case of the comparison, and, as
the baseline measured in the same run, the same model with the time step capped at the
explicit pressure-diffusion limit dz²/(2D) — what the linearly implicit Darcy stage saves —
over the same window t = 0–1 s as the implicit run it is divided by (no extrapolation from
a shorter window: the opening transient makes the steps per second vary along the run).
Every ratio is of two timings in this one run, printed with the load average.

Run:  python3 benchmarks/continuum_tube.py
"""
from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
# benchmarks/continuum.py would shadow the continuum package (a script's own directory is
# sys.path[0]); drop that entry so the installed package is imported.
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.getcwd()) != _here]

from continuum import relations as rel  # noqa: E402
from continuum.tube import TubeParams, TubeStepper  # noqa: E402


def _time_seconds(params: TubeParams, t_from: float, t_to: float):
    stepper = TubeStepper(params)
    stepper.advance_to(t_from)
    n0 = stepper.n_steps
    start, cpu0 = time.perf_counter(), time.process_time()
    stepper.advance_to(t_to)
    wall = time.perf_counter() - start
    cpu = time.process_time() - cpu0
    return wall, stepper.n_steps - n0, cpu


def main() -> None:
    base = TubeParams()
    TubeStepper(TubeParams(tube_length_m=0.1)).advance_to(1e-3)      # JIT (or cache load)
    n = base.n_cells
    print(f"full tube: L = {base.tube_length_m} m, dz = {base.dz_m * 1e3:.3g} mm, N = {n} cells, "
          f"J = {base.mobility_prefactor:g}, Carman–Kozeny K, q_B = {base.q_outlet_max_m_s:.4g} m/s, "
          f"outlet law '{base.outlet_law}'")
    print(f"  {_load()} on {os.cpu_count()} cores "
          "(wall times on a shared machine inflate with the load; CPU times less so)")
    wall1, steps1, cpu1 = _time_seconds(base, 0.0, 1.0)
    print(f"  t = 0–1 s (opening transient): {wall1:.3f} s wall ({cpu1:.3f} s CPU), {steps1} steps, "
          f"{1e9 * wall1 / (steps1 * n):.1f} ns per cell-step")
    wall2, steps2, cpu2 = _time_seconds(base, 1.0, 2.0)
    print(f"  t = 1–2 s (developed flow):    {wall2:.3f} s wall ({cpu2:.3f} s CPU), {steps2} steps, "
          f"{1e9 * wall2 / (steps2 * n):.1f} ns per cell-step   [target < 2 s: "
          f"{'met' if max(wall1, wall2) < 2.0 else 'NOT met'} in wall time, "
          f"{'met' if max(cpu1, cpu2) < 2.0 else 'NOT met'} in CPU time; {_load()}]")
    blind = base.replace(outlet_law="beverloo")
    wall4, steps4, cpu4 = _time_seconds(blind, 1.0, 2.0)
    print(f"  pressure-blind outlet ('beverloo'), t = 1–2 s: {wall4:.3f} s wall ({cpu4:.3f} s CPU), "
          f"{steps4} steps → the air outlet law (implicit bisection at the orifice + orifice "
          f"conductance) costs {wall2 / wall4:.2f}× wall, {cpu2 / cpu4:.2f}× CPU, "
          f"{1e9 * (cpu2 / steps2 - cpu4 / steps4):.0f} ns CPU per step ({_load()})")
    # the whole-tube cycle case of the comparison (J = 60, K ×0.1, ℓ_m = 20 mm, δ = 3 mm)
    cycle = base.replace(mobility_prefactor=60.0, permeability_scale=0.1, mobility_length_m=0.02,
                         outlet_aperture_m=3e-3)
    wall5, steps5, cpu5 = _time_seconds(cycle, 1.0, 2.0)
    print(f"  whole-tube cycle case, t = 1–2 s: {wall5:.3f} s wall ({cpu5:.3f} s CPU), {steps5} steps "
          f"[target < 2 s: {'met' if wall5 < 2.0 else 'NOT met'} in wall time; {_load()}]")
    lm = base.replace(mobility_length_m=0.02)
    wall3, steps3, cpu3 = _time_seconds(lm, 0.0, 1.0)
    print(f"  ℓ_m = 20 mm, t = 0–1 s:         {wall3:.3f} s wall ({cpu3:.3f} s CPU), {steps3} steps")
    # baseline: time step capped at the explicit diffusion limit of the static packing
    K = float(rel.carman_kozeny_permeability(base.c_max))
    D = float(rel.pressure_diffusivity(K, base.c_max))
    dt_explicit = base.dz_m ** 2 / (2.0 * D)
    explicit = base.replace(dt_max_s=dt_explicit)
    wall_b, steps_b, cpu_b = _time_seconds(explicit, 0.0, 1.0)
    print(f"  baseline, dt ≤ dz²/(2D) = {dt_explicit:.3g} s (D = {D:.3g} m²/s), t = 0–1 s: "
          f"{wall_b:.3f} s wall ({cpu_b:.3f} s CPU), {steps_b} steps")
    print(f"  ratio baseline/implicit over the same t = 0–1 s: {wall_b / wall1:.2f}× wall, "
          f"{cpu_b / cpu1:.2f}× CPU, {steps_b / steps1:.2f}× steps  (a record, no target; "
          f"{_load()})")
    print(f"  {_load()} after")


def _load() -> str:
    return "load " + "/".join(f"{x:.2f}" for x in os.getloadavg())


if __name__ == "__main__":
    main()
