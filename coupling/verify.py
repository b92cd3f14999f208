"""``granpipe verify``: physics cross-checks of the coupled air, run for real (DEM + air).

Every check runs LIGGGHTS through dem's protocol (cached settled bed → plugged "static" stage
→ open → "flow") with the air hook, in a worker process (an engine crash is an exception).

1. Pressure diffusion in the static packing (closed ends): an initial p₀ + A cos(π z/L) relaxes
   at the rate D λ₁ of the first discrete Neumann mode, λ₁ = (2/h²)(1 − cos(π h/L)) → (π/L)²;
   fitted D against D = γ p K/((1 − c̄) η_a) (SPEC §4.4), K Carman–Kozeny at the bed's c̄. 5 %.
   Physical K; the air is sub-stepped (its e-folding time is a few DEM steps).
2. Steady permeation (open ends, isothermal, p_top = p₀ + Δp): mass flux against the
   compressible-Darcy solution for K(z) piecewise constant on the measured c(z):
   F = ρ_ref (p_a² − p_b²) / (2 η_a p_ref ∫ dz/K). 1 %. Also p² linear in ∫ dz/K.
3. Momentum: the air force LIGGGHTS actually applies, against π R² (p_bottom − p_top), at
   every refresh of check 2's run. Measured from LIGGGHTS' own per-atom force array: at each
   refresh the beads' forces are evaluated twice at the same positions and velocities
   (``run 0``), with the air's per-atom fields zeroed and with them as written, and the
   difference Σ_i (f_z,i^air − f_z,i^no air) is the force the engine added (contacts, walls
   and gravity cancel exactly: same positions, same contact history). Not the hook's own sum
   of its arrays, which equals π R² Δp by construction: this fails if LIGGGHTS does not apply
   the fields (fix not bound, wrong field, gravity folded in twice). Round-off (1e-9): the two
   evaluations differ only by the air force added to each bead's force
   (tests/coupling/test_coupling_verify.py).
4. Isentropic response in the trapped regime (K scaled, SPEC §7): δp/δc during the fast
   decompaction after opening, against γ p₀/(c̄(1 − c̄)) (the consistent slope; the paper's
   γ p₀/(1 − c̄) is printed beside it). 20 %.
5. Decompaction-front speed (tracked by per-bead displacement, by id) against
   √(v_sound² + c_skeleton²), c_skeleton measured without air on the same bed. 20 %. And the
   ratio of front speeds at 4 p₀ and p₀ (≈ 2 when the air controls the front; expected value
   from the same formula). On a long section the wall screens the front (Janssen): its
   amplitude decays with height, and above a break the threshold is crossed only by the slow
   growth of the screened response; the speed is that of the arrival branch next to the
   outlet (:func:`front_arrival_regimes`), the break depth and upper branch are reported.
Each check prints measured, expected, tolerance, pass/fail and the regime number L v_sound/D.

The verify beds are settled to ``VERIFY_SETTLE_VELOCITY_M_S`` (bulk rms speed; the top layer to
10× that, dem/run.py's criterion), stricter than dem's default: checks 2, 4 and 5 measure
departures from rest, so they need a plugged bed at rest (see :func:`verify_configs`).
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from continuum.fields import load_fields
from continuum.fronts import arrival_times, fit_front
from continuum.relations import (GAMMA_AIR, P0_PA, carman_kozeny_permeability,
                                 isentropic_slope_consistent, isentropic_slope_paper,
                                 mixture_sound_speed, pressure_diffusivity)
from coupling.hook import AirCoupling, column_geometry, regime_number_of
from coupling.params import AirParams

__all__ = ["CheckResult", "run_verify", "verify_configs", "TracingAirCoupling", "FrontTracker",
           "front_speed_from_displacements"]


@dataclasses.dataclass(frozen=True)
class CheckResult:
    """Outcome of one physics check."""

    name: str
    measured: float
    expected: float
    tolerance: float          # relative
    passed: bool
    regime_number: float
    unit: str = ""
    detail: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "passed", bool(self.passed))
        object.__setattr__(self, "measured", float(self.measured))
        object.__setattr__(self, "expected", float(self.expected))

    def to_mapping(self):
        return dataclasses.asdict(self)

    def line(self) -> str:
        return (f"{'PASS' if self.passed else 'FAIL'}  {self.name}: measured {self.measured:.5g} "
                f"{self.unit}, expected {self.expected:.5g} {self.unit}, tolerance "
                f"{self.tolerance:.3g} (relative), regime L·v_sound/D = {self.regime_number:.3g}")


# relative tolerances of the checks (module docstring gives the reason for each)
DIFFUSION_TOLERANCE = 0.05
PERMEATION_TOLERANCE = 0.01
MOMENTUM_TOLERANCE = 1e-9
ISENTROPIC_TOLERANCE = 0.2
FRONT_TOLERANCE = 0.2


def _rel(measured, expected):
    return abs(measured - expected) / abs(expected) if expected else float("inf")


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


def verify_setup(cfg_mapping, air_mapping, options):
    """``setup`` of one verify run (:func:`dem.hooks.build_section`): the section config and
    verify's own hooks (the tracing air coupling, the front tracker), built in the worker."""
    from dem.config import config_from_mapping

    cfg = config_from_mapping(cfg_mapping)
    hooks = []
    if air_mapping is not None:
        params = AirParams.from_mapping(air_mapping)
        initial = None
        if options.get("cosine_amplitude_pa"):
            amp, length = options["cosine_amplitude_pa"], options["column_length_m"]
            initial = lambda z: params.p0_pa + amp * np.cos(np.pi * z / length)  # noqa: E731
        hooks.append(TracingAirCoupling(params, cfg, initial, record=True,
                                        measure_applied_force=options.get("measure_applied_force", False)))
    if options.get("track_front"):
        hooks.append(FrontTracker(cfg, options.get("track_interval_steps", 4)))
    return cfg, hooks


