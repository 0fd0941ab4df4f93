"""Dynamical Similarity Analysis (DSA), exact and fast, with dsa-metric as a backend.

DSA (Ostrow et al. 2023) compares two dynamical systems through linear operators
fitted to delay-embedded data. This module computes exactly what dsa-metric 2.0.2
computes (read from its source, checked against it in the tests), in float64, and
solves its Procrustes problem over the whole orthogonal group:

1. optional PCA reduction of each system to ``n_components`` dims (centred per
   system over trials and time, as sklearn's PCA does);
2. delay embedding with ``n_delays`` blocks ``delay_interval`` steps apart, newest
   block first, rows stacked trial by trial, no centring (the Hankel matrix ``H``:
   ``trials * T'`` rows, ``n_delays * features`` columns,
   ``T' = T - (n_delays - 1) * delay_interval``). The paper's "lag p=90" is
   ``n_delays=90, delay_interval=1``;
3. the HAVOK operator: ``H^T = U S V^T``, within each trial ``V-`` and ``V+`` are
   ``V`` without its last and first row, first ``rank`` columns kept, and
   ``A_v = [(V-^T V- + lamb I)^-1 V-^T V+]^T`` with ``lamb = 1e-8``. ``A_v`` is
   defined up to ``D A_v D`` (``D = diag(+-1)``, the signs of singular vectors):
   compare eigenvalues or distances, never entries;
4. the score between two operators, after scaling each to unit Frobenius norm:
   ``"euclidean"`` ``min_C ||A - C B C^T||_F`` over all orthogonal ``C`` (both
   determinant components), ``"angular"`` ``arccos(<A, C B C^T>)`` at the same ``C``;
   ``"wasserstein"`` (dsa-metric's default) is the squared 2-Wasserstein distance
   between the eigenvalue sets of the *unnormalised* operators, as points in the
   plane with uniform weights, no square root. For operators of different sizes
   dsa-metric has two conventions: ``SimilarityTransformDist`` given two matrices pads
   the smaller eigenvalue set with zeros, its ``DSA`` class (which hands it the
   eigenvalues) transports the two sets as they are (weights ``1/n`` and ``1/m``).
   ``wasserstein_padding="zeros"`` (our default) gives the first, ``"none"`` the second;
   ``backend="dsa-metric"`` gives the second.

With ``return_alignment=True``, :func:`operator_distance` and :func:`compare` also return
the orthogonal ``C`` the distance was found at (dsa-metric's ``C_star``):
``||A/||A|| - C (B/||B||) C^T||_F`` is the distance, and ``C`` maps ``B``'s coordinates
(e.g. an eigenvector, a mode) onto ``A``'s.

How it is computed: ``H^T H`` comes from lagged covariances (by FFT) and a Toeplitz
recursion over delay blocks, never forming ``H``; its top ``rank`` eigenvectors
(LAPACK ``evr``, float64, called without the GIL: :mod:`cabra_analysis._lapack`) give
``U``, and ``V = H U S^-1`` is a correlation in time, also by FFT. (The Gram matrix
squares the condition number; if the kept singular values span more than 1e5, a thin
SVD of ``H`` is used instead.) At the paper's sizes the eigendecomposition is ~80% of a
fit.

The Procrustes problem is solved by a Riemannian L-BFGS on O(r) in float64 (left
trivialisation ``C -> C cay(Omega)``, Cayley retraction through a block inverse of
``I - Omega/2``), compiled with numba (:mod:`cabra_analysis._lbfgs`; the first call in
a fresh environment compiles for some seconds, then the code is cached on disk),
in the real Schur basis of ``B``. HAVOK operators are close to normal with clustered
eigenvalues (all near the unit circle), so the Hessian is nearly block diagonal over
pairs of Schur blocks and badly conditioned in any other basis; the preconditioner is
the exact inverse of the Gauss-Newton Hessian on each such pair (up to 4 x 4). On the
paper's sizes a run gets in ~300 iterations as low as a diagonally preconditioned one
in ~1500; on operators far from normal (noise-dominated ranks) it helps little, and
more ``max_iter`` pays off there. Starts: the
eigenvalue-matching start (eigenvectors of ``B`` onto those of ``A`` after a linear
assignment of the eigenvalues: exact for normal operators, by Hoffman-Wielandt), the
same with the eigenvectors' phases chosen by phase synchronisation (the leading
eigenvector of the quadratic form the objective is in those phases), each with its
cheapest reflection, and the eigenvectors of ``A + A^T``, ``A^T A``, ``A A^T`` and the
identity with signs chosen greedily, each in both determinant components. For
``A = P B P^T`` (any ``det P``) a start is already (nearly) exact. The landscape has
many local minima, so several runs are kept: operators of size r <= 80 run every
start to convergence (r <= 40 in both orientations, ``||A - C B C^T|| =
||B - C^T A C||``, with four seeded random starts for r <= 32); larger ones probe every
start briefly and polish the best of each determinant component (in both orientations
up to r = 120). No local search guarantees the global minimum; the lowest found is
returned.
The r x r products run on one BLAS thread; :func:`compare` spreads fits and pairs over
threads (``n_jobs``; the heavy parts release the GIL), starting each pair as soon as its
two operators are fitted, and computes each operator's eigen- and Schur decompositions
once, not once per pair.

What the paper's numbers may carry: the paper computed DSA with dsa-metric, which
optimises ``C`` with Adam through a Cayley map from a random start (1500 steps,
float32, no seed). The Cayley map reaches no orthogonal matrix with eigenvalue -1,
so sign flips of singular vectors (which any change of the data's basis produces)
are out of its reach: for a rollout and a copy with rotated observations it returns
~0.13 where the true distance is ~1e-5, and on different systems it stops above the
minimum (1e-4 to 2e-4 at small sizes; 8e-4 to 3e-3 above ours at the paper's rank 150
on synthetic rollouts). Distances from the paper are therefore upper bounds that may
be inflated, most where the systems are most alike. Ours is a local search too, with
more and better starts: at rank 150, runs from different starts end at local minima
up to ~1e-3 apart, and the lowest found is returned. ``backend="dsa-metric"`` gives
the package's own numbers through the same call.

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

from __future__ import annotations

import logging
import random
import warnings
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Mapping, Sequence

import numpy as np
import scipy.fft
import scipy.linalg
import scipy.sparse
import xarray as xr
from numpy.lib.stride_tricks import sliding_window_view
from scipy.optimize import linear_sum_assignment
from threadpoolctl import threadpool_limits

from . import _lapack, _lbfgs, dims
from ._checks import as_trials, check_finite, check_int, to_numpy
from ._version import cabra_version

__all__ = [
    "SCORE_METHODS",
    "BACKENDS",
    "HavokOperator",
    "delay_embed",
    "hankel_gram",
    "fit_operator",
    "operator_distance",
    "compare",
]

SCORE_METHODS = ("euclidean", "angular", "wasserstein")
BACKENDS = ("cabra", "dsa-metric")
DEFAULT_LAMB = 1e-8
DEFAULT_TOL = 1e-7  # relative fall of the alignment's loss over 10 iterations that ends a run


# --------------------------------------------------------------------------------------
# delay embedding and the HAVOK operator
# --------------------------------------------------------------------------------------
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


def _pca_reduce(X: np.ndarray, n_components: int) -> tuple[np.ndarray, np.ndarray]:
    K, T, N = X.shape
    n_components = check_int(n_components, "n_components")
    if n_components > N:
        raise ValueError(
            f"n_components={n_components} is larger than the number of features {N}"
        )
    flat = X.reshape(-1, N)
    centred = flat - flat.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    W = vt[:n_components].T  # (N, m)
    return (centred @ W).reshape(K, T, n_components), W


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
    X : array_like or xarray.DataArray
        (trials, time, features) or (time, features); numpy, torch, or a DataArray with
        ``time_dim`` and ``feature_dim`` (its other dims are stacked into trials).
    n_delays : int, default 1
        Number of delay blocks (the paper's lag p=90 is ``n_delays=90``).
    delay_interval : int, default 1
        Steps between delay blocks.
    rank : int or None, default None
        Columns of ``V`` kept; ``None`` keeps all ``n_delays * features``. A rank larger
        than the embedding is an error (dsa-metric clips it silently).
    n_components : int or None, default None
        If given, PCA-reduce the data (centred) to this many dims first.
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
    """
    data = as_trials(X, "X", time_dim, feature_dim)
    components = None
    if n_components is not None:
        data, components = _pca_reduce(data, n_components)
    K, T, N = data.shape
    p = check_int(n_delays, "n_delays")
    tau = check_int(delay_interval, "delay_interval")
    t_emb = _check_delays(T, p, tau, min_rows=2)
    n_cols = p * N
    if rank is None:
        rank = n_cols
    rank = check_int(rank, "rank")
    if rank > n_cols:
        raise ValueError(
            f"rank={rank} is larger than the embedding: n_delays * features = "
            f"{p} * {N} = {n_cols}"
        )
    n_rows = K * t_emb
    if rank > n_rows - K:
        raise ValueError(
            f"rank={rank} needs more embedded samples: {K} trial(s) x {t_emb - 1} "
            f"transitions = {n_rows - K} < rank; use fewer delays or a lower rank"
        )
    if not np.isfinite(lamb) or lamb < 0:
        raise ValueError(f"lamb: expected a finite non-negative float, got {lamb!r}")

    G = _hankel_gram(data, p, tau)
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
        H = delay_embed(data, p, tau).reshape(n_rows, n_cols)
        _, s, vt = np.linalg.svd(H, full_matrices=False)
        U = vt[:rank].T
        s = s[:rank]
    else:
        s = np.sqrt(evals)

    # V = H U S^-1: row (k, t) is sum_j x_{k, t + j tau} U_{p-1-j}, a correlation in time,
    # computed by FFT (t + j tau <= T - 1 < L: no wrap-around).
    L = scipy.fft.next_fast_len(T, real=True)
    filt = np.zeros((L, N, rank))
    filt[: (p - 1) * tau + 1: tau] = U.reshape(p, N, rank)[::-1]
    xf = scipy.fft.rfft(data, n=L, axis=1).transpose(1, 0, 2)  # (F, K, N)
    hf = np.conj(scipy.fft.rfft(filt, axis=0))  # (F, N, r)
    V = scipy.fft.irfft(np.matmul(xf, hf), n=L, axis=0)[:t_emb].transpose(1, 0, 2)  # (K, T', r)
    V /= s
    v_minus = V[:, :-1].reshape(-1, rank)
    v_plus = V[:, 1:].reshape(-1, rank)
    gram = v_minus.T @ v_minus
    gram[np.diag_indices_from(gram)] += lamb
    A_v = np.linalg.solve(gram, v_minus.T @ v_plus).T
    return HavokOperator(
        A_v=A_v, singular_values=s, n_delays=p, delay_interval=tau, rank=rank,
        lamb=float(lamb), modes=U, components=components,
    )


