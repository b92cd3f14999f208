"""``granpipe continuum reproduce`` and ``granpipe continuum calibrate`` (SPEC §5).

``reproduce --out DIR [--preset paper|physical] [--json]`` runs the paper's whole numerical
experiment (continuum/reproduce.py) for the chosen preset and, for comparison, the other
one, and writes ``DIR/reproduce.html`` (the side-by-side table, the figures drawn like the
paper's, the notes; self-contained) and ``DIR/reproduce.json``: ``preset``, ``params``,
``table`` (rows: ``key``, ``result``, ``paper``, ``paper_value``, ``model``,
``model_value``, ``relative_difference``, ``verdict`` ∈ within/outside/unreachable/info,
``tolerance``, ``reason``), ``metrics`` (every measured quantity, SI), ``other_preset``
(the same three for the other preset), ``wall_time_s``, ``files``. ``--json`` prints that
object on stdout.

``calibrate [--out DIR] [--json] [--quick]`` runs the fit of continuum/calibrate.py
(≈ 1600 runs, a few minutes on 2 cores; ``--quick``: a 2 × 1 × 1 × 1 grid, for a look) and
prints the best set, the ranking, the sensitivity to each open choice and, per target, the
closest value any set reaches; ``DIR/calibrate.json`` holds it all.
"""
from __future__ import annotations

import json
import sys

__all__ = ["register"]


def _progress(msg: str) -> None:
    print(f"granpipe continuum: {msg}", file=sys.stderr, flush=True)


def _handle_reproduce(args) -> int:
    from continuum.params import PRESETS
    from continuum.validate import ParameterError

    if args.preset not in PRESETS:
        raise ParameterError("preset", args.preset, f"one of {', '.join(PRESETS)}")
    from pathlib import Path

    from continuum.bubble_cli import _clean
    from continuum.files import atomic_write
    from continuum.reproduce import comparison_table, preset_params, run_experiment
    from continuum.reproduce_figures import figures, write_page

    other_name = next(n for n in PRESETS if n != args.preset)
    _progress(f"the paper's experiment, presets {args.preset} and {other_name} "
              f"(first use compiles the kernels, ~20 s)")
    exps, tables, metrics = {}, {}, {}
    for name in (args.preset, other_name):
        exps[name] = run_experiment(preset_params(name), progress=_progress)
        metrics[name] = exps[name].metrics()
        tables[name] = comparison_table(metrics[name])
    out_dir = Path(args.out)
    html_path, json_path = out_dir / "reproduce.html", out_dir / "reproduce.json"
    main = exps[args.preset]
    choices = dict(PRESETS[args.preset]) or {"(BubbleParams defaults)": True}
    notes = _notes(main)
    write_page(html_path, "The paper's bubble experiment, reproduced (Bertho et al. 2003, "
               "SPEC §5)", f"granpipe continuum reproduce --out {args.out} --preset "
               f"{args.preset}",
               [(f"Preset {args.preset} (other column: {other_name})", args.preset, choices,
                 tables[args.preset], tables[other_name], figures(main, metrics[args.preset]))],
               notes)
    out = {"preset": args.preset, "params": main.params.to_dict(),
           "table": tables[args.preset], "metrics": metrics[args.preset],
           "other_preset": {"preset": other_name, "params": exps[other_name].params.to_dict(),
                            "table": tables[other_name], "metrics": metrics[other_name]},
           "wall_time_s": sum(e.wall_time_s for e in exps.values()),
           "files": [str(html_path), str(json_path)]}
    out = _clean(out)
    atomic_write(json_path, json.dumps(out, indent=1, allow_nan=False) + "\n")
    if args.json:
        print(json.dumps(out, allow_nan=False))
    else:
        print(f"preset {args.preset} (other: {other_name}); {len(tables[args.preset])} results:")
        for row, o in zip(tables[args.preset], tables[other_name]):
            print(f"  {row['verdict']:<11} {row['result']}: paper {row['paper']}, model "
                  f"{row['model']}   [{other_name}: {o['model']}, {o['verdict']}]")
        print(f"wrote {html_path.resolve()} and {json_path.name}")
    return 0


