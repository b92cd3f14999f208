"""The physics kernels of ``granpipe verify``: the hooks that measure a coupled DEM + air run and
the fits that analyse it. Importing this module runs nothing; validation/verify.py builds the
runs, sequences the checks and gives the verdict.

1. Pressure diffusion in the static packing (closed ends): an initial p₀ + A cos(π z/L) relaxes
   at the rate D λ₁ of the first discrete Neumann mode, λ₁ = (2/h²)(1 − cos(π h/L)) → (π/L)²
   (:func:`fit_cosine_decay`); fitted D against D = γ p K/((1 − c̄) η_a) (SPEC §4.4), K
   Carman–Kozeny at the bed's c(z) (:func:`expected_mode_diffusivity`).
2. Steady permeation (open ends, isothermal, p_top = p₀ + Δp): mass flux against the
   compressible-Darcy solution for K(z) piecewise constant on the measured c(z):
   F = ρ_ref (p_a² − p_b²) / (2 η_a p_ref ∫ dz/K). Also p² linear in ∫ dz/K. The state at each
   refresh is kept by :class:`TracingAirCoupling` (:func:`steady_permeation_flux`).
3. Momentum: the air force LIGGGHTS actually applies, against π R² (p_bottom − p_top), at
   every refresh of check 2's run (:func:`applied_force_errors`). Measured from LIGGGHTS' own
   per-atom force array (:meth:`TracingAirCoupling.applied_force_up_n`): at each refresh the
   beads' forces are evaluated twice at the same positions and velocities (``run 0``), with
   the air's per-atom fields zeroed and with them as written, and the difference
   Σ_i (f_z,i^air − f_z,i^no air) is the force the engine added (contacts, walls and gravity
   cancel exactly: same positions, same contact history). Not the hook's own sum of its
   arrays, which equals π R² Δp by construction: this fails if LIGGGHTS does not apply the
   fields (fix not bound, wrong field, gravity folded in twice).
4. Isentropic response in the trapped regime (K scaled, SPEC §7): δp/δc during the fast
   decompaction after opening (:func:`isentropic_slope_from_fields`), against
   γ p₀/(c̄(1 − c̄)) (the consistent slope; the paper's γ p₀/(1 − c̄) is printed beside it).
5. Decompaction-front speed (tracked by per-bead displacement, by id: :class:`FrontTracker`,
   :func:`front_speed_from_displacements`) against √(v_sound² + c_skeleton²), c_skeleton
   measured without air on the same bed. And the ratio of front speeds at 4 p₀ and p₀ (≈ 2
   when the air controls the front; expected value from the same formula). On a long section
   the wall screens the front (Janssen): its amplitude decays with height, and above a break
   the threshold is crossed only by the slow growth of the screened response; the speed is
   that of the arrival branch next to the outlet (:func:`front_arrival_regimes`), the break
   depth and upper branch are reported.
"""
from __future__ import annotations

import math

import numpy as np

from continuum.fields import load_fields
from continuum.fronts import arrival_times, fit_front
from continuum.relations import (GAMMA_AIR, P0_PA, carman_kozeny_permeability,
                                 pressure_diffusivity)
from coupling.hook import AirCoupling, column_geometry

__all__ = ["TracingAirCoupling", "FrontTracker", "fit_cosine_decay", "expected_mode_diffusivity",
           "steady_permeation_flux", "applied_force_errors", "front_arrival_regimes",
           "front_speed_from_displacements", "isentropic_samples", "isentropic_slope_from_fields"]


