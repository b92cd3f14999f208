"""The J closure measured from a run's fields (SPEC §4.10).

The paper's first-order grain momentum model is

    a ≡ ∂v/∂t + v ∂v/∂z = J (c_max − c) (g − (1/(ρ c)) ∂p/∂z),

z downward, v downward positive. Writing X = (c_max − c)(g − ∂p/∂z/(ρc)), J is the slope of a
against X through the origin in the flowing bins.

Method
------
1. c_max is the static packing of the same run: the median particle fraction of the bed bins
   before the outlet opens (or, if the record starts open, of the bins the front detector says
   are not flowing); the bin-to-bin spread is reported beside it. With
   ``reference="per_bin"`` (the default) each bin's deficit is taken from its own static
   median instead, and the reported c_max stays the median. Why per bin: a DEM section's
   static packing varies along z by ±0.01 (looser near the cone and the free surface), more
   than the deficits a flow opens (≈ 0.003 in the demo), so one global c_max would put the
   frozen structure into X. But each bin's median carries its own sampling error, which
   per-bin deficits inherit (attenuating J) where one global median would average it away.
   ``reference="auto"`` (the default) therefore takes per-bin references only when the
   structure is resolved — bin-to-bin std of the static medians > 3 × their sampling error,
   estimated from the two halves of the static record (:func:`static_structure_resolved`) —
   and the global c_max otherwise (the paper's single c_max; a uniform packing under
   noise). The choice made is reported (``reference``).
2. Time derivatives and time smoothing use a Savitzky–Golay filter (quadratic, ``window``
   samples, default 11): a local least-squares quadratic, so the derivative of a sampled field
   is not the noise-amplifying difference of two samples. z derivatives are central
   differences of the time-smoothed fields (second order).
3. Flowing samples are those between a bin's start and stop crossings (validation/fronts.py),
   eroded by half a window plus ``guard_samples`` in time and by one bin in z, so that no
   stencil straddles a front (where the fields jump); tube bins only (not the cone), not the
   top-edge bins.
4. J = Σ a X / Σ X² (least squares through the origin). R² = 1 − Σ(a − J X)²/Σ(a − ā)².
5. Confidence interval: the samples are correlated in time (smoothing windows, real noise
   correlated over grain-displacement times) and across neighbouring bins (z stencils and the
   z average of c), so a plain bootstrap would be too narrow. A **block (tile) bootstrap** is
   used: tiles of ``block_samples`` consecutive samples × ``block_bins`` adjacent bins
   (default: the larger of two c windows and five residual-autocorrelation lengths, × 4 bins),
   resampled with replacement 2000 times. c_max is itself estimated, and its error shifts
   every deficit coherently, so each replicate also draws c_max from its sampling
   distribution (standard error 1.2533 × bin-to-bin std / √n_bins). The 95 % percentile
   interval is reported. Errors in X bias the slope towards zero by Σ F²σ_d²/Σ X²; with σ_d²
   the variance of the smoothed c on the static samples, this is removed from the denominator
   (``attenuation_correction``; in a DEM bed at rest σ_d ≈ 0, so it is then ≈ 0 and flowing-bin
   noise is not corrected). The smoothing itself biases J by O(window²); J recomputed with a
   window 4 samples narrower on the same samples estimates it (``smoothing_bias``,
   Richardson-style), and the interval is widened by its magnitude on both sides.
6. Free monotonic closure: a ≈ φ(c_max − c)·(g − ∂p/∂z/(ρc)) with φ only required to be
   non-decreasing (SPEC §4.10 admits any monotonic function). Minimising Σ (a − φ F)² over
   monotone φ is a weighted isotonic regression of a/F on c_max − c with weights F²; it is
   solved exactly by the pool-adjacent-violators algorithm (``isotonic_regression``). The
   linear closure is adequate when its R² is close to the isotonic one's and φ ≈ J (c_max − c).
7. Stability: :func:`j_stability` recomputes J on fields subsampled in time (every k-th sample)
   and re-binned in z (k adjacent bins merged, velocity volume-weighted), with the same
   window in samples (so the smoothing time scales with the interval).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit
from scipy import signal as sp_signal

from continuum.relations import GRAVITY_M_S2
from continuum.validate import ParameterError, require_choice, require_range

from .fields import Fields
from .fronts import FrontAnalysis, FrontRule, detect_fronts

__all__ = ["ClosureSettings", "ClosureResult", "extract_closure", "isotonic_regression",
           "static_packing", "j_stability", "resample_uniform", "subsample_fields", "rebin_fields",
           "material_acceleration"]


@dataclasses.dataclass(frozen=True)
class ClosureSettings:
    """Settings of the J extraction (module docstring, steps 2–5)."""

    window_samples: int = 11
    deficit_window_samples: int | None = None   # None → 2 × window_samples + 1
    deficit_z_bins: int = 3
    correct_attenuation: bool = True
    guard_samples: int = 2
    block_samples: int | None = None      # None → automatic (step 5)
    block_bins: int = 4
    n_bootstrap: int = 2000
    confidence: float = 0.95
    c_max: float | None = None            # None → static packing of the run
    reference: str = "auto"               # "auto", "per_bin" static reference, or "global" c_max
    seed: int = 0

    def __post_init__(self):
        require_choice("reference", self.reference, ("auto", "global", "per_bin"))
        require_range("window_samples", self.window_samples, 5, 10_001)
        if self.window_samples % 2 == 0:
            raise ParameterError("window_samples", self.window_samples, "an odd integer ≥ 5")
        if self.deficit_window_samples is not None:
            require_range("deficit_window_samples", self.deficit_window_samples, 5, 10_001)
            if self.deficit_window_samples % 2 == 0:
                raise ParameterError("deficit_window_samples", self.deficit_window_samples,
                                     "an odd integer ≥ 5")
        require_range("deficit_z_bins", self.deficit_z_bins, 1, 3)
        require_range("guard_samples", self.guard_samples, 0, 10_000)
        require_range("block_bins", self.block_bins, 1, 10_000)
        if self.block_samples is not None:
            require_range("block_samples", self.block_samples, 1, 10_000_000)
        require_range("n_bootstrap", self.n_bootstrap, 100, 1_000_000)
        require_range("confidence", self.confidence, 0.5, 1.0, hi_open=True)
        if self.c_max is not None:
            require_range("c_max", self.c_max, 0.3, 0.74)

    @property
    def c_window(self) -> int:
        """Savitzky–Golay window (samples) for c: longer than for v, c varies slowly."""
        return self.deficit_window_samples or 2 * self.window_samples + 1


@dataclasses.dataclass(frozen=True)
class ClosureResult:
    """J with its interval, fit quality, and the samples it came from."""

    j_closure: float
    j_ci: tuple
    r2: float
    n_samples: int
    n_blocks: int
    block_samples: int
    c_max: float
    c_max_spread: float            # bin-to-bin std of the static packing
    c_max_se: float                # standard error of c_max (propagated into the CI)
    attenuation_correction: float  # Σ F²σ_d² / Σ X² removed from the denominator
    smoothing_bias: float          # estimated Savitzky–Golay bias of J (added to the CI)
    c_noise_smoothed: float        # σ_d of the smoothed c, from the static samples
    ols_slope: float
    ols_intercept_m_s2: float
    deficit: np.ndarray            # c_max − c at the flowing samples
    forcing_m_s2: np.ndarray       # g − ∂p/∂z/(ρc)
    regressor_m_s2: np.ndarray     # X = deficit × forcing
    acceleration_m_s2: np.ndarray  # a
    isotonic_deficit: np.ndarray   # sorted deficit
    isotonic_phi: np.ndarray       # φ at those deficits (monotone)
    r2_isotonic: float
    settings: ClosureSettings
    mask: np.ndarray               # (nt, nz) flowing samples used
    reference: str = "global"      # the static reference used ("global" or "per_bin")

    @property
    def residual_m_s2(self) -> np.ndarray:
        return self.acceleration_m_s2 - self.j_closure * self.regressor_m_s2

    def as_dict(self) -> dict:
        return {"j_closure": self.j_closure, "j_ci": list(self.j_ci),
                "confidence": self.settings.confidence, "r2": self.r2,
                "r2_isotonic": self.r2_isotonic, "n_samples": self.n_samples,
                "n_blocks": self.n_blocks, "block_samples": self.block_samples,
                "c_max": self.c_max, "c_max_spread": self.c_max_spread,
                "c_max_se": self.c_max_se,
                "attenuation_correction": self.attenuation_correction,
                "smoothing_bias": self.smoothing_bias,
                "c_noise_smoothed": self.c_noise_smoothed,
                "ols_slope": self.ols_slope, "ols_intercept_m_s2": self.ols_intercept_m_s2,
                "window_samples": self.settings.window_samples, "reference": self.reference,
                "deficit_range": [float(self.deficit.min()), float(self.deficit.max())]
                if self.deficit.size else [math.nan, math.nan]}


# ---------------------------------------------------------------------------- kernels
@njit(cache=True)
def isotonic_regression(y, w):
    """Weighted non-decreasing least-squares fit to ``y`` (already ordered by x): PAV.

    Parameters
    ----------
    y, w : ndarray (n,)
        Values and positive weights, in the order of the independent variable.

    Returns
    -------
    ndarray (n,)
        The monotone fit, minimising Σ w (y − fit)².
    """
    n = y.size
    level = np.empty(n)
    weight = np.empty(n)
    count = np.empty(n, dtype=np.int64)
    top = -1
    for i in range(n):
        top += 1
        level[top] = y[i]
        weight[top] = w[i]
        count[top] = 1
        # pool while the last two blocks violate monotonicity
        while top > 0 and level[top - 1] > level[top]:
            wsum = weight[top - 1] + weight[top]
            level[top - 1] = (level[top - 1] * weight[top - 1] + level[top] * weight[top]) / wsum
            weight[top - 1] = wsum
            count[top - 1] += count[top]
            top -= 1
    out = np.empty(n)
    k = 0
    for b in range(top + 1):
        for _ in range(count[b]):
            out[k] = level[b]
            k += 1
    return out


def material_acceleration(time_s, z_m, velocity, window: int):
    """Savitzky–Golay smoothed v and a = ∂v/∂t + v ∂v/∂z, (nt, nz) each, m/s and m/s²."""
    dt = float(np.median(np.diff(time_s)))
    v_s = sp_signal.savgol_filter(velocity, window, 2, axis=0, mode="interp")
    v_t = sp_signal.savgol_filter(velocity, window, 2, deriv=1, delta=dt, axis=0, mode="interp")
    v_z = np.gradient(v_s, z_m, axis=1)
    return v_s, v_t + v_s * v_z


def _closure_terms(fields: Fields, w: int, wc: int, z_bins: int, c_max: float):
    """a, c_max − c, g − ∂p/∂z/(ρc) and smoothed c, all (nt, nz), for windows w (v, p), wc (c)."""
    c_s = _smooth_c(fields.particle_fraction, wc, z_bins)
    p_s = sp_signal.savgol_filter(fields.pressure_pa, w, 2, axis=0, mode="interp")
    _, accel = material_acceleration(fields.time_s, fields.z_m, fields.grain_velocity_m_s, w)
    p_z = np.gradient(p_s, fields.z_m, axis=1)
    forcing = GRAVITY_M_S2 - p_z / (fields.grain_density_kg_m3 * c_s)
    return accel, c_max - c_s, forcing, c_s


def _smooth_c(c, window: int, z_bins: int):
    """c smoothed by Savitzky–Golay in time and a centred z average over ``z_bins`` bins."""
    c_s = sp_signal.savgol_filter(c, window, 2, axis=0, mode="interp")
    if z_bins > 1:
        from scipy import ndimage
        c_s = ndimage.uniform_filter1d(c_s, size=z_bins, axis=1, mode="nearest")
    return c_s


def _static_noise_variance(fields: Fields, c_smooth, bins) -> float:
    """Variance of the smoothed c about each bin's median over the samples before opening."""
    before = fields.before_opening()
    if before.sum() < 8:
        return 0.0
    x = c_smooth[before][:, bins]
    dev = x - np.median(x, axis=0, keepdims=True)
    return float(np.median(np.abs(dev)) * 1.4826) ** 2


