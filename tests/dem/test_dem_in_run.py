"""Hooks called from inside LIGGGHTS' runs (dem/callback.py, ``fix external pf/callback``).

The in-run path must give exactly what the chunked ``run N`` path gives for a hook that only
watches (same steps, same positions: a step's positions are final by its ``post_force``), must
leave the beads' dynamics untouched (the fix's own force array stays zero), and must turn an
exception raised inside the run into that exception once the run returns."""
import numpy as np
import pytest

from dem.config import config_from_mapping
from dem.run import IN_RUN_ENV, run_section_inprocess

TINY = {"material": {"diameters_m": [0.5e-3, 0.55e-3], "number_weights": [0.5, 0.5]},
        "geometry": {"section_length_m": 4e-3, "aperture_m": 2.6e-3},
        "time": {"rayleigh_fraction": 0.3},
        "protocol": {"settle_min_s": 0.004, "settle_velocity_m_s": 0.02, "static_s": 4e-4,
                     "flow_s": 3e-3},
        "output": {"snapshot_interval_s": 0.0}}


class Watcher:
    """Records (step, time, Σz, Σ|v_z| of all beads) every 3 steps; changes nothing."""

    name = "watcher"
    stages = frozenset({"static", "flow"})
    in_run = True

    def __init__(self, fail_after=None):
        self.interval_steps = 3
        self.rows = []
        self.fail_after = fail_after

    def commands(self):
        return []

    def start(self, engine, time_s, run_dir):
        self.start_step = engine.step

    def after_steps(self, engine, step, time_s):
        if self.fail_after is not None and len(self.rows) >= self.fail_after:
            raise ValueError(f"watcher: deliberate failure at step {step}")
        x = engine.positions()
        self.rows.append((int(step), float(time_s), float(np.sum(x[:, 2])), engine.nlocal))

    def finish(self, run_dir):
        return {"rows": self.rows}


@pytest.mark.engine
def test_in_run_hook_sees_what_the_chunked_loop_sees(tmp_path, monkeypatch):
    cfg = config_from_mapping(TINY)
    cache = tmp_path / "cache"
    runs = {}
    for mode in ("1", "0"):
        monkeypatch.setenv(IN_RUN_ENV, mode)
        hook = Watcher()
        s = run_section_inprocess(cfg, tmp_path / f"run{mode}", hooks=[hook], cache_dir=cache)
        assert s["hooks_in_run"] is (mode == "1")
        runs[mode] = (np.array(hook.rows), s)
    inside, chunked = runs["1"][0], runs["0"][0]
    steps = inside[:, 0]
    # every 3 steps from each stage's start, nothing twice (a run's setup repeats a step)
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
def test_exception_inside_a_run_is_raised_when_the_run_returns(tmp_path, monkeypatch):
    monkeypatch.setenv(IN_RUN_ENV, "1")
    hook = Watcher(fail_after=5)
    with pytest.raises(ValueError, match="deliberate failure"):
        run_section_inprocess(config_from_mapping(TINY), tmp_path / "run", hooks=[hook],
                              cache_dir=tmp_path / "cache")
    assert len(hook.rows) == 5                   # later calls of that run were skipped

