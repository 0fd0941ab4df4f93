"""Input checks and conversions shared by the metrics (private).

Every public metric converts its inputs here, so that the messages are the same
everywhere: they say what was expected and what arrived.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import xarray as xr

from . import dims

__all__: list[str] = []


def to_numpy(x: Any, name: str = "data") -> np.ndarray:
    """Return ``x`` as a float64 numpy array without importing torch.

    Torch tensors are recognised by duck typing (``.detach().cpu().numpy()``).
    The result may share memory with ``x``: callers never write into it.
    """
    if isinstance(x, xr.DataArray):
        x = x.values
    elif hasattr(x, "detach") and hasattr(x, "cpu"):  # torch.Tensor, duck-typed
        x = x.detach().cpu().numpy()
    try:
        arr = np.asarray(x)
    except Exception as err:  # pragma: no cover - message only
        raise TypeError(f"{name}: expected an array-like, got {type(x).__name__}") from err
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    ):
        raise TypeError(f"{name}: expected a real numeric array, got dtype {arr.dtype}")
    return arr.astype(np.float64, copy=False)


def check_finite(arr: np.ndarray, name: str = "data") -> None:
    """Raise ``ValueError`` naming how many entries are NaN or infinite."""
    bad = ~np.isfinite(arr)
    if bad.any():
        n_nan = int(np.isnan(arr).sum())
        n_inf = int(bad.sum()) - n_nan
        raise ValueError(
            f"{name}: expected finite values, found {n_nan} NaN and {n_inf} infinite "
            f"entries out of {arr.size}"
        )


def trials_array(x: Any, name: str = "data", time_dim: str = dims.TIME,
                 feature_dim: str = dims.UNIT, what: str = "an array") -> np.ndarray:
    """``x`` as a (trials, time, features) numpy array, unchecked: numpy / torch of shape (time,
    features) gets one trial, (trials, time, features) is taken as is; a DataArray must carry
    ``time_dim`` and ``feature_dim`` (:func:`require_named_dims`), its other dims stacked into trials
    (C order). ``what`` names the expected input in the shape error."""
    if isinstance(x, xr.DataArray):
        require_named_dims(x, name, time_dim=time_dim, feature_dim=feature_dim)
        rest = [d for d in x.dims if d not in (time_dim, feature_dim)]
        arr = to_numpy(x.transpose(*rest, time_dim, feature_dim), name)
        return arr.reshape(-1, arr.shape[-2], arr.shape[-1])
    arr = to_numpy(x, name)
    if arr.ndim == 2:
        return arr[None]
    if arr.ndim != 3:
        raise ValueError(f"{name}: expected {what} of shape (trials, time, features) or (time, features), "
                         f"got shape {arr.shape}")
    return arr


def as_trials(x: Any, name: str = "data", time_dim: str = dims.TIME,
              feature_dim: str = dims.UNIT) -> np.ndarray:
    """Return data as a float64 array of shape (trials, time, features) (:func:`trials_array`),
    non-empty, finite and measurable (:func:`check_measurable`)."""
    arr = trials_array(x, name, time_dim, feature_dim)
    if min(arr.shape) < 1:
        raise ValueError(f"{name}: expected a non-empty array, got shape {arr.shape}")
    check_finite(arr, name)
    check_measurable(arr, name, what="its dynamics")
    return arr


#: the largest magnitude whose squares, summed over up to 1e8 samples, stay finite in float64
MAX_MAGNITUDE = 1e150


def check_measurable(arr: np.ndarray, name: str = "data", what: str = "its principal subspace") -> None:
    """Refuse finite data the metrics cannot measure, naming the input and the reason: values so large
    that their squares overflow, or no variance at all (constant data, or values so small that their
    squares underflow to 0)."""
    if arr.size == 0:
        return
    big = float(np.abs(arr).max())
    if big > MAX_MAGNITUDE:
        raise ValueError(f"{name}: has values up to {big:.1e}, too large: their squares overflow (covariances become "
                         f"inf); rescale the data (e.g. divide it by its standard deviation)")
    flat = arr.reshape(-1, arr.shape[-1])
    if not np.any(np.square(flat - flat.mean(axis=0))):
        raise ValueError(f"{name}: has zero variance (constant data, or values so small that their squares "
                         f"underflow): {what} is undefined")


def require_dims(da: xr.DataArray, required: tuple[str, ...] | list[str], name: str = "data") -> None:
    """Raise ``ValueError`` naming every dim of ``required`` that ``da`` lacks."""
    missing = [d for d in required if d not in da.dims]
    if missing:
        raise ValueError(
            f"{name}: expected dims {tuple(required)}, missing {missing}; "
            f"it has dims {tuple(da.dims)}"
        )


def check_int(value: Any, name: str, minimum: int = 1) -> int:
    """Return ``value`` as int, raising if it is not an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name}: expected an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value}")
    return int(value)


