"""Sweeps of the bubble model over J, K and c_max (SPEC §5, last bullets).

A sweep is a set of :class:`continuum.params.BubbleParams` that differ only in ``J``,
``permeability_m2`` and ``c_max``; all runs go to :func:`continuum.bubble.run_bubble_batch`,
which runs them in parallel on all cores (numba ``prange`` over runs, one thread per core,
the runs handed out one at a time, longest first): each run is short, and threads need no
process start-up, numba-cache loading per worker or pickling of results.
benchmarks/continuum.py times it against one thread and against a 2-process
``ProcessPoolExecutor`` on the same 88 runs; the README has the figures.

The outputs per run are the scalar summary of :meth:`BubbleResult.summary`; per line of the
sweep (one swept axis, the others fixed) the zero crossings of ΔA_p/Δz are found by linear
interpolation between neighbouring runs — the J (or K) at which the bubble turns from
damped to amplified. :func:`sensitivity` repeats the default run and both paper sweeps
with one open choice changed at a time (:data:`OPEN_CHOICE_VARIANTS`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from continuum.bubble import run_bubble_batch
from continuum.params import BubbleParams
from continuum.validate import ParameterError

__all__ = ["SweepLine", "SweepResult", "run_sweep", "paper_sweep", "zero_crossings",
           "sensitivity", "OPEN_CHOICE_VARIANTS", "SENSITIVITY_KEYS",
           "DEFAULT_J_VALUES", "DEFAULT_K_VALUES_M2", "AXES"]

DEFAULT_J_VALUES = tuple(np.linspace(0.0, 500.0, 11).tolist())
DEFAULT_K_VALUES_M2 = tuple((np.linspace(0.5, 4.0, 8) * 20e-12).tolist())
# swept axis name -> BubbleParams field
AXES = {"J": "J", "K": "permeability_m2", "c_max": "c_max"}


def zero_crossings(x, y) -> list:
    """x where the piecewise-linear y(x) changes sign (exact zeros included), sorted."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    out = []
    for k in range(x.size - 1):
        y0, y1 = y[k], y[k + 1]
        if not (np.isfinite(y0) and np.isfinite(y1)):
            continue
        if y0 == 0.0:
            out.append(float(x[k]))
        elif y0 * y1 < 0.0:
            out.append(float(x[k] - y0 * (x[k + 1] - x[k]) / (y1 - y0)))
    if y.size and y[-1] == 0.0:
        out.append(float(x[-1]))
    return out


@dataclass(frozen=True)
class SweepLine:
    """One line of a sweep: ``axis`` varies, ``fixed`` holds the other two values.

    Attributes
    ----------
    axis : str
        ``"J"``, ``"K"`` or ``"c_max"``.
    values : tuple of float
        The swept values (K in m²).
    fixed : dict
        {"J": …, "K": …, "c_max": …} without ``axis``.
    summaries : tuple of dict
        The run summaries, in the order of ``values``.
    """

    axis: str
    values: tuple
    fixed: dict
    summaries: tuple

    def column(self, key: str) -> np.ndarray:
        """One summary entry along the line."""
        return np.array([s[key] for s in self.summaries], dtype=float)

    @property
    def amplification_zero_crossings(self) -> list:
        """Values of the axis where ΔA_p/Δz changes sign."""
        return zero_crossings(self.values, self.column("amplification_pa_per_m"))

    def to_dict(self) -> dict:
        return {"axis": self.axis, "values": list(self.values), "fixed": dict(self.fixed),
                "amplification_zero_crossings": self.amplification_zero_crossings,
                "amplification_pa_per_m": self.column("amplification_pa_per_m").tolist(),
                "front_speed_final_m_s": self.column("front_speed_final_m_s").tolist(),
                "front_speed_mean_m_s": self.column("front_speed_mean_m_s").tolist(),
                "summaries": [dict(s) for s in self.summaries]}


