"""The alignment's L-BFGS loop over O(r), compiled (numba, without the GIL) (private).

One iteration is an r x r LU inverse (the Cayley retraction), two general and two
triangular r x r products, and ~40 vector operations of length r (r - 1) / 2. In numpy
the vector operations cost about as much as the products at r = 150, and each takes
the GIL, so threads aligning pairs at the same time ran little faster than one.
Compiled, the vector work is fused and a whole run releases the GIL. The products call
scipy's BLAS and LAPACK (``dgemm``, ``dtrmm`` found through
:func:`cabra_analysis._lapack.address`, on preallocated buffers, and numba's
``np.linalg.inv``, ``np.dot``); they run on the
calling thread's BLAS limit. ``B`` is in real Schur form, so ``B X`` and ``X B`` are a
triangular product plus the 2 x 2 blocks' subdiagonal entries (half the flops).

The first call compiles (seconds) and caches the machine code next to this file (or in
numba's user cache); later processes load it in a fraction of a second.

Arrays are C-ordered; BLAS/LAPACK read them as Fortran arrays, i.e. transposed, which
the comments of each call spell out.
"""

from __future__ import annotations

import llvmlite.binding as llvm
import numba
import numpy as np
from numba import types

from . import _lapack

__all__: list[str] = []

_vp = types.voidptr
for _module, _name in (("blas", "ddot"), ("blas", "dgemm"), ("blas", "dtrmm"),
                       ("lapack", "dgetrf"), ("lapack", "dgetri")):
    llvm.add_symbol(f"cabra_{_name}", _lapack.address(_module, _name))
_ddot = types.ExternalFunction("cabra_ddot", types.float64(*([_vp] * 5)))
_dgemm = types.ExternalFunction("cabra_dgemm", types.void(*([_vp] * 13)))
_dtrmm = types.ExternalFunction("cabra_dtrmm", types.void(*([_vp] * 11)))
_dgetrf = types.ExternalFunction("cabra_dgetrf", types.void(*([_vp] * 6)))
_dgetri = types.ExternalFunction("cabra_dgetri", types.void(*([_vp] * 7)))

# Fortran character arguments: CHARS[i:] points at one of them
CHARS = np.frombuffer(b"NTLR", dtype=np.uint8).copy()
_N, _T, _L, _R = 0, 1, 2, 3

_jit = numba.njit(cache=True, nogil=True, fastmath=False)


@_jit
def _dot(x, y):
    """``x . y`` for contiguous float64 vectors (BLAS ``ddot``)."""
    ints = np.array([x.size, 1], dtype=np.int32)
    return _ddot(ints[0:].ctypes.data, x.ctypes.data, ints[1:].ctypes.data, y.ctypes.data,
                 ints[1:].ctypes.data)


@_jit
def _matmul(a, b):
    """``a @ b`` for C-contiguous float64 matrices, a new C-contiguous array (``dgemm``).

    Fortran computes ``out^T = b^T a^T`` from the buffers as they are.
    """
    m, k = a.shape
    n = b.shape[1]
    out = np.empty((m, n))
    ints = np.array([n, m, k], dtype=np.int32)
    one_zero = np.array([1.0, 0.0])
    chars = CHARS.copy()
    _dgemm(chars[_N:].ctypes.data, chars[_N:].ctypes.data, ints[0:].ctypes.data,
           ints[1:].ctypes.data, ints[2:].ctypes.data, one_zero[0:].ctypes.data, b.ctypes.data,
           ints[0:].ctypes.data, a.ctypes.data, ints[2:].ctypes.data, one_zero[1:].ctypes.data,
           out.ctypes.data, ints[0:].ctypes.data)
    return out


