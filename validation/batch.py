"""Batch sweeps of DEM sections on Dask distributed: resumable, crash-proof, one results table.

A **sweep file** (TOML) names a base run configuration and the runs to make from it::

    [batch]                       # optional
    name = "aperture x cohesion"
    cache_dir = "packings"        # settled-packing cache, relative to --out (default)
    analyse = true                # J closure + fronts per run (needs fields.npz)
    timeout_s = 3600              # wall-time limit of one run (default: none)

    base = "section.toml"         # a dem config file, relative to the sweep file …
    # … or inline:  [base.geometry] aperture_m = 1.5e-3   (any dem config table, [air] too)

    [grid]                        # Cartesian product of dotted-key overrides
    "geometry.aperture_m" = [1.0e-3, 1.5e-3]
    "material.cohesion_bead_j_m3" = [0.0, 1.0e5]

    [[runs]]                      # and/or an explicit list, each applied to the base
    "geometry.aperture_m" = 2.0e-3
    "run.np" = 2                  # run options: the "run." keys (below)

The runs are the grid product (if any) followed by the ``[[runs]]`` entries. Dotted keys
``table.key`` override one key of one table of the dem config (``geometry``, ``material``,
``time``, ``protocol``, ``output``, ``air``). Keys under ``run.`` are options of the run, not
of the physics: ``run.np`` (MPI ranks, default 1: see :mod:`dem.mpirun`),
``run.extra_commands`` (LIGGGHTS commands issued after the deck's physics — experiments,
and the failure test), ``run.timeout_s``, ``run.checkpoint_interval_s`` (simulated seconds
between checkpoints, default 0.01; 0 = none), ``run.label`` (cosmetic). Only np and the extra commands
enter the run's identity: the others do not change the physics.

Identity of a run
-----------------
Every run's config is resolved and validated by dem/config.py *before anything runs* (a bad
value fails the whole batch at once, naming the run and key). The resolved mapping (all
defaults filled in) plus the physics-relevant run options (np, extra commands) is serialised
as canonical JSON and hashed (SHA-256); the run directory is ``run-<first 12 hex digits>``.
Two spellings of the same config therefore share one directory, and any change — including a
new default in dem/ — gives a new one.

Execution
---------
Each run is one Dask task (:func:`execute_run`) on a ``LocalCluster`` (processes, one thread
per worker, as many workers as cores) or on any scheduler given by address. The task runs
the section through the one launcher (:func:`validation.sections.run_section`) — in a fresh
child interpreter or, for ``run.np > 1``, under ``mpirun`` (:mod:`dem.mpirun`): a LIGGGHTS crash, ``exit(1)`` or
segfault kills that child only, and the task records the ``ERROR:`` line and log tail in the
run's ``status.json``. Nothing an engine does can fail another run. Runs are submitted
longest first (:func:`expected_cost`: beads × steps / ranks), so a long run never starts last
while the other workers idle; a task imports the analysis in a thread while its engine runs.

Files of a run directory written by this module (atomically, temp file + ``os.replace``):
``run.json`` (overrides, options, resolved config, hash), ``status.json`` (state
running/done/failed, attempts, error, log tail), ``progress.json`` (last progress record),
``result.json`` (the metrics of the results table + the SHA-256 of summary.json).

Resumability
------------
A run counts as **complete** only if its ``result.json`` parses, carries the run's config
hash, and the SHA-256 of the ``summary.json`` next to it matches the one recorded — a status
flag alone is never trusted. Rerunning the same command skips complete runs, skips runs whose
status is ``failed`` unless ``retry_failed``, and (re)computes everything else, including runs
that were cut off by a kill (their ``status.json`` still says ``running``; the per-run
``flock`` lock is free because its holder died). Nothing is ever deleted; a retried run
overwrites its own outputs only. If the run has a checkpoint (:mod:`dem.checkpoint`) it is
resumed from it instead of starting over.

Results table
-------------
``results.csv`` and ``results.parquet``: one row per run of the
sweep, with every swept key as a column, status, J and its confidence interval
(validation/closure.py), decompaction and blockage front speeds with intervals and the regime
number L·v_sound/D (validation/fronts.py, SPEC §7 — every short-section front speed is
labelled with its regime), the mean outlet superficial velocity q = F_m/(ρπR²) (SPEC §1) and
the settled packing fraction φ; and the section's continuum twin (validation/twin.py, a few
seconds per run, ``twin.html`` in each run directory): its J, and the medians over its cycles
of q̄, the front speeds and T_f at the top, with the number of quantities on which it and the
DEM disagree.
"""
from __future__ import annotations

import copy
import dataclasses
import datetime as _dt
import hashlib
import itertools
import json
import math
import os
import socket
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Mapping

from continuum.files import atomic_target
from continuum.validate import ParameterError, load_toml

__all__ = ["RunSpec", "Sweep", "load_sweep", "sweep_from_mapping", "execute_run", "run_batch",
           "run_is_complete", "reanalyse_run", "collect_results", "write_results", "BatchOutcome",
           "is_batch_dir", "MANIFEST", "RUN_OPTION_KEYS"]

MANIFEST = "batch.json"
STATUS = "status.json"
RESULT = "result.json"
RUN_INFO = "run.json"
PROGRESS = "progress.json"
LOCK = ".batch.lock"
RESULTS_CSV = "results.csv"
RESULTS_PARQUET = "results.parquet"

CONFIG_TABLES = ("material", "geometry", "time", "protocol", "output", "air")
RUN_OPTION_KEYS = ("np", "extra_commands", "timeout_s", "checkpoint_interval_s", "label")
BATCH_KEYS = ("name", "cache_dir", "analyse", "timeout_s")
HASH_LENGTH = 12