def resample_uniform(fields: Fields) -> Fields:
    """Fields on a uniform time grid (median interval), linearly interpolated per bin.

    A coupled run samples at the first DEM step after each sample time, so its intervals
    jitter by up to one DEM step; the Savitzky–Golay derivatives need a uniform grid. Linear
    interpolation between samples errs by O(Δt² ∂²/∂t²), well below the smoothing's.
    Uniform input is returned unchanged.
    """
    t = fields.time_s
    dt = np.diff(t)
    if np.allclose(dt, dt.mean(), rtol=1e-3, atol=0.0):
        return fields
    step = float(np.median(dt))
    n = int(np.floor((t[-1] - t[0]) / step)) + 1
    grid = t[0] + step * np.arange(n)
    # index/weight of each grid time between recorded samples (vectorised over bins)
    k = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, t.size - 2)
    w = ((grid - t[k]) / (t[k + 1] - t[k]))[:, None]

    def interp(x):
        return (1.0 - w) * x[k] + w * x[k + 1]

    return fields.replace(time_s=grid, particle_fraction=interp(fields.particle_fraction),
                          grain_velocity_m_s=interp(fields.grain_velocity_m_s),
                          pressure_pa=interp(fields.pressure_pa),
                          air_flux_m_s=None if fields.air_flux_m_s is None
                          else interp(fields.air_flux_m_s), probes={})


