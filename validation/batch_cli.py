"""``granpipe batch SWEEP.toml --out DIR``: a sweep of DEM sections on Dask (validation/batch.py).

Registration imports only argparse; Dask, dem and the analysis are imported in the handler.
"""
from __future__ import annotations

import argparse
import json
import sys


def _batch(args) -> int:
    from pathlib import Path

    from continuum.validate import ParameterError
    from .batch import MAX_RUNS, load_sweep, run_batch

    if args.workers is not None and args.workers < 1:
        raise ParameterError("--workers", args.workers, "an integer >= 1")
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise ParameterError("--out", args.out, "a batch directory (existing or new)",
                             "is an existing file, not a directory")
    # validates every run before anything starts
    sweep = load_sweep(args.sweep, max_runs=None if args.allow_large else MAX_RUNS)
    print(f"granpipe batch: {len(sweep.runs)} run(s) of sweep {sweep.name!r} "
          f"(swept: {', '.join(sweep.swept_keys) or 'nothing'}) → {args.out}", file=sys.stderr)
    if args.dry_run:
        for r in sweep.runs:
            print(f"  {r.dirname}  np={r.np}  {r.label}", file=sys.stderr)
        if args.json:
            print(json.dumps({"dry_run": True, "out_dir": str(args.out), "name": sweep.name,
                              "n_runs": len(sweep.runs), "swept_keys": list(sweep.swept_keys),
                              "runs": [{"dirname": r.dirname, "np": r.np, "label": r.label,
                                        "overrides": [list(kv) for kv in r.overrides],
                                        "config_hash": r.config_hash} for r in sweep.runs]},
                             default=str))
        return 0
    outcome = run_batch(sweep, args.out, scheduler=args.scheduler, workers=args.workers,
                        retry_failed=args.retry_failed, reanalyse=args.reanalyse)
    if not args.no_report:
        from .batch_report import write_batch_report
        html_path = write_batch_report(args.out)
        print(f"granpipe batch: report {html_path}", file=sys.stderr)
    if args.json:
        print(json.dumps(outcome.to_dict()))
    else:
        print(f"granpipe batch: {outcome.n_done}/{outcome.n_runs} done, {outcome.n_failed} failed "
              f"({outcome.n_skipped} already complete) in {outcome.wall_s:.1f} s; table "
              f"{outcome.results_csv}", file=sys.stderr)
    return 0 if outcome.n_failed == 0 else 1


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "batch", help="run a sweep of DEM sections on Dask (resumable)",
        description="Run every run of SWEEP.toml (a base config + [grid] and/or [[runs]] of "
                    "dotted-key overrides) on Dask distributed — a LocalCluster with one "
                    "single-threaded worker process per core, or the scheduler at --scheduler. "
                    "Each run goes to DIR/run-<config hash>; a LIGGGHTS crash fails that run only "
                    "(error + log tail in its status.json). Rerunning skips runs whose result "
                    "files verify, resumes interrupted runs from their checkpoints, and never "
                    "deletes results. Writes DIR/results.csv (+ .parquet) and DIR/report.html. "
                    "Exit status 1 if any run failed.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sweep", metavar="SWEEP.toml", help="sweep file (see examples/sweep_aperture_cohesion.toml)")
    p.add_argument("--out", required=True, metavar="DIR", help="batch directory")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="address of a running Dask scheduler (e.g. tcp://host:8786); default: a "
                        "LocalCluster on this machine")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="LocalCluster worker processes (default: number of cores)")
    p.add_argument("--retry-failed", action="store_true", help="recompute runs that failed before")
    p.add_argument("--reanalyse", action="store_true",
                   help="recompute the metrics and twin.html of runs already complete with the "
                        "analysis installed now (the engine is not rerun)")
    p.add_argument("--dry-run", action="store_true", help="validate the sweep and list its runs")
    p.add_argument("--no-report", action="store_true", help="skip the HTML report")
    p.add_argument("--json", action="store_true",
                   help="print the outcome (with --dry-run: the runs) as one JSON object")
    p.add_argument("--allow-large", action="store_true",
                   help="accept a sweep of more than 10000 runs")
    p.set_defaults(handler=_batch)
