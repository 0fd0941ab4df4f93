"""Principal-subspace overlap between tasks, and its random baseline.

For each task the top ``m`` principal components of the (centred) activity, pooled over
trials and time, form an orthonormal basis ``P`` (features x m). The overlap of two
tasks is the mean squared cosine of their principal angles,
``overlap(A, B) = ||P_A^T P_B||_F^2 / m`` (1 for the same subspace, 0 for orthogonal
ones). Two random ``m``-dim subspaces of ``R^N`` overlap by ``m / N`` on average; the
sampled baseline draws them by QR of Gaussian matrices.

Example
-------
>>> import numpy as np
>>> from cabra_analysis import subspace
>>> P = np.eye(6)[:, :2]; Q = np.eye(6)[:, 2:4]
>>> subspace.overlap_np(P, P), subspace.overlap_np(P, Q)
(1.0, 0.0)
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

__all__ = [
    "principal_components_np",
    "principal_angles_np",
    "overlap_np",
    "principal_subspaces",
    "subspace_overlap",
    "random_overlap_baseline",
]


def principal_components_np(X: np.ndarray, m: int, center: bool = True) -> np.ndarray:
    """Orthonormal top-``m`` principal axes of (..., samples, features) data.

    Parameters
    ----------
    X : array_like, shape (..., samples, features)
    m : int
        Number of components (<= features).
    center : bool, default True
        Centre each feature over samples first.

    Returns
    -------
    numpy.ndarray, shape (..., features, m)
        Columns ordered by decreasing variance.

    Example
    -------
    >>> import numpy as np
    >>> X = np.random.default_rng(0).standard_normal((100, 5)) * [5, 1, 1, 1, 1]
    >>> P = principal_components_np(X, 1)
    >>> round(abs(float(P[0, 0])), 2)
    1.0
    """
    X = to_numpy(X, "X")
    if X.ndim < 2:
        raise ValueError(f"X: expected shape (..., samples, features), got shape {X.shape}")
    check_finite(X, "X")
    if np.abs(X).max(initial=0) > MAX_MAGNITUDE:
        check_measurable(X, "X")
    m = check_int(m, "m")
    if m > X.shape[-1]:
        raise ValueError(f"m={m} is larger than the number of features {X.shape[-1]}")
    if m > X.shape[-2]:
        raise ValueError(f"m={m} is larger than the number of samples {X.shape[-2]}: the axes past the data's "
                         f"rank would be arbitrary")
    if center:
        X = X - X.mean(axis=-2, keepdims=True)
    if np.any(np.einsum("...ij,...ij->...", X, X) == 0):
        raise ValueError("X: has zero variance (constant data, or values so small that their squares underflow): "
                         "its principal subspace is undefined")
    if X.shape[-2] >= X.shape[-1]:  # eigenvectors of the (features x features) Gram: BLAS-3
        _, vec = np.linalg.eigh(np.swapaxes(X, -1, -2) @ X)
        return vec[..., ::-1][..., :m]
    _, _, vt = np.linalg.svd(X, full_matrices=False)
    return np.swapaxes(vt[..., :m, :], -1, -2)


def _check_bases(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    P = to_numpy(P, "P")
    Q = to_numpy(Q, "Q")
    if P.ndim < 2 or Q.ndim < 2 or P.shape[-2] != Q.shape[-2]:
        raise ValueError(
            f"P, Q: expected bases of shape (..., features, m) in the same space, got "
            f"{P.shape} and {Q.shape}"
        )
    return P, Q


def principal_angles_np(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Principal angles (radians, ascending) between spans of orthonormal bases.

    Parameters
    ----------
    P : array_like, shape (..., features, m)
    Q : array_like, shape (..., features, l)
        Orthonormal columns.

    Returns
    -------
    numpy.ndarray, shape (..., min(m, l))

    Example
    -------
    >>> import numpy as np
    >>> P = np.eye(3)[:, :1]; Q = np.array([[1.0], [1.0], [0.0]]) / np.sqrt(2)
    >>> round(float(np.degrees(principal_angles_np(P, Q))[0]), 6)
    45.0
    """
    P, Q = _check_bases(P, Q)
    s = np.linalg.svd(np.swapaxes(P, -1, -2) @ Q, compute_uv=False)
    return np.arccos(np.clip(s, -1.0, 1.0))


