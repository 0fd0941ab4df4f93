"""The package as a user installs it: the analysis library without the models' dependencies, a wheel
that carries the shipped models, and a package list that names every package."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import textwrap
import tomllib
import zipfile
from pathlib import Path

import pytest
from setuptools import find_packages

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
#: what the analysis library may need; everything else is an extra
CORE = {"numpy", "scipy", "xarray", "h5netcdf", "h5py", "numba", "threadpoolctl", "tqdm"}
#: the extras' packages, which `import cabra_analysis` and its metrics must run without
EXTRAS_ONLY = ("torch", "safetensors", "matplotlib", "seaborn", "dask", "distributed", "DSA", "sklearn", "mujoco")


def _name(requirement: str) -> str:
    return re.match(r"[A-Za-z0-9_.-]+", requirement).group(0).lower()


def test_the_package_list_names_every_package():
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    found = set(find_packages(str(ROOT), include=["cabra_models*", "cabra_analysis*", "figures*"]))
    assert listed == found | {"cabra_models.shipped"}, (
        f"pyproject.toml [tool.setuptools] packages: add {sorted(found - listed)}, remove "
        f"{sorted(listed - found - {'cabra_models.shipped'})}")
    assert PYPROJECT["tool"]["setuptools"]["package-dir"]["cabra_models.shipped"] == "data"


def test_the_core_dependencies_are_the_analysis_librarys():
    assert {_name(r) for r in PYPROJECT["project"]["dependencies"]} == CORE
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert any(_name(r) == "torch" for r in extras["models"])
    assert {"matplotlib", "seaborn"} <= {_name(r) for r in extras["figures"]}
    assert any(_name(r) == "dask" for r in extras["sweeps"])


BLOCKER = textwrap.dedent("""
    import sys
    for name in sys.argv[1].split(","):  # as if not installed: import fails, find_spec gives None
        sys.modules[name] = None
""")


def test_the_analysis_library_runs_without_the_extras():
    code = BLOCKER + textwrap.dedent("""
        import pkgutil, importlib, numpy as np
        import cabra_analysis
        for mod in pkgutil.walk_packages(cabra_analysis.__path__, "cabra_analysis."):
            importlib.import_module(mod.name)
        from cabra_analysis import dsa
        from cabra_analysis.rank import effective_rank_np
        rng = np.random.default_rng(0)
        X = rng.standard_normal((3, 40, 5)).cumsum(1)
        assert effective_rank_np(X.reshape(-1, 5)) > 0
        d = dsa.compare({"a": X, "b": X[..., ::-1]}, n_delays=3, rank=6, progress=False)
        assert float(d.sel(task="a", task_other="b")) < 1e-6
        try:
            import cabra_models.persistence.zoo
        except ImportError as err:
            assert 'pip install "cabra[models]"' in str(err), err
        else:
            raise AssertionError("cabra_models imported without torch")
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code, ",".join(EXTRAS_ONLY)], capture_output=True, text=True,
                         cwd=ROOT, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from this working tree (a copy, so the build leaves nothing here)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    keep = {"cabra_models", "cabra_analysis", "figures", "data", "pyproject.toml", "README.md", "LICENSE"}
    src.mkdir()
    for name in keep:
        (shutil.copytree if (ROOT / name).is_dir() else shutil.copy2)(
            ROOT / name, src / name, **({"ignore": shutil.ignore_patterns("__pycache__")}
                                         if (ROOT / name).is_dir() else {}))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w",
                    str(tmp / "dist"), str(src)], check=True, capture_output=True)
    (whl,) = (tmp / "dist").glob("cabra-*.whl")
    return whl


def test_the_wheel_carries_the_shipped_models_and_declares_only_the_core(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        meta = next(z.read(n).decode() for n in names if n.endswith(".dist-info/METADATA"))
    for f in ("teacher/weights.safetensors", "teacher/manifest.json", "student/weights.safetensors",
              "student/manifest.json", "transfer/transfer.nc"):
        assert f"cabra_models/shipped/{f}" in names, f
    assert "cabra_models/py.typed" in names and "cabra_analysis/py.typed" in names
    assert not any(n.startswith(("tests/", "resume/", "runs/")) for n in names)
    core = [line.split(":", 1)[1].strip() for line in meta.splitlines()
            if line.startswith("Requires-Dist:") and "extra ==" not in line]
    assert {_name(r) for r in core} == CORE
    assert re.search(r"^License-Expression: MIT$", meta, re.M)


def test_an_installed_wheel_loads_both_shipped_models(wheel, tmp_path):
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target),
                    str(wheel)], check=True, capture_output=True)
    code = textwrap.dedent(f"""
        import cabra_models, cabra_analysis, figures
        from cabra_models.persistence import zoo
        assert cabra_models.__file__.startswith({str(target)!r}), cabra_models.__file__
        assert zoo.DATA_DIR == zoo.Path({str(target)!r}) / "cabra_models" / "shipped", zoo.DATA_DIR
        teacher, student = zoo.load_teacher(), zoo.load_student()
        print(type(teacher).__name__, type(student).__name__, cabra_models.__version__)
    """)
    env = {k: v for k, v in os.environ.items() if k != "CABRA_DATA"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                         env={**env, "PYTHONPATH": str(target), "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split()[:2] == ["Teacher", "Student"]
