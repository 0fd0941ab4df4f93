"""Dynamical Similarity Analysis (DSA), exact and fast, with dsa-metric as a backend.

DSA (Ostrow et al. 2023) compares two dynamical systems through linear operators fitted to
delay-embedded data. This package computes what dsa-metric 2.0.2 computes (checked against
it in the tests), in float64, and solves its Procrustes problem over the whole orthogonal
group, reflections included:

- :func:`fit_operator` fits the HAVOK operator of one system (:class:`HavokOperator`);
- :func:`operator_distance` scores two operators (``SCORE_METHODS``: "euclidean",
  "angular", "wasserstein");
- :func:`compare` does both for collections of systems and returns a labelled matrix;
  ``backend="dsa-metric"`` (``BACKENDS``) runs dsa-metric itself through the same call;
- :class:`DSA` takes dsa-metric's ``DSA`` arguments and returns what its ``fit_score`` returns,
  computed by :func:`compare`;
- :func:`delay_embed` and :func:`hankel_gram` expose the delay embedding.

Importing this package imports no torch. The method, its cost and what the paper's numbers
may carry are described in ``docs/methods_dsa.md``; the modules, one concept each:
:mod:`~cabra_analysis.dsa.embedding`, :mod:`~cabra_analysis.dsa.havok`,
:mod:`~cabra_analysis.dsa.procrustes`, :mod:`~cabra_analysis.dsa.scores`,
:mod:`~cabra_analysis.dsa.compare`, :mod:`~cabra_analysis.dsa.backend_dsa_metric`,
:mod:`~cabra_analysis.dsa.dsa_metric_dropin`.

Example
-------
>>> import numpy as np
>>> from cabra_analysis import dsa
>>> rng = np.random.default_rng(0)
>>> X = rng.standard_normal((4, 60, 3)).cumsum(axis=1)  # (trials, time, features)
>>> d = dsa.compare({"a": X, "b": X[:, :, ::-1]}, n_delays=5, rank=10, progress=False)
>>> d.dims
('task', 'task_other')
>>> float(d.sel(task="a", task_other="b")) < 1e-6  # relabelled features: same dynamics
True
"""

from .compare import BACKENDS, compare
from .dsa_metric_dropin import DSA
from .embedding import delay_embed, hankel_gram
from .havok import DEFAULT_LAMB, HavokOperator, fit_operator
from .procrustes import DEFAULT_TOL
from .scores import SCORE_METHODS, WASSERSTEIN_PADDINGS, operator_distance

__all__ = [
    "SCORE_METHODS",
    "BACKENDS",
    "WASSERSTEIN_PADDINGS",
    "DEFAULT_LAMB",
    "DEFAULT_TOL",
    "HavokOperator",
    "delay_embed",
    "hankel_gram",
    "fit_operator",
    "operator_distance",
    "compare",
    "DSA",
]
