"""Fit of the open choices of the paper's experiment to the numbers the paper reports (SPEC §5).

The paper fixes J, K, c_max, the amplitudes δc, δp, δv, the domain, mesh and duration; it
leaves open the shape of the initial profiles, how δp follows δc, the D law and what
exactly "ΔA_p/Δz = max |dA_p/dz_f| after a short transient" measures. Only those are
fitted here; the physics (eqs. of SPEC §4, J = 450, K = 20e-12, c_max = 0.63) is not.

Procedure (deterministic: a grid, no random start)
--------------------------------------------------
1. Run the whole experiment (continuum.reproduce.run_experiment: base run, J and K sweeps,
   c_max both ways) for every combination of the run-level open choices in
   :data:`RUN_GRID`: the 1/cosh width W of c, the width of v as a fraction of W, the
   centre of the 1/cosh above the front as a fraction of W, and the δp rule.
2. For each, evaluate every metric-level choice in :data:`METRIC_GRID` (the transient cut
   of ΔA_p/Δz and its definition, least-squares ``fit`` or the paper's words ``max_slope``)
   from the same runs (no re-run).
3. Score each (run, metric) pair by :func:`cost`: Σ wᵢ ln²(modelᵢ/paperᵢ) over the
   quantitative targets of :data:`TARGETS` (a missing zero crossing costs ln² = 9).
4. Refine the best one choice at a time over :data:`REFINE` (the D law, the decay width
   below the front), keeping a change only if it lowers the cost.
5. Report the ranking, the best set (the ``paper`` preset of continuum/params.py holds it),
   a one-at-a-time sensitivity table around it (including the transient cut: that is the
   definition of "short"), and for each target the best value over the whole grid: a
   target no grid point brings within its tolerance (continuum.reproduce.ROWS) is one no
   open choice reaches.

The grid spans what is physically sensible: W from 0.05 to 0.10 m (a full width at half
maximum of 0.13–0.26 m, inside the ≈ 0.3 m flowing region the experiment's front speeds
imply), W_v ≤ W, the centre at most half a width above the front.
"""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

from continuum.params import BubbleParams
from continuum.reproduce import run_experiment, sized

__all__ = ["calibrate", "cost", "TARGETS", "RUN_GRID", "METRIC_GRID", "REFINE",
           "CalibrationResult", "choices_to_params"]

# (metric key, paper value, weight)
TARGETS = (
    ("J_zero_crossings", 40.0, 1.0),
    ("K_zero_crossings_m2", 80e-12, 1.0),
    ("front_speed_mean_m_s", 12.5, 1.0),
    ("cmax_change_carman_kozeny", -0.15, 0.5),
    ("velocity_ratio", 20.0, 0.25),
    ("pressure_ratio", 2.0, 0.25),
    ("deficit_ratio", 1.6, 0.25),
)
RUN_GRID = {
    "profile_width_m": (0.05, 0.06, 0.07, 0.08, 0.09, 0.10),
    "velocity_width_ratio": (0.5, 1.0),
    "centre_ratio": (0.0, 0.5),
    "pressure_amplitude_rule": ("consistent", "paper"),
}
METRIC_GRID = {
    "transient_s": (3e-3, 4.5e-3, 6e-3, 9e-3, 13.5e-3),
    "amplification_definition": ("fit", "max_slope"),
}
REFINE = {                      # first value: the one used in the grid stage
    "diffusivity_mode": ("constant", "local"),
    "pressure_below_ratio": (0.5, 0.25, 1.0),
}
_MISSING = 3.0       # ln-error of a zero crossing that is not in the swept range


def choices_to_params(choices: dict, base: BubbleParams | None = None) -> BubbleParams:
    """BubbleParams for a dict of open choices (ratios resolved against W; domain sized)."""
    base = BubbleParams() if base is None else base
    width = choices.get("profile_width_m", base.profile_width_m)
    values = {k: v for k, v in choices.items()
              if k not in ("velocity_width_ratio", "centre_ratio", "pressure_below_ratio")}
    if "velocity_width_ratio" in choices:
        values["velocity_width_m"] = round(width * choices["velocity_width_ratio"], 9)
    if "centre_ratio" in choices:
        values["profile_centre_m"] = round(width * choices["centre_ratio"], 9)
    if "pressure_below_ratio" in choices:
        values["pressure_below_width_m"] = round(width * choices["pressure_below_ratio"], 9)
    # validate in a domain large enough for any width, then size it to the taper
    roomy = base.replace(domain_above_front_m=3.0,
                         domain_length_m=3.0 + base.domain_length_m - base.domain_above_front_m)
    return sized(roomy.replace(**values))


def _errors(metrics: dict) -> dict:
    out = {}
    for key, paper, _w in TARGETS:
        value = metrics[key]
        if isinstance(value, list):
            value = value[0] if value else None
        if value is None or not math.isfinite(value) or value / paper <= 0.0:
            out[key] = _MISSING
        else:
            out[key] = math.log(value / paper)
    return out