# --------------------------------------------------------------------------------------
# the Procrustes problem over O(r)
# --------------------------------------------------------------------------------------
def _best_signs(Ws: np.ndarray) -> np.ndarray:
    """Signs ``d`` maximising ``d^T Ws d`` (symmetric ``Ws``): spectral start + greedy flips."""
    n = Ws.shape[0]
    if n == 1:
        return np.ones(1)
    _, vec = np.linalg.eigh(Ws)
    d = np.where(vec[:, -1] >= 0, 1.0, -1.0)
    off = Ws - np.diag(np.diag(Ws))
    field_ = off @ d
    for _ in range(4 * n):
        gain = -4.0 * d * field_  # change of d^T Ws d when flipping d_i
        i = int(np.argmax(gain))
        if gain[i] <= 1e-15 * max(1.0, abs(d @ (Ws @ d))):
            break
        field_ -= 2.0 * d[i] * off[:, i]
        d[i] = -d[i]
    return d


def _flip_cheapest(Ws: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``d`` with the one sign flipped that loses least (moves to the other det component)."""
    off = Ws - np.diag(np.diag(Ws))
    loss = 4.0 * d * (off @ d)
    d2 = d.copy()
    i = int(np.argmin(loss))
    d2[i] = -d2[i]
    return d2


def _symmetric_bases(A: np.ndarray) -> tuple[np.ndarray, ...]:
    """Eigenvectors of ``A + A^T``, ``A^T A`` and ``A A^T`` (the bases of :func:`_starts`)."""
    return tuple(np.linalg.eigh(f)[1] for f in (A + A.T, A.T @ A, A @ A.T))


def _starts(A: np.ndarray, B: np.ndarray, bases_a: Sequence[np.ndarray] | None = None,
            bases_b: Sequence[np.ndarray] | None = None) -> list[np.ndarray]:
    """Closed-form starting points for ``max_C <A, C B C^T>``, both det components.

    ``bases_a``, ``bases_b``: :func:`_symmetric_bases` of ``A`` and ``B`` if already known.
    """
    n = A.shape[0]
    bases_a = _symmetric_bases(A) if bases_a is None else bases_a
    bases_b = _symmetric_bases(B) if bases_b is None else bases_b
    bases = [(np.eye(n), np.eye(n))] + list(zip(bases_a, bases_b))
    starts = []
    for EA, EB in bases:
        MA = EA.T @ A @ EA
        MB = EB.T @ B @ EB
        W = MA * MB
        Ws = 0.5 * (W + W.T)
        d = _best_signs(Ws)
        for dd in (d, _flip_cheapest(Ws, d)):
            starts.append((EA * dd) @ EB.T)
    return starts


def _matching_starts(A: np.ndarray, B: np.ndarray, eig_a: tuple | None = None,
                     eig_b: tuple | None = None) -> list[np.ndarray]:
    """Orthogonal ``C`` mapping eigenvectors of ``B`` onto those of ``A``, eigenvalues matched.

    For normal ``A`` and ``B``, ``min_U ||A - U B U^*||`` over unitary ``U`` is the optimal
    matching of their eigenvalues (Hoffman-Wielandt); HAVOK operators are close to
    normal. The matching is a linear assignment on ``|lambda_i - mu_j|^2`` (``U``, ``W``:
    matched unit eigenvectors of ``A`` and ``B``). The eigenvectors' phases ``z`` (unit
    complex numbers) leave the normal parts matched but not the rest:
    ``<A C, C B>`` with ``C = Re(U diag(z) W^*)`` is the real quadratic form
    ``Re(z^T M1 z + z^* M2 z) / 2``, ``M1 = (U^T A U) o (W^* B^T conj(W))^T``,
    ``M2 = (U^* A U) o (W^* B^T W)^T``, maximised over the torus approximately by its
    leading eigenvector and a projected power iteration (phase synchronisation).
    Returns the orthogonal polar factors of ``C`` for the synchronised phases and for
    ``z = 1``; an empty list if the eigenvectors are not finite. ``eig_a``, ``eig_b``:
    ``np.linalg.eig`` of ``A`` and ``B`` if already known.
    """
    la, Va = np.linalg.eig(A) if eig_a is None else eig_a
    lb, Vb = np.linalg.eig(B) if eig_b is None else eig_b
    if not (np.isfinite(Va).all() and np.isfinite(Vb).all()):  # pragma: no cover
        return []
    rows, cols = linear_sum_assignment(np.abs(la[:, None] - lb[None, :]) ** 2)
    U = Va[:, rows] / np.linalg.norm(Va[:, rows], axis=0)
    W = Vb[:, cols] / np.linalg.norm(Vb[:, cols], axis=0)
    n = A.shape[0]
    M1 = (U.T @ A @ U) * (W.conj().T @ B.T @ W.conj()).T
    M2 = (U.conj().T @ A @ U) * (W.conj().T @ B.T @ W).T
    # the form in x = [Re z, Im z]
    Q = 0.5 * np.block([[M1.real + M2.real, -M1.imag - M2.imag],
                        [M2.imag - M1.imag, M2.real - M1.real]])
    Q = 0.5 * (Q + Q.T)
    evals, evecs = np.linalg.eigh(Q)
    shift = max(0.0, -float(evals[0]))  # makes the power iteration an ascent
    x = evecs[:, -1]
    for _ in range(100):
        z = x[:n] + 1j * x[n:]
        z = z / np.maximum(np.abs(z), 1e-300)
        x = Q @ np.concatenate([z.real, z.imag]) + shift * np.concatenate([z.real, z.imag])
    z = x[:n] + 1j * x[n:]
    z = z / np.maximum(np.abs(z), 1e-300)
    out = []
    for phases in (z, np.ones(n)):
        u, _, vt = np.linalg.svd(((U * phases) @ W.conj().T).real)
        out.append(u @ vt)
    return out


def _gn_diagonal(T: np.ndarray) -> np.ndarray:
    """``D[i, j] = ||T W - W T||_F^2`` for ``W = e_i e_j^T - e_j e_i^T``, all ``i != j``.

    Columns and rows of ``T`` enter through their squared norms:
    ``|T e_i|^2 + |T e_j|^2 + |T^T e_i|^2 + |T^T e_j|^2 - 4 T_ii T_jj + 4 T_ij T_ji``.
    """
    col = np.sum(T * T, axis=0)
    row = np.sum(T * T, axis=1)
    dg = np.diag(T)
    return (col[:, None] + col[None, :] + row[:, None] + row[None, :]
            - 4.0 * dg[:, None] * dg[None, :] + 4.0 * T * T.T)


def _kron(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Kronecker product over the last two axes, broadcast over a leading stack axis."""
    out = np.einsum("...ab,...cd->...acbd", P, Q)
    return out.reshape(*out.shape[:-4], P.shape[-2] * Q.shape[-2], P.shape[-1] * Q.shape[-1])


