"""The continuum twin of a DEM section, and the cycle-by-cycle comparison.

The lab-frame model (continuum/tube.py) is set up as the section's own twin and run on the
DEM's clock; both records are then read with the same analysis (validation/fronts.py,
validation/cycles.py), cycle by cycle.

The twin's parameters (:func:`twin_setup`), each from the run directory
----------------------------------------------------------------------------
- length: the DEM's cylindrical section, top to the top of the cone (``outlet_z_m``);
- the cone as the orifice: when the DEM's air column runs through the cone to the aperture
  (``column_bottom = "aperture"``, ``aperture_z_m`` > ``outlet_z_m`` in fields.npz), where the
  forcing acts, the twin's orifice length ℓ_o is the cone's height h and its open area
  fraction δ/(2R): a cone from R to δ/2 over h has the Darcy resistance ∫dz/A = h R/(δ/2) per
  unit tube section, which is ℓ_o/area with those values. So the forcing's drained profile
  (how much of δp_out the column and the cone each carry) is the DEM's, and the air law's
  g_eff acts on the grains in the cone over h. Without that column the tube model's orifice
  defaults (ℓ_o = δ, area (δ/2R)²) stay;
- cells: ``CELLS_PER_BIN`` cells per bin of the DEM (its bin width, at most L/8), the record
  averaged back onto those bins, so both records are read at the same resolution;
- outlet: the air law of continuum/tube.py at the DEM's aperture δ (``[geometry] aperture_m``),
  its Beverloo q_B unless ``outlet_flux_m_s`` is given;
- the arch: each of the DEM's blocked stages (``protocol.blocked_s``, from a closing of the
  outlet to the next opening) holds the twin's outlet too (``outlet_held_s``): no grain
  leaves while air crosses the orifice, as through the DEM's frozen arch beads;
- forcing: the ``[air]`` outlet forcing (waveform, amplitude, offset, period, duty, phase,
  table) on top of its ``bottom_pressure_pa``, ``top_pressure_pa`` as the hopper's pressure,
  the DEM's p₀, γ, bead diameter, viscosity (a closed end is refused: the twin's are open);
- permeability: the DEM's model (Carman–Kozeny or fixed K) times its ``permeability_scale``;
- c_max: the DEM's static packing, the median particle fraction of its bed bins before the
  outlet opened (validation/fronts.py ``bed_bins``);
- J: the release-phase fit on the Lagrangian slabs (``granpipe closure``'s
  ``release_closure``) unless given; on a run with several releases the arch-blocked ones
  alone (``rests="arch"``: the J the README gives for the intermittent flow); the Eulerian
  fit if the run has no slabs;
- top: the tube model's hopper (a static packing at c_max and p₀ above the section), i.e. the
  section is a piece of a longer column. The DEM's top is a free surface at p₀: it sinks by
  ∫q dt / c over the run, which the twin does not follow.
The twin starts from the DEM's state at the opening as the tube model holds it: a static
column at c_max and p₀.

What is compared per cycle (:func:`cycle_measures`, the same code on both records)
----------------------------------------------------------------------------------
Cycles are :func:`validation.cycles.forced_cycle_table`'s (one per forcing period for a square
wave, start and stop at 10 % of the flowing amplitude); cycle k of the twin is compared with
cycle k of the DEM. Per cycle: the decompaction and blockage front speeds with their
intervals, T_f over the upper and the lower quarter of the bins, the mean outlet flow rate q̄
over the cycle (start to next start), the peak grain speed (median over the bed bins of each
bin's peak), the peak deficit c_max − c (bed mean), the blockage speed the grain mass balance gives
from those two (SPEC §4.8, v⁺ c⁺/(c_max − c⁺)), and at the probe nearest mid-column the
range of δp and its flow part: δp minus the drained response to the forcing, i.e. the twin's
column held static (J = 0, no grain through the outlet) under the same forcing
(:func:`static_response`; with the orifice's resistance in series the drained profile is
not δp_out·z/L, and the step response lags by ≈ L²/(π²D)). The DEM's flow part is taken from
the same reference, so a difference in the drained response itself (the DEM's cone against
the twin's orifice law) shows up in it. Samples where the static response is still stepping
(a square wave's edges, ≈ L²/(π²D)) are left out of the flow part.

Attribution (:func:`attribute`)
-------------------------------
The twin is rerun with one term changed at a time (J × 2 and J / 2; the outlet's q_B set to
the DEM's peak outlet rate; K × 0.01; the cell size halved), all on the same clock. A
quantity that moves with J is set by the closure's J term; one that follows q_B by the outlet
law; one that moves with K by air diffusion; one that moves with the cell size is not
converged in the twin. The DEM's fronts are compared with that and with its regime number
L·v_sound/D (SPEC §7: ≪ 10, the air drains across the section faster than a wave crosses it,
so a DEM front slower than the air's diffusion across the column runs at the grain
skeleton's speed, which the twin does not have; a DEM column that starts within
``STEP_TRANSIT_FACTOR`` L²/D along its length is released at zero deficit by the forcing's
pressure step, which the J term, zero at c = c_max, cannot do). A DEM blockage front at the
speed its own mass balance gives is a compaction shock (SPEC §4.8).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Mapping

import numpy as np

from continuum import relations as rel
from continuum.fields import Fields, load_fields
from continuum.forcing import OUTLET_FORCINGS
from continuum.tube import TubeParams, run_tube
from continuum.validate import ParameterError, load_toml, require_range

from .closure import resample_uniform
from .cycles import CycleRow, cycle_rule, forced_cycle_table
from .fronts import FrontRule, bed_bins, detect_fronts

__all__ = ["TwinSetup", "CycleMeasures", "TwinRun", "TwinComparison", "twin_setup",
           "run_twin", "cycle_measures", "compare_twin", "attribute", "FORCING_KEYS",
           "VARIANTS"]

# the [air] keys of the outlet forcing, the same names in TubeParams
FORCING_KEYS = ("outlet_forcing", "outlet_amplitude_pa", "outlet_offset_pa", "outlet_period_s",
                "outlet_duty", "outlet_phase", "outlet_table_time_s", "outlet_table_pressure_pa")

# One term of the twin changed at a time (module docstring): name → (label, what it tests).
VARIANTS = {
    "J_x2": ("J × 2", "closure"),
    "J_half": ("J / 2", "closure"),
    "qB_dem": ("q_B = the DEM's peak outlet rate", "outlet"),
    "K_x0.01": ("K × 0.01", "air"),
    "dz_half": ("cell size / 2", "mesh"),
}

# The twin runs this many cells per bin of its record (the DEM's bin width): on one cell per
# bin its q̄ and δp move by 20–40 % when the cells are halved, on four they settle (measured on
# the 4 mm forced section; its fronts, pulled fronts of the local closure, keep moving, as
# continuum/tube.py says).
CELLS_PER_BIN = 4
# a twin and a DEM value agree when their ratio is within this factor (or the twin's value is
# inside the DEM's 95 % interval, for the front speeds)
AGREEMENT_FACTOR = 1.3
# samples where the static column's response changes by more than this fraction of its range
# per sample, and TRANSIENT_GUARD samples either side, are left out of the flow part of δp
TRANSIENT_FRACTION = 0.02
TRANSIENT_GUARD = 2
# a DEM column "starts at once" when its decompaction front crosses the air column within this
# many pressure-diffusion times L²/D (module docstring)
STEP_TRANSIT_FACTOR = 10.0
# the outlet rate is averaged over this long before its stop after an injection is read
OUTLET_SMOOTHING_S = 5e-4
# ... and it has stopped when below this fraction of its peak in the cycle (the DEM's cone
# keeps creeping at 10–20 % of its peak under injection)
OUTLET_STOP_FRACTION = 0.25
# a variant "moves" a quantity when it changes it by more than this fraction
SENSITIVITY = 0.15


@dataclasses.dataclass(frozen=True)
class TwinSetup:
    """The twin's parameters and where each came from."""

    params: TubeParams
    j: float
    j_source: str
    c_max_source: str
    column_length_m: float
    outlet_open_time_s: float
    duration_s: float
    sample_interval_s: float
    regime_number: float
    permeability_model: str
    cells_per_bin: int = 1

    @property
    def n_bins(self) -> int:
        """Bins of the twin's record (each the mean of ``cells_per_bin`` cells)."""
        return self.params.n_cells // self.cells_per_bin

    def as_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["params"] = self.params.to_dict()
        return out


