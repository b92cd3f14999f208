"""Lagrangian slabs of a run: ``slabs.npz`` — the reader, the writer and the slab fields.

At tagging time (the start of a plugged static stage) the beads in the tube are cut by depth
into ``ns`` slabs; each slab keeps its bead set for the rest of the run. A slab is a material
element, so its mean velocity is the material velocity and d v/dt the material acceleration
(SPEC §4.9–4.10) with no v ∂v/∂z term, and its particle fraction follows from the spacing of
the slab centroids with no binning noise and no frozen packing structure.

Contract (SPEC §3 convention: depth z DOWN from the section top, downward positive, SI)
---------------------------------------------------------------------------------------
arrays
    ``time_s`` (nt,) strictly increasing;
    ``slab_depth_m`` (nt, ns) volume-weighted centroid depth of each slab's beads, increasing
    with the slab index;
    ``slab_velocity_m_s`` (nt, ns) volume-weighted mean downward velocity;
    ``slab_air_force_n`` (nt, ns) total air force on the slab's beads, downward positive;
    ``slab_pressure_gradient_pa_m`` (nt, ns) ∂p/∂z of the air at the slab centroid;
    ``slab_count`` (nt, ns) integer, beads of the slab still in the tube;
    ``slab_mass_kg``, ``slab_volume_m3``, ``slab_reference_depth_m``,
    ``slab_reference_fraction`` (ns,) — mass, bead volume, depth at tagging and the binned c at
    that depth at tagging;
    ``outlet_pressure_pa`` (nt,) the imposed outlet pressure.
scalars
    ``outlet_open_time_s``, ``outlet_close_time_s`` (NaN if none), ``tag_time_s``, ``p0_pa``,
    ``tube_radius_m``, ``grain_density_kg_m3``, ``section_length_m`` (depth of the cone top),
    ``gravity_m_s2``.

A slab is valid at a sample only while its count equals its count at tagging (the first
sample): beads that enter the outlet cone leave it, and its centroid and mean velocity then
describe another set of beads.

Lagrangian deficit
------------------
With the centroid spacing H_k(t) = z_{k+1} − z_{k−1} (interior slabs) and H_ref,k its value
in a rest state, mass conservation of the slab gives c_k = c_ref,k H_ref,k/H_k, hence

    c_max − c_k = c_ref,k (1 − H_ref,k/H_k(t)),

each slab carrying its own static reference: c_ref,k is the slab's packing at rest (taken as
its static maximum), H_ref,k its own rest spacing. :func:`lagrangian_deficit` takes the rest
spacing from given reference times (per cycle: the rest state just before each release).

Writes are atomic (a temporary file beside the target, then ``os.replace``).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from continuum.files import atomic_save_npz

__all__ = ["Slabs", "SlabsError", "load_slabs", "save_slabs", "SLABS_FILENAME",
           "merge_slabs", "subsample_slabs", "lagrangian_deficit", "drive_m_s2"]

SLABS_FILENAME = "slabs.npz"

_TIME_ARRAYS = ("slab_depth_m", "slab_velocity_m_s", "slab_air_force_n",
                "slab_pressure_gradient_pa_m")
_SLAB_ARRAYS = ("slab_mass_kg", "slab_volume_m3", "slab_reference_depth_m",
                "slab_reference_fraction")
_SCALARS = ("outlet_open_time_s", "outlet_close_time_s", "tag_time_s", "p0_pa",
            "tube_radius_m", "grain_density_kg_m3", "section_length_m", "gravity_m_s2")
_NAN_OK = ("outlet_open_time_s", "outlet_close_time_s")
REQUIRED_KEYS = ("time_s", *_TIME_ARRAYS, "slab_count", *_SLAB_ARRAYS, "outlet_pressure_pa",
                 *_SCALARS)


class SlabsError(ValueError):
    """A slabs file (or Slabs object) that breaks the contract; the message says how."""


def _frozen(x, dtype=float):
    arr = np.ascontiguousarray(np.asarray(x, dtype=dtype))
    arr.setflags(write=False)
    return arr


@dataclasses.dataclass(frozen=True)
class Slabs:
    """Lagrangian slabs of one run (module docstring for the meaning and units of each field).

    Attributes
    ----------
    time_s : ndarray (nt,)
    depth_m, velocity_m_s, air_force_n, pressure_gradient_pa_m : ndarray (nt, ns)
        Centroid depth (m), mean downward velocity (m/s), air force (N, downward positive),
        ∂p/∂z at the centroid (Pa/m, z down).
    count : ndarray (nt, ns) int
        Beads of the slab still in the tube.
    mass_kg, volume_m3, reference_depth_m, reference_fraction : ndarray (ns,)
    outlet_pressure_pa : ndarray (nt,)
    outlet_open_time_s, outlet_close_time_s, tag_time_s, p0_pa, tube_radius_m,
    grain_density_kg_m3, section_length_m, gravity_m_s2 : float
    extra : dict
        Keys of the file beyond the contract (e.g. a synthetic run's truth), kept as read.
    source : str
        Where the slabs were loaded from ("" when built in memory).
    """

    time_s: np.ndarray
    depth_m: np.ndarray
    velocity_m_s: np.ndarray
    air_force_n: np.ndarray
    pressure_gradient_pa_m: np.ndarray
    count: np.ndarray
    mass_kg: np.ndarray
    volume_m3: np.ndarray
    reference_depth_m: np.ndarray
    reference_fraction: np.ndarray
    outlet_pressure_pa: np.ndarray
    outlet_open_time_s: float
    outlet_close_time_s: float
    tag_time_s: float
    p0_pa: float
    tube_radius_m: float
    grain_density_kg_m3: float
    section_length_m: float
    gravity_m_s2: float
    extra: dict = dataclasses.field(default_factory=dict)
    source: str = ""

    def __post_init__(self):
        where = f" in {self.source}" if self.source else ""
        t = _frozen(self.time_s)
        if t.ndim != 1 or t.size < 3:
            raise SlabsError(f"'time_s' must be 1-D with at least 3 samples, got shape "
                             f"{t.shape}{where}")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise SlabsError(f"'time_s' must be finite and strictly increasing{where}")
        object.__setattr__(self, "time_s", t)
        ns = None
        for name in ("depth_m", "velocity_m_s", "air_force_n", "pressure_gradient_pa_m", "count"):
            arr = _frozen(getattr(self, name), np.int64 if name == "count" else float)
            if arr.ndim != 2 or arr.shape[0] != t.size:
                raise SlabsError(f"'slab_{name}' has shape {arr.shape}, expected (nt, ns) with "
                                 f"nt = {t.size}{where}")
            ns = arr.shape[1] if ns is None else ns
            if arr.shape[1] != ns:
                raise SlabsError(f"'slab_{name}' has {arr.shape[1]} slabs, expected {ns}{where}")
            if name != "count" and not np.all(np.isfinite(arr)):
                raise SlabsError(f"'slab_{name}' contains non-finite values{where}")
            object.__setattr__(self, name, arr)
        if ns < 3:
            raise SlabsError(f"need at least 3 slabs, got {ns}{where}")
        for name in ("mass_kg", "volume_m3", "reference_depth_m", "reference_fraction"):
            arr = _frozen(getattr(self, name))
            if arr.shape != (ns,):
                raise SlabsError(f"'slab_{name}' has shape {arr.shape}, expected ({ns},){where}")
            if not np.all(np.isfinite(arr)):
                raise SlabsError(f"'slab_{name}' contains non-finite values{where}")
            object.__setattr__(self, name, arr)
        if np.any(self.mass_kg <= 0) or np.any(self.volume_m3 <= 0):
            raise SlabsError(f"slab masses and volumes must be > 0{where}")
        if np.any(self.reference_fraction <= 0) or np.any(self.reference_fraction >= 1):
            raise SlabsError(f"'slab_reference_fraction' must lie in (0, 1){where}")
        if np.any(np.diff(self.depth_m[0]) <= 0):
            raise SlabsError(f"slab centroids must deepen with the slab index at the first "
                             f"sample{where}")
        op = _frozen(self.outlet_pressure_pa)
        if op.shape != t.shape or not np.all(np.isfinite(op)):
            raise SlabsError(f"'outlet_pressure_pa' must be finite with shape {t.shape}, got "
                             f"{op.shape}{where}")
        object.__setattr__(self, "outlet_pressure_pa", op)
        for name in _SCALARS:
            value = getattr(self, name)
            try:
                value = float(np.asarray(value, dtype=float).reshape(()))
            except (TypeError, ValueError):
                raise SlabsError(f"scalar {name!r} must be a single number, got "
                                 f"{value!r}{where}") from None
            if name in _NAN_OK:
                if math.isinf(value):
                    raise SlabsError(f"scalar {name!r} = {value} must be finite or NaN{where}")
            elif name == "tag_time_s":
                if not math.isfinite(value):
                    raise SlabsError(f"scalar {name!r} = {value} must be finite{where}")
            elif not (math.isfinite(value) and value > 0):
                raise SlabsError(f"scalar {name!r} = {value} must be finite and > 0{where}")
            object.__setattr__(self, name, value)

    # ------------------------------------------------------------------ convenience
    @property
    def nt(self) -> int:
        return int(self.time_s.size)

    @property
    def ns(self) -> int:
        return int(self.depth_m.shape[1])

    @property
    def sample_interval_s(self) -> float:
        """Median sampling interval, s."""
        return float(np.median(np.diff(self.time_s)))

    def valid(self) -> np.ndarray:
        """(nt, ns) bool: the slab still holds every bead it had at tagging."""
        return self.count == self.count[0][None, :]

    def replace(self, **changes) -> "Slabs":
        """A copy with some attributes replaced (validated again)."""
        return dataclasses.replace(self, **changes)


def _path(run_dir) -> Path:
    path = Path(run_dir)
    return path if path.suffix == ".npz" else path / SLABS_FILENAME


def load_slabs(run_dir) -> Slabs:
    """Load and validate ``slabs.npz`` of a run directory (or an explicit ``.npz`` path).

    Raises
    ------
    SlabsError (a ValueError)
        If the file is missing, unreadable (corrupt or truncated), lacks a key, or breaks the
        contract; the message names the file.
    """
    path = _path(run_dir)
    if not path.is_file():
        raise SlabsError(f"no slabs file at {path} (a run with Lagrangian slabs writes "
                         f"{SLABS_FILENAME} in its run directory)")
    try:
        with np.load(path, allow_pickle=False) as data:
            stored = {key: data[key] for key in data.files}
    except Exception as err:         # zipfile.BadZipFile, EOFError, OSError, ValueError …
        raise SlabsError(f"cannot read {path} (corrupt or truncated?): "
                         f"{type(err).__name__}: {err}") from None
    missing = [k for k in REQUIRED_KEYS if k not in stored]
    if missing:
        raise SlabsError(f"{path} lacks required key(s) {', '.join(missing)}")
    kwargs = {k: stored[k] for k in ("time_s", "outlet_pressure_pa", *_SCALARS)}
    for k in (*_TIME_ARRAYS, "slab_count", *_SLAB_ARRAYS):
        kwargs[k[len("slab_"):]] = stored[k]
    extra = {k: v for k, v in stored.items() if k not in REQUIRED_KEYS}
    try:
        return Slabs(**kwargs, extra=extra, source=str(path))
    except SlabsError:
        raise
    except (TypeError, ValueError) as err:
        raise SlabsError(f"{path}: {err}") from None


def save_slabs(run_dir, slabs: Slabs) -> Path:
    """Write ``slabs`` atomically to ``run_dir/slabs.npz`` (or an explicit ``.npz`` path)."""
    if not isinstance(slabs, Slabs):
        raise TypeError(f"save_slabs needs a Slabs object, got {type(slabs).__name__}")
    path = _path(run_dir)
    arrays = {"time_s": slabs.time_s, "outlet_pressure_pa": slabs.outlet_pressure_pa}
    for k in (*_TIME_ARRAYS, "slab_count", *_SLAB_ARRAYS):
        arrays[k] = getattr(slabs, k[len("slab_"):])
    arrays.update({k: np.float64(getattr(slabs, k)) for k in _SCALARS})
    for key, value in slabs.extra.items():
        arrays.setdefault(key, np.asarray(value))
    atomic_save_npz(path, **arrays)
    return path


# ---------------------------------------------------------------------------- resampling
def subsample_slabs(slabs: Slabs, stride: int) -> Slabs:
    """Every ``stride``-th sample (as if the run had recorded less often)."""
    if stride < 1 or slabs.nt // stride < 3:
        raise SlabsError(f"stride {stride} leaves fewer than 3 of {slabs.nt} samples")
    s = slice(None, None, stride)
    return slabs.replace(time_s=slabs.time_s[s], depth_m=slabs.depth_m[s],
                         velocity_m_s=slabs.velocity_m_s[s], air_force_n=slabs.air_force_n[s],
                         pressure_gradient_pa_m=slabs.pressure_gradient_pa_m[s],
                         count=slabs.count[s], outlet_pressure_pa=slabs.outlet_pressure_pa[s])


def merge_slabs(slabs: Slabs, factor: int) -> Slabs:
    """Merge ``factor`` adjacent slabs into one (slab width × factor).

    Centroid and velocity are bead-volume weighted (exact for the merged bead set), forces
    add, the pressure gradient is volume weighted, the count adds (so the merged slab is valid
    only while all its parts are), the reference fraction is volume weighted.
    """
    n = (slabs.ns // factor) * factor
    if factor < 1 or n // factor < 3:
        raise SlabsError(f"merging by {factor} leaves fewer than 3 of {slabs.ns} slabs")
    w = slabs.volume_m3[:n].reshape(-1, factor)
    wsum = w.sum(axis=1)

    def wmean(x):
        return (x[:, :n].reshape(x.shape[0], -1, factor) * w[None]).sum(axis=2) / wsum[None]

    def total(x):
        return x[:, :n].reshape(x.shape[0], -1, factor).sum(axis=2)

    return slabs.replace(depth_m=wmean(slabs.depth_m), velocity_m_s=wmean(slabs.velocity_m_s),
                         air_force_n=total(slabs.air_force_n),
                         pressure_gradient_pa_m=wmean(slabs.pressure_gradient_pa_m),
                         count=total(slabs.count),
                         mass_kg=slabs.mass_kg[:n].reshape(-1, factor).sum(axis=1),
                         volume_m3=wsum,
                         reference_depth_m=(slabs.reference_depth_m[:n].reshape(-1, factor)
                                            * w).sum(axis=1) / wsum,
                         reference_fraction=(slabs.reference_fraction[:n].reshape(-1, factor)
                                             * w).sum(axis=1) / wsum)


# ---------------------------------------------------------------------------- fields
def centroid_spacing(depth_m: np.ndarray) -> np.ndarray:
    """H_k = z_{k+1} − z_{k−1}, (nt, ns), m; NaN for the two end slabs (no neighbour)."""
    h = np.full(depth_m.shape, np.nan)
    h[:, 1:-1] = depth_m[:, 2:] - depth_m[:, :-2]
    return h


def lagrangian_deficit(slabs: Slabs, depth_m: np.ndarray, reference_index: np.ndarray):
    """c_max − c of every slab, (nt, ns): c_ref,k (1 − H_ref,k / H_k(t)).

    Parameters
    ----------
    depth_m : ndarray (nt, ns)
        Centroid depths (possibly smoothed), m.
    reference_index : ndarray (nt,) int
        For each sample, the sample whose spacing is the rest reference H_ref (e.g. the last
        rest sample before the current release); negative → NaN deficit.
    """
    h = centroid_spacing(depth_m)
    idx = np.asarray(reference_index)
    ref = h[np.clip(idx, 0, None)]
    out = slabs.reference_fraction[None, :] * (1.0 - ref / h)
    out[idx < 0] = np.nan
    return out


def drive_m_s2(slabs: Slabs, particle_fraction=None, source: str = "force") -> np.ndarray:
    """g_eff = g − (1/(ρc)) ∂p/∂z, (nt, ns), m/s².

    ``source="force"`` uses the exact air force on the slab's beads, g + F_air/M (what a DEM
    knows and an experiment does not; it is −∂p/∂z per unit tube volume averaged over the
    slab); ``"gradient"`` uses the gradient at the centroid with ``particle_fraction`` (the
    slab's current c, (nt, ns)).
    """
    if source == "force":
        return slabs.gravity_m_s2 + slabs.air_force_n / slabs.mass_kg[None, :]
    if source == "gradient":
        c = slabs.reference_fraction[None, :] if particle_fraction is None else particle_fraction
        return slabs.gravity_m_s2 - slabs.pressure_gradient_pa_m / (slabs.grain_density_kg_m3 * c)
    raise SlabsError(f"drive source must be 'force' or 'gradient', got {source!r}")
