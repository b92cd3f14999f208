"""continuum/fields.py: the one reader of fields.npz validates the contract and round-trips."""
import json

import numpy as np
import pytest

from continuum.fields import FieldsError, load_fields, save_fields
from validation.synthetic import SyntheticParams, synthetic_fields


def _small():
    return synthetic_fields(SyntheticParams(section_length_m=5e-3, bin_width_m=0.5e-3,
                                            flow_time_at_outlet_s=2e-3, period_s=4e-3,
                                            tail_s=0.5e-3))


def test_roundtrip_preserves_every_array_and_extra(tmp_path):
    f = _small().replace(extra={"permeability_scale": np.float64(0.01)})
    path = save_fields(tmp_path, f)
    assert path.name == "fields.npz"
    assert [p.name for p in tmp_path.iterdir()] == ["fields.npz"]   # no temp file left
    g = load_fields(tmp_path)
    for name in ("time_s", "z_m", "particle_fraction", "grain_velocity_m_s", "pressure_pa",
                 "probe_z_m"):
        np.testing.assert_array_equal(getattr(g, name), getattr(f, name))
    for name in ("outlet_open_time_s", "bin_width_m", "p0_pa", "outlet_z_m"):
        assert getattr(g, name) == getattr(f, name)
    assert float(g.extra["permeability_scale"]) == 0.01
    assert g.source.endswith("fields.npz")
    assert not g.particle_fraction.flags.writeable      # frozen data, not just a frozen object


def test_missing_key_is_named(tmp_path):
    f = _small()
    arrays = {k: getattr(f, k) for k in ("time_s", "z_m", "particle_fraction", "pressure_pa",
                                         "probe_z_m")}
    np.savez(tmp_path / "fields.npz", **arrays)
    with pytest.raises(FieldsError, match="grain_velocity_m_s"):
        load_fields(tmp_path)


def test_missing_file_says_where(tmp_path):
    with pytest.raises(FieldsError, match="no fields file"):
        load_fields(tmp_path / "nowhere")


@pytest.mark.parametrize("change, match", [
    (lambda f: {"pressure_pa": f.pressure_pa[:, :-1]}, "pressure_pa.*shape"),
    (lambda f: {"time_s": f.time_s[::-1].copy()}, "strictly increasing"),
    (lambda f: {"particle_fraction": f.particle_fraction + 0.5}, r"\[0, 1\]"),
    (lambda f: {"pressure_pa": f.pressure_pa - 2e5}, "absolute"),
    (lambda f: {"bin_width_m": -1.0}, "bin_width_m"),
    (lambda f: {"z_m": f.z_m ** 1.1}, "uniform"),
])
def test_contract_violations_raise_clear_errors(change, match):
    f = _small()
    with pytest.raises(FieldsError, match=match):
        f.replace(**change(f))


def test_opening_time_falls_back_to_summary_and_probes_csv_with_gaps(tmp_path):
    f = _small().replace(outlet_open_time_s=float("nan"))
    save_fields(tmp_path, f)
    (tmp_path / "summary.json").write_text(json.dumps({"outlet_open_time_s": 1.25e-3}))
    (tmp_path / "probes.csv").write_text("time_s,q_m_s\n0.0,\n1e-5,0.02\n")
    g = load_fields(tmp_path)
    assert g.outlet_open_time_s == 1.25e-3
    assert np.isnan(g.probes["q_m_s"][0]) and g.probes["q_m_s"][1] == 0.02
