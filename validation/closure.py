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

Release phases (Lagrangian slabs, ``slabs.npz``; :func:`slab_closure`)
-----------------------------------------------------------------------
The pooled regression above averages every flowing sample; but a section also runs
stick-slip (a of either sign at any deficit) and outlet-limited (a ≈ 0 while c_max − c
grows), and it decelerates at blockage — none of which the closure describes. The
Lagrangian estimator fits the closure only where it applies, on slabs that carry their own
static reference (validation/slabs.py): a = d v_k/dt is the material acceleration (no
v ∂v/∂z), c_max − c = c_ref,k (1 − H_ref,k/H_k) (no frozen packing structure), and
g_eff = g + F_air/M from the exact air force (``drive="force"``) or g − ∂p/∂z/(ρc).

*Smoothing.* v, a = dv/dt, the depths and the drive are Savitzky–Golay smoothed (quadratic,
``window_samples``). *Noise levels* σ_v, σ_a come from the samples before the outlet opens
(else the quietest fifth of the record), σ_d from the rest stretches below.

*Cycles.* A cycle is a maximal stretch in which some usable slab moves, |v| > 5 σ_v (gaps
shorter than a window joined). Its rest reference H_ref,k is the mean spacing over up to
``reference_samples`` rest samples ending two windows before the first motion.
With ``cycles="forcing"`` (or ``"auto"`` on a record whose outlet pressure falls by more
than half its range at least twice) the cycles are the forcing's instead: each starts at the outlet's opening or at a fall of the outlet pressure
(suction begins: the drive steps up) and runs to the next such instant; its reference is
the held state just before it, the ``reference_samples`` samples ending half a window
before the step. Why: a forced column held by injection creeps (|v| of a few 5 σ_v while the
outlet is held), so motion alone merges every cycle into one and finds no rest; the step
of the drive is known exactly, and the bed it releases is the one the injection held.
Why two windows: the 5 σ crossing lags the true onset; a reference taken after the outlet
has started already holds part of the deficit and biases J up. Why per cycle
(``reference="cycle"``): after a blockage the bed re-settles; a bed at rest is, by
definition, at its static packing, so each release is measured from its own rest state
(``"tag"`` keeps the first rest for every cycle, for a bed that stays loose).
With ``cycles="opening"`` (the DEM settings) a cycle starts at each opening of the outlet:
the one from the plugged rest, and with ``protocol.releases`` > 1 each reopening of the
arch after a blocked stage; it ends at the first change of the forcing or the next closing,
and its reference is the rest just before it. Why: those rests, unlike an air-held stop,
carry the bed's weight on contacts (arch, cone and wall), the state the closure starts from;
several per bed give each bed's J an error from its own events.
``rests`` keeps every release, the plugged one alone (``"plug"``) or the arch-blocked ones
(``"arch"``): the two rests need not hold the bed alike (a poured bed hangs on its wall; a
column stopped by an arch after flowing rests on it), so each can be fitted on its own.
A slab is usable while it and its two neighbours hold every bead they had at tagging (the
spacing uses the neighbours), half a window inside that span; the end slabs have no
spacing.

*The phase of a slab in a cycle* starts at the decompaction front's passage — its first
sample above 5 σ_v, backed up by one window (``backtrack_samples``) so that the crossing,
where noise decides, is not the phase's edge; before the passage the slab is at rest and
a ≈ X ≈ 0, consistent with the closure. It ends at the first of:

1. **the speed stops growing**: a < ``stop_fraction`` × its peak so far (once that peak is
   above 5 σ_a). This also cuts a blockage front (deceleration, a < 0) and the start of a
   stick-slip stall. Why a fraction and not a = 0: the tail where a → 0 carries little
   leverage, and the regimes that follow set in at a ≈ 0, where noise decides the crossing.
2. **the outlet takes over**: for ``takeover_samples`` consecutive samples, a < ½ J₀ X while
   X > 5 σ_X — the deficit is open, yet the grains accelerate at less than half what the
   closure says (the outlet, not the weight, sets the flow). J₀ is a first pass with this
   cut replaced by "X rises while a falls". Why a factor 2: only a gross failure cuts; a
   milder departure from the linear form stays in the fit and shows in the diagnostics
   below, so the cut cannot hide a wrong form.
3. **the slab leaves**: it or a neighbour loses beads into the cone (or the record ends).

The last half window plus ``guard_samples`` before the end are dropped (their smoothed a
already sees the regime that ended the phase). A phase is kept if it is at least
``min_phase_samples`` long and X rose above 5 σ_X in it — a cut on the regressor, not on a,
since selecting on the response would bias the slope.

*Fits.* J = Σ a X / Σ (X² − σ_X²) through the origin (σ_X² = g² σ_d² removes the
attenuation by deficit noise), R² on the phase samples; beside it the free monotone fit
a ≈ φ(c_max − c) g_eff by ``scipy.optimize.isotonic_regression`` of a/g on the deficit with
weights g², its R², and both forms' held-out R² (folds of whole events): the monotone form
is needed only if it predicts held-out events better. The smoothing bias b (Richardson, a
window 4 samples narrower on the same phases) is removed from J and half of it widens the
interval.

*Intervals.* The independent units are release events (run × cycle): the slabs of one
event share a rest reference, a drive history and correlated noise. Events are resampled
with replacement (studentized bootstrap of the ratio; cluster-robust standard error);
with fewer than 3 events the (event, slab) phases are the clusters. With 3 or more runs
that hold several events each (``protocol.releases`` > 1) the runs are the clusters
instead: a bed's events share its packing, so they are not independent of each other, and
the interval must carry the bed-to-bed spread. With fewer than
``FEW_CLUSTERS`` clusters the interval is Student's t on n − 1 dof (three seeds of one
release each: t₀.₉₇₅ = 4.3). Per-run and per-event
estimates are tested for consistency by χ² against the pooled J (a group's error: its own
cluster SE if it has ≥ 4 clusters, at least its share of the whole record's precision, ⊕
its own smoothing bias). Runs of several events each are also tested against their own
events' spread (``runs_anova``: one-way ANOVA F of the per-event J by run), which needs no
error model: the χ² asks whether the runs differ by more than their errors say, the F
whether they differ by more than a run's own events do. Stability (:func:`slab_stability`):
time stride ×2 (window halved, same smoothing time), slab width ×2 (adjacent slabs
merged), two disjoint halves of the runs (or alternate cycles of one run). Form
(:func:`j_dependence`): J in quantile bins of the drive g_eff, the velocity, the deficit and
the phase progress, with a χ² of constancy and a weighted trend — a J that depends on the
drive, the velocity or the phase shows here.

Locality
--------
The closure is local: a slab's acceleration answers to its own deficit. In a section shorter
than a few Janssen lengths R/(2μK) the wall carries the column's weight and redistributes
it, so a slab may answer to the dilation around it instead. ``deficit_length_m`` ℓ tests
this: each slab's deficit becomes its exp(−|Δz|/ℓ)-weighted average over the usable slabs at
the same instant (:func:`nonlocal_deficit`), and everything else is unchanged.
:func:`locality_profile` fits J at several ℓ on groups of runs that differ in section length.
A local closure gives one J for every length at ℓ = 0; a non-local one gives J that falls
with the section at ℓ = 0 and agree at its own ℓ, where the held-out R² is also largest.
Why held-out R² to choose ℓ: it compares the forms on release events the fit has not seen,
so a larger family cannot win by fitting noise; agreement across lengths is then the test.

The plug form
-------------
``form="plug"`` fits the other end of that range, ℓ → ∞ with the weight taken out: the
column held by its walls accelerates as one body under the part of the drive that has
changed since its rest,

    a_k = η (ḡ_eff − ḡ_eff,ref),   ḡ_eff = g + Σ F_air / Σ M over the slabs holding their beads,

the same instant for every slab k; ḡ_eff,ref is the mean over the cycle's rest samples (the
reference of the deficit). η is the fraction of the extra air force that becomes bed
momentum; the rest goes into wall friction and the cone. Why this form: a column shorter
than a few Janssen lengths R/(2μK) hangs its whole weight on the wall, so neither the
weight nor a slab's own dilation can drive it; a change of the air force is what releases
it, and the column answers to it as a whole. Where the local closure gives a J that falls
as 1/L with the section (a ∝ ΔF_air/M ∝ 1/L at the same outlet pressure, while the deficits
grow with L), the plug form gives one η for every length if it is the right one. In the
estimator the deficit is then 1 on the release samples and the drive is the excess
ḡ_eff − ḡ_eff,ref; the phases, intervals, stability and campaign pooling are unchanged, and
the monotone fit has nothing to order (one deficit).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
from numba import njit
from scipy import signal as sp_signal

from continuum.fields import Fields
from continuum.relations import GRAVITY_M_S2
from continuum.validate import ParameterError, require_choice, require_range

from .fronts import FrontAnalysis, FrontRule, detect_fronts

__all__ = ["ClosureSettings", "ClosureResult", "extract_closure", "isotonic_regression",
           "static_packing", "j_stability", "resample_uniform", "subsample_fields", "rebin_fields",
           "material_acceleration",
           # release phases on Lagrangian slabs
           "ReleaseSettings", "ReleaseSamples", "SlabClosureResult", "GroupEstimate",
           "ConsistencyTest", "Dependence", "SlabStability", "StabilityRow", "CampaignPoint",
           "CampaignClosure", "release_samples", "moving_samples", "release_mask",
           "fit_release", "isotonic_closure", "j_dependence", "slab_closure",
           "pooled_slab_regression", "slab_stability", "campaign_closure", "forcing_cycles",
           "opening_cycle", "DEM_RELEASE_SETTINGS", "nonlocal_deficit", "LocalityGroup",
           "LocalityRow", "LocalityProfile", "locality_profile", "PowerLaw", "plug_drive",
           "FORMS", "FORM_SYMBOL", "FORM_EQUATION"]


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


# ============================================================================ release phases
# The Lagrangian, phase-aware estimator (module docstring, "Release phases").

