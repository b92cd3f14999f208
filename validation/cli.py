"""The ``granpipe`` command line: one entry point, one subcommand tree.

Each package contributes its subcommands through a ``register(subparsers)`` function in its
own ``cli`` module; this front only collects them. validation/ owns the front because it is
the package that sits on top of all the others. Registration modules import only argparse at
import time and defer numerical imports to the handlers, so ``granpipe --help`` is instant.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from continuum.validate import ParameterError

# Modules that define ``register(subparsers)``; each adds its own subcommands.
COMMAND_MODULES = (
    "continuum.cli",
    "validation.dem_cli",
    "coupling.cli",
    "validation.commands",
    "validation.batch_cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="granpipe",
        description="Intermittent granular flow in a vertical pipe: continuum model, "
                    "LIGGGHTS DEM with coupled air, and their cross-check.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.handler(args)
    except ParameterError as err:
        # Bad input is the user's to fix: one clear line, no traceback.
        print(f"granpipe: error: {err}", file=sys.stderr)
        return 2
    return int(status or 0)


if __name__ == "__main__":
    sys.exit(main())
