"""``granpipe verify [--quick] [--json]``: the coupled-air physics cross-checks (validation/verify.py).

Registration imports only argparse/stdlib; numerics are imported in the handler.
"""
from __future__ import annotations

import argparse
import json
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "verify",
        help="run the coupled DEM + air physics checks (pressure diffusion, permeation, "
             "momentum, isentropic response, front speed)",
        description="Runs real LIGGGHTS sections with the compressible Darcy air and checks: "
                    "1 pressure diffusion D, 2 steady permeation flux, 3 momentum balance, "
                    "4 isentropic δp/δc in the trapped regime, 5 decompaction-front speed "
                    "against √(v_sound² + c_skeleton²) and its change with 4 p0. Prints measured, "
                    "expected, tolerance, pass/fail and the regime number L·v_sound/D of each.")
    p.add_argument("--quick", action="store_true",
                   help="CI-sized: 5 mm section (~8k beads), K scaled 0.003 for checks 4–5")
    p.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    p.add_argument("--out", default=None,
                   help="directory for the verify run directories (default runs/verify[-quick])")
    p.add_argument("--cache-dir", default=None, help="settled-packing cache directory")
    p.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace) -> int:
    import os

    from continuum.validate import require_output_dir
    from validation.verify import run_verify

    if args.out is not None:
        require_output_dir("--out", args.out)              # before the first settle
    if args.cache_dir is not None:
        require_output_dir("--cache-dir", args.cache_dir)

    # The LIGGGHTS workers inherit stdout and print to it; with --json stdout must carry the
    # one JSON object only, so fd 1 points at stderr while the runs go.
    saved = os.dup(1) if args.json else None
    if saved is not None:
        sys.stdout.flush()
        os.dup2(2, 1)
    try:
        results = run_verify(quick=args.quick, out_dir=args.out, cache_dir=args.cache_dir)
    finally:
        if saved is not None:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
    passed = all(r.passed for r in results)
    if args.json:
        print(json.dumps({"passed": passed, "quick": bool(args.quick),
                          "checks": [r.to_mapping() for r in results]}, default=float))
    else:
        for r in results:
            print(r.line())
        print("granpipe verify: " + ("all checks passed" if passed else "SOME CHECKS FAILED"))
    return 0 if passed else 1
