"""One self-contained report per run: HTML (figures embedded as base64 PNG) plus Markdown.

Sections (ids in the HTML): ``parameters``, ``spacetime`` (spatio-temporal diagrams),
``pressure`` (probe traces), ``loop`` (δp–δc with both isentropic lines, SPEC §4.6),
``closure`` (J regression, monotone fit, stability), ``fronts`` (front speeds and the
mass-balance check, SPEC §4.8), ``cycles`` (one row per stop/start cycle: period beside the
outlet forcing's, T_f per depth, both fronts; validation/cycles.py), ``continuum`` (bubble model with the DEM's J beside the DEM,
SPEC §5), ``observations`` (SPEC §2 values beside the run's, each with its scale; front speeds
with the regime number L·v_sound/D of SPEC §7).

The HTML references nothing outside itself (no scripts, stylesheets, fonts or images by URL),
so it opens offline. Both files are written atomically.
"""
from __future__ import annotations

import base64
import dataclasses
import html
import io
import math
import os
import sys
from pathlib import Path

import numpy as np

from continuum.fields import Fields, load_fields
from continuum.files import atomic_write_text
from continuum.html import REPORT_CSS as _CSS
from continuum.html import html_table as _table
from continuum.html import md_table as _md_table

from .analysis import fronts_and_closure
from .closure import ClosureResult, ClosureSettings, j_stability
from .continuum_fit import ContinuumComparison, compare_with_continuum
from .cycles import cycle_rule, forced_cycle_table, forcing_period_s
from .fronts import FrontAnalysis, FrontRule, detect_fronts
from . import diagrams

__all__ = ["RunAnalysis", "analyse_run", "write_report", "SECTIONS", "observations_table",
           "atomic_write_text"]

SECTIONS = ("parameters", "spacetime", "pressure", "loop", "closure", "fronts", "cycles",
            "continuum", "twin", "observations")


@dataclasses.dataclass(frozen=True)
class ReleaseQuote:
    """The run's own J: the release-phase fit on its Lagrangian slabs that the report quotes
    (validation.closure.run_release_settings), or why there is none (``result`` None)."""

    slabs: object | None                      # validation.slabs.Slabs
    settings: object | None                   # validation.closure.ReleaseSettings
    which: str                                # the releases it fits
    result: object | None                     # validation.closure.SlabClosureResult
    error: str


@dataclasses.dataclass(frozen=True)
class RunAnalysis:
    """Everything the report shows, computed once."""

    fields: Fields
    fronts: FrontAnalysis
    closure: ClosureResult | None
    closure_error: str
    stability: list
    comparison: ContinuumComparison
    release: ReleaseQuote | None = None       # None: the run wrote no slabs.npz

    def summary_dict(self) -> dict:
        out = {"source": self.fields.source, "fronts": self.fronts.as_dict(),
               "closure": self.closure.as_dict() if self.closure else None,
               "closure_error": self.closure_error, "stability": self.stability,
               "continuum": self.comparison.as_dict()}
        return out


def _progress(msg: str, quiet: bool):
    if not quiet:
        print(f"[validation] {msg}", file=sys.stderr, flush=True)


def analyse_run(fields: Fields, *, run_continuum: bool = True, stability: bool = True,
                closure_settings: ClosureSettings = ClosureSettings(),
                front_rule: FrontRule = FrontRule(), quiet: bool = True) -> RunAnalysis:
    """Fronts, J closure (with stability), continuum comparison of one run's fields."""
    found = fronts_and_closure(fields, closure_settings, front_rule,
                               progress=lambda step: _progress(step, quiet))
    fields, fronts, closure = found.fields, found.fronts, found.closure
    err = "" if found.closure_error is None else str(found.closure_error)
    rows = []
    if stability and closure is not None:
        _progress("J stability under subsampling and rebinning", quiet)
        rows = j_stability(fields, settings=closure_settings, front_rule=front_rule)
    release = _release_quote(fields)
    quoted = None
    if release is not None and release.result is not None:
        r = release.result
        quoted = (r.j_closure, r.j_ci, f"{release.which} of the Lagrangian slabs")
    _progress("continuum bubble model with the DEM's J, c_max, K", quiet)
    comparison = compare_with_continuum(fields, closure, fronts, run_model=run_continuum,
                                        release_j=quoted)
    return RunAnalysis(fields=fields, fronts=fronts, closure=closure, closure_error=err,
                       stability=rows, comparison=comparison, release=release)


