"""The forced outlet and the air column through the cone (coupling/params.py, air.py, hook.py).

Physics checked against closed forms: the step response of a static column to a jump of the
outlet pressure (pressure diffusion, SPEC §4.6), steady Darcy flow through a narrowing
column (constant volume flux × area, p from ∫ dz/A), the cone's exact volume.
"""
import math

import numpy as np
import pytest

from continuum.relations import pressure_diffusivity
from continuum.validate import ParameterError
from coupling.air import AirColumn
from coupling.hook import column_areas
from coupling.params import AirParams

P0 = 1.0e5


def _forced(**kw):
    base = dict(column_bottom="aperture", permeability="fixed", permeability_m2=1e-11,
                bin_width_m=0.25e-3)
    base.update(kw)
    return AirParams(**base)


def test_square_sine_and_table_waveforms():
    sq = _forced(outlet_forcing="square", outlet_amplitude_pa=50.0, outlet_period_s=0.02,
                 outlet_duty=0.25, outlet_offset_pa=-10.0)
    # injection for the first quarter of every period, suction for the rest, nothing before
    assert [sq.outlet_pressure_offset_pa(t) for t in (-1e-3, 0.0, 0.004, 0.006, 0.019, 0.021)] \
        == [0.0, 40.0, 40.0, -60.0, -60.0, 40.0]
    shifted = _forced(outlet_forcing="square", outlet_amplitude_pa=50.0, outlet_period_s=0.02,
                      outlet_phase=0.5)
    assert shifted.outlet_pressure_offset_pa(0.001) == -50.0      # starts with suction
    sine = _forced(outlet_forcing="sine", outlet_amplitude_pa=30.0, outlet_period_s=0.04,
                   outlet_phase=0.25)
    assert sine.outlet_pressure_offset_pa(0.0) == pytest.approx(30.0)
    assert sine.outlet_pressure_offset_pa(0.01) == pytest.approx(0.0, abs=1e-12)
    table = AirParams.from_mapping(dict(
        column_bottom="aperture", outlet_forcing="table", outlet_table_time_s=[0, 0.01, 0.02],
        outlet_table_pressure_pa=[0.0, -30.0, 40.0], outlet_period_s=0.03))
    assert table.outlet_pressure_offset_pa(0.005) == pytest.approx(-15.0)
    assert table.outlet_pressure_offset_pa(0.025) == pytest.approx(40.0)      # held
    assert table.outlet_pressure_offset_pa(0.035) == pytest.approx(-15.0)     # repeated
    once = _forced(outlet_forcing="table", outlet_table_time_s=(0.0, 0.01),
                   outlet_table_pressure_pa=(0.0, 20.0))
    assert once.outlet_pressure_offset_pa(5.0) == pytest.approx(20.0)


@pytest.mark.parametrize("bad, key", [
    (dict(outlet_forcing="sine", outlet_amplitude_pa=5.0, outlet_period_s=1.0,
          column_bottom="cone_top"), "outlet_forcing"),
    (dict(outlet_forcing="sine", outlet_amplitude_pa=5.0), "outlet_period_s"),
    (dict(outlet_forcing="sine", outlet_amplitude_pa=5.0, outlet_period_s=1.0,
          outlet_duty=0.3), "outlet_duty"),
    (dict(outlet_duty=0.2), "outlet_duty"),
    (dict(outlet_offset_pa=5.0), "outlet_offset_pa"),
    (dict(outlet_forcing="square", outlet_amplitude_pa=0.0, outlet_period_s=1.0),
     "outlet_amplitude_pa"),
    (dict(outlet_forcing="square", outlet_amplitude_pa=6e4, outlet_period_s=1.0),
     "outlet_amplitude_pa"),
    (dict(outlet_forcing="square", outlet_amplitude_pa=5.0, outlet_period_s=1.0,
          outlet_phase=1.0), "outlet_phase"),
    (dict(outlet_forcing="table", outlet_table_time_s=[0.0, 1.0],
          outlet_table_pressure_pa=[1.0]), "outlet_table_pressure_pa"),
    (dict(outlet_forcing="table", outlet_table_time_s=[0.1, 1.0],
          outlet_table_pressure_pa=[1.0, 2.0]), "outlet_table_time_s"),
    (dict(outlet_forcing="table", outlet_table_time_s=[0.0, 1.0],
          outlet_table_pressure_pa=[1.0, 2.0], outlet_period_s=0.5), "outlet_period_s"),
    (dict(outlet_forcing="sawtooth"), "outlet_forcing"),
    (dict(outlet_forcing="square", outlet_amplitude_pa=5.0, outlet_period_s=1.0,
          bottom_boundary="closed"), "outlet_forcing"),
    (dict(column_bottom="hopper"), "column_bottom"),
])
def test_bad_forcing_is_refused_by_key(bad, key):
    base = dict(column_bottom="aperture")
    base.update(bad)
    with pytest.raises(ParameterError) as err:
        AirParams.from_mapping(base)
    assert err.value.name == key


