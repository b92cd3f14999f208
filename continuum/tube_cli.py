"""``granpipe continuum tube``: the full-tube model (continuum/tube.py).

One run: ``granpipe continuum tube --duration 3 --out DIR`` writes ``tube.npz`` (frames),
``analysis.json`` (the experiment-like measurements) and the figures of
continuum/tube_figures.py. ``--compare`` runs the fixed set of cases of
``continuum.tube_tables.COMPARISON_CASES`` (the other options set the base case; each case changes
its own fields) and writes ``comparison.md`` (the table beside SPEC §2),
``comparison_cases.csv``, the figures and ``report.html`` (self-contained, figures embedded);
the markdown holds two tables beside SPEC §2: the paper's parameters (with the candidate
mechanisms (a)–(c) of a whole-tube cycle) and the self-sustained cycle ("cycle" cases).
``--scan`` runs the J × K × δ × ℓ_m × restart-threshold grid of ``SCAN_GRID`` and writes ``scan.md``/``scan.csv``. ``--json`` prints one JSON object to stdout; progress goes to stderr.

Only argparse/stdlib are imported at import time; numerics load inside the handler.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time


def _float_or_none(text: str):
    return None if text.lower() in ("none", "ck", "carman-kozeny") else float(text)


def register(group) -> None:
    p = group.add_parser(
        "tube", help="lab-frame 1D model of the whole tube (hopper → constriction)",
        description="Full-tube continuum model: conservative grain volume and air mass, "
                    "Darcy permeation (implicit), J closure with an explicit jamming rule, "
                    "Beverloo-type outlet, hopper on top (SPEC §4). Writes frames, "
                    "an analysis in the experiment's terms and figures.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--duration", type=float, default=3.0, help="simulated time, s")
    p.add_argument("--frame-interval", type=float, default=1e-3, help="recorded frame spacing, s")
    p.add_argument("--dz", type=float, default=2e-3, help="cell size, m")
    p.add_argument("--length", type=float, default=1.25, help="tube length L, m")
    p.add_argument("--J", type=float, default=450.0, help="J of the closure (SPEC §4.10)")
    p.add_argument("--c-max", type=float, default=0.63, help="static packing fraction")
    p.add_argument("--K", type=_float_or_none, default=None,
                   help="constant permeability, m² ('none': Carman–Kozeny K(c))")
    p.add_argument("--K-scale", type=float, default=1.0, help="multiplier on K")
    p.add_argument("--aperture", type=float, default=1.5e-3, help="constriction aperture δ, m")
    p.add_argument("--outlet-flux", type=_float_or_none, default=None,
                   help="q_B of the outlet law, m/s ('none': Beverloo from --aperture)")
    p.add_argument("--outlet-law", choices=("air", "beverloo"), default="air",
                   help="'air': q_B √(g_eff/g) with the pressure drop across the orifice "
                        "(ticking hourglass); 'beverloo': pressure-blind q_B (c/c_max)^α")
    p.add_argument("--outlet-length", type=_float_or_none, default=None,
                   help="ℓ_o, m: length over which the orifice's pressure drop acts "
                        "('none': the aperture δ)")
    p.add_argument("--orifice-area", type=_float_or_none, default=None,
                   help="orifice open area / tube section ('none': (δ/2R)²)")
    p.add_argument("--restart-g-ratio", type=float, default=0.0,
                   help="once blocked, the air outlet restarts when g_eff/g reaches this "
                        "(0: no hysteresis)")
    p.add_argument("--hopper-flux", type=_float_or_none, default=None,
                   help="hopper's maximum superficial grain flux, m/s ('none': unlimited)")
    p.add_argument("--mobility-length", type=float, default=0.0,
                   help="ℓ_m, m: smoothing length of the mobility deficit (0: local closure)")
    p.add_argument("--forcing-amplitude", type=float, default=0.0,
                   help="periodic air injection/suction near the outlet, m/s at p₀")
    p.add_argument("--forcing-period", type=float, default=0.25, help="forcing period, s")
    p.add_argument("--transient", type=float, default=None,
                   help="start of the analysed window after the outlet opens, s (default: a "
                        "third of the run, at most 1 s); e.g. the last 3 s of a long run")
    p.add_argument("--compare", action="store_true",
                   help="run the comparison case set (the other options set the base case; "
                        "each case changes its own fields) and write the SPEC §2 table")
    p.add_argument("--scan", action="store_true",
                   help="run the J × K × δ × ℓ_m × arch-restart grid of SCAN_GRID (other options set the base "
                        "case) and write scan.md / scan.csv: where does the tube oscillate?")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    p.add_argument("--out", default=None, help="output directory (created)")
    p.set_defaults(handler=_handle)


class _Progress:
    """A one-line progress bar on stderr, redrawn at most every 0.2 s."""

    def __init__(self, label: str):
        self.label = label
        self.start = time.perf_counter()
        self.last = 0.0

    def __call__(self, t_s: float, total_s: float) -> None:
        now = time.perf_counter()
        if now - self.last < 0.2 and t_s < total_s:
            return
        self.last = now
        frac = min(1.0, t_s / total_s)
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {100 * frac:5.1f}%  t = {t_s:.3f} s  "
                         f"wall {now - self.start:.1f} s")
        if t_s >= total_s:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _write_text(path, text: str) -> None:
    from continuum.files import atomic_write_text     # numpy-heavy: import on use
    atomic_write_text(path, text)


def _write_rows_csv(path, rows) -> None:
    """Rows (dicts with the same keys) as a CSV table, written atomically."""
    import csv
    import io
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0].keys()))
    writer.writeheader()
    writer.writerows(rows)
    _write_text(path, buf.getvalue())


def _jsonable(obj):
    from continuum.files import jsonable
    return jsonable(obj)


# TubeParams field → the option that sets it (errors name what the user typed)
TUBE_FLAGS = {"tube_length_m": "--length", "cell_size_m": "--dz", "mobility_prefactor": "--J",
              "c_max": "--c-max", "permeability_m2": "--K", "permeability_scale": "--K-scale",
              "outlet_aperture_m": "--aperture", "outlet_flux_max_m_s": "--outlet-flux",
              "hopper_flux_max_m_s": "--hopper-flux", "outlet_law": "--outlet-law",
              "outlet_pressure_length_m": "--outlet-length",
              "outlet_area_fraction": "--orifice-area",
              "outlet_restart_g_ratio": "--restart-g-ratio",
              "mobility_length_m": "--mobility-length",
              "forcing_amplitude_m_s": "--forcing-amplitude",
              "forcing_period_s": "--forcing-period"}


def _params_from_args(args):
    from continuum.validate import ParameterError
    try:
        return _make_params(args)
    except ParameterError as err:
        raise err.renamed(TUBE_FLAGS) from None


def _make_params(args):
    from continuum.tube import TubeParams
    return TubeParams(tube_length_m=args.length, cell_size_m=args.dz,
                      mobility_prefactor=args.J, c_max=args.c_max, permeability_m2=args.K,
                      permeability_scale=args.K_scale, outlet_aperture_m=args.aperture,
                      outlet_flux_max_m_s=args.outlet_flux, hopper_flux_max_m_s=args.hopper_flux,
                      outlet_law=args.outlet_law, outlet_pressure_length_m=args.outlet_length,
                      outlet_area_fraction=args.orifice_area,
                      outlet_restart_g_ratio=args.restart_g_ratio,
                      mobility_length_m=args.mobility_length,
                      forcing_amplitude_m_s=args.forcing_amplitude,
                      forcing_period_s=args.forcing_period)


def _handle(args) -> int:
    from continuum.validate import ParameterError, require_output_dir, require_range
    require_range("--duration", args.duration, 0.0, 1e4, lo_open=True)
    require_range("--frame-interval", args.frame_interval, 1e-6, args.duration)
    if args.transient is not None:
        require_range("--transient", args.transient, 0.0, args.duration, hi_open=True)
    if args.compare and args.scan:
        raise ParameterError("--scan", True, "either --compare or --scan",
                             "cannot be combined with --compare")
    params = _params_from_args(args)       # validates every option before any run
    if args.out:
        require_output_dir("--out", args.out)   # before any work
    if args.compare:
        return _compare(args, params)
    if args.scan:
        return _scan(args, params)
    from continuum.tube import run_tube
    from continuum.tube_analysis import analyse_tube
    result = run_tube(params, args.duration, args.frame_interval,
                      progress=_Progress("tube"))
    analysis = analyse_tube(result, transient_s=args.transient)
    summary = {"run": result.to_dict(), "analysis": analysis}
    figures = []
    if args.out:
        result.save_npz(os.path.join(args.out, "tube.npz"))
        _write_text(os.path.join(args.out, "analysis.json"),
                    json.dumps(_jsonable(summary), indent=1))
        if not args.no_figures:
            from continuum.tube_figures import write_all_figures
            figures = [str(p) for p in write_all_figures(result, analysis, args.out)]
    summary["figures"] = figures
    if args.json:
        print(json.dumps(_jsonable(summary)))
    else:
        a = analysis
        print(f"simulated {result.time_s[-1]:.3f} s in {result.wall_time_s:.2f} s wall "
              f"({result.n_steps} steps); q̄ = {a['q_mean_m_s']:.4g} m/s, "
              f"first front {a['first_front']['speed_m_s']:.3g} m/s, oscillates: {a['oscillates']}")
    return 0


# cases of the comparison whose full figure set goes into the report
FIGURE_CASES = ("base", "orifice_area_0.01", "restart_0.5", "restart_1.15",
                "J_100_K_x10_aperture_1.25mm", "lm_20mm", "forced_0.25s", "beverloo",
                "waves_K_x0.1_aperture_3mm", "cycle_J60_K_x0.1_lm20_3mm")


# the spatio-temporal diagrams are ≈ 1.7 MB each (cell-scale texture compresses badly), so
# the HTML embeds them only for these cases; the PNG files are written for every figure case
REPORT_SPATIOTEMPORAL = ("base", "J_100_K_x10_aperture_1.25mm", "lm_20mm",
                         "waves_K_x0.1_aperture_3mm", "cycle_J60_K_x0.1_lm20_3mm")


def _report_figures(name, pngs):
    return [p for p in pngs if name in REPORT_SPATIOTEMPORAL or "spatiotemporal" not in str(p)]


def _compare(args, base_params) -> int:
    from continuum.tube import run_tube
    from continuum.tube_analysis import analyse_tube
    from continuum.tube_tables import (COMPARISON_CASES, cases_table, comparison_row, cycle_table,
                                       observations_table)
    rows = []
    figures = {}
    for k, (name, sweep, changes) in enumerate(COMPARISON_CASES):
        changes = dict(changes)
        if sweep not in ("grid", "grid_lm20", "wave_train_grid", "cycle_grid"):        # the grid cases set their own cell
            changes.setdefault("cell_size_m", base_params.cell_size_m)
        # run options of a case (a longer run analysed over its end), not TubeParams fields
        duration = args.duration * changes.pop("_duration_factor", 1.0)
        last = changes.pop("_analyse_last_fraction", None)
        transient = args.transient if last is None else duration * (1.0 - last)
        params = base_params.replace(**changes)
        result = run_tube(params, duration, args.frame_interval,
                          progress=_Progress(f"[{k + 1}/{len(COMPARISON_CASES)}] {name:<24}"))
        analysis = analyse_tube(result, transient_s=transient)
        rows.append(comparison_row(name, sweep, result, analysis))
        if args.out and not args.no_figures and name in FIGURE_CASES:
            from continuum.tube_figures import write_all_figures
            figures[name] = write_all_figures(result, analysis, args.out, prefix=f"tube_{name}")
    intro = (f"Runs of {args.duration:g} s simulated, frames every {args.frame_interval * 1e3:g} ms; "
             + ("cycle statistics after the first third (≤ 1 s). " if args.transient is None
                else f"cycle statistics after t = {args.transient:g} s. ")
             + "Nothing fitted. Outlet: the air "
             "law q_out = q_B (c/c_max) √(max(0, g_eff/g)), g_eff = g + φ(p_bottom − p₀)/(ρ c ℓ_o), "
             "ℓ_o = δ (a physical choice, swept ×0.5, ×2), orifice area (δ/2R)² (swept), no "
             "restart threshold unless named; 'beverloo' rows use the pressure-blind law. "
             "Parameters not from SPEC: ℓ_m (0 = the paper's local closure), ℓ_o, the orifice "
             "area, the restart threshold (arch hysteresis, candidate (a)); the 'waves' rows "
             "scale the Carman–Kozeny K by ×0.1–0.3 (named scaling, candidate (c)).")
    cycle_md = cycle_table(rows)
    cycle_intro = ("The 'cycle' rows: the whole-tube intermittent cycle the model produces by "
                   "itself (no forcing, no outlet hysteresis) with a lower J, a scaled K and ℓ_m, "
                   "all named; the first cycle case is the one described, over the same window "
                   "as every case; the 'late' case is the same run 10× longer, analysed over "
                   "its last tenth (does the cycle persist?).")
    md = ("# Full-tube model against SPEC §2\n\n" + intro + "\n\n"
          + observations_table(rows)
          + (("\n\n## The whole-tube cycle against SPEC §2\n\n" + cycle_intro + "\n\n" + cycle_md)
             if cycle_md else "")
          + "\n\n## Cases\n\n" + cases_table(rows) + "\n")
    out = {"rows": rows, "observations_markdown": observations_table(rows),
           "cycle_markdown": cycle_md}
    if args.out:
        _write_text(os.path.join(args.out, "comparison.md"), md)
        _write_rows_csv(os.path.join(args.out, "comparison_cases.csv"), rows)
        if not args.no_figures:
            from continuum.tube_figures import plot_mechanisms, plot_sweep, write_comparison_html
            sweep_png = plot_sweep(rows, os.path.join(args.out, "tube_sweep.png"))
            mech_png = plot_mechanisms(rows, os.path.join(args.out, "tube_mechanisms.png"))
            sections = [("Against SPEC §2", "", observations_table(rows), [sweep_png, mech_png]),
                        ("The whole-tube cycle against SPEC §2", cycle_intro, cycle_md or None, []),
                        ("Cases", "", cases_table(rows), [])]
            scan_md = os.path.join(args.out, "scan.md")
            if os.path.exists(scan_md):            # from an earlier --scan into the same DIR
                with open(scan_md, encoding="utf-8") as fh:
                    text = fh.read()
                sections.append(("Scan over J, K, δ, ℓ_m (granpipe continuum tube --scan)",
                                 text.splitlines()[0].lstrip("# "), text, []))
            for name, pngs in figures.items():
                sections.append((f"Case {name}", "", None, _report_figures(name, pngs)))
            write_comparison_html(os.path.join(args.out, "report.html"),
                                  "Full-tube model against the experiment", intro,
                                  sections)
    if args.json:
        print(json.dumps(_jsonable(out)))
    else:
        print(md)
    return 0


# The scan of --scan: every combination (J, K scale, aperture δ in m, ℓ_m in m).
# outlet_restart_g_ratio is the arch hysteresis (candidate mechanism (a) of the comparison): 0 (none)
# and 1.1, just below the value above which a blocked outlet never restarts at the base case.
SCAN_GRID = {"mobility_prefactor": (30.0, 60.0, 100.0, 450.0, 1000.0),
             "permeability_scale": (0.1, 1.0, 10.0),
             "outlet_aperture_m": (1.25e-3, 2.0e-3, 3.0e-3), "mobility_length_m": (0.0, 0.02),
             "outlet_restart_g_ratio": (0.0, 1.1)}


def _scan(args, base_params) -> int:
    import itertools
    from continuum.tube import run_tube
    from continuum.tube_analysis import analyse_tube
    keys = list(SCAN_GRID)
    combos = list(itertools.product(*(SCAN_GRID[k] for k in keys)))
    rows = []
    for k, values in enumerate(combos):
        params = base_params.replace(**dict(zip(keys, values)))
        result = run_tube(params, args.duration, args.frame_interval,
                          progress=_Progress(f"[{k + 1}/{len(combos)}] scan"))
        a = analyse_tube(result, transient_s=args.transient)
        stops = a["outlet_blockages"]
        rows.append({**dict(zip(keys, values)), "outlet_law": params.outlet_law,
                     "q_mean_m_s": a["q_mean_m_s"], "outlet_throttle": a["outlet_throttle"],
                     "oscillates": a["oscillates"], "phase_locked_probes": a["phase_locked_probes"],
                     "tube_flowing_swing": a["tube_flowing_swing"], "period_s": a["period_s"],
                     "outlet_stops": stops,
                     "outlet_mean_stop_s": a["outlet_blocked_time_s"] / stops if stops else 0.0,
                     "outlet_longest_stop_s": a["outlet_longest_blockage_s"],
                     "outlet_blocked_at_end": a["outlet_blocked_at_end"],
                     "stop_and_go": a["stop_and_go_at_mid_heights"],
                     "pressure_period_s": a["pressure_period_s"],
                     "stop_event_lag_speed_m_s": a["stop_event_lag_speed_m_s"],
                     "dp_drop_200mm_pa": a["per_height"]["200mm"]["pressure_drop_pa"],
                     "dp_drop_950mm_pa": a["per_height"]["950mm"]["pressure_drop_pa"],
                     "flowing_fraction_450mm": a["per_height"]["450mm"]["flowing_fraction"]})
    head = ["J", "K×", "δ mm", "ℓ_m mm", "restart g/g", "q̄/q_B", "osc", "phase-locked",
            "stop-and-go", "swing", "T s", "T(δp) s", "stop lag speed m/s", "δp₁% 950/200 Pa",
            "outlet stops", "mean stop ms", "longest stop ms", "blocked at end", "flow frac 450"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join([
            f"{r['mobility_prefactor']:g}", f"{r['permeability_scale']:g}",
            f"{r['outlet_aperture_m'] * 1e3:g}", f"{r['mobility_length_m'] * 1e3:g}",
            f"{r['outlet_restart_g_ratio']:g}",
            f"{r['outlet_throttle']:.3f}", "yes" if r["oscillates"] else "no",
            "yes" if r["phase_locked_probes"] else "no", "yes" if r["stop_and_go"] else "no",
            f"{r['tube_flowing_swing']:.2f}",
            f"{r['period_s']:.3g}", f"{r['pressure_period_s']:.3g}",
            f"{r['stop_event_lag_speed_m_s']:.3g}",
            f"{r['dp_drop_950mm_pa']:.0f}/{r['dp_drop_200mm_pa']:.0f}",
            str(r["outlet_stops"]), f"{1e3 * r['outlet_mean_stop_s']:.3g}",
            f"{1e3 * r['outlet_longest_stop_s']:.3g}", "yes" if r["outlet_blocked_at_end"] else "no",
            f"{r['flowing_fraction_450mm']:.2f}"]) + " |")
    md = (f"# Full-tube scan: where does it oscillate? (outlet law '{base_params.outlet_law}', "
          f"{args.duration:g} s per run)\n\n" + "\n".join(lines) + "\n")
    if args.out:
        _write_text(os.path.join(args.out, "scan.md"), md)
        _write_rows_csv(os.path.join(args.out, "scan.csv"), rows)
    if args.json:
        print(json.dumps(_jsonable({"rows": rows})))
    else:
        print(md)
    return 0