def _release_quote(fields: Fields) -> ReleaseQuote | None:
    """The run's release-phase J when it wrote ``slabs.npz`` beside its fields (else None);
    a fit that fails is a quote with its error, never raised."""
    if not fields.source:
        return None
    run_dir = Path(fields.source).parent
    if not (run_dir / "slabs.npz").exists():
        return None
    from continuum.validate import ParameterError
    from .closure import run_release_settings, slab_closure
    from .slabs import SlabsError, load_slabs
    try:
        slabs = load_slabs(run_dir)
    except (SlabsError, ValueError) as err:
        return ReleaseQuote(None, None, "", None, f"slabs.npz not read: {err}")
    settings, which = run_release_settings(slabs)
    try:
        result = slab_closure(slabs, settings, keep_samples=False)
    except (ParameterError, SlabsError, ValueError) as err:
        return ReleaseQuote(slabs, settings, which, None, str(err))
    return ReleaseQuote(slabs, settings, which, result, "")


# ------------------------------------------------------------------------------ helpers
def _png(fig, dpi=80) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _fmt(x, digits=4):
    if x is None:
        return "—"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(_fmt(v, digits) for v in x) + "]"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        if not math.isfinite(x):
            return "—"
        return f"{x:.{digits}g}"
    return str(x)


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, (list, tuple)) and len(v) > 8:
            out[key] = f"[{len(v)} values]"
        else:
            out[key] = v
    return out


def _times_ms(times_s) -> str:
    return ", ".join(f"{t * 1e3:.4g}" for t in times_s) + " ms"


def _parameters_rows(fields: Fields) -> list[tuple[str, str]]:
    opens, closes = fields.outlet_times_s()
    rows = [("fields file", fields.source or "(in memory)"),
            ("time samples × bins", f"{fields.nt} × {fields.nz}"),
            ("sample interval", f"{fields.sample_interval_s*1e6:.4g} µs"),
            ("recorded time", f"{fields.time_s[0]*1e3:.4g} – {fields.time_s[-1]*1e3:.4g} ms"),
            ("bin width", f"{fields.bin_width_m*1e3:.4g} mm"),
            ("section length", f"{fields.section_length_m*1e3:.4g} mm"),
            ("top of outlet cone z", f"{fields.outlet_z_m*1e3:.4g} mm"),
            ("outlet opened at", _times_ms(opens) if opens.size else "never"),
            ("arch closed the outlet at", _times_ms(closes) if closes.size
             else "never (no blocked stage)"),
            ("probe depths", ", ".join(f"{z*1e3:.3g}" for z in fields.probe_z_m) + " mm"),
            ("p₀", f"{fields.p0_pa:.6g} Pa"), ("tube radius", f"{fields.tube_radius_m*1e3:.4g} mm"),
            ("grain density", f"{fields.grain_density_kg_m3:.5g} kg/m³")]
    for k, v in fields.extra.items():
        arr = np.asarray(v)
        rows.append((f"fields: {k}", _fmt(arr.item()) if arr.size == 1 else f"{arr.shape}"))
    return rows


def _summary_rows(fields: Fields, limit: int = 200) -> list[tuple[str, str]]:
    """summary.json flattened (dem/coupling run summary), for a collapsed table."""
    return [(k, _fmt(v)) for k, v in list(_flatten(fields.summary).items())[:limit]]


