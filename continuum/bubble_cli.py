"""``granpipe continuum run`` and ``granpipe continuum sweep``: the paper's bubble (SPEC §5).

``run`` integrates one bubble (defaults: the paper's run, J = 450, K = 20e-12 m²,
c_max = 0.63, 27 ms) and, with ``--out DIR``, writes ``bubble_run.json`` and the figures
(``bubble_profiles``, ``bubble_front``, ``bubble_isentrope``; PNG + CSV) there.
``sweep`` runs many bubbles in parallel: ``--J 0:500:11`` (lo:hi:count, or a comma list),
``--K 10e-12:80e-12:8``, both (the full grid), and ``--c-max 0.63,0.61``. Without ``--J``
and ``--K`` it runs the paper's two sweeps (J 0…500 ×11 at K = 20e-12, K 0.5…4 × 20e-12 ×8
at J = 450) for c_max = 0.63 and 0.61. With ``--out DIR`` it writes ``bubble_sweep.json``
and ``bubble_sweep_J`` / ``bubble_sweep_K`` figures (PNG + CSV).

``--preset physical|paper`` picks the set of open choices the options start from
(continuum.params.PRESETS; ``physical`` = the BubbleParams defaults; ``paper`` = the fit of
``granpipe continuum calibrate``, domain sized to its widths). Every field of
:class:`continuum.params.BubbleParams` is an option of both commands
(``--J``, ``--K`` for ``permeability_m2``, ``--c-max``, and ``--<field-name>`` with dashes
for the others, e.g. ``--profile-width-m 0.03``, ``--diffusion-in-flowing-region false``,
``--snapshot-times-s 0,0.01,0.02``). ``--json`` prints ONE JSON object on stdout (progress
goes to stderr); NaN (an undefined ΔA_p/Δz) is written as ``null``.

JSON keys of ``run --json`` (and of bubble_run.json)
----------------------------------------------------
=========================================  ==============================================
key                                        meaning (SI units; z down, v down positive)
=========================================  ==============================================
``params``                                 every BubbleParams field actually used, plus
                                           ``diffusivity_m2_s`` (D) and
                                           ``initial_pressure_amplitude_pa`` (|δp| at t=0)
``summary.amplification_pa_per_m``         ΔA_p/Δz: growth of |A_p| per metre risen,
                                           after ``transient_s`` (> 0 amplifies)
``summary.velocity_ratio``                 max over t ≥ transient_s of max v / initial
                                           max v (< 1: damped)
``summary.pressure_ratio``                 the same for |A_p| = −min δp
``summary.deficit_ratio``                  the same for max(c_max − c)
``summary.velocity_ratio_final``,          the same three at the end of the run /
``pressure_ratio_final``,                  initial value
``deficit_ratio_final``
``summary.velocity_max_distance_m``,       distance risen when max v, |A_p| and
``pressure_max_distance_m``,               max(c_max − c) reach their largest value
``deficit_max_distance_m``                 after transient_s (= distance_m: still
                                           growing at the end)
``summary.pressure_growth_after_transient`` |A_p|(end) / |A_p|(transient_s)
``summary.distance_m``                     distance the blockage front rose, m
``summary.front_speed_initial_m_s``        |v_bf| at t = 0
``summary.front_speed_final_m_s``          |v_bf| at the end
``summary.front_speed_mean_m_s``           distance / duration
``summary.front_speed_max_m_s``            max |v_bf| over the run
``summary.pressure_min_initial_pa``        A_p = min δp at t = 0 (negative: depression)
``summary.pressure_min_final_pa``          A_p at the end
``summary.pressure_min_overall_pa``        the deepest A_p of the run
``summary.velocity_max_m_s``               the largest grain velocity of the run
``summary.deficit_max``                    the largest c_max − c of the run
``summary.deficit_conservation_error``     max |∫(c_max−c)dξ − initial| / initial
``summary.jump_residual_initial_rel``      air jump condition residual / v⁺ of the
                                           initial profiles (before the first step)
``summary.jump_residual_max_rel``          max of that residual over all later steps
``summary.n_steps``, ``dt_min_s``,         time steps taken, their range, s (dt_min is
``dt_max_s``                               a step shortened to land on a snapshot)
``summary.wall_time_s``                    kernel wall time, s (incl. JIT on first use)
``snapshots.time_s``                       profile times, s
``snapshots.front_z_m``                    front position z_f at those times, m
``snapshots.xi_node_m``, ``xi_cell_m``     front-frame coordinates ξ of the p nodes and
                                           the c, v cells, m (lab z = ξ + z_f)
``snapshots.pressure_pa``                  [time][node] absolute pressure, Pa
``snapshots.particle_fraction``            [time][cell] c
``snapshots.grain_velocity_m_s``           [time][cell] v, m/s
``series.stride``                          every stride-th step is listed (≤ 1000 rows)
``series.time_s``, ``front_z_m``,          per-step history: time, front position and
``front_velocity_m_s``, ``distance_m``     velocity (negative = upward), distance risen
``series.pressure_min_pa``                 A_p per step, Pa
``series.velocity_max_m_s``,               max v and max (c_max − c) per step
``deficit_max``
``files``                                  (with --out) paths written
=========================================  ==============================================

JSON keys of ``sweep --json`` (and of bubble_sweep.json)
--------------------------------------------------------
``params`` (the base parameters), ``n_runs``, ``wall_time_s`` (the parallel batch),
``runs`` (each distinct run once: ``J``, ``K_m2``, ``c_max``, ``summary`` as above),
``lines`` (each with ``axis`` ∈ J/K, ``values``, ``fixed`` (the other two of J, K, c_max),
``amplification_zero_crossings`` (axis values where ΔA_p/Δz changes sign, linear
interpolation), ``amplification_pa_per_m``, ``front_speed_final_m_s``,
``front_speed_mean_m_s`` and the per-run ``summaries``), ``files`` (with --out).
"""
from __future__ import annotations

