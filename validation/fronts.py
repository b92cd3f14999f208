"""Decompaction and blockage fronts in z(t), their speeds, and the mass-balance check.

SPEC §2 (fronts run up the tube: decompaction at |v_df|, blockage at |v_bf|), §4.8 (grain
mass balance across a jam |v_bf| = v⁺ c⁺/(c_max − c⁺)), §7 (label every short-section front
speed with its regime number L·v_sound/D).

Threshold rule (documented; robust to bin noise)
------------------------------------------------
For each bin of the bed (centre above the outlet cone, filled by the settled packing: see
:func:`bed_bins`; the ``top_edge_bins`` bins at the free surface or feed are left out) a *flow signal* s(t) is formed — by
default the grain velocity v (downward positive); optionally the deficit c_ref − c, with
c_ref the bin's median before the outlet opened. The signal is smoothed by a centred moving
average over ``smoothing_samples`` samples. The bin's noise σ is the robust standard deviation
(1.4826 × median absolute deviation) of the raw signal before the outlet opened; if there are
fewer than 8 such samples, it is estimated from the first differences (MAD/√2), which ignores
slow variation. The threshold of the bin is

    θ = max(k σ, f A),

with k = ``threshold_sigmas`` (default 6: a false crossing by noise alone has probability
~1e-9 per sample for Gaussian noise) and A the robust flowing amplitude (95th percentile of
the smoothed signal over the tube after opening), f = ``threshold_fraction`` (default 0.02).
The threshold sits just above the noise floor on purpose: a front is the *first* (onset) or
*last* (blockage) motion of a bin, and behind a decompaction front the flow keeps growing, so a
threshold high on the profile would track a contour of the growing flow, moving at another
speed, instead of the front. A bin **starts
flowing** at the first sample where the smoothed signal is > θ for ``persistence_samples``
consecutive samples, and **stops** at the first later sample where it is ≤ θ for as many
samples; the crossing time is linearly interpolated between the bracketing samples. The k-th
start (stop) of every bin belongs to cycle k; a cycle counts only if at least
``min_bin_fraction`` (default 0.5) of the analysed bins take part in it.

Front speeds
------------
For each cycle the crossing times t_j at bin heights z_j are fitted by the Theil–Sen
estimator z = z₀ + w t (robust to outlying bins, median of pairwise slopes) with its 95 %
confidence interval (scipy.stats.theilslopes, Kendall-τ based; :func:`continuum.fronts.fit_front`,
where the crossing scan :func:`continuum.fronts.crossings` lives too). Fronts run up, so w < 0 and
the reported speed is |w|. A centred moving average of n samples turns a jump into a ramp
of n Δt, and a fixed threshold crosses it earlier where the jump is larger, so a crossing can
drift from the front by up to n Δt/2 along the section: the interval is widened on both sides
by |w|² (n Δt/2)/span(z) (``systematic_m_s``).

Episodes are cleaned before cycles are counted: a pause shorter than ``min_stop_s`` is merged
into the flow around it and a flow episode shorter than ``min_flow_s`` is dropped (defaults
2 ms; measured in DEM sections: a bin that has just started to flow pauses for ≈ 1 ms in the
elastic rebound behind the decompaction front, and a blocked bin twitches for ≈ 1.5 ms in the
rebound behind the blockage front — neither is a cycle).

Mass-balance prediction
-----------------------
For every bin the state just above the arriving blockage front is the linear extrapolation to
the start of the front's deceleration ramp (the last sample at which the smoothed velocity was
still ≥ ``ramp_fraction`` × its median over the episode; for a sharp shock this is the
crossing itself) of c and v over the ``upstream_samples`` samples that end ``guard_samples``
before it; c behind the front is the median of c over as many samples starting ``guard``
samples after the crossing. |v_bf|_pred = v⁺ c⁺/(c_behind − c⁺) per bin (plotted); the run's value
pools the bins as Σ v⁺c⁺ / Σ (c_behind − c⁺) (a ratio of sums: the per-bin ratio divides by a
small noisy deficit and is biased high), with a bootstrap-over-bins 95 % interval. Bins are
treated as independent, so the interval ignores errors common to all bins.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import ndimage

from continuum.fields import Fields
from continuum.fronts import FrontFit, clean_episodes, crossing_time, crossings, fit_front
from continuum.validate import ParameterError, require_choice, require_range

__all__ = ["bed_bins", "FrontRule", "FrontFit", "MassBalance", "FrontAnalysis", "detect_fronts",
           "flow_events", "robust_sigma", "fit_front"]

SIGNALS = ("grain_velocity", "deficit")


@dataclasses.dataclass(frozen=True)
class FrontRule:
    """The threshold rule for front detection (see module docstring)."""

    signal: str = "grain_velocity"
    threshold_sigmas: float = 6.0
    threshold_fraction: float = 0.02
    smoothing_samples: int = 5
    persistence_samples: int = 3
    min_bins: int = 5
    min_bin_fraction: float = 0.5
    top_edge_bins: int = 1          # bins next to the feed at the top are left out
    guard_samples: int = 4
    upstream_samples: int = 16
    min_stop_s: float = 2e-3        # a pause shorter than this is not a blockage (merged)
    min_flow_s: float = 2e-3        # a flow episode shorter than this is not a cycle (dropped)
    ramp_fraction: float = 0.5      # mass balance: state before v falls below this × its level

    def __post_init__(self):
        require_choice("signal", self.signal, SIGNALS)
        require_range("threshold_sigmas", self.threshold_sigmas, 1.0, 100.0)
        require_range("threshold_fraction", self.threshold_fraction, 0.0, 1.0, hi_open=True)
        require_range("smoothing_samples", self.smoothing_samples, 1, 1001)
        require_range("persistence_samples", self.persistence_samples, 1, 1000)
        require_range("min_bins", self.min_bins, 3, 10_000)
        require_range("min_bin_fraction", self.min_bin_fraction, 0.0, 1.0)
        require_range("top_edge_bins", self.top_edge_bins, 0, 1000)
        require_range("guard_samples", self.guard_samples, 0, 1000)
        require_range("upstream_samples", self.upstream_samples, 3, 10_000)
        require_range("min_stop_s", self.min_stop_s, 0.0, None)
        require_range("min_flow_s", self.min_flow_s, 0.0, None)
        require_range("ramp_fraction", self.ramp_fraction, 0.0, 1.0, lo_open=True, hi_open=True)


@dataclasses.dataclass(frozen=True)
class MassBalance:
    """SPEC §4.8 prediction of |v_bf| from the state just above the blockage front."""

    cycle: int
    z_m: np.ndarray
    c_plus: np.ndarray
    v_plus_m_s: np.ndarray
    c_behind: np.ndarray
    predicted_speed_m_s: np.ndarray  # per bin
    median_m_s: float                # pooled Σ v⁺c⁺ / Σ (c_behind − c⁺) (name kept for JSON)
    ci_m_s: tuple

    def as_dict(self) -> dict:
        return {"cycle": self.cycle, "predicted_speed_m_s": self.median_m_s,
                "ci_m_s": list(self.ci_m_s), "n_bins": int(self.z_m.size),
                "c_plus_median": float(np.median(self.c_plus)) if self.c_plus.size else math.nan,
                "v_plus_median_m_s": float(np.median(self.v_plus_m_s))
                if self.v_plus_m_s.size else math.nan}


@dataclasses.dataclass(frozen=True)
class FrontAnalysis:
    """All fronts found in a run."""

    rule: FrontRule
    bins: np.ndarray                 # indices of the bins analysed
    threshold: np.ndarray            # θ per analysed bin (signal units)
    noise_sigma: np.ndarray          # σ per analysed bin
    flowing: np.ndarray              # (nt, nz) bool: between a start and a stop
    decompaction: list               # FrontFit per cycle
    blockage: list
    mass_balance: list               # MassBalance per cycle

    def primary(self, kind: str):
        """The first cycle's fit of ``kind`` ("decompaction" | "blockage"), or None."""
        fits = self.decompaction if kind == "decompaction" else self.blockage
        return fits[0] if fits else None

    def as_dict(self) -> dict:
        return {"rule": dataclasses.asdict(self.rule),
                "decompaction": [f.as_dict() for f in self.decompaction],
                "blockage": [f.as_dict() for f in self.blockage],
                "mass_balance": [m.as_dict() for m in self.mass_balance]}


