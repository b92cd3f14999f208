"""The outlet pressure forcing of the full-tube model (continuum/tube.py): a static column's
response to a pressure step at the outlet is pressure diffusion (SPEC §4.6, v = 0), and the
waveforms are the DEM's."""
import math

import numpy as np
import pytest

from continuum import relations as rel
from continuum.forcing import outlet_pressure_offset
from continuum.tube import TubeParams, run_tube
from continuum.validate import ParameterError


def _diffusion_step(z, t, L, D, A, n_terms=400):
    """δp(z, t) in 0 < z < L, δp(0) = 0, δp(L) = A for t > 0, δp = 0 at t = 0."""
    n = np.arange(1, n_terms + 1)[:, None]
    series = (2.0 / (n * np.pi)) * (-1.0) ** n * np.sin(n * np.pi * z[None, :] / L) \
        * np.exp(-(n * np.pi) ** 2 * D * t / L ** 2)
    return A * (z / L + series.sum(axis=0))


def test_static_column_pressure_step_is_pressure_diffusion():
    # no grain moves (J = 0, the outlet passes no grain), constant K: only the air diffuses,
    # with D = γ p₀ K/((1 − c) η_a), between p₀ at the top and p₀ + A below the outlet.
    A, L, K, c = 20.0, 0.05, 1e-12, 0.6
    params = TubeParams(tube_length_m=L, cell_size_m=L / 100, mobility_prefactor=0.0, c_max=c,
                        permeability_m2=K, outlet_law="beverloo", outlet_flux_max_m_s=0.0,
                        outlet_forcing="table", outlet_table_time_s=(0.0, 1.0),
                        outlet_table_pressure_pa=(A, A), dt_max_s=2e-5)
    D = float(rel.pressure_diffusivity(K, c, params.p0_pa))
    tau = L ** 2 / D
    res = run_tube(params, duration_s=0.5 * tau, frame_interval_s=0.05 * tau)
    assert np.all(res.grain_velocity_m_s == 0.0)
    for k in (1, 2, 4, 10):
        expected = _diffusion_step(res.z_m, res.time_s[k], L, D, A)
        got = res.pressure_pa[k] - params.p0_pa
        assert np.max(np.abs(got - expected)) < 0.02 * A, (k, np.max(np.abs(got - expected)))
    # late: the drained linear profile
    assert res.pressure_pa[-1] - params.p0_pa == pytest.approx(A * res.z_m / L, abs=0.01 * A)


@pytest.mark.parametrize("kind,extra", [
    ("square", {"outlet_amplitude_pa": 45.0, "outlet_offset_pa": 30.0, "outlet_period_s": 0.02,
                "outlet_duty": 0.5, "outlet_phase": 0.5}),
    ("sine", {"outlet_amplitude_pa": 10.0, "outlet_period_s": 0.01, "outlet_phase": 0.25}),
    ("table", {"outlet_table_time_s": (0.0, 0.004, 0.01), "outlet_table_pressure_pa":
               (0.0, -20.0, 50.0), "outlet_period_s": 0.012, "outlet_offset_pa": 5.0}),
])
def test_waveforms_match_the_dem_outlet(kind, extra):
    coupling_params = pytest.importorskip("coupling.params")
    air = coupling_params.AirParams(column_bottom="aperture", outlet_forcing=kind, **extra)
    tube = TubeParams(outlet_forcing=kind, **extra)
    t = np.linspace(0.0, 0.05, 1237)
    expected = np.array([air.outlet_pressure_offset_pa(x) for x in t])
    assert tube.outlet_pressure_pa(t) - tube.p0_pa == pytest.approx(expected, abs=1e-9)


def test_forcing_reaches_the_outlet_law():
    # an injection larger than the column's weight per area holds the outlet shut; the same
    # column without forcing flows
    base = TubeParams(tube_length_m=0.02, cell_size_m=1e-3, mobility_prefactor=30.0,
                      c_max=0.6, outlet_aperture_m=1.5e-3)
    weight = base.grain_density_kg_m3 * base.c_max * base.gravity_m_s2 * base.tube_length_m
    held = base.replace(outlet_forcing="table", outlet_table_time_s=(0.0, 1.0),
                        outlet_table_pressure_pa=(3.0 * weight, 3.0 * weight))
    free = run_tube(base, 0.02, 1e-3)
    stopped = run_tube(held, 0.02, 1e-3)
    assert free.grain_volume_out_m > 0.0
    assert stopped.grain_volume_out_m < 1e-3 * free.grain_volume_out_m


@pytest.mark.parametrize("changes,name", [
    ({"outlet_forcing": "triangle"}, "outlet_forcing"),
    ({"outlet_forcing": "square", "outlet_amplitude_pa": 10.0}, "outlet_period_s"),
    ({"outlet_forcing": "square", "outlet_amplitude_pa": 0.0, "outlet_period_s": 0.1},
     "outlet_amplitude_pa"),
    ({"outlet_forcing": "sine", "outlet_amplitude_pa": 1.0, "outlet_period_s": 0.1,
      "outlet_duty": 0.3}, "outlet_duty"),
    ({"outlet_amplitude_pa": 5.0}, "outlet_amplitude_pa"),
    ({"outlet_forcing": "table", "outlet_table_time_s": (0.0, 0.0),
      "outlet_table_pressure_pa": (1.0, 2.0)}, "outlet_table_time_s"),
    ({"outlet_forcing": "table", "outlet_table_time_s": (0.0, 0.1),
      "outlet_table_pressure_pa": (1.0,)}, "outlet_table_pressure_pa"),
    ({"outlet_forcing": "square", "outlet_amplitude_pa": 1.0, "outlet_period_s": 0.1,
      "closed_ends": True}, "outlet_forcing"),
])
def test_bad_forcing_is_refused_by_name(changes, name):
    with pytest.raises(ParameterError) as err:
        TubeParams(**changes)
    assert name in str(err.value)


def test_compiled_waveform_is_the_python_one():
    table_t = np.array([0.0, 0.01])
    table_dp = np.array([0.0, 10.0])
    assert outlet_pressure_offset(0.005, 3, 0.0, 0.0, -1.0, 0.5, 0.0, table_t, table_dp) == 5.0
    assert outlet_pressure_offset(0.05, 3, 0.0, 1.0, -1.0, 0.5, 0.0, table_t, table_dp) == 11.0
    assert outlet_pressure_offset(-1.0, 1, 3.0, 1.0, 0.1, 0.5, 0.0, table_t, table_dp) == 0.0
    assert math.isclose(outlet_pressure_offset(0.025, 2, 2.0, 0.0, 0.1, 0.5, 0.0, table_t,
                                               table_dp), 2.0)
