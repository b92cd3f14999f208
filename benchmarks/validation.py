"""Speed of the validation pipeline (issue 5 target: closure extraction + report < 20 s).

Fields the size of a 30k-bead 20 mm section run over 20k DEM steps sampled every 10 steps:
2000 time samples × 38 bins of 0.526 mm (coupling's default 3 bead diameters), built by
validation/synthetic.py (two flow cycles, bin-level noise), written to and read back from a
fields.npz. Prints the wall time of each stage and, as a machine-independent figure, the
ratio of the total to a baseline measured in the same run: one Savitzky–Golay derivative
pass over the velocity field (the cheapest thing any closure extraction must do).

Usage: ``python3 benchmarks/validation.py [--out DIR]``
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

# Run as a script, this file's directory comes first on sys.path and its own name,
# "validation", would shadow the validation package: drop that entry.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="directory for fields.npz and the report")
    args = parser.parse_args(argv)

    import numpy as np
    from scipy import signal

    from validation.closure import extract_closure, j_stability
    from validation.continuum_fit import compare_with_continuum
    from continuum.fields import load_fields, save_fields
    from validation.fronts import detect_fronts
    from validation.report import RunAnalysis, write_report
    from validation.synthetic import SyntheticParams, synthetic_fields

    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="granpipe-bench-"))
    dt = 12.8e-6                      # 10 steps of 1.28 µs
    params = SyntheticParams(section_length_m=0.020, bin_width_m=0.020 / 38, sample_interval_s=dt,
                             outlet_open_time_s=2e-3, n_cycles=2, period_s=11e-3,
                             flow_time_at_outlet_s=8e-3, tail_s=2000 * dt - 2e-3 - 11e-3
                             - 8e-3 - 0.020 / 25.0, sigma_c=1e-3, sigma_v_m_s=1e-3,
                             sigma_p_pa=1.0)
    fields = synthetic_fields(params)
    save_fields(out, fields)
    print(f"fields: {fields.nt} samples × {fields.nz} bins ({out / 'fields.npz'})",
          file=sys.stderr)

    # warm the numba caches so compile time is not counted (it is paid once per install)
    small = synthetic_fields(SyntheticParams())
    extract_closure(small)

    times = {}
    t0 = time.perf_counter()
    reps = []
    for _ in range(7):              # median of 7: the machine is shared
        t = time.perf_counter()
        signal.savgol_filter(fields.grain_velocity_m_s, 11, 2, deriv=1, delta=dt, axis=0)
        reps.append(time.perf_counter() - t)
    baseline = float(np.median(reps))
    t0 = time.perf_counter()

    t = time.perf_counter()
    f = load_fields(out)
    times["load"] = time.perf_counter() - t
    t = time.perf_counter()
    fronts = detect_fronts(f)
    times["fronts"] = time.perf_counter() - t
    t = time.perf_counter()
    closure = extract_closure(f, fronts=fronts)
    times["closure (J + bootstrap + isotonic)"] = time.perf_counter() - t
    t = time.perf_counter()
    rows = j_stability(f)
    times["J stability (6 refits)"] = time.perf_counter() - t
    t = time.perf_counter()
    comparison = compare_with_continuum(f, closure, fronts)
    times["continuum bubble run"] = time.perf_counter() - t
    t = time.perf_counter()
    analysis = RunAnalysis(fields=f, fronts=fronts, closure=closure, closure_error="",
                           stability=rows, comparison=comparison)
    html_path, _ = write_report(out, analysis=analysis)
    times["figures + HTML + Markdown"] = time.perf_counter() - t
    total = time.perf_counter() - t0

    for name, value in times.items():
        print(f"  {name:<36s} {value:7.2f} s")
    print(f"  {'total closure extraction + report':<36s} {total:7.2f} s   (target < 20 s)")
    print(f"  baseline (one Savitzky–Golay pass)   {baseline * 1e3:7.2f} ms; total / baseline = "
          f"{total / baseline:.0f}")
    print(f"  J = {closure.j_closure:.4g} [{closure.j_ci[0]:.4g}, {closure.j_ci[1]:.4g}] "
          f"(truth {params.j_closure:g}); report {html_path}")
    return 0 if np.isfinite(total) else 1


if __name__ == "__main__":
    sys.exit(main())