@_jit
def _inv_lu(M):
    """``M^-1`` by LAPACK ``getrf``/``getri`` on a copy (C order: LAPACK inverts the
    transpose it sees, which leaves the inverse in C order)."""
    n = M.shape[0]
    out = M.copy()
    ints = np.array([n, 64 * n, 0], dtype=np.int32)  # n, lwork, info
    ipiv = np.empty(n, dtype=np.int32)
    work = np.empty(64 * n)
    _dgetrf(ints[0:].ctypes.data, ints[0:].ctypes.data, out.ctypes.data, ints[0:].ctypes.data,
            ipiv.ctypes.data, ints[2:].ctypes.data)
    if ints[2] != 0:
        raise np.linalg.LinAlgError("Cayley retraction: singular I - Omega/2")
    _dgetri(ints[0:].ctypes.data, out.ctypes.data, ints[0:].ctypes.data, ipiv.ctypes.data,
            work.ctypes.data, ints[1:].ctypes.data, ints[2:].ctypes.data)
    if ints[2] != 0:
        raise np.linalg.LinAlgError("Cayley retraction: singular I - Omega/2")
    return out


@_jit
def _gemm(chars, ints, one_zero, a, trans_a, b, trans_b, out):
    """``out = op(a) @ op(b)`` (square, C order); ``op`` transposes when ``trans_*``.

    Fortran sees the transposes: it computes ``out^T = op(b)^T op(a)^T`` from ``b^T`` and
    ``a^T``, so ``b`` goes first and each keeps its own "N" or "T".
    """
    ta = chars[_T:].ctypes.data if trans_a else chars[_N:].ctypes.data
    tb = chars[_T:].ctypes.data if trans_b else chars[_N:].ctypes.data
    n = ints.ctypes.data
    _dgemm(tb, ta, n, n, n, one_zero[0:].ctypes.data, b.ctypes.data, n, a.ctypes.data, n,
           one_zero[1:].ctypes.data, out.ctypes.data, n)


@_jit
def _trmm_upper(chars, ints, one_zero, U, out, left):
    """``out = U @ out`` (``left``) or ``out @ U`` for upper-triangular ``U`` (C order).

    Fortran sees ``U^T`` (lower) and ``out^T``: ``U X`` is ``X^T U^T`` (side "R"), ``X U``
    is ``U^T X^T`` (side "L").
    """
    side = chars[_R:].ctypes.data if left else chars[_L:].ctypes.data
    n = ints.ctypes.data
    _dtrmm(side, chars[_L:].ctypes.data, chars[_N:].ctypes.data, chars[_N:].ctypes.data, n, n,
           one_zero[0:].ctypes.data, U.ctypes.data, n, out.ctypes.data, n)


@_jit
def _apply_pc(indptr, indices, data, v, out):
    """``out = P v`` for the preconditioner ``P`` in CSR form."""
    for i in range(out.size):
        acc = 0.0
        for p in range(indptr[i], indptr[i + 1]):
            acc += data[p] * v[indices[p]]
        out[i] = acc


@_jit
def _state(At, B, U, sub, chars, ints, one_zero, upper, lower, g, Tt, P1, P2):
    """``phi = ||At - B||^2 / 2``; ``g`` (out): the skew coordinates of ``B At^T - At^T B``.

    ``B = U + sum_i B[i+1, i] e_{i+1} e_i^T`` over the 2 x 2 blocks' first rows ``sub``.
    ``Tt``, ``P1``, ``P2``: r x r work buffers.
    """
    n = At.shape[0]
    phi = 0.0
    for i in range(n):
        for j in range(n):
            d = At[i, j] - B[i, j]
            phi += d * d
            Tt[j, i] = At[i, j]
    P1[:] = Tt
    _trmm_upper(chars, ints, one_zero, U, P1, True)  # U At^T
    P2[:] = Tt
    _trmm_upper(chars, ints, one_zero, U, P2, False)  # At^T U
    for s in range(sub.size):
        i = sub[s]
        b = B[i + 1, i]
        for j in range(n):
            P1[i + 1, j] += b * Tt[i, j]  # row i + 1 of B At^T
            P2[j, i] += b * Tt[j, i + 1]  # column i of At^T B
    P1f = P1.ravel()
    P2f = P2.ravel()
    for k in range(upper.size):
        u = upper[k]
        l = lower[k]
        g[k] = (P1f[u] - P2f[u]) - (P1f[l] - P2f[l])
    return 0.5 * phi