# ============================================================================ sweep file
def check_run_options(index: int, opts: Mapping) -> None:
    """The run options of run ``index`` (``run.np``, …), checked before anything uses them."""
    np_ = opts.get("np", 1)
    if not isinstance(np_, int) or isinstance(np_, bool):
        raise ParameterError(f"runs[{index}].run.np", np_, "an integer in [1, 1024]",
                             "is not an integer")
    if not 1 <= np_ <= 1024:
        raise ParameterError(f"runs[{index}].run.np", np_, "an integer in [1, 1024]")
    cmds = opts.get("extra_commands", ())
    if not isinstance(cmds, (list, tuple)) or not all(isinstance(c, str) for c in cmds):
        raise ParameterError(f"runs[{index}].run.extra_commands", cmds,
                             "a list of LIGGGHTS command strings")
    t = opts.get("timeout_s")
    if t is not None and not (isinstance(t, (int, float)) and t > 0):
        raise ParameterError(f"runs[{index}].run.timeout_s", t, "a positive number of seconds")
    c = opts.get("checkpoint_interval_s", 0.01)
    if not isinstance(c, (int, float)) or isinstance(c, bool) or c < 0:
        raise ParameterError(f"runs[{index}].run.checkpoint_interval_s", c,
                             "a number of simulated seconds >= 0 (0: no checkpoints)")


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: its overrides, run options and resolved config."""

    index: int
    overrides: tuple                 # ((dotted key, value), ...) as written in the sweep
    options: tuple                   # ((run option, value), ...)
    config: dict                     # resolved dem config mapping (validated)
    config_hash: str

    def __post_init__(self):
        check_run_options(self.index, dict(self.options))

    @property
    def dirname(self) -> str:
        return f"run-{self.config_hash}"
    @property
    def dirname(self) -> str:
        return f"run-{self.config_hash}"

    @property
    def np(self) -> int:
        return int(dict(self.options).get("np", 1))

    @property
    def extra_commands(self) -> tuple:
        return tuple(dict(self.options).get("extra_commands", ()))

    @property
    def label(self) -> str:
        opts = dict(self.options)
        if "label" in opts:
            return str(opts["label"])
        return ", ".join(f"{k}={v}" for k, v in self.overrides) or "base"

    def to_dict(self) -> dict:
        return {"index": self.index, "overrides": [list(kv) for kv in self.overrides],
                "options": dict(self.options), "config": self.config,
                "config_hash": self.config_hash, "dirname": self.dirname, "label": self.label}


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A parsed, validated sweep file."""

    name: str
    base: dict                       # base dem config mapping (unresolved)
    runs: tuple                      # RunSpec, ...
    swept_keys: tuple                # dotted keys that vary (grid keys first)
    cache_dir: str | None            # packing cache; relative paths are relative to --out
    analyse: bool = True
    timeout_s: float | None = None
    source: str | None = None        # path of the sweep file

    def to_dict(self) -> dict:
        return {"name": self.name, "base": self.base, "swept_keys": list(self.swept_keys),
                "cache_dir": self.cache_dir, "analyse": self.analyse, "timeout_s": self.timeout_s,
                "source": self.source, "runs": [r.to_dict() for r in self.runs]}


def _split_key(where: str, key: str):
    parts = key.split(".")
    if len(parts) != 2 or not all(parts):
        raise ParameterError(f"{where}.{key}", key, "a dotted key 'table.key' (e.g. geometry.aperture_m)")
    table, name = parts
    if table == "run":
        if name not in RUN_OPTION_KEYS:
            raise ParameterError(f"{where}.{key}", key, "a run option: " +
                                 ", ".join(f"run.{k}" for k in RUN_OPTION_KEYS))
    elif table not in CONFIG_TABLES:
        raise ParameterError(f"{where}.{key}", key, "a key of one of the tables " +
                             ", ".join(CONFIG_TABLES + ("run",)))
    return table, name


def _flatten_override_table(where: str, table: Mapping) -> list:
    """Accept both ``"geometry.aperture_m" = 1`` and ``[runs.geometry] aperture_m = 1``."""
    out = []
    for key, value in table.items():
        if isinstance(value, Mapping) and "." not in key:
            for sub, v in value.items():
                out.append((f"{key}.{sub}", v))
        else:
            out.append((key, value))
    for key, _ in out:
        _split_key(where, key)
    return out


def canonical_hash(config: Mapping, options: Mapping) -> str:
    """SHA-256 (first :data:`HASH_LENGTH` hex digits) of a resolved config + run options.

    Protocol keys added after runs were first hashed count only where they differ from the
    value that reproduces the earlier behaviour (:data:`dem.config.LEGACY_PROTOCOL`): an
    upgrade that adds a key leaves the finished runs of a batch finished."""
    from dem.config import without_legacy_defaults

    config = dict(config)
    if isinstance(config.get("protocol"), Mapping):
        config["protocol"] = without_legacy_defaults(config["protocol"])
    identity = {"config": config,
                "run": {"np": int(options.get("np", 1)),
                        "extra_commands": list(options.get("extra_commands", ()))}}
    blob = json.dumps(identity, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:HASH_LENGTH]


def _resolve(base: Mapping, overrides, where: str):
    """Apply overrides to a copy of base; validate through dem/config.py; → (config, options)."""
    from .sections import config_from_mapping

    mapping = copy.deepcopy(dict(base))
    options = {}
    for key, value in overrides:
        table, name = _split_key(where, key)
        if table == "run":
            options[name] = value
        else:
            mapping.setdefault(table, {})
            if not isinstance(mapping[table], dict):
                raise ParameterError(f"base.{table}", mapping[table], "a table")
            mapping[table][name] = value
    try:
        cfg = config_from_mapping(mapping)
    except ParameterError as err:
        raise ParameterError(f"{where}: {err.name}", err.value, err.allowed, err.problem) from None
    resolved = json.loads(json.dumps(cfg.to_mapping(), default=str))
    return resolved, options