def overlap_np(P: np.ndarray, Q: np.ndarray) -> float | np.ndarray:
    """Mean squared cosine of the principal angles, ``||P^T Q||_F^2 / min(m, l)``.

    Parameters
    ----------
    P : array_like, shape (..., features, m)
    Q : array_like, shape (..., features, l)
        Orthonormal columns.

    Returns
    -------
    float or numpy.ndarray, shape (...)

    Example
    -------
    >>> import numpy as np
    >>> P = np.eye(4)[:, :2]; Q = np.eye(4)[:, 1:3]
    >>> overlap_np(P, Q)
    0.5
    """
    P, Q = _check_bases(P, Q)
    k = min(P.shape[-1], Q.shape[-1])
    value = np.sum((np.swapaxes(P, -1, -2) @ Q) ** 2, axis=(-2, -1)) / k
    return float(value) if np.ndim(value) == 0 else value


def principal_subspaces(
    da: xr.DataArray, m: int, feature_dim: str = dims.UNIT,
    sample_dims: str | Sequence[str] = (dims.CONDITION, dims.REPEAT, dims.TIME),
    center: bool = True,
) -> xr.DataArray:
    """Top-``m`` principal axes of labelled data, broadcast over its other dims.

    Parameters
    ----------
    da : xarray.DataArray
        Needs ``feature_dim`` and ``sample_dims`` (pooled as samples). Samples whose features are
        all NaN are padding (trials of unequal length) and are left out.
    m : int
        Number of components.
    feature_dim : str, default "unit"
    sample_dims : str or sequence of str, default ("condition", "repeat", "time")
    center : bool, default True

    Returns
    -------
    xarray.DataArray
        dims (..., feature_dim, "pc").

    Example
    -------
    >>> from cabra_analysis.rollouts import synthetic_rollouts
    >>> ds = synthetic_rollouts(n_tasks=2, n_time=20)
    >>> principal_subspaces(ds["hidden"], m=3).dims
    ('task', 'unit', 'pc')
    """
    if not isinstance(da, xr.DataArray):
        raise TypeError(f"da: expected an xarray.DataArray, got {type(da).__name__} (subspace_overlap takes "
                        f"arrays and dicts of them)")
    sample_dims = as_dims(sample_dims, "sample_dims")
    require_named_dims(da, "da", feature_dim=feature_dim, sample_dims=sample_dims)
    padded = bool(np.isnan(da.values).any())

    def _pcs(x: np.ndarray) -> np.ndarray:
        n_s = len(sample_dims)
        flat = x.reshape(x.shape[: x.ndim - n_s - 1] + (-1, x.shape[-1]))
        if not padded:
            return principal_components_np(flat, m, center)
        lead = flat.shape[:-2]
        out = np.empty(lead + (flat.shape[-1], m))
        for i in np.ndindex(lead):
            out[i] = principal_components_np(_samples(flat[i], "da"), m, center)
        return out

    out = xr.apply_ufunc(
        _pcs, da, input_core_dims=[sample_dims + [feature_dim]],
        output_core_dims=[[feature_dim, dims.PC]], exclude_dims=set(),
    )
    out = out.assign_coords({dims.PC: np.arange(m)})
    out.attrs = dict(method="pca", m=int(m), center=int(center), cabra_version=cabra_version())
    return out


def _samples(x: np.ndarray, name: str) -> np.ndarray:
    """(samples, features) without the NaN padding rows (every feature NaN); partial NaN is refused."""
    return np.concatenate(drop_padding(x[None], name))


