"""A drop-in for dsa-metric's ``DSA`` class, computed by the exact solver.

Contract: :class:`DSA` takes the arguments of dsa-metric 2.0.2's ``DSA.DSA`` with its defaults
(``score_method="wasserstein"`` among them) and its ``fit_score()`` returns what dsa-metric's
returns for the same inputs: a float for two single systems, otherwise a float64 array of the
scores with the axes of length one squeezed out. The numbers come from :func:`compare`:
float64 operators, the alignment searched over the whole orthogonal group, so "euclidean" and
"angular" scores are at or below dsa-metric's (its Adam loop stops above the minimum and
cannot reach reflections) and "wasserstein" agrees with it to its float32 rounding.

Arguments that only steer dsa-metric's optimiser or hardware are accepted and mapped or
ignored, each for the reason given in :class:`DSA`; arguments whose meaning the exact solver
does not implement raise ``TypeError`` or ``ValueError`` naming what to use instead. Importing
this module imports neither torch nor dsa-metric.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from .._checks import as_trials
from .compare import compare
from .havok import DEFAULT_LAMB
from .scores import SCORE_METHODS

__all__ = ["DSA"]

# dsa-metric's DMD arguments that are ours too, with DMD's defaults
_SHARED = {"n_delays": 1, "delay_interval": 1, "rank": None, "lamb": DEFAULT_LAMB}
# DMD arguments with no counterpart here, and what to use instead
_NOT_IMPLEMENTED = {
    "rank_thresh": (None, "pass rank= (the singular values of the Hankel matrix are "
                          "sqrt(eigvalsh(dsa.hankel_gram(x, n_delays))))"),
    "rank_explained_variance": (None, "pass rank= (the singular values of the Hankel matrix are "
                                      "sqrt(eigvalsh(dsa.hankel_gram(x, n_delays))))"),
    "reduced_rank_reg": (False, "use dsa.compare(..., backend='dsa-metric', "
                                "dsa_metric_options={'reduced_rank_reg': True})"),
    "steps_ahead": (1, "use dsa.compare(..., backend='dsa-metric', "
                       "dsa_metric_options={'steps_ahead': ...})"),
}
_IGNORED = {"send_to_cpu"}  # the results are numpy arrays on the CPU already


def _is_system(x: Any) -> bool:
    """A numpy array or a torch tensor (duck-typed), as dsa-metric's ``tensor_or_np``."""
    return isinstance(x, np.ndarray) or (hasattr(x, "detach") and hasattr(x, "cpu"))


def _system(x: Any, name: str) -> np.ndarray:
    """One system as (trials, time, features); a list of arrays holds its trials."""
    if not isinstance(x, list):
        return as_trials(x, name)
    if not x:
        raise ValueError(f"{name}: expected arrays of trials, got an empty list")
    parts = [as_trials(part, f"{name}[{k}]") for k, part in enumerate(x)]
    features = sorted({part.shape[2] for part in parts})
    if len(features) > 1:
        raise ValueError(f"{name}: its arrays have {features} features; the trials of a system share "
                         "their features")
    lengths = sorted({part.shape[1] for part in parts})
    if len(lengths) > 1:
        raise ValueError(
            f"{name}: its trials have {len(lengths)} lengths ({lengths[0]} to {lengths[-1]} time steps); "
            "this drop-in takes the trials of a system at one length: for trials of unequal lengths "
            "call dsa.compare, which takes a system as a list of (time_i, features) arrays, e.g. "
            "dsa.compare({'a': [trial, ...], 'b': [...]}, score_method='wasserstein', n_delays=...)"
        )
    return np.concatenate(parts, axis=0)


def _scalar(value: Any, name: str) -> Any:
    """A parameter shared by every system; dsa-metric's ``"None"`` strings mean ``None``."""
    if isinstance(value, (list, tuple, np.ndarray)):
        raise ValueError(
            f"{name}={value!r}: parameters per system are not supported here; fit each system "
            "with dsa.fit_operator(x, n_delays, delay_interval, rank) and score the pairs with "
            "dsa.operator_distance"
        )
    return None if isinstance(value, str) and value in {"None", "none"} else value


def _n_jobs(n_jobs: Any) -> int | None:
    """joblib's convention (``-1`` all cores, ``-2`` all but one, ...) in :func:`compare`'s."""
    if isinstance(n_jobs, (int, np.integer)) and not isinstance(n_jobs, bool) and n_jobs < 0:
        if n_jobs == -1:
            return None
        return max(1, (os.cpu_count() or 1) + 1 + int(n_jobs))
    return n_jobs