def require_named_dims(da: xr.DataArray, name: str = "data", **keywords: str | Sequence[str]) -> None:
    """Raise ``ValueError`` for every dim a keyword names that ``da`` lacks, naming the keyword that
    fixes it (``keywords`` maps each argument, e.g. ``trial_dims``, to the dim(s) it names)."""
    missing = {kw: [d for d in ([v] if isinstance(v, str) else list(v)) if d not in da.dims]
               for kw, v in keywords.items()}
    missing = {kw: ds for kw, ds in missing.items() if ds}
    if missing:
        what = "; ".join(f"{', '.join(map(repr, ds))} (named by {kw}={keywords[kw]!r})" for kw, ds in missing.items())
        raise ValueError(f"{name}: has dims {tuple(da.dims)}, missing {what}: pass the names your data uses, e.g. "
                         + ", ".join(f"{kw}=..." for kw in missing))


def as_dims(value: str | Sequence[str], name: str) -> list[str]:
    """A dim argument as a list: a string names one dim (never split into letters)."""
    if isinstance(value, str):
        return [value]
    out = list(value)
    if not all(isinstance(d, str) for d in out):
        raise TypeError(f"{name}: expected a dim name or a sequence of dim names, got {value!r}")
    return out


def is_collection(x: Any) -> bool:
    """Whether ``x`` is a dict or a list/tuple of per-group arrays (not one nested numeric list)."""
    if isinstance(x, Mapping):
        return True
    if isinstance(x, (list, tuple)) and len(x) > 0:
        return all(isinstance(v, xr.DataArray) or hasattr(v, "shape") for v in x)
    return False


def collection_items(x: Any, name: str) -> list[tuple[Any, Any]]:
    """``(label, value)`` pairs of a dict (its keys) or a list/tuple (labels 0, 1, ...)."""
    items = list(x.items()) if isinstance(x, Mapping) else list(enumerate(x))
    if not items:
        raise ValueError(f"{name}: expected at least one group, got an empty {type(x).__name__}")
    return items


def drop_padding(trials: np.ndarray, name: str = "data") -> list[np.ndarray]:
    """Per trial of (trials, time, features), the time steps that are not NaN padding.

    A step whose features are all NaN is padding (unequal trial lengths stored in one array, as
    rollouts of tasks of different lengths are); a step with only some features NaN is refused,
    as are infinite values and trials that are all padding.
    """
    out = []
    for i, trial in enumerate(trials):
        nan = np.isnan(trial)
        pad = nan.all(axis=-1)
        if (nan & ~pad[:, None]).any():
            raise ValueError(f"{name}: trial {i} has time steps with some features NaN: NaN is read as padding "
                             f"only when every feature of a step is NaN")
        keep = trial[~pad]
        check_finite(keep, name)
        if len(keep) == 0:
            raise ValueError(f"{name}: trial {i} is all NaN padding")
        out.append(keep)
    return out


def pad_trials(trials: Sequence[Any], name: str = "data") -> np.ndarray:
    """Trials of unequal lengths, (time_i, features) each, as one (trials, time, features) array with
    NaN padding at the end of the shorter ones (what :func:`drop_padding` removes)."""
    arrs = [to_numpy(t, f"{name}[{i}]") for i, t in enumerate(trials)]
    if not arrs:
        raise ValueError(f"{name}: expected at least one trial, got none")
    for i, a in enumerate(arrs):
        if a.ndim != 2 or a.shape[-1] != arrs[0].shape[-1] or len(a) == 0:
            raise ValueError(f"{name}[{i}]: expected a (time, features) array with {arrs[0].shape[-1]} features "
                             f"like the first trial's, got shape {a.shape}")
        check_finite(a, f"{name}[{i}]")
    out = np.full((len(arrs), max(len(a) for a in arrs), arrs[0].shape[-1]), np.nan)
    for i, a in enumerate(arrs):
        out[i, :len(a)] = a
    return out