def static_packing(fields: Fields, fronts: FrontAnalysis | None = None):
    """c_max of the static packing: (median over tube bins of each bin's static median,
    bin-to-bin std, standard error 1.2533·std/√n_bins of that median)."""
    from .fronts import bed_bins
    tube = fronts.bins if fronts is not None else bed_bins(fields)[1:]
    before = fields.before_opening()
    if np.any(before):
        static = fields.particle_fraction[before][:, tube]
        per_bin = np.median(static, axis=0)
    else:
        if fronts is None:
            raise ParameterError("fields.outlet_open_time_s", fields.outlet_open_time_s,
                                 "a record that starts before the outlet opens, or front "
                                 "analysis to find static samples")
        c = np.where(fronts.flowing[:, tube], np.nan, fields.particle_fraction[:, tube])
        per_bin = np.nanmedian(c, axis=0)
    spread = float(np.std(per_bin))
    return float(np.median(per_bin)), spread, 1.2533 * spread / math.sqrt(per_bin.size)


def static_reference(fields: Fields, bins):
    """Per-bin static packing (median before opening) and its standard error, (nz,) each.

    NaN outside ``bins`` or when the record has fewer than 8 samples before opening. The
    standard error is 1.2533 σ/√n with σ the robust spread of the bin's static samples.
    """
    ref = np.full(fields.nz, np.nan)
    se = np.full(fields.nz, np.nan)
    before = fields.before_opening()
    if before.sum() < 8:
        return ref, se
    c = fields.particle_fraction[before][:, bins]
    med = np.median(c, axis=0)
    ref[bins] = med
    se[bins] = 1.2533 * 1.4826 * np.median(np.abs(c - med), axis=0) / math.sqrt(before.sum())
    return ref, se


