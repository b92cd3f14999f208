"""``granpipe demo``: a forced intermittent section end to end, then its report (SPEC §2, §6).

Pipeline: settle a short section of the 3 mm tube (or reuse the cached packing of the same
config), keep it plugged for ``static_s`` (the static packing c_max and the noise floor are
measured there), then release it several times (``protocol.releases``): each release is
20 ms of suction at the aperture, −40 Pa, after which the outlet is blocked, as by an arch at
the constriction, for 20 ms at p₀ while the column comes to rest on it. The 1D compressible
Darcy air is coupled to every bead every step and carried through the outlet cone to the
aperture, where the outlet pressure is forced (the paper's external trigger of
intermittency). Then the report: spatio-temporal diagrams, fronts and one row per stop/start
cycle (validation/cycles.py), δp–δc loops, the J closure from bins and from Lagrangian slabs
(validation/closure.py; ``closure.html`` beside the report), the continuum bubble model with
the DEM's J and the section's continuum twin.

The J it quotes is the campaign's (README, "Several releases per bed"): the release-phase fit
of the releases from the arch-blocked rests, five of them here (six releases; the campaign
has four per bed). The first release starts from the plugged, poured bed, which hangs on the
tube wall and follows another law; it is fitted beside them in the report.

Built-in default (≤ 10 minutes on 2 cores, cold cache): the base point of
examples/campaign_releases.toml — an 8 mm section (≈ 13k beads) with a 30° cone of aperture
1.5 mm, beads softened to E = 1e6 Pa, no cohesion, the real Carman–Kozeny permeability —
except its walls, softened to the beads' E (the campaign's are 1e7 Pa), which sets the time
step to the beads' (≈ 4 µs instead of 1.3 µs) and keeps the demo within its ten minutes.
"""
from __future__ import annotations

import copy
import sys
import time
from pathlib import Path

__all__ = ["DEMO_CONFIG", "demo_config", "run_demo"]

DEMO_CONFIG = {
    "material": {"youngs_modulus_pa": 1.0e6, "wall_youngs_modulus_pa": 1.0e6,
                 "cohesion_bead_j_m3": 0.0},
    "geometry": {"section_length_m": 8e-3, "aperture_m": 1.5e-3, "headroom_m": 2e-3},
    # Settled to rest like the verify beds (bulk rms < 0.4 mm/s, validation/verify.py): at the
    # dem default (2 mm/s bulk, 20 mm/s top layer) the top layer still rattles when the outlet
    # opens, and its creep swamps the decompaction front.
    "protocol": {"fill_fraction": 0.3, "settle_velocity_m_s": 4e-4, "static_s": 2e-3,
                 "flow_s": 0.02, "blocked_s": 0.02, "releases": 6},
    "output": {"snapshot_interval_s": 0.0},
    # −40 Pa while the outlet is open, p₀ while the arch holds: every release starts with
    # suction (period = flow_s + blocked_s)
    "air": {"sample_interval_s": 2e-5, "permeability_scale": 1.0, "column_bottom": "aperture",
            "outlet_forcing": "square", "outlet_amplitude_pa": 20.0, "outlet_offset_pa": -20.0,
            "outlet_period_s": 0.04, "outlet_duty": 0.5, "outlet_phase": 0.5},
}


def demo_config(releases: int | None = None, permeability_scale: float | None = None):
    """The demo's SectionConfig (validated by dem/config.py and coupling/params.py)."""
    from .sections import config_from_mapping
    mapping = copy.deepcopy(DEMO_CONFIG)
    if releases is not None:
        mapping["protocol"]["releases"] = releases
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


def run_demo(out_dir="runs/demo", use_cache: bool = True, releases: int | None = None,
             permeability_scale: float | None = None, cache_dir=None) -> Path:
    """Run the demo section and write its report; returns the HTML path.

    Raises
    ------
    dem.worker.EngineError
        If LIGGGHTS fails (the message carries the log tail).
    """
    from .sections import run_section
    from .report import write_report
    cfg = demo_config(releases, permeability_scale)
    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    n = cfg.protocol.releases
    print(f"[demo] forced section run in {out_dir} (settle or cached packing → plugged → "
          f"{n} release(s): 20 ms of suction, then 20 ms blocked at the outlet)",
          file=sys.stderr, flush=True)
    run_section(cfg, out_dir, cache_dir=cache_dir, use_cache=use_cache, progress=_printer())
    print(f"[demo] DEM + air done in {time.perf_counter() - t0:.0f} s; analysing",
          file=sys.stderr, flush=True)
    html_path, md_path = write_report(out_dir, quiet=False,
                                      title=f"granpipe demo — {out_dir}")
    print(f"[demo] report written in {time.perf_counter() - t0:.0f} s total ({md_path.name} "
          f"beside it)", file=sys.stderr, flush=True)
    key = next((line for line in md_path.read_text().splitlines()
                if line.startswith("- J = ")), None)
    if key:
        print(f"[demo] {key[2:]}", file=sys.stderr, flush=True)
    return html_path
