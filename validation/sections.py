"""Running a section with everything attached: the application's side of the one launcher.

dem/ knows only its own config tables and runs whatever hooks it is handed
(:mod:`dem.launcher`); coupling/ provides the air table's parser and hook. This module, in the
application layer, is the one place that puts them together:

- :func:`extensions` — the config tables of other packages: table name → (parser, hook class);
- :func:`config_from_mapping` / :func:`load_config` — a full config (dem's tables + ``[air]``);
- :func:`build_hooks` — the one function that builds a run's hooks from its config;
- :func:`configure` — the ``setup`` that dem's worker or MPI ranks call to rebuild both;
- :func:`run_section` — :func:`dem.launcher.launch_section` with that setup. Every command,
  the demo and the batch run a section through it.

Imports of coupling/ are deferred to the calls, so the CLI's ``--help`` stays instant and a
worker imports only what its config needs.
"""
from __future__ import annotations

from dem.launcher import Launch, launch_section

__all__ = ["extensions", "SETUP", "config_from_mapping", "load_config", "build_hooks", "configure",
           "run_section", "Launch"]

SETUP = "validation.sections:configure"      # what dem's worker/ranks call (dem.hooks.build_section)


def extensions() -> dict:
    """The config tables owned by packages above dem: table name → (parser, hook class).

    A function, not a module constant, so that importing this module (the CLI, ``--help``)
    does not import coupling's numerics.
    """
    from coupling.hook import AirCoupling
    from coupling.params import AirParams

    return {"air": (AirParams, AirCoupling)}


def _parsers() -> dict:
    return {name: parser for name, (parser, _) in extensions().items()}


def config_from_mapping(data, load_extensions: bool = True, written=None):
    """A :class:`dem.config.SectionConfig` with every table granpipe knows (dem's + ``[air]``),
    the ``[air]`` column checked against the section (:func:`dem.deck.check_column_fits`;
    ``written``: table → the keys the user's file sets)."""
    from dem import config

    cfg = config.config_from_mapping(data, load_extensions=load_extensions,
                                     extension_parsers=_parsers())
    air = cfg.extension("air")
    if load_extensions and air is not None:
        from dem.deck import check_column_fits
        check_column_fits(cfg, "air", air, (written or {}).get("air", ()), "air column")
    return cfg


def load_config(path, load_extensions: bool = True):
    """Read a TOML run config (see examples/) with every table granpipe knows; refused before
    any run if ``[air]`` does not fit the section (bins, sampling, probe depths)."""
    from continuum.validate import load_toml

    data = load_toml(path, "CONFIG", "TOML file")
    written = {name: set(table) for name, table in data.items() if isinstance(table, dict)}
    return config_from_mapping(data, load_extensions=load_extensions, written=written)


def build_hooks(cfg) -> list:
    """The step hooks a config asks for: one per extension table, ``Hook(params, cfg)``."""
    hook_classes = {name: hook for name, (_, hook) in extensions().items()}
    return [hook_classes[name](params, cfg) for name, params in cfg.extensions]


def configure(cfg_mapping):
    """``setup`` of :func:`dem.hooks.build_section`: the config and its hooks, rebuilt where
    the run happens."""
    cfg = config_from_mapping(cfg_mapping)
    return cfg, build_hooks(cfg)


def run_section(cfg, run_dir, how: Launch = Launch(), *, cache_dir=None, use_cache: bool = True,
                extra_commands=(), hook_paths=(), progress=None) -> dict:
    """Run ``cfg`` (with its coupling) into ``run_dir`` as ``how`` says; return the summary.

    See :func:`dem.launcher.launch_section` for the parameters. Under MPI the coupling's
    compiled kernels are built here first, once, rather than raced by every rank.

    Raises
    ------
    dem.worker.EngineError
        LIGGGHTS failed, crashed or timed out.
    """
    if how.mode == "mpi" and cfg.extension("air") is not None:
        from coupling.native import ensure_built

        ensure_built()
    return launch_section(cfg, run_dir, how, setup=SETUP, hook_paths=hook_paths, cache_dir=cache_dir,
                          use_cache=use_cache, extra_commands=extra_commands, progress=progress)
