"""DSA between collections of systems: :func:`compare`, the labelled pairwise matrix.

Contract: :func:`compare` takes systems as arrays, lists, dicts or DataArrays (the input
forms of :func:`cabra_analysis.rank.effective_rank` and
:func:`cabra_analysis.subspace.subspace_overlap`, trials of unequal lengths included), checks
every system's parameters before any long work, fits one operator per system and scores every pair
(X with itself: the upper triangle, mirrored, zero diagonal; X with Y: every pair), and
returns an :class:`xarray.DataArray` labelled by the systems with the method and parameters in
its ``attrs``. Fits and pairs share one pool of ``n_jobs`` threads, a pair starting as soon as
its two operators exist; each operator's decompositions are computed once, not once per pair;
every item (a fit with its PCA, an alignment) runs on one BLAS thread, so the numbers do not depend on
``n_jobs`` or on the machine's thread count. The inputs are never modified.
"""

from __future__ import annotations

from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from typing import Any, Mapping, Sequence

import numpy as np
import xarray as xr
from threadpoolctl import threadpool_info, threadpool_limits
from tqdm.auto import tqdm

from .. import dims
from .._checks import check_int, to_numpy
from .._version import cabra_version
from .backend_dsa_metric import _dist_version, _dsa_metric_matrix
from .embedding import Trials, _as_system, _embedded_lengths, _lengths, _n_features
from .havok import DEFAULT_LAMB, _pca_reduce, fit_operator
from .procrustes import DEFAULT_TOL, _check_tol, _unit
from .scores import SCORE_METHODS, _aligned_score, _as_operator, _check_padding, operator_distance

__all__ = ["BACKENDS", "compare"]

BACKENDS = ("cabra", "dsa-metric")


def _is_single(x: Any, dim: str) -> bool:
    if isinstance(x, Mapping) or isinstance(x, (list, tuple)):
        return False
    if isinstance(x, xr.DataArray):
        return dim not in x.dims
    return np.ndim(x) != 4  # (systems, trials, time, features) is a collection


def _collection(x: Any, dim: str, name: str, time_dim: str,
                feature_dim: str) -> tuple[list[Any], list[str], list[Trials]]:
    """Return (labels, names for messages, the systems' trials) for an input.

    A dict or list holds one system per entry (a list entry of a dict or list is one system's
    trials); a DataArray with ``dim`` one per entry along it; a 4-D array one per entry along
    its first axis; anything else is one system. Each system is read by :func:`_as_system`.
    """
    if isinstance(x, Mapping):
        labels = list(x.keys())
        items = list(x.values())
    elif isinstance(x, (list, tuple)):
        labels = list(range(len(x)))
        items = list(x)
    elif isinstance(x, xr.DataArray) and dim in x.dims:
        labels = list(x[dim].values)
        items = [x.isel({dim: i}) for i in range(x.sizes[dim])]
    elif not isinstance(x, xr.DataArray) and np.ndim(x) == 4:
        arr = to_numpy(x, name)  # (systems, trials, time, features)
        labels, items = list(range(len(arr))), list(arr)
    else:
        if not isinstance(x, xr.DataArray) and np.ndim(x) not in (2, 3):
            raise ValueError(f"{name}: expected an array of shape (time, features), (trials, time, features) "
                             f"or (systems, trials, time, features), got shape {np.shape(x)}")
        labels, items = [0], [x]
    if not items:
        raise ValueError(f"{name}: expected at least one system, got an empty collection")
    names = [f"{name}[{label!r}]" for label in labels]
    systems = [_as_system(item, n, time_dim, feature_dim) for n, item in zip(names, items)]
    return labels, names, systems