FORMS = ("closure", "plug")
# which releases of a run the DEM settings fit (ReleaseSettings.rests)
RESTS = ("all", "plug", "arch")
# the fitted slope's name and the form, per ReleaseSettings.form
FORM_SYMBOL = {"closure": "J", "plug": "η"}
FORM_EQUATION = {"closure": "a = J (c_max − c) g_eff",
                 "plug": "a = η (ḡ_eff − ḡ_eff,ref)"}


@dataclasses.dataclass(frozen=True)
class ReleaseSettings:
    """Settings of the release-phase estimator on Lagrangian slabs (module docstring).

    Attributes
    ----------
    window_samples : int
        Savitzky–Golay window (odd, samples) for v, a = dv/dt, depths and drive.
    guard_samples : int
        Samples dropped before a phase's end beyond half a window (the smoothed a there
        already sees the regime that ended it).
    rest_sigma : float
        A slab moves when its smoothed speed exceeds ``rest_sigma`` × the rest noise.
    stop_fraction : float
        The speed has stopped growing when a falls below this fraction of its peak so far.
    takeover_samples : int or None
        Consecutive samples with X rising while a falls that mark the outlet taking over
        (None → half a window + 1).
    min_phase_samples : int
        Shortest phase kept (samples).
    cycles : {"auto", "motion", "forcing", "opening"}
        Cycles from the slabs' motion, from the outlet forcing, or the outlet's openings
        alone: the release from the plugged rest, and with ``protocol.releases`` > 1 the
        release from each blocked rest, each to the first change of the forcing or the next
        closing (module docstring).
    phase_end : {"rules", "velocity_peak"}
        End a phase by the three cuts of the module docstring, or at the slab's largest speed
        in the cycle (the speed stops growing; only the slab leaving cuts earlier). The
        second is the rule for DEM records: their a is noisy from the first sample (the
        skeleton's elastic release), so "a below a fraction of its peak so far" fires in
        the first milliseconds.
    reference : {"cycle", "tag"}
        Rest spacing H_ref from the rest just before each release, or from the rest before the
        first one.
    reference_samples : int
        Rest samples averaged for H_ref.
    drive : {"force", "gradient"}
        g_eff from the exact air force on the slab's beads, or from ∂p/∂z at the centroid.
    interval : {"studentized", "percentile"}
        Bootstrap interval over release events.
    deficit_length_m : float
        0 for the paper's local closure. A positive ℓ replaces each slab's deficit by its
        average over the slabs around it at the same instant, weighted by exp(−|Δz|/ℓ)
        (:func:`nonlocal_deficit`; module docstring, "Locality").
    form : {"closure", "plug"}
        The paper's a = J (c_max − c) g_eff, or the plug form a = η (ḡ_eff − ḡ_eff,ref)
        (module docstring, "The plug form"; the fitted slope is then η).
    rests : {"all", "plug", "arch"}
        With ``cycles="opening"``: every release, only the one from the plugged rest, or only
        those from an arch-blocked rest (``protocol.releases`` > 1; module docstring).
    """

    window_samples: int = 7
    guard_samples: int = 2
    rest_sigma: float = 5.0
    stop_fraction: float = 0.2
    takeover_samples: int | None = None
    min_phase_samples: int = 5
    start_guard_samples: int | None = None
    cycles: str = "motion"
    phase_end: str = "rules"
    reference: str = "cycle"
    reference_samples: int = 10
    reference_gap_samples: int | None = None
    drive: str = "force"
    interval: str = "studentized"
    n_bootstrap: int = 2000
    confidence: float = 0.95
    seed: int = 0
    deficit_length_m: float = 0.0
    form: str = "closure"
    rests: str = "all"

    def __post_init__(self):
        require_range("window_samples", self.window_samples, 5, 10_001)
        if self.window_samples % 2 == 0:
            raise ParameterError("window_samples", self.window_samples, "an odd integer ≥ 5")
        require_range("deficit_length_m", self.deficit_length_m, 0.0, 10.0)
        require_range("guard_samples", self.guard_samples, 0, 10_000)
        require_range("rest_sigma", self.rest_sigma, 1.0, 100.0)
        require_range("stop_fraction", self.stop_fraction, 0.0, 0.9)
        if self.start_guard_samples is not None:
            require_range("start_guard_samples", self.start_guard_samples, 0, 10_000)
        if self.takeover_samples is not None:
            require_range("takeover_samples", self.takeover_samples, 2, 10_000)
        require_range("min_phase_samples", self.min_phase_samples, 3, 10_000)
        require_choice("cycles", self.cycles, ("auto", "motion", "forcing", "opening"))
        require_choice("reference", self.reference, ("cycle", "tag"))
        require_choice("phase_end", self.phase_end, ("rules", "velocity_peak"))
        require_range("reference_samples", self.reference_samples, 1, 100_000)
        if self.reference_gap_samples is not None:
            require_range("reference_gap_samples", self.reference_gap_samples, 0, 100_000)
        require_choice("drive", self.drive, ("force", "gradient"))
        require_choice("interval", self.interval, ("studentized", "percentile"))
        require_choice("form", self.form, FORMS)
        require_choice("rests", self.rests, RESTS)
        if self.rests != "all" and self.cycles != "opening":
            raise ParameterError("rests", self.rests,
                                 "'all' unless cycles = 'opening' (the rests are the openings')")
        if self.form == "plug" and self.deficit_length_m > 0:
            raise ParameterError("deficit_length_m", self.deficit_length_m,
                                 "0 with form='plug' (the plug form has no deficit)")
        require_range("n_bootstrap", self.n_bootstrap, 100, 1_000_000)
        require_range("confidence", self.confidence, 0.5, 1.0, hi_open=True)

    def to_mapping(self) -> dict:
        return _mapping(self)

    @property
    def guard(self) -> int:
        return self.window_samples // 2 + self.guard_samples

    @property
    def gap(self) -> int:
        return 2 * self.window_samples if self.reference_gap_samples is None \
            else self.reference_gap_samples

    @property
    def start_guard(self) -> int:
        return self.window_samples // 2 if self.start_guard_samples is None \
            else self.start_guard_samples

    @property
    def takeover(self) -> int:
        return self.takeover_samples or self.window_samples // 2 + 1


# What a DEM run is analysed with: the releases from the plugged rest and from the
# arch-blocked rests (beds whose contacts carry their weight, the closure's static packing),
# ended at each slab's largest speed — a DEM record's a is noisy from its first sample, and
# the releases that follow an air-held stop start with a ≈ Δg_eff at zero deficit (the
# closure's form does not hold there; the forced cycles are fitted beside it with
# ``cycles="forcing"`` to show it).
DEM_RELEASE_SETTINGS = ReleaseSettings(window_samples=11, cycles="opening",
                                       phase_end="velocity_peak")


def run_release_settings(slabs) -> tuple[ReleaseSettings, str]:
    """The settings one run's J is quoted with, and which releases they fit: on a run with
    several releases (``protocol.releases``) its arch-blocked ones (``rests="arch"``, the J
    the README gives for the intermittent flow: the releases from the plugged rest follow
    another law), else :data:`DEM_RELEASE_SETTINGS`. ``slabs``: a :class:`Slabs`."""
    opens = np.atleast_1d(np.asarray(slabs.extra.get("outlet_open_times_s", []), dtype=float))
    if opens.size > 1:
        return (dataclasses.replace(DEM_RELEASE_SETTINGS, rests="arch"),
                f"the {opens.size - 1} arch-blocked releases")
    return DEM_RELEASE_SETTINGS, "release phases"


def _mapping(obj):
    """A frozen result as JSON types (arrays → lists, NaN → None), nested results included."""
    from continuum.files import jsonable
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not f.name.startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_mapping(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): _mapping(v) for k, v in obj.items()}
    return jsonable(obj)