def _run(cfg_mapping, run_dir, air_mapping, options, progress_label, cache_dir=None):
    from dem.config import config_from_mapping
    from dem.launcher import Launch, launch_section

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    from dem.output import progress_printer

    print(f"granpipe verify: {progress_label} …", file=sys.stderr, flush=True)
    # the stage progress bar too: settling a verify bed from scratch takes many minutes
    out = launch_section(config_from_mapping(cfg_mapping), run_dir, Launch(),
                         setup=f"{__name__}:verify_setup",
                         setup_kwargs={"air_mapping": air_mapping, "options": options},
                         cache_dir=cache_dir, progress=progress_printer())
    print(f"\ngranpipe verify: {progress_label} done in {time.perf_counter() - t0:.1f} s",
          file=sys.stderr, flush=True)
    return out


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


# ---------------------------------------------------------------------------- configs
VERIFY_SETTLE_VELOCITY_M_S = 4e-4   # bulk rms speed of a verify bed at rest (verify_configs)


def verify_configs(quick: bool):
    """(section config mapping, sizes) for quick (CI) or full verification."""
    # The static checks (permeation, δp/δc from rest, front arrival from per-bead displacement)
    # need a bed at rest when plugged: dem's default criterion (bulk < 2 mm/s, loose top layer
    # < 20 mm/s) leaves the top layer rattling at ≈ 15 mm/s on the 5 mm bed, and its impacts
    # keep the plugged column creeping. 0.4 mm/s bulk / 4 mm/s top (the factor 10 of
    # dem.deck.SURFACE_SPEED_FACTOR) is about as still as dem's former all-bead 2 mm/s.
    settle = {"settle_velocity_m_s": VERIFY_SETTLE_VELOCITY_M_S}
    if quick:
        section = {"geometry": {"section_length_m": 5e-3}, "protocol": dict(settle),
                   "output": {"snapshot_interval_s": 0.0}}
        sizes = {"permeability_scale": 0.003, "flow_s": 4e-4, "flow_s_no_air": 1.5e-3,
                 "static_s": 1.5e-4}
    else:
        section = {"geometry": {"section_length_m": 20e-3}, "protocol": dict(settle),
                   "output": {"snapshot_interval_s": 0.0}}
        sizes = {"permeability_scale": 0.01, "flow_s": 2.0e-3, "flow_s_no_air": 6e-3,
                 "static_s": 2e-4}
    return section, sizes