def cost(metrics: dict) -> float:
    """Σ wᵢ ln²(modelᵢ/paperᵢ) over :data:`TARGETS` (a missing value counts ln = 3)."""
    err = _errors(metrics)
    return float(sum(w * err[k] ** 2 for k, _p, w in TARGETS))


@dataclass(frozen=True)
class CalibrationResult:
    """``ranking``: rows (choices, cost, metrics) sorted by cost; ``best``: the best row after
    refinement; ``sensitivity``: one-at-a-time rows around it; ``reach``: per target the
    value closest to the paper's over the whole grid; ``n_runs``, ``wall_time_s``."""

    ranking: tuple
    best: dict
    sensitivity: tuple
    reach: dict
    n_runs: int
    wall_time_s: float

    def to_dict(self, top: int = 10) -> dict:
        return {"best": self.best, "ranking": list(self.ranking[:top]),
                "n_candidates": len(self.ranking), "sensitivity": list(self.sensitivity),
                "reach": self.reach, "n_runs": self.n_runs, "wall_time_s": self.wall_time_s,
                "targets": [{"metric": k, "paper": p, "weight": w} for k, p, w in TARGETS]}


_SUMMARY_KEYS = ("J_zero_crossings", "K_zero_crossings_m2", "front_speed_mean_m_s",
                 "cmax_change_carman_kozeny", "cmax_change_fixed_K", "velocity_ratio",
                 "pressure_ratio", "deficit_ratio", "amplification_pa_per_m",
                 "amplification_J0_pa_per_m", "distance_m")


def _row(choices, metrics):
    return {"choices": dict(choices), "cost": cost(metrics),
            "metrics": {k: metrics[k] for k in _SUMMARY_KEYS}}


def calibrate(run_grid=None, metric_grid=None, refine=None, base=None,
              progress=None) -> CalibrationResult:
    """Run the procedure of the module docstring and return a :class:`CalibrationResult`.

    Each grid may be replaced (tests use tiny ones); the first value of each ``refine``
    entry is the one used during the grid stage.
    """
    run_grid = RUN_GRID if run_grid is None else run_grid
    metric_grid = METRIC_GRID if metric_grid is None else metric_grid
    refine = REFINE if refine is None else refine
    base = BubbleParams() if base is None else base
    start = time.perf_counter()
    cache = {}
    n_runs = [0]

    def experiment(run_choices):
        key = tuple(sorted(run_choices.items()))
        if key not in cache:
            exp = run_experiment(choices_to_params(run_choices, base))
            n_runs[0] += 5 + len(exp.j_runs) + len(exp.k_runs)
            cache[key] = exp
        return cache[key]

    def row(choices):
        run_choices = {k: v for k, v in choices.items() if k not in metric_grid}
        m = experiment(run_choices).metrics(choices["transient_s"],
                                            choices["amplification_definition"])
        return _row(choices, m)

    # 1–3: the grid, every metric choice per run choice
    rows = []
    refine_start = {k: v[0] for k, v in refine.items()}
    for combo in itertools.product(*run_grid.values()):
        run_choices = {**dict(zip(run_grid, combo)), **refine_start}
        these = [row({**run_choices, **dict(zip(metric_grid, mc))})
                 for mc in itertools.product(*metric_grid.values())]
        rows += these
        if progress:
            progress(f"{dict(zip(run_grid, combo))}: best cost "
                     f"{min(r['cost'] for r in these):.3f}")
    rows.sort(key=lambda r: r["cost"])
    best = rows[0]
    # 4: one-at-a-time refinement
    for name, values in refine.items():
        trials = [row({**best["choices"], name: value}) for value in values]
        candidate = min(trials, key=lambda r: r["cost"])
        if candidate["cost"] < best["cost"]:
            best = candidate
    # 5: sensitivity around the best, one change at a time, every choice
    sens = []
    for name, values in {**run_grid, **metric_grid, **refine}.items():
        for value in values:
            if best["choices"].get(name) != value:
                sens.append({"changed": name, "value": value,
                             **row({**best["choices"], name: value})})
    reach = {}
    for key, paper, _w in TARGETS:
        def gap(r, key=key, paper=paper):
            v = _first(r["metrics"][key])
            return abs(math.log(v / paper)) if v is not None and v / paper > 0 else 1e9
        closest = min(rows + sens, key=gap)
        reach[key] = {"paper": paper, "closest": _first(closest["metrics"][key]),
                      "choices": closest["choices"]}
    return CalibrationResult(ranking=tuple(rows), best=best, sensitivity=tuple(sens),
                             reach=reach, n_runs=n_runs[0],
                             wall_time_s=time.perf_counter() - start)


def _first(value):
    """A zero-crossing list's first entry (None when empty); other values unchanged."""
    if isinstance(value, list):
        return value[0] if value else None
    return value