def compare(
    X: Any,
    Y: Any = None,
    *,
    n_delays: int = 1,
    delay_interval: int = 1,
    rank: int | None = None,
    n_components: int | None = None,
    score_method: str = "euclidean",
    backend: str = "cabra",
    lamb: float = DEFAULT_LAMB,
    dim: str = dims.TASK,
    time_dim: str = dims.TIME,
    feature_dim: str = dims.UNIT,
    n_restarts: int | None = None,
    max_iter: int = 300,
    tol: float = DEFAULT_TOL,
    seed: int | None = 0,
    progress: bool = True,
    n_jobs: int | None = None,
    dsa_metric_options: Mapping[str, Any] | None = None,
    return_alignment: bool = False,
    wasserstein_padding: str | None = None,
    pairs: Sequence[tuple[Any, Any]] | None = None,
) -> xr.DataArray | tuple[xr.DataArray, xr.DataArray]:
    """DSA between systems: a labelled pairwise matrix, or one number for two systems.

    Parameters
    ----------
    X : array, list, dict or xarray.DataArray
        Systems to compare, in the input forms of :func:`cabra_analysis.rank.effective_rank`:

        * a collection: a dict (keys become labels) or a list (labels 0, 1, ...) of systems,
          a DataArray with dim ``dim`` (one system per entry along it, its coordinates the
          labels), or a numpy array or torch tensor of shape (systems, trials, time,
          features) (as the list of its entries);
        * a system: (trials, time, features) or (time, features), numpy or torch; a
          DataArray with ``time_dim`` and ``feature_dim`` (its other dims stacked into
          trials); or, inside a dict or list, a list of (time_i, features) arrays: the
          system's trials, their lengths free to differ. The number of trials may differ
          between systems.

        Trials of unequal lengths may also be NaN-padded in one array: a time step whose
        features are all NaN is padding and is dropped, at the start or the end of a trial
        (padding inside a trial, and steps with only some features NaN, are errors). Each
        trial contributes its own rows to the Hankel matrix (see :func:`fit_operator`) and
        needs ``(n_delays - 1) * delay_interval + 2`` time steps. A single system (not a
        collection) needs ``Y``.
    Y : same kinds as X, optional
        If given, every system of ``X`` is compared with every system of ``Y``;
        otherwise ``X`` with itself (symmetric, zero diagonal, as dsa-metric).
    n_delays, delay_interval, rank, n_components, lamb
        See :func:`fit_operator`. The paper: ``n_delays=90, rank=150, n_components=12``
        (teacher) or ``25`` (student).
    score_method : {"euclidean", "angular", "wasserstein"}, default "euclidean"
        dsa-metric's own default is "wasserstein"; the paper used "euclidean".
    backend : {"cabra", "dsa-metric"}, default "cabra"
        "dsa-metric" runs ``DSA.DSA`` itself on copies of the (PCA-reduced) data, with
        torch seeded by ``seed`` inside a forked RNG state; it imports torch.
    dim : str, default "task"
        Name of the pairwise axis, and the dim of a DataArray that holds the systems; the
        output dims are ``(dim, dim + "_other")``.
    time_dim, feature_dim : str
        Dim names for DataArray input.
    n_restarts : int or None, default None
        Extra random starts of our Procrustes solver (see :func:`operator_distance`).
    max_iter : int, default 300
        Final L-BFGS iterations of our Procrustes solver (see :func:`operator_distance`).
    tol : float, default 1e-7
        Convergence tolerance of those runs (see :func:`operator_distance`).
    seed : int or None, default 0
        Seeds the random starts (and dsa-metric's torch RNG).
    progress : bool, default True
        Show a progress bar over fits and pairs.
    n_jobs : int or None, default None
        Threads over which the fits and the pairs are spread (each on one BLAS thread;
        numpy releases the GIL in its linear algebra). ``None``: as many as BLAS may use
        now (``OMP_NUM_THREADS`` or ``threadpoolctl`` limits). ``1`` runs in turn, also on
        one BLAS thread. The results do not depend on it.
    dsa_metric_options : mapping, optional
        Extra keyword arguments for dsa-metric's ``DSA`` (e.g. ``iters``, ``lr``).
    return_alignment : bool, default False
        Also return the orthogonal alignments (``backend="cabra"``, "euclidean" or
        "angular" only): a DataArray ``C`` with dims ``(dim, dim_other, "mode",
        "mode_other")`` such that ``C[i, j]`` is :func:`operator_distance`'s ``C`` for the
        operators of systems ``i`` and ``j`` (unit-Frobenius ``a_i``, ``a_j``:
        ``||a_i - C a_j C^T||_F = D[i, j]``). For ``X`` with itself ``C[j, i] = C[i, j]^T``
        and the diagonal is the identity. The operators live in each fit's
        right-singular-vector coordinates (:func:`fit_operator`).
    wasserstein_padding : {"zeros", "none"} or None, default None
        Operators of different sizes under "wasserstein" (see :func:`operator_distance`).
        ``None``: each backend's own, "zeros" for "cabra" (as ``SimilarityTransformDist``),
        "none" for "dsa-metric" (its ``DSA`` class scores the unpadded eigenvalue sets;
        "zeros" is refused there).
    pairs : sequence of (label, label), optional
        Score only these pairs (``backend="cabra"``): labels of ``X`` and of ``Y`` (or of ``X``
        twice), as the output's coordinates name them. Only the systems they name are fitted;
        every other entry is NaN (for ``X`` with itself a pair fills both of its entries and
        the diagonal stays 0). For many small comparisons, such as the resamples of a
        bootstrap, one call with ``pairs`` keeps both threads busy where one call per
        resample would not.

    Returns
    -------
    xarray.DataArray, or (xarray.DataArray, xarray.DataArray) with ``return_alignment``
        dims ``(dim, dim_other)`` with the labels as coordinates (0-d if ``X`` and ``Y``
        are single systems); attrs record the method, parameters and backend. The
        inputs are never modified. With ``return_alignment``, the alignments as second item.

    Example
    -------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> data = {name: rng.standard_normal((3, 50, 4)).cumsum(1) for name in "abc"}
    >>> D = compare(data, n_delays=4, rank=8, progress=False)
    >>> D.shape, bool((D == D.T.values).all())
    ((3, 3), True)
    >>> float(compare(data, n_delays=4, rank=8, progress=False, pairs=[("a", "c")]).sel(task="c", task_other="a")) \\
    ...     == float(D.sel(task="c", task_other="a"))
    True
    """
    if score_method not in SCORE_METHODS:
        raise ValueError(f"score_method: expected one of {SCORE_METHODS}, got {score_method!r}")
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    if wasserstein_padding is None:
        wasserstein_padding = "zeros" if backend == "cabra" else "none"
    _check_padding(wasserstein_padding)
    if backend == "dsa-metric" and wasserstein_padding == "zeros":
        raise ValueError("wasserstein_padding='zeros' is not what dsa-metric's DSA class computes "
                         "(it scores the unpadded eigenvalue sets): use backend='cabra' for it")
    if return_alignment and (backend != "cabra" or score_method == "wasserstein"):
        raise ValueError("return_alignment needs backend='cabra' and score_method 'euclidean' or "
                         f"'angular', got backend={backend!r}, score_method={score_method!r}")
    single = _is_single(X, dim) and (Y is None or _is_single(Y, dim))
    if _is_single(X, dim) and Y is None:
        raise ValueError(
            f"X is a single system: pass Y to compare it with, or a list, dict or a "
            f"DataArray with dim {dim!r} to compare systems pairwise"
        )
    x_labels, x_names, xs = _collection(X, dim, "X", time_dim, feature_dim)
    y_labels, y_names, ys = ((x_labels, [], None) if Y is None
                             else _collection(Y, dim, "Y", time_dim, feature_dim))
    systems = xs if ys is None else xs + ys
    n_x = len(xs)
    if pairs is None:  # as indices into `systems`: X with itself above the diagonal, or X with Y
        wanted = ([(i, j) for i in range(n_x) for j in range(i + 1, n_x)] if ys is None
                  else [(i, n_x + j) for i in range(n_x) for j in range(len(ys))])
    else:
        if backend != "cabra":
            raise ValueError(f"pairs= needs backend='cabra', got backend={backend!r}")
        wanted = _pair_indices(pairs, list(x_labels), list(y_labels), n_x, ys is None, dim)
    used = sorted({k for pair in wanted for k in pair})

    # validate parameters on every system compared before any long work
    for name, trials in (item for k, item in enumerate(zip(x_names + y_names, systems)) if k in used):
        n_in = _n_features(trials)
        n_feat = n_in if n_components is None else check_int(n_components, "n_components")
        if n_components is not None and n_components > n_in:
            raise ValueError(f"n_components={n_components} is larger than the {n_in} "
                             f"features of {name}")
        _embedded_lengths(_lengths(trials), n_delays, delay_interval, min_rows=2, name=name)
        if rank is not None and check_int(rank, "rank") > n_delays * n_feat:
            raise ValueError(
                f"rank={rank} is larger than the embedding of {name}: n_delays * features "
                f"= {n_delays} * {n_feat} = {n_delays * n_feat}"
            )
    reduced = systems
    if n_components is not None and backend == "dsa-metric":
        reduced = [_pca_reduce(arr, n_components)[0] for arr in systems]

    params = dict(n_delays=int(n_delays), delay_interval=int(delay_interval),
                  rank=-1 if rank is None else int(rank),
                  n_components=-1 if n_components is None else int(n_components),
                  lamb=float(lamb), score_method=score_method)
    if backend == "dsa-metric":
        values = _dsa_metric_matrix(
            reduced[:len(xs)], None if ys is None else reduced[len(xs):],
            n_delays=n_delays, delay_interval=delay_interval, rank=rank, lamb=lamb,
            score_method=score_method, seed=seed, options=dsa_metric_options,
        )
    else:
        max_iter = check_int(max_iter, "max_iter", minimum=0)
        n_restarts = None if n_restarts is None else check_int(n_restarts, "n_restarts", minimum=0)
        tol = _check_tol(tol)

        def fit(trials: Trials):  # the PCA too, in the pool's threads on one BLAS thread
            op = fit_operator(trials, n_delays, delay_interval, rank, n_components, lamb)
            if score_method == "wasserstein":
                return op
            return _unit(_as_operator(op, "operator"))  # decompositions once per operator

        def score(a, b):
            if score_method == "wasserstein":
                return operator_distance(a, b, score_method,
                                         wasserstein_padding=wasserstein_padding)
            return _aligned_score(a, b, score_method, n_restarts, seed, max_iter, tol,
                                  bool(return_alignment))

        dists = _fit_and_align(
            reduced, wanted, fit, score,
            _n_jobs(n_jobs),
            tqdm(total=len(used), desc="DSA: fitting operators", disable=not progress,
                 leave=False),
            tqdm(total=len(wanted), desc="DSA: comparing", disable=not progress, leave=False),
        )
        values = np.zeros((n_x, n_x if ys is None else len(ys)))
        if pairs is not None:
            values[:] = np.nan
            if ys is None:
                values[np.diag_indices(n_x)] = 0.0
        aligns: np.ndarray | None = None
        if return_alignment:
            r = rank if rank is not None else n_delays * (n_components or _n_features(reduced[0]))
            aligns = np.zeros(values.shape + (r, r))
            if ys is None:
                aligns[np.arange(n_x), np.arange(n_x)] = np.eye(r)
        for (i, j), d in zip(wanted, dists):
            if return_alignment:
                d, C = d
                if ys is None:
                    aligns[i, j], aligns[j, i] = C, C.T
                else:
                    aligns[i, j - n_x] = C
            if ys is None:
                values[i, j] = values[j, i] = d
            else:
                values[i, j - n_x] = d
    attrs = dict(method="dsa", backend=backend, cabra_version=cabra_version(), **params)
    if score_method == "wasserstein":
        attrs["wasserstein_padding"] = wasserstein_padding
    if backend == "cabra":
        attrs.update(n_restarts=-1 if n_restarts is None else int(n_restarts), max_iter=int(max_iter),
                     tol=float(tol), seed=-1 if seed is None else int(seed))
    else:
        attrs.update(seed=-1 if seed is None else int(seed))
        # the distribution's version: 2.0.2's DSA.__version__ still says "2.0.0"
        attrs["dsa_metric_version"] = _dist_version("dsa-metric")
    name = f"dsa_{score_method}"
    mode, mode_other = dims.MODE, dims.other(dims.MODE)
    if single:
        out = xr.DataArray(values[0, 0], name=name, attrs=attrs)
        if not return_alignment:
            return out
        return out, xr.DataArray(aligns[0, 0], dims=(mode, mode_other), name="alignment",
                                 attrs=attrs)
    other = dims.other(dim)
    out = xr.DataArray(
        values, dims=(dim, other), coords={dim: x_labels, other: y_labels},
        name=name, attrs=attrs,
    )
    if not return_alignment:
        return out
    return out, xr.DataArray(aligns, dims=(dim, other, mode, mode_other),
                             coords={dim: x_labels, other: y_labels}, name="alignment",
                             attrs=attrs)


