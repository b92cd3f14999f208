"""The J closure from release phases, as one self-contained HTML page (SPEC §4.10).

Two pages:

* :func:`write_closure_report` — one run or several pooled: the a-against-X scatter on the
  release phases with the linear and the monotone fit (and the phase-blind regression on
  the same slabs beside it, for contrast), J per cycle and per run with their intervals, the
  χ² consistency tests, the stability table (time stride ×2, slab width ×2, two halves),
  and J against the drive, the velocity, the deficit and the phase progress.
* :func:`write_campaign_report` — a sweep: J against each swept parameter (Young's modulus,
  cohesion, packing …) with intervals, a power law in E extrapolated to glass, the locality
  profile when the section length is swept, stability and per-run tables.

Figures are matplotlib (Agg) PNGs embedded as base64: the page references nothing outside
itself. Writes are atomic.
"""
from __future__ import annotations

import html
import math
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from continuum.files import atomic_write_text  # noqa: E402
from continuum.html import img_tag, png_base64  # noqa: E402

from .closure import (FORM_EQUATION, FORM_SYMBOL, CampaignClosure,  # noqa: E402
                      LocalityProfile, ReleaseSettings,
                      SlabClosureResult, SlabStability, campaign_closure, locality_profile,
                      pooled_slab_regression, slab_closure, slab_stability)

__all__ = ["write_closure_report", "write_campaign_report", "closure_figures",
           "campaign_figure", "locality_figure"]

_CSS = """body{font-family:sans-serif;max-width:1150px;margin:1em auto;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.2em}td,th{border:1px solid #bbb;
padding:2px 7px;font-size:13px;text-align:right}th{background:#eee}td.l,th.l{text-align:left}
img{max-width:100%}.warn{color:#a40}.ok{color:#070}h2{border-bottom:1px solid #ccc}
p.note{font-size:13px;color:#444}"""


def _png(fig, dpi=90) -> str:
    return png_base64(fig, dpi)


_img = img_tag

def _fmt(x, digits=4) -> str:
    if x is None:
        return "—"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    try:
        x = float(x)
    except (TypeError, ValueError):
        return html.escape(str(x))
    if not math.isfinite(x):
        return "—"
    return f"{x:.{digits}g}"