def run_config(run_dir) -> dict:
    """The resolved config (``config.toml``) of a run directory."""
    return load_toml(Path(run_dir) / "config.toml", "RUN_DIR", "run directory with config.toml")


def _air_table(config: Mapping, fields: Fields) -> dict:
    air = config.get("air") if isinstance(config, Mapping) else None
    if not isinstance(air, Mapping):
        try:
            air = fields.summary["air"]["params"]
        except (KeyError, TypeError):
            air = None
    if not isinstance(air, Mapping):
        raise ParameterError("RUN_DIR", fields.source or "fields",
                             "a coupled run (config.toml with an [air] table)")
    return dict(air)


def static_c_max(fields: Fields) -> float:
    """The DEM's static packing: median c of the bed bins before the outlet opened."""
    bins = bed_bins(fields)
    before = fields.time_s < fields.outlet_open_time_s
    if bins.size == 0 or not before.any():
        raise ParameterError("RUN_DIR", fields.source, "a run with a plugged stage before the "
                             "outlet opens (its static packing is the twin's c_max)")
    return float(np.median(fields.particle_fraction[before][:, bins]))


def arch_windows(opens, closes) -> tuple:
    """The DEM's arch-held stages as the twin's ``outlet_held_s``: from each closing of the
    outlet to the next opening (for ever after the last closing), s since the first opening."""
    opens = np.asarray(opens, dtype=float)
    closes = np.asarray(closes, dtype=float)
    if opens.size == 0:
        return ()
    t0 = float(opens[0])
    return tuple((float(c) - t0, float(opens[k + 1]) - t0 if k + 1 < opens.size else math.inf)
                 for k, c in enumerate(closes))


