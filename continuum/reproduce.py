"""The paper's numerical experiment, run as the paper ran it and set beside its numbers (SPEC §5).

:func:`run_experiment` runs everything SPEC §5 lists for one set of parameters: the bubble
at J = 450, K = 20e-12 m², c_max = 0.63 (profiles at 0/9/15/21/27 ms, A_p against the front
position z_f, the front velocity), the J sweep over [0, 500] at K = 20e-12, the K sweep over
[0.5, 4] × 20e-12 at J = 450 (extended to 6 × 20e-12 so that a zero of ΔA_p/Δz just beyond the
paper's range is located, the extension labelled), and the c_max comparison 0.63 → 0.61 both
ways: K fixed at 20e-12, and K from Carman–Kozeny (21.7 → 27.1e-12, the paper's "22 → 27").
All runs of one experiment go to one parallel batch.

:func:`comparison_table` turns an experiment into the side-by-side table: each result the
paper reports (SPEC §5, "What the paper reports"), the paper's value, the model's, the
relative difference and a verdict — ``within`` a stated tolerance, ``outside`` it, or
``unreachable`` with the reason no open choice can meet it. The tolerances, and why each is
what it is, are in :data:`ROWS`.

:func:`sized` sizes the domain for any 1/cosh width (the tail taper must fit above the
front, bubble.py), so presets and calibration can change the widths freely.

continuum/reproduce_figures.py draws the figures and writes the HTML page; this module only
computes. Nothing here imports validation/, dem/ or coupling/.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from continuum import relations
from continuum.bubble import BubbleResult, amplification, run_bubble_batch
from continuum.params import PRESETS, BubbleParams
from continuum.sweep import zero_crossings
from continuum.validate import ParameterError

__all__ = ["run_experiment", "comparison_table", "sized", "preset_params", "Experiment",
           "J_VALUES", "K_FACTORS", "K_FACTORS_PAPER", "ROWS", "K_PAPER_M2"]

K_PAPER_M2 = 20e-12
# the paper's J range [0, 500]; denser below 100 where it puts the zero of ΔA_p/Δz (J = 40)
J_VALUES = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 80.0, 100.0, 150.0, 200.0, 250.0, 300.0,
            350.0, 400.0, 450.0, 500.0)
# the paper's K range [0.5, 4] × 20e-12, then an extension to locate a zero beyond it
K_FACTORS_PAPER = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0)
K_FACTORS = K_FACTORS_PAPER + (5.0, 6.0)
C_MAX_PAIR = (0.63, 0.61)


def sized(params: BubbleParams) -> BubbleParams:
    """``params`` with the domain above the front just large enough for its tail taper.

    The part above the front becomes the smallest multiple of 0.1 m holding
    centre + max(W, W_v)·acosh(1/tail_cutoff) + 0.02 m; the 0.5 m below is kept (≈ 5
    diffusion lengths in 27 ms). Widths up to 0.05 m keep the paper's 1.4 m domain.
    """
    width = max(params.profile_width_m, params.velocity_width_m)
    need = params.profile_centre_m + width * math.acosh(1.0 / params.tail_cutoff) + 0.02
    above = max(0.9, math.ceil(need / 0.1 - 1e-9) * 0.1)
    below = params.domain_length_m - params.domain_above_front_m
    return params.replace(domain_above_front_m=round(above, 6),
                          domain_length_m=round(above + below, 6))


def preset_params(name: str = "paper", **overrides) -> BubbleParams:
    """The parameters of a named preset (continuum.params.PRESETS), domain sized."""
    if name not in PRESETS:
        raise ParameterError("preset", name, f"one of {', '.join(PRESETS)}")
    values = {"domain_above_front_m": 3.0, "domain_length_m": 3.5}   # validated roomy,
    values.update(PRESETS[name])                                       # then sized
    values.update(overrides)
    return sized(BubbleParams(**values))


@dataclass(frozen=True)
class Experiment:
    """Every run of the paper's experiment for one parameter set (see module docstring).

    ``base`` is the J = 450, K = 20e-12, c_max = 0.63 run (or the params' own J, K, c_max);
    ``j_runs`` / ``k_runs`` follow :data:`J_VALUES` / ``k_values_m2``; ``cmax_fixed`` and
    ``cmax_ck`` are the (0.63, 0.61) pairs at K = 20e-12 and at Carman–Kozeny K.
    """

    params: BubbleParams
    base: BubbleResult
    j_values: tuple
    j_runs: tuple
    k_values_m2: tuple
    k_runs: tuple
    cmax_fixed: tuple
    cmax_ck: tuple
    ck_permeability_m2: tuple
    wall_time_s: float

    def amplification(self, result, transient_s=None, definition=None) -> float:
        """ΔA_p/Δz of one of the runs, optionally under another metric definition."""
        prm = self.params
        return amplification(result.time_s, -result.front_z_m, -result.pressure_min_pa,
                             prm.transient_s if transient_s is None else transient_s,
                             definition or prm.amplification_definition, prm.slope_window_m)

    def metrics(self, transient_s=None, definition=None) -> dict:
        """The model's side of every comparison (SI), under a metric definition."""
        amp = lambda r: self.amplification(r, transient_s, definition)  # noqa: E731
        s = self.base.summary()
        aj = np.array([amp(r) for r in self.j_runs])
        ak = np.array([amp(r) for r in self.k_runs])
        vj = np.array([r.summary()["front_speed_mean_m_s"] for r in self.j_runs])
        vk = np.array([r.summary()["front_speed_mean_m_s"] for r in self.k_runs])
        in_paper_k = np.array([k <= 4.0 * K_PAPER_M2 * (1 + 1e-9) for k in self.k_values_m2])
        late = self.base.time_s >= self.params.transient_s
        speeds = np.abs(self.base.front_velocity_m_s[late])
        a_fixed = [amp(r) for r in self.cmax_fixed]
        a_ck = [amp(r) for r in self.cmax_ck]
        j500 = self.j_runs[self.j_values.index(500.0)] if 500.0 in self.j_values else None
        over_pa, over_z = _static_overpressure(self.base)
        jz = zero_crossings(self.j_values, aj)
        kz = zero_crossings(self.k_values_m2, ak)
        return {
            "front_speed_mean_m_s": s["front_speed_mean_m_s"],
            "front_speed_spread": float((speeds.max() - speeds.min()) / speeds.mean()),
            "front_speed_range_m_s": [float(speeds.min()), float(speeds.max())],
            "distance_m": s["distance_m"],
            "pressure_min_final_pa": s["pressure_min_final_pa"],
            "velocity_max_distance_m": s["velocity_max_distance_m"],
            "deficit_max_distance_m": s["deficit_max_distance_m"],
            "pressure_max_distance_m": s["pressure_max_distance_m"],
            "velocity_ratio": s["velocity_ratio"],
            "pressure_ratio": s["pressure_ratio"],
            "deficit_ratio": s["deficit_ratio"],
            "velocity_ratio_final": s["velocity_ratio_final"],
            "pressure_ratio_final": s["pressure_ratio_final"],
            "deficit_ratio_final": s["deficit_ratio_final"],
            "static_overpressure_pa": over_pa,
            "static_overpressure_below_front_m": over_z,
            "amplification_pa_per_m": amp(self.base),
            "amplification_J0_pa_per_m": float(aj[0]),
            "J_zero_crossings": jz,
            "amplification_rises_beyond_zero": bool(
                jz and np.all(np.diff(aj[np.array(self.j_values) >= jz[0]]) > 0.0)),
            "front_speed_J_monotone": bool(np.all(np.diff(vj) > 0.0)),
            "front_speed_J_min_m_s": float(vj.min()),
            "acceleration_J500_over_g": (_mean_acceleration(j500) / j500.params.gravity_m_s2
                                         if j500 is not None else float("nan")),
            "closure_gravity_J500_over_g": (float(500.0 * j500.summary()["deficit_max"])
                                            if j500 is not None else float("nan")),
            "front_speed_K_spread": float((vk[in_paper_k].max() - vk[in_paper_k].min())
                                          / vk[in_paper_k].mean()),
            "amplification_K_falls": bool(np.all(np.diff(ak) < 0.0)),
            "K_zero_crossings_m2": kz,
            "cmax_change_fixed_K": float((a_fixed[1] - a_fixed[0]) / abs(a_fixed[0])),
            "cmax_change_carman_kozeny": float((a_ck[1] - a_ck[0]) / abs(a_ck[0])),
            "cmax_amplification_fixed_K_pa_per_m": a_fixed,
            "cmax_amplification_carman_kozeny_pa_per_m": a_ck,
            "j_values": list(self.j_values),
            "k_values_m2": list(self.k_values_m2),
            "j_amplification_pa_per_m": aj.tolist(),
            "k_amplification_pa_per_m": ak.tolist(),
            "j_front_speed_m_s": vj.tolist(),
            "k_front_speed_m_s": vk.tolist(),
        }


def _static_overpressure(result: BubbleResult):
    """Largest δp > 0 (Pa) in the static packing below the front at the last snapshot (where
    the bubble's grains jam and the air they carried is compressed) and its distance below
    the front, m."""
    nf = result.params.n_cells_above
    dp = result.pressure_pa[-1][nf + 1:] - result.params.p0_pa
    k = int(np.argmax(dp))
    return float(max(dp[k], 0.0)), float(result.xi_node_m[nf + 1 + k])


def _mean_acceleration(result: BubbleResult) -> float:
    """Mean acceleration of the fastest grains over the run, m/s²: the growth of max v
    divided by the duration (what "a grain acceleration of order g/3" can be read as)."""
    v = result.velocity_max_m_s
    return float((v[-1] - v[0]) / result.time_s[-1])


def run_experiment(params: BubbleParams | None = None, j_values=J_VALUES,
                   k_factors=K_FACTORS, progress=None) -> Experiment:
    """Run the paper's whole experiment (one parallel batch) for ``params``.

    ``params`` defaults to the ``paper`` preset; its J, K and c_max are the base run's (the
    paper's 450, 20e-12, 0.63 in every preset). Raises SimulationError if a run fails.
    """
    params = preset_params("paper") if params is None else sized(params)
    j_values = tuple(float(j) for j in j_values)
    k_values = tuple(float(f) * K_PAPER_M2 for f in k_factors)
    ck = tuple(float(relations.carman_kozeny_permeability(c)) for c in C_MAX_PAIR)
    runs = [params]
    runs += [params.replace(J=j) for j in j_values]
    runs += [params.replace(permeability_m2=k) for k in k_values]
    runs += [params.replace(c_max=c, permeability_m2=K_PAPER_M2) for c in C_MAX_PAIR]
    runs += [params.replace(c_max=c, permeability_m2=k) for c, k in zip(C_MAX_PAIR, ck)]
    if progress:
        progress(f"{len(runs)} bubble runs in parallel")
    start = time.perf_counter()
    res = run_bubble_batch(runs)
    wall = time.perf_counter() - start
    nj, nk = len(j_values), len(k_values)
    return Experiment(params=params, base=res[0], j_values=j_values,
                      j_runs=tuple(res[1:1 + nj]), k_values_m2=k_values,
                      k_runs=tuple(res[1 + nj:1 + nj + nk]),
                      cmax_fixed=tuple(res[1 + nj + nk:3 + nj + nk]),
                      cmax_ck=tuple(res[3 + nj + nk:5 + nj + nk]),
                      ck_permeability_m2=ck, wall_time_s=wall)


# ---------------------------------------------------------------------------------------
# The comparison table
# ---------------------------------------------------------------------------------------
# (key, result, paper text, paper value, model metric, tolerance, why that tolerance).
# Numeric rows compare by relative difference |model/paper − 1| ≤ tol; the others are a
# stated rule (sign, monotone, bound), applied in comparison_table. A missed row is
# "unreachable" when UNREACHABLE (below) gives the reason no open choice meets it.
ROWS = (
    ("front_speed", "lower-front speed |v_bf|", "≈ 12.5 m/s", 12.5, "front_speed_mean_m_s",
     0.10, "the paper's '≈' of a speed read off its front position: ±10 %"),
    ("front_speed_constant", "|v_bf| roughly constant after the transient",
     "roughly constant", 0.0, "front_speed_spread", 0.20,
     "'roughly': (max − min)/mean of |v_bf| after the transient ≤ 20 %"),
    ("velocity_max_at", "v reaches its maximum after", "≈ 0.3 m of travel", 0.3,
     "velocity_max_distance_m", 0.20, "a distance read off a figure: ±20 %"),
    ("deficit_max_at", "c_max − c reaches its maximum after", "≈ 0.5 m of travel", 0.5,
     "deficit_max_distance_m", 0.20, "a distance read off a figure: ±20 %"),
    ("pressure_max_at", "|δp| reaches its maximum after", "≈ 0.5 m of travel", 0.5,
     "pressure_max_distance_m", 0.20, "a distance read off a figure: ±20 %"),
    ("velocity_ratio", "max/initial amplitude of v", "20", 20.0, "velocity_ratio", 0.25,
     "a ratio of amplitudes read off figures: ±25 %"),
    ("pressure_ratio", "max/initial amplitude of δp", "2", 2.0, "pressure_ratio", 0.25,
     "a ratio of amplitudes read off figures: ±25 %"),
    ("deficit_ratio", "max/initial amplitude of c_max − c", "1.6", 1.6, "deficit_ratio", 0.25,
     "a ratio of amplitudes read off figures: ±25 %"),
    ("overpressure", "static region near the bubble's start", "small localized overpressure",
     None, "static_overpressure_pa", None, "present (δp > 0 below the front) and small "
     "(< 10 % of |A_p|)"),
    ("amplification_J0", "ΔA_p/Δz at J = 0", "negative (damping)", None,
     "amplification_J0_pa_per_m", None, "sign"),
    ("J_zero", "ΔA_p/Δz = 0 at J", "40", 40.0, "J_zero_crossings", 0.25,
     "the zero of a curve the paper drew through a few J values: ±25 % (30–50)"),
    ("J_rises", "ΔA_p/Δz beyond the zero", "rises steadily", None,
     "amplification_rises_beyond_zero", None, "monotone increasing on the sweep"),
    ("front_speed_J", "|v_bf| against J", "rises with J, never zero", None,
     "front_speed_J_monotone", None, "monotone increasing and > 0 on the sweep"),
    ("acceleration", "grain acceleration at J = 500", "of order g/3 or lower", 1.0 / 3.0,
     "acceleration_J500_over_g", None, "the fastest grains' mean acceleration ≤ g/2"),
    ("front_speed_K", "|v_bf| against K (J = 450)", "almost independent of K", 0.0,
     "front_speed_K_spread", 0.10, "(max − min)/mean over 0.5–4 × 20e-12 ≤ 10 %"),
    ("K_zero", "ΔA_p/Δz = 0 at K", "≈ 80e-12 m²", 80e-12, "K_zero_crossings_m2", 0.20,
     "the end of the paper's range, where its curve reaches 0: ±20 %"),
    ("cmax_ck", "c_max 0.63 → 0.61, K 22 → 27e-12 (Carman–Kozeny)", "ΔA_p/Δz −15 %", -0.15,
     "cmax_change_carman_kozeny", 0.33, "'roughly 15 %': −10 % to −20 %"),
    ("cmax_fixed", "c_max 0.63 → 0.61, K fixed at 20e-12 (not the paper's comparison)",
     "(not reported)", None, "cmax_change_fixed_K", None, "reported for information"),
)

# Why each paper number that no open choice reaches is out of reach: measured over the whole
# calibration (`granpipe continuum calibrate`, 2026-12: 48 run sets × 10 metric definitions
# + refinements, 1632 runs; continuum/calibrate.py). A row listed here is "unreachable"
# when the model misses it; a missed row not listed is "outside" (some open choice reaches
# it, but not jointly with the rest).
UNREACHABLE = {
    "deficit_max_at": "the front rises 0.33–0.46 m in 27 ms over every calibrated set "
                      "(12.5 m/s × 27 ms = 0.34 m, SPEC §5) and the deficit still grows at "
                      "the end: a maximum after 0.5 m lies beyond the paper's own run",
    "pressure_max_at": "the front rises 0.33–0.46 m in 27 ms over every calibrated set "
                       "(12.5 m/s × 27 ms = 0.34 m, SPEC §5) and |A_p| still grows at the "
                       "end: a maximum after 0.5 m lies beyond the paper's own run",
    "velocity_ratio": "the largest max/initial v over every calibrated set is 14.8 (W = 0.1 m, "
                      "centre W/2), −26 %; wider profiles (FWHM > 0.26 m) would not fit the "
                      "≈ 0.3 m flowing region of the experiment",
    "pressure_ratio": "the initial 600 Pa is the paper's amplitude, not a state of the model: "
                      "diffusion drains it within ≈ 1 ms; with 600 Pa the ratio stays ≤ 1.4 "
                      "over the calibrated sets, and 2.0 is reached only by the 'paper' δp "
                      "rule, which starts from 377 Pa instead",
}


def _value(metric_value):
    if isinstance(metric_value, list):
        return float(metric_value[0]) if metric_value else float("nan")
    return metric_value


def comparison_table(metrics: dict, unreachable=None) -> list:
    """Rows of the side-by-side table: dicts with ``key``, ``result``, ``paper``,
    ``paper_value``, ``model``, ``model_value``, ``relative_difference``, ``verdict``
    (``within``/``outside``/``unreachable``/``info``) and ``tolerance`` (the rule), and
    ``reason`` for unreachable rows. ``unreachable`` (default :data:`UNREACHABLE`) maps row
    keys to the reason no open choice meets them; a row listed there that the model
    nevertheless meets is reported ``within``."""
    unreachable = UNREACHABLE if unreachable is None else unreachable
    rows = []
    for key, result, paper_text, paper_value, metric, tol, why in ROWS:
        raw = metrics[metric]
        value = _value(raw)
        rel = None
        if key == "overpressure":
            ok = 0.0 < value < 0.1 * abs(metrics["pressure_min_final_pa"])
            model = (f"{value:.3g} Pa, {metrics['static_overpressure_below_front_m']:.3f} m "
                     f"below the front (|A_p| {abs(metrics['pressure_min_final_pa']):.0f} Pa)"
                     if value > 0.0 else "none")
        elif key == "amplification_J0":
            ok = value < 0.0
            model = f"{value:.4g} Pa/m"
        elif key in ("J_rises",):
            ok = bool(value)
            aj = metrics["j_amplification_pa_per_m"]
            k = int(np.argmax(aj))
            model = ("yes" if ok else f"no: peaks at J = {metrics['j_values'][k]:g} "
                     f"({aj[k]:.0f} Pa/m), {aj[-1]:.0f} at J = {metrics['j_values'][-1]:g}")
        elif key == "front_speed_J":
            ok = bool(value) and metrics["front_speed_J_min_m_s"] > 0.0
            model = (f"{'monotone' if value else 'not monotone'}, min "
                     f"{metrics['front_speed_J_min_m_s']:.3g} m/s")
        elif key == "acceleration":
            ok = value <= 0.5
            model = (f"{value:.3g} g (mean growth of max v; J·max(c_max − c) = "
                     f"{metrics['closure_gravity_J500_over_g']:.3g})")
        elif key in ("front_speed_constant", "front_speed_K"):
            ok = value <= tol
            model = f"spread {100 * value:.1f} %"
            if key == "front_speed_constant":
                lo, hi = metrics["front_speed_range_m_s"]
                model += f" ({lo:.3g}–{hi:.3g} m/s)"
        elif key in ("cmax_ck", "cmax_fixed"):
            model = f"{100 * value:+.1f} %"
            if paper_value is None:
                rows.append(dict(key=key, result=result, paper=paper_text, paper_value=None,
                                 model=model, model_value=value, relative_difference=None,
                                 verdict="info", tolerance=why))
                continue
            rel = value / paper_value - 1.0
            ok = abs(rel) <= tol
        else:
            if not math.isfinite(value):
                ok = False
                model = "none in range"
            else:
                rel = value / paper_value - 1.0
                ok = abs(rel) <= tol
                unit = {"J_zero": "", "K_zero": " m²"}.get(key, "")
                if key.endswith("_at"):
                    unit = " m"
                    if abs(value - metrics["distance_m"]) < 1e-9:
                        model = f"{value:.3g} m (still growing at the end)"
                    else:
                        model = f"{value:.3g} m"
                elif key in ("velocity_ratio", "pressure_ratio", "deficit_ratio"):
                    final = metrics[key + "_final"]
                    model = f"{value:.3g} (final/initial {final:.3g})"
                elif key == "front_speed":
                    model = f"{value:.4g} m/s"
                else:
                    model = f"{value:.3g}{unit}"
        verdict = "within" if ok else ("unreachable" if key in unreachable else "outside")
        row = dict(key=key, result=result, paper=paper_text, paper_value=paper_value,
                   model=model, model_value=value, relative_difference=rel, verdict=verdict,
                   tolerance=why)
        if verdict == "unreachable":
            row["reason"] = unreachable[key]
        rows.append(row)
    return rows
