"""``granpipe demo``: a forced intermittent section end to end, then its report (SPEC §2, §6).

Pipeline: settle a short section of the 3 mm tube (or reuse the cached packing of the same
config), keep it plugged for ``static_s`` (the static packing c_max and the noise floor are
measured there), open the outlet, and run with the 1D compressible Darcy air coupled to every
bead every step and carried through the outlet cone to the aperture, where the outlet
pressure is forced: periodic injection and suction of air close to the constriction, the
paper's way of triggering intermittency. Then the report: spatio-temporal diagrams, fronts
and one row per stop/start cycle (validation/cycles.py), δp–δc loops, the J closure both from
bins and from Lagrangian slabs (validation/closure.py; ``closure.html`` beside the report),
and the continuum bubble model with the DEM's J.

Built-in default (≤ 10 minutes on 2 cores, cold cache): an 8 mm section (≈ 13k beads) with a
30° cone of aperture 1.5 mm; beads softened to E = 1e6 Pa (dt ≈ 4 µs) with a weak cohesion
(sjkr 4e3 J/m³, the humidity knob: dem/config.py) and the real Carman–Kozeny permeability.
The outlet pressure is a square wave of period 40 ms: −40 Pa (suction) for 20 ms, then
+120 Pa (injection) for 20 ms, five periods. Why these values: +120 Pa over the 9.3 mm air
column is a gradient that nearly carries the beads' weight, which stops the flow without
lifting the column; the cohesion is the weakest that holds the stopped column, and weak
enough that the suction restarts it (the README's table of forcings and cohesions). Each
suction then restarts the column, and the next injection stops it again.
"""
from __future__ import annotations

import copy
import sys
import time
from pathlib import Path

__all__ = ["DEMO_CONFIG", "demo_config", "run_demo"]

DEMO_CONFIG = {
    "material": {"youngs_modulus_pa": 1.0e6, "wall_youngs_modulus_pa": 1.0e6,
                 "cohesion_bead_j_m3": 4e3, "cohesion_wall_j_m3": 4e3},
    "geometry": {"section_length_m": 8e-3, "aperture_m": 1.5e-3, "headroom_m": 2e-3},
    # Settled to rest like the verify beds (bulk rms < 0.4 mm/s, validation/verify.py): at the
    # dem default (2 mm/s bulk, 20 mm/s top layer) the top layer still rattles when the outlet
    # opens, and its creep swamps the decompaction front.
    "protocol": {"fill_fraction": 0.3, "flow_s": 0.2, "static_s": 2e-3,
                 "settle_velocity_m_s": 4e-4},
    "output": {"snapshot_interval_s": 0.0},
    "air": {"sample_interval_s": 2e-5, "permeability_scale": 1.0, "column_bottom": "aperture",
            "outlet_forcing": "square", "outlet_amplitude_pa": 80.0, "outlet_offset_pa": 40.0,
            "outlet_period_s": 0.04, "outlet_duty": 0.5, "outlet_phase": 0.5},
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
    print(f"[demo] forced section run in {out_dir} (settle or cached packing → plugged → "
          f"open → outlet suction and injection every 40 ms)", file=sys.stderr, flush=True)
    run_section(cfg, out_dir, cache_dir=cache_dir, use_cache=use_cache, progress=_printer())
    print(f"[demo] DEM + air done in {time.perf_counter() - t0:.0f} s; analysing",
          file=sys.stderr, flush=True)
    html_path, md_path = write_report(out_dir, quiet=False,
                                      title=f"granpipe demo — {out_dir}")
    print(f"[demo] report written in {time.perf_counter() - t0:.0f} s total ({md_path.name} "
          f"beside it)", file=sys.stderr, flush=True)
    return html_path
