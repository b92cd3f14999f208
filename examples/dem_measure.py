"""Heavier DEM measurements behind the figures of the dem/ report (minutes of CPU each).

    python3 examples/dem_measure.py janssen  [--out runs/janssen]
    python3 examples/dem_measure.py apertures [--out runs/apertures]
    python3 examples/dem_measure.py stiffness [--out runs/stiffness] [--youngs 1e7 5e7]

``janssen``: flat-bottomed columns of several heights in the tube (R = 1.5 mm by default),
each settled, then the tube wall slid upward at 1 mm/s for 10 ms (mobilised wall friction);
base load vs column height fitted with F(H) = ρ_b g π R² λ (1 − exp(−H/λ)) → λ and
K_J = R / (2 μ_w λ) (SPEC §4.9).

``apertures``: the 30° cone with apertures from ≈ 3.4 d to 11 d; steady discharge q from the
slope of the outlet mass over the second half of the flow, compared with Beverloo
F_m = C ρ_b √g (D − k d)^{5/2} (C, k fitted). Writes a PNG and a CSV next to the runs.
E = 1e6 Pa by default here to keep it to minutes (``--youngs`` to change; flow rates are
insensitive to E at these stresses — compare with the default 1e7 point printed by
``granpipe dem run examples/dem_section.toml``).

``stiffness``: the default 20 mm section without air, settled to rest (the verify beds'
criterion), plugged, then opened; the decompaction front is tracked by per-bead displacement
(coupling/verify.py's FrontTracker and arrival fit, the c_skeleton of verify's check 5) at each
Young's modulus — how much the softened stiffness sets the front speed a user measures
(issue 4; SPEC §7 quotes ≈ 5.4 m/s at 1e7 and ≈ 9.8 m/s at 5e7).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from continuum.relations import GRAVITY_M_S2 as G


def _cfg(tables):
    from dem.config import config_from_mapping
    return config_from_mapping(tables, load_extensions=False)


def janssen(args):
    from dem.janssen import apparent_mass_ratio, fit_janssen_base_loads
    from dem.launcher import launch_section

    R = args.radius_mm * 1e-3
    rows = []
    for h_mm in args.heights_mm:
        cfg = _cfg({"material": {"youngs_modulus_pa": args.youngs, "wall_youngs_modulus_pa": args.youngs},
                    "geometry": {"tube_radius_m": R, "section_length_m": h_mm * 1e-3, "aperture_m": 0.5e-3,
                                 "allow_small_aperture": True, "cone_half_angle_deg": 90.0, "headroom_m": 2e-3},
                    "protocol": {"flow_s": 0.0, "static_s": 10e-3, "wall_shear_m_s": 1e-3},
                    "output": {"snapshot_interval_s": 0.0}})
        s = launch_section(cfg, Path(args.out) / f"H{h_mm:g}mm", cache_dir=args.cache)
        st = s["settled"]
        rows.append((st["column_length_m"], st["base_load_n"], st["bed_weight_n"], st["packing_fraction"]))
        print(f"H = {st['column_length_m'] * 1e3:6.2f} mm  N = {st['n_beads']:6d}  phi = {st['packing_fraction']:.3f}  "
              f"base load {st['base_load_n'] * 1e6:8.2f} uN  weight {st['bed_weight_n'] * 1e6:8.2f} uN  "
              f"ratio {st['apparent_mass_ratio']:.3f}", flush=True)
    H, F, W, phi = map(np.array, zip(*rows))
    # bulk density from the weight of each column (cone-less flat base: W = ρ_b g π R² H)
    rho_b = float(np.mean(W / (G * math.pi * R ** 2 * H)))
    lam = fit_janssen_base_loads(H, F, rho_b, R)
    mu_w = 0.4
    K = R / (2 * mu_w * lam)
    print(f"Janssen fit: rho_b = {rho_b:.1f} kg/m3, lambda = {lam * 1e3:.3f} mm, K_J = R/(2 mu_w lambda) = {K:.3f} "
          f"(mu_w = {mu_w}); saturation load rho_b g pi R^2 lambda = {rho_b * G * math.pi * R ** 2 * lam * 1e6:.2f} uN")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5, 3.5))
    hh = np.linspace(0, H.max() * 1.1, 100)
    ax.plot(H * 1e3, F * 1e6, "o", label="DEM, base load (wall sliding)")
    ax.plot(hh * 1e3, rho_b * G * math.pi * R ** 2 * hh * 1e6, ":", label="hydrostatic (weight)")
    ax.plot(hh * 1e3, rho_b * G * math.pi * R ** 2 * lam * (1 - np.exp(-hh / lam)) * 1e6, "-",
            label=f"Janssen λ = {lam * 1e3:.2f} mm, K_J = {K:.2f}")
    ax.set_xlabel("column height H (mm)")
    ax.set_ylabel("base load (µN)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(Path(args.out) / "janssen.png", dpi=120)
    (Path(args.out) / "janssen.json").write_text(json.dumps(
        {"H_m": H.tolist(), "base_load_n": F.tolist(), "weight_n": W.tolist(), "rho_b": rho_b,
         "lambda_m": lam, "K_janssen": K, "tube_radius_m": R}, indent=1))
    return 0


def apertures(args):
    from scipy.optimize import curve_fit

    from dem.launcher import launch_section

    rows = []
    for a_mm in args.apertures_mm:
        cfg = _cfg({"material": {"youngs_modulus_pa": args.youngs, "wall_youngs_modulus_pa": args.youngs},
                    "geometry": {"section_length_m": args.section_mm * 1e-3, "aperture_m": a_mm * 1e-3,
                                 "allow_small_aperture": True},
                    "protocol": {"flow_s": args.flow_s, "static_s": 2e-3},
                    "output": {"snapshot_interval_s": 0.0}})
        s = launch_section(cfg, Path(args.out) / f"D{a_mm:g}mm", cache_dir=args.cache)
        q = s["outlet"].get("mean_q_m_s", float("nan"))
        rows.append((a_mm * 1e-3, q, s["outlet"]["mean_mass_flow_kg_s"], s["settled"]["packing_fraction"]))
        print(f"aperture {a_mm:5.2f} mm ({a_mm / 0.175:5.1f} d): q = {q * 1e3:7.3f} mm/s  "
              f"F_m = {s['outlet']['mean_mass_flow_kg_s'] * 1e3:.4f} g/s  phi = {s['settled']['packing_fraction']:.3f}",
              flush=True)
    D, q, Fm, phi = map(np.array, zip(*rows))
    rho_b = 2500.0 * float(np.nanmean(phi))
    d = 175e-6
    flowing = q > 0.05 * np.nanmax(q)
    bev = lambda D_, C, k: C * rho_b * math.sqrt(G) * np.clip(D_ - k * d, 0, None) ** 2.5  # noqa: E731
    (C, k), _ = curve_fit(bev, D[flowing], Fm[flowing], p0=[0.58, 1.5], bounds=([0.01, 0.0], [5.0, 5.0]))
    print(f"Beverloo fit over flowing apertures: C = {C:.3f}, k = {k:.2f} (literature C ≈ 0.58, k ≈ 1.4–1.6)")
    for Di, Fi in zip(D, Fm):
        print(f"   D = {Di * 1e3:.2f} mm: DEM {Fi * 1e3:.4f} g/s, Beverloo(C,k fitted) {bev(Di, C, k) * 1e3:.4f} g/s, "
              f"Beverloo(0.58, 1.5) {bev(Di, 0.58, 1.5) * 1e3:.4f} g/s")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5, 3.5))
    dd = np.linspace(D.min() * 0.9, D.max() * 1.05, 100)
    R = 1.5e-3
    ax.plot(D * 1e3, q * 1e3, "o", label="DEM")
    ax.plot(dd * 1e3, bev(dd, C, k) / (2500 * math.pi * R ** 2) * 1e3, "-", label=f"Beverloo C={C:.2f}, k={k:.2f}")
    ax.axvspan(1.0, 2.0, color="0.9", label="paper's compact regime")
    ax.set_xlabel("aperture δ (mm)")
    ax.set_ylabel("q = F_m/(ρπR²) (mm/s)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(Path(args.out) / "apertures.png", dpi=120)
    (Path(args.out) / "apertures.json").write_text(json.dumps(
        {"aperture_m": D.tolist(), "q_m_s": q.tolist(), "mass_flow_kg_s": Fm.tolist(), "C": C, "k": k}, indent=1))
    return 0


def stiffness(args):
    from coupling.verify import front_speed_from_displacements
    from validation.verify import VERIFY_SETTLE_VELOCITY_M_S, _run

    rows = []
    for e in args.youngs:
        section = {"material": {"youngs_modulus_pa": e, "wall_youngs_modulus_pa": e},
                   "geometry": {"section_length_m": args.section_mm * 1e-3},
                   "protocol": {"settle_velocity_m_s": VERIFY_SETTLE_VELOCITY_M_S,
                                "static_s": 2e-4, "flow_s": args.flow_s},
                   "output": {"snapshot_interval_s": 0.0}}
        s = _run(section, Path(args.out) / f"E{e:.0e}", None, {"track_front": True},
                 f"E = {e:.0e} Pa, no air", cache_dir=args.cache)
        tr = s["front"]
        speed, info = front_speed_from_displacements(tr["time_s"], tr["mean_displacement_m"],
                                                     tr["depth_m"], s["outlet_open_time_s"])
        # the front is not one speed on a long section: the wall screens it, so above a break
        # only the slow growth of the screened column is seen (coupling.verify.front_arrival_regimes)
        reg = info.get("regimes", {})
        rows.append({"youngs_modulus_pa": e, "front_speed_m_s": speed,
                     "single_line_m_s": reg.get("single_line_m_s"),
                     "break_depth_m": reg.get("break_depth_m"),
                     "upper_branch_m_s": reg.get("upper_branch_m_s"),
                     "threshold_sensitivity": info.get("threshold_sensitivity"),
                     "n_beads": s["settled"]["n_beads"],
                     "dt_s": s["dt_s"], "threshold_m": info["threshold_m"],
                     "arrival_s": info["arrival_s"], "depth_m": tr["depth_m"]})
        where = (f"below the break at {reg['break_depth_m'] * 1e3:.1f} mm depth (above it "
                 f"{reg['upper_branch_m_s']:.2f} m/s)" if reg.get("two_regimes") else "one branch")
        print(f"E = {e:.0e} Pa: decompaction front {speed:.2f} m/s without air, {where}; one line "
              f"over 15–85 % of the column: {reg.get('single_line_m_s', float('nan')):.2f} m/s "
              f"({s['settled']['n_beads']} beads, dt = {s['dt_s']:.3g} s)", flush=True)
    if len(rows) >= 2 and all(math.isfinite(r["front_speed_m_s"]) for r in rows[:2]):
        a, b = rows[0], rows[1]
        ratio = b["front_speed_m_s"] / a["front_speed_m_s"]
        print(f"speed ratio {ratio:.3f} for a stiffness ratio {b['youngs_modulus_pa'] / a['youngs_modulus_pa']:.3g} "
              f"(Hertz contacts: wave speed ∝ E^(1/3) at fixed load → "
              f"{(b['youngs_modulus_pa'] / a['youngs_modulus_pa']) ** (1 / 3):.3f}; "
              f"linear springs ∝ E^(1/2) → {(b['youngs_modulus_pa'] / a['youngs_modulus_pa']) ** 0.5:.3f})")
    (Path(args.out) / "stiffness.json").write_text(json.dumps(rows, indent=2, default=float))
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    j = sub.add_parser("janssen")
    j.add_argument("--out", default="runs/janssen")
    j.add_argument("--radius-mm", type=float, default=1.5)
    j.add_argument("--heights-mm", type=float, nargs="+", default=[1.5, 3.0, 5.0, 8.0])
    j.add_argument("--youngs", type=float, default=1e6)
    j.add_argument("--cache", default=None)
    j.set_defaults(func=janssen)
    a = sub.add_parser("apertures")
    a.add_argument("--out", default="runs/apertures")
    a.add_argument("--apertures-mm", type=float, nargs="+", default=[0.6, 0.8, 1.0, 1.25, 1.5, 2.0])
    a.add_argument("--section-mm", type=float, default=5.0)
    a.add_argument("--flow-s", type=float, default=0.05)
    a.add_argument("--youngs", type=float, default=1e6)
    a.add_argument("--cache", default=None)
    a.set_defaults(func=apertures)
    st = sub.add_parser("stiffness")
    st.add_argument("--out", default="runs/stiffness")
    st.add_argument("--youngs", type=float, nargs="+", default=[1e7, 5e7])
    st.add_argument("--section-mm", type=float, default=20.0)
    st.add_argument("--flow-s", type=float, default=6e-3)
    st.add_argument("--cache", default=None)
    st.set_defaults(func=stiffness)
    args = ap.parse_args(argv)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
