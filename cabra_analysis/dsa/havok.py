"""The HAVOK operator: the linear map DSA compares, fitted to delay-embedded data.

Contract: :func:`fit_operator` returns the :class:`HavokOperator` ``A_v`` that dsa-metric
2.0.2's ``DMD`` fits (principal component regression on the right singular vectors of the
Hankel matrix, ridge ``lamb``), computed in float64, optionally after a PCA reduction of the
data (centred over trials and time, as sklearn's PCA). ``A_v`` is defined up to ``D A_v D``
with ``D = diag(+-1)`` (the signs of singular vectors): compare eigenvalues or distances, not
entries. Trials of unequal lengths (a list of (time_i, features) arrays, or NaN padding) are
fitted as the definition reads: each trial contributes its own rows to the Hankel matrix, and
``V-``, ``V+`` are taken within each trial. Parameters are checked before any work, and a rank
the data cannot support is a ``ValueError`` that names a fix.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.fft

from .. import _lapack, dims
from .._checks import check_int
from .embedding import (
    Trials,
    _as_system,
    _by_length,
    _embedded_lengths,
    _lengths,
    _n_features,
    _rows,
    _sum_grams,
    delay_embed,
)

__all__ = ["DEFAULT_LAMB", "HavokOperator", "fit_operator"]

DEFAULT_LAMB = 1e-8  # the ridge of dsa-metric's DMD


@dataclass(frozen=True)
class HavokOperator:
    """A fitted HAVOK operator ``A_v`` and what it was fitted with.

    Attributes
    ----------
    A_v : numpy.ndarray, shape (rank, rank)
        The compared matrix, ``v_{t+1} ~ A_v v_t`` in right-singular-vector coordinates.
    singular_values : numpy.ndarray, shape (rank,)
        The leading singular values of the Hankel matrix.
    n_delays, delay_interval, rank : int
        Embedding and truncation.
    lamb : float
        Ridge.
    modes : numpy.ndarray, shape (n_delays * features, rank)
        The leading left singular vectors ``U`` of ``H^T`` (columns of the embedding).
    components : numpy.ndarray or None, shape (features, n_components)
        The PCA basis when the data were reduced, else ``None``.

    Example
    -------
    >>> import numpy as np
    >>> X = np.random.default_rng(0).standard_normal((2, 40, 3))
    >>> op = fit_operator(X, n_delays=3, rank=6)
    >>> op.A_v.shape, op.eigenvalues.shape
    ((6, 6), (6,))
    """

    A_v: np.ndarray
    singular_values: np.ndarray
    n_delays: int
    delay_interval: int
    rank: int
    lamb: float
    modes: np.ndarray = field(repr=False)
    components: np.ndarray | None = field(default=None, repr=False)

    @property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``A_v`` (complex, unsorted)."""
        return np.linalg.eigvals(self.A_v)

    @property
    def full_operator(self) -> np.ndarray:
        """``U S A_v S^-1 U^T`` in the embedding space: free of the singular-vector signs."""
        s = self.singular_values
        return (self.modes * s) @ self.A_v @ (self.modes / s).T


def _pca_reduce(X: Trials, n_components: int) -> tuple[Trials, np.ndarray]:
    """PCA of one system, centred over every time step of every trial pooled; the trials keep
    their form (an array, or a list of trials of unequal lengths)."""
    N = _n_features(X)
    n_components = check_int(n_components, "n_components")
    if n_components > N:
        raise ValueError(
            f"n_components={n_components} is larger than the number of features {N}"
        )
    flat = X.reshape(-1, N) if isinstance(X, np.ndarray) else np.concatenate(X)
    centred = flat - flat.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    W = vt[:n_components].T  # (N, m)
    Z = centred @ W  # (samples, m)
    if isinstance(X, np.ndarray):
        return Z.reshape(X.shape[0], X.shape[1], n_components), W
    return np.split(Z, np.cumsum(_lengths(X))[:-1]), W


def _project(data: np.ndarray, U: np.ndarray, s: np.ndarray, p: int, tau: int) -> np.ndarray:
    """``V = H U S^-1`` for (trials, time, features) of one length: (trials, T', rank)."""
    K, T, N = data.shape
    rank = U.shape[1]
    t_emb = T - (p - 1) * tau
    # row (k, t) is sum_j x_{k, t + j tau} U_{p-1-j}, a correlation in time, computed by FFT
    # (t + j tau <= T - 1 < L: no wrap-around).
    L = scipy.fft.next_fast_len(T, real=True)
    filt = np.zeros((L, N, rank))
    filt[: (p - 1) * tau + 1: tau] = U.reshape(p, N, rank)[::-1]
    xf = scipy.fft.rfft(data, n=L, axis=1).transpose(1, 0, 2)  # (F, K, N)
    hf = np.conj(scipy.fft.rfft(filt, axis=0))  # (F, N, r)
    V = scipy.fft.irfft(np.matmul(xf, hf), n=L, axis=0)[:t_emb].transpose(1, 0, 2)  # (K, T', r)
    V /= s
    return V


