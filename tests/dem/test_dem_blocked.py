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


def test_releases_repeat_flow_and_blocked_in_the_deck():
    """protocol.releases = 3: flow → arch → blocked three times; each later arch has a region
    of its own and new groups (the reopening deleted the last ones: 3.8 has no `clear`)."""
    m = {**TINY, "protocol": {**TINY["protocol"], "releases": 3}}
    cfg = config_from_mapping(m)
    deck = build_deck(cfg)
    assert deck.releases == 3
    text = deck.text().splitlines()
    assert text.count(f"run {deck.flow_steps}") == 3 and text.count(f"run {deck.blocked_steps}") == 3
    assert text.count("group arch delete") == 2 and text.count("group mobile delete") == 2
    for k, zone in ((1, "arch_zone1"), (2, "arch_zone2")):
        assert any(c.startswith(f"region {zone} cylinder") for c in deck.close_for(k))
        assert f"group arch region {zone}" in deck.close_for(k)
    assert deck.close_for(0) == deck.close
    # the reopening comes after the blocked run it ends and before the next flow
    i = text.index("group arch delete")
    assert text[i - 3] == f"run {deck.blocked_steps}" and text[i + 2] == f"run {deck.flow_steps}"
    # the flow stages repeat: not the packing, nor a one-release config's identity
    assert cfg.packing_key() == config_from_mapping(TINY).packing_key()
    assert cfg.protocol.after_settle_s == pytest.approx(0.002 + 3 * (0.02 + 0.015))


@pytest.mark.parametrize("releases, blocked_s", [(0, 0.015), (2.5, 0.015), (True, 0.015),
                                                 (2, 0.0), (1001, 0.015)])
def test_bad_releases_are_refused(releases, blocked_s):
    from continuum.validate import ParameterError
    with pytest.raises(ParameterError, match="protocol.releases"):
        config_from_mapping({**TINY, "protocol": {**TINY["protocol"], "releases": releases,
                                                  "blocked_s": blocked_s}})


@pytest.mark.engine
@pytest.mark.slow
def test_released_arch_flows_again_and_the_next_one_stops_it(tmp_path):
    """Three releases: the outlet flows in every flow stage and is shut in every blocked one,
    and the slabs carry every opening, so the release estimator finds three cycles."""
    import pandas as pd

    from validation.closure import opening_cycle
    from validation.slabs import load_slabs

    flow_s, blocked_s = 0.015, 0.012
    m = {**TINY, "protocol": {**TINY["protocol"], "flow_s": flow_s, "blocked_s": blocked_s,
                              "releases": 3}}
    cfg = config_from_mapping(m)
    s = run_section(cfg, tmp_path / "run", cache_dir=tmp_path / "cache")
    opens, closes = np.array(s["outlet_open_times_s"]), np.array(s["outlet_close_times_s"])
    assert opens.size == closes.size == 3 and s["release"] == 2
    assert np.allclose(closes - opens, flow_s, atol=2 * s["dt_s"])
    assert np.allclose(opens[1:] - closes[:-1], blocked_s, atol=2 * s["dt_s"])
    out = pd.read_csv(tmp_path / "run" / "outlet_flow.csv")
    t, mass = out["time_s"].to_numpy(), out["mass_out_kg"].to_numpy()

    def mass_out(a, b):
        return float(np.interp(b, t, mass) - np.interp(a, t, mass))

    bead_kg = cfg.material.density_kg_m3 * cfg.material.mean_volume_m3
    for t0, t1 in zip(opens, closes):
        assert mass_out(t0, t1) > 10 * bead_kg                  # it flowed, every time
    for t1, t_next in zip(closes, list(opens[1:]) + [t[-1]]):
        assert mass_out(t_next - 0.5 * blocked_s, t_next) == 0.0   # shut, every time
    from continuum.fields import load_fields
    f_opens, f_closes = load_fields(tmp_path / "run").outlet_times_s()   # the diagrams' marks
    assert np.array_equal(f_opens, opens) and np.array_equal(f_closes, closes)
    slabs = load_slabs(tmp_path / "run")
    assert np.allclose(slabs.extra["outlet_open_times_s"], opens)
    cycles = opening_cycle(slabs, 5, 10)
    assert len(cycles) == 3
    assert np.allclose(slabs.time_s[[c[2] for c in cycles]], opens, atol=2e-4)
    # the run's own J (report, twin, demo) fits the two releases from an arch-blocked rest
    from validation.closure import run_release_settings
    settings, which = run_release_settings(slabs)
    assert settings.rests == "arch" and which == "the 2 arch-blocked releases"
    # the twin holds its outlet over the same arch stages: no grain leaves it there
    from validation.twin import compare_twin
    twin = compare_twin(tmp_path / "run", J=20.0, variants=False).twin
    held = np.array([(a, b) for a, b in twin.setup.params.outlet_held_s])
    assert held.shape == (3, 2)
    assert np.allclose(held[:, 0], closes - opens[0]) and np.isinf(held[-1, 1])
    assert np.allclose(held[:-1, 1], opens[1:] - opens[0])
    tq, q = twin.fields.probes["time_s"], twin.fields.probes["q_m_s"]
    for t1, t_next in zip(closes, opens[1:]):
        inside = (tq > t1 + 1e-3) & (tq < t_next)
        assert inside.any() and np.all(q[inside] == 0.0)
