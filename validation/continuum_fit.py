"""The continuum bubble model run with what the particles say, beside the DEM (SPEC §5, §7).

The front-frame bubble model of continuum/bubble.py (SPEC §5) is run with the DEM run's J and
c_max (validation/closure.py) and a permeability K:

- the coupling's bed permeability when the run recorded one (``summary.json`` key
  ``permeability_bed_m2``, which already includes any ``permeability_scale``), else
- Carman–Kozeny K = (1−c̄)³d²/(180c̄²) at the DEM's mean particle fraction c̄ over the flowing
  samples (SPEC §4.5), times the run's ``permeability_scale`` if the fields file has one.

Compared with the DEM: the blockage-front speed (continuum: mean |v_bf| over the run; DEM:
the detected blockage front), the decompaction-front speed (DEM only: the bubble model has
no decompaction *front*, its upper end is smooth), and the amplification of the pressure dip
as the wave rises, ΔA_p/Δz: continuum ``amplification_pa_per_m`` (positive = the depression
grows as the bubble rises); DEM: Theil–Sen slope of |min δp| over the cycle in each tube bin
against the height above the lowest bin (same sign convention).

Every comparison is labelled with the regime number L·v_sound/D of SPEC §7 for the section
and for the paper's 1.25 m tube at the same K: in a short section at the real K the air
drains (L·v_s/D ≪ 10), so DEM fronts run at the skeleton's speed while the continuum model,
which has no skeleton elasticity, is air-controlled; where they disagree, this is usually why.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import stats

from continuum.fields import Fields
from continuum.relations import (GRAIN_DIAMETER_M, TUBE_LENGTH_M, permeability_m2,
                                 mixture_sound_speed, pressure_diffusivity, regime_number)

from .closure import ClosureResult
from .fronts import FrontAnalysis

__all__ = ["ContinuumComparison", "compare_with_continuum", "dem_permeability",
           "dem_amplification"]


@dataclasses.dataclass(frozen=True)
class ContinuumComparison:
    """Continuum-with-DEM-parameters beside the DEM (SI units)."""

    j_closure: float
    j_model: float
    c_max: float
    j_source: str                             # which fit j_closure is
    c_mean: float
    permeability_m2: float
    permeability_source: str
    section_length_m: float
    regime_number_section: float
    regime_number_tube: float
    sound_speed_m_s: float
    diffusivity_m2_s: float
    bubble: object | None                     # continuum.bubble.BubbleResult
    error: str
    predicted_blockage_speed_m_s: float
    predicted_amplification_pa_per_m: float
    dem_blockage_speed_m_s: float | None
    dem_decompaction_speed_m_s: float | None
    dem_mass_balance_speed_m_s: float | None
    dem_amplification_pa_per_m: float
    dem_amplification_ci: tuple
    dem_amplitude_z_m: np.ndarray | None
    dem_amplitude_pa: np.ndarray | None

    def as_dict(self) -> dict:
        out = {k: v for k, v in dataclasses.asdict(self).items()
               if k not in ("bubble", "dem_amplitude_z_m", "dem_amplitude_pa")}
        out["dem_amplification_ci"] = list(self.dem_amplification_ci)
        if self.bubble is not None:
            s = self.bubble.summary()
            out["bubble_summary"] = {k: s[k] for k in (
                "front_speed_initial_m_s", "front_speed_final_m_s", "front_speed_mean_m_s",
                "amplification_pa_per_m", "pressure_min_initial_pa", "pressure_min_final_pa",
                "distance_m", "wall_time_s")}
        return out

    def amplification_agrees_in_sign(self) -> bool | None:
        a, b = self.predicted_amplification_pa_per_m, self.dem_amplification_pa_per_m
        if not (math.isfinite(a) and math.isfinite(b)):
            return None
        return (a > 0) == (b > 0)


def _flowing_mean_c(fields: Fields, fronts: FrontAnalysis | None, closure: ClosureResult | None):
    if closure is not None and closure.mask.any():
        return float(np.mean(fields.particle_fraction[closure.mask]))
    if fronts is not None and fronts.flowing.any():
        return float(np.mean(fields.particle_fraction[fronts.flowing]))
    tube = fields.tube_bins()
    return float(np.mean(fields.particle_fraction[:, tube]))


def dem_permeability(fields: Fields, c_mean: float) -> tuple[float, str]:
    """K for the continuum run and where it came from (module docstring)."""
    k_bed = fields.summary.get("permeability_bed_m2") if isinstance(fields.summary, dict) else None
    if k_bed is None and isinstance(fields.summary.get("air"), dict):
        k_bed = fields.summary["air"].get("permeability_bed_m2")
    if isinstance(k_bed, (int, float)) and math.isfinite(k_bed) and k_bed > 0:
        return float(k_bed), "coupling (summary.json permeability_bed_m2)"
    scale = 1.0
    if "permeability_scale" in fields.extra:
        scale = float(np.asarray(fields.extra["permeability_scale"]).reshape(()))
    k = float(permeability_m2(c_mean, None, scale, GRAIN_DIAMETER_M))
    label = f"Carman–Kozeny at the DEM's c̄ = {c_mean:.4f}"
    if scale != 1.0:
        label += f" × permeability_scale {scale:g}"
    return k, label


def dem_amplification(fields: Fields, fronts: FrontAnalysis | None):
    """|min δp| over the first cycle per tube bin vs height above the lowest bin: slope, CI.

    Returns (slope Pa/m, (lo, hi), z_m, amplitude_pa); the slope is positive when the dip
    deepens as the wave rises (the sign convention of continuum ``amplification_pa_per_m``).
    """
    if fronts is None or not fronts.decompaction:
        return math.nan, (math.nan, math.nan), None, None
    bins = fronts.bins
    t0 = float(np.nanmin(fronts.decompaction[0].time_s))
    t1 = float(np.nanmax(fronts.blockage[0].time_s)) if fronts.blockage else fields.time_s[-1]
    sel = (fields.time_s >= t0) & (fields.time_s <= t1)
    if sel.sum() < 2:
        return math.nan, (math.nan, math.nan), None, None
    dp = fields.pressure_pa[sel][:, bins] - fields.p0_pa
    amp = dp.min(axis=0)
    z = fields.z_m[bins]
    rise = z.max() - z
    slope, _, lo, hi = stats.theilslopes(np.abs(amp), rise, alpha=0.95)
    return float(slope), (float(lo), float(hi)), z, amp


def compare_with_continuum(fields: Fields, closure: ClosureResult | None,
                           fronts: FrontAnalysis | None, run_model: bool = True,
                           duration_s: float | None = None,
                           release_j: tuple[float, tuple, str] | None = None
                           ) -> ContinuumComparison:
    """Run the bubble model with the DEM's J, c_max, K and set its outputs beside the DEM's.

    J is the Eulerian fit's (``closure``) unless ``release_j`` = (J, its interval, what it
    fits) gives the run's release-phase J (the one a report quotes; c_max stays the
    closure's static packing).

    A J or c_max outside the bubble model's range, or a model failure, is reported in
    ``error`` (the comparison still carries the DEM side) rather than raised, so a report
    can always be written. A negative J whose interval reaches 0 is run at J = 0 (noted in
    ``error``); ``j_closure`` keeps the measured value and ``j_model`` the one run.
    """
    c_mean = _flowing_mean_c(fields, fronts, closure)
    K, source = dem_permeability(fields, c_mean)
    c_max = closure.c_max if closure is not None else float(np.max(fields.particle_fraction))
    J = closure.j_closure if closure is not None else math.nan
    j_ci = closure.j_ci if closure is not None else (math.nan, math.nan)
    j_source = "Eulerian regression on the bins"
    if release_j is not None and math.isfinite(release_j[0]):
        J, j_ci, j_source = float(release_j[0]), tuple(release_j[1]), str(release_j[2])
    L = float(min(fields.outlet_z_m, fields.section_length_m))
    reg_section = float(regime_number(L, c_mean, K, fields.p0_pa))
    reg_tube = float(regime_number(TUBE_LENGTH_M, c_mean, K, fields.p0_pa))
    vs = float(mixture_sound_speed(c_mean, fields.p0_pa))
    D = float(pressure_diffusivity(K, c_mean, fields.p0_pa))
    bubble, error = None, ""
    pred_v, pred_a = math.nan, math.nan
    j_model = math.nan
    if run_model:
        try:
            from continuum.bubble import run_bubble
            from continuum.params import BubbleParams
            j_model = float(J)
            if j_model < 0.0 <= j_ci[1]:
                # The model admits J ≥ 0 only. An estimate below 0 whose interval reaches 0 is
                # run at J = 0, the admissible value nearest to it within its interval.
                j_model = 0.0
                error = (f"J = {J:.3g} < 0 with its interval reaching 0: the model was run at "
                         f"J = 0")
            kwargs = {"J": j_model, "permeability_m2": float(K), "c_max": float(c_max)}
            if duration_s is not None:
                kwargs["duration_s"] = duration_s
                kwargs["snapshot_times_s"] = (0.0, duration_s)
                kwargs["transient_s"] = min(BubbleParams().transient_s, 0.5 * duration_s)
            bubble = run_bubble(BubbleParams(**kwargs))
            s = bubble.summary()
            pred_v, pred_a = s["front_speed_mean_m_s"], s["amplification_pa_per_m"]
        except Exception as err:   # reported in the comparison, never kills a report
            error = f"{type(err).__name__}: {err}"
            j_model = math.nan
    else:
        error = "continuum model not run"
    slope, ci, zs, amp = dem_amplification(fields, fronts)
    bf = fronts.primary("blockage") if fronts is not None else None
    df = fronts.primary("decompaction") if fronts is not None else None
    mb = fronts.mass_balance[0].median_m_s if fronts is not None and fronts.mass_balance else None
    return ContinuumComparison(
        j_closure=float(J), j_model=float(j_model), c_max=float(c_max), j_source=j_source,
        c_mean=c_mean,
        permeability_m2=K,
        permeability_source=source, section_length_m=L, regime_number_section=reg_section,
        regime_number_tube=reg_tube, sound_speed_m_s=vs, diffusivity_m2_s=D, bubble=bubble,
        error=error, predicted_blockage_speed_m_s=float(pred_v),
        predicted_amplification_pa_per_m=float(pred_a),
        dem_blockage_speed_m_s=bf.speed_m_s if bf else None,
        dem_decompaction_speed_m_s=df.speed_m_s if df else None,
        dem_mass_balance_speed_m_s=mb, dem_amplification_pa_per_m=slope,
        dem_amplification_ci=ci, dem_amplitude_z_m=zs, dem_amplitude_pa=amp)