@dataclasses.dataclass(frozen=True)
class ReleaseSamples:
    """The samples of every release phase of one or several runs, flat arrays (n,).

    ``event`` numbers the release events (run × cycle) 0..n_events−1; ``event_run`` and
    ``event_cycle`` (n_events,) say which; ``phase`` numbers the (event, slab) phases.
    Units: a, g_eff, X in m/s², v in m/s, t in s; deficit and progress dimensionless
    (progress = time since the phase's start over its length).
    """

    acceleration_m_s2: np.ndarray
    deficit: np.ndarray
    drive_m_s2: np.ndarray
    velocity_m_s: np.ndarray
    time_s: np.ndarray
    progress: np.ndarray
    slab: np.ndarray
    event: np.ndarray
    phase: np.ndarray
    event_run: np.ndarray
    event_cycle: np.ndarray
    phase_end_reason: tuple = ()     # per phase: why it ended (module docstring)
    runs: tuple = ()                 # sources
    regressor_noise_var: np.ndarray | None = None   # (n,) variance of X's noise, (m/s²)²
    cycles_without_rest: int = 0     # moving stretches skipped: no rest to take H_ref from

    @property
    def noise_var(self) -> np.ndarray:
        return np.zeros(self.n) if self.regressor_noise_var is None \
            else self.regressor_noise_var

    @property
    def regressor_m_s2(self) -> np.ndarray:
        """X = (c_max − c) g_eff (NaN-free on release samples)."""
        return self.deficit * self.drive_m_s2

    @property
    def n(self) -> int:
        return int(self.acceleration_m_s2.size)

    @property
    def n_events(self) -> int:
        return int(self.event_run.size)

    def to_mapping(self) -> dict:
        """Counts and the event table (the sample arrays are left out)."""
        return {"n_samples": self.n, "n_events": self.n_events,
                "cycles_without_rest": self.cycles_without_rest,
                "n_phases": int(np.unique(self.phase).size) if self.n else 0,
                "event_run": _mapping(self.event_run), "event_cycle": _mapping(self.event_cycle),
                "runs": list(self.runs)}

    def select(self, keep_events) -> "ReleaseSamples":
        """The samples of the given events (renumbered 0..)."""
        keep_events = np.asarray(keep_events, dtype=int)
        remap = np.full(self.n_events, -1)
        remap[keep_events] = np.arange(keep_events.size)
        m = remap[self.event] >= 0
        phases, new_phase = np.unique(self.phase[m], return_inverse=True)
        reasons = tuple(self.phase_end_reason[p] for p in phases) if self.phase_end_reason \
            else ()
        return dataclasses.replace(
            self, acceleration_m_s2=self.acceleration_m_s2[m], deficit=self.deficit[m],
            drive_m_s2=self.drive_m_s2[m], velocity_m_s=self.velocity_m_s[m],
            time_s=self.time_s[m], progress=self.progress[m], slab=self.slab[m],
            event=remap[self.event[m]], phase=new_phase, regressor_noise_var=self.noise_var[m],
            event_run=self.event_run[keep_events],
            event_cycle=self.event_cycle[keep_events], phase_end_reason=reasons)

    @staticmethod
    def concatenate(parts) -> "ReleaseSamples":
        """Pool several runs' samples (events and phases renumbered, runs indexed in order)."""
        parts = list(parts)
        if not parts:
            raise ParameterError("runs", 0, "at least one run with release phases")
        ev_off = ph_off = 0
        cols = {k: [] for k in ("acceleration_m_s2", "deficit", "drive_m_s2", "velocity_m_s",
                                "time_s", "progress", "slab", "event", "phase")}
        ev_run, ev_cycle, reasons, runs, nv = [], [], [], [], []
        for r, p in enumerate(parts):
            nv.append(p.noise_var)
            for k in cols:
                x = getattr(p, k)
                cols[k].append(x + ev_off if k == "event" else x + ph_off if k == "phase" else x)
            ev_run.append(np.full(p.n_events, r))
            ev_cycle.append(p.event_cycle)
            reasons.extend(p.phase_end_reason)
            runs.extend(p.runs or ("",))
            ev_off += p.n_events
            ph_off += int(p.phase.max()) + 1 if p.n else 0
        return ReleaseSamples(**{k: np.concatenate(v) for k, v in cols.items()},
                              event_run=np.concatenate(ev_run),
                              event_cycle=np.concatenate(ev_cycle),
                              phase_end_reason=tuple(reasons), runs=tuple(runs),
                              regressor_noise_var=np.concatenate(nv),
                              cycles_without_rest=sum(p.cycles_without_rest for p in parts))


def _uniform_slabs(slabs):
    """Slabs on a uniform time grid (median interval; linear interpolation, as
    :func:`resample_uniform` for fields)."""
    t = slabs.time_s
    dt = np.diff(t)
    if np.allclose(dt, dt.mean(), rtol=1e-3, atol=0.0):
        return slabs
    step = float(np.median(dt))
    grid = t[0] + step * np.arange(int(np.floor((t[-1] - t[0]) / step)) + 1)
    k = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, t.size - 2)
    w = (grid - t[k]) / (t[k + 1] - t[k])

    def lin(x):
        ww = w.reshape((-1,) + (1,) * (x.ndim - 1))
        return (1.0 - ww) * x[k] + ww * x[k + 1]

    return slabs.replace(time_s=grid, depth_m=lin(slabs.depth_m),
                         velocity_m_s=lin(slabs.velocity_m_s), air_force_n=lin(slabs.air_force_n),
                         pressure_gradient_pa_m=lin(slabs.pressure_gradient_pa_m),
                         count=np.minimum(slabs.count[k], slabs.count[k + 1]),
                         outlet_pressure_pa=lin(slabs.outlet_pressure_pa))


def _runs_of(flag):
    """(start, stop) of the runs of True in a 1-D bool array."""
    f = np.concatenate([[False], flag, [False]]).astype(np.int8)
    d = np.diff(f)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


@dataclasses.dataclass(frozen=True)
class _Terms:
    v: np.ndarray          # (nt, ns) smoothed velocity
    a: np.ndarray          # (nt, ns) dv/dt
    d: np.ndarray          # (nt, ns) deficit (NaN outside cycles)
    g: np.ndarray          # (nt, ns) drive
    usable: np.ndarray     # (nt, ns) slab and its neighbours valid, stencils inside
    cycles: tuple          # ((ref0, ref1, m0, m1), ...) sample indices
    sigma_v: float
    sigma_a: float
    v_on: float
    sigma_d: float = 0.0   # deficit noise, from the rest stretches
    skipped: int = 0       # moving stretches without a rest before them


def _slab_terms(slabs, settings: ReleaseSettings, window: int | None = None,
                cycles=None, rest=None) -> _Terms:
    """Smoothed kinematics, the per-cycle Lagrangian deficit and the drive (module docstring)."""
    from .slabs import centroid_spacing, drive_m_s2
    w = window or settings.window_samples
    h = w // 2
    if slabs.nt < w + 2:
        raise ParameterError("window_samples", w, f"fewer than the {slabs.nt} samples minus 2")
    dt = slabs.sample_interval_s
    sg = sp_signal.savgol_filter
    v_s = sg(slabs.velocity_m_s, w, 2, axis=0, mode="interp")
    a = sg(slabs.velocity_m_s, w, 2, deriv=1, delta=dt, axis=0, mode="interp")
    z_s = sg(slabs.depth_m, w, 2, axis=0, mode="interp")
    H = centroid_spacing(z_s)
    valid = slabs.valid()
    # a slab is usable while it and both neighbours hold their beads, h samples inside
    ok = valid.copy()
    ok[:, 1:-1] &= valid[:, :-2] & valid[:, 2:]
    ok[:, [0, -1]] = False
    ok = _erode_time(ok, h)
    if rest is None:
        pre = slabs.time_s < slabs.outlet_open_time_s if math.isfinite(slabs.outlet_open_time_s) \
            else np.zeros(slabs.nt, dtype=bool)
        pre[:h] = False
        if pre.sum() >= 4:
            rest_v, rest_a = v_s[pre][ok[pre]], a[pre][ok[pre]]
        else:       # no record before opening: the quietest fifth of the record
            quiet = np.max(np.where(ok, np.abs(v_s), 0.0), axis=1)
            sel = quiet <= np.quantile(quiet, 0.2)
            rest_v, rest_a = v_s[sel][ok[sel]], a[sel][ok[sel]]
        sigma_v = 1.4826 * float(np.median(np.abs(rest_v - np.median(rest_v)))) if rest_v.size \
            else 0.0
        sigma_a = 1.4826 * float(np.median(np.abs(rest_a - np.median(rest_a)))) if rest_a.size \
            else 0.0
    else:
        sigma_v, sigma_a = rest
    v_on = max(settings.rest_sigma * sigma_v, 1e-7)
    skipped = 0
    if cycles is None and settings.cycles == "opening":
        cycles = opening_cycle(slabs, h, settings.reference_samples)
        if not cycles:
            raise ParameterError("cycles", "opening", "a record that starts at rest before the "
                                 "outlet opens")
    if cycles is None and settings.cycles in ("auto", "forcing"):
        cycles = forcing_cycles(slabs, h, settings.reference_samples)
        if not cycles and settings.cycles == "forcing":
            raise ParameterError("cycles", "forcing", "a record whose outlet pressure is forced "
                                 "(it falls by more than half its range at least twice)")
        cycles = cycles or None
    if cycles is None:
        moving = np.any(ok & (np.abs(v_s) > v_on), axis=1)
        spans = _runs_of(moving)
        merged = []
        for s0, s1 in spans:               # gaps shorter than a window are one cycle
            if merged and s0 - merged[-1][1] < w:
                merged[-1] = (merged[-1][0], s1)
            else:
                merged.append((s0, s1))
        cycles, prev_end, skipped = [], 0, 0
        for m0, m1 in merged:
            ref1 = m0 - h - settings.gap
            ref0 = max(prev_end + h, ref1 - settings.reference_samples)
            if ref1 - ref0 >= 1:
                cycles.append((int(ref0), int(ref1), int(m0), int(m1)))
            else:
                skipped += 1
            prev_end = m1
        cycles = tuple(cycles)
    d = np.full(H.shape, np.nan)
    tag_ref = None
    for i, (r0, r1, m0, m1) in enumerate(cycles):
        with warnings.catch_warnings():      # the end slabs have no spacing: all NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            ref = np.nanmean(H[r0:r1], axis=0)
        if settings.reference == "tag":
            tag_ref = ref if tag_ref is None else tag_ref
            ref = tag_ref
        stop = cycles[i + 1][0] if i + 1 < len(cycles) else slabs.nt
        d[r0:stop] = slabs.reference_fraction[None, :] * (1.0 - ref[None, :] / H[r0:stop])
    if settings.deficit_length_m > 0:
        d = nonlocal_deficit(d, z_s, ok, settings.deficit_length_m)
    rest_d = [d[r0:r1][ok[r0:r1]] for r0, r1, _, _ in cycles]
    rest_d = np.concatenate(rest_d) if rest_d else np.zeros(0)
    rest_d = rest_d[np.isfinite(rest_d)]
    sigma_d = 1.4826 * float(np.median(np.abs(rest_d - np.median(rest_d)))) if rest_d.size \
        else 0.0
    if settings.drive == "force":
        g = drive_m_s2(slabs, source="force")
    else:
        c = slabs.reference_fraction[None, :] - np.nan_to_num(d)
        g = drive_m_s2(slabs, particle_fraction=c, source="gradient")
    g = sg(g, w, 2, axis=0, mode="interp")
    if settings.form == "plug":
        d, g, sigma_d = np.where(np.isfinite(d), 1.0, np.nan), \
            plug_drive(g, slabs.mass_kg, valid, cycles), 0.0
    return _Terms(v=v_s, a=a, d=d, g=g, usable=ok, cycles=cycles, sigma_v=sigma_v,
                  sigma_a=sigma_a, v_on=v_on, sigma_d=sigma_d, skipped=skipped)