def _with_protocol(section, static_s, flow_s):
    out = {k: dict(v) for k, v in section.items()}
    out.setdefault("protocol", {}).update({"static_s": static_s, "flow_s": flow_s})
    return out


# Long by design: the five checks in order, each a run + its expected value; they share the runs.
def run_verify(quick=True, out_dir=None, cache_dir=None):
    """Run the five checks; returns a list of :class:`CheckResult` (see module docstring)."""
    from dem.config import config_from_mapping

    out_dir = Path(out_dir) if out_dir else Path("runs") / ("verify-quick" if quick else "verify")
    section, sizes = verify_configs(quick)
    cfg0 = config_from_mapping(section)
    dt = cfg0.timestep_s
    z_top, z_bot, radius, rho = column_geometry(cfg0)
    length = z_top - z_bot
    results = []

    # --- 1. pressure diffusion (physical K, closed ends, sub-stepped air)
    air1 = {"top_boundary": "closed", "bottom_boundary": "closed", "air_substeps": 40,
            "sample_interval_s": dt}
    s1 = _run(_with_protocol(section, 16 * dt, dt), out_dir / "diffusion", air1,
              {"cosine_amplitude_pa": 200.0, "column_length_m": length},
              "check 1 pressure diffusion", cache_dir)
    a1 = s1["air"]
    tr = a1["trace"]
    h = a1["bin_width_m"]
    z = (np.arange(a1["n_bins"]) + 0.5) * h
    d_fit, amp, n_used = fit_cosine_decay(tr["time_s"], tr["pressure_pa"], z, length, h)
    c_prof = np.asarray(tr["c"][0])
    c_bar = float(np.mean(c_prof))
    p1 = AirParams.from_mapping(air1)
    d_exp, d_cbar = expected_mode_diffusivity(c_prof, length, h, P0_PA)
    results.append(CheckResult(
        "1 pressure diffusion, fitted D", d_fit, d_exp, DIFFUSION_TOLERANCE,
        _rel(d_fit, d_exp) <= DIFFUSION_TOLERANCE,
        regime_number_of(p1, length, c_bar), "m²/s",
        {"c_bar": c_bar, "D_at_c_bar_m2_s": d_cbar, "samples_used": n_used,
         "amplitude_pa": [float(a) for a in amp[:n_used]]}))

    # --- 2./3. steady permeation, isothermal, open ends, Δp at the top; momentum on every refresh
    dp = 50.0
    air2 = {"thermodynamics": "isothermal", "top_pressure_pa": P0_PA + dp, "sample_interval_s": 10 * dt}
    s2 = _run(_with_protocol(section, 800 * dt, dt), out_dir / "permeation", air2,
              {"measure_applied_force": True},
              "checks 2–3 steady permeation + momentum", cache_dir)
    a2 = s2["air"]
    tr = a2["trace"]
    k_end = np.asarray(a2["permeability_m2"])
    h = a2["bin_width_m"]
    resistance = float(np.sum(h / k_end))
    p2 = AirParams.from_mapping(air2)
    rho_ref = a2["rho_ref_kg_m3"]
    f_exp = rho_ref * ((P0_PA + dp) ** 2 - P0_PA ** 2) / (2 * p2.viscosity_pa_s * P0_PA * resistance)
    # Darcy flux RELATIVE TO THE GRAINS (SPEC eq. 3): the bed still creeps under the added
    # load, so the air carried by the grains, ρ φ_f v_f, is taken out; averaged over the last
    # quarter of the plugged stage.
    n_tail = max(1, len(tr["time_s"]) // 4)
    rel_flux = []
    for k in range(len(tr["time_s"]) - n_tail, len(tr["time_s"])):
        p_k = np.asarray(tr["pressure_pa"][k])
        rho_k = rho_ref * p_k / P0_PA
        w_face = np.asarray(tr["w_face_m_s"][k])[1:-1]   # what the solver advected with
        rho_up = np.where(w_face > 0, rho_k[:-1], rho_k[1:])
        f_k = np.asarray(tr["face_flux_kg_m2_s"][k])[1:-1]
        rel_flux.append(f_k - w_face * rho_up)
    flux = np.mean(rel_flux, axis=0)
    f_meas = float(np.mean(flux))
    c2 = float(np.mean(tr["c"][-1]))
    p_end = np.asarray(tr["pressure_pa"][-1])
    s_coord = np.concatenate([[0.0], np.cumsum(h / k_end) - 0.5 * h / k_end, [resistance]])
    psq = np.concatenate([[(P0_PA + dp) ** 2], p_end ** 2, [P0_PA ** 2]])
    lin = np.polyfit(s_coord, psq, 1)
    psq_dev = float(np.max(np.abs(np.polyval(lin, s_coord) - psq)) / ((P0_PA + dp) ** 2 - P0_PA ** 2))
    results.append(CheckResult(
        "2 steady permeation, mass flux", f_meas, f_exp, PERMEATION_TOLERANCE,
        _rel(f_meas, f_exp) <= PERMEATION_TOLERANCE,
        regime_number_of(p2, length, c2), "kg/(m² s)",
        {"flux_spread_over_faces": float(np.ptp(flux) / abs(f_meas)),
         "p_squared_max_deviation_from_linear": psq_dev, "c_bar": c2}))
    # the refreshes after the first (the start's fields are written before any force evaluation)
    f_app = np.asarray(tr["applied_force_up_n"])
    f_upx = np.asarray(tr["expected_force_up_n"])[-len(f_app):] if len(f_app) else np.zeros(0)
    f_own = np.asarray(tr["force_up_n"])[-len(f_app):] if len(f_app) else np.zeros(0)
    err = (float(np.max(np.abs(f_app - f_upx)) / np.max(np.abs(f_upx)))
           if len(f_app) and np.max(np.abs(f_upx)) > 0 else float("inf"))
    results.append(CheckResult(
        "3 momentum: air force LIGGGHTS applied vs πR²(p_bottom − p_top)",
        float(f_app[-1]) if len(f_app) else float("nan"),
        float(f_upx[-1]) if len(f_upx) else float("nan"), MOMENTUM_TOLERANCE,
        err <= MOMENTUM_TOLERANCE, regime_number_of(p2, length, c2), "N",
        {"max_relative_error_over_refreshes": err, "refreshes": len(f_app),
         "hook_own_sum_max_relative_error": (float(np.max(np.abs(f_own - f_upx)) / np.max(np.abs(f_upx)))
                                             if len(f_app) and np.max(np.abs(f_upx)) > 0 else None)}))

    # --- 4./5. trapped regime: flow runs with air at p0 and 4 p0, and without air
    scale = sizes["permeability_scale"]
    sample = 4 * dt
    runs = {}
    for label, air in (("air_p0", {"permeability_scale": scale, "sample_interval_s": sample}),
                       ("air_4p0", {"permeability_scale": scale, "sample_interval_s": sample,
                                    "p0_pa": 4 * P0_PA}),
                       ("no_air", None)):
        flow_s = sizes["flow_s_no_air"] if air is None else sizes["flow_s"]
        runs[label] = _run(_with_protocol(section, sizes["static_s"], flow_s),
                           out_dir / label, air, {"track_front": True, "track_interval_steps": 4},
                           f"checks 4–5 flow run {label}", cache_dir)
    speeds, details = {}, {}
    for label, s in runs.items():
        fr = s["front"]
        speeds[label], details[label] = front_speed_from_displacements(
            fr["time_s"], fr["mean_displacement_m"], fr["depth_m"], s["outlet_open_time_s"])
    p_air = AirParams(permeability_scale=scale)
    c_bed = runs["air_p0"]["air"]["bed_particle_fraction"]
    regime = regime_number_of(p_air, length, c_bed)
    # window: from opening until the front reaches the shallowest depth of the front fit;
    # bins: the same depth range as the front fit (away from the loose top and the cone)
    arr = np.asarray(details["air_p0"].get("arrival_s", [np.nan]), dtype=float)
    window = float(np.nanmax(arr)) if np.any(np.isfinite(arr)) else sizes["flow_s"]
    slope, c_bar, sdet = isentropic_slope_from_fields(out_dir / "air_p0", window,
                                                      depth_range=(0.15, 0.85))
    sdet["window_s"] = window
    slope_exp = float(isentropic_slope_consistent(c_bar, P0_PA))
    sdet["paper_slope_pa"] = float(isentropic_slope_paper(c_bar, P0_PA))
    sdet["measured_over_consistent"] = slope / slope_exp
    results.append(CheckResult(
        "4 isentropic response δp/δc (trapped regime)", slope, slope_exp, ISENTROPIC_TOLERANCE,
        _rel(slope, slope_exp) <= ISENTROPIC_TOLERANCE, regime, "Pa", sdet))
    c_sk = speeds["no_air"]
    v_s = float(mixture_sound_speed(c_bed, P0_PA))
    v_exp = math.hypot(v_s, c_sk)
    results.append(CheckResult(
        "5a front speed vs √(v_sound² + c_skeleton²)", speeds["air_p0"], v_exp, FRONT_TOLERANCE,
        _rel(speeds["air_p0"], v_exp) <= FRONT_TOLERANCE, regime, "m/s",
        {"c_skeleton_m_s": c_sk, "v_sound_m_s": v_s, "c_bed": c_bed,
         "permeability_scale": scale, "E_pa": config_from_mapping(section).material.youngs_modulus_pa,
         "front": {k: details[k] for k in details}}))
    try:
        from coupling.plots import plot_front_arrivals, plot_isentropic

        plot_front_arrivals(out_dir / "front_arrival.png",
                            {k: details[k].get("arrival_s", []) for k in details},
                            runs["air_p0"]["front"]["depth_m"], speeds,
                            {k: details[k]["regimes"]["break_depth_m"] for k in details
                             if details[k].get("regimes", {}).get("two_regimes")})
        dc, dp, _ = isentropic_samples(out_dir / "air_p0", window)
        plot_isentropic(out_dir / "isentropic.png", dc, dp, slope_exp, sdet["paper_slope_pa"])
    except Exception as err:  # a figure must never hide the checks' numbers
        print(f"granpipe verify: plotting failed: {err}", file=sys.stderr)
    v_s4 = float(mixture_sound_speed(c_bed, 4 * P0_PA))
    ratio_exp = math.hypot(v_s4, c_sk) / v_exp
    ratio = speeds["air_4p0"] / speeds["air_p0"]
    results.append(CheckResult(
        "5b front speed ratio, 4 p0 / p0", ratio, ratio_exp, FRONT_TOLERANCE,
        _rel(ratio, ratio_exp) <= FRONT_TOLERANCE,
        regime_number_of(AirParams(permeability_scale=scale, p0_pa=4 * P0_PA), length, c_bed), "",
        {"front_speed_4p0_m_s": speeds["air_4p0"], "front_speed_p0_m_s": speeds["air_p0"]}))
    return results
