"""``granpipe dem …``: write a section's deck, or run it (SPEC §6).

An application module: the run goes through the one launcher with the application's config
tables and hooks (validation/sections.py), which dem/ itself never names.

- ``granpipe dem deck CONFIG [--out DIR]`` writes deck.liggghts + cone.stl + plug.stl, runnable
  there with ``liggghts -in deck.liggghts``;
- ``granpipe dem run CONFIG --out DIR`` runs the section in a worker process with a progress
  bar on stderr (simulated time, particle-steps/s, ETA) and writes the run directory.
"""
from __future__ import annotations

import sys


def check_np_fits(np_: int, oversubscribe: bool = False) -> None:
    """Refuse more MPI ranks than this machine has cores unless ``--oversubscribe``: ranks
    beyond the cores share them and every step waits for the slowest (LIGGGHTS-NOTES: 2 ranks
    gave 1.9× on 2 cores; 4096 on 2 would crawl)."""
    import os

    from continuum.validate import ParameterError

    cores = os.cpu_count() or 1
    if np_ > cores and not oversubscribe:
        raise ParameterError("--np", np_, f"at most the {cores} cores of this machine (or pass "
                             "--oversubscribe)", "is more ranks than cores")


def _cmd_deck(args) -> int:
    from pathlib import Path

    from continuum.validate import require_output_dir
    from dem.deck import build_deck

    from validation.sections import load_config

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

    from continuum.validate import require_output_dir
    from dem.checkpoint import read_checkpoint
    from dem.output import progress_printer
    from dem.worker import EngineError

    from validation.sections import Launch, load_config, run_section

    cfg = load_config(args.config)
    # --resume / --checkpoint-every-s / --np: how the section runs (dem/launcher.py); every
    # argument and the output directories checked before the long run starts
    how = Launch(np=args.np, checkpoint_every_s=args.checkpoint_every_s, resume=args.resume)
    check_np_fits(args.np, args.oversubscribe)
    require_output_dir("--out", args.out)
    if args.cache_dir is not None:
        require_output_dir("--cache-dir", args.cache_dir)
    if args.resume:
        ck = read_checkpoint(args.out)
        if ck is None:
            print(f"granpipe dem run: no checkpoint in {args.out}: starting from the beginning",
                  file=sys.stderr)
        else:
            print(f"granpipe dem run: resuming from step {ck['step']} ({ck['stage']} stage, "
                  f"t = {ck['time_s'] * 1e3:.3f} ms)", file=sys.stderr)
    try:
        summary = run_section(cfg, args.out, how, cache_dir=args.cache_dir, use_cache=not args.no_cache,
                              progress=None if args.quiet else progress_printer())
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
    # --resume, --checkpoint-every-s, --np: how the section runs (dem/launcher.py:Launch)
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