def robust_sigma(x, axis=0) -> np.ndarray:
    """1.4826 × median absolute deviation along ``axis`` (σ for Gaussian data)."""
    x = np.asarray(x, dtype=float)
    med = np.median(x, axis=axis, keepdims=True)
    return 1.4826 * np.median(np.abs(x - med), axis=axis)


def flow_signal(fields: Fields, signal: str) -> np.ndarray:
    """The raw flow signal (nt, nz): grain velocity, or the deficit below the static packing."""
    require_choice("signal", signal, SIGNALS)
    if signal == "grain_velocity":
        return fields.grain_velocity_m_s
    before = _before_opening(fields)
    ref = np.median(fields.particle_fraction[before], axis=0) if before.sum() >= 1 \
        else np.max(fields.particle_fraction, axis=0)
    return ref[None, :] - fields.particle_fraction


def bed_bins(fields: Fields, fill_fraction: float = 0.8) -> np.ndarray:
    """Indices of the tube bins (above the cone) filled by the bed, top to bottom.

    A bin belongs to the bed when its median particle fraction before the outlet opens (over
    the whole record if it never opens) is at least ``fill_fraction`` × the 90th percentile
    of those medians over the tube: this drops the empty headroom above a free surface and
    the loose bins at it. The bed is the contiguous run of such bins that ends lowest.
    """
    before = _before_opening(fields)
    if before.sum() == 0:
        before = np.ones(fields.nt, dtype=bool)
    tube = np.flatnonzero(fields.tube_bins())
    if tube.size == 0:
        return tube
    static = np.median(fields.particle_fraction[before][:, tube], axis=0)
    full = static >= fill_fraction * np.percentile(static, 90.0)
    # lowest contiguous run of filled bins
    idx = np.flatnonzero(full)
    if idx.size == 0:
        return idx
    end = idx[-1]
    start = end
    while start - 1 >= 0 and full[start - 1]:
        start -= 1
    return tube[start:end + 1]