class _SchurPreconditioner:
    """Block-diagonal inverse Gauss-Newton Hessian of ``Omega -> ||T Omega - Omega T||^2``.

    ``T`` is a real Schur form (1x1 and 2x2 diagonal blocks). Near the optimum ``C^T A C``
    is close to ``T``; HAVOK operators are close to normal with clustered eigenvalues,
    so the Hessian is nearly block diagonal over pairs of Schur blocks ``(I, J)`` but far
    from diagonal in any fixed basis: inside a pair of 2x2 rotation blocks its
    eigenvalues are ``|lambda_I - lambda_J|^2`` and ``|lambda_I - conj(lambda_J)|^2``, which
    a diagonal preconditioner cannot separate. Each block ``(I, J)`` of ``Omega`` (up to 4
    entries) gets the exact inverse of ``L1^T L1 + L2^T L2`` with ``L1 = I (x) T_I -
    T_J^T (x) I`` and ``L2 = I (x) T_I^T - T_J (x) I`` (the maps ``X -> T_I X - X T_J`` and
    ``X -> T_I^T X - X T_J^T``), its diagonal raised to the exact Gauss-Newton diagonal
    (couplings through the off-block part of ``T``) plus ``1e-3`` of its mean.

    The skew coordinates are ordered block by block (``rows``, ``cols``: the upper-triangle
    entry of each coordinate; ``upper``, ``lower``: flat indices of that entry and of its
    mirror), so the preconditioner is one sparse block-diagonal matrix.
    """

    def __init__(self, T: np.ndarray, reg: float = 1e-3):
        n = T.shape[0]
        sub = np.abs(np.diag(T, -1)) > 0
        starts, i = [], 0
        while i < n:
            size = 2 if i + 1 < n and sub[i] else 1
            starts.append((i, size))
            i += size
        D = _gn_diagonal(T)
        reg = reg * float(np.mean(D[np.triu_indices(n, 1)])) + 1e-300
        # group the block pairs by the shapes of their two blocks
        by_shape: dict[tuple[int, int], list[tuple[int, int]]] = {}
        for a, (i0, si) in enumerate(starts):
            for j0, sj in starts[a + 1:]:
                by_shape.setdefault((si, sj), []).append((i0, j0))
        rows, cols, self._groups = [], [], []
        offset = 0
        inside = [i0 for i0, size in starts if size == 2]  # one coordinate per 2x2 block
        if inside:
            r = np.array(inside)
            rows.append(r); cols.append(r + 1)
            self._groups.append((offset, len(inside), 1, (1.0 / (D[r, r + 1] + reg))[:, None, None]))
            offset += len(inside)
        for (si, sj), pairs in by_shape.items():
            i0 = np.array([p[0] for p in pairs]); j0 = np.array([p[1] for p in pairs])
            m = len(pairs)
            ai, bj = np.meshgrid(np.arange(si), np.arange(sj), indexing="ij")
            # coordinates of block (I, J) in column-major order of X = Omega[I, J]
            ri = (i0[:, None] + ai.T.ravel()[None, :])  # (m, si*sj)
            cj = (j0[:, None] + bj.T.ravel()[None, :])
            TI = T[i0[:, None, None] + np.arange(si)[None, :, None], i0[:, None, None] + np.arange(si)[None, None, :]]
            TJ = T[j0[:, None, None] + np.arange(sj)[None, :, None], j0[:, None, None] + np.arange(sj)[None, None, :]]
            eI, eJ = np.eye(si), np.eye(sj)
            TIt, TJt = np.swapaxes(TI, 1, 2), np.swapaxes(TJ, 1, 2)
            L1 = _kron(eJ, TI) - _kron(TJt, eI)  # X -> T_I X - X T_J on vec(X)
            L2 = _kron(eJ, TIt) - _kron(TJ, eI)  # X -> T_I^T X - X T_J^T
            H = np.swapaxes(L1, 1, 2) @ L1 + np.swapaxes(L2, 1, 2) @ L2
            k = si * sj
            diag = H[:, np.arange(k), np.arange(k)]
            H[:, np.arange(k), np.arange(k)] += np.maximum(D[ri, cj] - diag, 0.0) + reg
            rows.append(ri.ravel()); cols.append(cj.ravel())
            self._groups.append((offset, m, k, np.linalg.inv(H)))
            offset += m * k
        self.rows = np.concatenate(rows) if rows else np.zeros(0, int)
        self.cols = np.concatenate(cols) if cols else np.zeros(0, int)
        # as one sparse block-diagonal matrix: a single matvec per application
        ii, jj, vals = [], [], []
        for off, m, k, Hinv in self._groups:
            base = off + k * np.arange(m)[:, None, None]
            ii.append(np.broadcast_to(base + np.arange(k)[None, :, None], Hinv.shape).ravel())
            jj.append(np.broadcast_to(base + np.arange(k)[None, None, :], Hinv.shape).ravel())
            vals.append(Hinv.ravel())
        size = self.rows.size
        self._matrix = scipy.sparse.csr_matrix(
            (np.concatenate(vals), (np.concatenate(ii), np.concatenate(jj))), shape=(size, size)
        ) if size else None
        self.upper = (self.rows * n + self.cols).astype(np.int64)  # flat (row, col), (col, row)
        self.lower = (self.cols * n + self.rows).astype(np.int64)
        mat = self._matrix if size else scipy.sparse.csr_matrix((0, 0))
        self.csr = (mat.indptr.astype(np.int64), mat.indices.astype(np.int64),
                    np.ascontiguousarray(mat.data, dtype=np.float64))

    def __call__(self, v: np.ndarray) -> np.ndarray:
        return self._matrix @ v


