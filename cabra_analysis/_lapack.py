"""LAPACK and BLAS for DSA without holding the GIL (private).

scipy's Python wrappers of LAPACK (``scipy.linalg.lapack``, and ``scipy.linalg.eigh``
through them) hold the GIL for the whole call, so threads that spend their time in
them run one at a time: two threads fitting operators, or aligning pairs, were ~1.1x
one instead of ~2x. The same routines are reached here through the C function
pointers scipy publishes for Cython (``scipy.linalg.cython_lapack.__pyx_capi__``, as
numba does) and called with :mod:`ctypes`, which releases the GIL during a foreign
call. It is the same LAPACK, with the same arguments and optimal workspace as scipy's
wrappers, so the results are bit-identical to theirs. :func:`address` gives the same
pointers to the compiled alignment loop (:mod:`cabra_analysis._lbfgs`).

Arrays are passed in C order; LAPACK reads them as Fortran arrays, i.e. transposed.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache

import numpy as np

__all__: list[str] = []

_c_int = ctypes.c_int


# Our own prototypes of the two C-API functions: setting ``restype``/``argtypes`` on
# ``ctypes.pythonapi.PyCapsule_GetName`` itself would change them for everyone in the process.
_capsule_name = ctypes.PYFUNCTYPE(ctypes.c_char_p, ctypes.py_object)(
    ("PyCapsule_GetName", ctypes.pythonapi))
_capsule_pointer = ctypes.PYFUNCTYPE(ctypes.c_void_p, ctypes.py_object, ctypes.c_char_p)(
    ("PyCapsule_GetPointer", ctypes.pythonapi))


def address(module: str, name: str) -> int:
    """Address of ``scipy.linalg.cython_<module>.<name>`` (``module``: "blas" or "lapack")."""
    from scipy.linalg import cython_blas, cython_lapack

    capsule = {"blas": cython_blas, "lapack": cython_lapack}[module].__pyx_capi__[name]
    return _capsule_pointer(capsule, _capsule_name(capsule))


@lru_cache(maxsize=None)
def _function(name: str, n_args: int):
    """``scipy.linalg.cython_lapack.<name>`` as a ctypes function (all arguments pointers)."""
    prototype = ctypes.CFUNCTYPE(None, *([ctypes.c_void_p] * n_args))  # releases the GIL
    return prototype(address("lapack", name))


def _ref(value) -> ctypes._Pointer:
    return ctypes.byref(value)


def _check(info: ctypes.c_int, routine: str) -> None:
    if info.value != 0:
        raise np.linalg.LinAlgError(f"LAPACK {routine} failed with info={info.value}")


def eigh_top(a: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest eigenpairs of symmetric ``a`` (``dsyevr``, range by index).

    Equal to ``scipy.linalg.eigh(a, subset_by_index=[n - k, n - 1], driver="evr")``:
    eigenvalues ascending, shape ``(k,)``; eigenvectors as columns, shape ``(n, k)``.
    ``a`` must be exactly symmetric; it is not modified.
    """
    n = a.shape[0]
    if not 1 <= k <= n:
        raise ValueError(f"k: expected 1 <= k <= {n}, got {k}")
    syevr = _function("dsyevr", 21)
    work_a = np.array(a, dtype=np.float64, order="C", copy=True)  # overwritten by LAPACK
    w = np.empty(n)
    z = np.empty((k, n))  # Fortran (n, k): the eigenvectors as columns
    isuppz = np.empty(2 * k, dtype=np.intc)
    N, il, iu, m, info = _c_int(n), _c_int(n - k + 1), _c_int(n), _c_int(0), _c_int(0)
    vl, vu, abstol = ctypes.c_double(0.0), ctypes.c_double(0.0), ctypes.c_double(0.0)
    jobz, rng, uplo = ctypes.c_char_p(b"V"), ctypes.c_char_p(b"I"), ctypes.c_char_p(b"L")

    def call(work, lwork, iwork, liwork):
        syevr(jobz, rng, uplo, _ref(N), work_a.ctypes.data, _ref(N), _ref(vl), _ref(vu),
              _ref(il), _ref(iu), _ref(abstol), _ref(m), w.ctypes.data, z.ctypes.data, _ref(N),
              isuppz.ctypes.data, work.ctypes.data, _ref(lwork), iwork.ctypes.data, _ref(liwork),
              _ref(info))

    query_w, query_iw = np.empty(1), np.empty(1, dtype=np.intc)
    call(query_w, _c_int(-1), query_iw, _c_int(-1))
    _check(info, "dsyevr (workspace query)")
    lwork, liwork = int(query_w[0]), int(query_iw[0])
    call(np.empty(lwork), _c_int(lwork), np.empty(liwork, dtype=np.intc), _c_int(liwork))
    _check(info, "dsyevr")
    if m.value != k:  # pragma: no cover - range by index always returns k
        raise np.linalg.LinAlgError(f"LAPACK dsyevr returned {m.value} eigenpairs, expected {k}")
    return w[:k].copy(), z.T