def twin_setup(fields: Fields, config: Mapping, J: float, j_source: str = "given", *,
               outlet_flux_m_s: float | None = None, cells_per_bin: int | None = None,
               **changes) -> TwinSetup:
    """The twin of the section whose ``fields`` and resolved ``config`` are given.

    Parameters
    ----------
    fields : Fields
        The DEM's fields (``load_fields``).
    config : mapping
        The run's resolved config (``config.toml``).
    J : float
        The closure's J for the twin.
    outlet_flux_m_s : float, optional
        q_B of the outlet law (default: Beverloo's at the aperture).
    cells_per_bin : int, optional
        Cells of the twin per bin of its record (default ``CELLS_PER_BIN``).
    changes
        Any other :class:`continuum.tube.TubeParams` field, overriding the mirror.
    """
    require_range("J", J, 0.0, 1e5)
    if not fields.opened:
        raise ParameterError("RUN_DIR", fields.source, "a run whose outlet opened")
    air = _air_table(config, fields)
    geometry = config.get("geometry", {}) if isinstance(config, Mapping) else {}
    aperture = geometry.get("aperture_m")
    if aperture is None:
        raise ParameterError("RUN_DIR", fields.source, "config.toml with [geometry] aperture_m")
    bottom = fields.extra.get("aperture_z_m")
    bottom = float(np.asarray(bottom).reshape(())) if bottom is not None else fields.outlet_z_m
    length = float(fields.outlet_z_m)
    orifice = {}
    if bottom > length + 1e-9:        # the air column reaches the aperture through the cone
        orifice = {"outlet_pressure_length_m": bottom - length,
                   "outlet_area_fraction": min(1.0, float(aperture) /
                                               (2.0 * fields.tube_radius_m))}
    c_max = static_c_max(fields)
    held = arch_windows(*fields.outlet_times_s())
    k = CELLS_PER_BIN if cells_per_bin is None else int(cells_per_bin)
    require_range("cells_per_bin", k, 1, 64)
    n_bins = max(8, int(round(length / fields.bin_width_m)))
    forcing = {k: air[k] for k in FORCING_KEYS if k in air and air[k] is not None}
    forcing.setdefault("outlet_forcing", "none")
    if forcing["outlet_forcing"] not in OUTLET_FORCINGS:
        raise ParameterError("air.outlet_forcing", forcing["outlet_forcing"], OUTLET_FORCINGS)
    for key in ("outlet_table_time_s", "outlet_table_pressure_pa"):
        if key in forcing:
            forcing[key] = tuple(float(x) for x in forcing[key])
    if air.get("bottom_boundary", "open") != "open" or air.get("top_boundary", "open") != "open":
        raise ParameterError("RUN_DIR", fields.source or "fields", "a run whose air column is "
                             "open at both ends (the twin's hopper and outlet are)")
    p0 = float(air.get("p0_pa", fields.p0_pa))
    bottom_p = air.get("bottom_pressure_pa")
    if bottom_p is not None and float(bottom_p) != p0:
        # a constant outlet pressure: the forcing's offset, or a constant table without one
        shift = float(bottom_p) - p0
        if forcing["outlet_forcing"] == "none":
            forcing = {"outlet_forcing": "table", "outlet_table_time_s": (0.0, 1.0),
                       "outlet_table_pressure_pa": (shift, shift)}
        else:
            forcing["outlet_offset_pa"] = float(forcing.get("outlet_offset_pa", 0.0)) + shift
    top_p = air.get("top_pressure_pa")
    model = str(air.get("permeability", "carman_kozeny"))
    fixed = air.get("permeability_m2") if model == "fixed" else None
    kwargs = dict(
        tube_length_m=length, tube_radius_m=fields.tube_radius_m,
        cell_size_m=length / (n_bins * k), mobility_prefactor=float(J),
        c_max=c_max, permeability_m2=None if fixed is None else float(fixed),
        permeability_scale=float(air.get("permeability_scale", 1.0)),
        grain_density_kg_m3=fields.grain_density_kg_m3,
        grain_diameter_m=float(air.get("grain_diameter_m", rel.GRAIN_DIAMETER_M)),
        gamma=float(air.get("gamma", rel.GAMMA_AIR)), p0_pa=p0,
        air_viscosity_pa_s=float(air.get("viscosity_pa_s", rel.AIR_VISCOSITY_PA_S)),
        outlet_aperture_m=float(aperture), outlet_law="air",
        hopper_pressure_pa=None if top_p is None else float(top_p),
        outlet_flux_max_m_s=outlet_flux_m_s, outlet_held_s=held, **orifice, **forcing)
    kwargs.update(changes)
    params = TubeParams(**kwargs)
    regime = fields.extra.get("regime_number")
    if regime is not None:
        regime = float(np.asarray(regime).reshape(()))
    else:
        K = float(params.permeability_at(c_max))
        regime = float(rel.regime_number(length, c_max, K, p0))
    return TwinSetup(params=params, j=float(J), j_source=j_source,
                     c_max_source="median c of the DEM's bed bins before opening",
                     column_length_m=bottom, outlet_open_time_s=fields.outlet_open_time_s,
                     duration_s=float(fields.time_s[-1] - fields.outlet_open_time_s),
                     sample_interval_s=fields.sample_interval_s, regime_number=regime,
                     permeability_model=model, cells_per_bin=k)


def run_twin(setup: TwinSetup, fields: Fields | None = None, n_before: int = 20):
    """Run the twin; return (TubeResult, Fields on the DEM's clock).

    The Fields hold the twin's cells as bins (z down from the section top), ``n_before``
    static samples before the opening (the fronts' noise reference), the opening at the
    DEM's time, the forcing in ``summary["air"]["params"]`` (so validation/cycles.py reads
    the twin's cycles as the DEM's) and the outlet rate in ``probes["q_m_s"]``.
    """
    p = setup.params
    res = run_tube(p, setup.duration_s, frame_interval_s=setup.sample_interval_s)
    dt = setup.sample_interval_s
    t0 = setup.outlet_open_time_s
    nb = int(n_before)
    time = np.concatenate([t0 - dt * np.arange(nb, 0, -1), t0 + res.time_s])

    k = setup.cells_per_bin
    n_bins = p.n_cells // k

    def pad(a):          # the static samples before the opening; cells averaged into bins
        a = a[:, :n_bins * k].reshape(a.shape[0], n_bins, k).mean(axis=2)
        return np.concatenate([np.repeat(a[:1], nb, axis=0), a], axis=0)

    probe_z = fields.probe_z_m if fields is not None else np.array([0.5 * p.tube_length_m])
    q_out = np.concatenate([np.zeros(nb), res.q_outlet_m_s])
    q_out[nb] = 0.0
    params = {k: getattr(p, k) for k in FORCING_KEYS}
    summary = {"air": {"params": params}, "outlet": {},
               "twin": {"n_steps": res.n_steps, "wall_time_s": res.wall_time_s}}
    width = p.dz_m * k
    twin = Fields(time_s=time, z_m=(np.arange(n_bins) + 0.5) * width,
                  particle_fraction=pad(res.particle_fraction),
                  grain_velocity_m_s=pad(res.grain_velocity_m_s),
                  pressure_pa=pad(res.pressure_pa), probe_z_m=probe_z,
                  outlet_open_time_s=t0, bin_width_m=width, p0_pa=p.p0_pa,
                  tube_radius_m=p.tube_radius_m, grain_density_kg_m3=p.grain_density_kg_m3,
                  section_length_m=p.tube_length_m, outlet_z_m=p.tube_length_m,
                  summary=summary, probes={"time_s": time, "q_m_s": q_out},
                  extra={"aperture_z_m": np.float64(p.tube_length_m)}, source="")
    return res, twin


@dataclasses.dataclass(frozen=True)
class CycleMeasures:
    """One cycle's quantities (module docstring); SI units, NaN where not measurable."""

    cycle: int
    start_s: float
    period_s: float
    flow_time_top_s: float
    flow_time_bottom_s: float
    decompaction_m_s: float
    decompaction_ci_m_s: tuple
    blockage_m_s: float
    blockage_ci_m_s: tuple
    q_mean_m_s: float
    v_peak_m_s: float
    deficit_peak: float
    dp_min_pa: float
    dp_max_pa: float
    dp_flow_min_pa: float
    mass_balance_m_s: float = math.nan
    outlet_stop_s: float = math.nan       # injection onset → outlet q below 25 % of its peak

    def as_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["decompaction_ci_m_s"] = list(self.decompaction_ci_m_s)
        out["blockage_ci_m_s"] = list(self.blockage_ci_m_s)
        return out