@dataclass(frozen=True)
class SweepResult:
    """All runs of a sweep, grouped in lines, with the base parameters they share.

    ``runs`` lists every distinct run once: dicts with ``J``, ``K_m2``, ``c_max`` and the
    run's summary under ``summary``. ``wall_time_s`` is the whole batch's wall time.
    """

    base: BubbleParams
    lines: tuple
    runs: tuple
    wall_time_s: float

    def to_dict(self) -> dict:
        return {"params": self.base.to_dict(),
                "lines": [line.to_dict() for line in self.lines],
                "runs": [dict(r) for r in self.runs],
                "n_runs": len(self.runs),
                "wall_time_s": self.wall_time_s}


def _check_values(name, values, field, base):
    values = tuple(float(v) for v in values)
    if not values:
        raise ParameterError(name, values, "at least one value")
    for v in values:
        base.replace(**{field: v})          # validates, raises ParameterError by name
    return values


def _run_points(base, points, progress=None):
    """Run every distinct (J, K, c_max) point once; return {point: summary}, wall time."""
    unique = list(dict.fromkeys(points))
    params = [base.replace(J=j, permeability_m2=k, c_max=c) for j, k, c in unique]
    if progress:
        progress(f"running {len(params)} bubble runs in parallel")
    start = time.perf_counter()
    results = run_bubble_batch(params)
    wall = time.perf_counter() - start
    return {pt: r.summary() for pt, r in zip(unique, results)}, wall


def _build(base, line_specs, progress=None):
    """line_specs: list of (axis, values, fixed dict) -> SweepResult."""
    points = []
    for axis, values, fixed in line_specs:
        for v in values:
            pt = dict(fixed)
            pt[axis] = v
            points.append((pt["J"], pt["K"], pt["c_max"]))
    table, wall = _run_points(base, points, progress)
    lines = []
    for axis, values, fixed in line_specs:
        sums = []
        for v in values:
            pt = dict(fixed)
            pt[axis] = v
            sums.append(table[(pt["J"], pt["K"], pt["c_max"])])
        lines.append(SweepLine(axis=axis, values=tuple(values), fixed=dict(fixed),
                               summaries=tuple(sums)))
    runs = tuple({"J": j, "K_m2": k, "c_max": c, "summary": s}
                 for (j, k, c), s in table.items())
    return SweepResult(base=base, lines=tuple(lines), runs=runs, wall_time_s=wall)


def run_sweep(base: BubbleParams | None = None, J=None, K=None, c_max=None,
              progress=None) -> SweepResult:
    """Sweep J and/or K (m²) for each value of ``c_max``.

    With only ``J`` (or only ``K``) the other stays at ``base``'s value; with both, the full
    grid is run and reported as one J line per K value and one K line per J value.
    ``c_max`` (default: ``base.c_max``) repeats everything per value. ``progress`` is an
    optional callable receiving one-line status messages.
    """
    base = BubbleParams() if base is None else base
    if J is None and K is None:
        raise ParameterError("J/K", None, "at least one of the axes J or K to sweep")
    js = _check_values("J", J, "J", base) if J is not None else (base.J,)
    ks = (_check_values("K", K, "permeability_m2", base) if K is not None
          else (base.permeability_m2,))
    cs = _check_values("c_max", c_max, "c_max", base) if c_max is not None else (base.c_max,)
    specs = []
    for c in cs:
        if J is not None:
            for k in ks:
                specs.append(("J", js, {"K": k, "c_max": c}))
        if K is not None:
            for j in js:
                specs.append(("K", ks, {"J": j, "c_max": c}))
    return _build(base, specs, progress)


