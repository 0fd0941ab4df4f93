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

from typing import Sequence

import numpy as np
import xarray as xr

from . import dims
from ._checks import check_finite, check_int, require_dims, to_numpy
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
    X : array_like, shape (..., trials, time, features)
        Data; trials are resampled with replacement, then their time steps pooled.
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
    X = to_numpy(X, "X")
    if X.ndim < 3:
        raise ValueError(f"X: expected shape (..., trials, time, features), got shape {X.shape}")
    n_trials, n_time, n_feat = X.shape[-3:]
    threshold = _check_threshold(threshold)
    check_finite(X, "X")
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


def _rank_from_eigs(s2: np.ndarray, threshold: float) -> np.ndarray:
    s2 = np.clip(s2, 0.0, None)
    total = s2.sum(axis=-1, keepdims=True)
    if np.any(total == 0):
        raise ValueError("X: has zero variance (constant data): effective rank is undefined")
    frac = np.cumsum(s2, axis=-1) / total
    # a relative 1e-12 guards exact-threshold ties against rounding
    return (np.sum(frac < threshold - 1e-12, axis=-1) + 1).astype(int)


def effective_rank(
    da: xr.DataArray,
    feature_dim: str = dims.UNIT,
    trial_dims: Sequence[str] = (dims.CONDITION, dims.REPEAT),
    time_dim: str = dims.TIME,
    threshold: float = 0.95,
    n_boot: int = 10,
    seed: int | None = 0,
    center: bool = True,
) -> xr.Dataset:
    """Effective rank of labelled data with a trial bootstrap, broadcast over other dims.

    Parameters
    ----------
    da : xarray.DataArray
        Must have ``feature_dim``, ``time_dim`` and every dim in ``trial_dims``; any
        other dims (e.g. ``task``, ``code``) are kept and computed separately.
    feature_dim : str, default "unit"
    trial_dims : str or sequence of str, default ("condition", "repeat")
        Dims that together index trials (stacked, then resampled); a string names one dim.
    time_dim : str, default "time"
    threshold : float, default 0.95
    n_boot : int, default 10
    seed : int or None, default 0
    center : bool, default True

    Returns
    -------
    xarray.Dataset
        ``rank`` (all trials), ``resampled`` (the rank of each resample, on an integer
        ``bootstrap`` dim 0 .. n_boot-1, so two results subtract and concatenate), ``mean``, ``std``
        (ddof=1 over resamples: the bootstrap standard error of the estimate) and ``sem``
        (``std / sqrt(n_boot)``: the standard error of the mean over resamples, as the
        paper's "mean +- standard error over 10 resamples"); NaN spread for ``n_boot=1``.

    Example
    -------
    >>> from cabra_analysis.rollouts import synthetic_rollouts
    >>> ds = synthetic_rollouts(n_tasks=2, n_time=30, seed=0)
    >>> er = effective_rank(ds["hidden"], n_boot=4)
    >>> er["resampled"].dims, er["bootstrap"].values.tolist()
    (('task', 'bootstrap'), [0, 1, 2, 3])
    """
    if not isinstance(da, xr.DataArray):
        raise TypeError(f"expected an xarray.DataArray, got {type(da).__name__}")
    trial_dims = [trial_dims] if isinstance(trial_dims, str) else list(trial_dims)
    if n_boot > 1 and not trial_dims:
        raise ValueError(f"trial_dims=() leaves no trials to resample for n_boot={n_boot}: name the dims that "
                         f"index trials (e.g. trial_dims='trial'), or pass n_boot=1")
    require_dims(da, trial_dims + [time_dim, feature_dim], "da")
    tmp = "__trials__"  # private name: trial_dims may already contain "trial"
    # the trials' labels are not needed (and a trial dim that is itself a stacked multi-index cannot stack again)
    da = da.drop_vars([c for c in da.coords if set(da[c].dims) & set(trial_dims)])
    stacked = da.stack({tmp: trial_dims}) if trial_dims else da.expand_dims(tmp)
    stacked = stacked.drop_vars([c for c in stacked.coords if tmp in stacked[c].dims])
    core = [tmp, time_dim, feature_dim]

    def _full(x: np.ndarray) -> np.ndarray:
        return effective_rank_np(x.reshape(x.shape[:-3] + (-1, x.shape[-1])), threshold, center)

    full = xr.apply_ufunc(_full, stacked, input_core_dims=[core])
    boot = xr.apply_ufunc(
        bootstrap_effective_rank_np, stacked, input_core_dims=[core],
        output_core_dims=[[dims.BOOTSTRAP]],
        kwargs=dict(n_boot=n_boot, seed=seed, threshold=threshold, center=center),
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