import argparse
import json
import math
import sys

__all__ = ["register", "OPTION_NAMES", "PARAM_OPTIONS", "PARAM_CHOICES"]

# BubbleParams field -> option name (the rest: --field-name with dashes)
OPTION_NAMES = {"J": "--J", "permeability_m2": "--K", "c_max": "--c-max"}
_SWEPT = ("J", "permeability_m2", "c_max")


def _option(field_name: str) -> str:
    return OPTION_NAMES.get(field_name, "--" + field_name.replace("_", "-"))


def _bool(text: str) -> bool:
    low = text.strip().lower()
    if low in ("true", "yes", "1", "on"):
        return True
    if low in ("false", "no", "0", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _float_list(text: str) -> tuple:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")


MAX_AXIS_VALUES = 100_000      # values of one swept axis (lo:hi:count), checked while parsing


def _axis_values(text: str) -> tuple:
    """'lo:hi:n' (n evenly spaced values, ends included) or a comma list."""
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise argparse.ArgumentTypeError(f"expected lo:hi:count, got {text!r}")
        try:
            lo, hi, count = float(parts[0]), float(parts[1]), int(parts[2])
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected lo:hi:count, got {text!r}")
        if count < 1:
            raise argparse.ArgumentTypeError(f"count must be >= 1, got {count}")
        if count > MAX_AXIS_VALUES:
            raise argparse.ArgumentTypeError(f"count must be <= {MAX_AXIS_VALUES}, got {count}")
        if count == 1:
            return (lo,)
        return tuple(lo + (hi - lo) * k / (count - 1) for k in range(count))
    return _float_list(text)


# Every BubbleParams field with its option kind and default, kept here so that building the
# parser imports no numerics (tests/continuum/test_continuum_cli.py checks this table
# against the dataclass: names, kinds, defaults and choices).
PARAM_OPTIONS = (
    # (field, kind, default, help)
    ("J", "float", 450.0, "J closure prefactor, dimensionless"),
    ("permeability_m2", "float", 2e-11, "permeability K, m²"),
    ("c_max", "float", 0.63, "static packing fraction"),
    ("domain_length_m", "float", 1.4, "domain length, m"),
    ("domain_above_front_m", "float", 0.9, "part of the domain above the front, m"),
    ("mesh_m", "float", 0.002, "mesh dξ, m"),
    ("duration_s", "float", 0.027, "simulated time, s"),
    ("snapshot_times_s", "list", (0.0, 0.009, 0.015, 0.021, 0.027), "profile times, s"),
    ("deficit_amplitude", "float", 0.001, "initial peak c_max − c"),
    ("velocity_amplitude_m_s", "float", 0.003, "initial peak v, m/s"),
    ("pressure_amplitude_rule", "choice", "consistent", "how δp follows δc"),
    ("pressure_amplitude_pa", "float", 600.0, "peak |δp| for rule 'given', Pa"),
    ("profile_width_m", "float", 0.05, "1/cosh width of c, m"),
    ("velocity_width_m", "float", 0.05, "1/cosh width of v, m"),
    ("profile_centre_m", "float", 0.0, "1/cosh centre above the front, m"),
    ("pressure_below_width_m", "float", 0.025, "1/cosh width of δp below the front, m"),
    ("tail_cutoff", "float", 1e-07, "relative level where initial tails are cut to 0"),
    ("diffusivity_mode", "choice", "constant", "D constant or local"),
    ("diffusion_in_flowing_region", "bool", True, "keep D ∂²p/∂ξ² in the bubble"),
    ("transient_s", "float", 0.009, "ΔA_p/Δz ignores t below this, s"),
    ("amplification_definition", "choice", "fit", "how ΔA_p/Δz is measured"),
    ("slope_window_m", "float", 0.01, "travel window of 'max_slope', m"),
    ("safety_factor", "float", 0.8, "fraction of the stability limit used as dt"),
    ("advection_scheme", "choice", "second_order", "spatial discretisation"),
    ("gamma", "float", 1.4, "adiabatic index"),
    ("p0_pa", "float", 100000.0, "ambient pressure, Pa"),
    ("air_viscosity_pa_s", "float", 1.85e-05, "air viscosity, Pa s"),
    ("gravity_m_s2", "float", 9.81, "gravity, m/s²"),
    ("grain_density_kg_m3", "float", 2500.0, "grain density, kg/m³"),
    ("max_steps", "int", 2000000, "hard cap on time steps"),
)
PARAM_CHOICES = {
    "pressure_amplitude_rule": ("consistent", "paper", "given"),
    "diffusivity_mode": ("constant", "local"),
    "amplification_definition": ("fit", "max_slope", "max_abs_slope", "secant"),
    "advection_scheme": ("second_order", "upwind_cv", "first_order"),
}


def _add_param_options(parser, skip=()):
    parser.add_argument("--preset", default="physical", metavar="NAME",
                        help="open-choice preset under the options below: physical (the "
                             "defaults) or paper (the fit of `continuum calibrate`)")
    group = parser.add_argument_group("model parameters (defaults: the paper's run; "
                                      "continuum/params.py says why)")
    for name, kind, default, text in PARAM_OPTIONS:
        if name in skip:
            continue
        kw = {"dest": "param_" + name, "default": None}
        if kind == "bool":
            kw.update(type=_bool, metavar="{true,false}")
        elif kind == "int":
            kw.update(type=int, metavar="N")
        elif kind == "float":
            kw.update(type=float, metavar="X")
        elif kind == "list":
            kw.update(type=_float_list, metavar="T1,T2,..")
            default = ",".join(f"{x:g}" for x in default)
        else:
            kw.update(choices=PARAM_CHOICES[name])
        group.add_argument(_option(name), help=f"{name}: {text} (default {default})", **kw)


def _params_from_args(args, **overrides):
    from continuum.validate import ParameterError

    values = {}
    for name, _kind, _default, _text in PARAM_OPTIONS:
        val = getattr(args, "param_" + name, None)
        if val is not None:
            values[name] = val
    values.update(overrides)
    try:
        return _make_params(args, values)
    except ParameterError as err:       # named as the user typed it: --mesh-m, not mesh_m
        raise err.renamed({name: _option(name) for name, *_ in PARAM_OPTIONS}) from None


def _make_params(args, values):
    from continuum.params import DEFAULT_PRESET, BubbleParams

    preset = getattr(args, "preset", DEFAULT_PRESET)
    if preset == DEFAULT_PRESET:
        return BubbleParams(**values)
    from continuum.reproduce import preset_params   # sizes the domain to the preset's widths

    domain = {k: values.pop(k) for k in ("domain_length_m", "domain_above_front_m")
              if k in values}
    prm = preset_params(preset, **values)
    return prm.replace(**domain) if domain else prm


# Cost of a bubble run, estimated before it starts. The explicit step is diffusion-limited,
# dt ≈ safety dξ² / (2 D), so a run takes ≈ duration 2 D / (safety dξ²) steps over
# domain/dξ cells (within 5 % of the steps taken at the defaults, K × 10 and dξ / 2). The
# kernel does ≈ 1.4e8 cell-steps/s on one core here; past MAX_CELL_STEPS (≈ 12 min) a run
# or sweep is refused unless --allow-large.
CELL_STEPS_PER_S = 1.4e8
MAX_CELL_STEPS = 1e11
MAX_SWEEP_RUNS = 100_000


def estimated_steps(duration_s, diffusivity_m2_s, mesh_m, safety) -> float:
    """Time steps of a bubble run, ≈ duration · 2 D / (safety · dξ²) (comment above)."""
    return duration_s * 2.0 * diffusivity_m2_s / (safety * mesh_m ** 2)


def _check_run_cost(params, allow_large: bool) -> None:
    from continuum.validate import ParameterError

    steps = estimated_steps(params.duration_s, params.diffusivity_m2_s, params.mesh_m,
                            params.safety_factor)
    cost = steps * params.n_cells
    if cost > MAX_CELL_STEPS and not allow_large:
        raise ParameterError(
            "--mesh-m", params.mesh_m,
            f"a run within {MAX_CELL_STEPS:.0e} cell-steps (≈ {MAX_CELL_STEPS / CELL_STEPS_PER_S / 60:.0f} "
            f"min; this one: {params.n_cells} cells × ≈ {steps:.3g} steps = {cost:.3g}, "
            f"≈ {_duration(cost / CELL_STEPS_PER_S)}); pass --allow-large to run it anyway",
            "makes the run too large")
    if steps > params.max_steps:
        raise ParameterError(
            "--max-steps", params.max_steps,
            f">= the ≈ {steps:.3g} time steps this run needs (D = {params.diffusivity_m2_s:.3g} "
            f"m²/s at --K {params.permeability_m2:g}, --mesh-m {params.mesh_m:g}, --duration-s "
            f"{params.duration_s:g}); raise --max-steps, or coarsen --mesh-m / lower --K",
            "is fewer steps than the run needs")


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.0f} h"
    return f"{seconds / 86400:.3g} days"


