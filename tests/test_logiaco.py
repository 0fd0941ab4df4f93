"""Rank-one eigenvalue placement (Logiaco et al. 2021): exactness, minimum norm, dynamics."""
import numpy as np
import pytest
from scipy.linalg import expm

from cabra_models.networks import logiaco

SEEDS = [0, 1, 2]


def _setup(n, seed, gain=0.8):
    rng = np.random.default_rng(seed)
    J0 = logiaco.random_cortex(n, gain, seed=rng)
    u = rng.normal(size=n)
    return J0, u


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n", [30, 200])
@pytest.mark.parametrize("f", [0.5, 8.0, 20.0])
def test_pair_is_placed_to_1e9(seed, n, f):
    J0, u = _setup(n, seed)
    lam = logiaco.oscillation_eigenvalue(f, 0.01)
    v = logiaco.place_conjugate_pair(J0, u, lam)
    ev = np.linalg.eigvals(J0 + np.outer(u, v))
    assert np.min(np.abs(ev - lam)) <= 1e-9
    assert np.min(np.abs(ev - np.conj(lam))) <= 1e-9
    assert abs(logiaco.placement_residual(J0, u, v, lam)) <= 1e-12
    rep = logiaco.spectrum_report(J0 + np.outer(u, v), lam)
    assert rep["placement_error"] <= 1e-9


@pytest.mark.parametrize("seed", SEEDS)
def test_v_is_the_minimum_norm_solution(seed):
    # Independent check: numpy's lstsq returns the minimum-norm solution of the underdetermined
    # system [Re w, Im w]^T v = (1, 0).
    n = 80
    J0, u = _setup(n, seed)
    lam = 1 + 0.4j
    v = logiaco.place_conjugate_pair(J0, u, lam)
    w = np.linalg.solve(lam * np.eye(n) - J0, u.astype(complex))
    A = np.stack([w.real, w.imag], 1)
    v_ref = np.linalg.lstsq(A.T, np.array([1.0, 0.0]), rcond=None)[0]
    np.testing.assert_allclose(v, v_ref, rtol=1e-8, atol=1e-12)
    # any other solution (v + a null-space direction of A^T) is longer
    rng = np.random.default_rng(seed)
    z = rng.normal(size=n)
    z -= A @ np.linalg.lstsq(A, z, rcond=None)[0]
    assert np.linalg.norm(v + z) > np.linalg.norm(v)
    assert abs(logiaco.placement_residual(J0, u, v + z, lam)) < 1e-9


def test_only_the_direction_of_u_matters():
    J0, u = _setup(50, 0)
    lam = 1 + 0.2j
    v1 = logiaco.place_conjugate_pair(J0, u, lam)
    v3 = logiaco.place_conjugate_pair(J0, 3.0 * u, lam)
    np.testing.assert_allclose(np.outer(u, v1), np.outer(3.0 * u, v3), atol=1e-12)


def test_real_target_places_one_real_eigenvalue():
    J0, u = _setup(60, 1)
    v = logiaco.place_conjugate_pair(J0, u, 1.2)
    ev = np.linalg.eigvals(J0 + np.outer(u, v))
    assert np.min(np.abs(ev - 1.2)) <= 1e-9


def test_input_checks_name_the_problem():
    J0, u = _setup(20, 0)
    with pytest.raises(ValueError, match="square"):
        logiaco.place_conjugate_pair(J0[:, :5], u, 1 + 0.1j)
    with pytest.raises(ValueError, match=r"u must have shape \(20,\)"):
        logiaco.place_conjugate_pair(J0, u[:5], 1 + 0.1j)
    with pytest.raises(ValueError, match="eigenvalue of J0"):
        logiaco.place_conjugate_pair(np.diag(np.arange(20.0)), u, 3.0)
    with pytest.raises(ValueError, match="non-finite"):
        logiaco.place_conjugate_pair(J0, np.full(20, np.nan), 1 + 0.1j)


def test_design_motifs_places_every_target_and_is_seeded():
    J0 = logiaco.random_cortex(120, 0.8, seed=4)
    targets = [logiaco.oscillation_eigenvalue(f, 0.01) for f in (2, 4, 6, 8)]
    m1 = logiaco.design_motifs(J0, targets, seed=7)
    m2 = logiaco.design_motifs(J0, targets, seed=7)
    np.testing.assert_array_equal(m1.V, m2.V)
    np.testing.assert_allclose(np.linalg.norm(m1.U, axis=1), 1.0)
    for k, lam in enumerate(targets):
        rep = logiaco.spectrum_report(m1.matrix(k), lam)
        assert rep["placement_error"] <= 1e-9
        assert rep["max_real_rest"] < 1.0


def test_frequency_round_trip():
    for f in (0.0, 2.0, 7.5):
        rate, freq = logiaco.eigenvalue_frequency(logiaco.oscillation_eigenvalue(f, 0.02), 0.02)
        assert rate == pytest.approx(0.0, abs=1e-12)
        assert freq == pytest.approx(f, rel=1e-12, abs=1e-12)


def test_simulate_is_exact_against_expm():
    J0, _ = _setup(15, 2)
    h0 = np.random.default_rng(0).normal(size=15)
    H = logiaco.simulate(J0, h0, tau=0.01, dt=0.002, n_steps=50)
    assert H.shape == (51, 15)
    ref = expm((J0 - np.eye(15)) * (50 * 0.002 / 0.01)) @ h0  # one jump of 0.1 s
    np.testing.assert_allclose(H[-1], ref, rtol=1e-9, atol=1e-12)


def test_placed_mode_neither_grows_nor_decays():
    # Start in the placed mode's real plane: the state keeps its size (marginal stability).
    n = 100
    J0, u = _setup(n, 3)
    lam = logiaco.oscillation_eigenvalue(5.0, 0.01)
    J = J0 + np.outer(u, logiaco.place_conjugate_pair(J0, u, lam))
    ev, vec = np.linalg.eig(J)
    e = vec[:, np.argmin(np.abs(ev - lam))]
    H = logiaco.simulate(J, e.real, tau=0.01, dt=0.001, n_steps=2000)  # 10 periods
    proj = H @ np.linalg.pinv(np.stack([e.real, e.imag], 1)).T  # (time, 2) mode coordinates
    np.testing.assert_allclose(np.linalg.norm(proj, axis=1), 1.0, rtol=1e-6)


def test_dominant_frequency_picks_the_largest_bin():
    t = np.arange(2000) * 1e-3
    x = 0.3 * np.sin(2 * np.pi * 3 * t) + np.sin(2 * np.pi * 11 * t) + 5.0  # offset ignored
    f, df = logiaco.dominant_frequency(x, 1e-3)
    assert (f, df) == (11.0, 0.5)
    assert abs(logiaco.peak_frequency(np.cos(2 * np.pi * 6.1 * t), 1e-3) - 6.1) < 0.05 * df
