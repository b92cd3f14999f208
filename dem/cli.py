"""``granpipe dem …``: write a section's deck, or run it (SPEC §6).

- ``granpipe dem deck CONFIG [--out DIR]`` writes deck.liggghts + cone.stl + plug.stl, runnable
  there with ``liggghts -in deck.liggghts``;
- ``granpipe dem run CONFIG --out DIR`` runs the section in a worker process with a progress
  bar on stderr (simulated time, particle-steps/s, ETA) and writes the run directory.
"""
from __future__ import annotations

import sys


def _progress_printer(stream=sys.stderr):
    def show(rec):
        rate = rec.get("particle_steps_per_s", float("nan"))
        eta = rec.get("eta_s", float("nan"))
        total = rec.get("total_steps") or 0
        frac = min(1.0, rec["done_steps"] / total) if total else 0.0
        bar = "#" * int(20 * frac) + "-" * (20 - int(20 * frac))
        eta_txt = (f"{eta:6.0f} s" if eta == eta
                   else "until settled" if rec["stage"] == "settle" else "     ? s")
        stream.write(f"\r{rec['stage']:>6} [{bar}] t_sim = {rec['time_s'] * 1e3:8.2f} ms  "
                     f"{rate:9.3g} particle-steps/s  ETA {eta_txt}")
        stream.flush()
    return show


def _cmd_deck(args) -> int:
    from pathlib import Path

    from continuum.validate import require_output_dir
    from dem.config import load_config
    from dem.deck import build_deck

    # every table validated, [air] included: `dem run` would refuse what `dem deck` wrote
    cfg = load_config(args.config)
    out = require_output_dir("--out", args.out)
    deck = build_deck(cfg, mesh_dir=".")
    path = deck.write(out)
    print(f"wrote {path} ({deck.n_beads} beads, dt = {deck.dt_s:.4g} s); run it with: "
          f"cd {out} && liggghts -in deck.liggghts", file=sys.stderr)
    return 0


def _cmd_run(args) -> int:
    import json

    from continuum.validate import ParameterError, require_output_dir
    from dem.config import load_config
    from dem.worker import EngineError, run_section

    cfg = load_config(args.config)
    # every argument checked before the long run starts
    if args.np < 1:
        raise ParameterError("--np", args.np, "an integer >= 1")
    if args.checkpoint_every_s is not None and not args.checkpoint_every_s > 0:
        raise ParameterError("--checkpoint-every-s", args.checkpoint_every_s,
                             "a positive number of seconds")
    from dem.checkpoint import check_np_fits
    check_np_fits(args.np, args.oversubscribe)
    require_output_dir("--out", args.out)
    if args.cache_dir is not None:
        require_output_dir("--cache-dir", args.cache_dir)
    try:
        from dem.checkpoint import run_for_cli, wants_checkpoint_path
        if wants_checkpoint_path(args):     # --resume / --checkpoint-every-s / --np (dem/checkpoint.py)
            summary = run_for_cli(cfg, args, progress=None if args.quiet else _progress_printer())
        else:
            summary = run_section(cfg, args.out, cache_dir=args.cache_dir, use_cache=not args.no_cache,
                                  progress=None if args.quiet else _progress_printer())
    except EngineError as err:
        print(f"\ngranpipe dem run: engine failed: {err}", file=sys.stderr)
        return 3
    if not args.quiet:
        sys.stderr.write("\n")
    out = summary.get("outlet", {})
    st = summary.get("settled", {})
    if args.json:
        from continuum.files import jsonable
        # exactly one JSON object on stdout (NaN → null; the engine's output goes to stderr)
        print(json.dumps(jsonable(summary), default=str, allow_nan=False))
    else:
        print(f"{st.get('n_beads')} beads, packing fraction {st.get('packing_fraction', float('nan')):.3f}, "
              f"q = {out.get('mean_q_m_s', float('nan')) * 1e3:.2f} mm/s "
              f"(F_m = {out.get('mean_mass_flow_kg_s', float('nan')) * 1e3:.4g} g/s); "
              f"run directory {args.out}", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "dem", help="LIGGGHTS DEM of a tube section with a conical outlet",
        description="LIGGGHTS DEM of a 3 mm tube section with a conical outlet (SPEC §6).")
    sub = parser.add_subparsers(dest="dem_command", metavar="SUBCOMMAND", required=True)

    deck = sub.add_parser("deck", help="write the LIGGGHTS deck of a config",
                          description="Write deck.liggghts (+ cone.stl, plug.stl) for CONFIG; "
                                      "run it with `liggghts -in deck.liggghts` in that directory.")
    deck.add_argument("config", metavar="CONFIG", help="TOML section config (see examples/)")
    deck.add_argument("--out", default=".", help="directory to write into (default: .)")
    deck.set_defaults(handler=_cmd_deck)

    run = sub.add_parser("run", help="run a section: fill, settle, open the outlet, flow",
                         description="Run CONFIG with LIGGGHTS in a worker process: fill → settle "
                                     "(cached) → plugged → open → flow. Writes deck, log, VTU "
                                     "snapshots + PVD, outlet_flow.csv and summary.json to DIR.")
    run.add_argument("config", metavar="CONFIG", help="TOML section config (see examples/)")
    run.add_argument("--out", required=True, metavar="DIR", help="run directory")
    run.add_argument("--cache-dir", default=None,
                     help="settled-packing cache (default $GRANPIPE_CACHE or ~/.cache/granpipe/packings)")
    run.add_argument("--no-cache", action="store_true", help="neither read nor write the packing cache")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    # --resume, --checkpoint-every-s, --np: handled by dem/checkpoint.py:run_for_cli
    run.add_argument("--checkpoint-every-s", type=float, default=None, metavar="S",
                     help="write a checkpoint (LIGGGHTS restart + air state) every S simulated seconds "
                          "of the static and flow stages (default with --resume: 0.01)")
    run.add_argument("--resume", action="store_true",
                     help="continue DIR's killed run from its last checkpoint (bit-identical in serial "
                          "runs); without a checkpoint, start from the beginning")
    run.add_argument("--np", type=int, default=1, metavar="N",
                     help="run on N MPI ranks under mpirun (domain decomposition along z; at "
                          "most the number of cores)")
    run.add_argument("--oversubscribe", action="store_true",
                     help="allow --np above the number of cores")
    run.set_defaults(handler=_cmd_run)
