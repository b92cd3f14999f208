"""``granpipe continuum …``: the continuum models' subcommands.

The paper's front-frame bubble model (``run``, ``sweep``) and the full-tube model (``tube``)
each register their own subcommands under this group.
"""
from __future__ import annotations

import importlib

# Modules that define ``register(continuum_subparsers)``.
GROUP_MODULES = (
    "continuum.bubble_cli",
    "continuum.tube_cli",
    "continuum.reproduce_cli",
)


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "continuum", help="the 1D continuum models (paper bubble model, full tube)",
        description="The 1D continuum models of SPEC §4–5: the paper's bubble in the frame "
                    "of its blockage front, and the whole tube.")
    group = parser.add_subparsers(dest="continuum_command", metavar="SUBCOMMAND", required=True)
    for name in GROUP_MODULES:
        importlib.import_module(name).register(group)