def _lbfgs_orthogonal(
    At: np.ndarray, B: np.ndarray, pc: _SchurPreconditioner, max_iter: int = 1000,
    memory: int = 10, gtol: float = 1e-10, ftol: float = 1e-13, tol: float = 0.0,
    window: int = 10, C: np.ndarray | None = None,
) -> tuple:
    """Minimise ``phi(C) = ||C^T A C - B||_F^2 / 2`` over orthogonal ``C``, from ``At = C^T A C``.

    Riemannian L-BFGS in the left trivialisation ``C -> C cay(Omega)``, ``Omega`` skew,
    coordinates its entries above the diagonal (in the order of ``pc.rows, pc.cols``). The
    Euclidean gradient in those coordinates is ``2 skew(B At^T - At^T B)``. ``pc`` is
    the initial inverse Hessian, scaled by ``s^T y / y^T pc(y)`` of the newest pair
    (two-loop recursion, ``memory`` pairs); backtracking Armijo line search along the
    Cayley curve. ``B`` must be upper Hessenberg (the real Schur form of the second
    operator), which halves the products with it. A run stops when the gradient norm is
    below ``gtol``, after three decreases of at most ``ftol`` (relative), once the loss has
    fallen by at most ``tol`` (relative) over the last ``window`` iterations, or when the
    line search fails.
    Only ``At`` is carried unless the start's ``C`` is given (the distance does not need
    it); returns ``(At, phi, iterations)``, or ``(At, phi, iterations, C)`` with ``C`` the
    final orthogonal matrix (``C^T A C = At``) when ``C`` is given. The loop is compiled
    (:mod:`cabra_analysis._lbfgs`) and runs without the GIL.
    """
    B = np.ascontiguousarray(B, dtype=np.float64)
    if np.any(np.tril(B, -2)):
        raise ValueError("_lbfgs_orthogonal: B must be upper Hessenberg (a real Schur form)")
    indptr, indices, data = pc.csr
    C_in = np.zeros((0, 0)) if C is None else np.ascontiguousarray(C, dtype=np.float64)
    At, phi, it, C_out = _lbfgs.lbfgs(
        np.ascontiguousarray(At, dtype=np.float64), B, indptr, indices, data, pc.upper,
        pc.lower, int(max_iter), int(memory), float(gtol), float(ftol), float(tol),
        max(int(window), 1), C_in,
    )
    if C is None:
        return At, float(phi), int(it)
    return At, float(phi), int(it), C_out