def _flow_stats(a: RunAnalysis) -> dict:
    f, fr = a.fields, a.fronts
    out = {}
    tube = fr.bins
    after = f.time_s >= f.outlet_open_time_s if f.opened else np.ones(f.nt, bool)
    q = f.particle_fraction * f.grain_velocity_m_s
    low = tube[-1]
    out["q_mean_m_s"] = float(np.mean(q[after, low])) if after.any() else math.nan
    out["q_label"] = "mean c·v of the lowest bed bin after opening"
    outlet = f.summary.get("outlet", {}) if isinstance(f.summary, dict) else {}
    q_dem = outlet.get("mean_q_m_s") if isinstance(outlet, dict) else None
    if isinstance(q_dem, (int, float)) and math.isfinite(q_dem):
        out["q_mean_m_s"] = float(q_dem)
        out["q_label"] = "outlet, steady second half of the flow (dem summary)"
    flow = fr.flowing
    out["v_flow_median_m_s"] = float(np.median(f.grain_velocity_m_s[flow])) if flow.any() \
        else math.nan
    out["v_flow_p95_m_s"] = float(np.percentile(f.grain_velocity_m_s[flow], 95)) if flow.any() \
        else math.nan
    dp = f.pressure_pa[:, tube] - f.p0_pa
    out["dp_min_pa"] = float(dp.min())
    out["dp_mean_max_abs_pa"] = float(np.max(np.abs(dp[after].mean(axis=0)))) if after.any() \
        else math.nan
    if fr.blockage:
        t_end = float(np.nanmax(fr.blockage[0].time_s))
        late = f.time_s > t_end
        out["dp_overshoot_pa"] = float(dp[late].max()) if late.any() else math.nan
    if a.closure is not None:
        out["deficit_max"] = float(np.percentile(a.closure.deficit, 99))
    if fr.decompaction and fr.blockage:
        on, off = fr.decompaction[0], fr.blockage[0]
        zs = np.intersect1d(on.z_m, off.z_m)
        if zs.size >= 4:
            t_on = np.interp(zs, on.z_m, on.time_s)
            t_off = np.interp(zs, off.z_m, off.time_s)
            tf = t_off - t_on
            k = max(1, zs.size // 4)
            out["flow_time_top_s"] = float(np.mean(tf[:k]))
            out["flow_time_bottom_s"] = float(np.mean(tf[-k:]))
    if len(fr.decompaction) >= 2:
        starts = [float(np.nanmin(x.time_s)) for x in fr.decompaction]
        out["period_s"] = float(np.mean(np.diff(starts)))
    return out


def observations_table(a: RunAnalysis, loop_rows) -> list[dict]:
    """SPEC §2 values beside the run's, each labelled with its scale (and regime for fronts)."""
    cmp_ = a.comparison
    st = _flow_stats(a)
    L_mm = cmp_.section_length_m * 1e3
    sec = f"short section, L = {L_mm:.3g} mm"
    reg = (f"L·v_sound/D = {cmp_.regime_number_section:.3g} (section; 1.25 m tube at this K: "
           f"{cmp_.regime_number_tube:.3g})")
    bf, df = a.fronts.primary("blockage"), a.fronts.primary("decompaction")

    def speed(fit):
        return (f"{fit.speed_m_s:.3g} m/s [{fit.speed_ci_m_s[0]:.3g}, {fit.speed_ci_m_s[1]:.3g}]"
                if fit else "not detected")

    rows = [
        {"quantity": "mean superficial velocity q̄ (compact intermittent regime)",
         "paper": "0.01 – 0.08 m/s",
         "run": f"{_fmt(st.get('q_mean_m_s'))} m/s ({st.get('q_label', '')})"},
        {"quantity": "largest deficit c_max − c during flow", "paper": "≤ 0.02 – 0.03",
         "run": _fmt(st.get("deficit_max"))},
        {"quantity": "decompaction front |v_df|", "paper": "≈ 11 m/s, independent of q̄",
         "run": speed(df), "regime": reg},
        {"quantity": "blockage front |v_bf|", "paper": "20 – 60 m/s, linear in q̄",
         "run": speed(bf) + (f"; mass balance v⁺c⁺/(c_max−c⁺): "
                             f"{_fmt(cmp_.dem_mass_balance_speed_m_s, 3)} m/s"
                             if cmp_.dem_mass_balance_speed_m_s is not None else ""),
         "regime": reg},
        {"quantity": "grain speed during flow", "paper": "a few 0.1 m/s",
         "run": f"median {_fmt(st.get('v_flow_median_m_s'), 3)}, 95th pct "
                f"{_fmt(st.get('v_flow_p95_m_s'), 3)} m/s"},
        {"quantity": "pressure drop while flowing", "paper": "up to ≈ 3000 Pa near the top",
         "run": f"min δp = {_fmt(st.get('dp_min_pa'), 4)} Pa"},
        {"quantity": "overshoot above p₀ after blockage", "paper": "yes, slow relaxation",
         "run": f"max δp after blockage = {_fmt(st.get('dp_overshoot_pa'), 3)} Pa"},
        {"quantity": "time-averaged pressure", "paper": "within 25 Pa of p₀",
         "run": f"max |mean δp| over bins = {_fmt(st.get('dp_mean_max_abs_pa'), 3)} Pa"},
        {"quantity": "flowing time T_f, top vs bottom",
         "paper": "≈ 40 % shorter at 250 mm than at 600 mm",
         "run": (f"top {_fmt(st['flow_time_top_s']*1e3, 3)} ms, bottom "
                 f"{_fmt(st['flow_time_bottom_s']*1e3, 3)} ms"
                 if "flow_time_top_s" in st else "—")},
        {"quantity": "period T", "paper": "≈ 0.25 s, falls with q̄",
         "run": f"{_fmt(st['period_s'], 3)} s" if "period_s" in st else "one cycle recorded"},
    ]
    for r in loop_rows:
        rows.append({"quantity": f"δp/δc isentropic slope at z = {r['probe_z_m']*1e3:.3g} mm",
                     "paper": f"loop around γp₀/(1−c̄) = {r['slope_paper_pa']:.3g} Pa (paper's "
                              f"line); consistent γp₀/(c̄(1−c̄)) = "
                              f"{r['slope_consistent_pa']:.3g} Pa",
                     "run": f"fitted slope {_fmt(r.get('slope_fit_pa'), 3)} Pa "
                            f"({_fmt(r.get('ratio_to_consistent'), 3)} × consistent)"})
    for r in rows:
        r["paper_scale"] = "1.25 m tube (experiment)"
        r["run_scale"] = sec
        r.setdefault("regime", "")
    return rows


def closure_verdict(cl: ClosureResult) -> str:
    """One sentence on whether the linear J closure describes the run (from R² and the CI)."""
    lo, hi = cl.j_ci
    if not math.isfinite(cl.r2) or cl.r2 < 0.2:
        share = (f"The linear closure explains {max(cl.r2, 0.0) * 100:.0f} % of the variance of "
                 f"the material acceleration (free monotone closure: "
                 f"{max(cl.r2_isotonic, 0.0) * 100:.0f} %)")
        if lo > 0.0:
            # a bounded, positive slope under a variance dominated by bin-scale noise
            return (f"{share}, so most of the acceleration's variance is bin-scale fluctuation, "
                    f"not closure; the mean trend is still resolved: J > 0 at 95 % and the data "
                    f"bound it to [{lo:.3g}, {hi:.3g}] (see the J-stability table).")
        return (f"{share}: in this run the acceleration does not follow "
                f"(c_max − c)(g − ∂p/∂z/(ρc)) — e.g. a steady, friction-limited discharge has "
                f"a ≈ 0 while c_max − c > 0 — so J is not a property of the run; the data only "
                f"bound it to [{lo:.3g}, {hi:.3g}].")
    if lo <= 0.0 <= hi:
        return f"J is not distinguishable from 0 at 95 % ([{lo:.3g}, {hi:.3g}])."
    adequacy = "adequate" if cl.r2 >= cl.r2_isotonic - 0.05 else \
        "less good than a free monotone function (see the right panel)"
    return (f"The linear closure explains {cl.r2 * 100:.0f} % of the variance of the acceleration "
            f"and is {adequacy}; J = {cl.j_closure:.4g} [{lo:.4g}, {hi:.4g}].")


def _loop_slopes(fields: Fields, rows):
    """Least-squares δp/δc at each probe (over the flowing part of the record)."""
    after = fields.time_s >= fields.outlet_open_time_s if fields.opened else \
        np.ones(fields.nt, bool)
    before = ~after
    for r in rows:
        cs = diagrams.slice_fraction(fields, r["probe_z_m"])
        ref = float(np.median(cs[before])) if before.any() else float(cs.max())
        dc = cs[after] - ref
        dp = diagrams.probe_pressure(fields, r["probe_z_m"])[after] - fields.p0_pa
        if dc.size > 2 and np.dot(dc, dc) > 0:
            s = float(np.dot(dc, dp) / np.dot(dc, dc))
            r["slope_fit_pa"] = s
            r["ratio_to_consistent"] = s / r["slope_consistent_pa"]
    return rows


# ------------------------------------------------------------------------------ writers
def _release_section(release: ReleaseQuote | None, run_dir) -> tuple[list[str], str | None]:
    """The release-phase J on Lagrangian slabs (validation/closure.py), when the run wrote
    ``slabs.npz``: the run's own J (``release``) and the other rest beside it here, the full
    page as ``closure.html`` beside the report. Also returns the Markdown line of the run's
    own J (None when there is none)."""
    if release is None:
        return [], None
    from continuum.validate import ParameterError
    from .closure import DEM_RELEASE_SETTINGS, slab_closure
    from .closure_report import write_closure_report
    from .slabs import SlabsError
    out = ["<h2 id='release'>J from release phases (Lagrangian slabs)</h2>"]
    if release.slabs is None:
        return out + [f"<p class='err'>{html.escape(release.error)}</p>"], None
    quoted, which = release.settings, release.which
    if quoted.rests == "arch":
        other = ("the release from the plugged rest",
                 dataclasses.replace(DEM_RELEASE_SETTINGS, rests="plug"))
    else:
        other = ("every forced cycle", dataclasses.replace(DEM_RELEASE_SETTINGS,
                                                           cycles="forcing"))
    rows, key_line = [], None
    for label, settings in ((f"{which} (this run's J)", quoted), other):
        if settings is quoted:
            r, error = release.result, release.error
        else:
            try:
                r, error = slab_closure(release.slabs, settings, keep_samples=False), ""
            except (ParameterError, SlabsError, ValueError) as err:
                r, error = None, str(err)
        if r is None:
            rows.append((label, "—", "—", "—", "—", html.escape(error)))
            continue
        if settings is quoted:
            key_line = (f"- J = {r.j_closure:.4g}, 95 % interval [{r.j_ci[0]:.4g}, "
                        f"{r.j_ci[1]:.4g}], from {which} of the Lagrangian slabs (closure.html), "
                        f"R² {r.r2:.3f} (free monotone {r.r2_isotonic:.3f}), "
                        f"{r.n_events} event(s), {r.n_phases} slab phases")
        worst = min(r.dependence, key=lambda d: d.constancy.p_value
                    if math.isfinite(d.constancy.p_value) else 1.0)
        rows.append((label, f"{r.j_closure:.4g}", _fmt(list(r.j_ci)),
                     f"{r.r2:.3f} / {r.r2_isotonic:.3f}", f"{r.n_events} / {r.n_phases}",
                     f"{worst.variable} (χ² p = {worst.constancy.p_value:.2g})"))
    out.append(_table(rows, ("phases", "J", "95 % interval", "R² linear / monotone",
                             "events / phases", "strongest dependence of J")))
    try:
        page = write_closure_report(release.slabs, Path(run_dir) / "closure.html", quoted,
                                    title=f"J from {which} — {run_dir}")
        out.append(f"<p class='note'>Full analysis (fits, per-slab J, dependence, stability): "
                   f"{html.escape(page.name)} beside this report. J is identified only when "
                   "its interval excludes zero with a half-width ≤ 25 % and it depends on "
                   "nothing the closure leaves out.</p>")
    except (ParameterError, SlabsError, ValueError) as err:
        out.append(f"<p class='err'>closure.html not written: {html.escape(str(err))}</p>")
    return out, key_line


def _twin_section(fields: Fields, run: bool = True,
                  release: ReleaseQuote | None = None) -> list[str]:
    """The section's continuum twin (validation/twin.py) cycle by cycle: the medians and
    verdicts here, the full page as ``twin.html`` beside the report. ``release``: the run's
    release-phase J, already fitted, which the twin then takes instead of fitting it again."""
    out = ["<h2 id='twin'>The continuum twin, cycle by cycle</h2>"]
    run_dir = Path(fields.source).parent if fields.source else None
    if run_dir is None or not (run_dir / "config.toml").is_file():
        out.append("<p class='note'>No twin: the fields were not read from a run directory "
                   "with its config.toml (<code>granpipe twin RUN_DIR</code> builds it).</p>")
        return out
    if not run:
        out.append("<p class='note'>Twin skipped (--no-continuum); <code>granpipe twin "
                   f"{html.escape(str(run_dir))}</code> writes it.</p>")
        return out
    from continuum.validate import ParameterError
    from .slabs import SlabsError
    from .twin import compare_twin, release_j_source, usable_release_j
    from .twin_report import TWIN_FILENAME, write_twin_report
    given = {}
    if release is not None and release.result is not None and usable_release_j(release.result):
        given = {"J": float(release.result.j_closure),
                 "j_source": release_j_source(release.which, release.result)}
    try:
        cmp_ = compare_twin(run_dir, **given)
        page = write_twin_report(cmp_, run_dir / TWIN_FILENAME)
    except (ParameterError, SlabsError, ValueError) as err:
        out.append(f"<p class='err'>twin not built: {html.escape(str(err))}</p>")
        return out
    s = cmp_.twin.setup
    out.append(f"<p class='note'>The lab-frame continuum model set up as this section's twin "
               f"(the same column, outlet, forcing, K and c_max = {s.params.c_max:.4f}; J = "
               f"{s.j:.4g}, {html.escape(s.j_source)}), regime number L·v_sound/D = "
               f"{s.regime_number:.3g}. Medians over {len(cmp_.dem_cycles)} cycle(s); the "
               f"per-cycle table, the variants and the figures are in "
               f"<a href='{html.escape(page.name)}'>{html.escape(page.name)}</a> beside this "
               "report.</p>")
    out.append(_table([(a["quantity"], _fmt(a["dem"], 3), _fmt(a["twin"], 3),
                        "yes" if a["agrees"] else ("—" if a["agrees"] is None else "no"),
                        a["set_by"], ", ".join(a["closed_by"]) or "—")
                       for a in cmp_.attribution],
                      ("quantity (SI units)", "DEM", "twin", "agrees (×1.3)",
                       "the twin moves with", "one change that closes the gap")))
    return out


# Long by design: the report's sections in reading order, each a few lines of HTML and Markdown.
def write_report(source, out: str | os.PathLike | None = None, *, analysis: RunAnalysis | None =
                 None, run_continuum: bool = True, stability: bool = True, quiet: bool = True,
                 title: str | None = None) -> tuple[Path, Path]:
    """Analyse a run and write ``report.html`` and ``report.md``.

    Parameters
    ----------
    source : run directory, ``fields.npz`` path, or :class:`Fields`
    out : path of the HTML file (default ``<run_dir>/report.html``); the Markdown summary
        goes next to it with suffix ``.md``.
    analysis : RunAnalysis, optional
        Reuse a finished analysis.

    Returns
    -------
    (html_path, md_path)
    """
    import matplotlib
    matplotlib.use("Agg", force=False)
    fields = source if isinstance(source, Fields) else load_fields(source)
    if out is None:
        if isinstance(source, Fields):
            if not fields.source:
                raise ValueError("out is required when the fields were built in memory")
            base = Path(fields.source).parent
        else:
            p = Path(source)
            base = p.parent if p.suffix == ".npz" else p
        out = base / "report.html"
    html_path = Path(out)
    md_path = html_path.with_suffix(".md")
    a = analysis or analyse_run(fields, run_continuum=run_continuum, stability=stability,
                                quiet=quiet)
    fields = a.fields
    _progress("drawing figures", quiet)
    figs = {}
    figs["spacetime"] = _png(diagrams.spacetime_figure(fields, a.fronts))
    figs["pressure"] = _png(diagrams.pressure_traces_figure(fields))
    loop_fig, loop_rows = diagrams.loop_figure(fields)
    figs["loop"] = _png(loop_fig)
    loop_rows = _loop_slopes(fields, loop_rows)
    if a.closure is not None:
        figs["closure"] = _png(diagrams.closure_figure(a.closure))
    if a.stability:
        figs["stability"] = _png(diagrams.stability_figure(a.stability))
    figs["fronts"] = _png(diagrams.fronts_figure(a.fronts, fields))
    figs["continuum"] = _png(diagrams.continuum_figure(a.comparison))
    obs = observations_table(a, loop_rows)
    title = title or f"granpipe run report — {fields.source or 'in-memory fields'}"

    def img(key, alt):
        return (f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{figs[key]}">'
                if key in figs else "")

    cl, cmp_ = a.closure, a.comparison
    release_parts, release_line = _release_section(
        a.release, Path(fields.source).parent if fields.source else None)
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
             f"</title><style>{_CSS}</style></head><body>", f"<h1>{html.escape(title)}</h1>"]
    if release_line:     # the run's J, first: the section below has its fit and closure.html
        parts.append(f"<p class='note'><b>{html.escape(release_line[2:])}</b> "
                     "(<a href='#release'>below</a>)</p>")
    parts.append("<h2 id='parameters'>Run parameters</h2>")
    parts.append(_table(_parameters_rows(fields), ("parameter", "value")))
    if fields.summary:
        parts.append("<details><summary>run summary (summary.json)</summary>")
        parts.append(_table(_summary_rows(fields), ("key", "value")))
        parts.append("</details>")
    parts.append("<h2 id='spacetime'>Spatio-temporal diagrams</h2>")
    parts.append("<p class='note'>Time on x, depth z on y growing downward (top of the section "
                 "at the top), as in the paper's line-camera pictures.</p>")
    parts.append(img("spacetime", "spatio-temporal diagrams of c, v, p"))
    parts.append("<h2 id='pressure'>Pressure traces at the probes</h2>")
    parts.append(img("pressure", "pressure traces"))
    parts.append("<h2 id='loop'>δp–δc loop</h2>")
    parts.append("<p class='note'>c over a 2 mm slice at each probe; red: consistent isentropic "
                 "slope γp₀/(c̄(1−c̄)); green dashed: the paper's γp₀/(1−c̄) (SPEC §4.6).</p>")
    parts.append(img("loop", "dp-dc loop"))
    parts.append("<h2 id='closure'>J closure regression on the bins (Eulerian)</h2>")
    if release_line:
        parts.append("<p class='note'>Every flowing sample of every bin, whatever its phase: "
                     "the phase-blind regression. The run's J is the release-phase fit "
                     "(<a href='#release'>below</a>), on the phases the closure describes "
                     "(validation/closure.py says why each cut).</p>")
    if cl is not None:
        rows = [("J", f"{cl.j_closure:.4g}"),
                (f"{int(cl.settings.confidence*100)} % interval (tile bootstrap + c_max error "
                 "+ smoothing bias)", _fmt(list(cl.j_ci))),
                ("R² (linear closure) / R² (free monotone)", f"{cl.r2:.4f} / {cl.r2_isotonic:.4f}"),
                ("flowing samples used", cl.n_samples),
                ("bootstrap tiles (samples × bins)", f"{cl.n_blocks} ({cl.block_samples} × "
                                                     f"{cl.settings.block_bins})"),
                ("c_max (static packing of this run)", f"{cl.c_max:.5f} ± {cl.c_max_se:.2g} "
                                                       f"(bin spread {cl.c_max_spread:.2g})"),
                ("attenuation correction / smoothing bias", f"{cl.attenuation_correction:.3g} / "
                                                            f"{cl.smoothing_bias:.3g}"),
                ("OLS with intercept: slope, intercept", f"{cl.ols_slope:.4g}, "
                                                          f"{cl.ols_intercept_m_s2:.3g} m/s²")]
        parts.append(_table(rows, ("quantity", "value")))
        parts.append(f"<p class='note'>{html.escape(closure_verdict(cl))}</p>")
        parts.append(img("closure", "J regression"))
        if a.stability:
            parts.append(_table([(r["stride"], r["bin_factor"],
                                  f"{r['sample_interval_s']*1e6:.3g} µs",
                                  f"{r['bin_width_m']*1e3:.3g} mm", _fmt(r["j_closure"]),
                                  _fmt(r["j_ci"]), _fmt(r["r2"]), r.get("error", ""))
                                 for r in a.stability],
                                ("time stride", "bin factor", "Δt", "h", "J", "interval", "R²",
                                 "note")))
            parts.append(img("stability", "J stability"))
    else:
        parts.append(f"<p class='err'>No J: {html.escape(a.closure_error)}</p>")
    parts.append("<h2 id='fronts'>Front speeds</h2>")
    parts.append("<p class='note'>Threshold rule: flow signal "
                 f"{html.escape(a.fronts.rule.signal)}, θ = max({a.fronts.rule.threshold_sigmas:g}σ,"
                 f" {a.fronts.rule.threshold_fraction:g}·A), persistence "
                 f"{a.fronts.rule.persistence_samples} samples (validation/fronts.py). "
                 f"Speeds labelled with the regime number L·v_sound/D = "
                 f"{cmp_.regime_number_section:.3g} of this section (SPEC §7).</p>")
    front_rows = [(x.kind, x.cycle, f"{x.speed_m_s:.4g}", _fmt(list(x.speed_ci_m_s)), x.n_bins,
                   "up" if x.velocity_m_s < 0 else "down")
                  for x in a.fronts.decompaction + a.fronts.blockage]
    front_rows += [("mass balance v⁺c⁺/(c_max−c⁺)", m.cycle, f"{m.median_m_s:.4g}",
                    _fmt(list(m.ci_m_s)), m.z_m.size, "") for m in a.fronts.mass_balance]
    parts.append(_table(front_rows, ("front", "cycle", "speed (m/s)", "95 % interval", "bins",
                                     "direction")))
    parts.append(img("fronts", "fronts"))
    forcing = forcing_period_s(fields.summary)
    rule = cycle_rule(fields.summary)
    cycles = forced_cycle_table(fields, a.fronts if rule == a.fronts.rule
                                else detect_fronts(fields, rule))
    parts.append("<h2 id='cycles'>Stop/start cycles</h2>")
    parts.append("<p class='note'>" + html.escape(
        f"{len(cycles)} cycle(s) detected; outlet forcing period "
        + (f"{forcing * 1e3:.4g} ms" if forcing == forcing else "none (not forced)")
        + (" (one cycle per forcing period; start and stop at 10 % of the flowing amplitude: "
           "validation/cycles.py)" if forcing == forcing else "")
        + ". T_f = stop − start time of the bins both fronts crossed (upper / lower quarter "
          "of them); the period is start to next start (SPEC §2: T_f shorter near the top).")
        + "</p>")
    parts.append(_table([(c.cycle, f"{c.start_s * 1e3:.4g}", _fmt(c.period_s * 1e3),
                          _fmt(c.flow_time_top_s * 1e3), _fmt(c.flow_time_bottom_s * 1e3),
                          f"{c.decompaction_m_s:.4g} {_fmt(list(c.decompaction_ci_m_s))}",
                          f"{_fmt(c.blockage_m_s)} {_fmt(list(c.blockage_ci_m_s))}")
                         for c in cycles],
                        ("cycle", "start (ms)", "period (ms)", "T_f top (ms)",
                         "T_f bottom (ms)", "decompaction (m/s) [95 %]",
                         "blockage (m/s) [95 %]")))
    parts.extend(release_parts)
    parts.append("<h2 id='continuum'>Continuum model with the DEM's J beside the DEM</h2>")
    crow = [("J measured / J run in the model, c_max", f"{cmp_.j_closure:.4g} / "
             f"{_fmt(cmp_.j_model)}, {cmp_.c_max:.4f} (J: {cmp_.j_source})"),
            ("K used", f"{cmp_.permeability_m2:.3g} m² ({cmp_.permeability_source})"),
            ("v_sound, D", f"{cmp_.sound_speed_m_s:.3g} m/s, {cmp_.diffusivity_m2_s:.3g} m²/s"),
            ("regime number L·v_sound/D (section / 1.25 m tube)",
             f"{cmp_.regime_number_section:.3g} / {cmp_.regime_number_tube:.3g}"),
            ("blockage speed: continuum / DEM / DEM mass balance",
             f"{_fmt(cmp_.predicted_blockage_speed_m_s)} / {_fmt(cmp_.dem_blockage_speed_m_s)} / "
             f"{_fmt(cmp_.dem_mass_balance_speed_m_s)} m/s"),
            ("decompaction speed: DEM (the bubble model has no decompaction front)",
             f"{_fmt(cmp_.dem_decompaction_speed_m_s)} m/s"),
            ("amplification ΔA_p/Δz: continuum / DEM (+ = dip deepens as it rises)",
             f"{_fmt(cmp_.predicted_amplification_pa_per_m)} / "
             f"{_fmt(cmp_.dem_amplification_pa_per_m)} Pa/m, DEM interval "
             f"{_fmt(list(cmp_.dem_amplification_ci))}"),
            ("same sign of amplification", _fmt(cmp_.amplification_agrees_in_sign()))]
    parts.append(_table(crow, ("quantity", "value")))
    if cmp_.error:
        parts.append(f"<p class='err'>continuum: {html.escape(cmp_.error)}</p>")
    parts.append("<p class='note'>Where they disagree: the 1D model has no skeleton elasticity "
                 "(its fronts are air- and closure-controlled), while a short section at the real "
                 "K drains its air (regime number ≪ 10) and its fronts run at the skeleton speed "
                 "(SPEC §7).</p>")
    parts.append(img("continuum", "continuum vs DEM"))
    _progress("the continuum twin of the section", quiet)
    parts.extend(_twin_section(fields, run=run_continuum, release=a.release))
    parts.append("<h2 id='observations'>Paper observations (SPEC §2) beside this run</h2>")
    parts.append(_table([(r["quantity"], r["paper"], r["paper_scale"], r["run"], r["run_scale"],
                          r["regime"]) for r in obs],
                        ("quantity", "paper", "paper scale", "this run", "run scale",
                         "regime (fronts)")))
    parts.append("</body></html>")
    atomic_write_text(html_path, "\n".join(parts))

    md = [f"# {title}", "", "## Key results", ""]
    if release_line:
        md.append(release_line)
    if cl is not None:
        md.append(f"- Eulerian regression on the bins: J = {cl.j_closure:.4g}, "
                  f"{int(cl.settings.confidence*100)} % interval [{cl.j_ci[0]:.4g}, "
                  f"{cl.j_ci[1]:.4g}], R² = {cl.r2:.3f} "
                  f"(free monotone {cl.r2_isotonic:.3f}), c_max = {cl.c_max:.4f}. "
                  + closure_verdict(cl))
    else:
        md.append(f"- J: not extracted ({a.closure_error})")
    for x in a.fronts.decompaction + a.fronts.blockage:
        md.append(f"- {x.kind} front, cycle {x.cycle}: {x.speed_m_s:.4g} m/s "
                  f"[{x.speed_ci_m_s[0]:.4g}, {x.speed_ci_m_s[1]:.4g}] ({x.n_bins} bins)")
    for m in a.fronts.mass_balance:
        md.append(f"- mass-balance |v_bf|, cycle {m.cycle}: {m.median_m_s:.4g} m/s "
                  f"[{m.ci_m_s[0]:.4g}, {m.ci_m_s[1]:.4g}]")
    md.append(f"- regime number L·v_sound/D: section {cmp_.regime_number_section:.3g}, "
              f"1.25 m tube {cmp_.regime_number_tube:.3g} (K = {cmp_.permeability_m2:.3g} m²)")
    md.append(f"- continuum with the DEM's J ({_fmt(cmp_.j_model)}, {cmp_.j_source}): "
              f"|v_bf| = {_fmt(cmp_.predicted_blockage_speed_m_s)} "
              f"m/s, ΔA_p/Δz = {_fmt(cmp_.predicted_amplification_pa_per_m)} Pa/m; DEM "
              f"ΔA_p/Δz = {_fmt(cmp_.dem_amplification_pa_per_m)} Pa/m"
              + (f" ({cmp_.error})" if cmp_.error else ""))
    if a.stability:
        md += ["", "## J stability", "", _md_table(
            [(r["stride"], r["bin_factor"], _fmt(r["j_closure"]), _fmt(r["j_ci"]))
             for r in a.stability], ("time stride", "bin factor", "J", "interval"))]
    md += ["", "## Paper observations beside this run", "", _md_table(
        [(r["quantity"], r["paper"], r["paper_scale"], r["run"], r["run_scale"], r["regime"])
         for r in obs], ("quantity", "paper", "paper scale", "this run", "run scale", "regime"))]
    md += ["", f"Full report with figures: {html_path.name}", ""]
    atomic_write_text(md_path, "\n".join(md))
    return html_path, md_path
