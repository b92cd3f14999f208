"""The dense preparation on the real engine (dem/config.py, "Preparation"): a tiny section
packed at reduced friction, its friction restored, at rest, at the experiment's packing."""
import csv

import numpy as np
import pytest

from dem.config import config_from_mapping
from dem.deck import build_deck
from dem.launcher import launch_section

pytestmark = [pytest.mark.engine, pytest.mark.slow]


def test_dense_preparation_packs_at_the_experiments_fraction_at_rest(tmp_path):
    """3 mm section at E = 1e6 Pa (as tests/dem/test_dem_section.py). Packed, it is in the
    experiment's 0.61 ± 0.01, its bulk meets the settle criterion again after the friction is
    back, and the friction is back: sliding the tube wall up mobilises μ_w = 0.4 and takes the
    base load well below the weight, which the packing friction (0.07 at the wall) could not."""
    cfg = config_from_mapping({
        "material": {"youngs_modulus_pa": 1e6, "wall_youngs_modulus_pa": 1e6},
        "geometry": {"section_length_m": 3e-3, "headroom_m": 2e-3},
        "protocol": {"preparation": "dense", "flow_s": 0.0, "static_s": 4e-3, "wall_shear_m_s": 1e-3},
        "output": {"snapshot_interval_s": 0.0}}, load_extensions=False)
    s = launch_section(cfg, tmp_path, use_cache=False)
    st = s["settled"]
    assert 0.60 <= st["packing_fraction"] <= 0.62, st["packing_fraction"]
    assert st["n_beads"] == s["n_beads_requested"]
    deck = build_deck(cfg)
    # at rest twice: at the packing friction, then with the material's (≥ one more check)
    assert s["settle_first_bulk_vrms_m_s"] < cfg.protocol.settle_velocity_m_s
    assert s["settle_finish_steps"] >= deck.settle_chunk_steps
    assert s["settle_steps"] == s["settle_first_steps"] + s["settle_finish_steps"]
    assert s["settled_bulk_vrms_m_s"] < cfg.protocol.settle_velocity_m_s
    assert s["settled_z_max_m"] < deck.settle_ceiling_m
    # friction restored: before sliding the base carries ≈ the weight, after it far less
    loads = np.array([float(r["base_load_n"]) for r in csv.DictReader(open(tmp_path / "outlet_flow.csv"))])
    assert loads[0] > 0.9 * st["bed_weight_n"], loads[0] / st["bed_weight_n"]
    # Janssen fully mobilised over H ≈ 2.9 mm with K_J ≈ 0.6: 0.64 at μ_w = 0.4, 0.9 at 0.07
    assert st["apparent_mass_ratio"] < 0.75, st["apparent_mass_ratio"]
