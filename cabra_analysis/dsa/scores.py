"""The DSA scores between two operators, as dsa-metric 2.0.2 defines them.

Contract: :func:`operator_distance` scores two square operators (``HavokOperator`` or
matrices, never modified):

- ``"euclidean"``: ``min_C ||A - C B C^T||_F`` over all orthogonal ``C`` (both determinant
  components), after scaling each operator to unit Frobenius norm; in [0, 2].
- ``"angular"``: ``arccos(<A, C B C^T>)`` at the same ``C``, of the unit operators; in [0, pi].
- ``"wasserstein"`` (dsa-metric's default): the squared 2-Wasserstein distance between the
  eigenvalue sets of the *unnormalised* operators, as points in the plane with uniform
  weights, no square root. For operators of different sizes dsa-metric has two conventions:
  ``SimilarityTransformDist`` given two matrices pads the smaller set with zeros
  (``wasserstein_padding="zeros"``), its ``DSA`` class, which hands it the eigenvalues,
  transports the two sets as they are, weights ``1/n`` and ``1/m`` (``"none"``).

The first two come from the Procrustes search of :mod:`cabra_analysis.dsa.procrustes`, a
local search whose value is the lowest minimum found; the third is exact (a linear assignment,
or a linear programme for sets of different sizes).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse
from scipy.optimize import linear_sum_assignment, linprog
from threadpoolctl import threadpool_limits

from .._checks import check_finite, check_int, to_numpy
from .havok import HavokOperator
from .procrustes import DEFAULT_TOL, _check_tol, _procrustes, _unit, _UnitOperator

__all__ = ["SCORE_METHODS", "WASSERSTEIN_PADDINGS", "operator_distance"]

SCORE_METHODS = ("euclidean", "angular", "wasserstein")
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
        Defined in :mod:`cabra_analysis.dsa.scores`. "euclidean" is in [0, 2], "angular"
        in [0, pi].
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


def _check_same_size(A: np.ndarray, B: np.ndarray, score_method: str) -> None:
    if A.shape != B.shape:
        raise ValueError(
            f"score_method={score_method!r} needs operators of the same size, got "
            f"{A.shape} and {B.shape}; use a common rank or score_method='wasserstein'"
        )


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

