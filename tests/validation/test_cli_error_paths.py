"""Exit statuses of the CLI's failure paths (issue 15's untested list), in-process with the
long parts replaced: an engine failure in ``dem run`` and ``demo`` (3), ``verify`` with a
failing check (1), ``--resume`` without a checkpoint (starts afresh, says so), an OSError
(disk full) as one line (1), an interrupt (128 + signal)."""
import errno
import signal
from pathlib import Path

import pytest

from validation.cli import Interrupted, main

ROOT = Path(__file__).resolve().parents[2]
TINY = str(ROOT / "examples" / "dem_tiny.toml")


def _engine_failure(*args, **kwargs):
    from dem.worker import EngineError
    raise EngineError("LIGGGHTS worker died (exit status 1)", "ERROR: Lost atoms: original 5511 current 5510",
                      "[log.liggghts]\nERROR: Lost atoms", 1)


def test_dem_run_engine_failure_exits_3(tmp_path, monkeypatch, capsys):
    import validation.sections
    monkeypatch.setattr(validation.sections, "run_section", _engine_failure)
    assert main(["dem", "run", TINY, "--out", str(tmp_path / "r"), "--quiet"]) == 3
    err = capsys.readouterr().err
    assert "granpipe dem run: engine failed" in err and "Lost atoms" in err


def test_dem_run_checkpointed_engine_failure_exits_3(tmp_path, monkeypatch, capsys):
    import validation.sections
    monkeypatch.setattr(validation.sections, "run_section", _engine_failure)
    assert main(["dem", "run", TINY, "--out", str(tmp_path / "r"), "--quiet",
                 "--checkpoint-every-s", "0.01"]) == 3


def test_demo_engine_failure_exits_3(tmp_path, monkeypatch, capsys):
    import validation.demo
    monkeypatch.setattr(validation.demo, "run_demo", _engine_failure)
    assert main(["demo", "--out", str(tmp_path / "demo")]) == 3
    assert "granpipe demo: engine failed" in capsys.readouterr().err


def test_verify_with_a_failing_check_exits_1(monkeypatch, capsys):
    import validation.verify
    from validation.verify import CheckResult
    bad = [CheckResult("1 pressure diffusion, fitted D", 0.5, 0.4, 0.05, False, 0.1, "m²/s"),
           CheckResult("2 steady permeation, mass flux", 1.0, 1.0, 0.01, True, 0.1, "kg/(m² s)")]
    monkeypatch.setattr(validation.verify, "run_verify", lambda **kw: bad)
    assert main(["verify", "--quick"]) == 1
    out = capsys.readouterr().out
    assert "FAIL  1 pressure diffusion" in out and "SOME CHECKS FAILED" in out


def test_resume_without_a_checkpoint_starts_afresh_and_says_so(tmp_path, monkeypatch, capsys):
    import validation.sections
    seen = {}

    def fake(cfg, run_dir, how, **kw):
        seen["how"] = how
        return {"settled": {"n_beads": 1, "packing_fraction": 0.58}, "outlet": {}}

    monkeypatch.setattr(validation.sections, "run_section", fake)
    assert main(["dem", "run", TINY, "--out", str(tmp_path / "r"), "--resume", "--quiet"]) == 0
    assert "no checkpoint in" in capsys.readouterr().err and seen["how"].resume is True


def test_a_full_disk_is_one_line_exit_1(tmp_path, monkeypatch, capsys):
    import validation.sections

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "r" / "summary.json"))

    monkeypatch.setattr(validation.sections, "run_section", full)
    assert main(["dem", "run", TINY, "--out", str(tmp_path / "r"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"granpipe: error: No space left on device: {tmp_path / 'r' / 'summary.json'}"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupt_exits_128_plus_the_signal(tmp_path, monkeypatch, capsys, sig):
    import validation.sections

    def interrupted(*args, **kwargs):
        raise Interrupted(sig)

    monkeypatch.setattr(validation.sections, "run_section", interrupted)
    assert main(["dem", "run", TINY, "--out", str(tmp_path / "r"), "--quiet"]) == 128 + sig
    assert f"interrupted by {sig.name}" in capsys.readouterr().err


@pytest.mark.engine
def test_an_in_process_run_stops_at_its_time_limit(tmp_path, monkeypatch):
    """An in-process run's wall-time limit ($GRANPIPE_RUN_TIMEOUT_S, or timeout_s=): the
    settle of a fresh 3 mm bed takes ≈ 15 s, a limit of 2 s ends it with RunTimeout (through
    the worker: EngineError naming it), long before the worker's own timeout."""
    import time

    from dem.worker import EngineError
    from validation.sections import Launch, load_config, run_section

    monkeypatch.setenv("GRANPIPE_RUN_TIMEOUT_S", "2")
    t0 = time.monotonic()
    with pytest.raises(EngineError, match="RunTimeout: the run passed its wall-time limit"):
        run_section(load_config(TINY), tmp_path / "r", Launch(timeout_s=120), use_cache=False)
    assert time.monotonic() - t0 < 10          # interpreter start + 2 s + one settle chunk
