"""Config validation (no engine): each bad input is refused by name before LIGGGHTS starts."""
import math

import pytest

from continuum.validate import ParameterError
from dem.config import SectionConfig, config_from_mapping, load_config, rayleigh_time_s, to_toml


def _err(mapping):
    with pytest.raises(ParameterError) as info:
        config_from_mapping(mapping, load_extensions=False)
    return info.value


@pytest.mark.parametrize("mapping, name", [
    ({"geometry": {"tube_radius_m": 0.0}}, "geometry.tube_radius_m"),
    ({"geometry": {"tube_radius_m": -1e-3}}, "geometry.tube_radius_m"),
    ({"geometry": {"aperture_m": 3.0e-3}}, "geometry.aperture_m"),          # = tube diameter
    ({"geometry": {"aperture_m": 4.0e-3}}, "geometry.aperture_m"),
    ({"geometry": {"aperture_m": 0.4e-3}}, "geometry.aperture_m"),          # < 3 d̄
    ({"material": {"friction_bead": -0.1}}, "material.friction_bead"),
    ({"material": {"friction_wall": -0.1}}, "material.friction_wall"),
    ({"material": {"rolling_friction_bead": -0.01}}, "material.rolling_friction_bead"),
    ({"material": {"cohesion_bead_j_m3": -1.0}}, "material.cohesion_bead_j_m3"),
    ({"material": {"diameters_m": [175e-6, -1e-6], "number_weights": [0.5, 0.5]}}, "material.diameters_m"),
    ({"material": {"number_weights": [1.0]}}, "material.number_weights"),
    ({"material": {"rolling_model": "magic"}}, "material.rolling_model"),
    ({"material": {"poisson_ratio": 0.5}}, "material.poisson_ratio"),
    ({"material": {"youngs_modulus": 1e7}}, "material.youngs_modulus"),     # unknown key
    ({"geometry": {"radius": 1e-3}}, "geometry.radius"),
    ({"protocol": {"seed": 0}}, "protocol.seed"),
    ({"time": {"rayleigh_fraction": 0.8}}, "time.rayleigh_fraction"),
    ({"solver": {"x": 1}}, "solver"),                                       # unknown table
    ({"protocol": {"preparation": "tapped"}}, "protocol.preparation"),
    ({"protocol": {"preparation_friction": -0.1}}, "protocol.preparation_friction"),
    ({"protocol": {"preparation_friction": 1.5}}, "protocol.preparation_friction"),
    ({"protocol": {"preparation_restitution": 0.0}}, "protocol.preparation_restitution"),
    ({"protocol": {"settle_rayleigh_fraction": 0.8}}, "protocol.settle_rayleigh_fraction"),
    ({"protocol": {"settle_rayleigh_fraction": 0.0}}, "protocol.settle_rayleigh_fraction"),
    ({"protocol": {"fill_velocity_m_s": -0.1}}, "protocol.fill_velocity_m_s"),
])
def test_bad_input_named(mapping, name):
    assert _err(mapping).name == name


def test_timestep_above_limit_refused_with_limit():
    cfg = SectionConfig()
    limit = cfg.timestep_limit_s
    err = _err({"time": {"timestep_s": 1.5 * limit}})
    assert err.name == "time.timestep_s"
    assert f"{limit:.4g}" in str(err)
    ok = config_from_mapping({"time": {"timestep_s": 0.9 * limit}}, load_extensions=False)
    assert ok.timestep_s == pytest.approx(0.9 * limit)


def test_small_aperture_needs_override():
    cfg = config_from_mapping({"geometry": {"aperture_m": 0.44e-3, "allow_small_aperture": True}},
                              load_extensions=False)
    assert cfg.geometry.aperture_m == 0.44e-3


def test_rayleigh_time_matches_liggghts_notes():
    # LIGGGHTS-NOTES: dt = 1.28 µs = 0.2 Rayleigh time for E = 1e7 Pa (r_min = 75 µm, ν = 0.25)
    assert 0.2 * rayleigh_time_s(75e-6, 2500.0, 1e7, 0.25) == pytest.approx(1.28e-6, rel=0.01)
    # t_R ∝ r / √E
    assert rayleigh_time_s(150e-6, 2500, 4e7, 0.25) == pytest.approx(rayleigh_time_s(75e-6, 2500, 1e7, 0.25))
    assert SectionConfig().timestep_s == pytest.approx(1.284e-6, rel=1e-3)