MAX_RUNS = 10_000      # runs of one sweep unless --allow-large (each is a DEM run of minutes)


def sweep_from_mapping(data: Mapping[str, Any], base_dir: Path | None = None,
                       source: str | None = None, max_runs: int | None = None) -> Sweep:
    """Build a :class:`Sweep` from a parsed sweep TOML (module docstring); more than
    ``max_runs`` runs is a ParameterError, raised before any run is resolved."""
    base_dir = Path(base_dir or ".")
    for key in data:
        if key not in ("batch", "base", "grid", "runs"):
            raise ParameterError(key, "<top-level key>", "one of: batch, base, grid, runs")
    batch = dict(data.get("batch", {}))
    for key in batch:
        if key not in BATCH_KEYS:
            raise ParameterError(f"batch.{key}", batch[key], "one of: " + ", ".join(BATCH_KEYS))
    base = data.get("base", {})
    if isinstance(base, str):
        path = (base_dir / base) if not Path(base).is_absolute() else Path(base)
        base = load_toml(path, "base", "dem config TOML file")
    elif not isinstance(base, Mapping):
        raise ParameterError("base", base, "a config file path or a table of dem config tables")
    base = dict(base)

    grid = data.get("grid", {})
    if not isinstance(grid, Mapping):
        raise ParameterError("grid", grid, "a table of dotted keys → lists of values")
    grid_items = _flatten_override_table("grid", grid)
    for key, values in grid_items:
        if not isinstance(values, list) or not values:
            raise ParameterError(f"grid.{key}", values, "a non-empty list of values")
    listed = data.get("runs", [])
    if not isinstance(listed, list) or not all(isinstance(r, Mapping) for r in listed):
        raise ParameterError("runs", listed, "an array of tables ([[runs]])")

    n_runs = math.prod(len(v) for _, v in grid_items) if grid_items else 0
    n_runs += len(listed)
    if max_runs is not None and n_runs > max_runs:
        # counted before a single run is resolved: a 1e6-run grid is refused at once
        raise ParameterError("SWEEP", source or "<sweep>",
                             f"at most {max_runs} runs ([grid] sizes multiply; pass --allow-large "
                             "to run more)", f"has {n_runs} runs")
    combos = []
    if grid_items:
        keys = [k for k, _ in grid_items]
        for values in itertools.product(*[v for _, v in grid_items]):
            combos.append(list(zip(keys, values)))
    for i, entry in enumerate(listed):
        combos.append(_flatten_override_table(f"runs[{i}]", entry))
    if not combos:
        combos = [[]]            # the base alone

    runs, seen = [], {}
    for i, overrides in enumerate(combos):
        config, options = _resolve(base, overrides, f"run {i} ({', '.join(f'{k}={v!r}' for k, v in overrides) or 'base'})")
        if "timeout_s" not in options and batch.get("timeout_s") is not None:
            options["timeout_s"] = batch["timeout_s"]
        check_run_options(i, options)          # before the hash reads run.np
        spec = RunSpec(index=i, overrides=tuple((k, v) for k, v in overrides),
                       options=tuple(sorted(options.items())), config=config,
                       config_hash=canonical_hash(config, options))
        if spec.config_hash in seen:
            raise ParameterError(f"run {i}", dict(overrides),
                                 f"a config different from run {seen[spec.config_hash]} "
                                 f"(both resolve to {spec.dirname})")
        seen[spec.config_hash] = i
        runs.append(spec)

    swept = []
    for r in runs:
        for key, _ in r.overrides:
            if key not in swept and key != "run.label":
                swept.append(key)
    analyse = batch.get("analyse", True)
    if not isinstance(analyse, bool):
        raise ParameterError("batch.analyse", analyse, "true or false")
    return Sweep(name=str(batch.get("name", Path(source).stem if source else "batch")), base=base,
                 runs=tuple(runs), swept_keys=tuple(swept), cache_dir=batch.get("cache_dir"),
                 analyse=analyse, timeout_s=batch.get("timeout_s"), source=source)


def load_sweep(path, max_runs: int | None = None) -> Sweep:
    """Read and validate a sweep TOML file (every run's config is validated here)."""
    path = Path(path)
    data = load_toml(path, "SWEEP", "sweep TOML file")
    return sweep_from_mapping(data, base_dir=path.parent, source=str(path.resolve()),
                              max_runs=max_runs)


# ============================================================================ run-dir files
def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _write_json(path, data) -> None:
    from continuum.files import atomic_write_json
    atomic_write_json(path, data)


def _read_json(path):
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return None


def _sha256_file(path) -> str | None:
    try:
        with open(path, "rb") as fh:
            return hashlib.sha256(fh.read()).hexdigest()
    except OSError:
        return None


def run_is_complete(run_dir, config_hash: str) -> bool:
    """True iff result.json parses, names ``config_hash`` and matches summary.json's SHA-256
    (and summary.json parses). A status flag alone is never trusted."""
    run_dir = Path(run_dir)
    result = _read_json(run_dir / RESULT)
    if not isinstance(result, dict) or result.get("config_hash") != config_hash:
        return False
    if _read_json(run_dir / "summary.json") is None:
        return False
    return result.get("summary_sha256") == _sha256_file(run_dir / "summary.json")


def run_state(run_dir, config_hash: str) -> str:
    """"done" (verified complete), "failed", "interrupted" (running when cut off) or "new"."""
    if run_is_complete(run_dir, config_hash):
        return "done"
    status = _read_json(Path(run_dir) / STATUS)
    if not isinstance(status, dict):
        return "new"
    if status.get("state") == "failed":
        return "failed"
    if status.get("state") in ("running", "done"):
        return "interrupted"
    return "new"


# ============================================================================ analysis
def _finite(x):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return math.nan
    return x if math.isfinite(x) else math.nan