# ---------------------------------------------------------------------------- hooks (child side)
class TracingAirCoupling(AirCoupling):
    """AirCoupling that also keeps a trace of each refresh (for the static checks)."""

    track_total_force = True      # the hook's own Σ (a − b v_z), beside the applied force

    def __init__(self, air_params, section_config, initial_pressure_pa=None, record=True,
                 measure_applied_force=False):
        super().__init__(air_params, section_config, initial_pressure_pa, record)
        # check 3: measure the force LIGGGHTS applies (two `run 0` per refresh), which needs
        # the refresh between runs, not inside one
        self.measure_applied_force = bool(measure_applied_force)
        if self.measure_applied_force:
            self.in_run = False
        self.trace = {"time_s": [], "pressure_pa": [], "c": [], "v": [], "w_face_m_s": [],
                      "force_up_n": [], "applied_force_up_n": [],
                      "expected_force_up_n": [], "face_flux_kg_m2_s": []}

    def _air_fields(self, engine):
        """The per-atom views the air force is read from (coupling/hook.py, both fix paths)."""
        from coupling.hook import (FIELD_DRAG, FIELD_DRAG_COEFFICIENT, FIELD_EXPLICIT_FORCE,
                                   FIELD_FORCE_UP)
        if self.native_force:
            return [engine.extract_fix_peratom(FIELD_FORCE_UP), engine.extract_fix_peratom(FIELD_DRAG)]
        return [engine.extract_fix_peratom_array(FIELD_EXPLICIT_FORCE, 3),
                engine.extract_fix_peratom(FIELD_DRAG_COEFFICIENT)]

    def applied_force_up_n(self, engine) -> float:
        """Σ_i f_z,i with the air minus without it, from LIGGGHTS' force array (module
        docstring, check 3). Leaves the fields and the force array as they were written."""
        ids = np.asarray(engine.ids()).copy()
        saved = [np.array(f, copy=True) for f in self._air_fields(engine)]
        for f in self._air_fields(engine):
            f[...] = 0.0
        engine.run(0, pre=True)
        f_off = float(np.sum(engine.forces()[:, 2]))
        # restore by id: the setup may have sorted the atoms
        now = np.asarray(engine.ids())
        order = np.argsort(ids)
        where = order[np.searchsorted(ids, now, sorter=order)]
        for f, old in zip(self._air_fields(engine), saved):
            f[...] = old[where]
        engine.run(0, pre=True)                  # leaves f as the next step expects it
        f_on = float(np.sum(engine.forces()[:, 2]))
        total = f_on - f_off
        if engine.comm is not None:
            total = float(engine.allreduce_sum(total))
        return total

    def _log(self, time_s):
        t = self.trace
        t["time_s"].append(float(time_s))
        t["pressure_pa"].append(self.column.pressure_pa.tolist())
        t["c"].append(self.c.tolist())
        t["v"].append(self.v.tolist())
        t["w_face_m_s"].append(np.asarray(self.column.face_advection_m_s).tolist())
        t["force_up_n"].append(self.last_total_force_up_n)
        t["expected_force_up_n"].append(self.expected_net_force_up_n())
        t["face_flux_kg_m2_s"].append(self.column.face_flux_kg_m2_s.tolist())

    def start(self, engine, time_s, run_dir):
        super().start(engine, time_s, run_dir)
        self._log(time_s)

    def after_steps(self, engine, step, time_s):
        super().after_steps(engine, step, time_s)
        if self.measure_applied_force:
            self.trace["applied_force_up_n"].append(self.applied_force_up_n(engine))
        self._log(time_s)

    def finish(self, run_dir):
        out = super().finish(run_dir)
        out["trace"] = self.trace
        out["rho_ref_kg_m3"] = self.column.rho_ref_kg_m3
        out["permeability_m2"] = self.column.permeability_m2.tolist()
        return out


class FrontTracker:
    """Per-bead downward displacement by id, averaged over beads grouped by initial depth."""

    name = "front"
    stages = frozenset({"static", "flow"})

    def __init__(self, section_config, interval_steps=4, bin_width_m=0.5e-3):
        self.interval_steps = int(interval_steps)
        z_top, z_bot, _, _ = column_geometry(section_config)
        self.z_top, self.length = z_top, z_top - z_bot
        self.n_bins = max(1, int(round(self.length / bin_width_m)))
        self.h = self.length / self.n_bins
        self.times, self.disp = [], []

    def commands(self):
        return []

    def start(self, engine, time_s, run_dir):
        ids = np.asarray(engine.ids()).copy()
        z = np.asarray(engine.positions()[:, 2]).copy()
        depth = self.z_top - z
        self.ref_ids = ids
        self.ref_z = z
        self.group = np.floor(depth / self.h).astype(int)
        inside = (self.group >= 0) & (self.group < self.n_bins)
        self.count = np.bincount(self.group[inside], minlength=self.n_bins)
        self.inside = inside
        self._record(engine, time_s)

    def _record(self, engine, time_s):
        ids = np.asarray(engine.ids())
        z = np.asarray(engine.positions()[:, 2])
        row = np.empty(int(max(ids.max(), self.ref_ids.max())) + 1, dtype=np.int64)
        row[ids] = np.arange(ids.size)
        dz_down = self.ref_z - z[row[self.ref_ids]]
        ok = self.inside & (np.abs(dz_down) < 1e-3)          # drop beads that wrapped
        sums = np.bincount(self.group[ok], weights=dz_down[ok], minlength=self.n_bins)
        counts = np.bincount(self.group[ok], minlength=self.n_bins)
        self.times.append(float(time_s))
        self.disp.append((sums / np.maximum(counts, 1)).tolist())

    def after_steps(self, engine, step, time_s):
        self._record(engine, time_s)

    def finish(self, run_dir):
        return {"time_s": self.times, "mean_displacement_m": self.disp,
                "depth_m": ((np.arange(self.n_bins) + 0.5) * self.h).tolist(),
                "beads_per_group": self.count.tolist()}