def _table(rows, header, left=1) -> str:
    head = "".join(f'<th class="{"l" if i < left else ""}">{html.escape(h)}</th>'
                   for i, h in enumerate(header))
    body = "".join("<tr>" + "".join(f'<td class="{"l" if i < left else ""}">{c}</td>'
                                    for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _ci(ci) -> str:
    return f"[{_fmt(ci[0])}, {_fmt(ci[1])}]"


# ---------------------------------------------------------------------------- figures
def closure_figures(res: SlabClosureResult, pooled: SlabClosureResult | None = None) -> dict:
    """base64 PNGs: ``scatter`` (a vs X, a/g vs deficit), ``per_group`` (J per cycle and per
    run) and ``dependence`` (J in bins of drive, velocity, deficit, progress)."""
    figs = {}
    s = res.samples
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    ax = axes[0]
    if pooled is not None and pooled.samples is not None:
        ps = pooled.samples
        step = max(1, ps.n // 6000)
        ax.plot(ps.regressor_m_s2[::step], ps.acceleration_m_s2[::step], ".", ms=1.5,
                color="0.75", label=f"every moving sample (J = {_fmt(pooled.j_closure, 3)}, "
                                    f"R² = {_fmt(pooled.r2, 2)})", zorder=1)
    if s is not None and s.n:
        step = max(1, s.n // 6000)
        sc = ax.scatter(s.regressor_m_s2[::step], s.acceleration_m_s2[::step], s=3,
                        c=s.event[::step], cmap="viridis", zorder=2)
        fig.colorbar(sc, ax=ax, label="release event")
        x = np.linspace(0.0, float(np.max(s.regressor_m_s2)), 50)
        ax.plot(x, res.j_closure * x, "r-", lw=1.5, zorder=3,
                label=f"linear J = {_fmt(res.j_closure, 4)} (R² = {_fmt(res.r2, 3)})")
    if s is not None and s.n:       # frame the release phases; the grey cloud is clipped
        xr = (float(np.min(s.regressor_m_s2)), float(np.max(s.regressor_m_s2)))
        ar = (float(np.min(s.acceleration_m_s2)), float(np.max(s.acceleration_m_s2)))
        pad_x, pad_a = 0.15 * (xr[1] - xr[0]) or 1.0, 0.15 * (ar[1] - ar[0]) or 1.0
        ax.set_xlim(xr[0] - pad_x, xr[1] + pad_x)
        ax.set_ylim(ar[0] - pad_a, ar[1] + pad_a)
    ax.set_xlabel("X = (c_max − c) g_eff  [m/s²]")
    ax.set_ylabel("a = dv/dt  [m/s²]")
    ax.set_title("release phases (grey: every moving sample, clipped)" if pooled is not None
                 else "release phases")
    ax.legend(fontsize=8, loc="upper left")
    ax = axes[1]
    if s is not None and s.n:
        keep = np.abs(s.drive_m_s2) > 0.05 * np.median(np.abs(s.drive_m_s2))
        step = max(1, int(keep.sum()) // 6000)
        ax.plot(s.deficit[keep][::step], (s.acceleration_m_s2 / s.drive_m_s2)[keep][::step],
                ".", ms=2, color="tab:blue", alpha=0.5, label="a / g_eff")
        d = np.linspace(0, float(np.max(s.deficit)), 50)
        ax.plot(d, res.j_closure * d, "r-", label="J (c_max − c)")
        ax.step(res.isotonic_deficit, res.isotonic_phi, "k-", where="post", lw=1.5,
                label=f"monotone φ (R² = {_fmt(res.r2_isotonic, 3)})")
    ax.set_xlabel("c_max − c")
    ax.set_ylabel("a / g_eff")
    ax.set_title("linear and free monotone closure")
    ax.legend(fontsize=8, loc="upper left")
    figs["scatter"] = _png(fig)

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6),
                             gridspec_kw={"width_ratios": [3, 1, 1.6]})
    ax = axes[2]        # J per cycle against the cycle's drive: a drive-dependent J shows
    j = np.array([g.j_closure for g in res.per_event])
    e = 1.96 * np.array([g.j_se for g in res.per_event])
    ax.axhspan(res.j_ci[0], res.j_ci[1], color="r", alpha=0.15)
    ax.errorbar([g.mean_drive_m_s2 for g in res.per_event], j, yerr=np.nan_to_num(e),
                fmt="o", ms=4, capsize=2)
    ax.set_xlabel("cycle's mean g_eff [m/s²]")
    ax.set_ylabel("J of the cycle")
    for ax, groups, name in ((axes[0], res.per_event, "release event (run, cycle)"),
                             (axes[1], res.per_run, "run")):
        j = np.array([g.j_closure for g in groups])
        e = 1.96 * np.array([g.j_se for g in groups])
        ax.axhspan(res.j_ci[0], res.j_ci[1], color="r", alpha=0.15, label="pooled 95 %")
        ax.axhline(res.j_closure, color="r", lw=1)
        ax.errorbar(np.arange(j.size), j, yerr=np.nan_to_num(e), fmt="o", ms=4, capsize=2)
        ax.set_xlabel(name)
        ax.set_ylabel("J")
        ax.set_xticks(np.arange(j.size))
        ax.set_xticklabels([f"{g.run},{g.cycle}" if g.cycle >= 0 else str(g.run)
                            for g in groups], fontsize=7, rotation=90 if j.size > 12 else 0)
    axes[0].legend(fontsize=8)
    figs["per_group"] = _png(fig)

    fig, axes = plt.subplots(1, len(res.dependence), figsize=(11, 3.0), sharey=True)
    units = {"drive": "g_eff [m/s²]", "velocity": "v [m/s]", "deficit": "c_max − c",
             "progress": "phase progress", "slab": "slab (depth, top to bottom)"}
    for ax, dep in zip(np.atleast_1d(axes), res.dependence):
        j = np.array([b.j_closure for b in dep.bins])
        e = 1.96 * np.array([b.j_se for b in dep.bins])
        ax.axhspan(res.j_ci[0], res.j_ci[1], color="r", alpha=0.15)
        ax.errorbar(dep.bin_centres, j, yerr=np.nan_to_num(e), fmt="o-", ms=4, capsize=2)
        ax.set_xlabel(units.get(dep.variable, dep.variable))
        ax.set_title(f"χ² p = {_fmt(dep.constancy.p_value, 2)}", fontsize=9)
    np.atleast_1d(axes)[0].set_ylabel("J in the bin")
    figs["dependence"] = _png(fig)
    return figs


def campaign_figure(camp: CampaignClosure, parameter: str, log_x: bool | None = None,
                    symbol: str = "J") -> str:
    """The fitted slope (``symbol``: J, or η of the plug form) against ``parameter`` with
    the pooled 95 % intervals, base64 PNG."""
    rows = camp.table(parameter)
    fig, ax = plt.subplots(figsize=(7, 4))
    if rows:
        try:
            x = np.array([float(r[0]) for r in rows])
            labels = None
        except (TypeError, ValueError):      # a categorical parameter (e.g. the preparation)
            labels = [str(r[0]) for r in rows]
            x = np.arange(len(rows), dtype=float)
        j = np.array([r[1] for r in rows])
        lo = np.array([r[2] for r in rows])
        hi = np.array([r[3] for r in rows])
        ax.errorbar(x, j, yerr=[np.nan_to_num(j - lo), np.nan_to_num(hi - j)], fmt="o",
                    capsize=3)
        if labels is not None:
            ax.set_xticks(x, labels)
            ax.set_xlim(-0.5, len(rows) - 0.5)
        else:
            if log_x is None:
                log_x = bool(np.all(x > 0) and x.max() / x.min() >= 5)
            if log_x:
                ax.set_xscale("log")
    ax.axhline(0, color="0.6", lw=0.8)
    ax.set_xlabel(parameter)
    ax.set_ylabel(f"{symbol} (release phases, pooled runs)")
    ax.set_title(f"{symbol} against {parameter}")
    return _png(fig)


# ---------------------------------------------------------------------------- pages
# which releases a page fits when not all of them (ReleaseSettings.rests), said after the form
RESTS_TEXT = {"all": "",
              "plug": " Releases fitted: the one from the plugged rest of each run.",
              "arch": " Releases fitted: those from an arch-blocked rest "
                      "(protocol.releases > 1)."}


def _verdict(res: SlabClosureResult, stab: SlabStability | None) -> str:
    lines = []
    half = 0.5 * (res.j_ci[1] - res.j_ci[0])
    ident = res.j_ci[0] > 0 and half <= 0.25 * abs(res.j_closure)
    sym = FORM_SYMBOL[res.settings.form]
    lines.append(f'<p class="{"ok" if ident else "warn"}">{sym} = {_fmt(res.j_closure)} '
                 f'(95 % {_ci(res.j_ci)}, half-width {_fmt(100 * half / abs(res.j_closure), 3)}'
                 f' % of {sym}): {"identified" if ident else "not identified"} by the interval '
                 f'criterion (excludes zero, half-width ≤ 25 %).</p>')
    if math.isfinite(res.runs_test.p_value):
        ok = res.runs_test.p_value > 0.05
        word = "consistent" if ok else "inconsistent"
        lines.append(f'<p class="{"ok" if ok else "warn"}">Runs {word}'
                     f': χ² = {_fmt(res.runs_test.statistic, 3)} for {res.runs_test.dof} dof, '
                     f'p = {_fmt(res.runs_test.p_value, 2)}.</p>')
    if math.isfinite(res.runs_anova.p_value):
        ok = res.runs_anova.p_value > 0.05
        lines.append(f'<p class="{"ok" if ok else "warn"}">Runs '
                     f'{"within" if ok else "beyond"} their own events\' spread: one-way ANOVA '
                     f'F = {_fmt(res.runs_anova.statistic, 3)} for {res.runs_anova.dof} dof, '
                     f'p = {_fmt(res.runs_anova.p_value, 2)}.</p>')
    worst = min(res.dependence, key=lambda d: d.constancy.p_value
                if math.isfinite(d.constancy.p_value) else 1.0)
    if math.isfinite(worst.constancy.p_value) and worst.constancy.p_value < 0.01:
        lines.append(f'<p class="warn">{sym} depends on the {worst.variable} (χ² p = '
                     f'{_fmt(worst.constancy.p_value, 2)}, change across the bins '
                     f'{_fmt(100 * worst.relative_change, 2)} % of {sym}): the linear form has '
                     f'the wrong shape here; see the monotone fit and the held-out R².</p>')
    else:
        lines.append(f'<p class="ok">No significant dependence of {sym} on the drive, the '
                     'velocity, the deficit or the phase progress (all χ² p ≥ 0.01).</p>')
    if math.isfinite(res.r2_cv_isotonic) and math.isfinite(res.r2_cv_linear):
        better = res.r2_cv_isotonic > res.r2_cv_linear + 0.02
        lines.append(f'<p class="{"warn" if better else "ok"}">Held-out R²: linear '
                     f'{_fmt(res.r2_cv_linear, 3)}, monotone {_fmt(res.r2_cv_isotonic, 3)} — '
                     + ("the monotone form predicts held-out events better" if better
                        else "the linear form suffices") + ".</p>")
    if stab is not None:
        moved = [r.change for r in stab.rows if not r.within_interval]
        lines.append(f'<p class="{"warn" if moved else "ok"}">Stability: '
                     + ("J moves by more than its interval under " + ", ".join(moved)
                        if moved else "J moves by less than its interval under every change")
                     + ".</p>")
    return "\n".join(lines)


def _summary_rows(res: SlabClosureResult):
    return [("J (smoothing bias removed)", _fmt(res.j_closure)),
            ("J at the analysis window", _fmt(res.j_uncorrected)),
            ("standard error (events)", _fmt(res.j_se, 3)),
            (f"{int(100 * res.confidence)} % interval ({res.interval})", _ci(res.j_ci)),
            ("percentile interval", _ci(res.j_ci_percentile)),
            ("smoothing bias removed", _fmt(res.smoothing_bias, 3)),
            ("R² linear / monotone (release phases)",
             f"{_fmt(res.r2, 4)} / {_fmt(res.r2_isotonic, 4)}"),
            ("held-out R² linear / monotone",
             f"{_fmt(res.r2_cv_linear, 4)} / {_fmt(res.r2_cv_isotonic, 4)}"),
            ("runs / release events / phases / samples",
             f"{res.n_runs} / {res.n_events} / {res.n_phases} / {res.n_samples}"),
            ("resampled unit", res.cluster_unit),
            ("moving stretches skipped (no rest before them)", str(res.cycles_without_rest)),
            ("phase ends", ", ".join(f"{k}: {v}" for k, v in
                                     sorted(res.phase_end_counts.items())))]


def _group_rows(groups, form: str = "closure"):
    """Table rows of per-run or per-event estimates; the plug form has no deficit."""
    return [(html.escape(g.label), _fmt(g.j_closure), _fmt(g.j_se, 3),
             _ci((g.j_closure - 1.96 * g.j_se, g.j_closure + 1.96 * g.j_se)),
             _fmt(g.mean_drive_m_s2, 3), _fmt(1e3 * g.mean_velocity_m_s, 3),
             _fmt(1e3 * g.mean_deficit, 3) if form == "closure" else "—",
             str(g.n_clusters), str(g.n_samples))
            for g in groups]


def _group_header(form: str = "closure") -> tuple:
    return ("group", FORM_SYMBOL[form], "SE", "≈95 %",
            "g_eff [m/s²]" if form == "closure" else "ḡ_eff − ḡ_eff,ref [m/s²]", "v [mm/s]",
            "c_max − c [1e-3]", "clusters", "samples")


def write_closure_report(runs, out: str | os.PathLike,
                         settings: ReleaseSettings = ReleaseSettings(), *,
                         title: str = "J from release phases",
                         stability: bool = True, contrast: bool = True) -> Path:
    """Write the HTML page for one run or several pooled (module docstring).

    Parameters
    ----------
    runs : Slabs, path, or a sequence of them
        Run directories holding ``slabs.npz`` (or the files, or Slabs objects).
    out : path
        The HTML file to write.
    stability, contrast : bool
        Include the stability table; put the phase-blind regression beside the fit.

    Returns
    -------
    Path of the page written.
    """
    form = settings.form
    res = slab_closure(runs, settings)
    stab = slab_stability(runs, settings, baseline=res) if stability else None
    pooled = pooled_slab_regression(runs, settings) if contrast else None
    figs = closure_figures(res, pooled)
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
             f"</title><style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>",
             '<p class="note">Closure (SPEC §4.10): a ≡ dv/dt = '
             'J (c_max − c)(g − ∂p/∂z/(ρc)), '
             'z down. Lagrangian slabs: a is the slab\'s material acceleration, c_max − c = '
             'c_ref (1 − H_ref/H) from the spacing of its neighbours\' centroids, the drive from '
             'the exact air force. Fitted only on release phases (validation/closure.py '
             'explains each cut).</p>',
             '<section id="verdict"><h2>Verdict</h2>', _verdict(res, stab), "</section>",
             '<section id="summary"><h2>Fit</h2>', _table(_summary_rows(res),
                                                         ("quantity", "value")),
             _img(figs["scatter"], "a against X on the release phases"), "</section>"]
    if pooled is not None:
        inside = pooled.j_ci[0] <= res.j_closure <= pooled.j_ci[1]
        parts.append(f'<p class="note">Phase-blind regression on the same slabs (every moving '
                     f'sample): J = {_fmt(pooled.j_closure)} {_ci(pooled.j_ci)}, R² = '
                     f'{_fmt(pooled.r2, 3)} over {pooled.n_samples} samples'
                     f'{"" if inside else " — its interval excludes the release-phase J"}.'
                     f'</p>')
    parts += ['<section id="groups"><h2>J per cycle and per run</h2>',
              _img(figs["per_group"], "J per release event and per run"),
              "<h3>Consistency</h3>",
              _table([("runs", _fmt(res.runs_test.statistic, 4), str(res.runs_test.dof),
                       _fmt(res.runs_test.p_value, 3)),
                      ("release events", _fmt(res.events_test.statistic, 4),
                       str(res.events_test.dof), _fmt(res.events_test.p_value, 3)),
                      ("runs against their events' spread (one-way ANOVA: F)",
                       _fmt(res.runs_anova.statistic, 4), str(res.runs_anova.dof),
                       _fmt(res.runs_anova.p_value, 3))],
                     ("groups", "χ² (or F)", "dof", "p")),
              "<h3>Per run</h3>", _table(_group_rows(res.per_run, form), _group_header(form)),
              "<h3>Per release event</h3>", _table(_group_rows(res.per_event, form),
                                                   _group_header(form)),
              "</section>"]
    if stab is not None:
        rows = [(html.escape(r.change), _fmt(r.j_closure), _ci(r.j_ci), _fmt(r.shift, 3),
                 '<span class="ok">yes</span>' if r.within_interval else
                 '<span class="warn">no</span>', str(r.n_events), html.escape(r.error))
                for r in stab.rows]
        parts += ['<section id="stability"><h2>Stability</h2>',
                  f'<p class="note">Baseline J = {_fmt(stab.baseline_j)} {_ci(stab.baseline_ci)}'
                  f'; "within" = moves J by less than the baseline interval\'s half-width. '
                  f'Halves: χ² = {_fmt(stab.halves_test.statistic, 3)}, p = '
                  f'{_fmt(stab.halves_test.p_value, 3)}.</p>',
                  _table(rows, ("change", "J", "95 %", "shift", "within", "events",
                                "error")), "</section>"]
    dep_rows = [(d.variable, _fmt(d.constancy.statistic, 4), str(d.constancy.dof),
                 _fmt(d.constancy.p_value, 3), _fmt(d.slope_per_unit, 3),
                 _fmt(d.slope_se, 3), _fmt(100 * d.relative_change, 3))
                for d in res.dependence]
    parts += ['<section id="form"><h2>Does J depend on the drive, the velocity or the phase?'
              '</h2>', _img(figs["dependence"], "J in bins of each variable"),
              _table(dep_rows, ("variable", "χ² (constancy)", "dof", "p", "slope dJ/dx",
                                "slope SE", "change across bins [% of J]")),
              "</section>",
              '<section id="settings"><h2>Settings and sources</h2>',
              _table([(html.escape(k), html.escape(str(v)))
                      for k, v in res.settings.__dict__.items()], ("setting", "value")),
              "<ul>" + "".join(f"<li>{html.escape(str(r) or '(in memory)')}</li>"
                               for r in (res.samples.runs if res.samples else ())) + "</ul>",
              "</section></body></html>"]
    return atomic_write_text(Path(out), "\n".join(parts))


def locality_figure(profile: LocalityProfile) -> str:
    """J of each group and the held-out R² against the deficit length ℓ, base64 PNG."""
    rows = profile.rows
    ell = np.array([r.deficit_length_m for r in rows])
    # ℓ = 0 (the local closure) drawn at a tenth of the smallest positive ℓ
    pos = ell[ell > 0]
    x = np.where(ell > 0, ell, (pos.min() / 10 if pos.size else 1e-4)) * 1e3
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for g in range(len(rows[0].groups)):
        j = np.array([r.groups[g].j_closure for r in rows])
        lo = np.array([r.groups[g].j_ci[0] for r in rows])
        hi = np.array([r.groups[g].j_ci[1] for r in rows])
        ax.errorbar(x * (1 + 0.04 * g), j, yerr=[np.nan_to_num(j - lo), np.nan_to_num(hi - j)],
                    fmt="o-", capsize=3, label=rows[0].groups[g].label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("deficit length ℓ [mm] (leftmost: ℓ = 0, local)")
    ax.set_ylabel("J")
    ax.legend()
    ax.set_title("J per group against ℓ")
    ax2.plot(x, [r.r2_cv for r in rows], "o-", label="held-out R²")
    ax2.plot(x, [r.r2 for r in rows], "s--", label="R²")
    ax2.set_xscale("log")
    ax2.set_xlabel("deficit length ℓ [mm]")
    ax2.set_ylabel("R² (all groups pooled)")
    ax2.legend()
    ax2.set_title("Which ℓ predicts the releases")
    fig.tight_layout()
    return _png(fig)


def _locality_section(profile: LocalityProfile, label: str) -> list:
    best = profile.best_fit
    local = next((r for r in profile.rows if r.deficit_length_m == 0.0), profile.rows[0])
    rows = []
    for r in profile.rows:
        rows.append([_fmt(1e3 * r.deficit_length_m, 3)]
                    + [f"{_fmt(g.j_closure)} {_ci(g.j_ci)}" for g in r.groups]
                    + [_fmt(r.across_groups.p_value, 3), _fmt(r.r2, 3), _fmt(r.r2_cv, 3)])
    agree = best.across_groups.p_value > 0.05
    verdict = (f'<p class="{"ok" if agree else "warn"}">Best held-out R² at ℓ = '
               f'{_fmt(1e3 * best.deficit_length_m, 3)} mm ({_fmt(best.r2_cv, 3)}, against '
               f'{_fmt(local.r2_cv, 3)} for the local closure); there the groups\' J '
               + ("agree" if agree else "still disagree")
               + f' (χ² p = {_fmt(best.across_groups.p_value, 3)}); at ℓ = 0 p = '
               f'{_fmt(local.across_groups.p_value, 3)}.</p>')
    return [f'<section id="locality"><h2>Locality: J against the deficit length, by '
            f'{html.escape(label)}</h2>',
            '<p class="note">Each slab\'s deficit replaced by its exp(−|Δz|/ℓ) average over '
            'the slabs around it (validation/closure.py, "Locality"). A local closure gives '
            'one J for every group at ℓ = 0; a non-local one, at its own ℓ, where the '
            'held-out R² is also largest.</p>', verdict,
            _img(locality_figure(profile), "J against the deficit length"),
            _table(rows, ("ℓ [mm]", *(g.label for g in best.groups),
                          "groups χ² p", "R²", "held-out R²")), "</section>"]


def _point_label(point) -> str:
    return ", ".join(f"{k.split('.')[-1]}={_fmt(v)}" for k, v in point.parameters.items())


# Where a power law in a parameter is extrapolated to: the paper's glass beads.
EXTRAPOLATE = {"material.youngs_modulus_pa": (6.0e10, "glass, E ≈ 6e10 Pa")}
PAPER_J = 450.0
LOCALITY_PARAMETER = "geometry.section_length_m"


def write_campaign_report(points, out: str | os.PathLike,
                          settings: ReleaseSettings = ReleaseSettings(), *,
                          parameters=None, title: str | None = None,
                          stability: bool = True) -> Path:
    """Write the campaign page: J (or the plug form's η, ``settings.form``) against each
    swept parameter with intervals (in a star
    design, along each parameter with the others at their base value), a power law in the
    Young's modulus extrapolated to glass, the locality profile when the section length is
    swept, each point's stability table and the per-run table.

    Parameters
    ----------
    points : iterable of (mapping, sequence of run dirs)
        Parameter values of each point (e.g. ``{"youngs_modulus_pa": 1e7}``) and its runs.
    parameters : sequence of str, optional
        Parameters to plot J against (default: every parameter that takes ≥ 2 values).
    stability : bool
        Compute each point's stability (stride ×2, slab width ×2, halves of its runs).
    """
    points = [(dict(p), list(r)) for p, r in points]
    sym = FORM_SYMBOL[settings.form]
    title = title or f"{sym} across a campaign"
    camp = campaign_closure(points, settings, stability=stability)
    names = []
    for p in camp.points:
        names += [k for k in p.parameters if k not in names]
    if parameters is None:
        parameters = [k for k in names
                      if len({repr(p.parameters.get(k)) for p in camp.points
                              if k in p.parameters}) >= 2]
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
             f"</title><style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>",
             f'<p>Form fitted: <b>{html.escape(FORM_EQUATION[settings.form])}</b>'
             + (' (the plug form: the column answers as one body to the change of the air '
                'force since its rest; validation/closure.py, "The plug form").'
                if settings.form == "plug" else " (the paper's local closure).")
             + RESTS_TEXT[settings.rests] + '</p>',
             '<p class="note">Each point pools the release phases of its runs '
             '(validation/closure.py); intervals resample whole release events (whole runs, '
             'when each holds several). Along each parameter the other parameters are held at '
             'their base value (the most common one).</p>']
    for name in parameters:
        parts += [f'<section id="sweep-{html.escape(name)}"><h2>{sym} against '
                  f'{html.escape(name)}</h2>',
                  _img(campaign_figure(camp, name, symbol=sym), f"{sym} against {name}")]
        if name in EXTRAPOLATE:
            law = camp.power_law(name, EXTRAPOLATE[name][0])
            if law is not None:
                parts.append(f'<p>{sym} ∝ x^β with β = {_fmt(law.exponent, 3)} ± '
                             f'{_fmt(law.exponent_se, 2)} ({law.n_points} points, weighted '
                             f'least squares of ln {sym} on ln x); at x = '
                             f'{_fmt(law.x_target)} ({html.escape(EXTRAPOLATE[name][1])}): '
                             f'{sym} ≈ {_fmt(law.j_target, 3)} {_ci(law.j_target_ci)}'
                             + (f"; the paper's J is {_fmt(PAPER_J)}" if sym == "J" else "")
                             + '.</p>')
        parts.append("</section>")
    if LOCALITY_PARAMETER in parameters and settings.form == "closure":
        others = [k for k in names if k != LOCALITY_PARAMETER]
        by_rest = {}
        for p, (params, runs) in zip(camp.points, points):
            if p.result is None or LOCALITY_PARAMETER not in params:
                continue
            key = tuple(repr(params.get(k)) for k in others)
            by_rest.setdefault(key, []).append((float(params[LOCALITY_PARAMETER]), runs))
        for groups in by_rest.values():
            if len(groups) >= 2:
                prof = locality_profile([(f"{_fmt(1e3 * length, 3)} mm", runs)
                                         for length, runs in sorted(groups,
                                                                    key=lambda g: g[0])],
                                        settings=settings)
                parts += _locality_section(prof, "section length")
    rows = []
    for p in camp.points:
        r = p.result
        half = 50 * (r.j_ci[1] - r.j_ci[0]) / abs(r.j_closure) if r else math.nan
        rows.append([_fmt(p.parameters[k]) if k in p.parameters else "—" for k in names] +
                    ([_fmt(r.j_closure), _ci(r.j_ci), _fmt(half, 3), _fmt(r.r2, 3),
                      _fmt(r.r2_isotonic, 3), str(r.n_runs), str(r.n_events),
                      _fmt(r.runs_test.p_value, 3), _fmt(r.runs_anova.p_value, 3),
                      ("—" if p.stability is None else
                       '<span class="ok">yes</span>' if p.stability.stable else
                       '<span class="warn">no</span>'), ""]
                     if r else ["—"] * 10 + [html.escape(p.error)]))
    parts += ['<section id="points"><h2>Points</h2>',
              _table(rows, (*names, sym, "95 %", "half-width [%]", "R²", "R² monotone",
                            "runs", "events", "runs χ² p", "runs F p", "stable", "error"),
                     left=len(names)),
              "</section>"]
    if stability:
        srows = []
        for p in camp.points:
            if p.stability is None:
                continue
            label = _point_label(p)
            for s in p.stability.rows:
                srows.append((html.escape(label), html.escape(s.change), _fmt(s.j_closure),
                              _ci(s.j_ci), _fmt(s.shift, 3),
                              '<span class="ok">yes</span>' if s.within_interval else
                              '<span class="warn">no</span>', html.escape(s.error)))
            srows.append((html.escape(label), "halves χ² p",
                          _fmt(p.stability.halves_test.p_value, 3), "", "", "", ""))
        parts += ['<section id="stability"><h2>Stability of each point</h2>',
                  f'<p class="note">"within" = moves {sym} by less than the point\'s '
                  'interval half-width.</p>',
                  _table(srows, ("point", "change", sym, "95 %", "shift", "within", "error"),
                         left=2), "</section>"]
    prows = []
    for p in camp.points:
        if p.result is None:
            continue
        label = _point_label(p)
        for g in p.result.per_run:
            prows.append((html.escape(label), *_group_rows([g], settings.form)[0]))
    parts += ['<section id="runs"><h2>Per run</h2>',
              _table(prows, ("point", *_group_header(settings.form)), left=2),
              "</section></body></html>"]
    return atomic_write_text(Path(out), "\n".join(parts))