def analyse_run(run_dir) -> dict:
    """Metrics of one finished run for the results table (module docstring).

    q and φ come from summary.json (dem); J and front speeds from fields.npz
    (validation/closure.py, validation/fronts.py) when the run was coupled. Analysis failures
    (e.g. no flowing samples in a jammed run) are recorded as NaN + a note, not as run failures.
    """
    run_dir = Path(run_dir)
    summary = _read_json(run_dir / "summary.json") or {}
    outlet = summary.get("outlet", {}) or {}
    settled = summary.get("settled", {}) or {}
    air = summary.get("air", {}) or {}
    out = {"q_m_s": _finite(outlet.get("mean_q_m_s")),
           "packing_fraction": _finite(settled.get("packing_fraction")),
           "n_beads": settled.get("n_beads"),
           "apparent_mass_ratio": _finite(settled.get("apparent_mass_ratio")),
           "regime_number": _finite(air.get("regime_number_L_vsound_over_D")),
           "wall_time_s": _finite(summary.get("wall_time_s")),
           "notes": []}
    for key in ("j", "j_ci_lo", "j_ci_hi", "j_r2", "decompaction_speed_m_s", "decompaction_ci_lo_m_s",
                "decompaction_ci_hi_m_s", "blockage_speed_m_s", "blockage_ci_lo_m_s",
                "blockage_ci_hi_m_s", "mass_balance_blockage_speed_m_s"):
        out[key] = math.nan
    if not (run_dir / "fields.npz").exists():
        out["notes"].append("uncoupled run: no fields.npz, no J or fronts")
        return out
    from validation.analysis import fronts_and_closure

    try:
        # the one sequence (resampled onto the uniform grid, as the report); any closure
        # failure is recorded below, never raised
        found = fronts_and_closure(run_dir, closure_errors=(Exception,))
    except Exception as err:  # noqa: BLE001 — analysis of odd runs must not fail the batch
        out["notes"].append(f"fronts: {type(err).__name__}: {err}")
        return out
    fronts = found.fronts
    for kind in ("decompaction", "blockage"):
        fit = fronts.primary(kind)
        if fit is not None:
            lo, hi = fit.speed_ci_m_s
            out[f"{kind}_speed_m_s"] = _finite(fit.speed_m_s)
            out[f"{kind}_ci_lo_m_s"], out[f"{kind}_ci_hi_m_s"] = _finite(lo), _finite(hi)
        else:
            out["notes"].append(f"no {kind} front")
    if fronts.mass_balance:
        out["mass_balance_blockage_speed_m_s"] = _finite(fronts.mass_balance[0].median_m_s)
    closure, err = found.closure, found.closure_error
    if closure is not None:
        out["j"] = _finite(closure.j_closure)
        out["j_ci_lo"], out["j_ci_hi"] = (_finite(x) for x in closure.j_ci)
        out["j_r2"] = _finite(closure.r2)
    else:
        out["notes"].append(f"closure: {type(err).__name__}: {err}")
    out.update(_twin_metrics(run_dir, out["notes"]))
    return out


def reanalyse_run(run_dir) -> dict:
    """Recompute a complete run's metrics (and its twin.html) with the analysis installed now,
    without the engine. result.json keeps its hashes, so the run stays complete, and records
    when it was re-analysed. Returns the metrics."""
    run_dir = Path(run_dir)
    result = _read_json(run_dir / RESULT)
    if not isinstance(result, dict):
        raise ParameterError("RUN_DIR", str(run_dir), f"a complete run (with a readable {RESULT})")
    metrics = analyse_run(run_dir)
    _write_json(run_dir / RESULT, dict(result, metrics=metrics, reanalysed=_now()))
    return metrics


def _twin_metrics(run_dir: Path, notes: list) -> dict:
    """The section's continuum twin (a few seconds): ``twin.html`` in the run directory and
    the medians of its cycles for the results table; a failure is a note, never raised."""
    out = {k: math.nan for k in TWIN_METRICS}
    if not (run_dir / "config.toml").is_file():
        return out
    try:
        from validation.twin import compare_twin
        from validation.twin_report import TWIN_FILENAME, write_twin_report
        cmp_ = compare_twin(run_dir)
        write_twin_report(cmp_, run_dir / TWIN_FILENAME)
    except Exception as err:  # noqa: BLE001 — the twin of an odd run must not fail the batch
        notes.append(f"twin: {type(err).__name__}: {err}")
        return out
    by = {a["key"]: a for a in cmp_.attribution}
    out["twin_j"] = _finite(cmp_.twin.setup.j)
    for col, key in (("twin_q_m_s", "q_mean_m_s"),
                     ("twin_decompaction_speed_m_s", "decompaction_m_s"),
                     ("twin_blockage_speed_m_s", "blockage_m_s"),
                     ("twin_flow_time_top_s", "flow_time_top_s")):
        out[col] = _finite(by[key]["twin"]) if key in by else math.nan
    out["twin_disagreements"] = sum(1 for a in cmp_.attribution if a["agrees"] is False)
    return out


# ============================================================================ one run (Dask task)
class _RunLock:
    """Exclusive ``flock`` on the run directory, held while a process computes the run.

    Released by the kernel when the holder dies, so a killed batch never leaves a stale lock.
    """

    def __init__(self, run_dir: Path):
        self.path = run_dir / LOCK
        self.fh = None

    def __enter__(self):
        import fcntl
        self.fh = open(self.path, "a+")
        fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX)     # blocks while another process runs it
        return self

    def __exit__(self, *exc):
        import fcntl
        fcntl.flock(self.fh.fileno(), fcntl.LOCK_UN)
        self.fh.close()