@_jit
def _inv_dissipative(M):
    """``M^-1`` for ``M`` whose symmetric part is ``>= I`` (here ``I - Omega/2``, ``Omega`` skew).

    Recursive 2 x 2 block inversion through the Schur complement, down to blocks of <= 64
    (LAPACK ``getrf``/``getri``): most of the work becomes matrix products, ~1.7x faster
    than ``getri`` on the whole matrix at r = 150. No pivoting is needed: the leading
    block and the Schur complement ``S = M22 - M21 M11^-1 M12`` again have symmetric
    parts ``>= I`` (for ``M = I - K``: ``sym(S) = I + K21 sym((I - K11)^-1) K21^T``), so
    every block has singular values ``>= 1``.
    """
    n = M.shape[0]
    if n <= 64:
        return _inv_lu(M)
    h = n // 2
    X11 = _inv_dissipative(np.ascontiguousarray(M[:h, :h]))
    M12 = np.ascontiguousarray(M[:h, h:])
    M21 = np.ascontiguousarray(M[h:, :h])
    T12 = _matmul(X11, M12)
    S_inv = _inv_dissipative(np.ascontiguousarray(M[h:, h:]) - _matmul(M21, T12))
    B21 = -_matmul(S_inv, _matmul(M21, X11))
    out = np.empty((n, n))
    out[:h, :h] = X11 - _matmul(T12, B21)
    out[:h, h:] = -_matmul(T12, S_inv)
    out[h:, :h] = B21
    out[h:, h:] = S_inv
    return out


@_jit
def _cayley(v, upper, lower, n):
    """``cay(Omega) = (I - Omega/2)^-1 (I + Omega/2) = 2 (I - Omega/2)^-1 - I``.

    ``Omega`` is the skew matrix with upper-triangle coordinates ``v``.
    """
    M = np.zeros((n, n))
    Mf = M.ravel()
    for k in range(upper.size):
        Mf[upper[k]] = -0.5 * v[k]
        Mf[lower[k]] = 0.5 * v[k]
    for i in range(n):
        Mf[i * (n + 1)] = 1.0
    R = _inv_dissipative(M)
    Rf = R.ravel()
    for i in range(Rf.size):
        Rf[i] *= 2.0
    for i in range(n):
        Rf[i * (n + 1)] -= 1.0
    return R