# ---------------------------------------------------------------------------- analysis (pure)
def fit_cosine_decay(times_s, pressures_pa, z_m, length_m, h_m):
    """Fitted D from the decay of the first Neumann mode's amplitude (module docstring)."""
    p = np.asarray(pressures_pa)
    mode = np.cos(np.pi * np.asarray(z_m) / length_m)
    amp = (p - p.mean(axis=1, keepdims=True)) @ mode / (mode @ mode)
    t = np.asarray(times_s) - times_s[0]
    keep = amp > 0.05 * amp[0]                    # stay above round-off/noise
    rate = -np.polyfit(t[keep], np.log(amp[keep]), 1)[0]
    lam = 2.0 / h_m ** 2 * (1.0 - math.cos(math.pi * h_m / length_m))
    return rate / lam, amp, int(keep.sum())


def expected_mode_diffusivity(c_profile, length_m, h_m, p_pa=P0_PA, gamma=GAMMA_AIR):
    """D = γ p K/((1 − c) η_a) for the first closed-end mode of a column with measured c(z).

    The packing is not uniform (the loose top layer, the wall near the cone), and D(c) is
    strongly nonlinear, so D at the mean c is not the rate of the mode. First-order
    perturbation theory gives the mode's rate as D_eff λ₁ with
    D_eff = γ p ⟨K⟩_s / (η_a ⟨1 − c⟩_c), ⟨·⟩_s weighted by sin²(π z/L) on the faces (where
    the mode's gradient is) and ⟨·⟩_c by cos²(π z/L) in the bins. Returns (D_eff, D(c̄)).
    """
    from continuum.relations import AIR_VISCOSITY_PA_S

    c = np.asarray(c_profile, dtype=float)
    n = c.size
    k = carman_kozeny_permeability(c)
    k_face = 2 * k[:-1] * k[1:] / (k[:-1] + k[1:])
    z_face = np.arange(1, n) * h_m
    z_cell = (np.arange(n) + 0.5) * h_m
    ws = np.sin(np.pi * z_face / length_m) ** 2
    wc = np.cos(np.pi * z_cell / length_m) ** 2
    k_eff = float(np.sum(ws * k_face) / np.sum(ws))
    phi_eff = float(np.sum(wc * (1 - c)) / np.sum(wc))
    d_eff = gamma * p_pa * k_eff / (AIR_VISCOSITY_PA_S * phi_eff)
    c_bar = float(c.mean())
    return d_eff, float(pressure_diffusivity(carman_kozeny_permeability(c_bar), c_bar, p_pa, gamma))