class DSA:
    """dsa-metric's ``DSA(X, Y, ...).fit_score()``, computed by :func:`compare`.

    Parameters
    ----------
    X : array, or list of arrays
        A system is a numpy array or torch tensor of shape (trials, time, features) or
        (time, features), or a list of such arrays of one (time, features) shape, its trials.
        Trials of unequal lengths raise ``ValueError``: :func:`compare` takes them (a system
        as a list of (time_i, features) arrays).
        A list of systems is compared pairwise with itself when ``Y`` is ``None``.
    Y : array, list of arrays, or None
        A single system or a list of systems to compare every system of ``X`` with. A single
        ``X`` needs a ``Y``. ``X=None`` with a list ``Y`` is ``X=Y``, as in dsa-metric.
    dmd_class : None or dsa-metric's ``DSA.DMD``, default None
        The HAVOK DMD, the only model fitted here (dsa-metric's default, ``DSA.DMD``, is
        accepted). Other classes (pykoopman, pydmd) raise ``TypeError``: run them with
        ``dsa.compare(..., backend="dsa-metric", dsa_metric_options={"dmd_class": ...})``.
    device : str, default "cpu"
        Ignored: the fits and the alignment run in float64 numpy on the CPU, and a GPU would
        not speed up the small (rank x rank) products the alignment is made of.
    verbose : bool, default False
        Shows :func:`compare`'s progress bars (dsa-metric prints progress messages instead).
    n_jobs : int, default 1
        Threads for the fits and the pairs (:func:`compare`'s ``n_jobs``); joblib's negative
        values are honoured (``-1``: as many threads as BLAS may use). The scores do not
        depend on it.
    score_method : {"wasserstein", "euclidean", "angular"}, default "wasserstein"
        As in dsa-metric (:mod:`cabra_analysis.dsa.scores`). For "wasserstein" the eigenvalue
        sets of operators of different sizes are transported unpadded, as dsa-metric's ``DSA``
        class does (``wasserstein_padding="none"``). "euclidean" and "angular" need operators of
        one size and raise otherwise (dsa-metric warns and scores those pairs by "wasserstein").
    iters : int, default 1500
        Ignored: the number of Adam steps of dsa-metric's optimiser. The exact solver runs
        L-BFGS from several starts until its runs converge (:func:`compare`'s ``max_iter`` and
        ``tol`` bound them).
    lr : float, default 5e-3
        Ignored: the learning rate of dsa-metric's Adam; L-BFGS chooses its own steps.
    **dmd_kwargs
        dsa-metric's DMD arguments, one value for every system: ``n_delays`` (default 1),
        ``delay_interval`` (1), ``rank`` (None: all ``n_delays * features`` columns; a rank
        larger than the embedding raises, where dsa-metric clips it) and ``lamb`` (1e-8) as in
        :func:`fit_operator`; ``send_to_cpu`` is ignored (the results are on the CPU).
        ``rank_thresh``, ``rank_explained_variance``, ``reduced_rank_reg=True``,
        ``steps_ahead != 1`` and values per system raise ``ValueError`` naming what to use
        instead; any other name raises ``TypeError``.

    Attributes
    ----------
    sims : numpy.ndarray, shape (n_x, n_y, 1)
        After :meth:`fit_score`, the scores in dsa-metric's layout (``n_y = n_x`` for ``X``
        with itself: symmetric, zero diagonal).
    distances_ : xarray.DataArray
        After :meth:`fit_score`, the same scores as :func:`compare` returns them, labelled by
        the positions in ``X`` and ``Y`` and with the method and parameters in ``attrs``.
    method : str
        dsa-metric's name for the case: "default" (two systems), "self-pairwise",
        "bipartite-pairwise", "list-to-one" or "one-to-list".

    Example
    -------
    >>> import numpy as np
    >>> from cabra_analysis.dsa import DSA
    >>> rng = np.random.default_rng(0)
    >>> models = [rng.standard_normal((3, 40, 4)).cumsum(1) for _ in range(3)]
    >>> sims = DSA(models, n_delays=2, rank=6, score_method="euclidean").fit_score()
    >>> sims.shape, bool((sims == sims.T).all()), bool((np.diag(sims) == 0).all())
    ((3, 3), True, True)
    >>> x = models[0]
    >>> DSA(x, x[:, :, ::-1], n_delays=2, rank=6, score_method="euclidean").fit_score() < 1e-6
    True
    """

    def __init__(
        self,
        X: Any,
        Y: Any = None,
        dmd_class: Any = None,
        device: Any = "cpu",
        verbose: bool = False,
        n_jobs: int = 1,
        score_method: str = "wasserstein",
        iters: int = 1500,
        lr: float = 5e-3,
        **dmd_kwargs: Any,
    ):
        if score_method not in SCORE_METHODS:
            raise ValueError(f"score_method: expected one of {SCORE_METHODS}, got {score_method!r}")
        if dmd_class is not None and not (getattr(dmd_class, "__module__", None) == "DSA.dmd"
                                          and getattr(dmd_class, "__name__", None) == "DMD"):
            raise TypeError(
                f"dmd_class={dmd_class!r}: only dsa-metric's HAVOK DMD (DSA.DMD, the default) is "
                "fitted here; for other models use dsa.compare(..., backend='dsa-metric', "
                "dsa_metric_options={'dmd_class': ...})"
            )
        unknown = sorted(set(dmd_kwargs) - set(_SHARED) - set(_NOT_IMPLEMENTED) - _IGNORED)
        if unknown:
            raise TypeError(
                f"DSA() got unexpected keyword argument(s) {unknown}; dsa-metric's DMD takes "
                f"{sorted([*_SHARED, *_NOT_IMPLEMENTED, *_IGNORED])}, and the exact solver's own "
                "options (max_iter, tol, n_restarts, seed, n_components) are dsa.compare's"
            )
        for name, (default, instead) in _NOT_IMPLEMENTED.items():
            value = _scalar(dmd_kwargs.get(name, default), name)
            if value != default:
                raise ValueError(f"{name}={value!r} is not implemented by the exact solver: {instead}")
        shared = {name: _scalar(dmd_kwargs.get(name, default), name) for name, default in _SHARED.items()}
        self.n_delays, self.delay_interval = shared["n_delays"], shared["delay_interval"]
        self.rank, self.lamb = shared["rank"], shared["lamb"]
        self.X, self.Y = X, Y
        self.dmd_class, self.device, self.verbose = dmd_class, device, bool(verbose)
        self.n_jobs, self.score_method, self.iters, self.lr = n_jobs, score_method, iters, lr
        if self.X is None and isinstance(self.Y, list):
            self.X, self.Y = self.Y, None
        self.method, self._xs, self._ys = self._systems()

    def _systems(self) -> tuple[str, list[np.ndarray], list[np.ndarray] | None]:
        """dsa-metric's case (its ``check_method``) and the systems as (trials, time, features)."""
        X, Y = self.X, self.Y
        if isinstance(X, list):
            xs = [_system(x, f"X[{i}]") for i, x in enumerate(X)]
            if not xs:
                raise ValueError("X: expected at least one system, got an empty list")
            if Y is None:
                return "self-pairwise", xs, None
            if isinstance(Y, list):
                return "bipartite-pairwise", xs, [_system(y, f"Y[{j}]") for j, y in enumerate(Y)]
            if _is_system(Y):
                return "list-to-one", xs, [_system(Y, "Y")]
            raise ValueError(f"Y: expected an array, a tensor, a list of them or None, got {type(Y)}")
        if _is_system(X):
            if Y is None:
                raise ValueError("X is a single system: pass Y to compare it with, or a list of "
                                 "systems to compare pairwise")
            if isinstance(Y, list):
                return "one-to-list", [_system(X, "X")], [_system(y, f"Y[{j}]") for j, y in enumerate(Y)]
            if _is_system(Y):
                return "default", [_system(X, "X")], [_system(Y, "Y")]
            raise ValueError(f"Y: expected an array, a tensor, a list of them or None, got {type(Y)}")
        raise ValueError(f"X: expected an array, a tensor or a list of them, got {type(X)}")

    def fit_score(self) -> float | np.ndarray:
        """Fit an operator to every system and score the pairs.

        Returns
        -------
        float or numpy.ndarray
            A float for two single systems ("default"); otherwise the (n_x, n_y) scores with
            the axes of length one squeezed out, as dsa-metric's ``fit_score`` (a list ``X``
            with a single ``Y``: shape (n_x,); a single ``X`` with a list ``Y``: (n_y,)).
        """
        D = compare(
            self._xs, self._ys, score_method=self.score_method, progress=self.verbose,
            n_jobs=_n_jobs(self.n_jobs), wasserstein_padding="none", n_delays=self.n_delays,
            delay_interval=self.delay_interval, rank=self.rank, lamb=self.lamb,
        )
        self.distances_ = D
        self.sims = np.asarray(D.values, dtype=float)[..., None]
        if self.method == "default":
            return float(self.sims[0, 0, 0])
        return self.sims.squeeze()
