"""Every third-party import in the packages, tests, benchmarks and examples is declared.

A test that needs a package only installed by hand passes on that machine and fails on a new
one; deptry reads every import of the tree and compares it with pyproject.toml's
dependencies, so this class of fault fails here, on any machine.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _deptry(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "deptry", "."], cwd=root, capture_output=True,
                          text=True, timeout=120)


def test_every_third_party_import_is_declared():
    out = _deptry(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr


def test_an_undeclared_import_in_tests_or_benchmarks_is_caught(tmp_path):
    """The check itself can fail: the same tree plus one import of an undeclared package."""
    copy = tmp_path / "tree"
    shutil.copytree(ROOT, copy, ignore=shutil.ignore_patterns(".git", "__pycache__", "runs",
                                                              "*.egg-info"))
    for folder in ("tests", "benchmarks"):
        (copy / folder / "uses_undeclared.py").write_text("import requests_oauthlib\n")
        out = _deptry(copy)
        assert out.returncode != 0
        assert "requests_oauthlib" in out.stdout + out.stderr
        (copy / folder / "uses_undeclared.py").unlink()
