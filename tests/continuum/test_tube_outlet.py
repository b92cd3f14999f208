"""The outlet law with air of the full-tube model (continuum/tube.py, "ticking hourglass"):

q_out = q_B (c'/c_max)^α √(max(0, g_eff/g)),  g_eff = g + φ (p' − p_out)/(ρ c' ℓ_o),

its limits (no pressure difference → Beverloo; a depression of ρ c g ℓ_o/φ or more → no
outflow; an overpressure pushes grains out faster), the implicit solve, and the air budget of
an open tube with the orifice's Darcy leak and the air carried out with the grains."""
import math

import numpy as np
import pytest

from continuum.tube import (AIR_DENSITY_P0_KG_M3, TubeParams, TubeStepper, outlet_air_flux,
                            outlet_g_ratio, run_tube, state_from_profiles)
from continuum.validate import ParameterError

RHO, G, P0, GAMMA, C_MAX = 2500.0, 9.81, 1.0e5, 1.4, 0.63
Q_B = 8.72e-3
ELL_O = 1.5e-3


def _flux(dp_pa, c_b=C_MAX, phi=1.0, r=1e-14, g_in=0.0, alpha=1.0):
    """Outlet flux of a bottom cell at p₀ + dp; tiny r = dt/dz: the explicit limit."""
    m_b = AIR_DENSITY_P0_KG_M3 * ((P0 + dp_pa) / P0) ** (1.0 / GAMMA) * (1.0 - c_b)
    a_in = g_in * m_b / c_b
    return outlet_air_flux(Q_B, C_MAX, alpha, RHO, G, P0, AIR_DENSITY_P0_KG_M3, GAMMA, ELL_O,
                           phi, c_b, m_b, g_in, a_in, r, P0)


def test_no_pressure_difference_gives_the_beverloo_rate():
    assert _flux(0.0) == pytest.approx(Q_B, rel=1e-9)
    # bulk-density factor (c_b/c_max)^α kept from the pressure-blind law
    assert _flux(0.0, c_b=0.60) == pytest.approx(Q_B * 0.60 / C_MAX, rel=1e-9)
    assert _flux(0.0, c_b=0.60, alpha=0.0) == pytest.approx(Q_B, rel=1e-9)


@pytest.mark.parametrize("phi", [1.0, 0.75])
def test_depression_of_rho_c_g_ell_stops_the_outlet(phi):
    stop = RHO * C_MAX * G * ELL_O / phi           # ≈ 23 Pa for φ = 1: a small depression
    assert stop == pytest.approx(23.2 / phi, rel=0.01)
    assert _flux(-stop * 1.0001, phi=phi) == 0.0
    assert _flux(-2.0 * stop, phi=phi) == 0.0
    assert _flux(-1000.0, phi=phi) == 0.0
    # just short of it the outlet still runs, at the √ law
    assert _flux(-0.75 * stop, phi=phi) == pytest.approx(Q_B * math.sqrt(0.25), rel=1e-6)


def test_sign_and_square_root_of_the_effective_gravity():
    # z down: a column pressure BELOW the outside reduces g_eff, ABOVE increases it
    for dp in (-15.0, -5.0, 5.0, 40.0):
        expected = Q_B * math.sqrt(1.0 + dp / (RHO * C_MAX * G * ELL_O))
        assert _flux(dp) == pytest.approx(expected, rel=1e-6)
    assert _flux(-5.0) < Q_B < _flux(5.0)
    assert outlet_g_ratio(P0 - 10.0, C_MAX, P0, RHO, G, ELL_O, 1.0) < 1.0
    assert outlet_g_ratio(P0 + 10.0, C_MAX, P0, RHO, G, ELL_O, 1.0) > 1.0


def test_implicit_solve_is_self_consistent_at_large_steps():
    # a big step (r = dt/dz = 0.05 s/m): the discharge lowers the bottom cell's c and p, and
    # the returned q must equal the law evaluated at that end-of-step state
    c_b, dp, r = 0.625, 10.0, 0.05
    m_b = AIR_DENSITY_P0_KG_M3 * ((P0 + dp) / P0) ** (1.0 / GAMMA) * (1.0 - c_b)
    q = outlet_air_flux(Q_B, C_MAX, 1.0, RHO, G, P0, AIR_DENSITY_P0_KG_M3, GAMMA, ELL_O, 1.0,
                        c_b, m_b, 0.0, 0.0, r, P0)
    c_new = c_b - r * q
    m_new = m_b - r * q * m_b / c_b
    p_new = P0 * (m_new / (1.0 - c_new) / AIR_DENSITY_P0_KG_M3) ** GAMMA
    law = Q_B * (c_new / C_MAX) * math.sqrt(max(0.0, 1.0 + (p_new - P0) / (RHO * c_new * G * ELL_O)))
    assert 0.0 < q < _flux(dp, c_b=c_b)              # implicit: below the explicit value
    assert q == pytest.approx(law, rel=1e-9)


