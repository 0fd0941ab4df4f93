"""The dsa-metric backend: its own ``DSA`` class, for ``compare(..., backend="dsa-metric")``.

Contract: :func:`_dsa_metric_matrix` runs dsa-metric on copies of the data and returns its
scores as an (nx, ny) array, leaving the caller's global state as it was (torch's RNG,
Python's ``random``, the root logger, the warning filters). A system of trials of unequal
lengths goes to dsa-metric as its list of (time_i, features) arrays, which its ``DMD`` embeds
trial by trial. This is the only module of
:mod:`cabra_analysis.dsa` that imports torch and dsa-metric, inside the function that needs
them, so importing :mod:`cabra_analysis.dsa` imports neither.
"""

from __future__ import annotations

import logging
import random
import warnings
from importlib import metadata

import numpy as np

__all__: list[str] = []


def _dsa_metric_matrix(xs, ys, *, n_delays, delay_interval, rank, lamb, score_method,
                       seed, options):
    """Run dsa-metric's own ``DSA`` on copies of the data; returns an (nx, ny) array.

    The caller's global state is left as it was: torch is seeded inside a forked RNG state,
    dsa-metric's warnings are silenced only here, and the root logger is restored after the
    first import of dsa-metric (its dependency pydmd calls ``logging.basicConfig`` when
    imported, which would make the caller's own ``basicConfig`` a no-op), and so is Python's
    ``random`` state (pydmd 2025.8 draws from it when imported).
    """
    root = logging.getLogger()
    root_handlers, root_level = list(root.handlers), root.level
    python_rng = random.getstate()
    try:
        import torch
        from DSA import DSA
    except ImportError as err:  # pragma: no cover - dependency declared in pyproject
        raise ImportError("backend='dsa-metric' needs the dsa-metric package (import DSA)") from err
    finally:
        random.setstate(python_rng)
        for handler in [h for h in root.handlers if h not in root_handlers]:
            root.removeHandler(handler)
            handler.close()
        root.setLevel(root_level)
    X = [_copy(x) for x in xs]  # dsa-metric normalises in place
    Y = None if ys is None else [_copy(y) for y in ys]
    kwargs = dict(n_delays=n_delays, delay_interval=delay_interval, rank=rank, lamb=lamb)
    kwargs.update(options or {})
    with torch.random.fork_rng(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if seed is not None:
            torch.manual_seed(seed)
        model = DSA(X, Y, score_method=score_method, device="cpu", verbose=False,
                    n_jobs=1, **kwargs)
        out = np.asarray(model.fit_score(), dtype=float)
    nx, ny = len(xs), len(xs if ys is None else ys)
    return out.reshape(nx, ny)


def _copy(trials):
    """A copy of one system: a (trials, time, features) array, or a list of (time_i, features) arrays."""
    if isinstance(trials, list):
        return [np.array(t, copy=True) for t in trials]
    return np.array(trials, copy=True)


def _dist_version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "unknown"