def test_toml_round_trip(tmp_path):
    cfg = config_from_mapping({"geometry": {"aperture_m": 1.2e-3}, "protocol": {"seed": 7}},
                              load_extensions=False)
    path = tmp_path / "c.toml"
    path.write_text(to_toml(cfg.to_mapping()))
    again = load_config(path, load_extensions=False)
    assert again == cfg
    assert again.packing_key() == cfg.packing_key()
    other = config_from_mapping({"geometry": {"aperture_m": 1.2e-3}, "protocol": {"seed": 8}},
                                load_extensions=False)
    assert other.packing_key() != cfg.packing_key()
    # flow-stage settings do not change the packing key
    longer = config_from_mapping({"geometry": {"aperture_m": 1.2e-3}, "protocol": {"seed": 7, "flow_s": 1.0}},
                                 load_extensions=False)
    assert longer.packing_key() == cfg.packing_key()


def test_examples_load():
    from pathlib import Path
    root = Path(__file__).resolve().parents[2] / "examples"
    cfg = load_config(root / "dem_section.toml")
    # the documented example lists the defaults (the bulk settle criterion reaches 2e-3 at 20 mm)
    assert cfg == SectionConfig()
    assert 1e-3 <= cfg.geometry.aperture_m <= 2e-3
    tiny = load_config(root / "dem_tiny.toml")
    assert tiny.geometry.section_length_m < cfg.geometry.section_length_m


def test_missing_file_named(tmp_path):
    with pytest.raises(ParameterError) as info:
        load_config(tmp_path / "nope.toml")
    assert info.value.name == "CONFIG"


def test_cohesion_beyond_sjkr_hertz_balance_refused():
    """The demo's k = 1.5e5 J/m³ at E = 1e6 Pa has no sjkr–Hertz equilibrium (χ = 1.33):
    refused by name before LIGGGHTS starts; the same k at E = 1e7 (χ = 0.13) is accepted."""
    from dem.config import config_from_mapping
    soft = {"youngs_modulus_pa": 1e6, "wall_youngs_modulus_pa": 1e6}
    with pytest.raises(ParameterError) as info:
        config_from_mapping({"material": {**soft, "cohesion_bead_j_m3": 1.5e5}}, load_extensions=False)
    assert "material.cohesion_bead_j_m3" in str(info.value) and "3.58e+04" in str(info.value)
    with pytest.raises(ParameterError, match="material.cohesion_wall_j_m3"):
        config_from_mapping({"material": {**soft, "cohesion_wall_j_m3": 4e4}}, load_extensions=False)
    config_from_mapping({"material": {"cohesion_bead_j_m3": 1.5e5, "cohesion_wall_j_m3": 3e5}},
                        load_extensions=False)


def test_preparation_in_packing_key_only_when_dense():
    """A poured config's key ignores the dense preparation's keys (the poured deck reads
    neither, so packings cached before they existed stay valid); a dense one depends on both."""
    key = lambda **p: config_from_mapping({"protocol": p}, load_extensions=False).packing_key()  # noqa: E731
    poured = key()
    assert key(preparation_friction=0.3) == poured
    dense = key(preparation="dense")
    assert dense != poured
    assert key(preparation="dense", preparation_friction=0.2) != dense
    assert key(preparation_restitution=0.3) == poured
    assert key(preparation="dense", preparation_restitution=0.3) != dense
    err = _err({"protocol": {"preparation_friction": 2.0}})
    assert "protocol.preparation_friction" in str(err) and "[0.0, 1.0]" in str(err)
    assert "'poured', 'dense'" in str(_err({"protocol": {"preparation": "tapped"}}))


def test_staged_settle_keys_in_packing_key():
    """The settling dt and the insertion speed shape the bed: both enter the key; at their
    defaults (unstaged, 0.1 m/s, the deck before they existed) the key is unchanged."""
    key = lambda **p: config_from_mapping({"protocol": p}, load_extensions=False).packing_key()  # noqa: E731
    plain = key()
    assert key(fill_velocity_m_s=0.1) == plain
    assert len({plain, key(fill_velocity_m_s=0.3), key(settle_rayleigh_fraction=0.5),
                key(settle_rayleigh_fraction=0.4)}) == 4
