"""``granpipe report``, ``granpipe closure``, ``granpipe twin`` and ``granpipe demo``.

Registration imports only argparse/stdlib; the numerics are imported inside the handlers so
``granpipe --help`` stays instant.
"""
from __future__ import annotations

import json
import sys


def _jsonable(obj):
    from continuum.files import jsonable     # numpy-heavy: import on use
    return jsonable(obj)


def _fields_error(err) -> int:
    print(f"granpipe: error: {err}", file=sys.stderr)
    return 2


def _report(args) -> int:
    from pathlib import Path

    from continuum.validate import ParameterError, require_output_file
    from .batch import is_batch_dir
    if not Path(args.run_dir).exists():
        raise ParameterError("RUN_DIR", str(args.run_dir),
                             "a run directory holding fields.npz (or a batch directory)",
                             "does not exist")
    if args.out is not None:
        require_output_file("--out", args.out)     # before the analysis, not after it
    if is_batch_dir(args.run_dir):      # a `granpipe batch` directory: the comparison report
        from .batch_report import write_batch_report
        print(write_batch_report(args.run_dir, out=args.out))
        return 0
    from continuum.fields import FieldsError
    from .report import write_report
    try:
        html_path, md_path = write_report(args.run_dir, out=args.out,
                                          run_continuum=not args.no_continuum,
                                          stability=not args.no_stability, quiet=False)
    except FieldsError as err:
        return _fields_error(err)
    print(html_path)
    print(f"Markdown summary: {md_path}", file=sys.stderr)
    return 0


def _release_settings(deficit_length_m: float, form: str = "closure", rests: str = "all"):
    """DEM_RELEASE_SETTINGS with ``--deficit-length-m``, ``--form`` and ``--rests``
    (validated before any reading)."""
    import dataclasses

    from continuum.validate import ParameterError
    from .closure import DEM_RELEASE_SETTINGS
    try:
        return dataclasses.replace(DEM_RELEASE_SETTINGS, deficit_length_m=deficit_length_m,
                                   form=form, rests=rests)
    except ParameterError as err:
        raise err.renamed({"deficit_length_m": "--deficit-length-m",
                           "form": "--form", "rests": "--rests"}) from None


def _campaign_closure(batch_dir, settings) -> int:
    """``granpipe closure BATCH_DIR``: the release-phase J of every finished run, pooled per
    point of the swept parameters other than the seed, into ``BATCH_DIR/closure.html``."""
    from pathlib import Path

    from .batch import collect_results
    from .closure_report import write_campaign_report
    table = collect_results(batch_dir)
    done = table[table["status"] == "done"]
    swept = [c for c in table.columns if "." in c and c != "protocol.seed"]
    points = {}
    for _, row in done.iterrows():
        key = tuple((c, row[c]) for c in swept)
        points.setdefault(key, []).append(Path(batch_dir) / row["run"])
    if not points:
        print(f"granpipe: error: {batch_dir} has no finished run", file=sys.stderr)
        return 2
    # one page per form and choice of rests, so that they sit side by side in the directory
    name = "closure" + ("" if settings.form == "closure" else f"_{settings.form}") \
        + ("" if settings.rests == "all" else f"_{settings.rests}")
    out = Path(batch_dir) / f"{name}.html"
    write_campaign_report([(dict(k), runs) for k, runs in points.items()], out,
                          settings, parameters=swept or None)
    print(out)
    return 0


def _slab_closure(run_dir, settings):
    """The release-phase J of a run that wrote slabs.npz (validation/closure.py): (lines to
    print, mapping for --json)."""
    from continuum.validate import ParameterError
    from .closure import FORM_EQUATION, FORM_SYMBOL, slab_closure
    from .slabs import SlabsError
    try:
        r = slab_closure(run_dir, settings, keep_samples=False)
    except (ParameterError, SlabsError, ValueError) as err:
        return [f"{FORM_SYMBOL[settings.form]} from release phases (slabs): not extracted "
                f"({err})"], {"error": str(err)}
    worst = min(r.dependence, key=lambda d: d.constancy.p_value
                if d.constancy.p_value == d.constancy.p_value else 1.0)
    sym = FORM_SYMBOL[settings.form]
    return [f"{sym} from release phases (slabs), {FORM_EQUATION[settings.form]}: "
            f"{sym} = {r.j_closure:.4g}  95% interval "
            f"[{r.j_ci[0]:.4g}, {r.j_ci[1]:.4g}]  R² linear / monotone = {r.r2:.3f} / "
            f"{r.r2_isotonic:.3f}  ({r.n_events} events, {r.n_phases} phases); strongest "
            f"dependence of {sym}: {worst.variable} (χ² p = {worst.constancy.p_value:.2g})"], \
        r.to_mapping()


