"""``granpipe continuum run`` / ``sweep``: JSON output, files, and bad input."""
import dataclasses
import json
import subprocess
import sys

import pytest

from continuum import bubble_cli
from continuum.params import (ADVECTION_SCHEMES, AMPLIFICATION_DEFINITIONS, DIFFUSIVITY_MODES,
                              PRESSURE_AMPLITUDE_RULES, BubbleParams)
from validation.cli import main

SHORT = ["--duration-s", "0.01", "--snapshot-times-s", "0,0.005,0.01", "--transient-s", "0.003"]


def test_option_table_matches_the_dataclass():
    fields = {f.name: f.default for f in dataclasses.fields(BubbleParams)}
    table = {name: (kind, default) for name, kind, default, _ in bubble_cli.PARAM_OPTIONS}
    assert list(table) == list(fields)
    for name, (kind, default) in table.items():
        assert default == fields[name], name
        expected = {bool: "bool", int: "int", float: "float", tuple: "list", str: "choice"}
        assert kind == expected[type(fields[name])], name
    assert bubble_cli.PARAM_CHOICES == {
        "pressure_amplitude_rule": PRESSURE_AMPLITUDE_RULES,
        "diffusivity_mode": DIFFUSIVITY_MODES,
        "amplification_definition": AMPLIFICATION_DEFINITIONS,
        "advection_scheme": ADVECTION_SCHEMES}


def test_run_json_holds_every_parameter_and_output(capsys):
    status = main(["continuum", "run", "--json", "--J", "300", "--profile-width-m", "0.04",
                   "--diffusion-in-flowing-region", "true"] + SHORT)
    assert status == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"params", "summary", "snapshots", "series"}
    assert out["params"]["J"] == 300.0 and out["params"]["profile_width_m"] == 0.04
    for name in BubbleParams.field_names():
        assert name in out["params"]
    for key in ("amplification_pa_per_m", "velocity_ratio", "pressure_ratio", "deficit_ratio",
                "distance_m", "front_speed_final_m_s", "deficit_conservation_error"):
        assert key in out["summary"]
    assert out["snapshots"]["time_s"] == [0.0, 0.005, 0.01]


def test_run_out_writes_json_and_figures(tmp_path, capsys):
    status = main(["continuum", "run", "--out", str(tmp_path / "paper")] + SHORT)
    assert status == 0
    printed = capsys.readouterr().out
    assert "ΔA_p/Δz" in printed and str(tmp_path / "paper") in printed
    names = sorted(p.name for p in (tmp_path / "paper").iterdir())
    assert names == sorted(["bubble_run.json", "bubble_profiles.png", "bubble_profiles.csv",
                            "bubble_front.png", "bubble_front.csv", "bubble_isentrope.png",
                            "bubble_isentrope.csv"])
    saved = json.loads((tmp_path / "paper" / "bubble_run.json").read_text())
    assert len(saved["files"]) == 7


def test_bad_input_is_one_line_naming_the_parameter(capsys):
    status = main(["continuum", "run", "--c-max", "1.3"])
    assert status == 2
    err = capsys.readouterr().err
    assert "'--c-max' = 1.3" in err and "allowed" in err      # the flag, not the field


def test_sweep_json(capsys):
    status = main(["continuum", "sweep", "--json", "--J", "0:450:2"] + SHORT)
    assert status == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_runs"] == 2
    (line,) = out["lines"]
    assert line["axis"] == "J" and line["values"] == [0.0, 450.0]
    assert len(line["amplification_pa_per_m"]) == 2


def test_console_script_runs_in_a_subprocess(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "validation.cli", "continuum", "run", "--json"]
                          + SHORT, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["summary"]["distance_m"] > 0.0
    assert "bubble run" in proc.stderr          # progress goes to stderr, not stdout


@pytest.mark.parametrize("argv", [["continuum", "run", "--help"], ["continuum", "sweep", "--help"]])
def test_help(argv, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 0
    assert "--profile-width-m" in capsys.readouterr().out


def test_run_takes_a_preset_and_options_override_it(capsys):
    status = main(["continuum", "run", "--json", "--preset", "paper", "--transient-s", "0.004"]
                  + SHORT[:4])
    assert status == 0
    params = json.loads(capsys.readouterr().out)["params"]
    assert params["profile_width_m"] == 0.08 and params["profile_centre_m"] == 0.04
    assert params["transient_s"] == 0.004                      # the option wins
    assert params["domain_above_front_m"] == pytest.approx(1.5)  # sized to the wider taper


def test_bad_preset_is_one_line(capsys):
    assert main(["continuum", "sweep", "--preset", "nope", "--J", "0,1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'preset' = 'nope'" in err[0]