class _UnitOperator:
    """An operator scaled to unit Frobenius norm, with what every alignment it enters needs.

    The eigendecomposition, the bases of :func:`_starts` and (on first use) the real
    Schur form with its preconditioner depend on one operator only: :func:`compare`
    computes them once per operator (in the thread that fitted it), not once per pair.
    """

    def __init__(self, M: np.ndarray):
        self.M = M
        self.eig = np.linalg.eig(M)
        self.bases = _symmetric_bases(M)

    @cached_property
    def schur(self) -> tuple[np.ndarray, np.ndarray, _SchurPreconditioner]:
        """``(T, Z, pc)``: ``M = Z T Z^T`` with ``T`` quasi-triangular; ``pc`` built on ``T``."""
        T, Z = scipy.linalg.schur(self.M, output="real")
        return T, Z, _SchurPreconditioner(T)


_SMALL = 40  # operators up to this size: every start, both orientations
_MEDIUM = 80  # up to this size: every start, one orientation
_LARGE = 120  # up to this size: probe and polish in both orientations, beyond in one


def _procrustes(
    A: np.ndarray | _UnitOperator, B: np.ndarray | _UnitOperator, n_restarts: int | None = None,
    seed: int | None = 0, max_iter: int = 300, probe_iter: int = 5, tol: float = 0.0,
    alignment: bool = False,
) -> float | tuple[float, np.ndarray]:
    """``min_C ||A - C B C^T||_F`` over O(n) for unit-Frobenius ``A``, ``B`` (arrays or
    :class:`_UnitOperator`); with ``alignment=True`` also the minimising ``C`` found.

    Works in the real Schur basis of the second operator with
    :class:`_SchurPreconditioner`. Starts: the two eigenvalue-matching starts of
    :func:`_matching_starts`, each with its cheapest single reflection (the other
    determinant component), the eight closed-form starts of :func:`_starts`, and
    ``n_restarts`` random ones. The landscape
    has many local minima (on HAVOK operators of size 150 they spread over ~1e-3), and
    which start ends lowest is hard to tell early; more runs find lower minima, and a
    run costs ~n^3, so the number of runs shrinks with the size:

    - ``n <= 40``: every start runs up to ``max_iter``, in both orientations
      (``||A - C B C^T|| = ||B - C^T A C||``), so the result is symmetric in A and B;
    - ``n <= 80``: every start runs up to ``max_iter``, one orientation;
    - larger: every start gets ``probe_iter`` iterations and the best of each
      determinant component (the worse one only if within 25% in loss) runs up to
      ``max_iter`` more; in both orientations up to ``n = 120``, in one beyond.

    Every run that may go to ``max_iter`` also stops once its loss has fallen by at most
    ``tol`` (relative) over its last 10 iterations.
    """
    A = A if isinstance(A, _UnitOperator) else _UnitOperator(A)
    B = B if isinstance(B, _UnitOperator) else _UnitOperator(B)
    n = A.M.shape[0]
    if n == 1:
        d1 = float(abs(A.M[0, 0] - B.M[0, 0]))
        return (d1, np.ones((1, 1))) if alignment else d1
    n_polish = None if n <= _MEDIUM else 1
    d, C = _procrustes_oriented(A, B, n_restarts, seed, max_iter, probe_iter, n_polish, tol,
                                alignment)
    if n <= _SMALL or _MEDIUM < n <= _LARGE:
        d2, C2 = _procrustes_oriented(B, A, n_restarts, seed, max_iter, probe_iter, n_polish,
                                      tol, alignment)
        if d2 < d:  # ||B - C2 A C2^T|| = ||A - C2^T B C2||
            d, C = d2, (None if C2 is None else C2.T)
    return (d, C) if alignment else d


