"""coupling/verify.py holds verify's physics kernels only: importing it runs nothing, loads no
engine and no part of validation (the runs and the verdict are validation/verify.py's). Checks
2 and 3's kernels on exact states: the steady compressible-Darcy solution (p² linear in
∫ dz/K, one mass flux), with the grains at rest and creeping; a trace of applied forces."""
import subprocess
import sys


def test_importing_the_kernels_loads_no_engine_and_no_validation():
    code = ("import sys, coupling.verify; "
            "print(' '.join(m for m in sys.modules if m.split('.')[0] in ('dem', 'validation')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          check=True)
    loaded = set(proc.stdout.split())
    assert not loaded & {"dem.library", "dem.engine", "dem.worker", "dem.launcher", "dem.run"}, loaded
    assert not {m for m in loaded if m.split(".")[0] == "validation"}, loaded


def _steady_trace(k_m2, h_m, p_top, p0, grain_speed_m_s, n_refreshes=8):
    """The exact steady compressible-Darcy state on bins of permeability ``k_m2``: p² linear
    in ∫ dz/K from p_top to p0, one mass flux F on every face, carried past grains moving at
    ``grain_speed_m_s`` (the solver's flux is then F plus the upwind ρ w)."""
    import numpy as np

    rho_ref, eta = 1.2, 1.8e-5
    s = np.cumsum(h_m / k_m2) - 0.5 * h_m / k_m2
    resistance = float(np.sum(h_m / k_m2))
    p = np.sqrt(p_top ** 2 - (p_top ** 2 - p0 ** 2) * s / resistance)
    f = rho_ref * (p_top ** 2 - p0 ** 2) / (2 * eta * p0 * resistance)
    w = np.full(k_m2.size + 1, grain_speed_m_s)
    rho = rho_ref * p / p0
    rho_up = np.where(w[1:-1] > 0, rho[:-1], rho[1:])
    faces = np.concatenate([[f], f + w[1:-1] * rho_up, [f]])
    trace = {"time_s": list(range(n_refreshes)), "pressure_pa": [p.tolist()] * n_refreshes,
             "w_face_m_s": [w.tolist()] * n_refreshes,
             "face_flux_kg_m2_s": [faces.tolist()] * n_refreshes}
    return trace, rho_ref, eta, f


def test_steady_permeation_recovers_the_compressible_darcy_flux_past_creeping_grains():
    import numpy as np
    import pytest

    from coupling.verify import steady_permeation_flux

    k = 1e-10 * np.array([1.0, 0.5, 2.0, 1.5, 0.8, 1.2])
    for grain_speed in (0.0, -2e-4, 3e-4):
        trace, rho_ref, eta, f = _steady_trace(k, 5e-4, 1e5 + 50.0, 1e5, grain_speed)
        measured, expected, detail = steady_permeation_flux(trace, k, 5e-4, rho_ref, eta, 1e5 + 50.0)
        assert expected == pytest.approx(f, rel=1e-12)
        assert measured == pytest.approx(expected, rel=1e-9)
        assert detail["flux_spread_over_faces"] < 1e-9
        assert detail["p_squared_max_deviation_from_linear"] < 1e-9


def test_applied_force_errors_compare_the_refreshes_after_the_first():
    import math

    from coupling.verify import applied_force_errors

    expected = [9.0, -1.0, -2.0, -4.0]            # the start's entry has no applied force
    trace = {"applied_force_up_n": [-1.0, -2.0, -4.4], "expected_force_up_n": expected,
             "force_up_n": [9.0, -1.0, -2.0, -4.0]}
    applied, exp_last, err, own_err, refreshes = applied_force_errors(trace)
    assert (applied, exp_last, refreshes, own_err) == (-4.4, -4.0, 3, 0.0)
    assert math.isclose(err, 0.1)
    none = applied_force_errors({"applied_force_up_n": [], "expected_force_up_n": [1.0],
                                 "force_up_n": [1.0]})
    assert math.isnan(none[0]) and none[2] == math.inf and none[3] is None and none[4] == 0