class _ProgressFile:
    """Progress records of the engine → ``progress.json`` (throttled to one write per second)."""

    def __init__(self, run_dir: Path, min_interval_s: float = 1.0):
        self.path = run_dir / PROGRESS
        self.min_interval_s = min_interval_s
        self.last = 0.0

    def __call__(self, record: dict) -> None:
        now = time.monotonic()
        if now - self.last >= self.min_interval_s:
            self.last = now
            _write_json(self.path, dict(record, wall_clock=_now()))


def expected_cost(spec: RunSpec) -> float:
    """A run's expected wall time, up to a constant: beads × simulated steps (the settling's
    minimum included) / ranks. Orders a batch longest first, so the last runs to start are
    the short ones and no worker idles long at the end waiting for a long one."""
    from dem.deck import bead_count

    from .sections import config_from_mapping
    cfg = config_from_mapping(spec.config)
    p = cfg.protocol
    steps = (p.settle_min_s + p.after_settle_s) / cfg.timestep_s
    return bead_count(cfg) * steps / max(1, spec.np)


# A batch with MPI runs has one worker process whose threads run several tasks at once
# (_open_client); matplotlib is not thread-safe (two figures drawn at once fail in its
# mathtext parser), so the analyses of one process, and their imports, take turns. The
# engines run in child processes and do not wait on it.
_ANALYSIS_LOCK = threading.Lock()


def _import_analysis() -> None:
    """Import what :func:`analyse_run` needs (closure, fronts, the twin and its report: seconds
    in a fresh worker), in a thread while the engine runs in its child process."""
    try:
        with _ANALYSIS_LOCK:         # matplotlib builds its parsers on import
            from . import analysis, twin, twin_report  # noqa: F401
    except Exception:  # noqa: BLE001 — the analysis itself reports any real problem later
        pass


def _import_table() -> None:
    """Import pandas (:func:`collect_results`), in a thread while the batch runs."""
    try:
        import pandas  # noqa: F401
    except Exception:  # noqa: BLE001 — collect_results reports a real problem itself
        pass


def execute_run(spec: dict, out_dir: str, cache_dir: str | None, analyse: bool = True,
                retry_failed: bool = False) -> dict:
    """Compute one run of a batch (the Dask task). Never raises for engine failures.

    Parameters
    ----------
    spec : dict
        :meth:`RunSpec.to_dict`.
    out_dir : str
        Batch directory; the run goes to ``out_dir/spec["dirname"]``.
    cache_dir : str or None
        Settled-packing cache shared by the runs.
    analyse : bool
        Compute J and fronts into result.json.
    retry_failed : bool
        Recompute even if the run's status says failed.

    Returns
    -------
    dict
        ``{"dirname", "state": "done"|"failed"|"skipped-failed", "wall_s", "error"}``.
    """
    from dem.worker import EngineError

    from .sections import config_from_mapping

    run_dir = Path(out_dir) / spec["dirname"]
    run_dir.mkdir(parents=True, exist_ok=True)
    h = spec["config_hash"]
    with _RunLock(run_dir):
        # Re-check under the lock: another process may have finished it meanwhile.
        state = run_state(run_dir, h)
        if state == "done":
            return {"dirname": spec["dirname"], "state": "done", "wall_s": 0.0, "skipped": True}
        previous = _read_json(run_dir / STATUS) or {}
        if state == "failed" and not retry_failed:
            return {"dirname": spec["dirname"], "state": "failed", "wall_s": 0.0, "skipped": True,
                    "error": previous.get("error")}
        attempts = list(previous.get("attempts", []))
        if previous.get("state"):
            attempts.append({k: previous.get(k) for k in ("state", "started", "finished", "error",
                                                          "host", "pid")})
        _write_json(run_dir / RUN_INFO, spec)
        opts = spec.get("options", {})
        status = {"state": "running", "config_hash": h, "started": _now(), "started_epoch_s": time.time(),
                  "host": socket.gethostname(),
                  "pid": os.getpid(), "np": int(opts.get("np", 1)), "attempts": attempts,
                  "label": spec.get("label")}
        _write_json(run_dir / STATUS, status)
        t0 = time.perf_counter()
        if analyse:
            # the worker waits on the engine's child process: import the analysis meanwhile
            threading.Thread(target=_import_analysis, name="granpipe-import-analysis",
                             daemon=True).start()
        cfg = config_from_mapping(spec["config"])
        progress = _ProgressFile(run_dir)
        try:
            from dem.checkpoint import DEFAULT_INTERVAL_S, has_checkpoint
            from .sections import Launch, run_section
            resume = has_checkpoint(run_dir)
            every = float(opts.get("checkpoint_interval_s", DEFAULT_INTERVAL_S))
            if resume and every == 0:
                every = DEFAULT_INTERVAL_S
            status["resumed_from_checkpoint"] = bool(resume)
            _write_json(run_dir / STATUS, status)
            how = Launch(np=int(opts.get("np", 1)), checkpoint_every_s=every or None, resume=resume,
                         timeout_s=opts.get("timeout_s"))
            # an MPI run's rank 0 writes its own progress.json
            run_section(cfg, run_dir, how, cache_dir=cache_dir,
                        extra_commands=tuple(opts.get("extra_commands", ())),
                        progress=None if how.mode == "mpi" else progress)
        except (EngineError, ParameterError, Exception) as err:  # noqa: BLE001 — record, never raise
            status.update({"state": "failed", "finished": _now(), "finished_epoch_s": time.time(),
                           "wall_s": time.perf_counter() - t0,
                           "error_type": type(err).__name__,
                           "error": str(err).splitlines()[0] if str(err) else type(err).__name__,
                           "error_line": getattr(err, "error_line", None),
                           "exitcode": getattr(err, "exitcode", None),
                           "log_tail": getattr(err, "log_tail", "") or "",
                           "detail": str(err)[-8000:]})
            _write_json(run_dir / STATUS, status)
            return {"dirname": spec["dirname"], "state": "failed", "wall_s": status["wall_s"],
                    "error": status["error_line"] or status["error"]}
        wall = time.perf_counter() - t0
        with _ANALYSIS_LOCK:
            metrics = analyse_run(run_dir) if analyse else {}
        _write_json(run_dir / RESULT, {"config_hash": h, "summary_sha256": _sha256_file(run_dir / "summary.json"),
                                       "metrics": metrics, "batch_wall_s": wall, "finished": _now()})
        status.update({"state": "done", "finished": _now(), "finished_epoch_s": time.time(),
                       "wall_s": wall})
        _write_json(run_dir / STATUS, status)
        return {"dirname": spec["dirname"], "state": "done", "wall_s": wall}