def _procrustes_oriented(
    uA: _UnitOperator, uB: _UnitOperator, n_restarts: int | None, seed: int | None,
    max_iter: int, probe_iter: int, n_polish: int | None = None, tol: float = 0.0,
    alignment: bool = False,
) -> tuple[float, np.ndarray | None]:
    """The solver of :func:`_procrustes` in one orientation. ``n_polish``: how many starts
    of each determinant component are polished after the probe (``None``: every start
    runs to ``max_iter``, no probe). Returns ``(distance, C)``, ``C`` the orthogonal
    matrix with ``||A - C B C^T||_F = distance`` when ``alignment``, else ``None``.

    The runs minimise ``||C'^T A C' - T_B||`` with ``B = Z T_B Z^T`` (real Schur form), so
    the alignment of ``A`` and ``B`` is ``C = C' Z^T``."""
    A, B = uA.M, uB.M
    n = A.shape[0]
    Bz, Z, pc = uB.schur  # B = Z Bz Z^T, Bz quasi-triangular
    if n_restarts is None:
        n_restarts = 4 if n <= 32 else 0
    starts = []
    for C0 in _matching_starts(A, B, uA.eig, uB.eig):
        C0 = C0 @ Z
        W = (C0.T @ A @ C0) * Bz
        k = int(np.argmin(W.sum(axis=0) + W.sum(axis=1) - 2.0 * np.diag(W)))
        C1 = C0.copy()
        C1[:, k] = -C1[:, k]  # the cheapest reflection: the other det component
        starts += [C0, C1]
    starts += [C @ Z for C in _starts(A, B, uA.bases, uB.bases)]
    if n_restarts:
        rng = np.random.default_rng(seed)
        for _ in range(n_restarts):
            q, r = np.linalg.qr(rng.standard_normal((n, n)))
            starts.append(q * np.sign(np.diag(r)))
    def run(At, C, iters, run_tol):
        """(At, phi, C) after ``iters`` iterations from ``At = C^T A C`` (``C`` may be None)."""
        out = _lbfgs_orthogonal(At, Bz, pc, iters, tol=run_tol, C=C)
        return out[0], out[1], (out[3] if C is not None else None)

    pool = [(float(np.sign(np.linalg.det(C))), C.T @ A @ C, C if alignment else None)
            for C in starts]
    if n_polish is None:  # every start to convergence
        finals = [run(At, C, max_iter, tol)[1:] for _, At, C in pool]
    else:
        # probe every start briefly; polish the best of each determinant component (the
        # other component only if it is close)
        pool = [(phi, d, At, C) for d, (At, phi, C) in (
            (d, run(At, C, probe_iter, 0.0)) for d, At, C in pool)]
        pool.sort(key=lambda item: item[0])
        survivors = []
        for sign in (1.0, -1.0):
            survivors += [item for item in pool if item[1] == sign][:n_polish]
        finals = [run(At, C, max_iter, tol)[1:]
                  for phi, _, At, C in survivors if phi <= 1.25 * pool[0][0] + 1e-12]
    phi, C = min(finals, key=lambda item: item[0])
    return float(np.sqrt(2.0 * phi)), (None if C is None else C @ Z.T)


WASSERSTEIN_PADDINGS = ("zeros", "none")


def _check_padding(padding: str) -> str:
    if padding not in WASSERSTEIN_PADDINGS:
        raise ValueError(f"wasserstein_padding: expected one of {WASSERSTEIN_PADDINGS}, "
                         f"got {padding!r}")
    return padding


def _wasserstein_eigs(ea: np.ndarray, eb: np.ndarray, padding: str = "zeros") -> float:
    """Squared 2-Wasserstein between two eigenvalue sets in the plane, uniform weights.

    ``padding="zeros"``: the smaller set is padded with zeros to the larger's size
    (dsa-metric's ``SimilarityTransformDist`` given two matrices); ``"none"``: the sets keep
    their sizes, weights ``1/n`` and ``1/m`` (dsa-metric's ``DSA`` class, which hands
    ``SimilarityTransformDist`` the eigenvalues). Equal sizes: both are the same optimal
    assignment.
    """
    _check_padding(padding)
    if ea.size == eb.size or padding == "zeros":
        n = max(ea.size, eb.size)
        a = np.zeros(n, complex); a[:ea.size] = ea
        b = np.zeros(n, complex); b[:eb.size] = eb
        cost = np.abs(a[:, None] - b[None, :]) ** 2
        rows, cols = linear_sum_assignment(cost)
        return float(cost[rows, cols].sum() / n)
    # unequal uniform measures: the transport problem itself (a linear programme, exact)
    from scipy.optimize import linprog

    n, m = ea.size, eb.size
    cost = np.abs(ea[:, None] - eb[None, :]) ** 2  # (n, m)
    rows = scipy.sparse.kron(scipy.sparse.eye(n), np.ones((1, m)))  # sum_j P_ij = 1/n
    cols = scipy.sparse.kron(np.ones((1, n)), scipy.sparse.eye(m))  # sum_i P_ij = 1/m
    res = linprog(cost.ravel(), A_eq=scipy.sparse.vstack([rows, cols]).tocsr(),
                  b_eq=np.concatenate([np.full(n, 1.0 / n), np.full(m, 1.0 / m)]),
                  bounds=(0, None), method="highs")
    if not res.success:  # pragma: no cover - the problem is always feasible and bounded
        raise RuntimeError(f"wasserstein: the transport problem failed: {res.message}")
    return float(res.fun)


def _as_operator(A: Any, name: str) -> np.ndarray:
    if isinstance(A, HavokOperator):
        A = A.A_v
    arr = to_numpy(A, name)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        raise ValueError(f"{name}: expected a square matrix, got shape {arr.shape}")
    check_finite(arr, name)
    return arr


