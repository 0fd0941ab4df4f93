"""Rank-one thalamocortical motifs of Logiaco, Abbott & Escola (2021).

A linear cortical rate network ``tau dh/dt = -h + J h`` with ``J = J0 + u v^T``: the
thalamocortical loop (cortex -> thalamus through the readout ``v``, thalamus -> cortex through
the projection ``u``) is a rank-one perturbation of the cortical recurrence ``J0``. A mode of
``J`` with eigenvalue ``lam`` evolves as ``exp((lam - 1) t / tau)``, so it oscillates at ``f`` Hz
without growing or decaying when ``lam = 1 + i 2 pi f tau`` (the line ``Re(lam) = 1``); every
other mode must have ``Re(lam) < 1`` to decay.

Placement (matrix determinant lemma). For ``lam`` not in the spectrum of ``J0``,
``det(lam I - J0 - u v^T) = det(lam I - J0) (1 - v^T (lam I - J0)^{-1} u)``, so ``lam`` is an
eigenvalue of ``J0 + u v^T`` exactly when ``v^T w = 1`` with ``w = (lam I - J0)^{-1} u``. For a
real ``v`` and a complex ``lam`` this is two real equations, ``v^T Re(w) = 1`` and
``v^T Im(w) = 0``; since ``J0``, ``u`` and ``v`` are real, the conjugate ``conj(lam)`` follows.
The minimum-norm solution is ``v = A (A^T A)^{-1} e1`` with ``A = [Re(w), Im(w)]`` (``N x 2``).
Only the direction of ``u`` matters: scaling ``u`` by ``c`` scales ``v`` by ``1/c``.

The other ``N - 2`` eigenvalues move too; :func:`spectrum_report` says how far, and whether any
crossed ``Re(lam) >= 1``.

Everything here is numpy/scipy; nothing needs torch.

Examples
--------
>>> import numpy as np
>>> J0 = random_cortex(100, gain=0.8, seed=0)
>>> lam = oscillation_eigenvalue(5.0, tau=0.01)
>>> u = np.random.default_rng(1).normal(size=100)
>>> v = place_conjugate_pair(J0, u, lam)
>>> bool(np.min(np.abs(np.linalg.eigvals(J0 + np.outer(u, v)) - lam)) < 1e-9)
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

__all__ = [
    "Motifs",
    "design_motifs",
    "dominant_frequency",
    "eigenvalue_frequency",
    "oscillation_eigenvalue",
    "peak_frequency",
    "place_conjugate_pair",
    "placement_residual",
    "random_cortex",
    "simulate",
    "spectrum_report",
]


def _check_square(J: np.ndarray, name: str = "J0") -> np.ndarray:
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or J.shape[0] != J.shape[1]:
        raise ValueError(f"{name} must be a square (N, N) matrix; got shape {J.shape}")
    if not np.all(np.isfinite(J)):
        raise ValueError(f"{name} has non-finite entries")
    return J


def _check_vector(x: np.ndarray, n: int, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},) to match J0; got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} has non-finite entries")
    return x


def random_cortex(n: int, gain: float = 1.0, seed: int | np.random.Generator = 0) -> np.ndarray:
    """Random cortical recurrence ``J0_ij ~ N(0, gain^2 / n)``.

    Its spectrum fills, for large ``n``, the disk of radius ``gain`` (circular law).

    Parameters
    ----------
    n : int
        Number of cortical units.
    gain : float
        Spectral radius of the bulk.
    seed : int or numpy.random.Generator
        Seed or generator; the global random state is never used.

    Returns
    -------
    numpy.ndarray
        ``(n, n)`` matrix.

    Examples
    --------
    >>> J0 = random_cortex(300, gain=0.8, seed=0)
    >>> bool(np.abs(np.linalg.eigvals(J0)).max() < 0.9)
    True
    """
    if n < 2:
        raise ValueError(f"n must be at least 2; got {n}")
    if not gain > 0:
        raise ValueError(f"gain must be positive; got {gain}")
    rng = np.random.default_rng(seed)
    return rng.normal(0.0, gain / np.sqrt(n), size=(n, n))


def oscillation_eigenvalue(freq_hz: float, tau: float) -> complex:
    """Eigenvalue of ``J`` whose mode oscillates at ``freq_hz`` without decay.

    ``lam = 1 + i 2 pi f tau``, on the line ``Re(lam) = 1``.

    Parameters
    ----------
    freq_hz : float
        Oscillation frequency in Hz.
    tau : float
        Membrane time constant in seconds.

    Returns
    -------
    complex

    Examples
    --------
    >>> oscillation_eigenvalue(0.0, 0.01)
    (1+0j)
    >>> round(oscillation_eigenvalue(2.0, 0.01).imag, 6)
    0.125664
    """
    if not tau > 0:
        raise ValueError(f"tau must be positive; got {tau}")
    return complex(1.0, 2.0 * np.pi * freq_hz * tau)


def eigenvalue_frequency(lam: complex | np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """Growth rate (1/s) and frequency (Hz) of the mode of eigenvalue ``lam``.

    The inverse of :func:`oscillation_eigenvalue`: ``gamma = (lam - 1) / tau``, growth rate
    ``Re(gamma)``, frequency ``|Im(gamma)| / (2 pi)``.

    Parameters
    ----------
    lam : complex or array of complex
        Eigenvalue(s) of ``J``.
    tau : float
        Time constant in seconds.

    Returns
    -------
    growth_rate, freq_hz : numpy.ndarray

    Examples
    --------
    >>> rate, f = eigenvalue_frequency(oscillation_eigenvalue(6.0, 0.01), 0.01)
    >>> float(rate), round(float(f), 12)
    (0.0, 6.0)
    """
    gamma = (np.asarray(lam, dtype=complex) - 1.0) / tau
    return gamma.real, np.abs(gamma.imag) / (2.0 * np.pi)


def place_conjugate_pair(J0: np.ndarray, u: np.ndarray, target: complex) -> np.ndarray:
    """Minimum-norm readout ``v`` that puts ``target`` (and its conjugate) in spec(J0 + u v^T).

    Parameters
    ----------
    J0 : numpy.ndarray
        ``(N, N)`` real recurrence.
    u : numpy.ndarray
        ``(N,)`` real thalamocortical projection.
    target : complex
        Eigenvalue to place. A real target places one real eigenvalue (``v = w / |w|^2``).

    Returns
    -------
    numpy.ndarray
        ``(N,)`` real corticothalamic readout ``v`` of least Euclidean norm with
        ``v^T (target I - J0)^{-1} u = 1``.

    Raises
    ------
    ValueError
        If the shapes disagree, ``target`` is (numerically) an eigenvalue of ``J0``, or
        ``Re(w)`` and ``Im(w)`` are parallel so that no real ``v`` exists.

    Examples
    --------
    >>> J0 = random_cortex(50, gain=0.8, seed=2)
    >>> u = np.ones(50) / np.sqrt(50)
    >>> v = place_conjugate_pair(J0, u, 1 + 0.3j)
    >>> bool(abs(placement_residual(J0, u, v, 1 + 0.3j)) < 1e-12)
    True
    """
    J0 = _check_square(J0)
    n = J0.shape[0]
    u = _check_vector(u, n, "u")
    target = complex(target)
    M = target * np.eye(n) - J0
    if np.linalg.cond(M) > 1e12:
        raise ValueError(f"target {target} is (numerically) an eigenvalue of J0; pick another")
    w = np.linalg.solve(M, u.astype(complex))  # (N,)
    if target.imag == 0.0:
        return w.real / (w.real @ w.real)
    A = np.stack([w.real, w.imag], axis=1)  # (N, 2)
    gram = A.T @ A  # (2, 2)
    if np.linalg.cond(gram) > 1e12:
        raise ValueError("Re(w) and Im(w) are parallel: no real v places this pair; change u")
    return A @ np.linalg.solve(gram, np.array([1.0, 0.0]))


def placement_residual(J0: np.ndarray, u: np.ndarray, v: np.ndarray, target: complex) -> complex:
    """``v^T (target I - J0)^{-1} u - 1``: zero exactly when ``target`` is an eigenvalue.

    Parameters
    ----------
    J0, u, v : numpy.ndarray
        Recurrence ``(N, N)``, projection ``(N,)`` and readout ``(N,)``.
    target : complex
        The eigenvalue that was placed.

    Returns
    -------
    complex

    Examples
    --------
    >>> J0 = random_cortex(20, gain=0.5, seed=0)
    >>> u = np.eye(20)[0]
    >>> abs(placement_residual(J0, u, place_conjugate_pair(J0, u, 1 + 0.2j), 1 + 0.2j)) < 1e-12
    True
    """
    J0 = _check_square(J0)
    n = J0.shape[0]
    u, v = _check_vector(u, n, "u"), _check_vector(v, n, "v")
    w = np.linalg.solve(complex(target) * np.eye(n) - J0, u.astype(complex))
    return complex(v @ w - 1.0)


@dataclass(frozen=True)
class Motifs:
    """A cortex ``J0`` and its rank-one thalamocortical motifs ``J0 + u_k v_k^T``.

    Attributes
    ----------
    J0 : numpy.ndarray
        ``(N, N)`` cortical recurrence.
    U, V : numpy.ndarray
        ``(K, N)`` thalamocortical projections ``u_k`` and corticothalamic readouts ``v_k``.
    targets : numpy.ndarray
        ``(K,)`` complex placed eigenvalues (upper half plane).
    """

    J0: np.ndarray
    U: np.ndarray
    V: np.ndarray
    targets: np.ndarray

    def matrix(self, k: int) -> np.ndarray:
        """Effective recurrence ``J0 + u_k v_k^T`` of motif ``k``."""
        return self.J0 + np.outer(self.U[k], self.V[k])


def design_motifs(
    J0: np.ndarray,
    targets: np.ndarray,
    seed: int | np.random.Generator = 0,
) -> Motifs:
    """One rank-one motif per target: random unit ``u_k``, minimum-norm ``v_k``.

    Parameters
    ----------
    J0 : numpy.ndarray
        ``(N, N)`` cortical recurrence.
    targets : array of complex
        ``(K,)`` eigenvalues to place, one motif each.
    seed : int or numpy.random.Generator
        Draws the directions ``u_k ~ N(0, I)``, normalised to unit length.

    Returns
    -------
    Motifs

    Examples
    --------
    >>> J0 = random_cortex(80, gain=0.8, seed=0)
    >>> m = design_motifs(J0, [1 + 0.1j, 1 + 0.2j], seed=1)
    >>> m.U.shape, m.V.shape
    ((2, 80), (2, 80))
    """
    J0 = _check_square(J0)
    targets = np.atleast_1d(np.asarray(targets, dtype=complex))
    if targets.ndim != 1 or targets.size == 0:
        raise ValueError(f"targets must be a non-empty 1-D array; got shape {targets.shape}")
    rng = np.random.default_rng(seed)
    n = J0.shape[0]
    U = rng.normal(size=(targets.size, n))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    V = np.stack([place_conjugate_pair(J0, u, lam) for u, lam in zip(U, targets)])
    return Motifs(J0=J0, U=U, V=V, targets=targets)


def spectrum_report(J: np.ndarray, target: complex) -> dict[str, float | np.ndarray]:
    """Eigenvalues of ``J``: how close ``target``'s pair landed and where the rest went.

    Parameters
    ----------
    J : numpy.ndarray
        ``(N, N)`` effective recurrence (``J0 + u v^T``).
    target : complex
        The placed eigenvalue (its conjugate is matched too when it is complex).

    Returns
    -------
    dict
        ``eigvals`` (all ``N``), ``achieved`` (the eigenvalue nearest ``target``),
        ``placement_error`` (largest distance of the placed pair to its targets) and
        ``max_real_rest`` (largest real part among the other eigenvalues; the motif's
        oscillation dominates only if it is below 1).

    Examples
    --------
    >>> J0 = random_cortex(100, gain=0.8, seed=0)
    >>> u = np.ones(100) / 10
    >>> rep = spectrum_report(J0 + np.outer(u, place_conjugate_pair(J0, u, 1 + 0.2j)), 1 + 0.2j)
    >>> bool(rep["placement_error"] < 1e-9), bool(rep["max_real_rest"] < 1)
    (True, True)
    """
    J = _check_square(J, "J")
    ev = np.linalg.eigvals(J)
    target = complex(target)
    i = int(np.argmin(np.abs(ev - target)))
    picked = [i]
    errors = [abs(ev[i] - target)]
    if target.imag != 0.0:
        d = np.abs(ev - np.conj(target))
        d[i] = np.inf
        j = int(np.argmin(d))
        picked.append(j)
        errors.append(d[j])
    rest = np.delete(ev, picked)
    return {
        "eigvals": ev,
        "achieved": ev[i],
        "placement_error": float(max(errors)),
        "max_real_rest": float(rest.real.max()) if rest.size else -np.inf,
    }


def simulate(J: np.ndarray, h0: np.ndarray, tau: float, dt: float, n_steps: int) -> np.ndarray:
    """Exact trajectory of ``tau dh/dt = -h + J h`` sampled every ``dt`` seconds.

    Uses the propagator ``expm((J - I) dt / tau)``, so there is no integration error.

    Parameters
    ----------
    J : numpy.ndarray
        ``(N, N)`` recurrence.
    h0 : numpy.ndarray
        ``(N,)`` initial state.
    tau, dt : float
        Time constant and sampling step, in seconds.
    n_steps : int
        Number of steps after ``h0``.

    Returns
    -------
    numpy.ndarray
        ``(n_steps + 1, N)`` states at ``t = 0, dt, ..., n_steps dt``.

    Examples
    --------
    >>> h = simulate(np.zeros((3, 3)), np.ones(3), tau=0.01, dt=0.01, n_steps=1)
    >>> np.allclose(h[1], np.exp(-1.0))
    True
    """
    J = _check_square(J, "J")
    n = J.shape[0]
    h0 = _check_vector(h0, n, "h0")
    if not (tau > 0 and dt > 0):
        raise ValueError(f"tau and dt must be positive; got tau={tau}, dt={dt}")
    if n_steps < 1:
        raise ValueError(f"n_steps must be at least 1; got {n_steps}")
    P = expm((J - np.eye(n)) * (dt / tau))  # (N, N)
    H = np.empty((n_steps + 1, n))  # (time, unit)
    H[0] = h0
    for t in range(n_steps):
        H[t + 1] = P @ H[t]
    return H


def dominant_frequency(x: np.ndarray, dt: float) -> tuple[float, float]:
    """Frequency (Hz) of the largest non-zero FFT bin of a real signal, and the bin width.

    The mean is removed first; the zero-frequency bin is never chosen.

    Parameters
    ----------
    x : numpy.ndarray
        ``(T,)`` real signal sampled every ``dt`` seconds.
    dt : float
        Sampling step in seconds.

    Returns
    -------
    freq_hz, bin_hz : float

    Examples
    --------
    >>> t = np.arange(1000) * 1e-3
    >>> dominant_frequency(np.sin(2 * np.pi * 7 * t), 1e-3)
    (7.0, 1.0)
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or x.size < 4:
        raise ValueError(f"x must be 1-D with at least 4 samples; got shape {x.shape}")
    spec = np.abs(np.fft.rfft(x - x.mean()))
    freqs = np.fft.rfftfreq(x.size, dt)
    k = 1 + int(np.argmax(spec[1:]))
    return float(freqs[k]), float(freqs[1])


