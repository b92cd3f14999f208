"""The fields file of a coupled run: ``fields.npz`` — the one reader (and writer) everyone uses.

A coupled run (coupling/) writes binned fields along the tube section in SPEC §3 convention:
z = 0 at the top of the section, z grows **downward**, downward grain velocity positive.

Contract (team notes, "coupling → validation")
----------------------------------------------
arrays
    ``time_s`` (nt,) simulated time, strictly increasing;
    ``z_m`` (nz,) bin centres, m, strictly increasing (downward from the top);
    ``particle_fraction`` (nt, nz), in [0, 1];
    ``grain_velocity_m_s`` (nt, nz), volume-weighted, downward positive;
    ``pressure_pa`` (nt, nz), absolute air pressure;
    ``air_flux_m_s`` (nt, nz + 1) superficial air flux at bin faces (optional);
    ``probe_z_m`` (nprobe,) pressure-probe heights (may be empty).
scalars
    ``outlet_open_time_s`` (NaN if never opened), ``bin_width_m``, ``p0_pa``,
    ``tube_radius_m``, ``grain_density_kg_m3``, ``section_length_m``,
    ``outlet_z_m`` (z of the top of the outlet cone).

If ``outlet_open_time_s`` is NaN in the file but ``summary.json`` has a finite
``outlet_open_time_s`` (dem/ writes it for every run), the summary's value is used.

Next to it a run directory may hold ``summary.json`` (run summary, merged by dem/ and
coupling/) and ``probes.csv``; both are loaded when present (``Fields.summary``,
``Fields.probes``) but are not required.

Writes are atomic: a temporary file in the same directory, then ``os.replace``.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from continuum.files import atomic_save_npz

__all__ = ["Fields", "FieldsError", "load_fields", "save_fields", "FIELDS_FILENAME",
           "REQUIRED_ARRAYS", "REQUIRED_SCALARS"]

FIELDS_FILENAME = "fields.npz"

# name -> required dimensionality (shapes are cross-checked in Fields.__post_init__).
REQUIRED_ARRAYS = {
    "time_s": 1,
    "z_m": 1,
    "particle_fraction": 2,
    "grain_velocity_m_s": 2,
    "pressure_pa": 2,
    "probe_z_m": 1,
}
OPTIONAL_ARRAYS = {"air_flux_m_s": 2}
REQUIRED_SCALARS = ("outlet_open_time_s", "bin_width_m", "p0_pa", "tube_radius_m",
                    "grain_density_kg_m3", "section_length_m", "outlet_z_m")


class FieldsError(ValueError):
    """A fields file (or a Fields object) that breaks the contract; the message says how."""


def _as_float_array(name: str, value: Any, ndim: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise FieldsError(f"field {name!r} is not numeric: {err}") from None
    if arr.ndim != ndim:
        raise FieldsError(f"field {name!r} must be {ndim}-D, got shape {arr.shape}")
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr


@dataclasses.dataclass(frozen=True)
class Fields:
    """Binned fields of one run, SPEC §3 convention (z down from the section top, v down > 0).

    Attributes
    ----------
    time_s : ndarray (nt,)
        Simulated time, s, strictly increasing.
    z_m : ndarray (nz,)
        Bin centres, m, measured downward from the top of the section, strictly increasing.
    particle_fraction : ndarray (nt, nz)
        Grain volume fraction c in each bin, in [0, 1].
    grain_velocity_m_s : ndarray (nt, nz)
        Volume-weighted grain velocity, m/s, downward positive.
    pressure_pa : ndarray (nt, nz)
        Absolute air pressure, Pa.
    probe_z_m : ndarray (nprobe,)
        Pressure-probe heights, m (same axis as ``z_m``).
    outlet_open_time_s : float
        Time the outlet was opened, s (NaN if never opened).
    bin_width_m, p0_pa, tube_radius_m, grain_density_kg_m3, section_length_m, outlet_z_m : float
        Bin width (m), ambient pressure (Pa), tube radius (m), grain density (kg/m³),
        section length (m), z of the top of the outlet cone (m).
    air_flux_m_s : ndarray (nt, nz + 1) or None
        Superficial air flux at bin faces, m/s, downward positive (optional).
    summary : dict
        Contents of ``summary.json`` when present, else empty.
    extra : dict of str -> ndarray
        Keys of the file beyond the contract (e.g. coupling's ``permeability_scale``,
        ``regime_number``, ``slice_z_m``), kept as read; written back by :func:`save_fields`.
    probes : dict of str -> ndarray
        Columns of ``probes.csv`` when present, else empty.
    source : str
        Where the fields were loaded from ("" when built in memory).
    """

    time_s: np.ndarray
    z_m: np.ndarray
    particle_fraction: np.ndarray
    grain_velocity_m_s: np.ndarray
    pressure_pa: np.ndarray
    probe_z_m: np.ndarray
    outlet_open_time_s: float
    bin_width_m: float
    p0_pa: float
    tube_radius_m: float
    grain_density_kg_m3: float
    section_length_m: float
    outlet_z_m: float
    air_flux_m_s: np.ndarray | None = None
    summary: dict = dataclasses.field(default_factory=dict)
    extra: dict = dataclasses.field(default_factory=dict)
    probes: dict = dataclasses.field(default_factory=dict)
    source: str = ""

    def __post_init__(self):
        where = f" (in {self.source})" if self.source else ""
        for name, ndim in REQUIRED_ARRAYS.items():
            object.__setattr__(self, name, _as_float_array(name, getattr(self, name), ndim))
        if self.air_flux_m_s is not None:
            object.__setattr__(self, "air_flux_m_s",
                               _as_float_array("air_flux_m_s", self.air_flux_m_s, 2))
        for name in REQUIRED_SCALARS:
            value = getattr(self, name)
            try:
                value = float(np.asarray(value, dtype=float).reshape(()))
            except (TypeError, ValueError):
                raise FieldsError(f"scalar {name!r} must be a single number, got {value!r}{where}")
            if name == "outlet_open_time_s":
                if math.isinf(value):
                    raise FieldsError(f"scalar {name!r} = {value!r} must be finite or NaN{where}")
            elif name == "outlet_z_m":
                if not math.isfinite(value):
                    raise FieldsError(f"scalar {name!r} = {value!r} must be finite{where}")
            elif not (math.isfinite(value) and value > 0.0):
                raise FieldsError(f"scalar {name!r} = {value!r} must be finite and > 0{where}")
            object.__setattr__(self, name, value)

        nt, nz = self.time_s.size, self.z_m.size
        if nt < 2 or nz < 3:
            raise FieldsError(f"need at least 2 time samples and 3 bins, got nt={nt}, nz={nz}"
                              f"{where}")
        for name in ("particle_fraction", "grain_velocity_m_s", "pressure_pa"):
            shape = getattr(self, name).shape
            if shape != (nt, nz):
                raise FieldsError(f"field {name!r} has shape {shape}, expected (nt, nz) = "
                                  f"({nt}, {nz}) from time_s and z_m{where}")
        if self.air_flux_m_s is not None and self.air_flux_m_s.shape != (nt, nz + 1):
            raise FieldsError(f"field 'air_flux_m_s' has shape {self.air_flux_m_s.shape}, "
                              f"expected (nt, nz + 1) = ({nt}, {nz + 1}){where}")
        if not np.all(np.isfinite(self.time_s)) or np.any(np.diff(self.time_s) <= 0):
            raise FieldsError(f"'time_s' must be finite and strictly increasing{where}")
        if not np.all(np.isfinite(self.z_m)) or np.any(np.diff(self.z_m) <= 0):
            raise FieldsError(f"'z_m' must be finite and strictly increasing (downward from the "
                              f"top){where}")
        c = self.particle_fraction
        if not np.all(np.isfinite(c)) or c.min() < 0.0 or c.max() > 1.0:
            raise FieldsError(f"'particle_fraction' must be finite and in [0, 1], got range "
                              f"[{np.nanmin(c):.4g}, {np.nanmax(c):.4g}]{where}")
        for name in ("grain_velocity_m_s", "pressure_pa"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise FieldsError(f"field {name!r} contains non-finite values{where}")
        if self.pressure_pa.min() <= 0.0:
            raise FieldsError(f"'pressure_pa' must be absolute (> 0), got minimum "
                              f"{self.pressure_pa.min():.4g} Pa{where}")
        if not np.all(np.isfinite(self.probe_z_m)):
            raise FieldsError(f"'probe_z_m' contains non-finite values{where}")
        spacing = np.diff(self.z_m)
        if not np.allclose(spacing, self.bin_width_m, rtol=1e-3, atol=0.0):
            raise FieldsError(f"bins must be uniform with spacing bin_width_m = "
                              f"{self.bin_width_m:.6g} m; z_m spacing ranges "
                              f"[{spacing.min():.6g}, {spacing.max():.6g}] m{where}")

    # ------------------------------------------------------------------ convenience
    @property
    def nt(self) -> int:
        """Number of time samples."""
        return int(self.time_s.size)

    @property
    def nz(self) -> int:
        """Number of bins."""
        return int(self.z_m.size)

    @property
    def sample_interval_s(self) -> float:
        """Median sampling interval, s."""
        return float(np.median(np.diff(self.time_s)))

    @property
    def opened(self) -> bool:
        """Whether the outlet was opened during the recorded interval."""
        return math.isfinite(self.outlet_open_time_s)

    def before_opening(self) -> np.ndarray:
        """Boolean mask (nt,) of the samples before the outlet opened (all False if it never
        did): the static, plugged record."""
        if not self.opened:
            return np.zeros(self.nt, dtype=bool)
        return self.time_s < self.outlet_open_time_s

    @property
    def outlet_close_time_s(self) -> float:
        """When the arch closed the outlet again (dem's blocked stage), s; NaN if it never did.

        Optional in the contract: coupling writes it in ``fields.npz`` (kept in ``extra``),
        dem in ``summary.json``."""
        value = self.extra.get("outlet_close_time_s")
        if value is None and isinstance(self.summary, dict):
            value = self.summary.get("outlet_close_time_s")
        try:
            return float(np.asarray(value, dtype=float).reshape(()))
        except (TypeError, ValueError):
            return math.nan

    def outlet_times_s(self) -> tuple:
        """(openings, closings) of the outlet, s, as arrays: every one of a run with dem's
        ``protocol.releases`` > 1 (from ``summary.json``), else the single opening and
        closing (each array empty when there was none)."""
        summary = self.summary if isinstance(self.summary, dict) else {}
        opens = summary.get("outlet_open_times_s")
        closes = summary.get("outlet_close_times_s")
        if opens is None:
            opens = [self.outlet_open_time_s] if self.opened else []
        if closes is None:
            closes = [self.outlet_close_time_s] if math.isfinite(self.outlet_close_time_s) else []
        return np.asarray(opens, dtype=float), np.asarray(closes, dtype=float)

    def tube_bins(self) -> np.ndarray:
        """Boolean mask (nz,) of bins in the cylindrical tube (centre above the outlet cone)."""
        return self.z_m < self.outlet_z_m

    def replace(self, **changes) -> "Fields":
        """A copy with some attributes replaced (validated again)."""
        return dataclasses.replace(self, **changes)


def _fields_path(run_dir) -> Path:
    path = Path(run_dir)
    return path if path.suffix == ".npz" else path / FIELDS_FILENAME


def _read_probes_csv(path: Path) -> dict:
    with open(path, newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if not header:
            return {}
        rows = [row for row in reader if row]
    out = {}
    for k, name in enumerate(header):
        try:
            # empty cells are missing values (pandas writes NaN as "")
            out[name] = np.array([float(row[k]) if row[k].strip() else math.nan
                                  for row in rows])
        except (ValueError, IndexError):
            raise FieldsError(f"probes.csv column {name!r} in {path} is not numeric") from None
    return out


def load_fields(run_dir) -> Fields:
    """Load and validate ``fields.npz`` of a run directory (or an explicit ``.npz`` path).

    Parameters
    ----------
    run_dir : str or Path
        A run directory containing ``fields.npz``, or the path of the ``.npz`` file itself.
        ``summary.json`` and ``probes.csv`` next to it are loaded when present.

    Returns
    -------
    Fields

    Raises
    ------
    FieldsError
        If the file is missing, a key is missing, or shapes/values break the contract; the
        message names the file and the offending key.
    """
    path = _fields_path(run_dir)
    if not path.is_file():
        raise FieldsError(f"no fields file at {path} (a coupled run writes {FIELDS_FILENAME} in "
                          f"its run directory)")
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as data:
            stored = {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as err:
        # empty, truncated or corrupt (np.load: EOFError on an empty file, BadZipFile on a
        # damaged archive, ValueError on a bad member)
        raise FieldsError(f"cannot read {path}: not a complete fields file "
                          f"({type(err).__name__}: {' '.join(str(err).split()) or 'empty'}); "
                          f"expected the {FIELDS_FILENAME} a coupled run writes") from None
    missing = [k for k in (*REQUIRED_ARRAYS, *REQUIRED_SCALARS) if k not in stored]
    if missing:
        raise FieldsError(f"{path} lacks required key(s) {', '.join(missing)}; present: "
                          f"{', '.join(sorted(stored))}")
    summary, probes = {}, {}
    summary_path = path.parent / "summary.json"
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text())
        except ValueError as err:         # not JSON, or not UTF-8
            raise FieldsError(f"{summary_path} is not valid JSON: {err}") from None
    probes_path = path.parent / "probes.csv"
    if probes_path.is_file():
        probes = _read_probes_csv(probes_path)
    kwargs = {k: stored[k] for k in (*REQUIRED_ARRAYS, *REQUIRED_SCALARS)}
    # A run whose fields file lacks the opening time (NaN) but whose summary has it (dem/
    # records it for every run): take the summary's, on the same simulated clock.
    opened = float(np.asarray(kwargs["outlet_open_time_s"]).reshape(()))
    from_summary = summary.get("outlet_open_time_s") if isinstance(summary, dict) else None
    if math.isnan(opened) and isinstance(from_summary, (int, float)) \
            and math.isfinite(from_summary):
        kwargs["outlet_open_time_s"] = float(from_summary)
    known = set(REQUIRED_ARRAYS) | set(REQUIRED_SCALARS) | set(OPTIONAL_ARRAYS)
    extra = {k: v for k, v in stored.items() if k not in known}
    return Fields(**kwargs, air_flux_m_s=stored.get("air_flux_m_s"), summary=summary,
                  extra=extra, probes=probes, source=str(path))


def save_fields(run_dir, fields: Fields) -> Path:
    """Write ``fields`` atomically to ``run_dir/fields.npz`` (or to an explicit ``.npz`` path).

    The contract's arrays and scalars plus ``extra`` are written (not ``summary``/``probes``,
    which have their own files). Returns the path written.
    """
    if not isinstance(fields, Fields):
        raise TypeError(f"save_fields needs a Fields object, got {type(fields).__name__}")
    path = _fields_path(run_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: getattr(fields, k) for k in REQUIRED_ARRAYS}
    arrays.update({k: np.float64(getattr(fields, k)) for k in REQUIRED_SCALARS})
    if fields.air_flux_m_s is not None:
        arrays["air_flux_m_s"] = fields.air_flux_m_s
    for key, value in fields.extra.items():
        arrays.setdefault(key, np.asarray(value))
    atomic_save_npz(path, **arrays)
    return path
