"""cabra_analysis: labelled rollouts and the paper's metrics, numpy/scipy/xarray only.

Modules: :mod:`~cabra_analysis.dims` (dimension names), :mod:`~cabra_analysis.rollouts`
(schema, netCDF I/O, synthetic data), :mod:`~cabra_analysis.rank` (effective rank),
:mod:`~cabra_analysis.subspace` (principal-subspace overlap), :mod:`~cabra_analysis.dsa`
(Dynamical Similarity Analysis). Importing this package imports no torch.

Example
-------
>>> import cabra_analysis as ca
>>> ds = ca.synthetic_rollouts(n_tasks=2, n_time=30, seed=0)
>>> ca.subspace_overlap(ds["hidden"], m=2).dims
('task', 'task_other')
"""

from importlib.metadata import PackageNotFoundError, version

from . import dims, dsa, rank, rollouts, subspace
from .rank import effective_rank
from .rollouts import load_rollouts, save_rollouts, synthetic_rollouts, validate_rollouts
from .subspace import random_overlap_baseline, subspace_overlap

try:
    __version__ = version("cabra")  # one source for the three packages: pyproject.toml
except PackageNotFoundError:  # a source tree on sys.path without an install
    __version__ = "0+unknown"

__all__ = [
    "__version__",
    "dims",
    "dsa",
    "rank",
    "rollouts",
    "subspace",
    "effective_rank",
    "subspace_overlap",
    "random_overlap_baseline",
    "load_rollouts",
    "save_rollouts",
    "synthetic_rollouts",
    "validate_rollouts",
]
