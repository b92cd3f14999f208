"""Fail unless every ``engine`` test that exists passed in the session that wrote TALLY.

Usage: ``python3 .ci/engine_tally.py TALLY`` (TALLY: the JSON tests/conftest.py writes when
``GRANPIPE_TEST_TALLY`` is set). The engine tests that exist are collected afresh here with
``pytest --collect-only -m engine tests``, independently of the command that ran them.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def existing_engine_tests(root: Path) -> set[str]:
    out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-m", "engine",
                          "-p", "no:cacheprovider", "tests"],
                         cwd=root, capture_output=True, text=True, check=False)
    ids = {line.strip() for line in out.stdout.splitlines() if "::" in line}
    if not ids:
        sys.exit(f".ci/engine_tally.py: collecting the engine tests failed:\n{out.stdout}{out.stderr}")
    return ids


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    root = Path(__file__).resolve().parent.parent
    try:
        tally = json.loads(Path(argv[1]).read_text())
    except (OSError, ValueError):
        print(f".ci/engine_tally.py: no test tally in {argv[1]}: did the test command run pytest "
              "with tests/conftest.py?", file=sys.stderr)
        return 1
    ran = set(tally.get("engine_passed", []))
    exist = existing_engine_tests(root)
    missing = sorted(exist - ran)
    if missing:
        print(f".ci/engine_tally.py: {len(missing)} of {len(exist)} engine tests did not run and "
              "pass, e.g.:\n  " + "\n  ".join(missing[:10]), file=sys.stderr)
        return 1
    print(f".ci/engine_tally.py: all {len(exist)} engine tests ran and passed", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
