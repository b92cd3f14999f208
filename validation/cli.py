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
    "validation.verify_cli",
    "validation.commands",
    "validation.batch_cli",
)


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (what was wrong, where to look), exit 2;
    every subcommand's parser is of this class too (argparse makes them of the parent's)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="granpipe",
        description="Intermittent granular flow in a vertical pipe: continuum model, "
                    "LIGGGHTS DEM with coupled air, and their cross-check.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


class Interrupted(KeyboardInterrupt):
    """SIGTERM (or SIGINT) reached the ``granpipe`` process: unwinds like Ctrl-C, so every
    ``finally`` runs (workers and mpirun are stopped, temp files removed)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _raise_interrupted(signum, frame):
    raise Interrupted(signum)


def install_signal_handlers() -> None:
    """SIGTERM and SIGINT raise :class:`Interrupted` in the main thread (the default SIGTERM
    action would end the process at once, leaving mpirun's session behind)."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, _raise_interrupted)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main(argv: list[str] | None = None) -> int:
    import signal

    parser = build_parser()
    args = parser.parse_args(argv)
    install_signal_handlers()
    try:
        status = args.handler(args)
    except ParameterError as err:
        # Bad input is the user's to fix: one clear line, no traceback.
        print(f"granpipe: error: {_one_line(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        signum = getattr(err, "signum", signal.SIGINT)
        print(f"\ngranpipe: interrupted by {signal.Signals(signum).name}; nothing is left running"
              " (rerun the same command to resume where supported)", file=sys.stderr)
        return 128 + int(signum)
    except OSError as err:
        # the machine's fault, not the input's: a full disk, a directory gone mid-run
        where = f": {err.filename}" if getattr(err, "filename", None) else ""
        print(f"granpipe: error: {err.strerror or _one_line(err)}{where}", file=sys.stderr)
        return 1
    except ValueError as err:
        from continuum.fields import FieldsError   # numpy-heavy: only on this path
        if isinstance(err, FieldsError):
            print(f"granpipe: error: {_one_line(err)}", file=sys.stderr)
            return 2
        raise
    return int(status or 0)


if __name__ == "__main__":
    sys.exit(main())