def plug_drive(drive, mass_kg, valid, cycles) -> np.ndarray:
    """The plug form's drive (module docstring), (nt, ns) m/s²: the mass-weighted mean of
    ``drive`` (g_eff per slab) over the slabs that hold their beads (``valid``), minus its
    mean over each cycle's rest samples (from that rest to the next cycle's), the same for
    every slab; NaN outside the cycles."""
    m = np.where(valid, mass_kg[None, :], 0.0)
    total = m.sum(axis=1)
    bed = np.divide((np.nan_to_num(drive) * m).sum(axis=1), total,
                    out=np.full(total.shape, np.nan), where=total > 0)
    excess = np.full(bed.shape, np.nan)
    for i, (r0, r1, _, _) in enumerate(cycles):
        stop = cycles[i + 1][0] if i + 1 < len(cycles) else bed.size
        excess[r0:stop] = bed[r0:stop] - np.nanmean(bed[r0:r1])
    return np.repeat(excess[:, None], drive.shape[1], axis=1)


@njit(cache=True)
def _nonlocal_deficit_kernel(d, z, usable, length):
    nt, ns = d.shape
    out = np.full((nt, ns), np.nan)
    for i in range(nt):
        for k in range(ns):
            if not usable[i, k] or not np.isfinite(d[i, k]):
                continue
            num = 0.0
            den = 0.0
            for j in range(ns):
                if usable[i, j] and np.isfinite(d[i, j]):
                    w = math.exp(-abs(z[i, j] - z[i, k]) / length)
                    num += w * d[i, j]
                    den += w
            out[i, k] = num / den
    return out


def nonlocal_deficit(deficit, depth_m, usable, length_m: float) -> np.ndarray:
    """Each slab's deficit averaged over the usable slabs at the same instant with weights
    exp(−|z_j − z_k|/ℓ), normalised over the slabs present (a slab near an end of the column
    averages over one side only). ℓ → 0 returns the local deficit; NaN where the slab is not
    usable or has no deficit.

    Parameters
    ----------
    deficit, depth_m, usable : (nt, ns) arrays
        c_max − c per slab, centroid depth in m, and where the slab may be used.
    length_m : float
        ℓ, m (> 0).
    """
    return _nonlocal_deficit_kernel(np.asarray(deficit, dtype=np.float64),
                                    np.asarray(depth_m, dtype=np.float64),
                                    np.asarray(usable, dtype=np.bool_), float(length_m))


def forcing_cycles(slabs, half_window: int, reference_samples: int) -> tuple:
    """Cycles (ref0, ref1, start, end) of a forced record (module docstring), or () when the
    outlet pressure is not forced: a start at the opening and at every fall of the outlet
    pressure by more than half its range after it; its reference ends half a window before."""
    p = np.asarray(slabs.outlet_pressure_pa, dtype=float)
    t = slabs.time_s
    span = float(np.max(p) - np.min(p)) if p.size else 0.0
    if span <= 0.0:
        return ()
    falls = np.flatnonzero(np.diff(p) < -0.5 * span) + 1
    if falls.size < 2:
        return ()
    starts = list(falls)
    if math.isfinite(slabs.outlet_open_time_s):
        opening = int(np.searchsorted(t, slabs.outlet_open_time_s))
        if opening < starts[0] - half_window:
            starts.insert(0, opening)
    out, prev = [], 0
    for i, m0 in enumerate(starts):
        m1 = starts[i + 1] if i + 1 < len(starts) else t.size
        ref1 = m0 - half_window
        ref0 = max(prev, ref1 - reference_samples)
        if ref1 - ref0 >= 1:
            out.append((int(ref0), int(ref1), int(m0), int(m1)))
        prev = m0
    return tuple(out)


def opening_cycle(slabs, half_window: int, reference_samples: int) -> tuple:
    """The cycles (ref0, ref1, start, end) of the releases from a held rest: from the
    outlet's opening — and from every reopening of a run with ``protocol.releases`` > 1
    (``slabs.extra["outlet_open_times_s"]``), whose rest is the blocked stage before it — to
    the first change of the outlet pressure after it, the next closing or the record's end;
    each reference is the rest just before its opening. () when the record starts open."""
    t = slabs.time_s
    if not math.isfinite(slabs.outlet_open_time_s):
        return ()
    opens = np.atleast_1d(np.asarray(slabs.extra.get("outlet_open_times_s",
                                                     [slabs.outlet_open_time_s]), dtype=float))
    closes = np.atleast_1d(np.asarray(slabs.extra.get("outlet_close_times_s", []), dtype=float))
    p = np.asarray(slabs.outlet_pressure_pa, dtype=float)
    span = float(np.max(p) - np.min(p)) if p.size else 0.0
    changes = np.flatnonzero(np.abs(np.diff(p)) > 0.25 * span) + 1 if span > 0 else \
        np.zeros(0, dtype=int)
    out, prev_end = [], 0
    for i, t_open in enumerate(opens):
        m0 = int(np.searchsorted(t, t_open))
        ref1 = m0 - half_window
        ref0 = max(prev_end, ref1 - reference_samples)
        ends = [t.size] + [int(c) for c in changes if c > m0 + half_window][:1]
        ends += [int(np.searchsorted(t, c)) for c in closes if c > t_open][:1]
        if i + 1 < opens.size:
            ends.append(int(np.searchsorted(t, opens[i + 1])))
        m1 = min(ends)
        if ref1 - ref0 >= 1 and m1 > m0:
            out.append((int(ref0), int(ref1), m0, m1))
        prev_end = m1
    return tuple(out)


def _erode_time(mask, n):
    """``mask`` False within n samples of any False in the same column (and of the ends)."""
    if n <= 0:
        return mask
    from scipy import ndimage
    return ndimage.binary_erosion(mask, structure=np.ones((2 * n + 1, 1), dtype=bool),
                                  border_value=0)


def release_mask(terms: _Terms, settings: ReleaseSettings, j_scale: float | None = None):
    """The release phases: (mask (nt, ns), cycle index (nt, ns) or −1, list of phases).

    Each phase is (cycle, slab, start, stop, reason); the rule is the module docstring's.
    Without ``j_scale`` (the first pass) the outlet take-over is "X rises while a falls" and
    a phase is kept if a rose above its noise; with it (the second pass) the take-over is
    "a < ½ j_scale X while X is above its noise" and a phase is kept if X rose above its
    noise.
    """
    nt, ns = terms.v.shape
    mask = np.zeros((nt, ns), dtype=bool)
    label = np.full((nt, ns), -1)
    phases = []
    a_sig = settings.rest_sigma * terms.sigma_a
    x_sig = settings.rest_sigma * terms.sigma_d * float(np.nanmedian(np.abs(terms.g)))
    m = settings.takeover
    for ci, (r0, r1, m0, m1) in enumerate(terms.cycles):
        end = min(nt, m1 + settings.window_samples // 2)
        for k in range(1, ns - 1):
            v = terms.v[r1:end, k]
            a = terms.a[r1:end, k]
            X = terms.d[r1:end, k] * terms.g[r1:end, k]
            ok = terms.usable[r1:end, k] & np.isfinite(X)
            on = np.flatnonzero((v > terms.v_on) & ok)
            if on.size == 0:
                continue
            # the front's passage: the first sample above the rest noise, backed up by a
            # window so that the crossing (where noise decides) is not the phase's edge
            s0 = int(on[0])
            back = min(s0 + settings.start_guard, len(v))
            peak = np.maximum.accumulate(a[s0:])
            stalled = (a[s0:] < settings.stop_fraction * peak) & (peak > a_sig)
            if j_scale is None:
                both = np.concatenate([[False], (np.diff(X[s0:]) > 0) & (np.diff(a[s0:]) < 0)])
            else:
                both = (a[s0:] < 0.5 * j_scale * X[s0:]) & (X[s0:] > x_sig)
            takeover = np.zeros_like(both)
            for s, e in _runs_of(both):
                if e - s >= m:
                    takeover[s] = True
            left = ~ok[s0:]
            reasons = (("speed stopped growing", stalled), ("outlet took over", takeover),
                       ("slab left the tube", left))
            if settings.phase_end == "velocity_peak":
                lim = np.flatnonzero(left)
                top = int(lim[0]) if lim.size else len(v) - s0
                peak_at = int(np.argmax(v[s0:s0 + top])) if top > 0 else 0
                reasons = (("speed stopped growing", np.arange(len(v) - s0) >= peak_at),
                           ("slab left the tube", left))
            first, reason = len(v) - s0, "cycle ended"
            for name, flag in reasons:
                idx = np.flatnonzero(flag)
                if idx.size and idx[0] < first:
                    first, reason = int(idx[0]), name
            stop = s0 + first - settings.guard
            if stop - back < settings.min_phase_samples:
                continue
            if j_scale is None and settings.phase_end == "rules":
                if np.max(a[s0:stop]) <= a_sig:     # it never accelerated beyond the noise
                    continue
            elif np.max(X[s0:stop]) <= x_sig:       # a cut on X, not on a: unbiased
                continue
            s0 = back
            mask[r1 + s0:r1 + stop, k] = True
            label[r1 + s0:r1 + stop, k] = ci
            phases.append((ci, k, r1 + s0, r1 + stop, reason))
    return mask, label, phases


def _two_pass_phases(terms: _Terms, settings: ReleaseSettings):
    """Phases of the second pass, with the first pass's J as the take-over scale."""
    _, _, phases = release_mask(terms, settings)
    X = terms.d * terms.g
    num = den = 0.0
    for _, k, s0, s1, _ in phases:
        num += float(np.dot(terms.a[s0:s1, k], X[s0:s1, k]))
        den += float(np.dot(X[s0:s1, k], X[s0:s1, k]))
    if den <= 0 or num <= 0:
        return phases
    return release_mask(terms, settings, j_scale=num / den)[2]


def _samples_from(terms: _Terms, slabs, phases, run: int = 0, source: str = "",
                  moving_only: bool = False) -> ReleaseSamples:
    t = slabs.time_s
    cols = {k: [] for k in ("a", "d", "g", "v", "t", "p", "slab", "event", "phase")}
    cycles_used = sorted({p[0] for p in phases})
    ev_of = {c: i for i, c in enumerate(cycles_used)}
    for j, (ci, k, s0, s1, _) in enumerate(phases):
        sl = slice(s0, s1)
        n = s1 - s0
        cols["a"].append(terms.a[sl, k])
        cols["d"].append(terms.d[sl, k])
        cols["g"].append(terms.g[sl, k])
        cols["v"].append(terms.v[sl, k])
        cols["t"].append(t[sl])
        cols["p"].append(np.arange(n) / max(n - 1, 1))
        cols["slab"].append(np.full(n, k))
        cols["event"].append(np.full(n, ev_of[ci]))
        cols["phase"].append(np.full(n, j))
    cat = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in cols.items()}
    return ReleaseSamples(acceleration_m_s2=cat["a"], deficit=cat["d"], drive_m_s2=cat["g"],
                          velocity_m_s=cat["v"], time_s=cat["t"], progress=cat["p"],
                          slab=cat["slab"].astype(int), event=cat["event"].astype(int),
                          phase=cat["phase"].astype(int),
                          event_run=np.full(len(cycles_used), run),
                          event_cycle=np.asarray(cycles_used, dtype=int),
                          phase_end_reason=tuple(p[4] for p in phases), runs=(source,),
                          regressor_noise_var=cat["g"] ** 2 * terms.sigma_d ** 2,
                          cycles_without_rest=terms.skipped)


