"""The layers and the lint hold: imports point down (import-linter's contracts in pyproject.toml)
and ruff finds nothing. Both read pyproject.toml, so the rules live in one place."""
from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _tool(name: str) -> str:
    path = shutil.which(name, path=str(Path(sys.executable).parent)) or shutil.which(name)
    if path is None:
        pytest.fail(f"{name} is not installed: pip install -e '.[test]'")
    return path


def test_imports_point_down_the_layers():
    run = subprocess.run([_tool("lint-imports"), "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    assert "BROKEN" not in run.stdout and run.stdout.count("KEPT") == len(contracts)


def test_ruff_finds_nothing():
    run = subprocess.run([_tool("ruff"), "check", "."], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]


def test_a_module_may_not_import_upwards(tmp_path):
    """The contract can fail: an import from the plant up into the networks is reported."""
    bad = ROOT / "cabra_models" / "plant" / "_upward_probe.py"
    bad.write_text("import cabra_models.networks.teacher\n")
    try:
        run = subprocess.run([_tool("lint-imports"), "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    finally:
        bad.unlink()
    assert run.returncode != 0 and "cabra_models.plant._upward_probe -> cabra_models.networks.teacher" in run.stdout


def test_the_packages_share_one_version_from_pyproject():
    import cabra_analysis
    import cabra_models

    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert cabra_models.__version__ == cabra_analysis.__version__ == declared
    for package in ("cabra_models", "cabra_analysis", "figures"):
        assert (ROOT / package / "py.typed").is_file()
