"""A tiny real coupled run (LIGGGHTS + air) through the whole validation pipeline."""
import json

import numpy as np
import pytest

from continuum.fields import load_fields
from validation.report import SECTIONS, write_report

TINY = {
    "material": {"youngs_modulus_pa": 1.0e6, "wall_youngs_modulus_pa": 1.0e6},
    "geometry": {"section_length_m": 4e-3, "aperture_m": 1.5e-3, "headroom_m": 2e-3},
    "protocol": {"fill_fraction": 0.3, "flow_s": 0.01, "blocked_s": 0.005, "static_s": 1e-3},
    "output": {"snapshot_interval_s": 0.0},
    "air": {"sample_interval_s": 2e-5},
}


@pytest.mark.engine
def test_tiny_coupled_run_end_to_end(tmp_path):
    from validation.sections import config_from_mapping
    from validation.sections import run_section
    run = tmp_path / "run"
    run_section(config_from_mapping(TINY), run, cache_dir=tmp_path / "cache")
    fields = load_fields(run)                   # the coupling's file satisfies the contract
    assert fields.opened and fields.time_s[0] < fields.outlet_open_time_s
    # the arch closed the outlet 10 ms later, on the same clock in fields and summary
    assert fields.outlet_close_time_s == pytest.approx(fields.outlet_open_time_s + 0.01, abs=1e-5)
    assert fields.time_s[-1] > fields.outlet_close_time_s + 0.004
    assert np.all((fields.particle_fraction > 0.4) & (fields.particle_fraction < 0.7))
    html_path, md_path = write_report(run)
    text = html_path.read_text()
    for section in SECTIONS:
        assert f"id='{section}'" in text, section
    # whatever the tiny bed did, the report states it rather than failing
    assert "decompaction" in text and "Paper observations" in md_path.read_text()
    assert "arch closed the outlet at" in text
    summary = json.loads((run / "summary.json").read_text())
    assert "air" in summary