# ============================================================================ the batch
@dataclasses.dataclass(frozen=True)
class BatchOutcome:
    out_dir: str
    n_runs: int
    n_done: int
    n_failed: int
    n_skipped: int                   # verified complete before this invocation
    wall_s: float
    results_csv: str
    results_parquet: str | None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def is_batch_dir(path) -> bool:
    """A directory made by :func:`run_batch` (has the manifest)."""
    return (Path(path) / MANIFEST).is_file()


def _fmt_s(s: float) -> str:
    if not math.isfinite(s):
        return "--"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class _Display:
    """One status line on stderr: done/failed/running/pending and ETA."""

    def __init__(self, stream, n_total: int, n_skipped: int):
        self.stream = stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self.n_total = n_total
        self.n_skipped = n_skipped
        self.t0 = time.monotonic()
        self.last_line = ""
        self.last_print = 0.0

    def update(self, done, failed, running, pending, n_workers, force=False, detail="",
               run_walls=(), running_elapsed=()):
        elapsed = time.monotonic() - self.t0
        remaining = running + pending
        # mean wall time of the runs finished in this invocation: the running ones need what is
        # left of it, the pending ones queue over the workers in waves
        eta = math.nan
        if run_walls:
            mean = sum(run_walls) / len(run_walls)
            left = max([max(0.0, mean - e) for e in running_elapsed] or [0.0])
            eta = left + math.ceil(pending / max(1, n_workers)) * mean
        line = (f"granpipe batch: {done}/{self.n_total} done, {failed} failed, {running} running, "
                f"{pending} pending | elapsed {_fmt_s(elapsed)}, ETA {_fmt_s(eta) if remaining else '0m00s'}"
                + (f" | {detail}" if detail else ""))
        now = time.monotonic()
        if line == self.last_line and not force:
            return
        if not self.tty and not force and now - self.last_print < 5.0 and \
                line.split("|")[0] == self.last_line.split("|")[0]:
            return
        self.last_line, self.last_print = line, now
        if self.tty:
            self.stream.write("\r\033[K" + line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self):
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _open_client(scheduler: str | None, workers: int | None, core_slots: bool = False):
    """A client on ``scheduler``, or on a LocalCluster sized to the machine.

    ``core_slots`` (a batch with MPI runs): one worker process with one thread per core that
    advertises the Dask resource ``cores`` = number of cores, so a run on N ranks, submitted
    with ``resources={"cores": N}``, takes N of them and serial runs take one each — the
    machine is never oversubscribed. (Each run's engine is still its own process, so a crash
    stays that run's.) Without MPI runs: one single-threaded worker process per core.
    """
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    n = int(workers or os.cpu_count() or 1)
    if core_slots:
        cluster = LocalCluster(n_workers=1, threads_per_worker=n, processes=True,
                               resources={"cores": n}, dashboard_address=None, silence_logs=40)
    else:
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=40)
    return Client(cluster), cluster


# Long by design: one scheduler loop (submit, collect, display, retry) over the shared futures.
def run_batch(sweep: Sweep, out_dir, *, scheduler: str | None = None, workers: int | None = None,
              retry_failed: bool = False, stream=None, client=None,
              reanalyse: bool = False) -> BatchOutcome:
    """Run (or resume) every run of ``sweep`` into ``out_dir`` on Dask; write the results table.

    Parameters
    ----------
    sweep : Sweep
    out_dir : path
    scheduler : str or None
        Address of a running Dask scheduler (``tcp://host:8786``); None → a LocalCluster.
    workers : int or None
        LocalCluster workers (default: number of cores). Ignored with ``scheduler``. With
        MPI runs (``run.np`` > 1) in the batch, every run asks for ``np`` units of the Dask
        resource ``cores`` (:func:`_open_client`); workers of an external scheduler must then
        advertise it (``dask worker ADDRESS --resources cores=N``).
    retry_failed : bool
        Recompute runs whose status is ``failed``.
    stream : file or None
        Progress display (default stderr).
    client : distributed.Client or None
        Use this client instead of creating one.
    reanalyse : bool
        Recompute the metrics (result.json) and twin.html of the runs already complete with the
        analysis installed now (:func:`reanalyse_run`), without the engine.
    """
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ParameterError("--workers", workers, "an integer >= 1")
    stream = stream if stream is not None else sys.stderr
    t0 = time.perf_counter()
    t_start_epoch = time.time() - 1.0
    out_dir = Path(out_dir).resolve()
    from continuum.validate import require_output_dir
    own_client = False
    if scheduler and client is None:
        # reached before anything is written: a bad address leaves nothing behind
        client, own_client = connect_scheduler(scheduler), True
    try:
        require_output_dir("--out", out_dir)
        with BatchLock(out_dir):
            return _run_batch_locked(sweep, out_dir, scheduler, workers, retry_failed, stream,
                                     client, t0, t_start_epoch, reanalyse)
    finally:
        if own_client:
            client.close()


SCHEDULER_TIMEOUT_S = 10.0      # an unreachable scheduler is reported after this