def _notes(exp) -> list:
    prm = exp.params
    return [
        f"Scheme: {prm.advection_scheme} (κ = 1/3 faces for c (Koren-limited) and v, centred p, a "
        "second-order front); at the paper's 2 mm its ΔA_p/Δz is within 0.1 % of the "
        "mesh-converged value (tests/continuum/test_continuum_bubble.py holds the "
        "2/1/0.5/0.25 mm table). The J closure is ill-posed at short wavelengths (growth "
        "rate √(k c J g/2)); see continuum/bubble.py.",
        f"ΔA_p/Δz: {prm.amplification_definition} of |A_p| against the distance risen after "
        f"t = {prm.transient_s * 1e3:g} ms (the definition of the paper's 'short transient'; "
        "its sensitivity is in `granpipe continuum calibrate`).",
        "Tolerances: a number the paper gives with '≈' or 'roughly' and reads off its own "
        "figures is compared at ±10–25 % (each row says which and why). 'unreachable': no "
        "open choice of the calibration grid meets it (reason given); 'outside': some open "
        "choice does, not jointly with the rest.",
        "The K sweep runs to 6 × 20e-12 to locate a zero just beyond the paper's range "
        "(shaded). The c_max comparison is shown both ways: the paper's (K from "
        "Carman–Kozeny, 21.7 → 27.1e-12) and with K fixed (another question).",
        "Ratios are max after the transient / initial, with final / initial beside them.",
    ]


def _handle_calibrate(args) -> int:
    from pathlib import Path

    from continuum.bubble_cli import _clean
    from continuum.calibrate import calibrate
    from continuum.files import atomic_write

    kwargs = {}
    if args.quick:
        kwargs = dict(run_grid={"profile_width_m": (0.05, 0.08), "velocity_width_ratio": (1.0,),
                                "centre_ratio": (0.5,),
                                "pressure_amplitude_rule": ("consistent",)},
                      metric_grid={"transient_s": (9e-3, 13.5e-3),
                                   "amplification_definition": ("fit",)},
                      refine={"diffusivity_mode": ("constant",),
                              "pressure_below_ratio": (0.5,)})
    _progress("calibration of the open choices (a few minutes; --quick for a look)")
    res = calibrate(progress=_progress, **kwargs)
    out = _clean(res.to_dict())
    if args.out:
        path = Path(args.out) / "calibrate.json"
        out["files"] = [str(path)]
        atomic_write(path, json.dumps(out, indent=1, allow_nan=False) + "\n")
    if args.json:
        print(json.dumps(out, allow_nan=False))
        return 0
    print(f"{out['n_candidates']} candidates, {out['n_runs']} runs, {out['wall_time_s']:.0f} s")
    print(f"best (cost {out['best']['cost']:.3f}): {out['best']['choices']}")
    print("  " + _metrics_line(out["best"]["metrics"]))
    print("sensitivity (one change from the best):")
    for row in out["sensitivity"]:
        print(f"  {row['changed']} = {row['value']}: cost {row['cost']:.3f}; "
              + _metrics_line(row["metrics"]))
    print("closest any set comes to each paper number:")
    for key, r in out["reach"].items():
        print(f"  {key}: paper {r['paper']:.4g}, closest {r['closest']}")
    return 0


def _metrics_line(m) -> str:
    jz = m["J_zero_crossings"]
    kz = m["K_zero_crossings_m2"]
    return (f"J zero {jz[0]:.3g}" if jz else "J zero none") + ", " + \
        (f"K zero {kz[0] * 1e12:.3g}e-12" if kz else "K zero none") + \
        f", |v_bf| {m['front_speed_mean_m_s']:.3g} m/s, c_max→0.61 (CK) " \
        f"{100 * m['cmax_change_carman_kozeny']:+.1f} %, ratios v {m['velocity_ratio']:.3g} " \
        f"δp {m['pressure_ratio']:.3g} c {m['deficit_ratio']:.3g}"


def register(group) -> None:
    """Add ``reproduce`` and ``calibrate`` to the ``granpipe continuum`` subcommands."""
    rep = group.add_parser(
        "reproduce", help="the paper's bubble results side by side with the model's (HTML)",
        description="Run the paper's numerical experiment (profiles, A_p vs z_f, J and K "
                    "sweeps, c_max both ways) and write a self-contained HTML page with the "
                    "side-by-side table and the figures. JSON keys: see "
                    "continuum/reproduce_cli.py.")
    rep.add_argument("--out", metavar="DIR", required=True,
                     help="write reproduce.html and reproduce.json here")
    rep.add_argument("--preset", default="paper", metavar="NAME",
                     help="open-choice preset: paper (the calibrated fit, default) or physical")
    rep.add_argument("--json", action="store_true", help="print one JSON object")
    rep.set_defaults(handler=_handle_reproduce)

    cal = group.add_parser(
        "calibrate", help="fit the open choices to the paper's reported numbers",
        description="Grid fit of the open choices (1/cosh widths and centre, δp rule, D law, "
                    "decay below the front, ΔA_p/Δz's transient and definition) to the "
                    "numbers the paper reports; continuum/calibrate.py documents it.")
    cal.add_argument("--out", metavar="DIR", help="write calibrate.json here")
    cal.add_argument("--json", action="store_true", help="print one JSON object")
    cal.add_argument("--quick", action="store_true", help="a tiny grid (a look, ~30 s)")
    cal.set_defaults(handler=_handle_calibrate)
