"""cabra_analysis and figures leave the caller's global settings as they found them.

Importing any module, calling the dsa-metric backend (which seeds torch) and rendering the
fast figures must not change torch's or numpy's global RNG, torch's thread counts,
matplotlib's rcParams or backend, the root logger, the warnings filters, numpy's error and
print settings or ``ctypes.pythonapi``. Imports and the backend are checked in a fresh
interpreter each: in this process the modules are already imported by other tests, and the
pytest logging handlers hide a ``logging.basicConfig`` run by a dependency.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent

# Run first in every probe: the third-party packages that our modules import, so that what
# their own imports do is not counted (scipy adds warnings filters, for one). Then the
# snapshot of every global setting we check, as JSON-able values.
PRELUDE = textwrap.dedent('''
    import ctypes, hashlib, json, logging, os, random, warnings
    import llvmlite.binding, numba, numpy as np, scipy.fft, scipy.linalg, scipy.optimize
    import scipy.ndimage, scipy.sparse, scipy.special, threadpoolctl, torch, torch.jit._trace, tqdm.auto, xarray
    import matplotlib as mpl, matplotlib.figure
    xarray.decode_cf(xarray.Dataset())  # xarray adds a warnings filter on its first decode of a file

    def snapshot():
        root = logging.getLogger()
        capsule = ctypes.pythonapi.PyCapsule_GetName
        return dict(
            torch_rng=hashlib.sha256(torch.get_rng_state().numpy().tobytes()).hexdigest(),
            torch_threads=torch.get_num_threads(),
            torch_interop_threads=torch.get_num_interop_threads(),
            torch_default_dtype=str(torch.get_default_dtype()),
            torch_deterministic=torch.are_deterministic_algorithms_enabled(),
            numpy_rng=hashlib.sha256(repr(np.random.get_state()).encode()).hexdigest(),
            python_rng=hashlib.sha256(repr(random.getstate()).encode()).hexdigest(),
            numpy_err=np.geterr(),
            numpy_print=repr(np.get_printoptions()),
            # raw values: reading rcParams["backend"] through [] would resolve (and import) it
            rc={k: repr(dict.__getitem__(mpl.rcParams, k)) for k in mpl.rcParams},
            root_logger=[root.level] + [type(h).__name__ for h in root.handlers],
            warnings=[repr(f) for f in warnings.filters],
            ctypes_pythonapi=[repr(capsule.restype), repr(capsule.argtypes)],
            environ=dict(os.environ),
        )

    def report(before, after, **extra):
        changed = {}
        for k in before:
            a, b = before[k], after[k]
            if a != b and isinstance(a, dict):  # only the entries that differ
                a, b = ({e: d.get(e) for e in set(a) | set(b) if a.get(e) != b.get(e)}
                        for d in (a, b))
            if a != b:
                changed[k] = [a, b]
        print(json.dumps(dict(changed=changed, **extra)))
''')


def probe(body: str, **env) -> dict:
    """Run PRELUDE + ``body`` (which calls ``report``) in a fresh interpreter; its JSON."""
    proc = subprocess.run(
        [sys.executable, "-c", PRELUDE + textwrap.dedent(body)], cwd=REPO_ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1", **env}, capture_output=True, text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_importing_every_module_changes_no_global_setting():
    out = probe('''
        import importlib, pkgutil
        torch.manual_seed(1234); np.random.seed(5)
        before = snapshot()
        names = []
        for pkg in ("cabra_analysis", "figures"):
            mod = importlib.import_module(pkg)
            names += [pkg] + [f"{pkg}.{m.name}" for m in pkgutil.iter_modules(mod.__path__)]
        for name in names:
            importlib.import_module(name)
        report(before, snapshot(), imported=names)
    ''')
    assert {"cabra_analysis.dsa", "cabra_analysis.bench", "figures.make_all",
            "figures.style", "figures.fig1_thalamocortical"} <= set(out["imported"])
    assert out["changed"] == {}


def test_dsa_metric_backend_changes_no_global_setting_and_ignores_the_callers_seed():
    # tiny data and 100 Adam steps instead of 1500: seconds, not a benchmark
    out = probe('''
        # environment variables that dsa-metric's dependencies set for themselves and need:
        # sklearn's KMP_INIT_AT_FORK on import, torch's TORCHINDUCTOR_CACHE_DIR on the first
        # optimizer (torch._dynamo); not ours to undo
        import sklearn, torch._dynamo
        torch.manual_seed(1234); np.random.seed(5)
        before = snapshot()
        from cabra_analysis import dsa, rollouts

        ds = rollouts.synthetic_rollouts(n_tasks=2, n_conditions=2, n_repeats=2, n_time=30,
                                         n_units=4, seed=0)
        h = ds["hidden"].stack(trial=("condition", "repeat"))
        x, y = (h.isel(task=k).transpose("trial", "time", "unit").values for k in (0, 1))
        kw = dict(n_delays=2, rank=4, score_method="euclidean", backend="dsa-metric",
                  progress=False, seed=0, dsa_metric_options=dict(iters=100))
        first = float(dsa.compare(x, y, **kw))
        after = snapshot()
        torch.manual_seed(99); np.random.seed(99)  # another caller's seed: same numbers
        again = float(dsa.compare(x, y, **kw))
        report(before, after, first=first, again=again)
    ''')
    assert out["changed"] == {}
    assert out["first"] == out["again"] and 0 < out["first"] < 2


def test_rendering_the_fast_figures_changes_no_global_setting(tmp_path):
    # a non-Agg default backend, so that a matplotlib.use("Agg") inside would show
    out = probe(f'''
        from pathlib import Path
        torch.manual_seed(1234); np.random.seed(5)
        before = snapshot()
        from figures import make_all, registry

        outcomes = make_all.render_all(registry.select(fast_only=True),
                                       Path({str(tmp_path / "out")!r}),
                                       Path({str(tmp_path / "cache")!r}), progress=False)
        report(before, snapshot(), status=[o.status for o in outcomes])
    ''', MPLBACKEND="pdf")
    assert out["status"] and set(out["status"]) == {"rendered"}
    assert out["changed"] == {}


def test_bench_child_restores_torch_threads(monkeypatch, tmp_path):
    """The dsa-metric child of the benchmark sets torch's threads only while it runs.

    (Its real work takes minutes: ``compare`` is faked here, and records the thread count.)
    """
    import numpy as np
    import torch
    import xarray as xr

    from cabra_analysis import bench, dsa

    seen = []

    def fake_compare(X, Y=None, **kw):
        seen.append(torch.get_num_threads())
        n = len(X) if Y is None else 0
        return xr.DataArray(np.zeros((n, n)) if n else np.float64(0.0))

    monkeypatch.setattr(dsa, "compare", fake_compare)
    before = torch.get_num_threads()
    wanted = before + 1
    out = tmp_path / "report.json"
    bench._child("dsa-metric", True, 0, wanted, str(out))
    assert seen == [wanted, wanted]  # both timed calls ran on the threads asked for
    assert torch.get_num_threads() == before
    assert json.loads(out.read_text())["backend"] == "dsa-metric"