def steady_permeation_flux(trace, permeability_m2, bin_width_m, rho_ref_kg_m3, viscosity_pa_s,
                           top_pressure_pa, p0_pa=P0_PA):
    """Check 2: (measured, expected) steady mass flux through the plugged bed, kg/(m² s), and
    details.

    Expected: F = ρ_ref (p_top² − p₀²) / (2 η_a p₀ ∫ dz/K), K piecewise constant on the bins
    (``permeability_m2``, n_bins, m², at the end of the run; ``bin_width_m`` h), p₀ the bottom
    and the reference pressure. Measured: the solver's face fluxes relative to the grains
    (SPEC eq. 3: the bed still creeps under the added load, so the air carried by the grains,
    upwind ρ times the face advection speed, is taken out), averaged over the last quarter of
    the refreshes and over the interior faces. ``trace``: :class:`TracingAirCoupling`'s.
    Details: the flux's spread over the faces (relative) and the largest departure of p² from
    a line in ∫ dz/K (relative to p_top² − p₀²).
    """
    tr = trace
    k_end = np.asarray(permeability_m2)
    h = bin_width_m
    resistance = float(np.sum(h / k_end))
    f_exp = rho_ref_kg_m3 * (top_pressure_pa ** 2 - p0_pa ** 2) / (2 * viscosity_pa_s * p0_pa * resistance)
    n_tail = max(1, len(tr["time_s"]) // 4)
    rel_flux = []
    for k in range(len(tr["time_s"]) - n_tail, len(tr["time_s"])):
        p_k = np.asarray(tr["pressure_pa"][k])
        rho_k = rho_ref_kg_m3 * p_k / p0_pa
        w_face = np.asarray(tr["w_face_m_s"][k])[1:-1]   # what the solver advected with
        rho_up = np.where(w_face > 0, rho_k[:-1], rho_k[1:])
        f_k = np.asarray(tr["face_flux_kg_m2_s"][k])[1:-1]
        rel_flux.append(f_k - w_face * rho_up)
    flux = np.mean(rel_flux, axis=0)
    f_meas = float(np.mean(flux))
    p_end = np.asarray(tr["pressure_pa"][-1])
    s_coord = np.concatenate([[0.0], np.cumsum(h / k_end) - 0.5 * h / k_end, [resistance]])
    psq = np.concatenate([[top_pressure_pa ** 2], p_end ** 2, [p0_pa ** 2]])
    lin = np.polyfit(s_coord, psq, 1)
    psq_dev = float(np.max(np.abs(np.polyval(lin, s_coord) - psq)) / (top_pressure_pa ** 2 - p0_pa ** 2))
    return f_meas, f_exp, {"flux_spread_over_faces": float(np.ptp(flux) / abs(f_meas)),
                           "p_squared_max_deviation_from_linear": psq_dev}


def applied_force_errors(trace):
    """Check 3 on :class:`TracingAirCoupling`'s trace of a run with ``measure_applied_force``:
    (applied force at the last refresh, π R² (p_bottom − p_top) there, both N upward; the largest
    relative error of the applied force over the refreshes; the same for the hook's own sum of
    its arrays, None without refreshes; the number of refreshes). The refreshes are those after
    the first (the start's fields are written before any force evaluation)."""
    tr = trace
    f_app = np.asarray(tr["applied_force_up_n"])
    f_upx = np.asarray(tr["expected_force_up_n"])[-len(f_app):] if len(f_app) else np.zeros(0)
    f_own = np.asarray(tr["force_up_n"])[-len(f_app):] if len(f_app) else np.zeros(0)
    err = (float(np.max(np.abs(f_app - f_upx)) / np.max(np.abs(f_upx)))
           if len(f_app) and np.max(np.abs(f_upx)) > 0 else float("inf"))
    own_err = (float(np.max(np.abs(f_own - f_upx)) / np.max(np.abs(f_upx)))
               if len(f_app) and np.max(np.abs(f_upx)) > 0 else None)
    return (float(f_app[-1]) if len(f_app) else float("nan"),
            float(f_upx[-1]) if len(f_upx) else float("nan"), err, own_err, len(f_app))


def front_arrival_regimes(depth_m, arrival_s, min_points=4):
    """Arrival time against depth: one straight line, or two joined at a break (BIC), by
    :func:`continuum.fronts.fit_front` (least squares, ``two_branches``; its module docstring
    gives the model and why a screened front bends the arrival curve).

    Returns a dict: ``front_m_s`` (speed of the branch next to the outlet, upward positive),
    ``single_line_m_s``, ``two_regimes`` (bool), and with two regimes ``break_depth_m`` and
    ``upper_branch_m_s``.
    """
    fit = fit_front(depth_m, arrival_s, robust=False, two_branches=True, min_points=min_points)
    n = int(np.isfinite(np.asarray(arrival_s, float)).sum())
    if fit is None:
        return {"single_line_m_s": float("nan"), "two_regimes": False, "n_points": n,
                "front_m_s": float("nan")}
    # depth is SPEC's z (down from the top): the upward speed is −w
    out = {"single_line_m_s": -fit.single_line_velocity_m_s, "two_regimes": fit.two_branches,
           "n_points": n, "front_m_s": -fit.velocity_m_s}
    if fit.two_branches:
        out.update(break_depth_m=fit.break_z_m, upper_branch_m_s=-fit.upper_velocity_m_s,
                   bic_single=fit.bic_single, bic_two=fit.bic_two)
    return out


def front_speed_from_displacements(times_s, disp_m, depth_m, open_time_s, fit_range=(0.15, 0.85),
                                   noise_factor=3.0, min_threshold_m=2e-9):
    """Decompaction-front speed, m/s (upward positive), from per-depth mean displacements.

    Arrival at a depth = first time after opening that the mean downward displacement since
    opening exceeds a threshold = max(noise_factor × the largest excursion seen over the
    plugged stage's last samples at the fitted depths, min_threshold_m). Needs a bed at rest
    when plugged (a creeping bed raises the threshold until no arrival is seen). The arrivals
    at the depths in ``fit_range`` of the column (away from the agitated top and the cone)
    are fitted by :func:`front_arrival_regimes`: the speed is that of the branch next to the
    outlet, which is the whole range when the front is not screened out before the top.
    The details give the single-line speed and the front speed at half and twice the
    threshold (how much the pick depends on it).
    """
    t = np.asarray(times_s)
    d = np.asarray(disp_m)
    depth = np.asarray(depth_m)
    i_open = int(np.searchsorted(t, open_time_s - 1e-12))
    i_open = min(i_open, len(t) - 1)
    length = depth[-1] + (depth[1] - depth[0]) / 2 if depth.size > 1 else depth[0] * 2
    in_range = (depth >= fit_range[0] * length) & (depth <= fit_range[1] * length)
    base = d[i_open]
    # noise over the depths that are fitted (the agitated top layer is excluded from both)
    before = (d[max(0, i_open - 20):i_open + 1] - base)[:, in_range]
    noise = float(np.max(np.abs(before))) if before.size else 0.0
    threshold = max(noise_factor * noise, min_threshold_m)
    after = d[i_open:] - base

    def arrivals(level):
        return arrival_times(t[i_open:], after, level)

    def fit(arrival):
        sel = in_range & np.isfinite(arrival)
        if sel.sum() < 3:
            return None, sel
        return front_arrival_regimes(depth[sel], arrival[sel]), sel

    arrival = arrivals(threshold)
    regimes, sel = fit(arrival)
    if regimes is None:
        return float("nan"), {"threshold_m": threshold, "arrival_s": (arrival - open_time_s).tolist()}
    sensitivity = {}
    for factor in (0.5, 2.0):
        other, _ = fit(arrivals(factor * threshold))
        sensitivity[f"{factor:g}x_threshold_m_s"] = other["front_m_s"] if other else float("nan")
    detail = {"threshold_m": threshold, "noise_m": noise,
              "arrival_s": (arrival - open_time_s).tolist(),
              "fitted_depths_m": depth[sel].tolist(), "regimes": regimes,
              "threshold_sensitivity": sensitivity}
    return float(regimes["front_m_s"]), detail


def isentropic_samples(run_dir, window_s, depth_range=(0.15, 0.85)):
    """(δc, δp, c̄): changes from the state at opening over (bin, t) in the first ``window_s``
    after opening, for the bins whose centres lie in ``depth_range`` (fractions of the
    column), and the mean c of those bins at opening. ``run_dir``: a run directory or its
    ``fields.npz`` (read by :func:`continuum.fields.load_fields`)."""
    f = load_fields(run_dir)
    t, c, p = f.time_s, f.particle_fraction, f.pressure_pa
    t_open = float(f.outlet_open_time_s)
    i0 = int(np.searchsorted(t, t_open - 1e-12))
    sel = (t >= t_open) & (t <= t_open + window_s)
    z, length = f.z_m, float(f.section_length_m)
    inner = (z >= depth_range[0] * length) & (z <= depth_range[1] * length)
    dc = (c[sel][:, inner] - c[i0, inner]).ravel()
    dp = (p[sel][:, inner] - p[i0, inner]).ravel()
    return dc, dp, float(np.mean(c[i0, inner]))


def isentropic_slope_from_fields(run_dir, window_s, depth_range=(0.15, 0.85)):
    """δp/δc regression (through the origin) over the :func:`isentropic_samples`."""
    dc, dp, c_bar = isentropic_samples(run_dir, window_s, depth_range)
    slope = float(np.dot(dc, dp) / np.dot(dc, dc))
    corr = float(np.corrcoef(dc, dp)[0, 1])
    return slope, c_bar, {"n_points": int(dc.size), "correlation": corr,
                          "dc_range": [float(dc.min()), float(dc.max())]}
