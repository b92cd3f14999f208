"""CLI of the full-tube model: ``granpipe continuum tube``."""
import argparse
import json

import numpy as np
import pytest

from continuum import tube_cli


def _tube_parser():
    parser = argparse.ArgumentParser(prog="granpipe continuum")
    tube_cli.register(parser.add_subparsers(dest="cmd", required=True))
    return parser


def test_tube_cli_json_files_and_figures(tmp_path, capsys):
    out = tmp_path / "run"
    args = _tube_parser().parse_args(["tube", "--length", "0.3", "--duration", "0.06",
                                      "--frame-interval", "0.002", "--json", "--out", str(out)])
    assert args.handler(args) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)                   # exactly one JSON object on stdout
    assert "%" in captured.err                           # progress went to stderr
    assert summary["run"]["params"]["tube_length_m"] == 0.3
    assert summary["analysis"]["q_mean_m_s"] > 0.0
    for name in ("tube.npz", "analysis.json", "tube_spatiotemporal.png", "tube_probes.png",
                 "tube_heights.png", "tube_dp_dc_loop.png", "tube_darcy_flux.png",
                 "tube_outlet.png"):
        assert (out / name).stat().st_size > 0, name
    with np.load(out / "tube.npz") as data:
        assert data["particle_fraction"].shape == (31, 150)
        assert data["pressure_pa"].shape == (31, 150)


def test_tube_cli_through_granpipe_entry_point_and_bad_input(tmp_path, capsys):
    from validation.cli import main
    status = main(["continuum", "tube", "--length", "0.2", "--duration", "0.02",
                   "--no-figures", "--json"])
    assert status == 0
    assert json.loads(capsys.readouterr().out)["run"]["n_steps"] > 0
    status = main(["continuum", "tube", "--J", "-5", "--duration", "0.01"])
    assert status == 2
    err = capsys.readouterr().err
    assert "'--J' = -5" in err           # the flag the user typed, not mobility_prefactor
    status = main(["continuum", "tube", "--length", "0.2", "--duration", "0.02", "--no-figures",
                   "--json", "--outlet-law", "beverloo"])
    assert status == 0
    assert json.loads(capsys.readouterr().out)["run"]["params"]["outlet_law"] == "beverloo"
    status = main(["continuum", "tube", "--orifice-area", "2", "--duration", "0.01"])
    assert status == 2
    assert "'--orifice-area' = 2" in capsys.readouterr().err


def test_tube_compare_writes_the_mechanism_rows_of_the_table(tmp_path, capsys):
    # the whole case set on a short tube for a short time: checks the table machinery
    # (every case runs, every row of the SPEC §2 table and of the candidate mechanisms is
    # written from the measured rows), not the physics of a 0.3 m tube
    out = tmp_path / "cmp"
    args = _tube_parser().parse_args(["tube", "--compare", "--length", "0.3", "--duration", "0.08",
                                      "--frame-interval", "0.002", "--no-figures", "--json",
                                      "--out", str(out)])
    assert args.handler(args) == 0
    summary = json.loads(capsys.readouterr().out)
    from continuum.tube_tables import COMPARISON_CASES
    assert [r["case"] for r in summary["rows"]] == [c[0] for c in COMPARISON_CASES]
    late = next(r for r in summary["rows"] if r["sweep"] == "cycle_late")
    assert late["sim_time_s"] == pytest.approx(0.8)           # 10 × --duration
    assert late["analysed_from_s"] == pytest.approx(0.72)     # its last tenth
    md = (out / "comparison.md").read_text(encoding="utf-8")
    for key in ("(a) arch at the constriction", "(b) a closure with a flowing state",
                "(c) self-excited train", "mean Darcy flux nil", "T(δp) s", "longest stop s",
                "## The whole-tube cycle against SPEC §2", "mesh: the cycle under dz refinement",
                "the cycle persists"):
        assert key in md, key
    from continuum.tube_figures import plot_mechanisms
    png = plot_mechanisms(summary["rows"], tmp_path / "mech.png")
    assert png.stat().st_size > 0