def _closure(args) -> int:
    from .batch import is_batch_dir
    release = _release_settings(args.deficit_length_m, args.form, args.rests)
    if is_batch_dir(args.run_dir):
        return _campaign_closure(args.run_dir, release)
    from continuum.validate import ParameterError
    from .analysis import fronts_and_closure
    from .closure import ClosureSettings
    from continuum.fields import FieldsError
    try:
        settings = ClosureSettings(window_samples=args.window)   # before reading anything
    except ParameterError as err:
        raise err.renamed({"window_samples": "--window"}) from None
    try:
        # the same sequence (and resampled grid) as the report and the batch
        found = fronts_and_closure(args.run_dir, settings,
                                   progress=lambda step: print(f"[validation] {step}", file=sys.stderr,
                                                               flush=True))
    except FieldsError as err:
        return _fields_error(err)
    out = {"run_dir": str(args.run_dir), "fronts": found.fronts.as_dict()}
    if found.closure is not None:
        out["closure"] = found.closure.as_dict()
    else:
        out["closure"] = None
        out["closure_error"] = str(found.closure_error)
    from pathlib import Path
    slab_lines = []
    if (Path(args.run_dir) / "slabs.npz").exists():
        slab_lines, out["release_closure"] = _slab_closure(args.run_dir, release)
    if args.json:
        print(json.dumps(_jsonable(out)))
        return 0
    cl = out["closure"]
    if cl:
        print(f"J = {cl['j_closure']:.4g}  95% interval [{cl['j_ci'][0]:.4g}, {cl['j_ci'][1]:.4g}]"
              f"  R² = {cl['r2']:.3f}  c_max = {cl['c_max']:.4f}  ({cl['n_samples']} samples)")
    else:
        print(f"J: not extracted ({out['closure_error']})")
    for line in slab_lines:
        print(line)
    for kind in ("decompaction", "blockage"):
        for f in out["fronts"][kind]:
            lo, hi = f["speed_ci_m_s"]
            print(f"{kind} front (cycle {f['cycle']}): {f['speed_m_s']:.4g} m/s "
                  f"[{lo:.4g}, {hi:.4g}], {f['n_bins']} bins, {f['direction']}")
    for m in out["fronts"]["mass_balance"]:
        print(f"mass balance v+c+/(c_max-c+) (cycle {m['cycle']}): "
              f"{m['predicted_speed_m_s']:.4g} m/s [{m['ci_m_s'][0]:.4g}, {m['ci_m_s'][1]:.4g}]")
    return 0


def _twin(args) -> int:
    """``granpipe twin RUN_DIR``: the section's continuum twin beside the DEM, cycle by cycle
    (validation/twin.py), into ``RUN_DIR/twin.html``."""
    from pathlib import Path

    from continuum.validate import ParameterError, require_output_file, require_range
    if args.J is not None:
        require_range("--J", args.J, 0.0, 1e5, lo_open=True)
    run = Path(args.run_dir)
    if not run.is_dir():
        raise ParameterError("RUN_DIR", str(run), "a coupled run directory (fields.npz, "
                             "config.toml)", "does not exist" if not run.exists()
                             else "is not a directory")
    if not (run / "fields.npz").is_file():
        raise ParameterError("RUN_DIR", str(run), "a coupled run directory (fields.npz, "
                             "config.toml)", "has no fields.npz")
    if args.out is not None:
        require_output_file("--out", args.out)
    from continuum.fields import FieldsError
    from .twin import compare_twin
    from .twin_report import write_twin_report
    try:
        cmp_ = compare_twin(run, J=args.J, variants=not args.no_variants,
                            progress=lambda m: print(f"[twin] {m}", file=sys.stderr, flush=True))
    except FieldsError as err:
        return _fields_error(err)
    page = write_twin_report(cmp_, out=args.out)
    if args.json:
        out = cmp_.as_dict()
        out["html"] = str(page)
        print(json.dumps(_jsonable(out)))
        return 0
    print(page)
    for a in cmp_.attribution:
        flag = "agrees" if a["agrees"] else ("not compared" if a["agrees"] is None
                                             else "DISAGREES")
        print(f"  {a['quantity']}: {flag}; in the twin set by {a['set_by']}", file=sys.stderr)
    return 0


def _demo(args) -> int:
    from continuum.validate import ParameterError, require_output_dir
    from .demo import demo_config, run_demo
    from dem.worker import EngineError
    try:
        demo_config(args.releases, args.permeability_scale)     # refused before any work
    except ParameterError as err:
        raise err.renamed({"protocol.releases": "--releases",
                           "air.permeability_scale": "--permeability-scale"}) from None
    require_output_dir("--out", args.out)
    try:
        report = run_demo(out_dir=args.out, use_cache=not args.no_cache,
                          releases=args.releases, permeability_scale=args.permeability_scale)
    except EngineError as err:
        print(f"granpipe demo: engine failed: {err}", file=sys.stderr)
        return 3
    print(report)
    return 0