def operator_distance(
    A: Any, B: Any, score_method: str = "euclidean", *, n_restarts: int | None = None,
    seed: int | None = 0, max_iter: int = 300, tol: float = DEFAULT_TOL,
    return_alignment: bool = False, wasserstein_padding: str = "zeros",
) -> float | tuple[float, np.ndarray]:
    """DSA score between two operators (``HavokOperator`` or square matrices).

    Parameters
    ----------
    A, B : HavokOperator or array_like, shape (r, r)
        Operators; they are not modified.
    score_method : {"euclidean", "angular", "wasserstein"}, default "euclidean"
        See the module docstring. "euclidean" is in [0, 2], "angular" in [0, pi].
    n_restarts : int or None, default None
        Extra random orthogonal starts (seeded by ``seed``) besides the 12 closed-form
        ones; ``None``: 4 for operators of size <= 32, else 0.
    seed : int or None, default 0
        Seed for the random starts.
    max_iter : int, default 300
        L-BFGS iterations of each polished run (for operators larger than 80, after 5
        iterations from each of the 12 closed-form starts; up to 80, every start is
        polished). More iterations can only lower the distance.
    tol : float, default 1e-7
        A polished run also stops once its loss has fallen by at most ``tol`` (relative)
        over its last 10 iterations (converged: on the paper's sizes this saves a few
        percent of the iterations and changes distances by < 1e-7 of themselves). ``0``:
        run to ``max_iter`` unless the loss stops decreasing altogether.
    return_alignment : bool, default False
        Also return the orthogonal ``C`` found (dsa-metric's ``C_star``): with
        ``a = A / ||A||_F`` and ``b = B / ||B||_F``, ``||a - C b C^T||_F`` is the returned
        "euclidean" distance (the "angular" one is ``arccos(<a, C b C^T>)``). ``C`` maps
        ``B``'s coordinates onto ``A``'s: a mode ``w`` of ``B`` (``b w = mu w``) is
        compared with ``C w`` in ``A``. For ``HavokOperator`` inputs these are the
        right-singular-vector coordinates of each fit (their signs are arbitrary; ``C``
        absorbs them). Not for "wasserstein", which aligns no coordinates.
    wasserstein_padding : {"zeros", "none"}, default "zeros"
        For "wasserstein" between operators of different sizes: "zeros" pads the smaller
        eigenvalue set with zeros (as dsa-metric's ``SimilarityTransformDist`` given the
        two matrices); "none" transports the two sets as they are, uniform weights ``1/n``
        and ``1/m`` (as dsa-metric's ``DSA`` class, which passes it the eigenvalues). The
        same for operators of one size.

    Returns
    -------
    float, or (float, numpy.ndarray of shape (r, r)) with ``return_alignment``

    Example
    -------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> A = rng.standard_normal((6, 6))
    >>> P, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    >>> operator_distance(A, P @ A @ P.T) < 1e-8
    True
    >>> d, C = operator_distance(A, P @ A @ P.T, return_alignment=True)
    >>> bool(np.allclose(C @ C.T, np.eye(6)) and np.allclose(C @ P @ A @ P.T @ C.T, A))
    True

    Eigenvalue sets of different sizes, the two conventions:

    >>> a, b = np.diag([1.0, 1.0]), np.diag([1.0, 1.0, 1.0, 1.0])
    >>> operator_distance(a, b, "wasserstein"), operator_distance(a, b, "wasserstein",
    ...                                                           wasserstein_padding="none")
    (0.5, 0.0)
    """
    if score_method not in SCORE_METHODS:
        raise ValueError(f"score_method: expected one of {SCORE_METHODS}, got {score_method!r}")
    _check_padding(wasserstein_padding)
    A = _as_operator(A, "A")
    B = _as_operator(B, "B")
    if score_method == "wasserstein":
        if return_alignment:
            raise ValueError("return_alignment: score_method='wasserstein' compares eigenvalues "
                             "and aligns no coordinates; use 'euclidean' or 'angular'")
        return _wasserstein_eigs(np.linalg.eigvals(A), np.linalg.eigvals(B), wasserstein_padding)
    _check_same_size(A, B, score_method)
    max_iter = check_int(max_iter, "max_iter", minimum=0)
    n_restarts = None if n_restarts is None else check_int(n_restarts, "n_restarts", minimum=0)
    tol = _check_tol(tol)
    # both run on one BLAS thread: r x r products are too small to gain from more, and
    # threads that wait on each other slow thousands of them down badly on shared cores
    return _aligned_score(_unit(A), _unit(B), score_method, n_restarts, seed, max_iter, tol,
                          bool(return_alignment))


def _check_tol(tol: float) -> float:
    try:
        tol = float(tol)
    except (TypeError, ValueError):
        raise ValueError(f"tol: expected a finite float >= 0, got {tol!r}") from None
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol: expected a finite float >= 0, got {tol!r}")
    return tol


def _check_same_size(A: np.ndarray, B: np.ndarray, score_method: str) -> None:
    if A.shape != B.shape:
        raise ValueError(
            f"score_method={score_method!r} needs operators of the same size, got "
            f"{A.shape} and {B.shape}; use a common rank or score_method='wasserstein'"
        )


def _unit(A: np.ndarray) -> _UnitOperator:
    """``A`` scaled to unit Frobenius norm, with its decompositions (one BLAS thread)."""
    norm = np.linalg.norm(A)
    if norm == 0:
        raise ValueError("operators must be non-zero to be scaled to unit Frobenius norm")
    with threadpool_limits(limits=1, user_api="blas"):
        return _UnitOperator(A / norm)


def _aligned_score(uA: _UnitOperator, uB: _UnitOperator, score_method: str,
                   n_restarts: int | None, seed: int | None, max_iter: int,
                   tol: float, alignment: bool = False) -> float | tuple[float, np.ndarray]:
    """The "euclidean" or "angular" score of :func:`operator_distance` from unit operators
    (with ``alignment``: ``(score, C)``)."""
    _check_same_size(uA.M, uB.M, score_method)
    with threadpool_limits(limits=1, user_api="blas"):
        d, C = _procrustes(uA, uB, n_restarts=n_restarts, seed=seed, max_iter=max_iter, tol=tol,
                           alignment=True) if alignment else (
            _procrustes(uA, uB, n_restarts=n_restarts, seed=seed, max_iter=max_iter, tol=tol),
            None)
    if score_method == "angular":
        d = float(np.arccos(np.clip(1.0 - 0.5 * d * d, -1.0, 1.0)))
    return (d, C) if alignment else d


# --------------------------------------------------------------------------------------
# pairwise comparison over collections
# --------------------------------------------------------------------------------------
def _is_single(x: Any, dim: str) -> bool:
    if isinstance(x, Mapping) or isinstance(x, (list, tuple)):
        return False
    if isinstance(x, xr.DataArray):
        return dim not in x.dims
    return True


def _collection(x: Any, dim: str, name: str, time_dim: str, feature_dim: str):
    """Return (labels, list of (trials, time, features) arrays) for a collection input."""
    if isinstance(x, Mapping):
        labels = list(x.keys())
        items = list(x.values())
    elif isinstance(x, (list, tuple)):
        labels = list(range(len(x)))
        items = list(x)
    elif isinstance(x, xr.DataArray) and dim in x.dims:
        labels = list(x[dim].values)
        items = [x.isel({dim: i}) for i in range(x.sizes[dim])]
    else:
        labels, items = [0], [x]
    if not items:
        raise ValueError(f"{name}: expected at least one system, got an empty collection")
    arrays = [
        as_trials(item, f"{name}[{label!r}]", time_dim, feature_dim)
        for label, item in zip(labels, items)
    ]
    return labels, arrays


