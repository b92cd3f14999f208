"""`granpipe verify --quick` from a clean cache: the five coupled DEM + air physics checks pass.

Each check's tolerance is the issue's (D within 5 %, permeation flux within 1 %, momentum to
round-off, δp/δc and the front speed within 20 %, the 4 p₀ speed ratio ≈ 2 within 20 %); the
test asserts the verdicts and that each check ran in the regime it claims.
"""
import json
import subprocess
import sys

import pytest


@pytest.mark.engine
@pytest.mark.slow
@pytest.mark.timeout(1300)          # settles its beds from a clean cache: ≈ 10–15 min on 2 cores
def test_verify_quick_passes_every_check(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "validation.cli", "verify", "--quick", "--json",
                           "--out", str(tmp_path / "verify"), "--cache-dir", str(tmp_path / "cache")],
                          capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(proc.stdout)
    checks = {c["name"].split()[0]: c for c in report["checks"]}
    assert set(checks) == {"1", "2", "3", "4", "5a", "5b"}
    failed = [c["name"] for c in report["checks"] if not c["passed"]]
    assert not failed, failed
    # drained regime for the static checks, trapped for the air-controlled ones (SPEC §7)
    assert checks["1"]["regime_number"] < 1.0 and checks["4"]["regime_number"] > 10.0
    # every check applies the tolerance its docstring states (validation/verify.py)
    assert {k: c["tolerance"] for k, c in checks.items()} == {
        "1": 0.05, "2": 0.01, "3": 1e-9, "4": 0.2, "5a": 0.2, "5b": 0.2}
    assert checks["3"]["detail"]["refreshes"] >= 10
    assert "applied" in checks["3"]["name"]


def test_verify_pins_every_tolerance():
    """The tolerances the checks apply, each stated in validation/verify.py's docstring."""
    from validation import verify
    assert (verify.DIFFUSION_TOLERANCE, verify.PERMEATION_TOLERANCE, verify.MOMENTUM_TOLERANCE,
            verify.ISENTROPIC_TOLERANCE, verify.FRONT_TOLERANCE) == (0.05, 0.01, 1e-9, 0.2, 0.2)


@pytest.mark.engine
def test_check_3_measures_the_force_liggghts_applied(tmp_path):
    """Check 3's measurement on a 2 mm section: Σ f_z with the air minus without it, from
    LIGGGHTS' force array, equals π R² (p_bottom − p_top) to round-off (measured 8e-16), and
    is not zero (the engine did add it)."""
    import numpy as np

    from validation.verify import MOMENTUM_TOLERANCE, _run
    from dem.config import config_from_mapping

    section = {"material": {"youngs_modulus_pa": 1e6, "wall_youngs_modulus_pa": 1e6},
               "geometry": {"section_length_m": 2e-3, "headroom_m": 2e-3},
               "protocol": {"static_s": 1e-4, "flow_s": 0.0, "settle_min_s": 0.01},
               "output": {"snapshot_interval_s": 0.0}}
    dt = config_from_mapping(section, load_extensions=False).timestep_s
    air = {"thermodynamics": "isothermal", "top_pressure_pa": 1e5 + 50.0,
           "sample_interval_s": 10 * dt}
    s = _run(section, tmp_path / "run", air, {"measure_applied_force": True}, "check 3",
             str(tmp_path / "cache"))
    tr = s["air"]["trace"]
    applied = np.array(tr["applied_force_up_n"])
    expected = np.array(tr["expected_force_up_n"])[-len(applied):]
    assert len(applied) >= 10
    # 50 Pa over π (1.5 mm)² = 3.53e-4 N, downward (the top is pressurised)
    assert applied[-1] == pytest.approx(-3.53e-4, rel=0.01)
    assert np.max(np.abs(applied - expected)) <= MOMENTUM_TOLERANCE * np.max(np.abs(expected))