def _check_sweep_cost(base, J, K, c_max, allow_large: bool) -> None:
    """Refuse a sweep past MAX_SWEEP_RUNS runs or MAX_CELL_STEPS in total (unless
    --allow-large), before any run or any per-run object is made."""
    import os

    from continuum import relations
    from continuum.validate import ParameterError

    js = J if J is not None else (base.J,)
    ks = K if K is not None else (base.permeability_m2,)
    cs = c_max if c_max is not None else (base.c_max,)
    n_runs = len(js) * len(ks) * len(cs)
    if n_runs > MAX_SWEEP_RUNS and not allow_large:
        raise ParameterError("--J × --K × --c-max", n_runs,
                             f"at most {MAX_SWEEP_RUNS} runs (pass --allow-large to run more)",
                             "is too many runs")
    cells = base.n_cells
    cost = 0.0
    for k in ks:
        if not (isinstance(k, float) and k > 0):
            continue              # refused by BubbleParams with its own message
        for c in cs:
            d = float(relations.pressure_diffusivity(k, c, base.p0_pa, base.gamma,
                                                     base.air_viscosity_pa_s))
            steps = estimated_steps(base.duration_s, d, base.mesh_m, base.safety_factor)
            cost += len(js) * cells * min(steps, base.max_steps)
    cores = os.cpu_count() or 1
    if cost > MAX_CELL_STEPS * cores and not allow_large:
        raise ParameterError("--J × --K × --c-max", n_runs,
                             f"a sweep within {MAX_CELL_STEPS:.0e} cell-steps per core (this one: "
                             f"{cost:.3g} over {cores} cores, ≈ {_duration(cost / cores / CELL_STEPS_PER_S)}); "
                             "pass --allow-large to run it anyway", "runs make the sweep too large")