def fit_operator(
    X: Any,
    n_delays: int = 1,
    delay_interval: int = 1,
    rank: int | None = None,
    n_components: int | None = None,
    lamb: float = DEFAULT_LAMB,
    *,
    time_dim: str = dims.TIME,
    feature_dim: str = dims.UNIT,
) -> HavokOperator:
    """Fit the HAVOK operator ``A_v`` exactly as dsa-metric 2.0.2 defines it, in float64.

    Parameters
    ----------
    X : array_like, list of arrays, or xarray.DataArray
        (trials, time, features) or (time, features); numpy, torch, or a DataArray with
        ``time_dim`` and ``feature_dim`` (its other dims are stacked into trials). Trials of
        unequal lengths: a list of (time_i, features) arrays, or NaN padding (a time step
        whose features are all NaN is padding, dropped at the start or end of a trial; some
        features NaN is an error). Each trial needs ``(n_delays - 1) * delay_interval + 2``
        time steps.
    n_delays : int, default 1
        Number of delay blocks (the paper's lag p=90 is ``n_delays=90``).
    delay_interval : int, default 1
        Steps between delay blocks.
    rank : int or None, default None
        Columns of ``V`` kept; ``None`` keeps all ``n_delays * features``. A rank larger
        than the embedding is an error (dsa-metric clips it silently).
    n_components : int or None, default None
        If given, PCA-reduce the data (centred over the time steps of all trials pooled) to
        this many dims first.
    lamb : float, default 1e-8
        Ridge of the regression, as dsa-metric.
    time_dim, feature_dim : str
        Dim names for DataArray input.

    Returns
    -------
    HavokOperator

    Example
    -------
    >>> import numpy as np
    >>> rng = np.random.default_rng(1)
    >>> A = np.array([[0.9, -0.2], [0.2, 0.9]])           # a damped rotation
    >>> x = np.zeros((300, 2)); x[0] = 1.0
    >>> for t in range(299): x[t + 1] = A @ x[t]
    >>> op = fit_operator(x, n_delays=1, rank=2)
    >>> np.sort_complex(op.eigenvalues).round(6)
    array([0.9-0.2j, 0.9+0.2j])
    >>> trials = [x[:300], x[:120], x[:45]]                # trials of unequal lengths
    >>> np.sort_complex(fit_operator(trials, rank=2).eigenvalues).round(6)
    array([0.9-0.2j, 0.9+0.2j])
    """
    data = _as_system(X, "X", time_dim, feature_dim)
    components = None
    if n_components is not None:
        data, components = _pca_reduce(data, n_components)
    groups = _by_length(data)  # (trials, time, features) per trial length
    N = _n_features(data)
    p = check_int(n_delays, "n_delays")
    tau = check_int(delay_interval, "delay_interval")
    t_emb = _embedded_lengths(_lengths(data), p, tau, min_rows=2)  # Hankel rows per trial
    K = len(t_emb)
    n_cols = p * N
    if rank is None:
        rank = n_cols
    rank = check_int(rank, "rank")
    if rank > n_cols:
        raise ValueError(
            f"rank={rank} is larger than the embedding: n_delays * features = "
            f"{p} * {N} = {n_cols}"
        )
    n_rows = int(t_emb.sum())
    if rank > n_rows - K:
        counted = (f"{K} trial(s) x {t_emb[0] - 1} transitions = {n_rows - K}" if len(groups) == 1
                   else f"{K} trials with {n_rows - K} transitions in all")
        raise ValueError(
            f"rank={rank} needs more embedded samples: {counted} < rank; use fewer delays or a lower rank"
        )
    if not np.isfinite(lamb) or lamb < 0:
        raise ValueError(f"lamb: expected a finite non-negative float, got {lamb!r}")

    G = _sum_grams(groups, p, tau)  # H^T H: the sum of the trials' Grams
    # LAPACK dsyevr, as scipy.linalg.eigh(G, subset_by_index=..., driver="evr") but
    # without holding the GIL (fits run in threads)
    evals, U = _lapack.eigh_top(G, rank)
    evals, U = evals[::-1], U[:, ::-1]
    top = max(evals[0], np.finfo(float).tiny)
    if evals[-1] <= 1e-12 * top:
        raise ValueError(
            f"rank={rank} exceeds the numerical rank of the Hankel matrix (singular value "
            f"{rank} is {np.sqrt(max(evals[-1], 0.0)):.2e} of {np.sqrt(top):.2e}); use a lower rank"
        )
    if evals[-1] < 1e-10 * top:
        # the Gram matrix squares the condition number: use a thin SVD of H instead
        H = _rows([delay_embed(g, p, tau).reshape(-1, n_cols) for g in groups])  # (n_rows, n_cols)
        _, s, vt = np.linalg.svd(H, full_matrices=False)
        U = vt[:rank].T
        s = s[:rank]
    else:
        s = np.sqrt(evals)

    # V = H U S^-1, and V-, V+ within each trial
    Vs = [_project(g, U, s, p, tau) for g in groups]  # (trials, T', r) per length
    v_minus = _rows([V[:, :-1].reshape(-1, rank) for V in Vs])
    v_plus = _rows([V[:, 1:].reshape(-1, rank) for V in Vs])
    gram = v_minus.T @ v_minus
    gram[np.diag_indices_from(gram)] += lamb
    A_v = np.linalg.solve(gram, v_minus.T @ v_plus).T
    return HavokOperator(
        A_v=A_v, singular_values=s, n_delays=p, delay_interval=tau, rank=rank,
        lamb=float(lamb), modes=U, components=components,
    )