def _group_samples(value: Any, name: str, feature_dim: str, sample_dims: list[str]) -> np.ndarray:
    """One group's pooled samples, (samples, features): from a DataArray (its ``sample_dims`` and
    ``feature_dim``), an array of (samples, features) or (trials, time, features), or a list of
    per-trial (time_i, features) arrays."""
    if isinstance(value, xr.DataArray):
        require_named_dims(value, name, feature_dim=feature_dim, sample_dims=sample_dims)
        extra = [d for d in value.dims if d not in sample_dims and d != feature_dim]
        if extra:
            raise ValueError(f"{name}: has dims {extra} besides sample_dims={sample_dims} and "
                             f"feature_dim={feature_dim!r}: add them to sample_dims, or select one group")
        value = value.transpose(*sample_dims, feature_dim).values
    elif isinstance(value, (list, tuple)):
        value = pad_trials(value, name)
    arr = to_numpy(value, name)
    if arr.ndim not in (2, 3):
        raise ValueError(f"{name}: expected a group of shape (samples, features) or (trials, time, features), "
                         f"got shape {arr.shape}")
    return _samples(arr.reshape(-1, arr.shape[-1]), name)


def subspace_overlap(
    data: Any, m: int, dim: str = dims.TASK, feature_dim: str = dims.UNIT,
    sample_dims: str | Sequence[str] = (dims.CONDITION, dims.REPEAT, dims.TIME),
    center: bool = True,
) -> xr.DataArray:
    """Pairwise principal-subspace overlap between groups (task x task).

    Parameters
    ----------
    data : DataArray, array, or dict / list of per-group arrays
        * a DataArray with ``dim``, ``feature_dim`` and ``sample_dims`` (name yours with those
          keywords); samples whose features are all NaN are padding and are left out;
        * a numpy array or torch tensor of shape (groups, samples, features) or
          (groups, trials, time, features);
        * a dict (labels: its keys) or list (labels 0, 1, ...) of per-group data: DataArrays with
          ``sample_dims`` and ``feature_dim``, arrays of shape (samples, features) or (trials, time,
          features), or lists of per-trial (time_i, features) arrays; sample counts free to differ.
    m : int
        Components per group (paper: 12 teacher, 25 student).
    dim : str, default "task"
        The pairwise axis (for dict, list and array input, the name the result gives it).
    feature_dim, sample_dims, center
        As in :func:`principal_subspaces`.

    Returns
    -------
    xarray.DataArray
        dims (..., dim, dim + "_other"), symmetric, ones on the diagonal; attrs ``chance`` = m / features.

    Examples
    --------
    >>> from cabra_analysis.rollouts import synthetic_rollouts
    >>> ds = synthetic_rollouts(n_tasks=3, n_time=20)
    >>> ov = subspace_overlap(ds["hidden"], m=2)
    >>> ov.dims, round(float(ov[0, 0]), 6)
    (('task', 'task_other'), 1.0)
    >>> rng = np.random.default_rng(0)                  # your own states: (trials, time, units) per condition
    >>> mine = {"left": rng.standard_normal((12, 50, 8)), "right": rng.standard_normal((7, 50, 8))}
    >>> subspace_overlap(mine, m=2, dim="condition").dims
    ('condition', 'condition_other')
    """
    m = check_int(m, "m")
    sample_dims = as_dims(sample_dims, "sample_dims")
    other = dims.other(dim)
    attrs = dict(method="principal_subspace_overlap", m=int(m), center=int(center), feature_dim=feature_dim,
                 sample_dims=",".join(sample_dims))
    if not isinstance(data, xr.DataArray) and not is_collection(data):
        arr = to_numpy(data, "data")
        if arr.ndim not in (3, 4):
            raise ValueError(f"data: expected an array of shape (groups, samples, features) or (groups, trials, "
                             f"time, features), got shape {arr.shape}; for one group pass a dict or a list of groups")
        data = list(arr)
    if is_collection(data):
        items = collection_items(data, "data")
        samples = [_group_samples(v, f"data[{k!r}]", feature_dim, sample_dims) for k, v in items]
        widths = {s.shape[-1] for s in samples}
        if len(widths) > 1:
            raise ValueError(f"data: every group needs the same number of features, got {sorted(widths)}")
        P = np.stack([principal_components_np(s, m, center) for s in samples])  # (groups, features, m)
        labels = [k for k, _ in items]
        ov = xr.DataArray(overlap_np(P[:, None], P[None, :]), dims=(dim, other),
                          coords={dim: labels, other: labels}, name="subspace_overlap")
        ov.attrs = dict(attrs, chance=m / samples[0].shape[-1], cabra_version=cabra_version())
        return ov
    require_named_dims(data, "data", dim=dim)
    P = principal_subspaces(data, m, feature_dim, sample_dims, center)
    Q = P.rename({dim: other})
    ov = xr.apply_ufunc(
        lambda p, q: overlap_np(p[..., :, None, :, :], q[..., None, :, :, :]),
        P, Q, input_core_dims=[[dim, feature_dim, dims.PC], [other, feature_dim, dims.PC]],
        output_core_dims=[[dim, other]],
    )
    ov.name = "subspace_overlap"
    ov.attrs = dict(attrs, chance=m / data.sizes[feature_dim], cabra_version=cabra_version())
    return ov


