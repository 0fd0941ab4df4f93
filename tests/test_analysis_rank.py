"""Effective rank (cabra_analysis.rank): properties on synthetic data."""

import numpy as np
import pytest
import xarray as xr

from cabra_analysis import dims, rank, rollouts

SEEDS = [0, 1, 2]


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("k", [1, 3, 7])
def test_rank_k_data_has_effective_rank_k(seed, k):
    rng = np.random.default_rng(seed)
    basis, _ = np.linalg.qr(rng.standard_normal((30, k)))
    X = rng.standard_normal((2000, k)) @ basis.T + 5.0  # offset: centring must remove it
    assert int(rank.effective_rank_np(X)) == k


@pytest.mark.parametrize("seed", SEEDS)
def test_isotropic_noise_is_near_full(seed):
    X = np.random.default_rng(seed).standard_normal((5000, 20))
    r = int(rank.effective_rank_np(X))
    assert 18 <= r <= 20


def test_threshold_definition_on_known_spectrum():
    # variances 0.5, 0.3, 0.15, 0.05 on orthogonal axes: 95% needs exactly 3
    X = np.diag(np.sqrt([0.5, 0.3, 0.15, 0.05]))
    assert int(rank.effective_rank_np(X, center=False)) == 3
    assert int(rank.effective_rank_np(X, threshold=0.8, center=False)) == 2
    assert int(rank.effective_rank_np(X, threshold=0.81, center=False)) == 3


def test_centring_matters():
    X = np.random.default_rng(0).standard_normal((500, 2)) * [1.0, 0.01] + [100.0, 0.0]
    assert int(rank.effective_rank_np(X, center=False)) == 1  # the mean dominates
    assert int(rank.effective_rank_np(X, center=True)) == 1
    Y = np.random.default_rng(0).standard_normal((500, 3)) + 50.0
    assert int(rank.effective_rank_np(Y, center=False)) == 1
    assert int(rank.effective_rank_np(Y, center=True)) == 3


def test_bootstrap_dataset_is_seeded_and_labelled():
    ds = rollouts.synthetic_rollouts(n_tasks=2, n_conditions=4, n_repeats=2, n_time=20, seed=0)
    a = rank.effective_rank(ds["hidden"], n_boot=5, seed=7)
    b = rank.effective_rank(ds["hidden"], n_boot=5, seed=7)
    c = rank.effective_rank(ds["perturbation"], n_boot=5, seed=7)
    xr.testing.assert_identical(a, b)
    assert a["resampled"].dims == (dims.TASK, dims.BOOTSTRAP)
    assert a["resampled"].sizes[dims.BOOTSTRAP] == 5
    np.testing.assert_allclose(a["mean"], a["resampled"].mean(dims.BOOTSTRAP))
    np.testing.assert_allclose(a["sem"], a["resampled"].std(dims.BOOTSTRAP, ddof=1) / np.sqrt(5))
    assert (c["rank"] <= 4).all()  # the perturbation has rank n_latent = 4
    assert a.attrs["n_boot"] == 5 and a.attrs["seed"] == 7


def test_single_trial_dim_named_trial():
    X = np.random.default_rng(0).standard_normal((2, 6, 10, 5))
    da = xr.DataArray(X, dims=("task", "trial", "time", "unit"))
    er = rank.effective_rank(da, trial_dims=("trial",), n_boot=3)
    np.testing.assert_array_equal(er["rank"], rank.effective_rank_np(X.reshape(2, 60, 5)))


@pytest.mark.parametrize("center", [True, False])
def test_bootstrap_gram_path_equals_resampling_the_data(center):
    X = np.random.default_rng(5).standard_normal((2, 9, 12, 6)) @ np.diag([3, 2, 1, 0.3, 0.2, 0.1])
    fast = rank.bootstrap_effective_rank_np(X, n_boot=8, seed=3, center=center, threshold=0.9)
    rng = np.random.default_rng(3)
    for b in range(8):
        idx = rng.integers(0, 9, size=9)
        pooled = X[:, idx].reshape(2, -1, 6)
        np.testing.assert_array_equal(fast[:, b], rank.effective_rank_np(pooled, 0.9, center))


def test_bootstrap_resamples_trials():
    # trial k lives on axis k only: resampling trials changes the rank
    X = np.zeros((6, 10, 6))
    for k in range(6):
        X[k, :, k] = np.random.default_rng(k).standard_normal(10)
    boots = rank.bootstrap_effective_rank_np(X, n_boot=20, seed=0, center=False)
    assert boots.shape == (20,)
    assert boots.max() <= 6 and boots.min() < 6


def test_bad_input_messages():
    with pytest.raises(ValueError, match="NaN"):
        rank.effective_rank_np(np.array([[1.0, np.nan], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="threshold"):
        rank.effective_rank_np(np.eye(3), threshold=1.5)
    da = xr.DataArray(np.zeros((3, 4)), dims=("time", "unit"))
    with pytest.raises(ValueError, match=r"missing 'condition', 'repeat' \(named by trial_dims=.*e\.g\. trial_dims="):
        rank.effective_rank(da)


def test_bootstraps_compose_subtract_and_concatenate():
    """Resamples sit on an integer bootstrap dim: two networks' bootstraps subtract element by element
    and per-condition results concatenate (a dim coordinate of repeated rank values broke both)."""
    import xarray as xr

    from cabra_analysis.rank import effective_rank
    from cabra_analysis.rollouts import synthetic_rollouts

    a = effective_rank(synthetic_rollouts(n_tasks=2, n_time=30, seed=0)["hidden"], n_boot=4)
    b = effective_rank(synthetic_rollouts(n_tasks=2, n_time=30, seed=1)["hidden"], n_boot=4)
    assert a["bootstrap"].values.tolist() == [0, 1, 2, 3]
    diff = a["resampled"] - b["resampled"]
    assert diff.sizes["bootstrap"] == 4 and np.allclose(diff.values, a["resampled"].values - b["resampled"].values)
    both = xr.concat([a, b], dim="network")
    assert both["resampled"].dims == ("network", "task", "bootstrap")


def test_a_bootstrap_with_nothing_to_resample_is_refused_and_a_single_trial_dim_may_be_a_string():
    from cabra_analysis.rank import effective_rank
    from cabra_analysis.rollouts import synthetic_rollouts

    h = synthetic_rollouts(n_tasks=2, n_time=30, seed=0)["hidden"].stack(trial=("condition", "repeat"))
    with pytest.raises(ValueError, match="no trials to resample"):
        effective_rank(h, trial_dims=(), n_boot=3)
    assert effective_rank(h, trial_dims="trial", n_boot=3)["resampled"].sizes["bootstrap"] == 3
