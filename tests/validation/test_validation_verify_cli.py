"""`granpipe verify` is registered and documented (the checks themselves run in
tests/validation/test_validation_verify.py, through the command)."""
import pytest

from validation.cli import build_parser


def test_verify_registered_with_help(capsys):
    parser = build_parser()
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args(["verify", "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for word in ("--quick", "--json", "diffusion", "momentum", "isentropic"):
        assert word in text
    args = parser.parse_args(["verify", "--quick", "--json"])
    assert args.quick and args.json and callable(args.handler)