def random_overlap_baseline(
    n_features: int, m: int, n_samples: int = 10_000, seed: int | None = 0,
    chunk: int = 500,
) -> xr.Dataset:
    """Overlap of random ``m``-dim subspaces of ``R^n_features``: analytic and sampled.

    Pairs of bases come from QR of Gaussian matrices (uniform on the Grassmannian).

    Parameters
    ----------
    n_features : int
        Ambient dimension ``N``.
    m : int
        Subspace dimension.
    n_samples : int, default 10000
        Number of random pairs (the paper's protocol: 10,000 random bases).
    seed : int or None, default 0
        Seed of ``numpy.random.default_rng``.
    chunk : int, default 500
        Pairs drawn per batch (memory).

    Returns
    -------
    xarray.Dataset
        ``overlap`` (dim ``shuffle``), ``mean``, ``std``, ``q05``, ``q95`` and ``analytic``
        (``m / N``).

    Example
    -------
    >>> b = random_overlap_baseline(50, 5, n_samples=2000, seed=0)
    >>> float(b["analytic"]), abs(float(b["mean"]) - 0.1) < 0.005
    (0.1, True)
    """
    n_features = check_int(n_features, "n_features")
    m = check_int(m, "m")
    n_samples = check_int(n_samples, "n_samples")
    chunk = check_int(chunk, "chunk")
    if m > n_features:
        raise ValueError(f"m={m} is larger than n_features={n_features}")
    rng = np.random.default_rng(seed)
    values = np.empty(n_samples)
    for start in range(0, n_samples, chunk):
        n = min(chunk, n_samples - start)
        P, _ = np.linalg.qr(rng.standard_normal((n, n_features, m)))
        Q, _ = np.linalg.qr(rng.standard_normal((n, n_features, m)))
        values[start:start + n] = overlap_np(P, Q)
    da = xr.DataArray(values, dims=[dims.SHUFFLE], name="overlap")
    return xr.Dataset(
        {
            "overlap": da,
            "mean": da.mean(),
            "std": da.std(ddof=1) if n_samples > 1 else xr.DataArray(np.nan),
            "q05": da.quantile(0.05).drop_vars("quantile"),
            "q95": da.quantile(0.95).drop_vars("quantile"),
            "analytic": xr.DataArray(m / n_features),
        },
        attrs=dict(method="random_subspace_overlap", n_features=n_features, m=m,
                   n_samples=n_samples, seed=-1 if seed is None else int(seed),
                   cabra_version=cabra_version()),
    )
