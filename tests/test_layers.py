"""The layers of README's Layout, enforced: continuum ← dem ← coupling ← validation.

The contracts are written once, in pyproject.toml's ``[tool.importlinter]``; ``lint-imports``
(import-linter, which reads every import statement, those inside functions included) checks
them and names the chain of any import that breaks one. The other tests here keep the
contracts honest: they must catch a planted violation, every validation module must be
classified as analysis or application, and dem must not name a higher layer in a string
(where no import checker can see it).
"""
import ast
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import grimp
import importlinter.cli

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("continuum", "dem", "coupling", "validation")


def _lint_imports(root: Path) -> subprocess.CompletedProcess:
    # in a child, so that it reads the packages under ``root`` (a copy, in one test)
    code = f"import sys, {importlinter.cli.__name__} as cli; sys.exit(cli.lint_imports(no_cache=True))"
    env = dict(os.environ, PYTHONPATH=str(root))
    return subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True,
                          text=True, timeout=300)


def test_import_contracts_are_kept():
    proc = _lint_imports(ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 broken" in proc.stdout


def test_a_forbidden_import_breaks_the_contract_with_its_chain(tmp_path):
    """dem naming coupling (even inside a function) must fail the check, chain shown."""
    for name in PACKAGES:
        shutil.copytree(ROOT / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    config = tmp_path / "dem" / "config.py"
    config.write_text(config.read_text() + "\n\ndef _planted():\n    import coupling.hook\n")
    proc = _lint_imports(tmp_path)
    assert proc.returncode != 0
    assert "BROKEN" in proc.stdout and "dem.config -> coupling.hook" in proc.stdout, proc.stdout


def test_every_validation_module_is_analysis_or_application():
    """A new validation module must be listed in the contract (pyproject.toml) on one side."""
    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    analysis = next(c for c in contracts if c["type"] == "forbidden")
    application = {m for m in analysis["forbidden_modules"] if m.startswith("validation.")}
    classified = set(analysis["source_modules"]) | application
    modules = {m for m in grimp.build_graph("validation").modules if m != "validation"}
    assert modules == classified, sorted(modules ^ classified)


def import_cycles(edges) -> list:
    """The groups of nodes that import each other, directly or through others (each group
    a sorted list; none in a graph without cycles). ``edges``: {node: set of imported nodes}."""
    def reachable(start):
        seen, todo = set(), [start]
        while todo:
            for nxt in edges.get(todo.pop(), ()):
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return seen

    reach = {node: reachable(node) for node in edges}
    groups = {frozenset({n} | {m for m in reach[n] if n in reach.get(m, ())}) for n in edges if n in reach[n]}
    return sorted(sorted(g) for g in groups)


def package_graphs():
    """{module: imported modules} and {folder: imported folders} of granpipe (grimp)."""
    graph = grimp.build_graph(*PACKAGES)
    files, folders = {}, {}
    for module in graph.modules:
        for imported in graph.find_modules_directly_imported_by(module):
            files.setdefault(module, set()).add(imported)
            a, b = module.rpartition(".")[0] or module, imported.rpartition(".")[0] or imported
            if a != b:
                folders.setdefault(a, set()).add(b)
    return files, folders


def test_cycle_finder_finds_a_cycle():
    assert import_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert import_cycles({"a": {"b"}, "b": set()}) == []


def test_no_cycle_between_files_or_folders():
    files, folders = package_graphs()
    assert import_cycles(files) == []
    assert import_cycles(folders) == []


def test_dem_names_no_higher_layer_even_in_a_string():
    """Coupling reaches dem as hook objects passed in: no dotted path to it in dem's code."""
    offenders = []
    for path in sorted((ROOT / "dem").glob("*.py")):
        tree = ast.parse(path.read_text())
        docstrings = {id(node.body[0].value) for node in ast.walk(tree)
                      if isinstance(node, (ast.Module, ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef))
                      and node.body and isinstance(node.body[0], ast.Expr)
                      and isinstance(node.body[0].value, ast.Constant)}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                    and id(node) not in docstrings
                    and any(f"{pkg}." in node.value or f"{pkg}:" in node.value
                            for pkg in ("coupling", "validation"))):
                offenders.append(f"{path.name}:{node.lineno}: {node.value!r}")
    assert offenders == []