def _clean(obj):
    """JSON-safe copy: NaN/Inf -> None, tuples -> lists, numpy scalars -> Python."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _progress(msg: str) -> None:
    print(f"granpipe continuum: {msg}", file=sys.stderr, flush=True)


def _handle_run(args) -> int:
    from continuum.validate import ParameterError, require_output_dir

    params = _params_from_args(args)          # ParameterError before anything runs
    _check_run_cost(params, args.allow_large)
    if args.out:
        require_output_dir("--out", args.out)
    from pathlib import Path

    from continuum.bubble import SimulationError

    from continuum.bubble import run_bubble
    from continuum.bubble_figures import (plot_front, plot_isentrope, plot_profiles,
                                              write_atomic)

    _progress(f"bubble run J={params.J:g}, K={params.permeability_m2:.3g} m², "
              f"c_max={params.c_max:g}, {params.duration_s * 1e3:g} ms "
              f"(first use compiles the kernels, ~10 s)")
    try:
        result = run_bubble(params)
    except SimulationError as err:
        # the model cannot integrate these parameters (blow-up, degenerate front): the
        # parameters are the user's to change, so one line and exit 2
        raise ParameterError("--J/--K", f"{params.J:g}/{params.permeability_m2:g}",
                             "parameters the bubble model can integrate",
                             f"fail in the model ({' '.join(str(err).split())})") from None
    out = _clean(result.to_dict())
    if args.out:
        out_dir = Path(args.out)
        files = plot_profiles(result, out_dir) + plot_front(result, out_dir) \
            + plot_isentrope(result, out_dir)
        json_path = out_dir / "bubble_run.json"
        out["files"] = [str(p) for p in [json_path] + files]
        write_atomic(json_path, json.dumps(out, indent=1, allow_nan=False) + "\n")
    if args.json:
        print(json.dumps(out, allow_nan=False))
    else:
        s = out["summary"]
        amp = s["amplification_pa_per_m"]
        print(f"bubble J={params.J:g} K={params.permeability_m2:.3g} m² "
              f"c_max={params.c_max:g}: ΔA_p/Δz = "
              f"{'undefined' if amp is None else f'{amp:.4g} Pa/m'}, |v_bf| "
              f"{s['front_speed_initial_m_s']:.3g} → {s['front_speed_final_m_s']:.3g} m/s, "
              f"front rose {s['distance_m']:.4g} m, A_p {s['pressure_min_initial_pa']:.4g} → "
              f"{s['pressure_min_final_pa']:.4g} Pa; max after transient/initial (final/"
              f"initial): v {s['velocity_ratio']:.3g} ({s['velocity_ratio_final']:.3g}), "
              f"|δp| {s['pressure_ratio']:.3g} ({s['pressure_ratio_final']:.3g}), c_max−c "
              f"{s['deficit_ratio']:.3g} ({s['deficit_ratio_final']:.3g}) "
              f"({s['n_steps']} steps, {s['wall_time_s'] * 1e3:.0f} ms)")
        if args.out:
            print(f"wrote {len(out['files'])} files to {Path(args.out).resolve()}:")
            for path in out["files"]:
                print(f"  {path}")
    return 0


def _handle_sweep(args) -> int:
    from continuum.validate import require_output_dir

    base = _params_from_args(args, **({"c_max": args.c_max[0]} if args.c_max else {}))
    if args.J is not None or args.K is not None:
        _check_sweep_cost(base, args.J, args.K, args.c_max, args.allow_large)
    if args.out:
        require_output_dir("--out", args.out)
    from pathlib import Path

    from continuum.sweep import paper_sweep, run_sweep
    from continuum.bubble_figures import plot_sweep, write_atomic

    _progress("sweep (first use compiles the parallel kernel, ~20 s)")
    if args.J is None and args.K is None:
        result = paper_sweep(base, c_max=args.c_max or (0.63, 0.61), progress=_progress)
    else:
        result = run_sweep(base, J=args.J, K=args.K, c_max=args.c_max, progress=_progress)
    out = _clean(result.to_dict())
    if args.out:
        out_dir = Path(args.out)
        files = plot_sweep(result, out_dir)
        json_path = out_dir / "bubble_sweep.json"
        out["files"] = [str(p) for p in [json_path] + files]
        write_atomic(json_path, json.dumps(out, indent=1, allow_nan=False) + "\n")
    if args.json:
        print(json.dumps(out, allow_nan=False))
    else:
        print(f"{out['n_runs']} runs in {out['wall_time_s']:.2f} s")
        for line in out["lines"]:
            fixed = ", ".join(f"{k}={v:.3g}" for k, v in line["fixed"].items())
            print(f"{line['axis']} sweep ({fixed}):")
            for x, amp, vbf in zip(line["values"], line["amplification_pa_per_m"],
                                   line["front_speed_final_m_s"]):
                amp_text = "undefined" if amp is None else f"{amp:10.4g}"
                print(f"  {line['axis']} = {x:<10.4g} ΔA_p/Δz = {amp_text} Pa/m   "
                      f"|v_bf| = {vbf:.4g} m/s")
            zc = line["amplification_zero_crossings"]
            print(f"  ΔA_p/Δz changes sign at {line['axis']} = "
                  + (", ".join(f"{z:.4g}" for z in zc) if zc else "(none in range)"))
        if args.out:
            print(f"wrote {len(out['files'])} files to {Path(args.out).resolve()}:")
            for path in out["files"]:
                print(f"  {path}")
    return 0


def register(group) -> None:
    """Add ``run`` and ``sweep`` to the ``granpipe continuum`` subcommands."""
    run = group.add_parser(
        "run", help="one bubble of the paper's numerical experiment (SPEC §5)",
        description="Integrate the paper's bubble in the frame of its blockage front "
                    "(explicit Euler, upwind, both jump conditions every step) and report "
                    "ΔA_p/Δz, the amplitude ratios, the front speed and distance. Defaults: "
                    "the paper's run. With --out DIR: bubble_run.json and the figures "
                    "(PNG + CSV). JSON keys: see continuum/bubble_cli.py.",
    )
    run.add_argument("--out", metavar="DIR", help="write bubble_run.json and figures here")
    run.add_argument("--json", action="store_true",
                     help="print one JSON object with every parameter and output")
    run.add_argument("--allow-large", action="store_true",
                     help=f"run even if the estimated cost exceeds {MAX_CELL_STEPS:.0e} cell-steps "
                          f"(≈ {MAX_CELL_STEPS / CELL_STEPS_PER_S / 60:.0f} min)")
    _add_param_options(run)
    run.set_defaults(handler=_handle_run)

    sweep = group.add_parser(
        "sweep", help="bubbles over J, K (and c_max) in parallel on all cores",
        description="Sweep the bubble model. --J/--K take lo:hi:count or a comma list; "
                    "with both the full grid runs. Without either: the paper's J and K "
                    "sweeps for c_max = 0.63 and 0.61. Reports ΔA_p/Δz, |v_bf| and the zero "
                    "crossings of ΔA_p/Δz.")
    sweep.add_argument("--J", type=_axis_values, default=None, metavar="LO:HI:N|J1,J2,..",
                       help="J values (e.g. 0:500:11)")
    sweep.add_argument("--K", type=_axis_values, default=None, metavar="LO:HI:N|K1,K2,..",
                       help="permeability values, m² (e.g. 10e-12:80e-12:8)")
    sweep.add_argument("--c-max", dest="c_max", type=_float_list, default=None,
                       metavar="C1,C2,..", help="c_max values (e.g. 0.63,0.61)")
    sweep.add_argument("--out", metavar="DIR", help="write bubble_sweep.json and figures here")
    sweep.add_argument("--json", action="store_true",
                       help="print one JSON object with every parameter and output")
    sweep.add_argument("--allow-large", action="store_true",
                       help=f"run even past {MAX_SWEEP_RUNS} runs or {MAX_CELL_STEPS:.0e} "
                            "cell-steps per core")
    _add_param_options(sweep, skip=_SWEPT)
    sweep.set_defaults(handler=_handle_sweep)
