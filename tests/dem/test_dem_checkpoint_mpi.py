"""np = 2 (mpirun, domain decomposition along z, air bins summed over ranks) against np = 1 on
a tiny coupled section started from the same settled bed.

Both runs start from one packing (the np = 1 run's cached restart, offered to the np = 2 run
under its own cache key), so every difference comes from the parallel run itself. Serial and
parallel runs sum forces in different orders, and a granular flow amplifies round-off
chaotically, so the comparison is statistical: the settled bed measured through the
gather-over-ranks path must agree to round-off; after the flow, the air-coupled
observables (binned particle fraction, pressure, mass discharged) must agree within the
bead-scale noise of a 200-bead section (one bead in a 1 mm bin of a 3 mm tube is
Δc ≈ 0.004 × a few beads; a bead's mass against the discharged mass).
"""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from dem.mpirun import mpirun_command
from dem.run import DECK_VERSION
from validation.sections import Launch, config_from_mapping, run_section

TINY = {"material": {"diameters_m": [0.5e-3, 0.55e-3], "number_weights": [0.5, 0.5]},
        "geometry": {"section_length_m": 4e-3, "aperture_m": 2.6e-3},
        "time": {"rayleigh_fraction": 0.3},
        "protocol": {"settle_min_s": 0.005, "settle_velocity_m_s": 0.02, "static_s": 0.002, "flow_s": 0.03},
        "output": {"snapshot_interval_s": 0.0},
        "air": {"bin_width_m": 1e-3, "coupling_interval_steps": 10}}


def test_mpirun_command_decomposes_and_yields():
    cmd = mpirun_command(2, "/x")
    assert cmd[:2] == [cmd[0], "--allow-run-as-root"] and "-np" in cmd and cmd[-2:] == ["dem.mpirun", "/x"]
    assert "mpi_yield_when_idle" in cmd


@pytest.mark.engine
@pytest.mark.slow
def test_np2_matches_np1_from_the_same_bed(tmp_path):
    cfg = config_from_mapping(TINY)
    cache = tmp_path / "cache"
    s1 = run_section(cfg, tmp_path / "np1", cache_dir=cache)
    k1 = cfg.packing_key({"deck_version": DECK_VERSION, "nprocs": 1})
    k2 = cfg.packing_key({"deck_version": DECK_VERSION, "nprocs": 2})
    for ext in (".restart", ".json"):
        shutil.copy(cache / f"{k1}{ext}", cache / f"{k2}{ext}")
    s2 = run_section(cfg, tmp_path / "np2", Launch(np=2), cache_dir=cache)
    assert s2["from_cache"] and s2["packing_key"] == k2
    log = (tmp_path / "np2" / "log.liggghts").read_text()
    assert "1 by 1 by 2 MPI processor grid" in log          # decomposed along z
    # … and both ranks own beads (the box top came down to the column after settling; with
    # the loose fill's box the upper rank was empty and the run serial in all but name)
    per_rank = s2["beads_per_rank"]
    assert len(per_rank) == 2 and sum(per_rank) == s1["settled"]["n_beads"]
    assert min(per_rank) > 0.25 * s1["settled"]["n_beads"]

    st1, st2 = s1["settled"], s2["settled"]
    assert st1["n_beads"] == st2["n_beads"]
    assert st2["packing_fraction"] == pytest.approx(st1["packing_fraction"], rel=1e-12)
    # the static stage already runs decomposed: forces summed in another order, amplified by
    # the contact network; the base load (mean of the stage's last quarter) agrees statistically
    assert st2["apparent_mass_ratio"] == pytest.approx(st1["apparent_mass_ratio"], rel=0.02)

    f1, f2 = np.load(tmp_path / "np1" / "fields.npz"), np.load(tmp_path / "np2" / "fields.npz")
    assert np.array_equal(f1["time_s"], f2["time_s"])
    # air bins summed over ranks: at the first sample (same bed) c and p agree to round-off
    assert np.allclose(f1["particle_fraction"][0], f2["particle_fraction"][0], atol=1e-9)
    # after the flow: time-mean profiles within bead-scale noise
    c1, c2 = f1["particle_fraction"].mean(axis=0), f2["particle_fraction"].mean(axis=0)
    assert np.abs(c1 - c2).max() < 0.02
    dp1, dp2 = f1["pressure_pa"] - f1["p0_pa"], f2["pressure_pa"] - f2["p0_pa"]
    scale = max(np.abs(dp1).max(), 1e-3)
    assert np.abs(dp1.mean(axis=0) - dp2.mean(axis=0)).max() < 0.25 * scale
    bead_kg = 2500 * np.pi / 6 * (0.55e-3) ** 3
    m1, m2 = s1["outlet"]["mass_out_total_kg"], s2["outlet"]["mass_out_total_kg"]
    assert m1 > 5 * bead_kg                                  # beads did leave
    assert abs(m1 - m2) <= 3 * bead_kg
    assert json.loads((tmp_path / "np2" / "summary.json").read_text())["air"]["n_refresh"] == s1["air"]["n_refresh"]


def test_mpirun_session_keeps_the_callers_autogroup_nice():
    """mpirun's own session is a new autogroup (nice 0): it gets the caller's nice instead."""
    import subprocess
    import sys

    from dem.mpirun import autogroup_nice, keep_autogroup_nice

    mine = autogroup_nice()           # None without autogroups: then nothing to keep
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"],
                             start_new_session=True)
    try:
        keep_autogroup_nice(child.pid)           # never raises
        assert autogroup_nice(child.pid) == mine
    finally:
        child.kill()
        child.wait()


def test_autogroup_nice_reads_the_default_group_as_nice_0(monkeypatch):
    """The boot-time default group (an empty /proc file, as under some container runtimes) is
    the root task group, at nice 0's weight; a new session then matches it, and needs nothing."""
    from pathlib import Path

    from dem.mpirun import autogroup_nice

    for text, nice in (("", 0), ("/autogroup-57 nice -10\n", -10), ("garbled", None)):
        monkeypatch.setattr(Path, "read_text", lambda self, text=text: text)
        assert autogroup_nice() == nice