def paper_sweep(base: BubbleParams | None = None, c_max=(0.63, 0.61),
                progress=None) -> SweepResult:
    """The paper's sweeps: J ∈ 0…500 (11) at base K, K ∈ 0.5…4 × 20e-12 (8) at base J,
    each for every value of ``c_max`` (default 0.63 and 0.61)."""
    base = BubbleParams() if base is None else base
    cs = _check_values("c_max", c_max, "c_max", base)
    specs = []
    for c in cs:
        specs.append(("J", DEFAULT_J_VALUES, {"K": base.permeability_m2, "c_max": c}))
        specs.append(("K", DEFAULT_K_VALUES_M2, {"J": base.J, "c_max": c}))
    return _build(base, specs, progress)


# One change at a time from the defaults, for each open choice of BubbleParams (and the
# numerical ones), as used for the sensitivity table of the closing note.
OPEN_CHOICE_VARIANTS = (
    ("profile widths 0.03 m", {"profile_width_m": 0.03, "velocity_width_m": 0.03}),
    ("profile widths 0.07 m", {"profile_width_m": 0.07, "velocity_width_m": 0.07,
                               "domain_length_m": 1.8, "domain_above_front_m": 1.3}),
    ("velocity width 0.03 m", {"velocity_width_m": 0.03}),
    ("profile centre 0.02 m above", {"profile_centre_m": 0.02}),
    ("p width below 0.0125 m", {"pressure_below_width_m": 0.0125}),
    ("p width below 0.05 m", {"pressure_below_width_m": 0.05}),
    ("dp rule 'paper' (377 Pa)", {"pressure_amplitude_rule": "paper"}),
    ("D local", {"diffusivity_mode": "local"}),
    ("no diffusion in bubble", {"diffusion_in_flowing_region": False}),
    ("transient 4.5 ms", {"transient_s": 4.5e-3}),
    ("transient 13.5 ms", {"transient_s": 13.5e-3}),
    ("definition max_slope", {"amplification_definition": "max_slope"}),
    ("definition secant", {"amplification_definition": "secant"}),
    ("tail cutoff 1e-11", {"tail_cutoff": 1e-11, "domain_length_m": 2.0,
                           "domain_above_front_m": 1.5}),
    ("domain 2.0 m", {"domain_length_m": 2.0, "domain_above_front_m": 1.3}),
    ("mesh 1 mm", {"mesh_m": 1e-3}),
    ("safety factor 0.4", {"safety_factor": 0.4}),
)
SENSITIVITY_KEYS = ("amplification_pa_per_m", "velocity_ratio", "pressure_growth_after_transient",
                    "deficit_ratio", "distance_m", "front_speed_final_m_s",
                    "pressure_min_final_pa")


def sensitivity(base: BubbleParams | None = None, variants=OPEN_CHOICE_VARIANTS,
                crossings: bool = True, progress=None) -> list:
    """Outputs of the default run and of each one-change variant, with (optionally) the
    zero crossings of ΔA_p/Δz along the paper's J and K sweeps for each.

    Returns a list of dicts: ``label``, ``changes``, the :data:`SENSITIVITY_KEYS` values,
    and ``J_zero_crossings`` / ``K_zero_crossings_m2`` when ``crossings``.
    """
    base = BubbleParams() if base is None else base
    rows = []
    for label, changes in (("defaults", {}),) + tuple(variants):
        prm = base.replace(**changes)
        if progress:
            progress(f"sensitivity: {label}")
        if crossings:
            res = paper_sweep(prm, c_max=(prm.c_max,))
            j_line = next(ln for ln in res.lines if ln.axis == "J")
            k_line = next(ln for ln in res.lines if ln.axis == "K")
            summary = next(r["summary"] for r in res.runs
                           if r["J"] == prm.J and r["K_m2"] == prm.permeability_m2)
        else:
            summary = run_bubble_batch([prm])[0].summary()
        row = {"label": label, "changes": dict(changes)}
        row.update({k: summary[k] for k in SENSITIVITY_KEYS})
        if crossings:
            row["J_zero_crossings"] = j_line.amplification_zero_crossings
            row["K_zero_crossings_m2"] = k_line.amplification_zero_crossings
        rows.append(row)
    return rows
