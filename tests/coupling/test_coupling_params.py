"""AirParams parsing and validation (coupling/params.py) and the instruments' pure parts."""
import numpy as np
import pytest

from continuum.validate import ParameterError
from coupling.instruments import Recorder, probe_pressures, slice_average
from coupling.params import AirParams


def test_defaults_and_mapping_round_trip():
    p = AirParams.from_mapping({"permeability_scale": 0.01, "probe_depths_m": [0.005, 0.01]})
    assert p.polytropic_exponent == 1.4 and p.coupling_interval_steps == 1
    assert p.probe_depths_m == (0.005, 0.01)
    assert AirParams.from_mapping(p.to_mapping()) == p
    assert AirParams(thermodynamics="isothermal").polytropic_exponent == 1.0


@pytest.mark.parametrize("mapping,name", [
    ({"bin_widht_m": 1e-3}, "air.bin_widht_m"),
    ({"bin_width_m": -1.0}, "bin_width_m"),
    ({"thermodynamics": "adiabatic"}, "thermodynamics"),
    ({"top_boundary": "wall"}, "top_boundary"),
    ({"permeability": "fixed"}, "permeability_m2"),
    ({"permeability_m2": 1e-12}, "permeability_m2"),
    ({"permeability_scale": 0.0}, "permeability_scale"),
    ({"coupling_interval_steps": 2.5}, "coupling_interval_steps"),
    ({"coupling_interval_steps": True}, "coupling_interval_steps"),
    ({"probe_depths_m": [0.01, -0.002]}, "probe_depths_m"),
    ({"probe_depths_m": "0.01"}, "probe_depths_m"),
    ({"p0_pa": float("nan")}, "p0_pa"),
])
def test_bad_input_names_the_parameter(mapping, name):
    with pytest.raises(ParameterError) as err:
        AirParams.from_mapping(mapping)
    assert err.value.name == name


def test_probe_and_slice_instruments():
    h, n = 0.5e-3, 10
    z = (np.arange(n) + 0.5) * h
    p = 1e5 + 10.0 * z / (n * h)                       # linear profile, ends on the same line
    np.testing.assert_allclose(probe_pressures(z, p, 1e5, 1e5 + 10.0, n * h, [0.0, 1.3e-3, 5e-3]),
                               [1e5, 1e5 + 2.6, 1e5 + 10.0])
    c = np.where(np.arange(n) < 5, 0.6, 0.5)
    # 2 mm slice centred on the step at 2.5 mm: half in each part
    assert slice_average(c, h, 2.5e-3, 2e-3) == pytest.approx(0.55)
    rec = Recorder(n, h, [1e-3], [2.5e-3], 2e-3, 1e-4, 1.5e-3, 2500.0)
    rec.accumulate(1e-4, 0.01, 0.002)
    rec.sample(0.0, c, np.zeros(n), p, 1e5, 1e5 + 10, np.zeros(n + 1))
    assert not rec.due(5e-5) and rec.due(1e-4)
    a = rec.arrays()
    assert a["slices"][0, 0] == pytest.approx(0.55) and a["q_m_s"][0] == pytest.approx(0.002)


def test_probes_csv_is_what_pandas_would_write():
    """probes.csv is written without pandas in the DEM worker (its import alone is ≈ 66 MiB of
    a 120 MiB worker); the text must be exactly pandas' — NaN, ±inf, −0, tiny and large
    values included — so every reader of the file sees no difference."""
    import pandas as pd

    from coupling.instruments import csv_text

    rng = np.random.default_rng(3)
    table = {"time_s": np.concatenate([[0.0, -0.0, np.nan, np.inf, -np.inf], rng.random(200)]),
             "p_mid_pa": np.concatenate([[101325.0, 1e-300, 1e300, 123456789.123, -1.5],
                                         1e5 + rng.normal(0, 50, 200)]),
             "q_m_s": np.concatenate([[np.nan] * 5, rng.normal(0, 1e-3, 200)])}
    assert csv_text(table) == pd.DataFrame(table).to_csv(index=False, float_format="%.9g")
