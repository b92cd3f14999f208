"""Hooks called from inside LIGGGHTS' runs (dem/callback.py, ``fix external pf/callback``).

The in-run path must give exactly what the chunked ``run N`` path gives for a hook that only
watches (same steps, same positions: a step's positions are final by its ``post_force``), must
leave the beads' dynamics untouched (the fix's own force array stays zero), and must turn an
exception raised inside the run into that exception once the run returns."""
import os

import numpy as np
import pytest

from dem.config import config_from_mapping
from dem.run import IN_RUN_ENV
from dem.launcher import launch_section

TINY = {"material": {"diameters_m": [0.5e-3, 0.55e-3], "number_weights": [0.5, 0.5]},
        "geometry": {"section_length_m": 4e-3, "aperture_m": 2.6e-3},
        "time": {"rayleigh_fraction": 0.3},
        "protocol": {"settle_min_s": 0.004, "settle_velocity_m_s": 0.02, "static_s": 4e-4,
                     "flow_s": 3e-3},
        "output": {"snapshot_interval_s": 0.0}}


WATCHER_MODULE = '''
import numpy as np


class Watcher:
    """Records (step, time, Σz of the beads, nlocal) every 3 steps; changes nothing."""

    name = "watcher"
    stages = frozenset({"static", "flow"})
    in_run = True
    fail_after = None

    def __init__(self, section_config=None):
        self.interval_steps = 3
        self.rows = []

    def commands(self):
        return []

    def start(self, engine, time_s, run_dir):
        pass

    def after_steps(self, engine, step, time_s):
        if self.fail_after is not None and len(self.rows) >= self.fail_after:
            raise ValueError(f"watcher: deliberate failure at step {step}")
        x = engine.positions()
        self.rows.append((int(step), float(time_s), float(np.sum(x[:, 2])), engine.nlocal))

    def finish(self, run_dir):
        return {"rows": self.rows}


class FailingWatcher(Watcher):
    fail_after = 5
'''


@pytest.fixture
def watcher_path(tmp_path, monkeypatch):
    """The hooks live in a module the worker process can import (hooks are built there), and
    every run is in a worker: LIGGGHTS in the test process would initialise MPI in it, and an
    ``mpirun`` launched later by another test from this process then exits at once."""
    (tmp_path / "granpipe_test_watcher.py").write_text(WATCHER_MODULE)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        [str(tmp_path)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])))
    return "granpipe_test_watcher"


@pytest.mark.engine
def test_in_run_hook_sees_what_the_chunked_loop_sees(tmp_path, monkeypatch, watcher_path):
    cfg = config_from_mapping(TINY)
    cache = tmp_path / "cache"
    runs = {}
    for mode in ("1", "0"):
        monkeypatch.setenv(IN_RUN_ENV, mode)
        s = launch_section(cfg, tmp_path / f"run{mode}", cache_dir=cache,
                        hook_paths=[f"{watcher_path}:Watcher"])
        assert s["hooks_in_run"] is (mode == "1")
        runs[mode] = (np.array(s["watcher"]["rows"]), s)
    inside, chunked = runs["1"][0], runs["0"][0]
    steps = inside[:, 0]
    gaps = np.diff(steps)
    # every 3 steps from each stage's start: one longer gap (3 to 5) where the flow stage
    # begins, none shorter (a run's setup repeats the current step: not called twice)
    assert np.count_nonzero(gaps != 3) <= 1 and gaps.min() == 3 and gaps.max() < 6
    assert len(steps) == pytest.approx((TINY["protocol"]["static_s"] + TINY["protocol"]["flow_s"])
                                       / runs["1"][1]["dt_s"] / 3, abs=2)
    # the same steps, bit-identical positions: the in-run fix added no force of its own
    np.testing.assert_array_equal(inside, chunked)
    assert runs["1"][1]["outlet"]["mass_out_total_kg"] == runs["0"][1]["outlet"]["mass_out_total_kg"]


@pytest.mark.engine
def test_exception_inside_a_run_is_raised_when_the_run_returns(tmp_path, monkeypatch, watcher_path):
    monkeypatch.setenv(IN_RUN_ENV, "1")
    from dem.worker import EngineError

    with pytest.raises(EngineError, match="ValueError: watcher: deliberate failure at step") as err:
        launch_section(config_from_mapping(TINY), tmp_path / "run", cache_dir=tmp_path / "cache",
                    hook_paths=[f"{watcher_path}:FailingWatcher"])
    assert isinstance(err.value.__cause__, ValueError)      # the hook's own exception, unwrapped
    assert "run_section_inprocess" in str(err.value)         # raised by the run loop, not lost