def _before_opening(fields: Fields) -> np.ndarray:
    if not fields.opened:
        return np.ones(fields.nt, dtype=bool)
    return fields.time_s < fields.outlet_open_time_s


def flow_events(fields: Fields, rule: FrontRule = FrontRule(), max_events: int = 64):
    """Per-bin start/stop crossing times (see the module docstring for the rule).

    Returns
    -------
    dict with ``bins`` (analysed bin indices), ``threshold``, ``sigma``, ``on_time_s`` and
    ``off_time_s`` (nb, max_events; NaN where absent), ``on_idx``/``off_idx`` and the
    ``flowing`` mask (nt, nz).
    """
    raw = flow_signal(fields, rule.signal)
    bins = bed_bins(fields)[rule.top_edge_bins:]
    if bins.size < rule.min_bins:
        raise ParameterError("fields.z_m", f"{bins.size} tube bins",
                             f"at least min_bins = {rule.min_bins} bins above the outlet")
    sig = raw[:, bins]
    smooth = ndimage.uniform_filter1d(sig, size=rule.smoothing_samples, axis=0, mode="nearest")
    before = _before_opening(fields)
    if before.sum() >= 8:
        sigma = robust_sigma(sig[before], axis=0)
    else:
        sigma = robust_sigma(np.diff(sig, axis=0), axis=0) / math.sqrt(2.0)
    # smoothing by a moving average of n samples divides white noise by √n
    sigma_smooth = sigma / math.sqrt(rule.smoothing_samples)
    after = ~before
    amp = float(np.percentile(smooth[after], 95.0)) if after.any() else 0.0
    threshold = np.maximum(rule.threshold_sigmas * sigma_smooth, rule.threshold_fraction * amp)
    if not np.all(threshold > 0.0):
        threshold = np.where(threshold > 0.0, threshold, np.finfo(float).tiny)
    start = int(np.argmax(after)) if after.any() else fields.nt
    on_idx, off_idx = crossings(smooth, threshold, start, rule.persistence_samples, max_events)
    dt = fields.sample_interval_s
    on_idx, off_idx = clean_episodes(on_idx, off_idx, int(math.ceil(rule.min_stop_s / dt)),
                                    int(math.ceil(rule.min_flow_s / dt)))
    t = fields.time_s
    on_t = np.full(on_idx.shape, np.nan)
    off_t = np.full(off_idx.shape, np.nan)
    flowing = np.zeros((fields.nt, fields.nz), dtype=bool)
    for jb, j in enumerate(bins):          # loop over bins × events (tens), not samples
        for ev in range(max_events):
            k_on, k_off = on_idx[jb, ev], off_idx[jb, ev]
            if k_on < 0:
                break
            on_t[jb, ev] = crossing_time(t, smooth[:, jb], k_on, threshold[jb])
            stop = k_off if k_off >= 0 else fields.nt
            flowing[k_on:stop, j] = True
            if k_off >= 0:
                off_t[jb, ev] = crossing_time(t, smooth[:, jb], k_off, threshold[jb])
    return {"bins": bins, "threshold": threshold, "sigma": sigma, "on_time_s": on_t,
            "off_time_s": off_t, "on_idx": on_idx, "off_idx": off_idx, "flowing": flowing,
            "smooth": smooth}


def _ramp_start(smooth_v, k_on: int, k_off: int, fraction: float) -> int:
    """Last sample before ``k_off`` at which the smoothed velocity was still ≥ ``fraction`` ×
    its median over the episode: where the blockage front's deceleration ramp begins."""
    level = float(np.median(smooth_v[k_on:k_off]))
    above = np.flatnonzero(smooth_v[k_on:k_off] >= fraction * level)
    return k_on + int(above[-1]) + 1 if above.size else k_off