@_jit
def lbfgs(At, B, indptr, indices, data, upper, lower, max_iter, memory, gtol, ftol, tol, window,
          C):
    """L-BFGS on ``phi(C) = ||C^T A C - B||^2 / 2`` from ``At = C^T A C``; see
    :func:`cabra_analysis.dsa.procrustes._lbfgs_orthogonal`. ``B`` in real Schur form.

    ``C``: the start's orthogonal matrix, carried along (``C <- C R`` for each accepted
    Cayley step ``R``, one more r x r product per iteration), or a ``(0, 0)`` array to carry
    nothing. Returns ``(At, phi, iterations, C)``.
    """
    n = At.shape[0]
    k = upper.size
    chars = CHARS.copy()
    ints = np.full(1, n, dtype=np.int32)
    one_zero = np.array([1.0, 0.0])
    U = np.triu(B)
    n_sub = 0
    for i in range(n - 1):
        if B[i + 1, i] != 0.0:
            n_sub += 1
    sub = np.empty(n_sub, dtype=np.int64)
    n_sub = 0
    for i in range(n - 1):
        if B[i + 1, i] != 0.0:
            sub[n_sub] = i
            n_sub += 1
    Tt = np.empty((n, n))
    P1 = np.empty((n, n))
    P2 = np.empty((n, n))
    RtAt = np.empty((n, n))
    At = At.copy()
    At_new = np.empty((n, n))
    track = C.shape[0] == n
    C = C.copy()
    C_new = np.empty(C.shape)
    R = np.eye(n)

    g = np.empty(k)
    phi = _state(At, B, U, sub, chars, ints, one_zero, upper, lower, g, Tt, P1, P2)
    recent = np.empty(max(window, 1))  # recent[i % window]: the loss after iteration i
    recent[0] = phi
    m = memory
    S = np.zeros((m, k))
    Y = np.zeros((m, k))
    PY = np.zeros((m, k))  # P y of each stored pair
    rho = np.zeros(m)
    alpha = np.zeros(m)
    q = np.empty(k)
    tmp = np.empty(k)
    g_new = np.empty(k)
    n_hist = 0
    head = 0  # next slot of the ring buffer
    it = 0
    small = 0
    for it in range(1, max_iter + 1):
        if np.sqrt(_dot(g, g)) < gtol:
            break
        # two-loop recursion over the ring buffer, newest first; H0 = gamma P
        for i in range(k):
            q[i] = -g[i]
        for h in range(n_hist):
            slot = (head - 1 - h) % m
            a = rho[slot] * _dot(S[slot], q)
            alpha[h] = a
            for i in range(k):
                q[i] -= a * Y[slot, i]
        if n_hist > 0:
            last = (head - 1) % m
            gamma = _dot(S[last], Y[last]) / _dot(PY[last], Y[last])
            _apply_pc(indptr, indices, data, q, tmp)
            for i in range(k):
                q[i] = gamma * tmp[i]
        else:
            _apply_pc(indptr, indices, data, q, tmp)
            scale = min(1.0, 0.5 / np.sqrt(_dot(tmp, tmp)))
            for i in range(k):
                q[i] = scale * tmp[i]
        for h in range(n_hist - 1, -1, -1):
            slot = (head - 1 - h) % m
            beta = rho[slot] * _dot(Y[slot], q)
            c = alpha[h] - beta
            for i in range(k):
                q[i] += c * S[slot, i]
        slope = _dot(g, q)
        if slope >= 0:  # lost descent: restart from preconditioned steepest descent
            n_hist = 0
            _apply_pc(indptr, indices, data, g, tmp)
            scale = min(1.0, 0.5 / np.sqrt(_dot(tmp, tmp)))
            for i in range(k):
                q[i] = -scale * tmp[i]
            slope = _dot(g, q)
        # backtracking (Armijo) line search along the Cayley curve
        step = 1.0
        accepted = False
        phi_new = phi
        for _ in range(30):
            for i in range(k):
                tmp[i] = step * q[i]
            R = _cayley(tmp, upper, lower, n)
            _gemm(chars, ints, one_zero, R, True, At, False, RtAt)  # R^T At
            _gemm(chars, ints, one_zero, RtAt, False, R, False, At_new)  # R^T At R
            phi_new = _state(At_new, B, U, sub, chars, ints, one_zero, upper, lower, g_new,
                             Tt, P1, P2)
            if phi_new <= phi + 1e-4 * step * slope:
                accepted = True
                break
            step *= 0.5
        if not accepted:
            break
        if track:
            _gemm(chars, ints, one_zero, C, False, R, False, C_new)  # C R
            C, C_new = C_new, C
        sy = 0.0
        for i in range(k):
            sy += step * q[i] * (g_new[i] - g[i])
        if sy > 1e-20:
            for i in range(k):
                S[head, i] = step * q[i]
                Y[head, i] = g_new[i] - g[i]
            _apply_pc(indptr, indices, data, Y[head], PY[head])
            rho[head] = 1.0 / sy
            head = (head + 1) % m
            n_hist = min(n_hist + 1, m)
        decrease = phi - phi_new
        At, At_new = At_new, At
        g[:] = g_new
        phi = phi_new
        if decrease <= ftol * max(phi, 1e-300) or decrease <= 1e-300:
            small += 1
            if small >= 3:
                break
        else:
            small = 0
        # stalled: the loss fell by at most tol (relative) over the last `window` iterations
        if it >= window and recent[it % window] - phi <= tol * phi:
            break
        recent[it % window] = phi
    return At, phi, it, C
