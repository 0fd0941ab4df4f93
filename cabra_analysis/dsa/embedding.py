"""Delay embedding and the Gram matrix of the Hankel matrix.

Contract: :func:`delay_embed` lays trials out as dsa-metric 2.0.2 does (``n_delays`` blocks
``delay_interval`` steps apart, newest block first, rows stacked trial by trial, no centring);
:func:`hankel_gram` returns ``H^T H`` of that layout, equal to the product of the embedded
matrix with itself to rounding, without forming ``H``. Inputs are (trials, time, features) or
(time, features), numpy, torch or xarray, and are never modified; too few time steps for the
delays asked for is a ``ValueError`` that says how many are needed.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.fft
from numpy.lib.stride_tricks import sliding_window_view

from .._checks import as_trials, check_int

__all__ = ["delay_embed", "hankel_gram"]


def _check_delays(n_time: int, n_delays: int, delay_interval: int, min_rows: int = 2) -> int:
    n_delays = check_int(n_delays, "n_delays")
    delay_interval = check_int(delay_interval, "delay_interval")
    span = (n_delays - 1) * delay_interval
    if n_time - span < min_rows:
        raise ValueError(
            f"n_delays={n_delays} with delay_interval={delay_interval} needs at least "
            f"{span + min_rows} time steps (a window of {span + 1} steps and {min_rows - 1} "
            f"step(s) to predict), got {n_time}"
        )
    return n_time - span


def delay_embed(X: Any, n_delays: int, delay_interval: int = 1) -> np.ndarray:
    """Delay-embed trials into the Hankel layout dsa-metric uses.

    Row ``(k, t)`` is ``[x_{k,t+(p-1)tau}, ..., x_{k,t+tau}, x_{k,t}]`` (newest block
    first) with ``p = n_delays`` and ``tau = delay_interval``; no centring.

    Parameters
    ----------
    X : array_like, shape (trials, time, features) or (time, features)
        Data; torch tensors are accepted.
    n_delays : int
        Number of delay blocks ``p``.
    delay_interval : int, default 1
        Steps between blocks ``tau``.

    Returns
    -------
    numpy.ndarray, shape (trials, time - (p - 1) * tau, p * features)
        A new array (the input is not modified).

    Example
    -------
    >>> import numpy as np
    >>> x = np.arange(5.0).reshape(5, 1)
    >>> delay_embed(x, n_delays=2)[0]
    array([[1., 0.],
           [2., 1.],
           [3., 2.],
           [4., 3.]])
    """
    X = as_trials(X, "X")
    n_trials, n_time, n_feat = X.shape
    t_emb = _check_delays(n_time, n_delays, delay_interval, min_rows=1)
    span = (n_delays - 1) * delay_interval
    win = sliding_window_view(X, span + 1, axis=1)  # (K, T', N, span+1), a view
    blocks = win[..., ::-1][..., ::delay_interval]  # (K, T', N, p), newest first
    return np.ascontiguousarray(blocks.transpose(0, 1, 3, 2)).reshape(
        n_trials, t_emb, n_delays * n_feat
    )


def hankel_gram(X: Any, n_delays: int, delay_interval: int = 1) -> np.ndarray:
    """``H^T H`` of the Hankel matrix without forming ``H``.

    Uses lagged covariances and the recursion
    ``G[u+1, v+1] = G[u, v] + (terms entering) - (terms leaving the window)`` over
    blocks, so the cost is ``O(p K T N^2 + p^2 N^2 K tau)`` instead of
    ``O(K T p^2 N^2)``.

    Parameters
    ----------
    X : array_like, shape (trials, time, features) or (time, features)
        Data.
    n_delays, delay_interval : int
        As in :func:`delay_embed`.

    Returns
    -------
    numpy.ndarray, shape (p * features, p * features)
        Equal to ``H.T @ H`` with ``H = delay_embed(X, ...).reshape(-1, p * features)``.

    Example
    -------
    >>> import numpy as np
    >>> X = np.random.default_rng(0).standard_normal((3, 20, 2))
    >>> H = delay_embed(X, 4).reshape(-1, 8)
    >>> bool(np.allclose(hankel_gram(X, 4), H.T @ H))
    True
    """
    X = as_trials(X, "X")
    return _hankel_gram(X, check_int(n_delays, "n_delays"), check_int(delay_interval, "delay_interval"))


def _hankel_gram(X: np.ndarray, p: int, tau: int) -> np.ndarray:
    K, T, N = X.shape
    t_emb = _check_delays(T, p, tau, min_rows=1)
    # Gu[u, v] = sum_{k, t < T'} x_{k, t + u tau} x_{k, t + v tau}^T, offsets in steps of tau.
    # First block row: lagged covariances over the window t < T', by FFT (no wrap-around
    # because t + lag <= T - 1 < L).
    L = scipy.fft.next_fast_len(T, real=True)
    xf = scipy.fft.rfft(X, n=L, axis=1)  # (K, F, N)
    xf_win = scipy.fft.rfft(X[:, :t_emb], n=L, axis=1)
    cross = np.matmul(np.conj(xf_win).transpose(1, 2, 0), xf.transpose(1, 0, 2))  # (F, N, N)
    lagged = scipy.fft.irfft(cross, n=L, axis=0)  # (L, N, N): sum_t x_t^T x_{t + l}
    Gu = np.empty((p, N, p, N))
    Gu[0] = lagged[: (p - 1) * tau + 1: tau].transpose(1, 0, 2)
    if p > 1:
        span = (p - 1) * tau
        # rows (k, s) with s < tau, columns (u, n) for u < p - 1
        e0 = X[:, :span].reshape(K, p - 1, tau, N).transpose(0, 2, 1, 3).reshape(K * tau, -1)
        e1 = X[:, t_emb:t_emb + span].reshape(K, p - 1, tau, N).transpose(0, 2, 1, 3).reshape(K * tau, -1)
        delta = (e1.T @ e1 - e0.T @ e0).reshape(p - 1, N, p - 1, N)
        for u in range(1, p):  # blocks v >= u only; the others are their transposes
            Gu[u, :, u:, :] = Gu[u - 1, :, u - 1:-1, :] + delta[u - 1, :, u - 1:, :]
        for u in range(p - 1):
            Gu[u + 1:, :, u, :] = Gu[u, :, u + 1:, :].transpose(1, 2, 0)
    for u in range(p):  # the FFT leaves the diagonal blocks symmetric only to rounding
        D = Gu[u, :, u, :]
        Gu[u, :, u, :] = 0.5 * (D + D.T)
    # Hankel block i has offset (p - 1 - i) tau: reverse both block axes
    return np.ascontiguousarray(Gu[::-1, :, ::-1, :]).reshape(p * N, p * N)

