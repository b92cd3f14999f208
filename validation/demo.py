"""``granpipe demo``: a small coupled section end to end, then its report (SPEC §6, §7).

Pipeline: settle a short section of the 3 mm tube (or reuse the cached packing of the same
config), keep it plugged for ``static_s`` (the static packing c_max and the noise floor are
measured there), open the outlet, run with the 1D compressible Darcy air coupled to every
bead every step (coupling/), then extract the fronts and J (validation/fronts.py,
closure.py), run the continuum bubble model with the DEM's J, c_max and K
(continuum_fit.py), and write the HTML + Markdown report in the run directory.

Built-in default (chosen to finish well inside 10 minutes on 2 cores, cold cache): an 8 mm
section (≈ 13k beads) with a 30° cone of aperture 1.5 mm; beads softened to E = 1e6 Pa
(dt ≈ 4 µs; wave speeds scale as √E, so skeleton fronts are ≈ 3× slower than at E = 1e7 and
are resolved by 20 µs samples), settled to rest. Protocol: plugged 2 ms, open for 20 ms (the
decompaction front, then the grains accelerating — the phase the J closure describes), then
an arch closes the aperture (dem/deck.py: the beads in it are arrested) for 25 ms: the
blockage front. The air has the real Carman–Kozeny permeability (``permeability_scale`` 1).

Why the real permeability and not K/100 (SPEC §7's air-controlled regime): measured on this
section, at K/100 the air cannot enter fast enough for the column to follow the outlet — the
column slides down at an air-limited ≈ 3.5 mm/s while the outlet empties the cone
(q ≈ 9 mm/s), so 15 ms after an arch closes the aperture the column is still sliding into the
emptied cone and no blockage front reaches the tube bins. At the real K the column follows the
outlet and the arch sends a blockage front up within ≈ 1 ms; the price is the regime number
L·v_sound/D ≈ 0.2 (the air drains across the section during a front's transit), so the fronts
run at the grain skeleton's speed and the report says so.

What it shows (measured 2026-12-14/15, deck version 6): decompaction front 1.46 m/s
[1.16, 2.67] (the skeleton speed at E = 1e6: SPEC §7's 5.4 m/s at E = 1e7 × √0.1 = 1.7 m/s);
blockage front 6.0 m/s [5.4, 6.6], faster than the mass-balance shock v⁺c⁺/(c_max − c⁺) =
3.8 m/s [3.2, 4.6] (an elastic wave runs ahead of the compaction in a soft skeleton); J from
the accelerating phase ≈ 24 [5, 45] with R² ≈ 0.04 (bin-scale acceleration noise dominates
the variance; the interval, not R², is what bounds J).
"""
from __future__ import annotations

import copy
import sys
import time
from pathlib import Path

__all__ = ["DEMO_CONFIG", "demo_config", "run_demo"]

DEMO_CONFIG = {
    "material": {"youngs_modulus_pa": 1.0e6, "wall_youngs_modulus_pa": 1.0e6},
    "geometry": {"section_length_m": 8e-3, "aperture_m": 1.5e-3, "headroom_m": 2e-3},
    # Settled to rest like the verify beds (bulk rms < 0.4 mm/s, coupling/verify.py): at the
    # dem default (2 mm/s bulk, 20 mm/s top layer) the top layer still rattles when the outlet
    # opens, and its creep swamps the decompaction front (measured: 1.3 m/s instead of 17.4 m/s
    # at L·v_sound/D ≈ 17, SPEC §7's air-controlled ≈ 16 m/s).
    "protocol": {"fill_fraction": 0.3, "flow_s": 0.02, "blocked_s": 0.025, "static_s": 2e-3,
                 "settle_velocity_m_s": 4e-4},
    "output": {"snapshot_interval_s": 0.0},
    "air": {"sample_interval_s": 2e-5, "permeability_scale": 1.0},
}


def demo_config(flow_s: float | None = None, permeability_scale: float | None = None):
    """The demo's SectionConfig (validated by dem/config.py and coupling/params.py)."""
    from .sections import config_from_mapping
    mapping = copy.deepcopy(DEMO_CONFIG)
    if flow_s is not None:
        mapping["protocol"]["flow_s"] = float(flow_s)
    if permeability_scale is not None:
        mapping["air"]["permeability_scale"] = float(permeability_scale)
    return config_from_mapping(mapping)


def _printer(stream=sys.stderr, every_s: float = 2.0):
    last = [0.0, None]

    def show(rec):
        now = time.perf_counter()
        if rec.get("stage") == last[1] and now - last[0] < every_s:
            return
        last[0], last[1] = now, rec.get("stage")
        total = rec.get("total_steps") or 0
        done = rec.get("done_steps", 0)
        eta = rec.get("eta_s", float("nan"))
        if total and done <= total:
            pct = f"{100.0 * done / total:5.1f} %"
        else:
            # settling runs past its minimum time until the bed is at rest: no fraction or ETA
            pct, eta = "  …   ", float("nan")
        stream.write(f"[demo] {rec.get('stage', '?'):>7} {pct}  t_sim = "
                     f"{rec.get('time_s', 0.0) * 1e3:7.2f} ms  "
                     f"{rec.get('particle_steps_per_s', float('nan')):9.3g} particle-steps/s"
                     + (f"  ETA {eta:5.0f} s" if eta == eta else "") + "\n")
        stream.flush()
    return show


def run_demo(out_dir="runs/demo", use_cache: bool = True, flow_s: float | None = None,
             permeability_scale: float | None = None, cache_dir=None) -> Path:
    """Run the demo section and write its report; returns the HTML path.

    Raises
    ------
    dem.worker.EngineError
        If LIGGGHTS fails (the message carries the log tail).
    """
    from .sections import run_section
    from .report import write_report
    cfg = demo_config(flow_s, permeability_scale)
    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    print(f"[demo] coupled section run in {out_dir} (settle or cached packing → plugged → "
          f"open → flow → arch closes → blocked)", file=sys.stderr, flush=True)
    run_section(cfg, out_dir, cache_dir=cache_dir, use_cache=use_cache, progress=_printer())
    print(f"[demo] DEM + air done in {time.perf_counter() - t0:.0f} s; analysing",
          file=sys.stderr, flush=True)
    html_path, md_path = write_report(out_dir, quiet=False,
                                      title=f"granpipe demo — {out_dir}")
    print(f"[demo] report written in {time.perf_counter() - t0:.0f} s total ({md_path.name} "
          f"beside it)", file=sys.stderr, flush=True)
    return html_path
