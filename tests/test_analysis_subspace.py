"""Principal-subspace overlap (cabra_analysis.subspace): properties and scipy agreement."""

import numpy as np
import pytest
import scipy.linalg
import xarray as xr

from cabra_analysis import dims, rollouts, subspace

SEEDS = [0, 1, 2, 3]


def random_basis(rng, n, m):
    q, _ = np.linalg.qr(rng.standard_normal((n, m)))
    return q


@pytest.mark.parametrize("seed", SEEDS)
def test_self_one_orthogonal_zero(seed):
    rng = np.random.default_rng(seed)
    Q = random_basis(rng, 20, 10)
    P1, P2 = Q[:, :5], Q[:, 5:]
    assert subspace.overlap_np(P1, P1) == pytest.approx(1.0, abs=1e-12)
    assert subspace.overlap_np(P1, P2) == pytest.approx(0.0, abs=1e-12)
    # rotating the basis within the subspace changes nothing
    R = random_basis(rng, 5, 5)
    assert subspace.overlap_np(P1, P1 @ R) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_principal_angles_match_scipy(seed):
    rng = np.random.default_rng(seed)
    P, Q = random_basis(rng, 15, 4), random_basis(rng, 15, 6)
    ours = subspace.principal_angles_np(P, Q)
    ref = np.sort(scipy.linalg.subspace_angles(P, Q))
    np.testing.assert_allclose(ours, ref, atol=1e-10)
    np.testing.assert_allclose(subspace.overlap_np(P, Q), np.mean(np.cos(ref) ** 2), atol=1e-12)


@pytest.mark.parametrize("n,m", [(30, 3), (256, 12)])
def test_random_baseline_averages_m_over_n(n, m):
    b = subspace.random_overlap_baseline(n, m, n_samples=1500, seed=0)
    se = float(b["std"]) / np.sqrt(1500)
    assert float(b["analytic"]) == pytest.approx(m / n)
    assert abs(float(b["mean"]) - m / n) < 4 * se + 1e-12
    assert b["overlap"].dims == (dims.SHUFFLE,)
    assert float(b["q05"]) < m / n < float(b["q95"])
    again = subspace.random_overlap_baseline(n, m, n_samples=1500, seed=0)
    xr.testing.assert_identical(b, again)


def test_pca_finds_the_planted_subspace():
    rng = np.random.default_rng(0)
    basis = random_basis(rng, 12, 3)
    X = rng.standard_normal((800, 3)) * [3, 2, 1.5] @ basis.T + 0.01 * rng.standard_normal((800, 12))
    P = subspace.principal_components_np(X + 10.0, 3)
    assert subspace.overlap_np(P, basis) > 0.999


def test_pairwise_task_matrix():
    ds = rollouts.synthetic_rollouts(n_tasks=3, n_conditions=4, n_repeats=2, n_time=25, n_units=12, seed=0)
    ov = subspace.subspace_overlap(ds["hidden"], m=3)
    assert ov.dims == (dims.TASK, dims.other(dims.TASK))
    assert list(ov[dims.other(dims.TASK)].values) == list(ds[dims.TASK].values)
    np.testing.assert_allclose(np.diag(ov), 1.0, atol=1e-12)
    np.testing.assert_allclose(ov, ov.T, atol=1e-12)
    assert ((ov >= -1e-12) & (ov <= 1 + 1e-12)).all()
    # agrees with the numpy core on one pair
    flat = lambda k: ds["hidden"].isel(task=k).values.reshape(-1, 12)
    P0 = subspace.principal_components_np(flat(0), 3)
    P2 = subspace.principal_components_np(flat(2), 3)
    assert float(ov[0, 2]) == pytest.approx(subspace.overlap_np(P0, P2), abs=1e-12)
    assert ov.attrs["m"] == 3 and ov.attrs["chance"] == pytest.approx(3 / 12)


def test_bad_input_messages():
    with pytest.raises(ValueError, match="larger than the number of features"):
        subspace.principal_components_np(np.ones((10, 3)), 4)
    with pytest.raises(ValueError, match="same space"):
        subspace.overlap_np(np.eye(3)[:, :1], np.eye(4)[:, :1])
    with pytest.raises(ValueError, match="infinite"):
        subspace.principal_components_np(np.array([[np.inf, 0.0], [1.0, 1.0]]), 1)


def test_invalid_parameters_are_refused_with_their_names():
    """A negative chunk returned uninitialised memory; a negative n_restarts ran and was recorded."""
    import numpy as np
    import pytest

    from cabra_analysis import dsa, rollouts
    from cabra_analysis.subspace import random_overlap_baseline

    with pytest.raises(ValueError, match="chunk"):
        random_overlap_baseline(10, 2, n_samples=5, chunk=-1)
    A = np.eye(3) * 0.5
    with pytest.raises(ValueError, match="n_restarts"):
        dsa.operator_distance(A, A, n_restarts=-1)
    ds = rollouts.synthetic_rollouts(n_tasks=1, n_conditions=2, n_repeats=1, n_time=5)
    with pytest.raises(ValueError, match=r"missing variable\(s\) \['hidden'\]"):
        rollouts.validate_rollouts(ds.drop_vars("hidden"), required="hidden")


@pytest.mark.parametrize("scale", [0.0, 1e-300])
def test_data_without_measurable_variance_is_refused_as_effective_rank_refuses_it(scale):
    """Constant data (or data whose squares underflow) gave overlap 1.0 for every pair."""
    import numpy as np

    from cabra_analysis.subspace import principal_components_np

    X = np.ones((20, 6)) + scale * np.random.default_rng(0).standard_normal((20, 6))
    with pytest.raises(ValueError, match="zero variance"):
        principal_components_np(X, 2)
    with pytest.raises(ValueError, match="larger than the number of samples"):
        principal_components_np(np.random.default_rng(0).standard_normal((3, 6)), 4)
