"""Fronts: where a front has arrived, and how fast it moves — the one home of both.

A front passing a height z is seen there as a signal s(t, z) (grain speed, downward
displacement, a flow indicator) rising above a threshold θ: "above" means s > θ, strictly.

Detection
---------
:func:`first_above` is the crossing rule: the first sample above θ along an axis (along
time: the arrival sample per height; along z: the front's position at each time).
:func:`arrival_times` turns it into the arrival time per height. :func:`crossings` scans
whole flow episodes per height — starts and stops, each only if the signal stays on its new
side of θ for ``persistence`` samples — for signals that start and stop several times;
with ``persistence = 1`` its first start is :func:`first_above`'s sample.
:func:`clean_episodes` merges short pauses and drops short episodes, and
:func:`crossing_time` interpolates a crossing between its bracketing samples.

Front speed
-----------
:func:`fit_front` fits the arrivals (z_j, t_j) of one front by a straight line z = z₀ + w t
(w = dz/dt; z grows downward, so a front running up has w < 0), either

- robustly (default): the Theil–Sen estimator (median of pairwise slopes, robust to
  outlying heights) with its 95 % interval (scipy.stats.theilslopes, Kendall-τ based);
- by least squares of the arrival time on height, t = a + b z, w = 1/b (the detection error
  is in the time), optionally with a second branch (``two_branches``): t = a + b z +
  g max(0, z_b − z), continuous at a break height z_b scanned over the heights with at least
  ``min_points`` on each side, chosen over the single line when its Bayesian information
  criterion n ln(RSS/n) + k ln n is lower (k = 4 against 2). Why two: a front screened by the
  wall (Janssen) decays with height, and above a few screening lengths the threshold is
  crossed only by the slow growth of the screened response; the arrival curve then bends,
  and the front is the branch next to the outlet (larger z). No interval.

Users: the first upward sweep of the tube model (continuum/tube_analysis.py, least squares),
the verify bed's bead displacements (coupling/verify.py, least squares with two branches),
and the cycles of DEM runs (validation/fronts.py and validation/cycles.py, Theil–Sen).
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

__all__ = ["first_above", "arrival_times", "crossings", "clean_episodes", "crossing_time",
           "FrontFit", "fit_front"]


# ------------------------------------------------------------------------------ detection
def first_above(signal, threshold, axis: int = 0) -> np.ndarray:
    """Index along ``axis`` of the first element of ``signal`` strictly above ``threshold``.

    Parameters
    ----------
    signal : array
        E.g. (nt, nz): time along axis 0 gives arrival samples per depth; along axis 1 the
        first depth reached per time.
    threshold : float or array broadcastable to ``signal``

    Returns
    -------
    ndarray of int
        ``signal``'s shape without ``axis``; −1 where the signal never exceeds the threshold.
    """
    above = np.asarray(signal) > threshold
    return np.where(above.any(axis=axis), np.argmax(above, axis=axis), -1)


def arrival_times(time_s, signal, threshold, start: int = 0) -> np.ndarray:
    """Time of the first sample at or after ``start`` at which each column of ``signal``
    (nt, n) is above ``threshold`` (the sample's own time, not interpolated); NaN where it
    never is."""
    t = np.asarray(time_s)
    first = first_above(np.asarray(signal)[start:], threshold, axis=0)
    return np.where(first >= 0, t[start + np.maximum(first, 0)], np.nan)


def crossings(signal, threshold, start, persistence: int, max_events: int,
              flowing: bool = False):
    """Start and stop sample indices of the episodes above ``threshold`` per column.

    Parameters
    ----------
    signal : (nt, n) float64, C-contiguous
    threshold : (n,) float64
    start : int or (n,) int
        First sample scanned, for all columns or per column (at least 1: a crossing lies
        between samples k − 1 and k).
    persistence : int
        A start (stop) counts only if the signal stays above (at or below) θ from it for
        this many samples.
    max_events : int
    flowing : bool
        The state the scan starts in. True makes the first event a stop: the first sample
        from ``start`` on at which the signal stays at or below θ (``on_idx`` is then −1 in
        the first slot), e.g. a blockage looked for from a known time on.

    Returns
    -------
    on_idx, off_idx : (n, max_events) int64
        −1 where absent; an index k means the crossing lies between samples k − 1 and k.
    """
    signal = np.ascontiguousarray(signal, dtype=float)
    starts = np.broadcast_to(np.asarray(start, dtype=np.int64), (signal.shape[1],))
    return _crossings_kernel()(signal, np.ascontiguousarray(threshold, dtype=float),
                               np.ascontiguousarray(starts), int(persistence),
                               int(max_events), bool(flowing))


@functools.lru_cache(maxsize=1)
def _crossings_kernel():
    # numba only for the episode scan: the other detectors (and a DEM worker that imports
    # this module through a hook) never load it
    from numba import njit

    return njit(cache=True)(_scan_crossings)


def _scan_crossings(signal, threshold, starts, persistence, max_events, flowing0):
    """:func:`crossings`' loop (compiled by numba)."""
    nt, nb = signal.shape
    on_idx = -np.ones((nb, max_events), dtype=np.int64)
    off_idx = -np.ones((nb, max_events), dtype=np.int64)
    for j in range(nb):
        th = threshold[j]
        k = max(starts[j], 1)
        flowing = flowing0
        ev = 0
        while k < nt and ev < max_events:
            above = signal[k, j] > th
            if above != flowing:
                # candidate crossing: require persistence
                ok = True
                stop = min(nt, k + persistence)
                for m in range(k, stop):
                    if (signal[m, j] > th) != above:
                        ok = False
                        break
                if ok:
                    if above:
                        on_idx[j, ev] = k
                    else:
                        off_idx[j, ev] = k
                        ev += 1
                    flowing = above
            k += 1
    return on_idx, off_idx


def clean_episodes(on_idx, off_idx, min_stop: int, min_flow: int):
    """Merge pauses shorter than ``min_stop`` samples into the episodes around them, then drop
    episodes shorter than ``min_flow`` samples (a column's events in order, −1 = none).

    Why: a height that has just started to flow can pause briefly (the elastic rebound behind
    a decompaction front in DEM), and a blocked height can twitch after the blockage front
    (its rebound); neither is a cycle of the flow. Loops over columns × events (tens), not
    samples.
    """
    nb, ne = on_idx.shape
    on_out = -np.ones_like(on_idx)
    off_out = -np.ones_like(off_idx)
    for j in range(nb):
        episodes = []
        for e in range(ne):
            if on_idx[j, e] < 0:
                break
            k_on, k_off = int(on_idx[j, e]), int(off_idx[j, e])
            if episodes and episodes[-1][1] >= 0 and k_on - episodes[-1][1] < min_stop:
                episodes[-1][1] = k_off              # pause too short: one episode
            else:
                episodes.append([k_on, k_off])
        kept = [ep for ep in episodes if ep[1] < 0 or ep[1] - ep[0] >= min_flow]
        for e, (k_on, k_off) in enumerate(kept):
            on_out[j, e], off_out[j, e] = k_on, k_off
    return on_out, off_out


def crossing_time(time_s, s, k: int, threshold: float) -> float:
    """Linear interpolation of the ``threshold`` crossing of ``s`` between samples k−1 and k."""
    s0, s1 = s[k - 1], s[k]
    if s1 == s0:
        return float(time_s[k])
    frac = np.clip((threshold - s0) / (s1 - s0), 0.0, 1.0)
    return float(time_s[k - 1] + frac * (time_s[k] - time_s[k - 1]))


# ------------------------------------------------------------------------------ speed
@dataclasses.dataclass(frozen=True)
class FrontFit:
    """A front's arrivals and its line fit z = z₀ + w t (module docstring)."""

    kind: str                       # e.g. "decompaction" or "blockage" ("" if unnamed)
    cycle: int
    z_m: np.ndarray                 # heights the front crossed
    time_s: np.ndarray              # arrival times there
    velocity_m_s: float             # w = dz/dt of the branch next to the outlet (z down: < 0 up)
    velocity_ci_m_s: tuple          # 95 % interval of w (NaN, NaN without one)
    intercept_m: float
    residual_rms_m: float
    systematic_m_s: float = 0.0     # bound on the detection's drift (added to the interval)
    single_line_velocity_m_s: float = math.nan   # w of one line through all arrivals
    break_z_m: float = math.nan     # two branches: the break height, else NaN
    upper_velocity_m_s: float = math.nan         # two branches: w of the branch above it
    bic_single: float = math.nan
    bic_two: float = math.nan

    @property
    def two_branches(self) -> bool:
        return math.isfinite(self.break_z_m)

    @property
    def speed_m_s(self) -> float:
        """|w|, m/s."""
        return abs(self.velocity_m_s)

    @property
    def speed_ci_m_s(self) -> tuple:
        """95 % interval of |w|, m/s (ordered low, high), widened by ``systematic_m_s``."""
        lo, hi = sorted(abs(x) for x in self.velocity_ci_m_s)
        if self.velocity_ci_m_s[0] < 0.0 < self.velocity_ci_m_s[1]:
            lo = 0.0
        return (max(0.0, lo - self.systematic_m_s), hi + self.systematic_m_s)

    @property
    def n_bins(self) -> int:
        return int(self.z_m.size)

    def as_dict(self) -> dict:
        return {"kind": self.kind, "cycle": self.cycle, "speed_m_s": self.speed_m_s,
                "speed_ci_m_s": list(self.speed_ci_m_s), "velocity_m_s": self.velocity_m_s,
                "n_bins": self.n_bins, "residual_rms_m": self.residual_rms_m,
                "systematic_m_s": self.systematic_m_s,
                "direction": "up" if self.velocity_m_s < 0 else "down"}


def _line_rss(y, basis):
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return float(np.sum((basis @ coef - y) ** 2)), coef


def _inverse(b) -> float:
    return float(1.0 / b) if b else math.nan


def _least_squares(z, t, two_branches: bool, min_points: int) -> dict:
    """t = a + b z (and the two-branch model, module docstring): the fields of a FrontFit."""
    n = z.size
    rss1, c1 = _line_rss(t, np.column_stack([np.ones(n), z]))
    w1 = _inverse(c1[1])
    out = {"velocity_m_s": w1, "single_line_velocity_m_s": w1,
           "intercept_m": -c1[0] * w1 if c1[1] else math.nan,
           "residual_rms_m": math.sqrt(rss1 / n) * abs(w1) if c1[1] else math.nan}
    if not two_branches or n < 2 * min_points:
        return out
    zs = np.sort(z)
    best = None
    for k in range(min_points, n - min_points + 1):
        z_break = 0.5 * (zs[k - 1] + zs[k])
        rss, c = _line_rss(t, np.column_stack([np.ones(n), z, np.maximum(0.0, z_break - z)]))
        if best is None or rss < best[0]:
            best = (rss, z_break, c)
    tiny = 1e-30          # an exact fit (synthetic data) must not take log(0)
    bic1 = n * math.log(max(rss1, tiny) / n) + 2 * math.log(n)
    bic2 = n * math.log(max(best[0], tiny) / n) + 4 * math.log(n)
    rss2, z_break, c = best
    if bic2 < bic1 and c[1] < 0:
        w = _inverse(c[1])
        out.update(velocity_m_s=w, break_z_m=float(z_break), bic_single=bic1, bic_two=bic2,
                   upper_velocity_m_s=_inverse(c[1] - c[2]) if c[1] != c[2] else -math.inf,
                   intercept_m=-c[0] * w, residual_rms_m=math.sqrt(rss2 / n) * abs(w))
    return out


def fit_front(z_m, time_s, *, robust: bool = True, two_branches: bool = False,
              time_resolution_s: float = 0.0, min_points: int = 4, kind: str = "",
              cycle: int = 0) -> FrontFit | None:
    """Fit a front's arrivals by z = z₀ + w t (module docstring); None with fewer than 3 finite
    arrivals or all at one time.

    Parameters
    ----------
    z_m, time_s : (n,) arrays
        Heights (z down) and arrival times; NaN times are left out.
    robust : bool
        Theil–Sen with its 95 % interval (True), or least squares of t on z (False).
    two_branches : bool
        Least squares only: allow a break (module docstring).
    time_resolution_s : float
        δt, how far a detected arrival can drift from the front when the front's amplitude
        changes along the section (e.g. half a smoothing window): over a transit
        T = span(z)/|w| that biases |w| by up to |w| δt / T, kept in ``systematic_m_s``.
    min_points : int
        Least arrivals on each side of a break.
    kind, cycle
        Labels carried by the result.
    """
    ok = np.isfinite(time_s)
    z, t = np.asarray(z_m, dtype=float)[ok], np.asarray(time_s, dtype=float)[ok]
    if z.size < 3 or np.ptp(t) == 0.0:
        return None
    if robust:
        from scipy import stats

        slope, intercept, lo, hi = stats.theilslopes(z, t, alpha=0.95)
        resid = z - (intercept + slope * t)
        fields = {"velocity_m_s": float(slope), "velocity_ci_m_s": (float(lo), float(hi)),
                  "intercept_m": float(intercept), "single_line_velocity_m_s": float(slope),
                  "residual_rms_m": float(np.sqrt(np.mean(resid ** 2)))}
    else:
        fields = {"velocity_ci_m_s": (math.nan, math.nan),
                  **_least_squares(z, t, two_branches, min_points)}
    span = float(np.ptp(z))
    w = fields["velocity_m_s"]
    sys_err = w * w * time_resolution_s / span if span > 0 and math.isfinite(w) else 0.0
    return FrontFit(kind=kind, cycle=cycle, z_m=z, time_s=t, systematic_m_s=float(abs(sys_err)),
                    **fields)
