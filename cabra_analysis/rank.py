"""Effective rank: how many principal components hold 95% of the variance.

Definition: centre each feature (unit) over the samples (time steps of all trials
pooled; so this is PCA variance), take the singular values ``s`` of the centred
(samples x features) matrix, and return the smallest ``k`` with
``sum(s[:k]**2) / sum(s**2) >= threshold`` (0.95 by default). ``center=False`` uses the
raw second moment instead.

The bootstrap resamples *trials* with replacement (``n_boot=10`` by default, seeded),
pools their time steps, and adds a ``bootstrap`` dimension; mean and standard error are
over that dimension.

Example
-------
>>> import numpy as np
>>> from cabra_analysis import rank
>>> rng = np.random.default_rng(0)
>>> X = rng.standard_normal((500, 3)) @ rng.standard_normal((3, 20))  # rank-3 data
>>> int(rank.effective_rank_np(X))
3
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import xarray as xr

from . import dims
from ._checks import (
    MAX_MAGNITUDE,
    as_dims,
    check_finite,
    check_int,
    check_measurable,
    collection_items,
    drop_padding,
    is_collection,
    pad_trials,
    require_named_dims,
    to_numpy,
)
from ._version import cabra_version

__all__ = ["effective_rank_np", "bootstrap_effective_rank_np", "effective_rank"]


def _check_threshold(threshold: float) -> float:
    if not 0 < threshold <= 1:
        raise ValueError(f"threshold: expected a fraction in (0, 1], got {threshold!r}")
    return float(threshold)


def effective_rank_np(X: np.ndarray, threshold: float = 0.95, center: bool = True) -> np.ndarray:
    """Effective rank of (..., samples, features) arrays, batched over leading axes.

    Parameters
    ----------
    X : array_like, shape (..., samples, features)
        Data; it is not modified.
    threshold : float, default 0.95
        Fraction of variance to reach.
    center : bool, default True
        Centre each feature over samples first (PCA variance).

    Returns
    -------
    numpy.ndarray of int, shape (...)

    Example
    -------
    >>> import numpy as np
    >>> effective_rank_np(np.eye(4)[None].repeat(2, 0), center=False).tolist()
    [4, 4]
    """
    threshold = _check_threshold(threshold)
    X = to_numpy(X, "X")
    if X.ndim < 2:
        raise ValueError(f"X: expected shape (..., samples, features), got shape {X.shape}")
    check_finite(X, "X")
    if np.abs(X).max(initial=0) > MAX_MAGNITUDE:
        check_measurable(X, "X", "the effective rank")
    if center:
        X = X - X.mean(axis=-2, keepdims=True)
    # squared singular values = eigenvalues of the smaller Gram matrix (BLAS-3, fast)
    Xt = np.swapaxes(X, -1, -2)
    gram = Xt @ X if X.shape[-2] >= X.shape[-1] else X @ Xt
    return _rank_from_eigs(np.linalg.eigvalsh(gram)[..., ::-1], threshold)


def bootstrap_effective_rank_np(
    X: np.ndarray, n_boot: int = 10, seed: int | None = 0, threshold: float = 0.95,
    center: bool = True,
) -> np.ndarray:
    """Effective rank over bootstrap resamples of trials.

    Parameters
    ----------
    X : array_like, shape (..., trials, time, features), or a sequence of (time_i, features) arrays
        Data; trials are resampled with replacement, then their time steps pooled. A sequence
        holds one group's trials of unequal lengths.
    n_boot : int, default 10
        Number of resamples.
    seed : int or None, default 0
        Seed of ``numpy.random.default_rng``; the same resampled trial indices are used
        for every leading index.
    threshold, center
        As in :func:`effective_rank_np`.

    Returns
    -------
    numpy.ndarray of int, shape (..., n_boot)

    Example
    -------
    >>> import numpy as np
    >>> X = np.random.default_rng(0).standard_normal((8, 30, 5))
    >>> bootstrap_effective_rank_np(X, n_boot=3).shape
    (3,)
    """
    n_boot = check_int(n_boot, "n_boot")
    if isinstance(X, (list, tuple)):
        return _bootstrap_ragged([to_numpy(x, f"X[{i}]") for i, x in enumerate(X)], n_boot, seed,
                                 _check_threshold(threshold), center)
    X = to_numpy(X, "X")
    if X.ndim < 3:
        raise ValueError(f"X: expected shape (..., trials, time, features), got shape {X.shape}")
    n_trials, n_time, n_feat = X.shape[-3:]
    threshold = _check_threshold(threshold)
    check_finite(X, "X")
    if np.abs(X).max(initial=0) > MAX_MAGNITUDE:
        check_measurable(X, "X", "the effective rank")
    rng = np.random.default_rng(seed)
    draws = [rng.integers(0, n_trials, size=n_trials) for _ in range(n_boot)]
    lead = X.shape[:-3]
    out = np.empty(lead + (n_boot,), dtype=int)
    if n_time * n_trials < n_feat:  # fewer samples than features: resample the data itself
        for b, idx in enumerate(draws):
            sample = np.take(X, idx, axis=-3)
            pooled = sample.reshape(lead + (-1, n_feat))
            out[..., b] = effective_rank_np(pooled, threshold, center)
        return out
    # per-trial Gram matrices and sums: a resample is a weighted sum of them
    flat = X.reshape((-1, n_trials, n_time, n_feat))
    out_flat = out.reshape((-1, n_boot))
    for i, trials in enumerate(flat):
        grams = np.einsum("ktf,ktg->kfg", trials, trials, optimize=True)  # (trials, F, F)
        sums = trials.sum(axis=1)  # (trials, F)
        for b, idx in enumerate(draws):
            w = np.bincount(idx, minlength=n_trials).astype(float)
            gram = np.tensordot(w, grams, axes=1)
            if center:
                mean = (w @ sums) / (n_trials * n_time)
                gram = gram - (n_trials * n_time) * np.outer(mean, mean)
            out_flat[i, b] = _rank_from_eigs(np.linalg.eigvalsh(0.5 * (gram + gram.T))[::-1], threshold)
    return out


def _bootstrap_ragged(trials: list[np.ndarray], n_boot: int, seed: int | None, threshold: float,
                      center: bool) -> np.ndarray:
    """:func:`bootstrap_effective_rank_np` for one group of trials of unequal lengths (the same draws)."""
    if not trials:
        raise ValueError("X: expected at least one trial, got none")
    for i, t in enumerate(trials):
        if t.ndim != 2 or t.shape[0] < 1 or t.shape[1] != trials[0].shape[1]:
            raise ValueError(f"X[{i}]: expected a (time, features) array with {trials[0].shape[-1]} features, "
                             f"got shape {t.shape}")
        check_finite(t, f"X[{i}]")
        if np.abs(t).max(initial=0) > MAX_MAGNITUDE:
            check_measurable(t, f"X[{i}]", "the effective rank")
    n_trials, n_feat = len(trials), trials[0].shape[1]
    rng = np.random.default_rng(seed)
    draws = [rng.integers(0, n_trials, size=n_trials) for _ in range(n_boot)]
    lengths = np.array([len(t) for t in trials], dtype=float)
    out = np.empty(n_boot, dtype=int)
    if lengths.sum() < n_feat:  # fewer samples than features: resample the data itself
        for b, idx in enumerate(draws):
            out[b] = effective_rank_np(np.concatenate([trials[i] for i in idx]), threshold, center)
        return out
    grams = np.stack([t.T @ t for t in trials])  # (trials, F, F)
    sums = np.stack([t.sum(axis=0) for t in trials])  # (trials, F)
    for b, idx in enumerate(draws):
        w = np.bincount(idx, minlength=n_trials).astype(float)
        gram = np.tensordot(w, grams, axes=1)
        if center:
            n = w @ lengths
            mean = (w @ sums) / n
            gram = gram - n * np.outer(mean, mean)
        out[b] = _rank_from_eigs(np.linalg.eigvalsh(0.5 * (gram + gram.T))[::-1], threshold)
    return out


def _padded(fn):
    """Apply a per-group function of trials to (..., trials, time, features) with NaN padding."""
    def apply(x: np.ndarray, **kwargs) -> np.ndarray:
        lead = x.shape[:-3]
        results = [fn(drop_padding(x[i], "data"), **kwargs) for i in np.ndindex(lead)]
        return np.array(results).reshape(lead + np.shape(results[0]))
    return apply


def _rank_of_trials(trials: list[np.ndarray], threshold: float, center: bool) -> int:
    return int(effective_rank_np(np.concatenate(trials), threshold, center))


def _rank_from_eigs(s2: np.ndarray, threshold: float) -> np.ndarray:
    s2 = np.clip(s2, 0.0, None)
    total = s2.sum(axis=-1, keepdims=True)
    if np.any(total == 0):
        raise ValueError("X: has zero variance (constant data): effective rank is undefined")
    frac = np.cumsum(s2, axis=-1) / total
    # a relative 1e-12 guards exact-threshold ties against rounding
    return (np.sum(frac < threshold - 1e-12, axis=-1) + 1).astype(int)


def effective_rank(
    data: Any,
    feature_dim: str = dims.UNIT,
    trial_dims: str | Sequence[str] = (dims.CONDITION, dims.REPEAT),
    time_dim: str = dims.TIME,
    threshold: float = 0.95,
    n_boot: int = 10,
    seed: int | None = 0,
    center: bool = True,
    *,
    dim: str = dims.TASK,
) -> xr.Dataset:
    """Effective rank with a trial bootstrap, of labelled data or of plain arrays.

    Parameters
    ----------
    data : DataArray, array, or dict / list of per-group arrays
        * a DataArray with ``feature_dim``, ``time_dim`` and every dim in ``trial_dims`` (name
          yours with those keywords); any other dims (e.g. ``task``, ``code``) are kept and
          computed separately. Time steps whose features are all NaN are padding (trials of
          unequal length) and are left out;
        * a numpy array or torch tensor of shape (trials, time, features), (time, features) (one
          trial) or (groups, trials, time, features) (groups on ``dim``);
        * a dict (labels: its keys) or list (labels 0, 1, ...) of per-group data in any of those
          forms, trial counts free to differ (a list value holds one group's trials as
          (time_i, features) arrays of unequal lengths); the result has ``dim``.
    feature_dim : str, default "unit"
    trial_dims : str or sequence of str, default ("condition", "repeat")
        Dims that together index trials (stacked, then resampled); a string names one dim.
    time_dim : str, default "time"
    threshold : float, default 0.95
    n_boot : int, default 10
        Resamples of trials; with one trial there is nothing to resample, so ``n_boot`` must be 1.
    seed : int or None, default 0
    center : bool, default True
    dim : str, default "task"
        The groups' dim for dict, list and 4-D array input.

    Returns
    -------
    xarray.Dataset
        ``rank`` (all trials), ``resampled`` (the rank of each resample, on an integer
        ``bootstrap`` dim 0 .. n_boot-1, so two results subtract and concatenate), ``mean``, ``std``
        (ddof=1 over resamples: the bootstrap standard error of the estimate) and ``sem``
        (``std / sqrt(n_boot)``: the standard error of the mean over resamples, as the
        paper's "mean +- standard error over 10 resamples"); NaN spread for ``n_boot=1``.

    Examples
    --------
    >>> from cabra_analysis.rollouts import synthetic_rollouts
    >>> ds = synthetic_rollouts(n_tasks=2, n_time=30, seed=0)
    >>> er = effective_rank(ds["hidden"], n_boot=4)
    >>> er["resampled"].dims, er["bootstrap"].values.tolist()
    (('task', 'bootstrap'), [0, 1, 2, 3])
    >>> rng = np.random.default_rng(0)                  # your own states: (trials, time, units) per condition
    >>> mine = {"left": rng.standard_normal((12, 50, 8)), "right": rng.standard_normal((7, 50, 8))}
    >>> effective_rank(mine, n_boot=4, dim="condition")["rank"].dims
    ('condition',)
    """
    n_boot = check_int(n_boot, "n_boot")
    keywords = dict(feature_dim=feature_dim, trial_dims=trial_dims, time_dim=time_dim, threshold=threshold,
                    n_boot=n_boot, seed=seed, center=center)
    if is_collection(data):
        items = collection_items(data, "data")
        parts = [effective_rank(_group(v, f"data[{k!r}]"), **keywords, dim=dim) for k, v in items]
        out = xr.concat(parts, dim=dim, combine_attrs="override")
        return out.assign_coords({dim: [k for k, _ in items]})
    if not isinstance(data, xr.DataArray):
        data = _labelled(data, "data", dim, time_dim, feature_dim)
        trial_dims = dims.TRIAL
    trial_dims = as_dims(trial_dims, "trial_dims")
    da = data
    if n_boot > 1 and not trial_dims:
        raise ValueError(f"trial_dims=() leaves no trials to resample for n_boot={n_boot}: name the dims that "
                         f"index trials (e.g. trial_dims='trial'), or pass n_boot=1")
    require_named_dims(da, "data", feature_dim=feature_dim, time_dim=time_dim, trial_dims=trial_dims)
    n_trials = int(np.prod([da.sizes[d] for d in trial_dims]))
    if n_boot > 1 and n_trials == 1:
        raise ValueError(f"data: one trial leaves nothing to resample for n_boot={n_boot}: pass several trials "
                         f"(trials, time, features), or n_boot=1")
    tmp = "__trials__"  # private name: trial_dims may already contain "trial"
    # the trials' labels are not needed (and a trial dim that is itself a stacked multi-index cannot stack again)
    da = da.drop_vars([c for c in da.coords if set(da[c].dims) & set(trial_dims)])
    stacked = da.stack({tmp: trial_dims}) if trial_dims else da.expand_dims(tmp)
    stacked = stacked.drop_vars([c for c in stacked.coords if tmp in stacked[c].dims])
    core = [tmp, time_dim, feature_dim]
    padded = bool(np.isnan(stacked.values).any())

    def _full(x: np.ndarray) -> np.ndarray:
        return effective_rank_np(x.reshape(x.shape[:-3] + (-1, x.shape[-1])), threshold, center)

    boot_kwargs = dict(n_boot=n_boot, seed=seed, threshold=threshold, center=center)
    full = xr.apply_ufunc(_padded(_rank_of_trials) if padded else _full, stacked, input_core_dims=[core],
                          kwargs=dict(threshold=threshold, center=center) if padded else {})
    boot = xr.apply_ufunc(
        _padded(bootstrap_effective_rank_np) if padded else bootstrap_effective_rank_np, stacked,
        input_core_dims=[core], output_core_dims=[[dims.BOOTSTRAP]], kwargs=boot_kwargs,
    )
    boot = boot.assign_coords({dims.BOOTSTRAP: np.arange(n_boot)})
    mean = boot.mean(dims.BOOTSTRAP)
    if n_boot > 1:
        std = boot.std(dims.BOOTSTRAP, ddof=1)
    else:
        std = xr.full_like(mean, np.nan)
    sem = std / np.sqrt(n_boot)
    attrs = dict(method="effective_rank", threshold=float(threshold), center=int(center),
                 n_boot=int(n_boot), seed=-1 if seed is None else int(seed),
                 feature_dim=feature_dim, trial_dims=",".join(trial_dims),
                 cabra_version=cabra_version())
    return xr.Dataset({"rank": full, "resampled": boot, "mean": mean, "std": std, "sem": sem},
                      attrs=attrs)


def _group(value: Any, name: str) -> Any:
    """One group of a collection: a list holds its trials as (time_i, features) arrays, stacked with NaN
    padding to the longest; anything else is taken as it is."""
    if isinstance(value, (list, tuple)):
        return pad_trials(value, name)
    return value


def _labelled(x: Any, name: str, dim: str, time_dim: str, feature_dim: str) -> xr.DataArray:
    """A plain array as a DataArray: (time, features) one trial, (trials, time, features), or
    (groups, trials, time, features) with the groups on ``dim``."""
    arr = to_numpy(x, name)
    by_ndim = {2: (time_dim, feature_dim), 3: (dims.TRIAL, time_dim, feature_dim),
               4: (dim, dims.TRIAL, time_dim, feature_dim)}
    if arr.ndim not in by_ndim:
        raise ValueError(f"{name}: expected an array of shape (time, features), (trials, time, features) or "
                         f"(groups, trials, time, features), got shape {arr.shape}")
    if arr.ndim == 2:
        arr = arr[None]
        return xr.DataArray(arr, dims=(dims.TRIAL, time_dim, feature_dim))
    return xr.DataArray(arr, dims=by_ndim[arr.ndim])