def release_samples(slabs, settings: ReleaseSettings = ReleaseSettings(), run: int = 0,
                    window: int | None = None) -> ReleaseSamples:
    """The release-phase samples of one run's slabs (module docstring, "Release phases").

    Parameters
    ----------
    slabs : Slabs
    settings : ReleaseSettings
    run : int
        Run index stored with the events.
    window : int, optional
        Smoothing window (samples) for the values, keeping the phases detected with
        ``settings.window_samples`` (the smoothing-bias estimate uses it).
    """
    slabs = _uniform_slabs(slabs)
    terms = _slab_terms(slabs, settings)
    phases = _two_pass_phases(terms, settings)
    if settings.rests != "all":        # cycle 0 is the opening from the plugged rest
        phases = [ph for ph in phases if (ph[0] == 0) == (settings.rests == "plug")]
    if window is not None and window != settings.window_samples:
        terms = _slab_terms(slabs, settings, window=window, cycles=terms.cycles,
                            rest=(terms.sigma_v, terms.sigma_a))
    return _samples_from(terms, slabs, phases, run=run, source=slabs.source)


def moving_samples(slabs, settings: ReleaseSettings = ReleaseSettings(),
                   run: int = 0) -> ReleaseSamples:
    """Every sample at which a usable slab moves, in every cycle: the phase-blind pooling
    (what a regression over all flowing samples does), for comparison with
    :func:`release_samples`. Each (cycle, slab) is one "phase"."""
    slabs = _uniform_slabs(slabs)
    terms = _slab_terms(slabs, settings)
    phases = []
    for ci, (r0, r1, m0, m1) in enumerate(terms.cycles):
        end = min(slabs.nt, m1 + settings.window_samples // 2)
        for k in range(1, slabs.ns - 1):
            sel = terms.usable[r1:end, k] & (np.abs(terms.v[r1:end, k]) > terms.v_on) \
                & np.isfinite(terms.d[r1:end, k])
            idx = np.flatnonzero(sel)
            if idx.size >= 3:
                phases.append((ci, k, r1 + int(idx[0]), r1 + int(idx[-1]) + 1, "moving"))
    samples = _samples_from(terms, slabs, phases, run=run, source=slabs.source)
    keep = np.abs(samples.velocity_m_s) > terms.v_on
    return dataclasses.replace(samples, **{k: getattr(samples, k)[keep] for k in (
        "acceleration_m_s2", "deficit", "drive_m_s2", "velocity_m_s", "time_s", "progress",
        "slab", "event", "phase", "regressor_noise_var")})


# ---------------------------------------------------------------------------- fits
@dataclasses.dataclass(frozen=True)
class ConsistencyTest:
    """χ² of estimates against their pooled value: Σ ((J_i − J)/σ_i)², dof, p-value."""

    statistic: float
    dof: int
    p_value: float

    def to_mapping(self) -> dict:
        return _mapping(self)


@dataclasses.dataclass(frozen=True)
class GroupEstimate:
    """J of one group of samples (a run, an event, a bin) with its standard error."""

    label: str
    j_closure: float
    j_se: float
    n_samples: int
    n_clusters: int
    mean_drive_m_s2: float = math.nan       # X²-weighted means over the group's samples
    mean_velocity_m_s: float = math.nan
    mean_deficit: float = math.nan
    run: int = -1
    cycle: int = -1

    def to_mapping(self) -> dict:
        return _mapping(self)


@dataclasses.dataclass(frozen=True)
class Dependence:
    """J in quantile bins of one variable: does J depend on it? (module docstring)."""

    variable: str
    bin_centres: tuple
    bins: tuple                    # GroupEstimate per bin
    constancy: ConsistencyTest     # χ² of the bins' J against the pooled J
    slope_per_unit: float          # weighted slope dJ/d(variable)
    slope_se: float
    relative_change: float         # slope × (range of centres) / J

    def to_mapping(self) -> dict:
        return _mapping(self)


@dataclasses.dataclass(frozen=True)
class SlabClosureResult:
    """J from the release phases: linear and monotone fits, intervals, consistency, form."""

    j_closure: float               # smoothing bias removed
    j_uncorrected: float           # Σ a X / Σ (X² − noise) at the analysis window
    j_se: float                    # cluster-robust (clusters = release events) ⊕ |b|/2
    j_ci: tuple                    # the chosen interval, shifted by −b and widened by |b|/2
    j_ci_percentile: tuple
    interval: str
    confidence: float
    r2: float                      # linear closure, on the release-phase samples
    r2_isotonic: float             # free monotone φ(c_max − c), same samples
    r2_cv_linear: float            # held-out (event folds) R² of each form
    r2_cv_isotonic: float
    smoothing_bias: float
    n_samples: int
    n_phases: int
    n_events: int
    n_runs: int
    cluster_unit: str              # "run" (≥ 3 runs of several events), "event" (run ×
                                   # cycle), or "phase" when events are < 3
    isotonic_deficit: np.ndarray
    isotonic_phi: np.ndarray
    per_run: tuple
    per_event: tuple
    runs_test: ConsistencyTest
    events_test: ConsistencyTest
    dependence: tuple
    phase_end_counts: dict
    cycles_without_rest: int = 0   # moving stretches skipped (no rest before them)
    samples: ReleaseSamples | None = None
    settings: ReleaseSettings = ReleaseSettings()
    alt_samples: ReleaseSamples | None = None   # the samples at the narrower window
    # the runs against their own events' spread (one-way ANOVA F of the per-event J by run;
    # NaN unless ≥ 2 runs hold ≥ 2 events each): ConsistencyTest(F, runs − 1, p)
    runs_anova: ConsistencyTest = ConsistencyTest(math.nan, 0, math.nan)

    def to_mapping(self) -> dict:
        """JSON types; the samples and the full isotonic curve are left out (the curve is
        given at ≤ 200 points)."""
        out = {f.name: _mapping(getattr(self, f.name)) for f in dataclasses.fields(self)
               if f.name not in ("samples", "alt_samples", "isotonic_deficit",
                                 "isotonic_phi")}
        step = max(1, self.isotonic_deficit.size // 200)
        out["isotonic_deficit"] = _mapping(self.isotonic_deficit[::step])
        out["isotonic_phi"] = _mapping(self.isotonic_phi[::step])
        return out


def _group_sums(samples: ReleaseSamples, key):
    """Σ a X and Σ X² per value of ``key`` (n,) int array, as arrays over 0..max(key)."""
    X = samples.regressor_m_s2
    n = int(key.max()) + 1 if key.size else 0
    return (np.bincount(key, weights=samples.acceleration_m_s2 * X, minlength=n),
            np.bincount(key, weights=X * X - samples.noise_var, minlength=n))


def _ratio_se(num, den):
    """Ratio estimate Σnum/Σden and its cluster-robust standard error (n/(n−1) corrected)."""
    keep = den > 0
    num, den = num[keep], den[keep]
    n = num.size
    if n == 0 or den.sum() <= 0:
        return math.nan, math.nan, 0
    j = float(num.sum() / den.sum())
    if n < 2:
        return j, math.nan, n
    var = n / (n - 1) * float(np.sum((num - j * den) ** 2)) / float(den.sum()) ** 2
    return j, math.sqrt(var), n


def _anova(per_event) -> ConsistencyTest:
    """One-way ANOVA of the events' J grouped by run: do the runs differ by more than the
    events of one run differ from each other? F on (runs − 1, events − runs) dof; the dof
    reported is the first. Runs with fewer than 2 events are left out."""
    from scipy import stats
    groups = {}
    for g in per_event:
        if math.isfinite(g.j_closure):
            groups.setdefault(g.run, []).append(g.j_closure)
    groups = [v for v in groups.values() if len(v) >= 2]
    if len(groups) < 2:
        return ConsistencyTest(math.nan, 0, math.nan)
    res = stats.f_oneway(*groups)
    return ConsistencyTest(float(res.statistic), len(groups) - 1, float(res.pvalue))


def _chi2(values, ses, pooled) -> ConsistencyTest:
    from scipy import stats
    v, s = np.asarray(values, float), np.asarray(ses, float)
    ok = np.isfinite(v) & np.isfinite(s) & (s > 0)
    if ok.sum() < 2:
        return ConsistencyTest(math.nan, 0, math.nan)
    stat = float(np.sum(((v[ok] - pooled) / s[ok]) ** 2))
    dof = int(ok.sum() - 1)
    return ConsistencyTest(stat, dof, float(stats.chi2.sf(stat, dof)))


# Below this many clusters the "studentized" interval is Student's t on n − 1 dof with the
# cluster-robust SE: a resample of a few clusters often repeats one of them, its SE is then
# near zero, and the bootstrap's t quantiles are unbounded.
FEW_CLUSTERS = 8


def _bootstrap(num, den, settings: ReleaseSettings):
    """Cluster bootstrap of J = Σnum/Σden: (studentized CI, percentile CI); with fewer than
    :data:`FEW_CLUSTERS` clusters the first is the t interval."""
    from scipy import stats
    j, se, n = _ratio_se(num, den)
    if n < 3 or not math.isfinite(se):
        return (math.nan, math.nan), (math.nan, math.nan)
    keep = den > 0
    num, den = num[keep], den[keep]
    rng = np.random.default_rng(settings.seed)
    alpha = 1.0 - settings.confidence
    t_interval = None
    if n < FEW_CLUSTERS:
        q = float(stats.t.ppf(1 - alpha / 2, n - 1))
        t_interval = (j - q * se, j + q * se)
    js, ts = [], []
    for r0 in range(0, settings.n_bootstrap, 500):
        b = min(500, settings.n_bootstrap - r0)
        pick = rng.integers(0, n, size=(b, n))
        N, D = num[pick], den[pick]
        jb = N.sum(axis=1) / D.sum(axis=1)
        res = np.sum((N - jb[:, None] * D) ** 2, axis=1)
        seb = np.sqrt(n / (n - 1) * res) / D.sum(axis=1)
        js.append(jb)
        ts.append(np.where(seb > 0, (jb - j) / np.where(seb > 0, seb, 1.0), 0.0))
    js, ts = np.concatenate(js), np.concatenate(ts)
    pct = (float(np.quantile(js, alpha / 2)), float(np.quantile(js, 1 - alpha / 2)))
    stud = (j - float(np.quantile(ts, 1 - alpha / 2)) * se,
            j - float(np.quantile(ts, alpha / 2)) * se)
    return (t_interval or stud), pct


def _weighted_means(samples: ReleaseSamples, sel):
    X2 = samples.regressor_m_s2[sel] ** 2
    if X2.sum() <= 0:
        return math.nan, math.nan, math.nan
    return (float(np.average(samples.drive_m_s2[sel], weights=X2)),
            float(np.average(samples.velocity_m_s[sel], weights=X2)),
            float(np.average(samples.deficit[sel], weights=X2)))


def _group_estimate(samples, sel, label, cluster_key, errors=None, **kw) -> GroupEstimate:
    """J of the samples ``sel`` with clusters ``cluster_key``; ``errors`` (see
    :func:`_error_model`) adds the floor and the smoothing bias to its standard error."""
    key = cluster_key[sel]
    X = samples.regressor_m_s2[sel]
    a = samples.acceleration_m_s2[sel]
    u, inv = np.unique(key, return_inverse=True)
    num = np.bincount(inv, weights=a * X, minlength=u.size)
    den = np.bincount(inv, weights=X * X - samples.noise_var[sel], minlength=u.size)
    j, se, n = _ratio_se(num, den)
    if errors is not None:
        se = errors(sel, j, se, n, float(den.sum()))
    g, v, d = _weighted_means(samples, sel)
    return GroupEstimate(label=label, j_closure=j, j_se=se, n_samples=int(sel.sum()),
                         n_clusters=int(n), mean_drive_m_s2=g, mean_velocity_m_s=v,
                         mean_deficit=d, **kw)


def _error_model(samples: ReleaseSamples, alt: ReleaseSamples | None, factor: float):
    """Standard error of a group's J, robust to few clusters and including smoothing bias.

    Three parts, combined as max(cluster SE, floor) ⊕ |b|:
    the cluster-robust SE from the group's own clusters (unreliable with few: fewer than 4
    → ignored); a floor from the whole record's within-event noise, SE_phase √(D/D_g) (a
    group with a share D_g/D of Σ X² cannot be more precise than that share of the data, if
    its noise is like the rest); and the group's own Savitzky–Golay bias b_g =
    (J_g − J'_g) × ``factor`` from the samples ``alt`` smoothed with the narrower window.
    """
    num, den = _group_sums(samples, samples.phase)
    _, se_phase, _ = _ratio_se(num, den)
    D = float(den.sum())

    def errors(sel, j, se, n, d_g):
        parts = []
        if n >= 4 and math.isfinite(se):
            parts.append(se)
        if d_g > 0 and math.isfinite(se_phase):
            parts.append(se_phase * math.sqrt(D / d_g))
        base = max(parts) if parts else math.nan
        if alt is not None and math.isfinite(j):
            Xa = alt.regressor_m_s2[sel]
            dd = float(np.dot(Xa, Xa) - np.sum(alt.noise_var[sel]))
            if dd > 0:
                b = (j - float(np.dot(alt.acceleration_m_s2[sel], Xa)) / dd) * factor
                base = math.hypot(base, b)
        return base

    return errors


def isotonic_closure(deficit, drive, acceleration):
    """Free monotone closure a ≈ φ(c_max − c) g_eff: (sorted deficit, φ, R²).

    Minimising Σ (a − φ(d) g)² over non-decreasing φ is a weighted isotonic regression of
    a/g on d with weights g² (``scipy.optimize.isotonic_regression``); samples with g ≈ 0
    carry no weight and are left out.
    """
    from scipy.optimize import isotonic_regression as _iso
    d, g, a = (np.asarray(x, float) for x in (deficit, drive, acceleration))
    keep = np.abs(g) > 1e-9 * max(1.0, float(np.max(np.abs(g))) if g.size else 1.0)
    d, g, a = d[keep], g[keep], a[keep]
    if d.size < 3:
        return d, np.zeros_like(d), math.nan
    order = np.argsort(d, kind="mergesort")
    phi = _iso((a / g)[order], weights=(g * g)[order], increasing=True).x
    sst = float(np.sum((a - a.mean()) ** 2))
    r2 = 1.0 - float(np.sum((a[order] - phi * g[order]) ** 2)) / sst if sst > 0 else math.nan
    return d[order], phi, r2


def _cv_r2(samples: ReleaseSamples, n_folds: int = 10):
    """Held-out R² of the linear and the monotone closure, folds of whole events (of whole
    (event, slab) phases when there are fewer than 3 events, as the intervals)."""
    unit = samples.event if samples.n_events >= 3 else samples.phase
    ne = int(unit.max()) + 1 if unit.size else 0
    if ne < 3:
        return math.nan, math.nan
    fold = np.arange(ne) % min(n_folds, ne)
    rng = np.random.default_rng(12345)
    fold = rng.permutation(fold)[unit]
    a, X, d, g = (samples.acceleration_m_s2, samples.regressor_m_s2, samples.deficit,
                  samples.drive_m_s2)
    pred_l = np.empty_like(a)
    pred_i = np.empty_like(a)
    for f in np.unique(fold):
        tr, te = fold != f, fold == f
        j = np.dot(a[tr], X[tr]) / np.dot(X[tr], X[tr])
        pred_l[te] = j * X[te]
        ds, phi, _ = isotonic_closure(d[tr], g[tr], a[tr])
        pred_i[te] = (np.interp(d[te], ds, phi) if ds.size else 0.0) * g[te]
    sst = float(np.sum((a - a.mean()) ** 2))
    return (1.0 - float(np.sum((a - pred_l) ** 2)) / sst,
            1.0 - float(np.sum((a - pred_i) ** 2)) / sst)


def j_dependence(samples: ReleaseSamples, variable: str, n_bins: int = 5,
                 pooled: float | None = None, errors=None) -> Dependence:
    """J in ``n_bins`` quantile bins of ``variable`` ("drive", "velocity", "deficit",
    "progress", "slab" — the slab's index, top to bottom: its depth), clusters = events; χ² of
    constancy and a weighted linear trend."""
    values = {"drive": samples.drive_m_s2, "velocity": samples.velocity_m_s,
              "deficit": samples.deficit, "progress": samples.progress,
              "slab": samples.slab.astype(float)}
    if variable not in values:
        raise ParameterError("variable", variable, f"one of {', '.join(values)}")
    x = values[variable]
    if pooled is None:
        num, den = _group_sums(samples, samples.event)
        pooled = _ratio_se(num, den)[0]
    edges = np.quantile(x, np.linspace(0, 1, n_bins + 1)) if x.size else np.zeros(n_bins + 1)
    which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, n_bins - 1)
    bins, centres = [], []
    for b in range(n_bins):
        sel = which == b
        if sel.sum() < 3:
            continue
        centres.append(float(np.median(x[sel])))
        bins.append(_group_estimate(samples, sel, f"{variable} bin {b}", samples.event,
                                    errors=errors))
    js = np.array([b.j_closure for b in bins])
    ses = np.array([b.j_se for b in bins])
    c = np.array(centres)
    ok = np.isfinite(js) & np.isfinite(ses) & (ses > 0)
    slope = slope_se = rel = math.nan
    if ok.sum() >= 3:
        w = 1.0 / ses[ok] ** 2
        cm = np.average(c[ok], weights=w)
        sxx = float(np.sum(w * (c[ok] - cm) ** 2))
        if sxx > 0:
            slope = float(np.sum(w * (c[ok] - cm) * js[ok]) / sxx)
            slope_se = float(1.0 / math.sqrt(sxx))
            rel = slope * float(c[ok].max() - c[ok].min()) / pooled if pooled else math.nan
    return Dependence(variable=variable, bin_centres=tuple(centres), bins=tuple(bins),
                      constancy=_chi2(js, ses, pooled), slope_per_unit=slope,
                      slope_se=slope_se, relative_change=rel)


def fit_release(samples: ReleaseSamples, settings: ReleaseSettings = ReleaseSettings(),
                smoothing_bias: float = 0.0, keep_samples: bool = True,
                alt: ReleaseSamples | None = None, bias_factor: float = 0.0
                ) -> SlabClosureResult:
    """Linear J (through the origin) and the free monotone fit on release-phase samples.

    Intervals resample whole release events (run × cycle): within an event the slabs share a
    rest reference, a drive history and correlated noise, so events — not samples — are the
    independent units. With fewer than 3 events the (event, slab) phases are the clusters.
    ``alt`` (the same samples smoothed with a narrower window) and ``bias_factor``
    (w²/(w² − w'²)) give each group's smoothing bias (:func:`_error_model`).
    """
    if samples.n < 10:
        raise ParameterError("samples", f"{samples.n} release-phase samples",
                             "at least 10 (did the slabs move, and from rest?)")
    a, X = samples.acceleration_m_s2, samples.regressor_m_s2
    n_runs = int(np.unique(samples.event_run).size)
    if n_runs >= 3 and samples.n_events > n_runs:
        cluster_unit, key = "run", samples.event_run[samples.event]
    elif samples.n_events >= 3:
        cluster_unit, key = "event", samples.event
    else:
        cluster_unit, key = "phase", samples.phase
    num, den = _group_sums(samples, key)
    J, se, _ = _ratio_se(num, den)
    stud, pct = _bootstrap(num, den, settings)
    ci0 = stud if settings.interval == "studentized" else pct
    b = smoothing_bias if math.isfinite(smoothing_bias) else 0.0
    # remove the smoothing bias, and widen by half of it (its own uncertainty)
    ci = (ci0[0] - b - 0.5 * abs(b), ci0[1] - b + 0.5 * abs(b))
    pct = (pct[0] - b - 0.5 * abs(b), pct[1] - b + 0.5 * abs(b))
    sst = float(np.sum((a - a.mean()) ** 2))
    r2 = 1.0 - float(np.sum((a - J * X) ** 2)) / sst if sst > 0 else math.nan
    ds, phi, r2_iso = isotonic_closure(samples.deficit, samples.drive_m_s2, a)
    cv_l, cv_i = _cv_r2(samples)
    errors = _error_model(samples, alt, bias_factor)
    runs = np.unique(samples.event_run)
    run_of_sample = samples.event_run[samples.event]
    per_run = []
    for r in runs:
        sel = run_of_sample == r
        n_ev = len(np.unique(samples.event[sel]))
        label = samples.runs[r] if r < len(samples.runs) and samples.runs[r] else f"run {r}"
        per_run.append(_group_estimate(samples, sel, label,
                                       samples.event if n_ev >= 3 else samples.phase,
                                       errors=errors, run=int(r)))
    per_event = []
    for e in range(samples.n_events):
        sel = samples.event == e
        if not sel.any():
            continue
        per_event.append(_group_estimate(samples, sel, f"run {samples.event_run[e]} cycle "
                                         f"{samples.event_cycle[e]}", samples.phase,
                                         errors=errors, run=int(samples.event_run[e]),
                                         cycle=int(samples.event_cycle[e])))
    runs_test = _chi2([p.j_closure for p in per_run], [p.j_se for p in per_run], J)
    events_test = _chi2([p.j_closure for p in per_event], [p.j_se for p in per_event], J)
    dependence = tuple(j_dependence(samples, v, pooled=J, errors=errors)
                       for v in ("drive", "velocity", "deficit", "progress", "slab"))
    counts = {}
    for reason in samples.phase_end_reason:
        counts[reason] = counts.get(reason, 0) + 1
    return SlabClosureResult(
        j_closure=J - b, j_uncorrected=J, j_se=math.hypot(se, 0.5 * b), j_ci=ci,
        j_ci_percentile=pct, interval=settings.interval,
        confidence=settings.confidence, r2=r2, r2_isotonic=r2_iso, r2_cv_linear=cv_l,
        r2_cv_isotonic=cv_i, smoothing_bias=float(smoothing_bias), n_samples=samples.n,
        n_phases=int(np.unique(samples.phase).size), n_events=samples.n_events,
        n_runs=int(runs.size), cluster_unit=cluster_unit, isotonic_deficit=ds,
        isotonic_phi=phi, per_run=tuple(per_run), per_event=tuple(per_event),
        runs_test=runs_test, events_test=events_test, dependence=dependence,
        runs_anova=_anova(per_event),
        phase_end_counts=counts, cycles_without_rest=samples.cycles_without_rest,
        samples=samples if keep_samples else None, settings=settings)


def _as_slabs_list(runs):
    from .slabs import Slabs, load_slabs
    if isinstance(runs, (Slabs, str)) or hasattr(runs, "__fspath__"):
        runs = [runs]
    return [r if isinstance(r, Slabs) else load_slabs(r) for r in runs]


def _pooled_samples(slabs_list, settings, window=None):
    parts = []
    for i, s in enumerate(slabs_list):
        parts.append(release_samples(s, settings, run=i, window=window))
    return ReleaseSamples.concatenate(parts)


def _fit_with_bias(samples, alt, factor, settings, keep_samples=True):
    """:func:`fit_release` with the smoothing bias b = (J_w − J_w') × factor from ``alt``."""
    bias = 0.0
    if alt is not None and factor > 0:
        j0 = _ratio_se(*_group_sums(samples, samples.event))[0]
        j_alt = _ratio_se(*_group_sums(alt, alt.event))[0]
        if math.isfinite(j0) and math.isfinite(j_alt):
            bias = (j0 - j_alt) * factor
    res = fit_release(samples, settings, smoothing_bias=bias, keep_samples=keep_samples,
                      alt=alt, bias_factor=factor)
    return dataclasses.replace(res, alt_samples=alt if keep_samples else None)


def slab_closure(runs, settings: ReleaseSettings = ReleaseSettings(),
                 keep_samples: bool = True) -> SlabClosureResult:
    """J from the release phases of one run or several (pooled): :func:`fit_release` on the
    samples of every run, with the Savitzky–Golay bias (∝ window²) estimated from a window
    4 samples narrower on the same phases, b = (J_w − J_w') w²/(w² − w'²) (Richardson),
    removed from J, and half of it added to the interval on both sides.

    Parameters
    ----------
    runs : Slabs, path, or a sequence of them
        Paths are run directories holding ``slabs.npz`` (or the files).
    """
    slabs_list = _as_slabs_list(runs)
    samples = _pooled_samples(slabs_list, settings)
    w = settings.window_samples
    w2 = max(5, w - 4)
    if w2 < w and samples.n >= 10:
        alt = _pooled_samples(slabs_list, settings, window=w2)
        return _fit_with_bias(samples, alt, w * w / (w * w - w2 * w2), settings, keep_samples)
    return fit_release(samples, settings, keep_samples=keep_samples)


def pooled_slab_regression(runs, settings: ReleaseSettings = ReleaseSettings()
                           ) -> SlabClosureResult:
    """The phase-blind regression on the same slabs: every moving sample of every cycle
    (release, stick-slip, outlet-limited and blockage alike), same fit and intervals — what
    pooling all flowing samples gives, for comparison with :func:`slab_closure`."""
    slabs_list = _as_slabs_list(runs)
    parts = [moving_samples(s, settings, run=i) for i, s in enumerate(slabs_list)]
    return fit_release(ReleaseSamples.concatenate(parts), settings)


# ---------------------------------------------------------------------------- stability
@dataclasses.dataclass(frozen=True)
class StabilityRow:
    """J under one change of the analysis, beside the baseline."""

    change: str
    j_closure: float
    j_ci: tuple
    shift: float             # J − J_baseline
    within_interval: bool    # |shift| < half-width of the baseline interval
    n_events: int
    error: str = ""

    def to_mapping(self) -> dict:
        return _mapping(self)


@dataclasses.dataclass(frozen=True)
class SlabStability:
    """J under time stride ×2, slab width ×2 and between two disjoint halves of the events
    (halves of the runs when there are ≥ 2 runs, else alternate cycles)."""

    baseline_j: float
    baseline_ci: tuple
    rows: tuple
    halves_test: ConsistencyTest

    @property
    def stable(self) -> bool:
        return all(r.within_interval for r in self.rows if not r.error)

    def to_mapping(self) -> dict:
        return {**_mapping(self), "stable": self.stable}


def slab_stability(runs, settings: ReleaseSettings = ReleaseSettings(),
                   baseline: SlabClosureResult | None = None) -> SlabStability:
    """J recomputed at time stride ×2 (same window in samples, its bias removed as at the
    base stride), slab width ×2 (adjacent slabs merged), and on two disjoint halves of the
    ensemble. A row is within the interval when it moves J by less than the baseline
    interval's half-width."""
    from .slabs import merge_slabs, subsample_slabs
    slabs_list = _as_slabs_list(runs)
    base = baseline or slab_closure(slabs_list, settings, keep_samples=True)
    half_width = 0.5 * (base.j_ci[1] - base.j_ci[0])
    rows = []

    def row(change, fn):
        try:
            res = fn()
            shift = res.j_closure - base.j_closure
            rows.append(StabilityRow(change, res.j_closure, res.j_ci, shift,
                                     bool(abs(shift) < half_width), res.n_events))
            return res
        except (ParameterError, ValueError) as err:
            rows.append(StabilityRow(change, math.nan, (math.nan, math.nan), math.nan, False,
                                     0, error=str(err)))
            return None

    # the same window in samples (twice the smoothing time): the smoothing-bias estimate,
    # which needs a window 4 samples narrower, stays available
    row("time stride ×2", lambda: slab_closure(
        [subsample_slabs(s, 2) for s in slabs_list],
        dataclasses.replace(settings,
                            reference_samples=max(1, settings.reference_samples // 2)),
        keep_samples=False))
    row("slab width ×2", lambda: slab_closure([merge_slabs(s, 2) for s in slabs_list],
                                              settings, keep_samples=False))
    samples = base.samples if base.samples is not None else _pooled_samples(slabs_list,
                                                                            settings)
    if len(slabs_list) >= 2:
        runs_idx = np.unique(samples.event_run)
        first = set(runs_idx[: runs_idx.size // 2].tolist())
        in_a = np.array([r in first for r in samples.event_run])
        names = ("first half of the runs", "second half of the runs")
    else:
        in_a = np.arange(samples.n_events) % 2 == 0
        names = ("even cycles", "odd cycles")
    halves = []
    alt = base.alt_samples
    w = settings.window_samples
    w2 = max(5, w - 4)
    factor = w * w / (w * w - w2 * w2) if alt is not None else 0.0
    for name, sel in zip(names, (in_a, ~in_a)):
        ev = np.flatnonzero(sel)
        res = row(name, lambda ev=ev: _fit_with_bias(
            samples.select(ev), alt.select(ev) if alt is not None else None, factor,
            settings, keep_samples=False))
        halves.append(res)
    test = _chi2([h.j_closure for h in halves if h], [h.j_se for h in halves if h],
                 base.j_closure) if all(halves) else ConsistencyTest(math.nan, 0, math.nan)
    return SlabStability(baseline_j=base.j_closure, baseline_ci=base.j_ci, rows=tuple(rows),
                         halves_test=test)


# ---------------------------------------------------------------------------- campaign
@dataclasses.dataclass(frozen=True)
class CampaignPoint:
    """One point of a sweep: its parameter values, runs, pooled J and its stability."""

    parameters: dict
    runs: tuple
    result: SlabClosureResult | None
    error: str = ""
    stability: SlabStability | None = None

    def to_mapping(self) -> dict:
        return {"parameters": _mapping(self.parameters), "runs": [str(r) for r in self.runs],
                "result": self.result.to_mapping() if self.result else None,
                "stability": self.stability.to_mapping() if self.stability else None,
                "error": self.error}


@dataclasses.dataclass(frozen=True)
class PowerLaw:
    """J = A x^β fitted on a campaign axis, and its value at ``x_target`` (95 % interval)."""

    parameter: str
    exponent: float
    exponent_se: float
    x_target: float
    j_target: float
    j_target_ci: tuple
    n_points: int

    def to_mapping(self) -> dict:
        return _mapping(self)


@dataclasses.dataclass(frozen=True)
class CampaignClosure:
    """J at every point of a campaign (each point pools its runs)."""

    points: tuple

    def to_mapping(self) -> dict:
        return {"points": [p.to_mapping() for p in self.points]}

    def base_values(self) -> dict:
        """Each parameter's most common value over the points: the base of a star design."""
        out = {}
        names = {k for p in self.points for k in p.parameters}
        for k in sorted(names):
            vals = [repr(p.parameters[k]) for p in self.points if k in p.parameters]
            best = max(set(vals), key=vals.count)
            out[k] = next(p.parameters[k] for p in self.points
                          if k in p.parameters and repr(p.parameters[k]) == best)
        return out

    def axis(self, parameter: str) -> tuple:
        """The points along ``parameter``: those whose other parameters all take their base
        value (every point with ``parameter`` in a full grid of one parameter)."""
        base = self.base_values()
        return tuple(p for p in self.points if parameter in p.parameters and all(
            repr(v) == repr(base[k]) for k, v in p.parameters.items() if k != parameter))

    def table(self, parameter: str):
        """(value, J, CI low, CI high) rows of the points along ``parameter``."""
        return [(p.parameters[parameter], p.result.j_closure, *p.result.j_ci)
                for p in self.axis(parameter) if p.result is not None]

    def power_law(self, parameter: str, x_target: float) -> PowerLaw | None:
        """Weighted least squares of ln J on ln x along ``parameter`` (weights from each
        point's interval in ln J), extrapolated to ``x_target`` with the fit's covariance.
        None with fewer than 3 points with J > 0."""
        rows = [r for r in self.table(parameter)
                if float(r[0]) > 0 and r[1] > 0 and r[2] > 0 and math.isfinite(r[3])]
        if len(rows) < 3:
            return None
        x = np.log([float(r[0]) for r in rows])
        y = np.log([r[1] for r in rows])
        z = _z_value(0.95)
        s = np.array([(math.log(r[3]) - math.log(r[2])) / (2 * z) for r in rows])
        A = np.column_stack([np.ones_like(x), x]) / s[:, None]
        coef, *_ = np.linalg.lstsq(A, y / s, rcond=None)
        cov = np.linalg.inv(A.T @ A)
        resid = (y - coef[0] - coef[1] * x) / s
        dof = len(rows) - 2
        scale = max(1.0, float(resid @ resid) / dof) if dof > 0 else 1.0   # overdispersion
        cov = cov * scale
        u = np.array([1.0, math.log(x_target)])
        mu, se = float(u @ coef), math.sqrt(float(u @ cov @ u))
        return PowerLaw(parameter, float(coef[1]), math.sqrt(float(cov[1, 1])),
                        float(x_target), math.exp(mu),
                        (math.exp(mu - z * se), math.exp(mu + z * se)), len(rows))


def _z_value(confidence: float) -> float:
    from scipy.stats import norm
    return float(norm.ppf(0.5 + 0.5 * confidence))


def campaign_closure(points, settings: ReleaseSettings = ReleaseSettings(),
                     stability: bool = False) -> CampaignClosure:
    """Pool the runs of every campaign point.

    Parameters
    ----------
    points : iterable of (mapping, sequence of runs)
        Parameter values (e.g. ``{"youngs_modulus_pa": 1e7}``) and the run directories (or
        Slabs) measured at them. A point whose runs cannot be read or have no release
        phases is kept with its ``error``.
    stability : bool
        Also compute each point's :func:`slab_stability` (stride ×2, slab width ×2, halves
        of its runs).
    """
    out = []
    for params, runs in points:
        runs = tuple(runs)
        names = tuple(getattr(r, "source", r) for r in runs)
        try:
            res = slab_closure(list(runs), settings, keep_samples=stability)
        except (ParameterError, ValueError) as err:
            out.append(CampaignPoint(dict(params), names, None, str(err)))
            continue
        stab = None
        if stability:
            stab = slab_stability(list(runs), settings, baseline=res)
            res = dataclasses.replace(res, samples=None, alt_samples=None)
        out.append(CampaignPoint(dict(params), names, res, stability=stab))
    return CampaignClosure(tuple(out))


# ---------------------------------------------------------------------------- locality
@dataclasses.dataclass(frozen=True)
class LocalityGroup:
    """One group's J (its runs pooled, :func:`slab_closure`) at one deficit length."""

    label: str
    j_closure: float
    j_se: float
    j_ci: tuple
    n_events: int
    r2: float

    def to_mapping(self) -> dict:
        return _mapping(self)


@dataclasses.dataclass(frozen=True)
class LocalityRow:
    """J of every group (e.g. each section length) at one deficit length ℓ."""

    deficit_length_m: float
    groups: tuple            # LocalityGroup per group
    across_groups: ConsistencyTest
    pooled_j: float
    r2: float                # pooled, in-sample
    r2_cv: float             # pooled, held-out events

    def to_mapping(self) -> dict:
        return _mapping(self)


@dataclasses.dataclass(frozen=True)
class LocalityProfile:
    """J against the deficit length ℓ, per group (:func:`locality_profile`)."""

    rows: tuple

    @property
    def best_fit(self) -> LocalityRow:
        """The ℓ that predicts held-out release events best."""
        finite = [r for r in self.rows if math.isfinite(r.r2_cv)]
        return max(finite or self.rows, key=lambda r: r.r2_cv)

    @property
    def most_consistent(self) -> LocalityRow:
        """The ℓ at which the groups' J agree best (largest χ² p)."""
        return max(self.rows, key=lambda r: r.across_groups.p_value)

    def to_mapping(self) -> dict:
        return {"rows": [r.to_mapping() for r in self.rows],
                "best_fit_length_m": self.best_fit.deficit_length_m,
                "most_consistent_length_m": self.most_consistent.deficit_length_m}


def locality_profile(groups, lengths_m=(0.0, 1e-3, 2e-3, 4e-3, 8e-3, 16e-3, 1.0),
                     settings: ReleaseSettings = DEM_RELEASE_SETTINGS) -> LocalityProfile:
    """Is the closure local? J of each group of runs against the deficit length ℓ.

    A local closure has one J for every section length at ℓ = 0. If J instead depends on
    the section (the deficit a slab responds to is spread over a length set by the wall's
    stress screening), some ℓ > 0 brings the groups' J together: that ℓ, and whether it also
    predicts held-out release events better than ℓ = 0, is the evidence for a non-local form
    (module docstring, "Locality").

    Parameters
    ----------
    groups : sequence of (label, runs)
        e.g. ``[("8 mm", [run_a, run_b]), ("16 mm", [run_c])]``.
    lengths_m : sequence of float
        ℓ values, m; 0 is the local closure, a length much longer than the section averages
        the deficit over the whole column.
    """
    groups = [(str(label), _as_slabs_list(runs)) for label, runs in groups]
    rows = []
    for ell in lengths_m:
        st = dataclasses.replace(settings, deficit_length_m=float(ell))
        per_group, parts = [], []
        for g, (label, slabs_list) in enumerate(groups):
            res = slab_closure(slabs_list, st, keep_samples=True)
            per_group.append(LocalityGroup(label, res.j_closure, res.j_se, res.j_ci,
                                           res.n_events, res.r2))
            parts.append(res.samples)
        pooled = ReleaseSamples.concatenate(parts)
        num, den = _group_sums(pooled, pooled.event)
        j_pool = _ratio_se(num, den)[0]
        a, X = pooled.acceleration_m_s2, pooled.regressor_m_s2
        sst = float(np.sum((a - a.mean()) ** 2))
        r2 = 1.0 - float(np.sum((a - j_pool * X) ** 2)) / sst if sst > 0 else math.nan
        cv, _ = _cv_r2(pooled)
        test = _chi2([p.j_closure for p in per_group], [p.j_se for p in per_group], j_pool)
        rows.append(LocalityRow(float(ell), tuple(per_group), test, float(j_pool), r2, cv))
    return LocalityProfile(tuple(rows))