def _dsa_metric_matrix(xs, ys, *, n_delays, delay_interval, rank, lamb, score_method,
                       seed, options):
    """Run dsa-metric's own ``DSA`` on copies of the data; returns an (nx, ny) array.

    The caller's global state is left as it was: torch is seeded inside a forked RNG state,
    dsa-metric's warnings are silenced only here, and the root logger is restored after the
    first import of dsa-metric (its dependency pydmd calls ``logging.basicConfig`` when
    imported, which would make the caller's own ``basicConfig`` a no-op), and so is Python's
    ``random`` state (pydmd 2025.8 draws from it when imported).
    """
    root = logging.getLogger()
    root_handlers, root_level = list(root.handlers), root.level
    python_rng = random.getstate()
    try:
        import torch
        from DSA import DSA
    except ImportError as err:  # pragma: no cover - dependency declared in pyproject
        raise ImportError("backend='dsa-metric' needs the dsa-metric package (import DSA)") from err
    finally:
        random.setstate(python_rng)
        for handler in [h for h in root.handlers if h not in root_handlers]:
            root.removeHandler(handler)
            handler.close()
        root.setLevel(root_level)
    X = [np.array(x, copy=True) for x in xs]  # dsa-metric normalises in place
    Y = None if ys is None else [np.array(y, copy=True) for y in ys]
    kwargs = dict(n_delays=n_delays, delay_interval=delay_interval, rank=rank, lamb=lamb)
    kwargs.update(options or {})
    with torch.random.fork_rng(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if seed is not None:
            torch.manual_seed(seed)
        model = DSA(X, Y, score_method=score_method, device="cpu", verbose=False,
                    n_jobs=1, **kwargs)
        out = np.asarray(model.fit_score(), dtype=float)
    nx, ny = len(xs), len(xs if ys is None else ys)
    return out.reshape(nx, ny)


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
) -> xr.DataArray | tuple[xr.DataArray, xr.DataArray]:
    """DSA between systems: a labelled pairwise matrix, or one number for two systems.

    Parameters
    ----------
    X : array, list, dict or xarray.DataArray
        Systems to compare. A list or dict holds one system per entry (dict keys become
        labels); a DataArray with dim ``dim`` holds one system per entry along it. A
        system is (trials, time, features) or (time, features): numpy, torch, or a
        DataArray with ``time_dim`` and ``feature_dim`` (other dims stacked into trials).
        A single system (not a collection) needs ``Y``.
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
        Name of the pairwise axis; the output dims are ``(dim, dim + "_other")``.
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
    """
    from tqdm.auto import tqdm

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
    x_labels, xs = _collection(X, dim, "X", time_dim, feature_dim)
    y_labels, ys = (x_labels, None) if Y is None else _collection(Y, dim, "Y", time_dim, feature_dim)
    systems = xs if ys is None else xs + ys

    # validate parameters on every system before any long work
    for i, arr in enumerate(systems):
        n_feat = arr.shape[2] if n_components is None else check_int(n_components, "n_components")
        if n_components is not None and n_components > arr.shape[2]:
            raise ValueError(f"n_components={n_components} is larger than the {arr.shape[2]} "
                             f"features of system {i}")
        _check_delays(arr.shape[1], n_delays, delay_interval, min_rows=2)
        if rank is not None and check_int(rank, "rank") > n_delays * n_feat:
            raise ValueError(
                f"rank={rank} is larger than the embedding of system {i}: n_delays * features "
                f"= {n_delays} * {n_feat} = {n_delays * n_feat}"
            )
    reduced = systems
    if n_components is not None:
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
        n_x = len(xs)
        # pairs as indices into `reduced`: X with itself above the diagonal, or X with Y
        pairs = ([(i, j) for i in range(n_x) for j in range(i + 1, n_x)] if ys is None
                 else [(i, n_x + j) for i in range(n_x) for j in range(len(ys))])
        max_iter = check_int(max_iter, "max_iter", minimum=0)
        n_restarts = None if n_restarts is None else check_int(n_restarts, "n_restarts", minimum=0)
        tol = _check_tol(tol)

        def fit(arr: np.ndarray):
            op = fit_operator(arr, n_delays, delay_interval, rank, None, lamb)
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
            reduced, pairs, fit, score,
            _n_jobs(n_jobs),
            tqdm(total=len(reduced), desc="DSA: fitting operators", disable=not progress,
                 leave=False),
            tqdm(total=len(pairs), desc="DSA: comparing", disable=not progress, leave=False),
        )
        values = np.zeros((n_x, n_x if ys is None else len(ys)))
        aligns: np.ndarray | None = None
        if return_alignment:
            r = rank if rank is not None else n_delays * reduced[0].shape[2]
            aligns = np.zeros(values.shape + (r, r))
            if ys is None:
                aligns[np.arange(n_x), np.arange(n_x)] = np.eye(r)
        for (i, j), d in zip(pairs, dists):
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


def _n_jobs(n_jobs: int | None) -> int:
    if n_jobs is not None:
        return check_int(n_jobs, "n_jobs")
    from threadpoolctl import threadpool_info

    blas = [pool["num_threads"] for pool in threadpool_info() if pool.get("user_api") == "blas"]
    return max(1, min(blas)) if blas else 1


def _fit_and_align(systems: Sequence[np.ndarray], pairs: Sequence[tuple[int, int]], fit, distance,
                   n_jobs: int, fit_bar, pair_bar) -> list[float]:
    """Fit every system, then ``distance(op_i, op_j)`` for each pair ``(i, j)``; in order.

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
    out: dict[tuple[int, int], float] = {}
    with threadpool_limits(limits=1, user_api="blas"):
        if n_jobs <= 1:
            for k, x in enumerate(systems):
                ops[k] = fit(x)
                fit_bar.update()
            for i, j in pairs:
                out[i, j] = distance(ops[i], ops[j])
                pair_bar.update()
        else:
            from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

            waiting = list(pairs)  # pairs with an operator not yet fitted
            with ThreadPoolExecutor(n_jobs) as pool:
                try:
                    pending = {pool.submit(fit, x): ("fit", k) for k, x in enumerate(systems)}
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


def _dist_version(dist: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "unknown"