def _mass_balance(fields: Fields, bins, off_idx, on_idx, smooth, rule: FrontRule, cycle: int,
                  rng) -> MassBalance | None:
    c_all, v_all, t = fields.particle_fraction, fields.grain_velocity_m_s, fields.time_s
    g, m = rule.guard_samples, rule.upstream_samples
    zs, cps, vps, cbs = [], [], [], []
    for jb, j in enumerate(bins):
        k = off_idx[jb, cycle]
        if k < 0 or k - g - m < 0 or k + g + m > fields.nt:
            continue
        # "just above the front": before the stop's own ramp (a DEM blockage front is an
        # elastic wave that decelerates the grains over ~1 ms, not a sharp shock)
        k_up = min(k, _ramp_start(smooth[:, jb], int(on_idx[jb, cycle]), int(k), rule.ramp_fraction))
        if k_up - g - m < 0:
            continue
        sl = slice(k_up - g - m, k_up - g)
        tt = t[sl] - t[k_up]
        # linear extrapolation of the upstream state to the crossing time
        A = np.vstack([np.ones_like(tt), tt]).T
        (c0, _), *_ = np.linalg.lstsq(A, c_all[sl, j], rcond=None)
        (v0, _), *_ = np.linalg.lstsq(A, v_all[sl, j], rcond=None)
        c_b = float(np.median(c_all[k + g:k + g + m, j]))
        zs.append(fields.z_m[j]); cps.append(c0); vps.append(v0); cbs.append(c_b)
    if len(zs) < 3:
        return None
    zs, cps, vps, cbs = map(np.asarray, (zs, cps, vps, cbs))
    with np.errstate(divide="ignore", invalid="ignore"):
        pred = vps * cps / (cbs - cps)
    good = np.isfinite(pred) & (cbs > cps)
    if good.sum() < 3:
        return None
    p = pred[good]
    # Pooled over bins as a ratio of sums, Σ v⁺c⁺ / Σ (c_behind − c⁺): the per-bin ratio has
    # the small, noisy deficit in its denominator and is biased high by noise (Jensen).
    flux = (vps * cps)[good]
    gap = (cbs - cps)[good]
    pick = rng.integers(0, p.size, size=(2000, p.size))
    boots = flux[pick].sum(axis=1) / gap[pick].sum(axis=1)
    boots = boots[np.isfinite(boots) & (boots > 0)]
    return MassBalance(cycle=cycle, z_m=zs[good], c_plus=cps[good], v_plus_m_s=vps[good],
                       c_behind=cbs[good], predicted_speed_m_s=p,
                       median_m_s=float(flux.sum() / gap.sum()),
                       ci_m_s=(float(np.percentile(boots, 2.5)),
                               float(np.percentile(boots, 97.5))))


def detect_fronts(fields: Fields, rule: FrontRule = FrontRule(), seed: int = 0) -> FrontAnalysis:
    """Locate the decompaction and blockage fronts of every cycle and fit their speeds.

    Parameters
    ----------
    fields : Fields
    rule : FrontRule
        The documented threshold rule (module docstring).
    seed : int
        Seed of the bootstrap of the mass-balance interval.
    """
    ev = flow_events(fields, rule)
    bins = ev["bins"]
    resolution = 0.5 * rule.smoothing_samples * fields.sample_interval_s
    z = fields.z_m[bins]
    rng = np.random.default_rng(seed)
    decomp, block, mb = [], [], []
    n_cycles = ev["on_idx"].shape[1]
    need = max(rule.min_bins, int(math.ceil(rule.min_bin_fraction * bins.size)))
    for cyc in range(n_cycles):
        on = ev["on_time_s"][:, cyc]
        if np.isfinite(on).sum() < need:
            break
        fit = fit_front(z, on, time_resolution_s=resolution, kind="decompaction", cycle=cyc)
        if fit is not None:
            decomp.append(fit)
        off = ev["off_time_s"][:, cyc]
        if np.isfinite(off).sum() >= need:
            fit = fit_front(z, off, time_resolution_s=resolution, kind="blockage", cycle=cyc)
            if fit is not None:
                block.append(fit)
                m = _mass_balance(fields, bins, ev["off_idx"], ev["on_idx"], ev["smooth"], rule,
                                  cyc, rng)
                if m is not None:
                    mb.append(m)
    return FrontAnalysis(rule=rule, bins=bins, threshold=ev["threshold"],
                         noise_sigma=ev["sigma"], flowing=ev["flowing"], decompaction=decomp,
                         blockage=block, mass_balance=mb)
