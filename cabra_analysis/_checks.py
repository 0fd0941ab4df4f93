"""Input checks and conversions shared by the metrics (private).

Every public metric converts its inputs here, so that the messages are the same
everywhere: they say what was expected and what arrived.
"""

from __future__ import annotations

from typing import Any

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


def as_trials(x: Any, name: str = "data", time_dim: str = dims.TIME,
              feature_dim: str = dims.UNIT) -> np.ndarray:
    """Return data as a float64 array of shape (trials, time, features).

    numpy / torch input of shape (time, features) gets one trial; (trials, time,
    features) is taken as is. A DataArray must carry ``time_dim`` and
    ``feature_dim``; all its other dims are stacked into trials (C order).
    """
    if isinstance(x, xr.DataArray):
        missing = [d for d in (time_dim, feature_dim) if d not in x.dims]
        if missing:
            raise ValueError(
                f"{name}: expected a DataArray with dims {time_dim!r} and {feature_dim!r}, "
                f"missing {missing}; it has dims {tuple(x.dims)}"
            )
        rest = [d for d in x.dims if d not in (time_dim, feature_dim)]
        x = x.transpose(*rest, time_dim, feature_dim)
        arr = to_numpy(x, name)
        arr = arr.reshape(-1, arr.shape[-2], arr.shape[-1])
    else:
        arr = to_numpy(x, name)
        if arr.ndim == 2:
            arr = arr[None]
        elif arr.ndim != 3:
            raise ValueError(
                f"{name}: expected an array of shape (trials, time, features) or "
                f"(time, features), got shape {arr.shape}"
            )
    if min(arr.shape) < 1:
        raise ValueError(f"{name}: expected a non-empty array, got shape {arr.shape}")
    check_finite(arr, name)
    return arr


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