def _pair_indices(pairs: Sequence[tuple[Any, Any]], x_labels: list, y_labels: list, n_x: int,
                  with_itself: bool, dim: str) -> list[tuple[int, int]]:
    """``pairs`` of labels as indices into the systems (``Y``'s after ``X``'s), refusing labels
    that name no system."""
    out = []
    for pair in pairs:
        if len(pair) != 2:
            raise ValueError(f"pairs: expected (label, label) items, got {pair!r}")
        a, b = pair
        if a not in x_labels:
            raise ValueError(f"pairs: {a!r} is not a label of X along {dim!r} (labels: {x_labels})")
        if b not in y_labels:
            raise ValueError(f"pairs: {b!r} is not a label of {'X' if with_itself else 'Y'} along "
                             f"{dim!r} (labels: {y_labels})")
        i, j = x_labels.index(a), y_labels.index(b)
        if with_itself:
            if i != j:
                out.append((min(i, j), max(i, j)))
        else:
            out.append((i, n_x + j))
    return list(dict.fromkeys(out))


def _n_jobs(n_jobs: int | None) -> int:
    if n_jobs is not None:
        return check_int(n_jobs, "n_jobs")
    blas = [pool["num_threads"] for pool in threadpool_info() if pool.get("user_api") == "blas"]
    return max(1, min(blas)) if blas else 1


