"""cabra_analysis.dsa.DSA, the drop-in for dsa-metric 2.0.2's DSA class.

dsa-metric's documented usage (its README: the example call and the four cases "Standard",
"Pairwise", "Disjoint Pairwise", "One-to-All") is written once, as functions of the class, and
run with dsa-metric's ``DSA`` and with ours: the same code, only the import differs. The sizes
are small so that dsa-metric's Adam loop stays at a few seconds per pair.
"""

import copy

import numpy as np
import pytest

from cabra_analysis.dsa import DSA

N_DELAYS, RANK, DELAY_INTERVAL = 2, 6, 1


def systems(n, seed=0, n_trials=3, n_time=40, n_features=4):
    rng = np.random.default_rng(seed)
    return [rng.standard_normal((n_trials, n_time, n_features)).cumsum(1) for _ in range(n)]


def theirs(example, *args, **kwargs):
    """Run ``example`` with dsa-metric's DSA on copies (it normalises its operators in place),
    its torch RNG seeded inside a forked state."""
    import torch
    from DSA import DSA as TheirDSA

    copies = copy.deepcopy(args)
    with torch.random.fork_rng():
        torch.manual_seed(0)
        return example(TheirDSA, *copies, **kwargs)


def close(ours, their):
    """Agreement where no optimiser is involved: dsa-metric's float32 rounding."""
    ours, their = np.asarray(ours), np.asarray(their)
    return ours.shape == their.shape and bool((np.abs(ours - their) <= 1e-5 + 1e-4 * np.abs(their)).all())


# ---------------------------------------------------------------- dsa-metric's README, as written
def readme_example(DSA, models, device="cpu"):
    dsa = DSA(models, n_delays=N_DELAYS, rank=RANK, delay_interval=DELAY_INTERVAL, verbose=True,
              device=device, score_method='angular')
    similarities = dsa.fit_score()
    return similarities


def standard(DSA, X, Y, **kwargs):
    return DSA(X, Y, n_delays=N_DELAYS, rank=RANK, **kwargs).fit_score()


def pairwise(DSA, X, **kwargs):
    return DSA(X, n_delays=N_DELAYS, rank=RANK, **kwargs).fit_score()


def disjoint_pairwise(DSA, X, Y, **kwargs):
    return DSA(X, Y, n_delays=N_DELAYS, rank=RANK, **kwargs).fit_score()


def one_to_all(DSA, X, Y, **kwargs):
    return DSA(X, Y, n_delays=N_DELAYS, rank=RANK, **kwargs).fit_score()


def test_readme_example_angular_is_never_above_dsa_metric(capsys):
    models = systems(2)
    ours = readme_example(DSA, models)
    assert "DSA: comparing" in capsys.readouterr().err  # verbose=True: progress bars
    their = theirs(readme_example, models)
    assert isinstance(ours, np.ndarray) and ours.shape == their.shape == (2, 2)
    np.testing.assert_array_equal(np.diag(ours), 0.0)
    assert ours[0, 1] == ours[1, 0] > 0
    assert ours[0, 1] <= their[0, 1] + 1e-4  # Adam from a start stops above the minimum
    assert abs(ours[0, 1] - their[0, 1]) < 5e-2  # the same problem: the same neighbourhood


def test_standard_case_euclidean_is_never_above_dsa_metric():
    """Two single systems give a float. ``iters=500`` (dsa-metric's Adam steps, to keep this
    short) is ignored by ours: fewer steps can only raise dsa-metric's score."""
    x, y = systems(2, seed=1)
    ours = standard(DSA, x, y, score_method="euclidean", iters=500)
    their = theirs(standard, x, y, score_method="euclidean", iters=500)
    assert type(ours) is type(their) is float
    assert 0 < ours <= their + 1e-4
    assert ours == standard(DSA, x, y, score_method="euclidean")  # iters changes nothing


@pytest.mark.filterwarnings("ignore:When using cross-comparison:UserWarning")  # dsa-metric's note
def test_the_four_cases_agree_with_dsa_metric_under_its_default_wasserstein():
    """No optimiser: the eigenvalues of the same operators, ours in float64, theirs in float32.
    The shapes follow dsa-metric's squeeze: (n, n), (n_x, n_y), (n_x,) for one Y."""
    xs, ys = systems(3, seed=2), systems(2, seed=3)
    for case, args, shape in [
        (standard, (xs[0], ys[0]), ()),
        (pairwise, (xs,), (3, 3)),
        (disjoint_pairwise, (xs, ys), (3, 2)),
        (one_to_all, (xs, ys[0]), (3,)),
        (one_to_all, (xs[0], ys), (2,)),  # a single X with a list Y
    ]:
        ours = case(DSA, *args)
        their = theirs(case, *args)
        assert np.shape(ours) == shape and close(ours, their), case.__name__
    assert type(standard(DSA, xs[0], ys[0])) is float
    np.testing.assert_array_equal(pairwise(DSA, xs), pairwise(DSA, xs).T)


