"""Test-wide settings: plots never need a display; CI refuses skips and counts engine tests.

In CI (``CI`` set to a true value, or ``pytest --refuse-skips``) a skipped test is a failed
test: LIGGGHTS, mpirun and Chromium are installed there, so a test that skips did not run
what it claims to check (STYLE.md: "a DEM test that skips in CI is a test that did not run").
``xfail`` stays as it is (an expected failure is a statement, not a missing program).

With ``GRANPIPE_TEST_TALLY=FILE`` the session writes FILE (JSON): the node ids of the
``engine`` tests that passed and whether the session was complete. ``.ci/run`` compares that
with the engine tests that exist (``pytest --collect-only -m engine``), so a README command
that deselects them (``-m "not engine"``, a subset of paths, ``-k``) fails CI.
"""
import json
import os

import matplotlib
import pytest

matplotlib.use("Agg")

_TRUE = {"1", "true", "yes", "on"}


def ci_refuses_skips(config) -> bool:
    """True in CI (``CI`` env true) or with ``--refuse-skips``."""
    return bool(config.getoption("refuse_skips")) or os.environ.get("CI", "").strip().lower() in _TRUE


def pytest_addoption(parser):
    parser.addoption("--refuse-skips", action="store_true", default=False,
                     help="report every skipped test as a failure (default in CI, CI=true)")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if report.skipped and not hasattr(report, "wasxfail") and ci_refuses_skips(item.config):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = (f"skipped in CI, where nothing may skip (tests/conftest.py): {reason}")
    if report.when == "call" and report.passed and item.get_closest_marker("engine") is not None:
        item.config._granpipe_engine_passed = getattr(item.config, "_granpipe_engine_passed", [])
        item.config._granpipe_engine_passed.append(item.nodeid)


def pytest_sessionfinish(session, exitstatus):
    path = os.environ.get("GRANPIPE_TEST_TALLY")
    if not path or hasattr(session.config, "workerinput"):
        return
    with open(path, "w") as fh:
        json.dump({"engine_passed": sorted(getattr(session.config, "_granpipe_engine_passed", [])),
                   "exitstatus": int(exitstatus)}, fh)
