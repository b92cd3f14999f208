"""granpipe report / closure / demo: argument handling and output contracts."""
import argparse
import json

import pytest

from validation import commands
from continuum.fields import save_fields
from validation.synthetic import SyntheticParams, synthetic_fields


def _parser():
    parser = argparse.ArgumentParser(prog="granpipe")
    commands.register(parser.add_subparsers(dest="command", required=True))
    return parser


def _run(argv):
    args = _parser().parse_args(argv)
    return args.handler(args)


def test_closure_json_is_one_object(tmp_path, capsys):
    save_fields(tmp_path, synthetic_fields(SyntheticParams(sigma_c=1e-3, sigma_v_m_s=1e-3,
                                                           sigma_p_pa=1.0)))
    assert _run(["closure", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert abs(out["closure"]["j_closure"] - 450.0) / 450.0 < 0.05
    (df,) = out["fronts"]["decompaction"]
    assert abs(df["speed_m_s"] - 5.4) / 5.4 < 0.05 and df["direction"] == "up"


def test_report_out_file_and_missing_run(tmp_path, capsys):
    save_fields(tmp_path / "run", synthetic_fields(SyntheticParams()))
    out = tmp_path / "elsewhere" / "r.html"
    assert _run(["report", str(tmp_path / "run"), "--out", str(out), "--no-continuum",
                 "--no-stability"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert out.is_file() and out.with_suffix(".md").is_file()
    assert _run(["closure", str(tmp_path / "missing")]) == 2
    assert "no fields file" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["report", "closure", "demo"])
def test_every_command_documents_itself(name, capsys):
    with pytest.raises(SystemExit) as info:
        _parser().parse_args([name, "--help"])
    assert info.value.code == 0
    assert "usage: granpipe" in capsys.readouterr().out
