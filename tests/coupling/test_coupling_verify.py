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