def connect_scheduler(address: str, timeout_s: float = SCHEDULER_TIMEOUT_S):
    """A Client on the Dask scheduler at ``address``; ParameterError naming ``--scheduler``
    if the address is malformed or nothing answers within ``timeout_s``."""
    from distributed import Client

    allowed = "the address of a running Dask scheduler, e.g. tcp://host:8786"
    try:
        return Client(address, timeout=f"{timeout_s}s")
    except ValueError as err:
        raise ParameterError("--scheduler", address, allowed,
                             f"is not an address ({' '.join(str(err).split())})") from None
    except (OSError, TimeoutError) as err:
        raise ParameterError("--scheduler", address, allowed,
                             f"cannot be reached within {timeout_s:g} s "
                             f"({type(err).__name__})") from None


class BatchLock:
    """Exclusive, non-blocking ``flock`` on ``OUT/batch.lock`` for one ``granpipe batch``:
    a second batch on the same directory is refused (ParameterError naming ``--out`` and the
    holder's pid) instead of racing the first. The kernel releases it when the holder dies,
    so a killed batch never leaves a stale lock."""

    NAME = "batch.lock"

    def __init__(self, out_dir: Path):
        self.path = Path(out_dir) / self.NAME
        self.fh = None

    def __enter__(self):
        import fcntl
        self.fh = open(self.path, "a+")
        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.fh.seek(0)
            holder = self.fh.read().strip() or "another process"
            self.fh.close()
            raise ParameterError("--out", str(self.path.parent),
                                 "a batch directory no other granpipe batch is running in",
                                 f"is in use by granpipe batch {holder}") from None
        self.fh.seek(0)
        self.fh.truncate()
        self.fh.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
        self.fh.flush()
        return self

    def __exit__(self, *exc):
        import fcntl
        fcntl.flock(self.fh.fileno(), fcntl.LOCK_UN)
        self.fh.close()


def _run_batch_locked(sweep, out_dir, scheduler, workers, retry_failed, stream, client, t0,
                      t_start_epoch, reanalyse=False) -> BatchOutcome:
    cache_dir = Path(sweep.cache_dir) if sweep.cache_dir else Path("packings")
    if not cache_dir.is_absolute():
        cache_dir = out_dir / cache_dir

    states = {r.dirname: run_state(out_dir / r.dirname, r.config_hash) for r in sweep.runs}
    skipped_done = [r for r in sweep.runs if states[r.dirname] == "done"]
    skipped_failed = [r for r in sweep.runs if states[r.dirname] == "failed" and not retry_failed]
    todo = [r for r in sweep.runs if r not in skipped_done and r not in skipped_failed]
    display = _Display(stream, len(sweep.runs), len(skipped_done) + len(skipped_failed))
    if skipped_done or skipped_failed:
        stream.write(f"granpipe batch: {len(skipped_done)} run(s) already complete (verified), "
                     f"{len(skipped_failed)} failed run(s) skipped"
                     f"{' (use --retry-failed)' if skipped_failed else ''}\n")
    if reanalyse and sweep.analyse:
        for k, r in enumerate(skipped_done, 1):
            stream.write(f"granpipe batch: re-analysing {r.dirname} ({r.label}), "
                         f"{k}/{len(skipped_done)}\n")
            reanalyse_run(out_dir / r.dirname)
    done, failed = len(skipped_done), len(skipped_failed)
    mpi = any(r.np > 1 for r in todo)
    if mpi and scheduler is None and client is None:
        n_cores = int(workers or os.cpu_count() or 1)
        widest = max(todo, key=lambda r: r.np)
        if widest.np > n_cores:
            raise ParameterError(f"runs[{widest.index}].run.np", widest.np,
                                 f"at most the {n_cores} cores of this LocalCluster")
    # written once every check has passed (a refused batch leaves no batch.json)
    _write_json(out_dir / MANIFEST, dict(sweep.to_dict(), written=_now()))
    if todo:
        own = client is None
        cluster = None
        if own:
            client, cluster = _open_client(scheduler, workers, core_slots=mpi)
        try:
            from distributed import as_completed
            n_workers = max(1, len(client.scheduler_info().get("workers", {})))
            futures = {}
            # longest first (expected_cost): Dask starts the highest priority first
            order = sorted(todo, key=expected_cost, reverse=True)
            for rank, r in enumerate(order):
                fut = client.submit(execute_run, r.to_dict(), str(out_dir), str(cache_dir),
                                    sweep.analyse, retry_failed,
                                    # unique per submission: a scheduler must never hand back an
                                    # older batch's result for the same run
                                    key=f"granpipe-run-{r.config_hash}-{uuid.uuid4().hex[:8]}",
                                    pure=False, resources={"cores": r.np} if mpi else None,
                                    priority=len(order) - rank)
                futures[fut] = r
            pending = set(futures)
            # the results table's pandas, imported while the runs go rather than after them
            threading.Thread(target=_import_table, name="granpipe-import-pandas", daemon=True).start()
            run_walls, first_seen = [], {}
            ac = as_completed(list(futures))
            display.update(done, failed, 0, len(pending), n_workers, force=True)
            while pending:
                batch_done = ac.next_batch(block=False) if ac.has_ready() else []
                for fut in batch_done:
                    pending.discard(fut)
                    r = futures[fut]
                    try:
                        res = fut.result()
                        state = res.get("state")
                        if state == "done" and not res.get("skipped"):
                            run_walls.append(float(res.get("wall_s", 0.0)))
                    except Exception as err:  # noqa: BLE001 — a lost worker fails that run only
                        state = "failed"
                        _record_task_failure(out_dir / r.dirname, r, err)
                    if state == "done":
                        done += 1
                    else:
                        failed += 1
                        stream.write(("\n" if display.tty else "") + f"granpipe batch: run {r.dirname} "
                                     f"({r.label}) FAILED: {_short_error(out_dir / r.dirname)}\n")
                running, detail, running_dirs = 0, [], set()
                for f in pending:
                    run_dir = out_dir / futures[f].dirname
                    st = _read_json(run_dir / STATUS) or {}
                    # running in this invocation (a killed earlier attempt also says "running")
                    if st.get("state") == "running" and st.get("started_epoch_s", 0) >= t_start_epoch:
                        running += 1
                        running_dirs.add(futures[f].dirname)
                        rec = _read_json(run_dir / PROGRESS) or {}
                        if "stage" in rec and len(detail) < 4:
                            detail.append(f"{rec['stage']} {1e3 * _finite(rec.get('time_s')):.0f} ms")
                now = time.monotonic()
                running_elapsed = [now - first_seen.setdefault(futures[f].dirname, now) for f in pending
                                   if futures[f].dirname in running_dirs]
                display.update(done, failed, running, len(pending) - running, n_workers,
                               detail=", ".join(detail), run_walls=run_walls,
                               running_elapsed=running_elapsed)
                if pending and not batch_done:
                    time.sleep(0.5)
        finally:
            if own:
                client.close()
                if cluster is not None:
                    cluster.close()
    display.update(done, failed, 0, 0, 1, force=True)
    display.close()
    table = collect_results(out_dir)
    csv_path, pq_path = write_results(table, out_dir)
    return BatchOutcome(out_dir=str(out_dir), n_runs=len(sweep.runs), n_done=done, n_failed=failed,
                        n_skipped=len(skipped_done), wall_s=time.perf_counter() - t0,
                        results_csv=str(csv_path), results_parquet=str(pq_path) if pq_path else None)