def _outlet_rate(fields: Fields) -> tuple[np.ndarray, np.ndarray]:
    """(time, outlet q) of a record: probes.csv's ``q_m_s`` (DEM) or the twin's."""
    t = fields.probes.get("time_s")
    q = fields.probes.get("q_m_s")
    if t is None or q is None or len(t) != len(q) or len(t) < 2:
        return np.zeros(0), np.zeros(0)
    ok = np.isfinite(q)
    return np.asarray(t)[ok], np.asarray(q)[ok]


def _injection_onsets(fields: Fields) -> np.ndarray:
    """Times (s, the record's clock) where a square forcing switches to injection."""
    try:
        params = fields.summary["air"]["params"]
    except (KeyError, TypeError):
        return np.zeros(0)
    if params.get("outlet_forcing") != "square" or not fields.opened:
        return np.zeros(0)
    period, phase = float(params["outlet_period_s"]), float(params.get("outlet_phase", 0.0))
    span = fields.time_s[-1] - fields.outlet_open_time_s
    k = np.arange(0, int(span / period) + 3)
    tau = (k - phase) * period
    return fields.outlet_open_time_s + tau[(tau > 0) & (tau < span)]


def _outlet_stop(tq, q, in_window, injections, t0, t1) -> float:
    """From the cycle's injection onset to the outlet rate falling below
    ``OUTLET_STOP_FRACTION`` of its peak in the cycle, s (NaN without an injection or a stop in
    the window)."""
    inj = injections[(injections > t0) & (injections < t1)]
    if inj.size == 0 or not in_window.any():
        return math.nan
    peak = float(np.max(q[in_window]))
    after = np.flatnonzero(in_window & (tq >= inj[0]) & (q < OUTLET_STOP_FRACTION * peak))
    return float(tq[after[0]] - inj[0]) if after.size and peak > 0 else math.nan


def _mass_balance(v_peak: float, deficit: float, c_static: float) -> float:
    """|v_bf| = v⁺ c⁺/(c_max − c⁺) (SPEC §4.8) from a cycle's peak speed and peak deficit."""
    if not (deficit > 0 and math.isfinite(v_peak)):
        return math.nan
    return float(rel.blockage_front_speed(v_peak, c_static - deficit, c_static))


def probe_depth(fields: Fields) -> float:
    """The pressure probe nearest mid-column (the middle of the bed if there is none)."""
    bins = bed_bins(fields)
    mid = 0.5 * (fields.z_m[bins[0]] + fields.z_m[bins[-1]]) if bins.size else \
        0.5 * fields.section_length_m
    if fields.probe_z_m.size:
        return float(fields.probe_z_m[np.argmin(np.abs(fields.probe_z_m - mid))])
    return float(mid)


def cycle_measures(fields: Fields, dp_static=None, rule: FrontRule | None = None,
                   z_probe: float | None = None) -> tuple[list[CycleMeasures], list[CycleRow]]:
    """Per-cycle quantities of a record (module docstring).

    ``dp_static(t)``: the static column's δp at the probe at times t (s, the record's clock,
    vectorised; :func:`static_response`), subtracted to give the flow part of δp (None: the
    flow part is δp itself); ``z_probe`` the probe depth (default :func:`probe_depth`).
    """
    rule = rule or cycle_rule(fields.summary)
    fronts = detect_fronts(fields, rule)
    rows = forced_cycle_table(fields, fronts)
    bins = fronts.bins
    z_probe = probe_depth(fields) if z_probe is None else z_probe
    dp = np.array([np.interp(z_probe, fields.z_m, row) for row in fields.pressure_pa]) \
        - fields.p0_pa
    dp_flow = dp.copy()
    if dp_static is not None:
        ref = dp_static(fields.time_s)
        dp_flow -= ref
        # the few samples where the drained response itself is still stepping (a square
        # wave's edges) are left out: there a shift of a fraction of a sample between the two
        # clocks, not the flow, sets the difference
        step = np.abs(np.gradient(ref))
        moving = step > TRANSIENT_FRACTION * max(float(np.ptp(ref)), 1e-9)
        moving = np.convolve(moving, np.ones(2 * TRANSIENT_GUARD + 1), mode="same") > 0
        dp_flow[moving] = np.nan
    before = fields.time_s < fields.outlet_open_time_s
    c_ref = np.median(fields.particle_fraction[before][:, bins], axis=0) if before.any() \
        else fields.particle_fraction[:, bins].max(axis=0)
    deficit = np.mean(c_ref[None, :] - fields.particle_fraction[:, bins], axis=1)
    tq, q = _outlet_rate(fields)
    if tq.size > 1:        # the DEM counts beads through the aperture: a 0.5 ms mean
        n = max(1, int(round(OUTLET_SMOOTHING_S / float(np.median(np.diff(tq))))))
        q_smooth = np.convolve(q, np.ones(n) / n, mode="same") if q.size > n else q
    else:
        q_smooth = q
    injections = _injection_onsets(fields)
    out = []
    for i, r in enumerate(rows):
        t1 = rows[i + 1].start_s if i + 1 < len(rows) else fields.time_s[-1]
        w = (fields.time_s >= r.start_s) & (fields.time_s < t1)
        wq = (tq >= r.start_s) & (tq < t1)
        if not w.any():
            continue
        v = fields.grain_velocity_m_s[w][:, bins]
        out.append(CycleMeasures(
            cycle=r.cycle, start_s=r.start_s, period_s=r.period_s,
            flow_time_top_s=r.flow_time_top_s, flow_time_bottom_s=r.flow_time_bottom_s,
            decompaction_m_s=r.decompaction_m_s, decompaction_ci_m_s=r.decompaction_ci_m_s,
            blockage_m_s=r.blockage_m_s, blockage_ci_m_s=r.blockage_ci_m_s,
            q_mean_m_s=float(np.mean(q[wq])) if wq.any() else math.nan,
            v_peak_m_s=float(np.median(v.max(axis=0))),
            deficit_peak=float(deficit[w].max()),
            dp_min_pa=float(dp[w].min()), dp_max_pa=float(dp[w].max()),
            dp_flow_min_pa=float(np.nanmin(dp_flow[w])) if np.isfinite(dp_flow[w]).any()
            else math.nan,
            mass_balance_m_s=_mass_balance(float(np.median(v.max(axis=0))),
                                           float(deficit[w].max()), float(np.median(c_ref))),
            outlet_stop_s=_outlet_stop(tq, q_smooth, wq, injections, r.start_s, t1)))
    return out, rows


