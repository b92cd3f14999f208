"""CI cannot be fooled: a skip fails in CI, and missing engine tests fail .ci/run."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _pytest(tmp_path, env_extra, *args):
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "GRANPIPE_TEST_TALLY")}
    env.update(env_extra)
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)


def _suite(tmp_path):
    shutil.copy(ROOT / "tests" / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_x.py").write_text(
        "import pytest\n"
        "@pytest.mark.skipif(True, reason='program missing')\n"
        "def test_skipped():\n    pass\n"
        "def test_plain():\n    pytest.skip('not here')\n"
        "@pytest.mark.xfail(reason='known')\n"
        "def test_xfail():\n    assert False\n"
        "@pytest.mark.engine\n"
        "def test_engine():\n    pass\n")
    (tmp_path / "pytest.ini").write_text("[pytest]\nmarkers =\n    engine: e\n")


def test_skips_fail_in_ci_and_pass_outside(tmp_path):
    _suite(tmp_path)
    outside = _pytest(tmp_path, {})
    assert outside.returncode == 0, outside.stdout
    ci = _pytest(tmp_path, {"CI": "true"})
    assert ci.returncode == 1, ci.stdout
    # skipif (setup) → error, pytest.skip (call) → failed; xfail untouched
    assert "1 failed" in ci.stdout and "1 error" in ci.stdout and "1 xfailed" in ci.stdout
    assert "skipped in CI" in ci.stdout
    assert _pytest(tmp_path, {}, "--refuse-skips").returncode == 1


def test_tally_counts_passed_engine_tests(tmp_path):
    _suite(tmp_path)
    tally = tmp_path / "tally.json"
    _pytest(tmp_path, {"GRANPIPE_TEST_TALLY": str(tally)}, "-m", "not engine")
    assert json.loads(tally.read_text())["engine_passed"] == []
    _pytest(tmp_path, {"GRANPIPE_TEST_TALLY": str(tally)})
    assert json.loads(tally.read_text())["engine_passed"] == ["test_x.py::test_engine"]


def test_engine_tally_refuses_a_session_without_the_engine_tests(tmp_path):
    tally = tmp_path / "tally.json"
    tally.write_text(json.dumps({"engine_passed": ["tests/dem/test_dem_engine.py::nothing"],
                                 "exitstatus": 0}))
    out = subprocess.run([sys.executable, str(ROOT / ".ci" / "engine_tally.py"), str(tally)],
                         capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert out.returncode == 1 and "engine tests did not run" in out.stderr, out.stderr
    missing = subprocess.run([sys.executable, str(ROOT / ".ci" / "engine_tally.py"),
                              str(tmp_path / "absent.json")], capture_output=True, text=True,
                             timeout=60)
    assert missing.returncode == 1 and "no test tally" in missing.stderr


def test_a_test_has_a_time_limit():
    import tomllib
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    assert 0 < int(cfg["timeout"]) <= 600


def test_ci_run_sets_ci_and_checks_the_engine_tally():
    """.ci/run refuses skips (CI=true) and fails when engine tests did not run."""
    text = (ROOT / ".ci" / "run").read_text()
    assert 'export CI="${CI:-true}"' in text and "GRANPIPE_TEST_TALLY" in text
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert lines[-1].startswith("GRANPIPE_TEST_TALLY= python3 .ci/engine_tally.py")