def _fit_and_align(systems: Sequence[Trials], pairs: Sequence[tuple[int, int]], fit, distance,
                   n_jobs: int, fit_bar, pair_bar) -> list[float]:
    """Fit every system a pair names, then ``distance(op_i, op_j)`` for each pair ``(i, j)``; in order.

    With ``n_jobs > 1`` fits and pairs share one pool of threads: the fits are queued first,
    and a pair is queued as soon as its two operators exist, so no thread idles while the
    last fits finish. (The heavy parts release the GIL: the eigendecomposition through
    :mod:`cabra_analysis._lapack`, the alignment's loop compiled in
    :mod:`cabra_analysis._lbfgs`.)

    Every item runs on one BLAS thread, also with ``n_jobs=1``: a fit computed with another BLAS
    thread count differs in its last bits, and the alignment's local search can then end in a
    different minimum (seen: 1e-3 apart), so the results would depend on ``n_jobs``.
    """
    ops: list[Any] = [None] * len(systems)
    needed = sorted({k for pair in pairs for k in pair})
    out: dict[tuple[int, int], float] = {}
    with threadpool_limits(limits=1, user_api="blas"):
        if n_jobs <= 1:
            for k in needed:
                ops[k] = fit(systems[k])
                fit_bar.update()
            for i, j in pairs:
                out[i, j] = distance(ops[i], ops[j])
                pair_bar.update()
        else:
            waiting = list(pairs)  # pairs with an operator not yet fitted
            with ThreadPoolExecutor(n_jobs) as pool:
                try:
                    pending = {pool.submit(fit, systems[k]): ("fit", k) for k in needed}
                    while pending:
                        done, _ = wait(pending, return_when=FIRST_COMPLETED)
                        for fut in done:
                            kind, key = pending.pop(fut)
                            if kind == "pair":
                                out[key] = fut.result()
                                pair_bar.update()
                                continue
                            ops[key] = fut.result()
                            fit_bar.update()
                            ready = [p for p in waiting
                                     if ops[p[0]] is not None and ops[p[1]] is not None]
                            waiting = [p for p in waiting if p not in ready]
                            for i, j in ready:
                                pending[pool.submit(distance, ops[i], ops[j])] = ("pair", (i, j))
                except BaseException:
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise
    fit_bar.close()
    pair_bar.close()
    return [out[p] for p in pairs]