@dataclasses.dataclass(frozen=True)
class TwinRun:
    """One run of the twin (the base or a variant) and its cycles."""

    name: str
    label: str
    setup: TwinSetup
    fields: Fields
    cycles: list
    q_run_mean_m_s: float
    wall_time_s: float


@dataclasses.dataclass(frozen=True)
class TwinComparison:
    """The DEM's cycles, the twin's, the variants' and the attribution lines."""

    run_dir: str
    dem_fields: Fields
    dem_cycles: list
    dem_q_run_mean_m_s: float
    dem_q_peak_m_s: float
    z_probe_m: float
    static_dp_max_pa: float           # the static twin's largest δp at the probe (held column)
    twin: TwinRun
    variants: dict
    attribution: list

    def pairs(self):
        """(DEM cycle, twin cycle or None) for every DEM cycle, matched by cycle number."""
        by = {c.cycle: c for c in self.twin.cycles}
        return [(d, by.get(d.cycle)) for d in self.dem_cycles]

    def as_dict(self) -> dict:
        return {"run_dir": self.run_dir, "setup": self.twin.setup.as_dict(),
                "regime_number": self.twin.setup.regime_number,
                "probe_z_m": self.z_probe_m, "static_dp_max_pa": self.static_dp_max_pa,
                "dem": {"q_run_mean_m_s": self.dem_q_run_mean_m_s,
                        "q_peak_m_s": self.dem_q_peak_m_s,
                        "cycles": [c.as_dict() for c in self.dem_cycles]},
                "twin": {"q_run_mean_m_s": self.twin.q_run_mean_m_s,
                         "wall_time_s": self.twin.wall_time_s,
                         "cycles": [c.as_dict() for c in self.twin.cycles]},
                "variants": {k: {"label": v.label, "q_run_mean_m_s": v.q_run_mean_m_s,
                                 "cycles": [c.as_dict() for c in v.cycles]}
                             for k, v in self.variants.items()},
                "attribution": self.attribution}


def _mean_rate(fields: Fields) -> float:
    t, q = _outlet_rate(fields)
    after = t >= fields.outlet_open_time_s
    return float(np.mean(q[after])) if after.any() else math.nan


def static_response(setup: TwinSetup, z_probe: float):
    """δp at depth ``z_probe`` of the twin's column held static (J = 0, no grain through the
    outlet) under the same forcing, as a function of time on the DEM's clock: the drained
    response the flow part of δp is measured from (module docstring)."""
    still = dataclasses.replace(setup, params=setup.params.replace(
        mobility_prefactor=0.0, outlet_flux_max_m_s=0.0))
    _, f = run_twin(still)
    dp = np.array([np.interp(z_probe, f.z_m, row) for row in f.pressure_pa]) - f.p0_pa
    return lambda t: np.interp(t, f.time_s, dp)


def _twin_run(name, label, setup, dem, dp_static=None) -> TwinRun:
    """Run one twin and read its cycles; its own static response unless ``dp_static``."""
    res, tf = run_twin(setup, dem)
    if dp_static is None:
        dp_static = static_response(setup, probe_depth(dem))
    cycles, _ = cycle_measures(tf, dp_static, z_probe=probe_depth(dem))
    return TwinRun(name=name, label=label, setup=setup, fields=tf, cycles=cycles,
                   q_run_mean_m_s=_mean_rate(tf), wall_time_s=res.wall_time_s)


def usable_release_j(result) -> bool:
    """Whether a release-phase fit (``SlabClosureResult``) gives the twin its J: finite, > 0."""
    return math.isfinite(result.j_closure) and result.j_closure > 0


def release_j_source(which: str, result) -> str:
    """How the twin names a J from the release phases ``which`` of the slabs."""
    return (f"{which} of the slabs: J = {result.j_closure:.4g} "
            f"[{result.j_ci[0]:.4g}, {result.j_ci[1]:.4g}]")


def dem_j(run_dir) -> tuple[float, str]:
    """J for the twin from the run itself: the release-phase fit on the slabs, else the
    Eulerian fit (validation/closure.py); ParameterError when neither gives one."""
    from .closure import extract_closure, run_release_settings, slab_closure
    from .slabs import SlabsError, load_slabs
    run_dir = Path(run_dir)
    reason = "no slabs.npz"
    if (run_dir / "slabs.npz").exists():
        try:
            slabs = load_slabs(run_dir)
            settings, which = run_release_settings(slabs)
            r = slab_closure(slabs, settings, keep_samples=False)
            if usable_release_j(r):
                return float(r.j_closure), release_j_source(which, r)
            reason = f"slab fit gave J = {r.j_closure:.4g}"
        except (ParameterError, SlabsError, ValueError) as err:
            reason = str(err)
    try:
        fields = resample_uniform(load_fields(run_dir))
        cl = extract_closure(fields)
        if math.isfinite(cl.j_closure) and cl.j_closure > 0:
            return float(cl.j_closure), (f"Eulerian fit on the bins ({reason}): J = "
                                         f"{cl.j_closure:.4g} [{cl.j_ci[0]:.4g}, {cl.j_ci[1]:.4g}]")
    except (ParameterError, ValueError) as err:
        reason += f"; Eulerian fit: {err}"
    raise ParameterError("--J", None, f"a J for the twin ({reason}; give one with --J)")