def peak_frequency(x: np.ndarray, dt: float) -> float:
    """Sub-bin estimate (Hz) of a real signal's dominant frequency.

    Hann window, then a parabola through the log magnitudes of the largest non-zero bin and its
    two neighbours (the usual quadratic peak interpolation). For one clean sinusoid the bias is
    at most a few hundredths of a bin (``1 / (T dt)``).

    Parameters
    ----------
    x : numpy.ndarray
        ``(T,)`` real signal sampled every ``dt`` seconds.
    dt : float
        Sampling step in seconds.

    Returns
    -------
    float

    Examples
    --------
    >>> t = np.arange(1000) * 1e-3
    >>> abs(peak_frequency(np.sin(2 * np.pi * 7.3 * t), 1e-3) - 7.3) < 0.05  # bin = 1 Hz
    True
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or x.size < 8:
        raise ValueError(f"x must be 1-D with at least 8 samples; got shape {x.shape}")
    spec = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(x.size)))
    df = 1.0 / (x.size * dt)
    k = 1 + int(np.argmax(spec[1:]))
    if k + 1 >= spec.size:
        return float(k * df)
    a, b, c = np.log(spec[k - 1 : k + 2] + 1e-300)
    denom = a - 2 * b + c
    shift = 0.0 if denom == 0 else 0.5 * (a - c) / denom
    return float((k + shift) * df)
