"""Stop/start cycles of an intermittent run, one row per cycle (SPEC §2).

The paper's intermittent regime is read cycle by cycle: a decompaction front runs up, the
grains flow for T_f, a blockage front runs up, the column rests, and the next cycle starts
after the period T. SPEC §2 also says T_f is shorter near the top than lower down and that T
falls with q̄. For a run whose outlet pressure is forced (coupling/params.py) the period the
section answers with is set beside the forcing's.

From the fronts of validation/fronts.py (the k-th start and stop of every bin belong to
cycle k), each :class:`CycleRow` holds the cycle's first start, the start-to-start period,
the flowing time T_f = t_stop − t_start of every bin the cycle's two fronts both crossed, its
means over the upper and the lower quarter of those bins, and the two front speeds with
their intervals. A cycle without a blockage front (the run ended while flowing) has no T_f.

Forced runs (:func:`cycle_rule`): a column held by injection creeps at a few % of its flowing
speed, which the default front threshold (2 % of the flowing amplitude, just above the
noise: validation/fronts.py) counts as flow, so the stops of a forced run are missed. Their
cycles are counted with the threshold at 10 % of the flowing amplitude: a stop is the speed
falling below a tenth of what the flow reached.

A square-wave forcing also says when each cycle can begin: :func:`forced_cycle_table` takes
one cycle per forcing period, from one suction onset to the next, and in it each bed bin's
start (the first sample above that threshold) and stop (the first sample at or below it, for
``persistence`` samples, after the injection began). Why: the k-th start of every bin is
cycle k only if no bin twitches; in a forced run the rebound after each stop and the creep
under injection give some bins extra episodes, which shifts their cycle count. Within a
forcing window the k-th cycle cannot be confused with another.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from continuum.fronts import arrival_times, crossings, fit_front

from .fronts import FrontAnalysis, FrontRule

__all__ = ["CycleRow", "cycle_table", "cycle_rule", "forced_cycle_table", "forcing_period_s"]

FORCED_THRESHOLD_FRACTION = 0.10


@dataclasses.dataclass(frozen=True)
class CycleRow:
    """One stop/start cycle (module docstring); times in s, depths in m, speeds in m/s."""

    cycle: int
    start_s: float
    period_s: float                   # to the next cycle's start (NaN for the last)
    depth_m: np.ndarray               # bins crossed by both fronts, top to bottom
    flow_time_s: np.ndarray           # T_f per bin
    flow_time_top_s: float            # mean over the upper quarter of those bins
    flow_time_bottom_s: float         # mean over the lower quarter
    decompaction_m_s: float
    decompaction_ci_m_s: tuple
    blockage_m_s: float
    blockage_ci_m_s: tuple

    def to_mapping(self) -> dict:
        out = dataclasses.asdict(self)
        out["depth_m"] = self.depth_m.tolist()
        out["flow_time_s"] = self.flow_time_s.tolist()
        out["decompaction_ci_m_s"] = list(self.decompaction_ci_m_s)
        out["blockage_ci_m_s"] = list(self.blockage_ci_m_s)
        return out


def cycle_table(fronts: FrontAnalysis) -> list[CycleRow]:
    """One :class:`CycleRow` per cycle with a decompaction front (module docstring)."""
    blockage = {b.cycle: b for b in fronts.blockage}
    starts = [float(np.nanmin(d.time_s)) for d in fronts.decompaction]
    rows = []
    nan_ci = (math.nan, math.nan)
    for i, on in enumerate(fronts.decompaction):
        off = blockage.get(on.cycle)
        period = starts[i + 1] - starts[i] if i + 1 < len(starts) else math.nan
        depth = np.zeros(0)
        tf = np.zeros(0)
        if off is not None:
            depth, i_on, i_off = np.intersect1d(on.z_m, off.z_m, return_indices=True)
            tf = off.time_s[i_off] - on.time_s[i_on]
        k = max(1, depth.size // 4)
        rows.append(CycleRow(
            cycle=int(on.cycle), start_s=starts[i], period_s=float(period),
            depth_m=depth, flow_time_s=tf,
            flow_time_top_s=float(np.mean(tf[:k])) if tf.size else math.nan,
            flow_time_bottom_s=float(np.mean(tf[-k:])) if tf.size else math.nan,
            decompaction_m_s=float(on.speed_m_s), decompaction_ci_m_s=tuple(on.speed_ci_m_s),
            blockage_m_s=float(off.speed_m_s) if off is not None else math.nan,
            blockage_ci_m_s=tuple(off.speed_ci_m_s) if off is not None else nan_ci))
    return rows


def forcing_period_s(summary) -> float:
    """The outlet forcing's period from a run's summary.json (NaN when the run is not forced
    or the waveform has no period)."""
    try:
        params = summary["air"]["params"]
    except (KeyError, TypeError):
        return math.nan
    if params.get("outlet_forcing", "none") == "none" or params.get("outlet_period_s") is None:
        return math.nan
    return float(params["outlet_period_s"])


def cycle_rule(summary) -> FrontRule:
    """The front rule the cycles of a run are counted with (module docstring)."""
    if math.isfinite(forcing_period_s(summary)):
        return FrontRule(threshold_fraction=FORCED_THRESHOLD_FRACTION)
    return FrontRule()


def forced_cycle_table(fields, fronts: FrontAnalysis, persistence: int = 5) -> list[CycleRow]:
    """One :class:`CycleRow` per period of a square-wave forcing (module docstring); falls
    back to :func:`cycle_table` for any other run. ``fronts`` gives the bed bins and the
    threshold rule's flowing amplitude."""
    try:
        params = fields.summary["air"]["params"]
    except (KeyError, TypeError):
        return cycle_table(fronts)
    if params.get("outlet_forcing") != "square" or not fields.opened:
        return cycle_table(fronts)
    period, duty = float(params["outlet_period_s"]), float(params["outlet_duty"])
    phase = float(params.get("outlet_phase", 0.0))
    t = fields.time_s
    t_open = fields.outlet_open_time_s
    # suction begins where (τ/T + phase) mod 1 passes duty, τ = t − t_open; and at the opening
    # when the wave starts in suction
    first = (duty - phase) % 1.0 * period
    onsets = [t_open] if (phase % 1.0) >= duty else []
    onsets += list(t_open + first + period * np.arange(0, int((t[-1] - t_open) / period) + 2))
    onsets = sorted(o for o in set(onsets) if o < t[-1])
    bins = fronts.bins
    v = fields.grain_velocity_m_s[:, bins]
    kernel = np.ones(fronts.rule.smoothing_samples) / fronts.rule.smoothing_samples
    smooth = np.apply_along_axis(lambda x: np.convolve(x, kernel, mode="same"), 0, v)
    after = t >= t_open
    amplitude = float(np.percentile(smooth[after], 95)) if after.any() else 0.0
    theta = FORCED_THRESHOLD_FRACTION * amplitude
    z = fields.z_m[bins]
    rows = []
    for k, t0 in enumerate(onsets):
        t1 = onsets[k + 1] if k + 1 < len(onsets) else t[-1]
        injection = t0 + (1.0 - duty) * period
        window = np.flatnonzero((t >= t0) & (t < t1))
        tw, sw = t[window], smooth[window]
        start = arrival_times(tw, sw, theta)
        # a bin stops at its first persistent fall to θ once both it has started and the
        # injection has begun; bins that never started are not scanned
        scan_from = np.where(np.isfinite(start),
                             np.searchsorted(tw, np.maximum(injection, start)), tw.size)
        _, off = crossings(sw, np.full(bins.size, theta), scan_from, persistence, 1,
                           flowing=True)
        stop = np.where(off[:, 0] >= 0, tw[np.maximum(off[:, 0], 0)], np.nan)
        if np.sum(np.isfinite(start)) < max(3, bins.size // 2):
            continue
        tf = stop - start
        both = np.isfinite(tf)
        depth, tf = z[both], tf[both]
        q = max(1, depth.size // 4)
        dt = float(np.median(np.diff(t)))
        resolution = 0.5 * fronts.rule.smoothing_samples * dt
        on_fit = fit_front(z, start, time_resolution_s=resolution, kind="decompaction", cycle=k)
        off_fit = fit_front(z, stop, time_resolution_s=resolution, kind="blockage", cycle=k)
        nan_ci = (math.nan, math.nan)
        rows.append(CycleRow(
            cycle=k, start_s=float(np.nanmin(start)), period_s=math.nan, depth_m=depth,
            flow_time_s=tf,
            flow_time_top_s=float(np.mean(tf[:q])) if tf.size else math.nan,
            flow_time_bottom_s=float(np.mean(tf[-q:])) if tf.size else math.nan,
            decompaction_m_s=on_fit.speed_m_s if on_fit else math.nan,
            decompaction_ci_m_s=tuple(on_fit.speed_ci_m_s) if on_fit else nan_ci,
            blockage_m_s=off_fit.speed_m_s if off_fit else math.nan,
            blockage_ci_m_s=tuple(off_fit.speed_ci_m_s) if off_fit else nan_ci))
    for i in range(len(rows) - 1):
        rows[i] = dataclasses.replace(rows[i], period_s=rows[i + 1].start_s - rows[i].start_s)
    return rows