def test_open_tube_air_budget_closes_with_orifice_leak_and_carried_air():
    prm = TubeParams(tube_length_m=0.4, outlet_law="air")
    assert prm.orifice_length_m == prm.outlet_aperture_m        # ℓ_o = δ by default
    assert prm.orifice_area_fraction == pytest.approx(0.25)     # (δ/2R)²
    r = run_tube(prm, 0.25, 5e-3)
    grains = r.grain_volume_final_m - r.grain_volume_initial_m - r.grain_volume_in_m + r.grain_volume_out_m
    air = r.air_mass_final_kg_m2 - r.air_mass_initial_kg_m2 - r.air_mass_in_kg_m2 + r.air_mass_out_kg_m2
    assert r.grain_volume_out_m > 1e-3                          # the outlet did discharge
    assert abs(r.air_mass_out_kg_m2) > 1e-6                     # and air left (or entered) there
    assert abs(grains) < 1e-13 * r.grain_volume_initial_m
    assert abs(air) < 1e-13 * r.air_mass_initial_kg_m2


def test_closed_tube_with_air_law_conserves_air_to_round_off():
    prm = TubeParams(tube_length_m=0.3, closed_ends=True, outlet_law="air")
    n = prm.n_cells
    z = (np.arange(n) + 0.5) * prm.dz_m
    c = prm.c_max - 0.01 / np.cosh((z - 0.15) / 0.02)
    st = state_from_profiles(c, prm.p0_pa + 300.0 * np.cos(np.pi * z / 0.3), np.zeros(n + 1), prm)
    m0 = st.m.sum()
    TubeStepper(prm, st).advance_to(0.1)
    assert abs(st.m.sum() - m0) / m0 < 1e-13


def test_outlet_stops_under_a_sucked_column_and_restarts_when_air_returns():
    # a static column whose pore air is depressurised by 200 Pa (≫ ρ c g ℓ_o ≈ 23 Pa): the
    # outlet must not discharge until the Darcy leak through the orifice and from the hopper
    # (at p₀) has brought the bottom back within ≈ 23 Pa of p₀ (pressure diffusion over the
    # 0.3 m column, L²/D ≈ 0.1–0.2 s); the pressure-blind law discharges at once.
    def column(law):
        prm = TubeParams(tube_length_m=0.3, outlet_law=law)
        n = prm.n_cells
        st = state_from_profiles(np.full(n, prm.c_max), np.full(n, prm.p0_pa - 200.0),
                                 np.zeros(n + 1), prm)
        return prm, st, TubeStepper(prm, st)

    prm, st, stepper = column("air")
    stepper.advance_to(2e-3)
    assert stepper.accum[0] == 0.0                              # no grain out yet
    assert stepper.outlet_state[0] == 1.0                       # blocked
    assert st.p[-1] - prm.p0_pa < -23.0
    stepper.advance_to(0.6)
    assert stepper.accum[0] > 1e-4                              # restarted
    assert stepper.outlet_state[1] >= 1.0
    _, _, blind = column("beverloo")
    blind.advance_to(2e-3)
    assert blind.accum[0] > 0.0


def test_outlet_parameters_validated():
    for name, value in (("outlet_law", "orifice"), ("outlet_pressure_length_m", 0.0),
                        ("outlet_area_fraction", 1.5), ("outlet_restart_g_ratio", 11.0)):
        with pytest.raises(ParameterError) as err:
            TubeParams(**{name: value})
        assert err.value.name == name


@pytest.mark.parametrize("law", ["air", "beverloo"])
def test_an_arch_holds_the_grains_in_its_window_and_lets_the_air_cross(law):
    # outlet_held_s: no grain leaves in the window whatever the law; the orifice's Darcy leak
    # goes on (the flowing column's depression draws air in through it); grains and air
    # still balance to round-off, and the outlet discharges again after the window
    prm = TubeParams(tube_length_m=0.2, outlet_law=law, outlet_held_s=((0.03, 0.08),))
    stepper = TubeStepper(prm)
    stepper.advance_to(0.03)
    out_before, air_before = stepper.accum[0], stepper.accum[3]
    assert out_before > 1e-5                                    # flowing before the arch
    stepper.advance_to(0.08)
    assert stepper.accum[0] == out_before                       # held: not one grain out
    assert stepper.accum[3] != air_before                       # the air still crosses
    stepper.advance_to(0.12)
    assert stepper.accum[0] > out_before + 1e-5                 # released again
    s = stepper.state
    released = TubeParams(tube_length_m=0.2, outlet_law=law)
    n0 = TubeStepper(released).state.c.sum() * prm.dz_m
    grains = s.c.sum() * prm.dz_m - n0 - stepper.accum[1] + stepper.accum[0]
    assert abs(grains) < 1e-13 * n0


def test_an_arch_outside_the_run_changes_nothing():
    free = run_tube(TubeParams(tube_length_m=0.2), 0.05, 5e-3)
    late = run_tube(TubeParams(tube_length_m=0.2, outlet_held_s=((0.06, math.inf),)), 0.05, 5e-3)
    assert np.array_equal(free.particle_fraction, late.particle_fraction)
    assert np.array_equal(free.pressure_pa, late.pressure_pa)


@pytest.mark.parametrize("windows", [((0.02, 0.01),), ((0.0, 0.05), (0.04, 0.06)),
                                     ((-0.01, 0.02),), ((math.nan, 0.02),), (0.01, 0.02),
                                     "late"])
def test_arch_windows_validated(windows):
    with pytest.raises(ParameterError) as err:
        TubeParams(outlet_held_s=windows)
    assert err.value.name == "outlet_held_s"
