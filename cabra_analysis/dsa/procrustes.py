"""The Procrustes problem of DSA over the whole orthogonal group O(r).

Contract: :func:`_procrustes` returns ``min_C ||A - C B C^T||_F`` over orthogonal ``C``
(both determinant components) for operators ``A``, ``B`` of unit Frobenius norm, and with
``alignment=True`` the ``C`` it was found at. It is a local search from many starts, so the
value is the lowest minimum found (an upper bound on the global one); the same inputs and
``seed`` give the same bits, whatever the number of threads around it, because every r x r
product runs on one BLAS thread. The inner loop (:func:`_lbfgs_orthogonal`, compiled in
:mod:`cabra_analysis._lbfgs`) releases the GIL.

The pieces, in the order a call uses them: :class:`_UnitOperator` keeps what depends on one
operator only (eigen- and real Schur decompositions, the bases of the closed-form starts);
:func:`_matching_starts` and :func:`_starts` give the starting points;
:class:`_SchurPreconditioner` is the block-diagonal inverse Gauss-Newton Hessian in the real
Schur basis of ``B``; :func:`_lbfgs_orthogonal` runs Riemannian L-BFGS from one start;
:func:`_procrustes` decides how many starts run how far, in which orientations, by size.
``docs/methods_dsa.md`` describes the method and what it costs.
"""

from __future__ import annotations

from functools import cached_property
from typing import Sequence

import numpy as np
import scipy.linalg
import scipy.sparse
from scipy.optimize import linear_sum_assignment
from threadpoolctl import threadpool_limits

from .. import _lbfgs

__all__ = ["DEFAULT_TOL"]

DEFAULT_TOL = 1e-7  # relative fall of the alignment's loss over 10 iterations that ends a run


def _check_tol(tol: float) -> float:
    try:
        tol = float(tol)
    except (TypeError, ValueError):
        raise ValueError(f"tol: expected a finite float >= 0, got {tol!r}") from None
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol: expected a finite float >= 0, got {tol!r}")
    return tol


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
    Schur form with its preconditioner depend on one operator only:
    :func:`~cabra_analysis.dsa.compare` computes them once per operator (in the thread that
    fitted it), not once per pair.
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


def _unit(A: np.ndarray) -> _UnitOperator:
    """``A`` scaled to unit Frobenius norm, with its decompositions (one BLAS thread)."""
    norm = np.linalg.norm(A)
    if norm == 0:
        raise ValueError("operators must be non-zero to be scaled to unit Frobenius norm")
    with threadpool_limits(limits=1, user_api="blas"):
        return _UnitOperator(A / norm)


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
