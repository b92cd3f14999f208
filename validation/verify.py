"""``granpipe verify``: the coupled-air physics checks, run for real (DEM + air), and their verdict.

Every check runs LIGGGHTS through dem's protocol (cached settled bed → plugged "static" stage
→ open → "flow") with the air hook, in a worker process (an engine crash is an exception), by
the one launcher; the hooks that measure the runs and the kernels that analyse them are in
coupling/verify.py, whose module docstring gives each check's physics. The checks, in order,
and their relative tolerances:

1. Pressure diffusion in the static packing (closed ends), fitted D: 5 %. Physical K; the air
   is sub-stepped (its e-folding time is a few DEM steps).
2. Steady permeation (open ends, isothermal, p_top = p₀ + Δp), mass flux: 1 %.
3. Momentum, the air force LIGGGHTS applied against π R² (p_bottom − p_top) at every refresh
   of check 2's run: round-off (1e-9): the two evaluations differ only by the air force added
   to each bead's force (tests/validation/test_validation_verify.py).
4. Isentropic response δp/δc in the trapped regime (K scaled, SPEC §7): 20 %.
5. Decompaction-front speed against √(v_sound² + c_skeleton²), c_skeleton measured without
   air on the same bed: 20 %; and the ratio of front speeds at 4 p₀ and p₀: 20 %.
Each check prints measured, expected, tolerance, pass/fail and the regime number L v_sound/D;
the figures (validation/verify_figures.py) are written beside the runs.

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

from continuum.relations import (P0_PA, isentropic_slope_consistent, isentropic_slope_paper,
                                 mixture_sound_speed)
from coupling.hook import column_geometry, regime_number_of
from coupling.params import AirParams
from coupling.verify import (FrontTracker, TracingAirCoupling, applied_force_errors,
                             expected_mode_diffusivity, fit_cosine_decay,
                             front_speed_from_displacements, isentropic_samples,
                             isentropic_slope_from_fields, steady_permeation_flux)

__all__ = ["CheckResult", "run_verify", "verify_configs", "verify_setup"]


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


# ---------------------------------------------------------------------------- runs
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
    p2 = AirParams.from_mapping(air2)
    f_meas, f_exp, pdet = steady_permeation_flux(tr, a2["permeability_m2"], a2["bin_width_m"],
                                                 a2["rho_ref_kg_m3"], p2.viscosity_pa_s, P0_PA + dp)
    c2 = float(np.mean(tr["c"][-1]))
    results.append(CheckResult(
        "2 steady permeation, mass flux", f_meas, f_exp, PERMEATION_TOLERANCE,
        _rel(f_meas, f_exp) <= PERMEATION_TOLERANCE,
        regime_number_of(p2, length, c2), "kg/(m² s)", {**pdet, "c_bar": c2}))
    f_app, f_upx, err, own_err, refreshes = applied_force_errors(tr)
    results.append(CheckResult(
        "3 momentum: air force LIGGGHTS applied vs πR²(p_bottom − p_top)",
        f_app, f_upx, MOMENTUM_TOLERANCE,
        err <= MOMENTUM_TOLERANCE, regime_number_of(p2, length, c2), "N",
        {"max_relative_error_over_refreshes": err, "refreshes": refreshes,
         "hook_own_sum_max_relative_error": own_err}))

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
        from validation.verify_figures import plot_front_arrivals, plot_isentropic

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