def test_wasserstein_of_operators_of_different_sizes_is_unpadded_as_dsa_metric():
    """Systems with 2 and 3 features and no rank cut: operators of sizes 4 and 6, whose
    eigenvalue sets dsa-metric's DSA class transports without padding."""
    rng = np.random.default_rng(0)
    xs = [rng.standard_normal((3, 40, 2)).cumsum(1), rng.standard_normal((3, 40, 3)).cumsum(1)]

    def no_rank(DSA, X):
        return DSA(X, n_delays=2).fit_score()

    assert close(no_rank(DSA, xs), theirs(no_rank, xs))
    with pytest.raises(ValueError, match="same size.*wasserstein"):  # dsa-metric: a warning, then wasserstein
        DSA(xs, n_delays=2, score_method="euclidean").fit_score()


def test_torch_inputs_and_trials_given_as_lists():
    import torch

    xs = systems(2, seed=4)
    ref = pairwise(DSA, xs)
    np.testing.assert_array_equal(pairwise(DSA, [torch.from_numpy(x) for x in xs]), ref)
    # a system as a list of (time, features) trials, as dsa-metric's DMD stacks them
    as_lists = [list(x) for x in xs]
    np.testing.assert_array_equal(pairwise(DSA, as_lists), ref)
    assert close(pairwise(DSA, as_lists), theirs(pairwise, as_lists))
    with pytest.raises(ValueError, match="one length"):
        DSA([[xs[0][0], xs[0][1, :30]], xs[1]], n_delays=2)
    # X=None with a list Y is X=Y, as in dsa-metric
    np.testing.assert_array_equal(DSA(None, xs, n_delays=N_DELAYS, rank=RANK).fit_score(), ref)


# ---------------------------------------------------------------- the arguments
def test_optimiser_and_hardware_arguments_change_no_number():
    xs = systems(3, seed=5)
    kw = dict(n_delays=N_DELAYS, rank=RANK, score_method="euclidean")
    model = DSA(xs, **kw)
    ref = model.fit_score()
    assert model.sims.shape == (3, 3, 1) and model.method == "self-pairwise"
    assert model.distances_.attrs["score_method"] == "euclidean"
    for extra in (dict(iters=10, lr=1.0), dict(device="cuda"), dict(send_to_cpu=True),
                  dict(n_jobs=-1), dict(n_jobs=2), dict(verbose=True)):
        np.testing.assert_array_equal(DSA(xs, **{**kw, **extra}).fit_score(), ref)
    # dsa-metric's "None" strings (from config files) mean None: every column kept
    np.testing.assert_array_equal(DSA(xs, n_delays=1, rank="None").fit_score(),
                                  DSA(xs, n_delays=1, rank=4).fit_score())
    from DSA import DMD

    np.testing.assert_array_equal(DSA(xs, dmd_class=DMD, **kw).fit_score(), ref)


def test_arguments_the_exact_solver_cannot_honour_name_the_alternative():
    x, y = systems(2, seed=6)

    def pykoopman_readme_example(DSA, compare_dat):
        import DSA.pykoopman as pk
        from pydmd import SubspaceDMD  # the DMD class you want to use
        obs = pk.observables.TimeDelay(n_delays=3)
        dsa = DSA(compare_dat, dmd_class=pk.Koopman, score_method='wasserstein',
                  wasserstein_compare='eig', observables=obs, regressor=SubspaceDMD(svd_rank=3))
        return dsa

    with pytest.raises(TypeError, match="backend='dsa-metric'"):
        pykoopman_readme_example(DSA, [x, y])
    with pytest.raises(TypeError, match="wasserstein_compare"):
        DSA([x, y], wasserstein_compare="eig")
    with pytest.raises(ValueError, match="rank="):
        DSA([x, y], rank_thresh=0.1)
    with pytest.raises(ValueError, match="rank="):
        DSA([x, y], rank_explained_variance=0.9)
    with pytest.raises(ValueError, match="backend='dsa-metric'"):
        DSA([x, y], reduced_rank_reg=True)
    with pytest.raises(ValueError, match="backend='dsa-metric'"):
        DSA([x, y], steps_ahead=2)
    with pytest.raises(ValueError, match="fit_operator"):
        DSA([x, y], rank=(4, 6))
    with pytest.raises(ValueError, match="score_method"):
        DSA([x, y], score_method="cosine")
    with pytest.raises(ValueError, match="pass Y"):
        DSA(x)
    with pytest.raises(ValueError, match="larger than the embedding"):  # dsa-metric clips it
        DSA([x, y], n_delays=2, rank=9).fit_score()