def static_structure_resolved(fields: Fields, bins, factor: float = 3.0) -> bool:
    """True when the static packing's bin-to-bin structure exceeds its sampling error.

    Structure: std over ``bins`` of the per-bin static medians. Error: rms over bins of half
    the difference between the medians of the first and second halves of the static record —
    unlike σ/√n this also holds for time-correlated noise (as long as the record is long
    against the correlation time). Resolved when structure > ``factor`` × error.
    """
    before = fields.before_opening()
    c = fields.particle_fraction[before][:, bins]
    if c.shape[0] < 16 or c.shape[1] < 3:
        return False
    half = c.shape[0] // 2
    error = 0.5 * np.sqrt(np.mean((np.median(c[:half], axis=0) - np.median(c[half:], axis=0)) ** 2))
    return bool(np.std(np.median(c, axis=0)) > factor * error)


def _erode_mask(flowing, t_margin: int, z_margin: int):
    from scipy import ndimage
    structure = np.ones((2 * t_margin + 1, 2 * z_margin + 1), dtype=bool)
    return ndimage.binary_erosion(flowing, structure=structure, border_value=0)


def _autocorr_length(resid_tz, mask):
    """Samples until the time autocorrelation of the residual drops below 1/e."""
    r = np.where(mask, resid_tz, 0.0)
    cols = mask.any(axis=0)
    r = r[:, cols]
    m = mask[:, cols].astype(float)
    if r.size == 0:
        return 1
    var = np.sum(r * r) / max(m.sum(), 1.0)
    if var == 0.0:
        return 1
    for lag in range(1, min(r.shape[0] // 2, 2000)):
        num = np.sum(r[lag:] * r[:-lag])
        den = np.sum(m[lag:] * m[:-lag])
        if den < 10 or num / den / var < math.exp(-1.0):
            return lag
    return min(r.shape[0] // 2, 2000)


def extract_closure(fields: Fields, settings: ClosureSettings = ClosureSettings(),
                    fronts: FrontAnalysis | None = None,
                    front_rule: FrontRule = FrontRule()) -> ClosureResult:
    """Measure J from the flowing samples of a run (module docstring).

    Parameters
    ----------
    fields : Fields
    settings : ClosureSettings
    fronts : FrontAnalysis, optional
        Reused if given (else detected with ``front_rule``): it supplies the flowing mask.

    Raises
    ------
    ParameterError
        If the record has no flowing samples to regress on.

    Non-uniformly sampled fields are first put on a uniform grid (:func:`resample_uniform`).
    """
    if fronts is not None and not np.array_equal(resample_uniform(fields).time_s,
                                                    fields.time_s):
        fronts = None           # the flowing mask must be on the resampled grid
    fields = resample_uniform(fields)
    if fields.nt < settings.window_samples + 2:
        raise ParameterError("window_samples", settings.window_samples,
                             f"fewer than the {fields.nt} time samples minus 2")
    if fronts is None:
        fronts = detect_fronts(fields, front_rule)
    c_max_static, spread, c_max_se = static_packing(fields, fronts)
    ref_bins, ref_se_bins = static_reference(fields, fronts.bins)
    reference = settings.reference
    if reference == "auto":
        reference = "per_bin" if static_structure_resolved(fields, fronts.bins) else "global"
    if settings.c_max is not None:
        c_max = settings.c_max
    elif reference == "per_bin":
        c_max = np.where(np.isfinite(ref_bins), ref_bins, c_max_static)
    else:
        c_max = c_max_static

    w, wc = settings.window_samples, settings.c_window
    if fields.nt < wc + 2:
        raise ParameterError("deficit_window_samples", wc,
                             f"fewer than the {fields.nt} time samples minus 2")
    accel, deficit, forcing, c_s = _closure_terms(fields, w, wc, settings.deficit_z_bins, c_max)

    # samples whose stencils stay inside flowing tube bins
    usable = np.zeros(fields.nz, dtype=bool)
    usable[fronts.bins] = True
    # the z stencil of the last tube bin reaches into the cone: drop it
    usable &= np.concatenate([fields.tube_bins()[1:], [False]])
    flowing = fronts.flowing & usable[None, :]
    mask = _erode_mask(flowing, max(w, wc) // 2 + settings.guard_samples, 1)
    if mask.sum() < 20:
        raise ParameterError("fields", f"{int(mask.sum())} flowing samples",
                             "at least 20 flowing samples away from fronts (did the outlet "
                             "open and the grains flow?)")
    # Errors in the regressor bias a least-squares slope towards zero by
    # Σ F² σ_d² / Σ X²; σ_d², the variance of the smoothed c noise, is measured on the static
    # samples before opening (same filter), so it carries the real noise's correlations.
    noise_var_c = _static_noise_variance(fields, c_s, fronts.bins)
    a = accel[mask]
    d = deficit[mask]
    F = forcing[mask]
    X = d * F
    noise_xx_tz = (forcing ** 2) * noise_var_c if settings.correct_attenuation else \
        np.zeros_like(forcing)
    sxx = float(np.dot(X, X))
    sxx_noise = float(np.sum(noise_xx_tz[mask]))
    if sxx_noise > 0.5 * sxx:
        raise ParameterError("fields.particle_fraction", f"c noise {math.sqrt(noise_var_c):.3g} "
                             "after smoothing", "noise well below the flowing deficit (more "
                             "than half of Σ X² would be noise)")
    J = float(np.dot(a, X) / (sxx - sxx_noise))
    attenuation = sxx_noise / sxx
    # Smoothing (discretisation) error: Savitzky–Golay bias grows as window²; J from a
    # narrower window on the same samples gives b ≈ (J_w − J_w')·w²/(w² − w'²), which widens
    # the interval on both sides (it is systematic, invisible to the bootstrap).
    w_alt = max(5, w - 4)
    wc_alt = max(5, wc - 2 * (w - w_alt)) | 1
    if w_alt < w:
        acc2, def2, for2, c2 = _closure_terms(fields, w_alt, wc_alt, settings.deficit_z_bins,
                                              c_max)
        nv2 = _static_noise_variance(fields, c2, fronts.bins) if settings.correct_attenuation \
            else 0.0
        X2 = def2[mask] * for2[mask]
        J_alt = float(np.dot(acc2[mask], X2) / (np.dot(X2, X2) - nv2 * np.sum(for2[mask] ** 2)))
        smoothing_bias = (J - J_alt) * w * w / (w * w - w_alt * w_alt)
    else:
        smoothing_bias = 0.0
    resid = a - J * X
    sst = float(np.sum((a - a.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid ** 2)) / sst if sst > 0 else math.nan
    A = np.vstack([X, np.ones_like(X)]).T
    (ols_slope, ols_icpt), *_ = np.linalg.lstsq(A, a, rcond=None)

    # tile bootstrap: tiles of block_samples × block_bins, resampled i.i.d.
    resid_tz = np.zeros(mask.shape)
    resid_tz[mask] = resid
    if settings.block_samples is None:
        block = max(2 * max(w, settings.c_window), 5 * _autocorr_length(resid_tz, mask))
    else:
        block = settings.block_samples
    block = int(max(1, min(block, fields.nt)))
    nbz = settings.block_bins
    aX_tz = np.where(mask, accel * deficit * forcing, 0.0)
    XX_tz = np.where(mask, (deficit * forcing) ** 2 - noise_xx_tz, 0.0)
    nt_pad = -(-fields.nt // block) * block
    nz_pad = -(-fields.nz // nbz) * nbz

    n_tt, n_g = nt_pad // block, nz_pad // nbz

    def tiles(x):
        """Per-(tile, bin) sums, shape (n_tiles, nbz); tile = (time block, bin group)."""
        x = np.pad(x, ((0, nt_pad - fields.nt), (0, nz_pad - fields.nz)))
        return x.reshape(n_tt, block, n_g, nbz).sum(axis=1).reshape(n_tt * n_g, nbz)

    bin_of = np.tile(np.arange(nz_pad).reshape(n_g, nbz), (n_tt, 1))   # (n_tiles, nbz)
    used = tiles(mask.astype(float)).sum(axis=1) > 0
    tile_aX, tile_XX = tiles(aX_tz)[used].sum(axis=1), tiles(XX_tz)[used].sum(axis=1)
    # The static reference (c_max) is estimated too: its error shifts deficits coherently
    # (all of them, or a whole bin's), which no resampling of flowing samples can see, so each
    # replicate also draws the reference from its sampling law (N += Σ δ a F,
    # D += Σ (2 δ d F² + δ² F²)).
    tile_aF = tiles(np.where(mask, accel * forcing, 0.0))[used]
    tile_dFF = tiles(np.where(mask, deficit * forcing ** 2, 0.0))[used]
    tile_FF = tiles(np.where(mask, forcing ** 2, 0.0))[used]
    bin_of = bin_of[used]
    n_blocks = int(used.sum())
    rng = np.random.default_rng(settings.seed)
    pick = rng.integers(0, n_blocks, size=(settings.n_bootstrap, n_blocks))
    if settings.c_max is not None:
        delta_all = np.zeros((settings.n_bootstrap, nz_pad))
    elif reference == "global":
        delta_all = np.repeat(rng.standard_normal((settings.n_bootstrap, 1)) * c_max_se,
                              nz_pad, axis=1)
    else:
        se = np.zeros(nz_pad)
        se[:fields.nz] = np.nan_to_num(ref_se_bins)
        delta_all = rng.standard_normal((settings.n_bootstrap, nz_pad)) * se[None, :]
    num = np.empty(settings.n_bootstrap)
    den = np.empty(settings.n_bootstrap)
    for r0 in range(0, settings.n_bootstrap, 250):     # chunks bound the memory
        r1 = min(settings.n_bootstrap, r0 + 250)
        dl = delta_all[r0:r1][:, bin_of]                 # (chunk, n_blocks, nbz)
        corr_n = np.einsum("rbk,bk->rb", dl, tile_aF)
        corr_d = np.einsum("rbk,bk->rb", 2.0 * dl, tile_dFF) + \
            np.einsum("rbk,bk->rb", dl * dl, tile_FF)
        pk = pick[r0:r1]
        num[r0:r1] = (tile_aX[pk] + np.take_along_axis(corr_n, pk, axis=1)).sum(axis=1)
        den[r0:r1] = (tile_XX[pk] + np.take_along_axis(corr_d, pk, axis=1)).sum(axis=1)
    ok = den > 0
    boots = num[ok] / den[ok]
    alpha = 1.0 - settings.confidence
    ci = (float(np.percentile(boots, 100 * alpha / 2)) - abs(smoothing_bias),
          float(np.percentile(boots, 100 * (1 - alpha / 2))) + abs(smoothing_bias))

    # free monotone closure: weighted isotonic regression of a/F on the deficit, weights F²
    keep = np.abs(F) > 1e-9
    order = np.argsort(d[keep], kind="mergesort")
    d_sorted = d[keep][order]
    y = (a[keep] / F[keep])[order]
    wts = (F[keep] ** 2)[order]
    phi = isotonic_regression(np.ascontiguousarray(y), np.ascontiguousarray(wts))
    resid_iso = a[keep][order] - phi * F[keep][order]
    sst_k = float(np.sum((a[keep] - a[keep].mean()) ** 2))
    r2_iso = 1.0 - float(np.sum(resid_iso ** 2)) / sst_k if sst_k > 0 else math.nan

    return ClosureResult(j_closure=J, j_ci=ci, r2=r2, n_samples=int(mask.sum()),
                         n_blocks=n_blocks, block_samples=block, c_max=float(c_max_static
                                                                             if settings.c_max
                                                                             is None else
                                                                             settings.c_max),
                         attenuation_correction=float(attenuation),
                         smoothing_bias=float(smoothing_bias),
                         c_noise_smoothed=float(math.sqrt(noise_var_c)),
                         c_max_spread=spread, c_max_se=float(c_max_se), ols_slope=float(ols_slope),
                         ols_intercept_m_s2=float(ols_icpt), deficit=d, forcing_m_s2=F,
                         regressor_m_s2=X, acceleration_m_s2=a, isotonic_deficit=d_sorted,
                         isotonic_phi=phi, r2_isotonic=r2_iso, settings=settings, mask=mask,
                         reference=reference)


# ---------------------------------------------------------------------------- stability
def subsample_fields(fields: Fields, stride: int) -> Fields:
    """Every ``stride``-th time sample (as if the run had sampled less often)."""
    require_range("stride", stride, 1, max(1, fields.nt // 8))
    sl = slice(None, None, stride)
    return fields.replace(time_s=fields.time_s[sl],
                          particle_fraction=fields.particle_fraction[sl],
                          grain_velocity_m_s=fields.grain_velocity_m_s[sl],
                          pressure_pa=fields.pressure_pa[sl],
                          air_flux_m_s=None, probes={})


def rebin_fields(fields: Fields, factor: int) -> Fields:
    """Merge ``factor`` adjacent bins: c and p averaged, v volume-weighted (Σ c v / Σ c)."""
    require_range("factor", factor, 1, max(1, fields.nz // 5))
    nz = (fields.nz // factor) * factor

    def merge(x):
        return x[:, :nz].reshape(x.shape[0], nz // factor, factor)

    c = merge(fields.particle_fraction)
    v = merge(fields.grain_velocity_m_s)
    c_mean = c.mean(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        v_mean = np.where(c.sum(axis=2) > 0, (c * v).sum(axis=2) / c.sum(axis=2), v.mean(axis=2))
    return fields.replace(z_m=fields.z_m[:nz].reshape(-1, factor).mean(axis=1),
                          bin_width_m=fields.bin_width_m * factor,
                          particle_fraction=c_mean, grain_velocity_m_s=v_mean,
                          pressure_pa=merge(fields.pressure_pa).mean(axis=2),
                          air_flux_m_s=None)


def j_stability(fields: Fields, strides=(1, 2, 4), bin_factors=(1, 2),
                settings: ClosureSettings = ClosureSettings(),
                front_rule: FrontRule = FrontRule()) -> list[dict]:
    """J recomputed for every (time stride, bin factor): rows of stride, factor, J, CI, R².

    Settings that fail (too few samples after coarsening) are reported with ``error``.
    """
    rows = []
    fields = resample_uniform(fields)
    for f in bin_factors:
        for s in strides:
            row = {"stride": int(s), "bin_factor": int(f),
                   "sample_interval_s": fields.sample_interval_s * s,
                   "bin_width_m": fields.bin_width_m * f}
            try:
                binned = rebin_fields(fields, f) if f > 1 else fields
                sub = subsample_fields(binned, s) if s > 1 else binned
                res = extract_closure(sub, settings, front_rule=front_rule)
                row.update(j_closure=res.j_closure, j_ci=list(res.j_ci), r2=res.r2,
                           n_samples=res.n_samples)
            except ParameterError as err:
                row.update(j_closure=math.nan, j_ci=[math.nan, math.nan], r2=math.nan,
                           n_samples=0, error=str(err))
            rows.append(row)
    return rows