def register(subparsers) -> None:
    """Add ``report``, ``closure``, ``twin`` and ``demo`` to the ``granpipe`` command tree."""
    p = subparsers.add_parser(
        "report", help="write the HTML + Markdown report of a coupled run",
        description="Analyse RUN_DIR/fields.npz (fronts, J closure, continuum fit) and write one "
                    "self-contained HTML report (figures embedded, opens offline) and a Markdown "
                    "summary next to it. Prints the HTML path.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="run directory holding fields.npz "
                   "(or the path of a fields .npz file)")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="HTML file to write (default RUN_DIR/report.html; the .md goes beside it)")
    p.add_argument("--no-continuum", action="store_true",
                   help="skip the continuum bubble run (faster)")
    p.add_argument("--no-stability", action="store_true",
                   help="skip the J stability recomputation on subsampled/rebinned fields")
    p.set_defaults(handler=_report)

    p = subparsers.add_parser(
        "closure", help="J closure and front speeds of a coupled run",
        description="Measure J (SPEC §4.10) with its bootstrap interval and the decompaction / "
                    "blockage front speeds with their mass-balance check (SPEC §4.8) from "
                    "RUN_DIR/fields.npz, and J from the release phases of RUN_DIR/slabs.npz "
                    "when the run wrote it. On a batch directory: DIR/closure.html, J per "
                    "point of the sweep with the seeds pooled (and, when the section length "
                    "is swept, J against the deficit length: is the closure local?).")
    p.add_argument("run_dir", metavar="RUN_DIR",
                   help="run directory holding fields.npz, or a granpipe batch directory")
    p.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    p.add_argument("--window", type=int, default=11,
                   help="Savitzky–Golay window in samples for v and p (odd, ≥ 5; default 11)")
    p.add_argument("--deficit-length-m", type=float, default=0.0, metavar="L",
                   help="release-phase fit with each slab's deficit averaged over exp(−|Δz|/L)"
                        " (m; default 0: the paper's local closure)")
    p.add_argument("--form", choices=("closure", "plug"), default="closure",
                   help="the release-phase form fitted: the paper's a = J (c_max − c) g_eff "
                        "(default), or the plug form a = η (ḡ_eff − ḡ_eff,ref), the column "
                        "answering as one body to the change of the air force since its rest "
                        "(validation/closure.py); on a batch directory the plug page is "
                        "DIR/closure_plug.html")
    p.add_argument("--rests", choices=("all", "plug", "arch"), default="all",
                   help="which releases to fit: every one (default), only the one from the "
                        "plugged rest, or only those from an arch-blocked rest (a run with "
                        "protocol.releases > 1); on a batch directory a choice other than all "
                        "adds _plug or _arch to the page's name")
    p.set_defaults(handler=_closure)

    p = subparsers.add_parser(
        "twin", help="the section's continuum twin beside the DEM, cycle by cycle",
        description="Set up the lab-frame continuum model (continuum/tube.py) as the twin of "
                    "the section in RUN_DIR — the same column length, outlet, outlet forcing, K, "
                    "c_max and the DEM's J (release phases of the slabs, or --J) — run it on the "
                    "DEM's clock, and write RUN_DIR/twin.html: front speeds, T_f, flow rate and "
                    "pressure amplitudes per cycle beside the DEM's, labelled with the regime "
                    "number, and which term of the closure is responsible where they disagree. "
                    "Prints the page's path.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="a coupled run directory")
    p.add_argument("--J", type=float, default=None,
                   help="J of the twin (default: the run's release-phase fit on its slabs)")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="HTML file to write (default RUN_DIR/twin.html)")
    p.add_argument("--no-variants", action="store_true",
                   help="skip the one-term-at-a-time reruns of the twin (no attribution "
                        "evidence from them)")
    p.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    p.set_defaults(handler=_twin)

    p = subparsers.add_parser(
        "demo", help="small coupled section end to end → report (≤ 10 min on 2 cores)",
        description="Settle (or reuse a cached packing of) a small coupled tube section, "
                    "release it several times (20 ms of suction at the outlet, then 20 ms "
                    "blocked there), with the air coupled; extract J and the fronts, run the "
                    "continuum model with the DEM's J and write the report; prints its path. "
                    "Progress goes to stderr.")
    p.add_argument("--out", metavar="DIR", default="runs/demo",
                   help="run directory (default runs/demo)")
    p.add_argument("--no-cache", action="store_true", help="settle afresh even if a cached "
                   "packing exists")
    p.add_argument("--releases", type=int, default=None,
                   help="number of releases, 40 ms each (default 6; the J quoted fits the "
                        "ones after the first)")
    p.add_argument("--permeability-scale", type=float, default=None,
                   help="multiplier on the Carman–Kozeny K (default 1 = physical K; 0.01: "
                        "the trapped-air regime of SPEC §7)")
    p.set_defaults(handler=_demo)
