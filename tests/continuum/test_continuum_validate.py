"""The shared validators: every rejection names the parameter, its value and the range."""
import math

import pytest

from continuum.validate import ParameterError, require_choice, require_positive, require_range


def test_message_names_parameter_value_and_range():
    with pytest.raises(ParameterError) as info:
        require_range("c_max", 1.2, 0.0, 1.0, lo_open=True, hi_open=True)
    err = info.value
    assert (err.name, err.value) == ("c_max", 1.2)
    assert "c_max" in str(err) and "1.2" in str(err) and "(0.0, 1.0)" in str(err)


@pytest.mark.parametrize("value", [0.0, 1.0, -0.1, 1.5, math.nan, math.inf, True, "0.5", None])
def test_open_interval_rejects_ends_and_non_numbers(value):
    with pytest.raises(ParameterError):
        require_range("c_max", value, 0.0, 1.0, lo_open=True, hi_open=True)


def test_closed_interval_accepts_its_ends():
    require_range("x", 0.0, 0.0, 1.0)
    require_range("x", 1, 0.0, 1.0)
    require_range("x", -5.0, None, 0.0)


def test_positive_and_choice():
    require_positive("K", 2e-11)
    with pytest.raises(ParameterError, match="'K'"):
        require_positive("K", 0.0)
    require_choice("law", "isentropic", ("isentropic", "isothermal"))
    with pytest.raises(ParameterError, match="one of 'isentropic', 'isothermal'"):
        require_choice("law", "adiabatic", ("isentropic", "isothermal"))


def test_is_a_value_error():
    assert issubclass(ParameterError, ValueError)


def test_load_toml_names_the_argument(tmp_path):
    from continuum.validate import load_toml

    good = tmp_path / "a.toml"
    good.write_text("[geometry]\naperture_m = 1.5e-3\n")
    assert load_toml(good, "CONFIG", "TOML file") == {"geometry": {"aperture_m": 1.5e-3}}
    with pytest.raises(ParameterError, match="'CONFIG'.*does not exist.*an existing, readable TOML file"):
        load_toml(tmp_path / "missing.toml", "CONFIG", "TOML file")
    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry\n")
    with pytest.raises(ParameterError, match="'SWEEP'.*valid TOML"):
        load_toml(bad, "SWEEP", "sweep TOML file")
