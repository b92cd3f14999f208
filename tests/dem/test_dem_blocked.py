"""The blocked stage: an arch arrests the beads in the aperture and the flow stops from the
bottom up (dem/deck.py ``close``), with the fields and checkpoints that go with it."""
import json

import numpy as np
import pytest

from validation.sections import config_from_mapping
from dem.deck import build_deck
from validation.sections import run_section

TINY = {"material": {"diameters_m": [0.5e-3, 0.55e-3], "number_weights": [0.5, 0.5]},
        "geometry": {"section_length_m": 5e-3, "aperture_m": 2.6e-3},
        "time": {"rayleigh_fraction": 0.3},
        "protocol": {"settle_min_s": 0.005, "settle_velocity_m_s": 0.02, "static_s": 0.002,
                     "flow_s": 0.02, "blocked_s": 0.015},
        "output": {"snapshot_interval_s": 0.0},
        "air": {"bin_width_m": 0.6e-3, "sample_interval_s": 1e-4}}


def test_blocked_stage_is_in_the_deck_but_not_in_the_packing_key():
    cfg = config_from_mapping(TINY)
    deck = build_deck(cfg)
    assert deck.blocked_steps == round(0.015 / deck.dt_s)
    assert any(c.startswith("group arch region arch_zone") for c in deck.close)
    assert deck.close[-1] == "fix integr mobile nve/sphere"
    text = deck.text()
    assert text.index("fix integr mobile nve/sphere") > text.index(f"run {deck.flow_steps}")
    other = config_from_mapping({**TINY, "protocol": {**TINY["protocol"], "blocked_s": 0.0}})
    assert other.packing_key() == cfg.packing_key()
    assert build_deck(other).close and build_deck(other).blocked_steps == 0


def test_negative_blocked_time_is_refused():
    from continuum.validate import ParameterError
    with pytest.raises(ParameterError, match="protocol.blocked_s"):
        config_from_mapping({**TINY, "protocol": {**TINY["protocol"], "blocked_s": -1e-3}})


@pytest.mark.engine
@pytest.mark.slow
def test_arch_stops_the_flow_from_the_bottom_up(tmp_path):
    from continuum.fields import load_fields
    from validation.fronts import detect_fronts

    cfg = config_from_mapping(TINY)
    s = run_section(cfg, tmp_path / "run", cache_dir=tmp_path / "cache")
    assert s["arch_beads"] > 10
    assert s["outlet_close_time_s"] == pytest.approx(s["outlet_open_time_s"] + 0.02, abs=2 * s["dt_s"])
    f = load_fields(tmp_path / "run")
    t, v = f.time_s, f.grain_velocity_m_s
    assert float(f.outlet_close_time_s) == pytest.approx(s["outlet_close_time_s"])
    flowing = (t > s["outlet_open_time_s"] + 0.01) & (t < s["outlet_close_time_s"])
    late = t > s["outlet_close_time_s"] + 0.01
    # the bulk: packed bins below the free surface, whose top bin the recycled beads rain on
    packed = np.flatnonzero(f.particle_fraction[np.searchsorted(t, s["outlet_close_time_s"])] > 0.5)
    bulk = packed[1:]
    assert bulk.size >= 4
    v_flow = float(np.mean(v[flowing][:, bulk]))
    assert v_flow > 5e-3                                    # it did flow (mm/s … cm/s)
    # 10 ms after the arch closed the bulk is at rest to a few % of its flowing speed
    assert float(np.max(np.abs(np.mean(v[late][:, bulk], axis=0)))) < 0.05 * v_flow
    fronts = detect_fronts(f)
    block = fronts.primary("blockage")
    assert block is not None and block.velocity_m_s < 0     # the stop runs UP the column
    assert block.n_bins >= 5


def test_resume_in_the_blocked_stage_rebuilds_the_arch(tmp_path):
    """The command replay of a checkpoint in the blocked stage keeps the arch's beads out of
    the integrator (they stay where the uninterrupted run has them)."""
    from dem.checkpoint import resume_commands

    deck = build_deck(config_from_mapping(TINY))
    flow = resume_commands(deck, "flow", 10, [["fix air_force all couple/cfd/force/implicit"]])
    blocked = resume_commands(deck, "blocked", 10, [["fix air_force all couple/cfd/force/implicit"]])
    assert "fix integr mobile nve/sphere" not in flow
    assert blocked[-2:] == ["unfix integr", "fix integr mobile nve/sphere"]
    assert not any(c.startswith(("group ", "velocity ", "region arch")) for c in blocked)
    # fixes in the order the uninterrupted run created them: hooks' force fix before the cone wall
    assert blocked.index("fix air_force all couple/cfd/force/implicit") < \
        next(i for i, c in enumerate(blocked) if c.startswith("fix meshwall "))