def compare_twin(run_dir, J: float | None = None, variants: bool = True,
                 progress=None, cells_per_bin: int | None = None,
                 j_source: str = "given (--J)") -> TwinComparison:
    """Build the twin of the run in ``run_dir``, run it (and its variants), compare per cycle.
    ``J`` None: the run's own (:func:`dem_j`); else ``J``, named ``j_source``."""
    def step(msg):
        if progress is not None:
            progress(msg)

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ParameterError("RUN_DIR", str(run_dir), "a coupled run directory", "does not exist")
    config = run_config(run_dir)
    raw = load_fields(run_dir)
    dem = resample_uniform(raw).replace(probes=raw.probes)   # the outlet rate is in probes
    if J is None:
        step("J from the run (release phases of the slabs)")
        J, source = dem_j(run_dir)
    else:
        source = j_source
    setup = twin_setup(dem, config, J, source, cells_per_bin=cells_per_bin)
    step(f"twin: {setup.params.n_cells} cells over {setup.column_length_m * 1e3:.3g} mm, "
         f"{setup.duration_s * 1e3:.4g} ms")
    z_probe = probe_depth(dem)
    dp_static = static_response(setup, z_probe)
    twin = _twin_run("twin", "twin", setup, dem, dp_static)
    fp = setup.params
    dem_cycles, _ = cycle_measures(dem, dp_static, z_probe=z_probe)
    tq, q = _outlet_rate(dem)
    after = tq >= dem.outlet_open_time_s
    q_peak = float(np.percentile(q[after], 95)) if after.any() else math.nan
    runs = {}
    if variants:
        for name, (label, _) in VARIANTS.items():
            step(f"twin variant: {label}")
            if name == "J_x2":
                s = dataclasses.replace(setup, j=2 * J, params=fp.replace(mobility_prefactor=2 * J))
            elif name == "J_half":
                s = dataclasses.replace(setup, j=J / 2,
                                        params=fp.replace(mobility_prefactor=J / 2))
            elif name == "qB_dem":
                if not (math.isfinite(q_peak) and q_peak > 0):
                    continue
                s = dataclasses.replace(setup, params=fp.replace(outlet_flux_max_m_s=q_peak))
            elif name == "K_x0.01":
                s = dataclasses.replace(setup, params=fp.replace(
                    permeability_scale=0.01 * fp.permeability_scale))
            else:
                s = dataclasses.replace(setup, cells_per_bin=2 * setup.cells_per_bin,
                                        params=fp.replace(cell_size_m=0.5 * fp.dz_m))
            runs[name] = _twin_run(name, label, s, dem,
                                   None if name in ("K_x0.01", "dz_half") else dp_static)
    out = TwinComparison(run_dir=str(run_dir), dem_fields=dem, dem_cycles=dem_cycles,
                         dem_q_run_mean_m_s=_mean_rate(dem), dem_q_peak_m_s=q_peak,
                         z_probe_m=z_probe,
                         static_dp_max_pa=float(np.max(dp_static(dem.time_s))),
                         twin=twin, variants=runs, attribution=[])
    return dataclasses.replace(out, attribution=attribute(out))


# ------------------------------------------------------------------------------ attribution
def _median(values) -> float:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    return float(np.median(v)) if v.size else math.nan


def _ratio(a, b) -> float:
    return a / b if (math.isfinite(a) and math.isfinite(b) and b != 0) else math.nan


def _agrees(twin, dem, ci=None) -> bool | None:
    if not (math.isfinite(twin) and math.isfinite(dem)):
        return None
    if ci is not None and all(map(math.isfinite, ci)) and ci[0] <= twin <= ci[1]:
        return True
    r = _ratio(twin, dem)
    return bool(math.isfinite(r) and 1 / AGREEMENT_FACTOR <= r <= AGREEMENT_FACTOR)


def _moves(cmp_: TwinComparison, key: str) -> dict:
    """Relative change of the median of ``key`` over cycles, per variant."""
    base = _median(getattr(c, key) for c in cmp_.twin.cycles)
    out = {}
    for name, run in cmp_.variants.items():
        val = _median(getattr(c, key) for c in run.cycles)
        out[name] = _ratio(val, base) - 1.0 if math.isfinite(base) else math.nan
    return out


def _closers(cmp_: TwinComparison, key: str, dem: float) -> list[str]:
    """The variants whose median of ``key`` agrees with the DEM's (one change closes the gap)."""
    return [n for n, run in cmp_.variants.items()
            if _agrees(_median(getattr(c, key) for c in run.cycles), dem)]


_TERM = {"closure": "the J term", "outlet": "the outlet law", "air": "air diffusion (K)",
         "mesh": "the cell size"}


def _mesh_caveat(moves: dict) -> str:
    mesh = moves.get("dz_half", math.nan)
    return (f" The twin is not mesh-converged here (cell size / 2 moves it {100 * mesh:+.0f} %)."
            if math.isfinite(mesh) and abs(mesh) > SENSITIVITY else "")


def _verdict(closers: list, moves: dict) -> str:
    """The responsible term as far as one change at a time tells (module docstring)."""
    caveat = _mesh_caveat(moves)
    terms = {}
    for n in closers:
        if VARIANTS[n][1] != "mesh":
            terms.setdefault(VARIANTS[n][1], []).append(VARIANTS[n][0])
    if terms:
        parts = []
        for term, names in terms.items():
            if len(names) > 1:      # J × 2 and J / 2 both close it: a threshold, not a trend
                parts.append(f"{_TERM[term]} ({' and '.join(names)} each bring the twin within "
                             f"×{AGREEMENT_FACTOR:g}: the twin sits at a threshold in it, not "
                             "on a trend)")
            else:
                parts.append(f"{_TERM[term]} ({names[0]} alone brings the twin within "
                             f"×{AGREEMENT_FACTOR:g})")
        return ("Responsible, as far as one change at a time tells: " + " or ".join(parts)
                + "." + caveat)
    finite = {n: m for n, m in moves.items() if math.isfinite(m)}
    if not finite:
        return "No variant to tell which term is responsible." + caveat
    top = max(finite, key=lambda n: abs(finite[n]))
    return (f"No single change of J, q_B or K brings the twin within ×{AGREEMENT_FACTOR:g} (it "
            f"moves most with {VARIANTS[top][0]}, {100 * finite[top]:+.0f} %): the gap is not a "
            "matter of these terms' values." + caveat)


def _cycles(ks) -> str:
    return ", ".join(str(k) for k in ks)


def _sensitive(moves: dict) -> list[str]:
    return [VARIANTS[n][0] + f" {100 * m:+.0f} %" for n, m in moves.items()
            if math.isfinite(m) and abs(m) > SENSITIVITY]