def _record_task_failure(run_dir: Path, spec: RunSpec, err: BaseException) -> None:
    """The task itself died (lost worker, cancelled): record it in the run's status."""
    if run_is_complete(run_dir, spec.config_hash):
        return
    run_dir.mkdir(parents=True, exist_ok=True)
    status = _read_json(run_dir / STATUS) or {}
    status.update({"state": "failed", "config_hash": spec.config_hash, "finished": _now(),
                   "error_type": type(err).__name__,
                   "error": f"Dask task failed: {type(err).__name__}: {err}"})
    _write_json(run_dir / STATUS, status)


def _short_error(run_dir: Path) -> str:
    s = _read_json(run_dir / STATUS) or {}
    return str(s.get("error_line") or s.get("error") or "unknown error")


# ============================================================================ results table
# the continuum twin beside each section (validation/twin.py): medians over its cycles
TWIN_METRICS = ("twin_j", "twin_q_m_s", "twin_decompaction_speed_m_s", "twin_blockage_speed_m_s",
                "twin_flow_time_top_s", "twin_disagreements")
TABLE_METRICS = ("j", "j_ci_lo", "j_ci_hi", "j_r2", "decompaction_speed_m_s", "decompaction_ci_lo_m_s",
                 "decompaction_ci_hi_m_s", "blockage_speed_m_s", "blockage_ci_lo_m_s",
                 "blockage_ci_hi_m_s", "mass_balance_blockage_speed_m_s", "regime_number",
                 "q_m_s", "packing_fraction", "apparent_mass_ratio", "n_beads", "wall_time_s",
                 *TWIN_METRICS)


def _cell(value):
    if isinstance(value, (list, tuple, dict)):
        return json.dumps(value)
    return value


def collect_results(out_dir):
    """The batch results table (pandas DataFrame), one row per run of the manifest."""
    import pandas as pd

    out_dir = Path(out_dir)
    manifest = _read_json(out_dir / MANIFEST)
    if not isinstance(manifest, dict):
        raise ParameterError("DIR", str(out_dir), f"a batch directory (with a readable {MANIFEST})")
    swept = manifest.get("swept_keys", [])
    rows = []
    for run in manifest.get("runs", []):
        run_dir = out_dir / run["dirname"]
        overrides = dict((k, v) for k, v in run.get("overrides", []))
        row = {"run": run["dirname"], "label": run.get("label"), "config_hash": run["config_hash"]}
        for key in swept:
            value = overrides.get(key)
            if value is None:        # not overridden in this run: the resolved/base value
                table, name = key.split(".", 1)
                value = (run.get("options", {}).get(name, 1 if name == "np" else None) if table == "run"
                         else run.get("config", {}).get(table, {}).get(name))
            row[key] = _cell(value)
        state = run_state(run_dir, run["config_hash"])
        status = _read_json(run_dir / STATUS) or {}
        row["status"] = {"done": "done", "failed": "failed", "interrupted": "incomplete",
                         "new": "not run"}[state]
        metrics = (_read_json(run_dir / RESULT) or {}).get("metrics", {}) if state == "done" else {}
        for key in TABLE_METRICS:
            row[key] = metrics.get(key, math.nan)
            if row[key] is None:
                row[key] = math.nan
        row["notes"] = "; ".join(metrics.get("notes", []))
        row["error"] = status.get("error_line") or status.get("error") if state == "failed" else ""
        rows.append(row)
    return pd.DataFrame(rows)


def write_results(table, out_dir):
    """Write results.csv and results.parquet (pyarrow, a declared dependency), atomically."""
    from dem.output import atomic_write_text

    out_dir = Path(out_dir)
    csv_path = atomic_write_text(out_dir / RESULTS_CSV, table.to_csv(index=False, float_format="%.9g"))
    pq_path = out_dir / RESULTS_PARQUET
    frame = table.copy()
    for col in frame.columns:        # mixed object columns (e.g. lists as JSON) → strings
        if frame[col].dtype == object:
            frame[col] = frame[col].map(lambda v: v if v is None or isinstance(v, str) else json.dumps(v)
                                        if isinstance(v, (list, dict)) else str(v))
    with atomic_target(pq_path, ".parquet") as tmp:
        frame.to_parquet(tmp, index=False)
    return csv_path, pq_path