def test_step_of_the_outlet_pressure_diffuses_as_the_series_solution():
    """Static uniform column, top at p₀, outlet stepped by δ at t = 0 through the forcing:
    p − p₀ = δ [z/L + Σ 2 (−1)ⁿ/(nπ) sin(nπ z/L) exp(−D n²π² t/L²)] (within 2 % of δ)."""
    delta = 2.0
    params = _forced(outlet_forcing="square", outlet_amplitude_pa=delta, outlet_period_s=10.0,
                     outlet_duty=0.9, thermodynamics="isothermal")
    n, c = 80, 0.6
    h = params.bin_width_m
    length = n * h
    col = AirColumn(params, n, np.full(n, c))
    d = pressure_diffusivity(1e-11, c, P0, 1.0, params.viscosity_pa_s)
    tau = length ** 2 / d
    z = (np.arange(n) + 0.5) * h
    t, dt = 0.0, tau / 4000
    for t_check in (0.02 * tau, 0.05 * tau, 0.1 * tau, 0.3 * tau):
        while t < t_check - 1e-15:
            t += dt
            col.bot_p_pa = params.bottom_end_pressure_pa + params.outlet_pressure_offset_pa(t)
            col.step(dt, np.full(n, c), np.zeros(k := n))
        k = np.arange(1, 400)[:, None]
        exact = delta * (z / length + np.sum(2 * (-1.0) ** k / (k * np.pi)
                                             * np.sin(k * np.pi * z / length)
                                             * np.exp(-d * (k * np.pi) ** 2 * t / length ** 2),
                                             axis=0))
        err = np.max(np.abs(col.pressure_pa - P0 - exact)) / delta
        assert err < 0.02, (t / tau, err)


def test_cone_bins_hold_the_exact_volume_and_section():
    R, ra, theta = 1.5e-3, 0.75e-3, math.radians(30.0)
    zc = (R - ra) / math.tan(theta)
    z_top = zc + 8e-3
    n = 23
    h = z_top / n
    bins, faces = column_areas(z_top, n, h, R, ra, zc)
    exact = math.pi * R * R * 8e-3 + math.pi * zc * (R * R + R * ra + ra * ra) / 3.0
    assert np.sum(bins) * math.pi * R * R * h == pytest.approx(exact, rel=1e-12)
    assert faces[-1] == pytest.approx((ra / R) ** 2, rel=1e-12)
    assert np.all(faces[z_top - np.arange(n + 1) * h >= zc] == 1.0)
    assert np.all(np.diff(bins) <= 1e-12) and bins[-1] < 1.0     # narrowing, to round-off


def test_steady_flow_through_a_narrowing_column():
    """Isothermal, small overpressure at the narrow end: the mass flux through every face
    (per tube area) is the same, and p follows p_top + (Q η/K) ∫ dz/A (A from the cone)."""
    params = _forced(thermodynamics="isothermal", bottom_pressure_pa=P0 + 20.0,
                     bin_width_m=0.2e-3)
    R, ra, zc = 1.5e-3, 0.5e-3, 2e-3
    n = 50
    h = (zc + 8e-3) / n
    bins, faces = column_areas(zc + 8e-3, n, h, R, ra, zc)
    c = np.full(n, 0.6)
    col = AirColumn(params, n, c, bin_width_m=h, bin_area_ratio=bins, face_area_ratio=faces)
    for _ in range(300):
        col.step(1e-3, c, np.zeros(n))
    np.testing.assert_allclose(col.face_flux_kg_m2_s, col.face_flux_kg_m2_s[0], rtol=1e-9)
    # the volume flux × area then varies only as the density does (δp/p ≈ 2e-4)
    flux = col.superficial_air_flux_m_s() * faces
    np.testing.assert_allclose(flux, flux[0], rtol=5e-4)
    # ∫ dz / (A/A_tube) from the top to each bin centre, exactly for the cone's r(z)
    depth = (np.arange(n) + 0.5) * h
    zz = np.linspace(0.0, depth[-1], 200001)
    height = zc + 8e-3 - zz
    ratio = np.where(height >= zc, 1.0, ((ra + (R - ra) * height / zc) / R) ** 2)
    resistance = np.concatenate([[0.0], np.cumsum(0.5 * (1 / ratio[1:] + 1 / ratio[:-1])
                                                  * np.diff(zz))])
    expected = P0 - flux[0] * params.viscosity_pa_s / 1e-11 * np.interp(depth, zz, resistance)
    # the discrete conductances are exact for the bins' mean areas; the narrowest bins are
    # coarse against the cone's 1/A, which bounds the agreement at the bottom
    assert np.max(np.abs(col.pressure_pa - expected)) / 20.0 < 0.03


def test_hook_records_every_opening_and_keeps_the_first_as_the_forcings_clock():
    """protocol.releases > 1: the forcing runs on from the first opening; every opening and
    closing is recorded, also by a hook pickled (in a checkpoint) before the lists existed."""
    import pickle

    from coupling.hook import AirCoupling
    hook = AirCoupling.__new__(AirCoupling)           # the stage bookkeeping alone
    hook.__setstate__({"outlet_open_time_s": math.nan, "outlet_close_time_s": math.nan})
    for stage, t in (("flow", 0.08), ("blocked", 0.10), ("flow", 0.12), ("blocked", 0.14)):
        hook.stage_started(stage, t)
    assert hook.outlet_open_time_s == 0.08 and hook.outlet_close_time_s == 0.10
    assert hook.outlet_open_times_s == [0.08, 0.12] and hook.outlet_close_times_s == [0.10, 0.14]
    old = AirCoupling.__new__(AirCoupling)
    old.__dict__.update({"outlet_open_time_s": 0.08, "outlet_close_time_s": math.nan})
    resumed = pickle.loads(pickle.dumps(old))
    resumed.stage_started("blocked", 0.10)
    assert resumed.outlet_open_times_s == [0.08] and resumed.outlet_close_times_s == [0.10]
