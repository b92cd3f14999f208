"""A tiny real forced section (LIGGGHTS + air through the cone): the outlet's injections stop
the flow and its suctions restart it, cycle after cycle (SPEC §2's forced intermittency)."""
import math

import numpy as np
import pytest

from validation.closure import resample_uniform
from validation.cycles import cycle_rule, forced_cycle_table, forcing_period_s
from continuum.fields import load_fields
from validation.fronts import detect_fronts
from validation.slabs import load_slabs

PERIOD_S = 0.02
FORCED = {
    # a cohesive bed (sjkr 4e3 J/m³ at E = 1e6 Pa) that the injection can hold and the suction
    # release; without cohesion the held column keeps creeping at a few mm/s
    "material": {"youngs_modulus_pa": 1.0e6, "wall_youngs_modulus_pa": 1.0e6,
                 "cohesion_bead_j_m3": 4e3, "cohesion_wall_j_m3": 4e3},
    "geometry": {"section_length_m": 4e-3, "aperture_m": 1.5e-3, "headroom_m": 2e-3},
    "protocol": {"fill_fraction": 0.3, "flow_s": 2.5 * PERIOD_S, "static_s": 1e-3},
    "output": {"snapshot_interval_s": 0.0},
    # suction (−15 Pa) first, then injection (+75 Pa: the gradient over the 5.3 mm column
    # nearly carries the beads' weight), every 20 ms
    "air": {"sample_interval_s": 2e-5, "column_bottom": "aperture", "outlet_forcing": "square",
            "outlet_amplitude_pa": 45.0, "outlet_offset_pa": 30.0, "outlet_period_s": PERIOD_S,
            "outlet_duty": 0.5, "outlet_phase": 0.5},
}


@pytest.mark.engine
def test_forced_section_stops_and_restarts(tmp_path):
    from validation.sections import config_from_mapping, run_section
    run = tmp_path / "run"
    run_section(config_from_mapping(FORCED), run, cache_dir=tmp_path / "cache")
    fields = load_fields(run)
    fields = resample_uniform(fields)
    cycles = forced_cycle_table(fields, detect_fronts(fields, cycle_rule(fields.summary)))
    # two releases by suction, each ended by the injection that follows it
    stopped = [c for c in cycles if math.isfinite(c.blockage_m_s)]
    assert len(stopped) >= 2, [c.to_mapping() for c in cycles]
    # the section answers at the forcing's period, and flows for part of it: at most the
    # suction half plus the time the injection takes to stop it
    assert cycles[1].start_s - cycles[0].start_s == pytest.approx(PERIOD_S, rel=0.15)
    assert forcing_period_s(fields.summary) == PERIOD_S
    for c in stopped[:2]:
        assert 0.15 * PERIOD_S < np.median(c.flow_time_s) < 0.9 * PERIOD_S
    # the slabs record the imposed outlet pressure and the beads they kept
    slabs = load_slabs(run)
    p0 = slabs.p0_pa
    assert set(np.round(slabs.outlet_pressure_pa - p0, 6)) == {0.0, -15.0, 75.0}
    assert np.all(slabs.count[:, 1] == slabs.count[0, 1])      # a slab high in the tube
    _check_twin(run)


def _check_twin(run):
    """The section's continuum twin (validation/twin.py) on the real run: the forcing and the
    outlet mirrored, cycles read like the DEM's, the flow rate of the right size."""
    from validation.twin import compare_twin
    cmp_ = compare_twin(run, variants=False)
    p = cmp_.twin.setup.params
    for key in ("outlet_forcing", "outlet_amplitude_pa", "outlet_offset_pa", "outlet_period_s",
                "outlet_duty", "outlet_phase"):
        assert getattr(p, key) == FORCED["air"][key], key
    assert p.outlet_aperture_m == FORCED["geometry"]["aperture_m"]
    assert p.tube_length_m == pytest.approx(FORCED["geometry"]["section_length_m"])
    assert len(cmp_.twin.cycles) >= 2 and len(cmp_.dem_cycles) >= 2
    matched = [t for _, t in cmp_.pairs() if t is not None]
    assert len(matched) >= 2
    q = next(a for a in cmp_.attribution if a["key"] == "q_mean_m_s")
    assert 0.5 < q["twin"] / q["dem"] < 2.0, q