def _set_by(moves: dict) -> str:
    if not any(math.isfinite(m) for m in moves.values()):
        return "not tested (no variants run)"
    terms = {VARIANTS[n][1] for n, m in moves.items() if math.isfinite(m) and abs(m) > SENSITIVITY}
    names = {"closure": "the J term", "outlet": "the outlet law", "air": "air diffusion (K)",
             "mesh": "the cell size (not converged)"}
    if not terms:
        return "none of J, q_B, K or the cell size (each moves it by ≤ 15 %)"
    return ", ".join(names[t] for t in ("closure", "outlet", "air", "mesh") if t in terms)


def attribute(cmp_: TwinComparison) -> list[dict]:
    """One evidence line per quantity where the twin and the DEM disagree (module docstring).

    Each entry: ``quantity``, ``dem`` and ``twin`` (medians over the matched cycles),
    ``agrees`` (bool or None when either is missing), ``set_by`` and ``line``.
    """
    pairs = [(d, t) for d, t in cmp_.pairs() if t is not None]
    setup = cmp_.twin.setup
    reg = setup.regime_number
    L = setup.column_length_m
    D = float(rel.pressure_diffusivity(setup.params.permeability_at(setup.params.c_max),
                                       setup.params.c_max, setup.params.p0_pa))
    lines = []

    def med(key, which):
        return _median(getattr(p[which], key) for p in pairs)

    ctx = {}

    def entry(quantity, key, scale, unit, text):
        dem, twin = med(key, 0), med(key, 1)
        ok = _agrees(twin, dem)
        moves = _moves(cmp_, key)
        closers = [] if ok or ok is None else _closers(cmp_, key, dem)
        ctx["verdict"] = _verdict(closers, moves)
        ctx["caveat"] = _mesh_caveat(moves)
        lines.append({"quantity": quantity, "key": key, "dem": dem, "twin": twin,
                      "agrees": ok, "set_by": _set_by(moves),
                      "closed_by": [VARIANTS[n][0] for n in closers],
                      "sensitivity": {VARIANTS[n][0]: m for n, m in moves.items()},
                      "line": text(dem, twin, ok, moves, scale, unit)})

    def fmt(x, scale, unit):
        return f"{x * scale:.3g} {unit}" if math.isfinite(x) else "—"

    # flow rate: the outlet law against the J term
    def q_text(dem, twin, ok, moves, scale, unit):
        head = (f"q̄ per cycle: DEM {fmt(dem, scale, unit)}, twin {fmt(twin, scale, unit)}")
        if ok is None:
            return head + "; not compared (a cycle is missing on one side)."
        qb = setup.params.q_outlet_max_m_s
        moved = _sensitive(moves)
        fixed_q = _median(c.q_mean_m_s for c in cmp_.variants["qB_dem"].cycles) \
            if "qB_dem" in cmp_.variants else math.nan
        s = (f"{head}. The twin's outlet law caps q at q_B = {qb * 1e3:.3g} mm/s (Beverloo at "
             f"δ) against the DEM's peak outlet rate {cmp_.dem_q_peak_m_s * 1e3:.3g} mm/s; ")
        s += f"the twin's q̄ moves with {', '.join(moved)}" if moved else \
            "no single change moves the twin's q̄ by more than 15 %"
        if math.isfinite(fixed_q):
            s += (f"; with q_B set to the DEM's peak rate the twin gives {fixed_q * 1e3:.3g} mm/s"
                  f" ({'now within' if _agrees(fixed_q, dem) else 'still outside'} ×"
                  f"{AGREEMENT_FACTOR:g} of the DEM)")
        return s + (". Agrees." + ctx["caveat"] if ok else ". " + ctx["verdict"])

    entry("flow rate q̄ per cycle", "q_mean_m_s", 1e3, "mm/s", q_text)

    def tf_text(where, key):
        def text(dem, twin, ok, moves, scale, unit):
            head = f"T_f {where}: DEM {fmt(dem, scale, unit)}, twin {fmt(twin, scale, unit)}"
            if ok is None:
                return head + "; not compared (no stop detected on one side)."
            p = setup.params
            s = head
            half = None
            if p.outlet_forcing == "square" and p.outlet_period_s:
                half = (1 - p.outlet_duty) * p.outlet_period_s
                s += (f"; the suction lasts {half * 1e3:.3g} ms, so the "
                      f"DEM flows {(dem - half) * 1e3:+.3g} ms and the twin "
                      f"{(twin - half) * 1e3:+.3g} ms into the injection")
            s += "; the twin's T_f moves with " + (", ".join(_sensitive(moves)) or
                                                  "no single change by more than 15 %")
            stop_dem, stop_twin = med("outlet_stop_s", 0), med("outlet_stop_s", 1)
            lag = None
            if where == "bottom" and math.isfinite(stop_dem) and math.isfinite(stop_twin):
                s += (f"; after the injection begins the outlet rate falls below a quarter of its "
                      f"peak in {stop_dem * 1e3:.3g} ms in the DEM, {stop_twin * 1e3:.3g} ms in "
                      "the twin")
                lag = stop_dem - stop_twin
            if ok:
                return s + ". Agrees." + ctx["caveat"]
            if lag is not None and half is not None and abs(lag) > 0.5 * abs(dem - twin):
                s += (". Responsible: the outlet law — the twin's q_out = q_B √(g_eff/g) is "
                      "algebraic in the orifice's g_eff, so its outlet stops as soon as the "
                      "injection's overpressure reaches the orifice, while the DEM's cone "
                      "discharges for longer (the grains there decelerate over "
                      f"{stop_dem * 1e3:.3g} ms), and the bottom bins stop with the outlet")
                return s + ". " + ctx["verdict"]
            return s + ". " + ctx["verdict"]
        return text

    entry("flowing time T_f, top quarter", "flow_time_top_s", 1e3, "ms",
          tf_text("top", "flow_time_top_s"))
    entry("flowing time T_f, bottom quarter", "flow_time_bottom_s", 1e3, "ms",
          tf_text("bottom", "flow_time_bottom_s"))
    t_drain = L ** 2 / D

    def decompaction_text(dem, twin, ok, moves, scale, unit):
        head = (f"decompaction front: DEM {fmt(dem, scale, unit)}, twin {fmt(twin, scale, unit)}"
                f" (regime L·v_sound/D = {reg:.3g})")
        if ok is None:
            return head + "; not compared (a front is missing on one side)."
        # per DEM cycle: does the column start at once (the forcing's pressure step crossing
        # it by diffusion) or behind a front slower than that?
        at_once, fronted = [], []
        for d, _ in pairs:
            v = d.decompaction_m_s
            if math.isfinite(v) and v > 0:
                (at_once if L / v < STEP_TRANSIT_FACTOR * t_drain else fronted).append(d.cycle)
        s = (f"{head}. The forcing's pressure step crosses the {L * 1e3:.3g} mm air column in "
             f"L²/D = {t_drain * 1e6:.3g} µs; ")
        if at_once:
            s += (f"in DEM cycle(s) {_cycles(at_once)} the column starts within "
                  f"{STEP_TRANSIT_FACTOR:g} L²/D along its whole length, released at zero "
                  "deficit as the suction reaches it")
        if fronted:
            s += ("; " if at_once else "") + (
                f"in DEM cycle(s) {_cycles(fronted)} a front slower than that runs up"
                + (" (the air has drained before it crosses, regime ≪ 1: the grain skeleton's "
                   "speed, SPEC §7)" if reg < 1 else ""))
        s += ("; the twin's front moves with " + (", ".join(_sensitive(moves)) or
                                                  "no single change by more than 15 %"))
        if ok:
            return s + ". Agrees." + ctx["caveat"]
        s += ". Responsible: the J term — at c = c_max it gives a = J (c_max − c) g_eff = 0, " \
             "so the twin's column can only start from the deficit the outlet opens, at the " \
             f"closure's own front speed (set in the twin by {_set_by(moves)})"
        if at_once:
            s += "; it has no release at zero deficit"
        if fronted:
            s += "; it has no grain-skeleton elasticity"
        return s + ". " + ctx["verdict"]

    def blockage_text(dem, twin, ok, moves, scale, unit):
        head = (f"blockage front: DEM {fmt(dem, scale, unit)}, twin {fmt(twin, scale, unit)} "
                f"(regime L·v_sound/D = {reg:.3g})")
        if ok is None:
            return head + "; not compared (a front is missing on one side)."
        mb_dem, mb_twin = med("mass_balance_m_s", 0), med("mass_balance_m_s", 1)
        s = (f"{head}; the grain mass balance v⁺c⁺/(c_max − c⁺) from each side's peak speed "
             f"and deficit gives DEM {fmt(mb_dem, 1, 'm/s')}, twin {fmt(mb_twin, 1, 'm/s')}; "
             "the twin's front moves with " + (", ".join(_sensitive(moves)) or
                                               "no single change by more than 15 %"))
        if ok:
            return s + ". Agrees." + ctx["caveat"]
        dem_shock, twin_shock = _agrees(dem, mb_dem), _agrees(twin, mb_twin)
        if dem_shock and twin_shock:
            return s + (". Both are compaction shocks (SPEC §4.8), so the difference is in v⁺ "
                        "and δc, the twin's J term and outlet. " + ctx["verdict"])
        if dem_shock:
            return s + (". The DEM's stop is a compaction shock (SPEC §4.8); the twin's is not "
                        "(its column decelerates as a whole under the injection's gradient, "
                        "g_eff in the J term): the J term's response. " + ctx["verdict"])
        return s + (f". The DEM's stop runs at {_ratio(dem, mb_dem):.3g} × its mass-balance "
                    f"speed (outside ×{AGREEMENT_FACTOR:g}), so the data do not identify it as "
                    "a compaction shock" + ("" if twin_shock else ", nor the twin's") + ". "
                    + ctx["verdict"])

    entry("decompaction front speed", "decompaction_m_s", 1.0, "m/s", decompaction_text)
    entry("blockage front speed", "blockage_m_s", 1.0, "m/s", blockage_text)

    def dp_text(dem, twin, ok, moves, scale, unit):
        head = (f"flow part of δp at z = {cmp_.z_probe_m * 1e3:.3g} mm (δp minus the drained "
                f"response to the forcing), most negative per cycle: DEM "
                f"{fmt(dem, scale, unit)}, twin {fmt(twin, scale, unit)}")
        if ok is None:
            return head + "; not compared."
        d_dem, d_twin = med("deficit_peak", 0), med("deficit_peak", 1)
        slope = float(rel.isentropic_slope_consistent(setup.params.c_max, setup.params.p0_pa))
        r_dem, r_twin = _ratio(-dem, d_dem), _ratio(-twin, d_twin)
        s = (f"{head}; peak deficit DEM {d_dem:.3g}, twin {d_twin:.3g}; |δp|/δc DEM "
             f"{r_dem:.3g} Pa, twin {r_twin:.3g} Pa, against the trapped-air γp₀/(c(1−c)) = "
             f"{slope:.3g} Pa; the twin's moves with "
             + (", ".join(_sensitive(moves)) or "no single change by more than 15 %"))
        held_dem, held_twin = med("dp_max_pa", 0), cmp_.static_dp_max_pa
        if math.isfinite(held_dem) and math.isfinite(held_twin) and held_twin > 0:
            s += (f"; the drained response itself: the DEM's largest δp there (the held column "
                  f"under injection) is {held_dem:.3g} Pa against the static twin's "
                  f"{held_twin:.3g} Pa (×{held_dem / held_twin:.3g}: how δp_out splits "
                  "between the column and "
                  "the outlet differs, a difference of the twin's set-up, not of the flow)")
        if ok:
            return s + ". Agrees." + ctx["caveat"]
        if _agrees(r_twin, r_dem):
            return s + (". The pressure per unit deficit (δp/δc, air drainage) is the same on both "
                        "sides, so the deficit (δc), i.e. the closure's decompaction, differs. "
                        + ctx["verdict"])
        return s + (". The pressure per unit deficit (δp/δc) differs, so the air's response "
                    "to the dilation (its drainage over the section and the outlet) differs"
                    + ("" if _agrees(d_twin, d_dem) else ", and the deficit too") + ". "
                    + ctx["verdict"])

    entry("pressure amplitude (flow part)", "dp_flow_min_pa", 1.0, "Pa", dp_text)
    return lines
