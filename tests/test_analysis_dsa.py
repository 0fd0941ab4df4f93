"""DSA (cabra_analysis.dsa): properties, and agreement with dsa-metric 2.0.2 itself.

The dsa-metric comparisons use small sizes so that its 1500-step Adam loop stays short.
"""

import numpy as np
import pytest
import xarray as xr
from scipy.optimize import linear_sum_assignment

from cabra_analysis import dims, dsa, rollouts
from cabra_analysis.dsa import procrustes, scores

SEEDS = [0, 1, 2]


def trials(seed, n_units=6, n_time=50):
    ds = rollouts.synthetic_rollouts(n_tasks=1, n_conditions=4, n_repeats=2, n_time=n_time,
                                     n_units=n_units, seed=seed)
    h = ds["hidden"].isel(task=0).stack(trial=(dims.CONDITION, dims.REPEAT))
    return h.transpose("trial", dims.TIME, dims.UNIT).values


def random_orthogonal(rng, n, det):
    q, r = np.linalg.qr(rng.standard_normal((n, n)))
    q = q * np.sign(np.diag(r))
    if np.sign(np.linalg.det(q)) != det:
        q[:, 0] = -q[:, 0]
    return q


def matched_gap(a, b):
    cost = np.abs(a[:, None] - b[None, :])
    i, j = linear_sum_assignment(cost)
    return cost[i, j].max()


# ---------------------------------------------------------------- embedding and operator
def test_delay_embedding_layout_and_gram():
    x = np.arange(12.0).reshape(1, 6, 2)
    H = dsa.delay_embed(x, n_delays=3)
    np.testing.assert_array_equal(H[0, 0], [4, 5, 2, 3, 0, 1])  # newest block first
    assert H.shape == (1, 4, 6)
    rng = np.random.default_rng(0)
    X = rng.standard_normal((3, 25, 2))
    for p, tau in [(1, 1), (4, 1), (3, 2), (4, 3)]:
        Hf = dsa.delay_embed(X, p, tau).reshape(-1, 2 * p)
        np.testing.assert_allclose(dsa.hankel_gram(X, p, tau), Hf.T @ Hf, atol=1e-10)
    np.testing.assert_array_equal(dsa.delay_embed(X, 2, 3)[:, :, 2:], X[:, :-3])


@pytest.mark.parametrize("seed", SEEDS)
def test_operator_recovers_eigenvalues_of_a_linear_system(seed):
    rng = np.random.default_rng(seed)
    ev = 0.95 * np.exp(1j * np.array([0.1, 0.3, 0.6]))
    blocks = np.zeros((6, 6))
    for i, e in enumerate(ev):
        blocks[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[e.real, -e.imag], [e.imag, e.real]]
    Q = random_orthogonal(rng, 6, 1)
    A = Q @ blocks @ Q.T
    x = np.empty((5, 80, 6))
    x[:, 0] = rng.standard_normal((5, 6))
    for t in range(79):
        x[:, t + 1] = x[:, t] @ A.T
    op = dsa.fit_operator(x, n_delays=1, rank=6)
    assert matched_gap(op.eigenvalues, np.concatenate([ev, ev.conj()])) < 1e-8


def _float64_dsa_metric_operator(x, n_delays, rank):
    import torch
    from DSA.dmd import DMD

    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)  # its Hankel buffer follows the default dtype
    try:
        model = DMD(x.copy(), n_delays=n_delays, rank=rank)
        model.fit()
        return model.A_v.numpy().copy(), model.A_havok_dmd.numpy().copy(), model.U.numpy().copy()
    finally:
        torch.set_default_dtype(old)


@pytest.mark.parametrize("seed", SEEDS)
def test_operator_is_dsa_metric_algorithm(seed):
    """The package's own algorithm, run in float64, gives our operator to 1e-9."""
    x = trials(seed)
    A_pkg, full_pkg, U_pkg = _float64_dsa_metric_operator(x, 5, 12)
    op = dsa.fit_operator(x, n_delays=5, rank=12)
    assert matched_gap(op.eigenvalues, np.linalg.eigvals(A_pkg)) < 1e-9
    # A_v is defined up to D A_v D; the full-space operator U S A_v S^-1 U^T is not
    np.testing.assert_allclose(op.full_operator, full_pkg, atol=1e-9)
    D = np.sign(np.sum(op.modes * U_pkg[:, :12], axis=0))
    np.testing.assert_allclose(D[:, None] * op.A_v * D[None, :], A_pkg, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_eigenvalues_agree_with_dsa_metric_float32(seed):
    """Against dsa-metric 2.0.2 as shipped (float32), at a well-conditioned size."""
    import torch
    from DSA.dmd import DMD

    x = trials(seed)
    model = DMD(x.copy(), n_delays=2, rank=6)
    model.fit()
    ev_pkg = torch.linalg.eigvals(model.A_v.double()).numpy()
    ev = dsa.fit_operator(x, n_delays=2, rank=6).eigenvalues
    # the package's own float32 rounding, measured against its algorithm run in float64: it depends
    # on the CPU's float32 kernels (1.26e-6 on seed 2 on an AMD EPYC, under 1e-6 elsewhere); ours
    # must differ from the float32 result by no more than that rounding does
    A_64, _, _ = _float64_dsa_metric_operator(x, 2, 6)
    rounding = matched_gap(np.linalg.eigvals(A_64), ev_pkg)
    assert rounding < 1e-5  # float32, well conditioned
    assert matched_gap(ev, ev_pkg) <= rounding + 1e-9


# ---------------------------------------------------------------- Procrustes properties
@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("det", [1, -1])
def test_similarity_transformed_copy_is_zero(seed, det):
    rng = np.random.default_rng(seed)
    for n in (8, 40):
        A = rng.standard_normal((n, n)) / np.sqrt(n)
        P = random_orthogonal(rng, n, det)
        assert dsa.operator_distance(A, P @ A @ P.T) <= 1e-5
        assert dsa.operator_distance(A, 3.0 * P @ A @ P.T, "angular") <= 1e-5


@pytest.mark.parametrize("seed", SEEDS)
def test_distance_is_symmetric_deterministic_and_bounded(seed):
    rng = np.random.default_rng(seed)
    A, B = rng.standard_normal((2, 10, 10))
    dab = dsa.operator_distance(A, B)
    assert dsa.operator_distance(A, B) == dab
    assert dsa.operator_distance(B, A) == pytest.approx(dab, abs=1e-6)
    assert 0 < dab <= 2
    # a feasible C bounds the minimum from above: the identity
    assert dab <= np.linalg.norm(A / np.linalg.norm(A) - B / np.linalg.norm(B)) + 1e-12
    ang = dsa.operator_distance(A, B, "angular")
    assert ang == pytest.approx(np.arccos(1 - dab ** 2 / 2), abs=1e-6)


def test_wasserstein_is_squared_w2_of_eigenvalues():
    A = np.diag([0.5, 0.9, -0.2])
    B = np.diag([1.0, 0.4, -0.2])
    # optimal matching 0.5-0.4, 0.9-1.0, -0.2--0.2: (0.01 + 0.01 + 0) / 3
    assert dsa.operator_distance(A, B, "wasserstein") == pytest.approx(0.02 / 3, abs=1e-15)
    # not normalised: scaling changes it
    assert dsa.operator_distance(2 * A, B, "wasserstein") > 0.1
    # smaller set zero-padded
    assert dsa.operator_distance(np.diag([1.0]), np.diag([1.0, 0.5]), "wasserstein") == pytest.approx(0.125)


# ---------------------------------------------------------------- compare(): API
def test_compare_inputs_and_labels():
    xs = {name: trials(s, n_time=30) for s, name in enumerate("abc")}
    kw = dict(n_delays=3, rank=8, progress=False)
    D = dsa.compare(xs, **kw)
    assert D.dims == ("task", "task_other") and list(D.task.values) == ["a", "b", "c"]
    np.testing.assert_allclose(D, D.T)
    np.testing.assert_array_equal(np.diag(D), 0.0)
    assert D.attrs["backend"] == "cabra" and D.attrs["n_delays"] == 3 and D.attrs["rank"] == 8
    # list, DataArray along a dim, and torch tensors give the same numbers
    L = dsa.compare(list(xs.values()), **kw)
    np.testing.assert_allclose(L.values, D.values, atol=1e-12)
    da = xr.DataArray(np.stack(list(xs.values())), dims=("net", "trial", "time", "unit"),
                      coords={"net": ["a", "b", "c"]})
    N = dsa.compare(da, dim="net", **kw)
    assert N.dims == ("net", "net_other")
    np.testing.assert_allclose(N.values, D.values, atol=1e-12)
    import torch

    T = dsa.compare([torch.from_numpy(v) for v in xs.values()], **kw)
    np.testing.assert_allclose(T.values, D.values, atol=1e-12)
    # two single systems: a 0-d result; X vs Y collections: rectangular
    one = dsa.compare(xs["a"], xs["b"], **kw)
    assert one.ndim == 0 and float(one) == pytest.approx(float(D.sel(task="a", task_other="b")), abs=1e-9)
    rect = dsa.compare([xs["a"]], xs, **kw)
    assert rect.shape == (1, 3)


def test_compare_never_modifies_inputs():
    x, y = trials(0, n_time=30), trials(1, n_time=30)
    x0, y0 = x.copy(), y.copy()
    for backend in ("cabra", "dsa-metric"):
        dsa.compare(x, y, n_delays=2, rank=4, n_components=3, score_method="wasserstein",
                    backend=backend, progress=False)
        np.testing.assert_array_equal(x, x0)
        np.testing.assert_array_equal(y, y0)
    A = np.random.default_rng(0).standard_normal((5, 5))
    A0 = A.copy()
    dsa.operator_distance(A, A.T)
    np.testing.assert_array_equal(A, A0)


def test_pca_reduction_matches_manual_projection():
    x, y = trials(0, n_units=8, n_time=30), trials(1, n_units=8, n_time=30)

    def pca(z, m):
        flat = z.reshape(-1, z.shape[-1])
        c = flat - flat.mean(0)
        return (c @ np.linalg.svd(c, full_matrices=False)[2][:m].T).reshape(z.shape[:2] + (m,))

    kw = dict(n_delays=3, rank=6, progress=False)
    a = dsa.compare(x, y, n_components=3, **kw)
    b = dsa.compare(pca(x, 3), pca(y, 3), **kw)
    assert float(a) == pytest.approx(float(b), abs=1e-7)


def test_bad_input_messages():
    x = trials(0, n_time=30)
    kw = dict(progress=False)
    bad = x.copy()
    bad[0, 3, 1] = np.nan  # NaN in some features only: not padding
    with pytest.raises(ValueError, match="trial 0 has time steps with some features NaN"):
        dsa.compare(bad, x, n_delays=2, **kw)
    inf = x.copy()
    inf[1, 1, 1] = np.inf
    with pytest.raises(ValueError, match="infinite"):
        dsa.compare([x, inf], n_delays=2, **kw)
    with pytest.raises(ValueError, match=r"\(trials, time, features\) or \(systems, trials, time, features\)"):
        dsa.compare(x[None, None], x, **kw)
    with pytest.raises(ValueError, match=r"shape \(trials, time, features\) or \(time, features\)"):
        dsa.fit_operator(x[None])
    with pytest.raises(ValueError, match=r"X\[0\]: n_delays=40 .* needs at least 41 time steps"):
        dsa.compare(x, x, n_delays=40, **kw)
    with pytest.raises(ValueError, match=r"larger than the embedding.*3 \* 6 = 18"):
        dsa.compare(x, x, n_delays=3, rank=19, **kw)
    with pytest.raises(ValueError, match="same size"):
        dsa.compare(x, x[:, :, :4], n_delays=2, **kw)
    with pytest.raises(ValueError, match="same size"):
        dsa.operator_distance(np.eye(3), np.eye(4))
    with pytest.raises(ValueError, match="score_method"):
        dsa.compare(x, x, score_method="cosine", **kw)
    with pytest.raises(ValueError, match="backend"):
        dsa.compare(x, x, backend="torch", **kw)
    with pytest.raises(ValueError, match="pass Y"):
        dsa.compare(x, **kw)
    da = xr.DataArray(x, dims=("trial", "step", "unit"))
    with pytest.raises(ValueError, match="missing 'time' \\(named by time_dim='time'\\)"):
        dsa.compare(da, da, **kw)


# ---------------------------------------------------------------- trials of unequal lengths
def reference_havok(trials, p, tau, r, lamb=dsa.DEFAULT_LAMB):
    """The definition spelled out: H built row by row and stacked trial by trial, H^T = U S V^T,
    V- and V+ within each trial, the ridge regression; returns (A_v, S, U)."""
    span = (p - 1) * tau
    Hs = [np.array([np.concatenate([x[t + (p - 1 - j) * tau] for j in range(p)])
                    for t in range(len(x) - span)]) for x in trials]
    U, S, Vt = np.linalg.svd(np.concatenate(Hs).T, full_matrices=False)
    Vs = np.split(Vt[:r].T, np.cumsum([len(h) for h in Hs])[:-1])
    vm, vp = np.concatenate([v[:-1] for v in Vs]), np.concatenate([v[1:] for v in Vs])
    A = np.linalg.solve(vm.T @ vm + lamb * np.eye(r), vm.T @ vp).T
    return A, S[:r], U[:, :r]


def ragged_trials(seed=0, lengths=(14, 9, 14, 11), n_feat=3, eps=None):
    """Trials of unequal lengths (two share one); with ``eps`` the last feature is a combination of
    the others plus ``eps`` noise: an ill-conditioned Hankel matrix."""
    rng = np.random.default_rng(seed)
    out = [rng.standard_normal((n, n_feat)).cumsum(0) * 0.3 + rng.standard_normal((n, n_feat))
           for n in lengths]
    if eps is not None:
        w = rng.standard_normal(n_feat - 1)
        for x in out:
            x[:, -1] = x[:, :-1] @ w + eps * rng.standard_normal(len(x))
    return out


def padded(trials, lead=()):
    """Trials in one array, NaN-padded at the end (and ``lead[i]`` steps at the start of trial i)."""
    lead = list(lead) + [0] * (len(trials) - len(lead))
    out = np.full((len(trials), max(len(x) + k for x, k in zip(trials, lead)), trials[0].shape[1]), np.nan)
    for i, (x, k) in enumerate(zip(trials, lead)):
        out[i, k:k + len(x)] = x
    return out


@pytest.mark.parametrize("eps", [None, 1e-5])  # 1e-5: the thin-SVD path for ill-conditioned H
@pytest.mark.parametrize("p, tau, r", [(1, 1, 3), (3, 1, 7), (3, 2, 9)])
def test_unequal_trials_fit_the_definition(p, tau, r, eps):
    x = ragged_trials(eps=eps)
    A_ref, S_ref, U_ref = reference_havok(x, p, tau, r)
    G = dsa.hankel_gram(x, p, tau)
    if eps is not None:
        ev = np.linalg.eigvalsh(G)
        assert 1e-12 < ev[-r] / ev[-1] < 1e-10  # the branch that takes the SVD of H
    H = np.concatenate([dsa.delay_embed(t, p, tau)[0] for t in x])
    np.testing.assert_allclose(G, H.T @ H, rtol=1e-12, atol=1e-10)
    tol = 1e-9 if eps is None else 1e-6
    for form in (x, padded(x), padded(x, lead=(2, 0, 1))):  # a list of trials, NaN padding
        op = dsa.fit_operator(form, n_delays=p, delay_interval=tau, rank=r)
        np.testing.assert_allclose(op.singular_values, S_ref, rtol=1e-10)
        D = np.sign(np.sum(op.modes * U_ref, axis=0))  # the singular vectors' signs
        np.testing.assert_allclose(D[:, None] * op.A_v * D[None, :], A_ref, atol=tol)
        ref_full = (U_ref * S_ref) @ A_ref @ (U_ref / S_ref).T
        np.testing.assert_allclose(op.full_operator, ref_full, atol=tol * np.abs(ref_full).max())


def test_unequal_trials_pool_their_steps_for_pca():
    x = ragged_trials(n_feat=5)
    pooled = np.concatenate(x)
    mean = pooled.mean(0)
    W = np.linalg.svd(pooled - mean, full_matrices=False)[2][:3].T
    op = dsa.fit_operator(x, n_delays=2, rank=5, n_components=3)
    ref = dsa.fit_operator([(t - mean) @ W for t in x], n_delays=2, rank=5)
    np.testing.assert_allclose(np.abs(op.components), np.abs(W), atol=1e-12)
    assert matched_gap(op.eigenvalues, ref.eigenvalues) < 1e-10
    D = dsa.compare({"a": x, "b": padded(x)}, n_delays=2, rank=5, n_components=3, progress=False)
    assert float(D[0, 1]) < 1e-6  # the same system in two forms


def test_input_forms_of_one_collection_give_identical_numbers():
    """A 4-D array is the list of its entries, equal-length trials in a list are the 3-D array, and
    NaN padding is the list of the trials it holds: the same numbers, bit for bit."""
    import torch

    xs = [trials(s, n_time=30) for s in SEEDS]
    kw = dict(n_delays=3, rank=8, n_components=5, progress=False, n_jobs=2)
    ref = dsa.compare(xs, **kw)
    np.testing.assert_array_equal(dsa.compare(np.stack(xs), **kw).values, ref.values)
    np.testing.assert_array_equal(dsa.compare(torch.from_numpy(np.stack(xs)), **kw).values, ref.values)
    np.testing.assert_array_equal(dsa.compare([list(x) for x in xs], **kw).values, ref.values)
    assert dsa.compare(np.stack(xs), **kw).task.values.tolist() == [0, 1, 2]
    cut = [[x[k, :30 - 3 * k] for k in range(len(x))] for x in xs]
    ragged = dsa.compare({i: c for i, c in enumerate(cut)}, **kw)
    np.testing.assert_array_equal(dsa.compare(np.stack([padded(c) for c in cut]), **kw).values, ragged.values)
    da = xr.DataArray(np.stack([padded(c) for c in cut]), dims=("net", "trl", "t", "neuron"))
    by_dims = dsa.compare(da, dim="net", time_dim="t", feature_dim="neuron", **kw)
    np.testing.assert_array_equal(by_dims.values, ragged.values)
    assert not np.allclose(ragged.values, ref.values)  # the cut trials are other data


def test_unequal_trials_bad_input_messages():
    x = ragged_trials()
    kw = dict(n_delays=3, rank=4, progress=False)
    with pytest.raises(ValueError, match=r"X\['b'\]: trial 1 has 9 time steps, and n_delays=9 .* needs at "
                                         r"least 10 .*1 of 4 trials are that short"):
        dsa.compare({"a": [x[0], x[2]], "b": x}, n_delays=9, progress=False)
    with pytest.raises(ValueError, match=r"X: trial 1 has 9 time steps"):
        dsa.fit_operator(x, n_delays=4, delay_interval=3)
    gap = padded(x)
    gap[2, 5] = np.nan
    with pytest.raises(ValueError, match="trial 2 has NaN padding between time steps 0 and 13"):
        dsa.compare([gap, gap], **kw)
    part = padded(x)
    part[3, 2, 0] = np.nan
    with pytest.raises(ValueError, match="trial 3 has time steps with some features NaN"):
        dsa.fit_operator(part, n_delays=3)
    empty = padded(x)
    empty[0] = np.nan
    with pytest.raises(ValueError, match="trial 0 is all NaN padding"):
        dsa.compare([x, empty], **kw)
    with pytest.raises(ValueError, match=r"with 3 features like the first trial's, got shape \(9, 2\)"):
        dsa.compare([x, [x[0], x[1][:, :2]]], **kw)
    with pytest.raises(ValueError, match=r"2 trials with 3 transitions in all < rank"):  # (3 - 1) + (4 - 1) - 2
        dsa.fit_operator(ragged_trials(lengths=(3, 4)), n_delays=2, rank=4)
    with pytest.raises(ValueError, match="drop-in takes the trials of a system at one length.*dsa.compare"):
        dsa.DSA([x, x], n_delays=2)


# ---------------------------------------------------------------- against dsa-metric 2.0.2
def test_wasserstein_agrees_with_dsa_metric():
    xs = [trials(s) for s in SEEDS]
    kw = dict(n_delays=4, rank=10, score_method="wasserstein", progress=False)
    ours = dsa.compare(xs, **kw)
    theirs = dsa.compare(xs, backend="dsa-metric", **kw)
    assert theirs.attrs["backend"] == "dsa-metric" and theirs.dims == ours.dims
    assert (np.abs(ours - theirs) <= 1e-5 + 1e-4 * np.abs(theirs)).all()


def test_unequal_trials_agree_with_dsa_metric():
    """dsa-metric's DMD takes a system as a list of trials of unequal lengths and embeds them trial by
    trial: its algorithm run in float64 gives our operator, and backend="dsa-metric" our scores."""
    import torch
    from DSA.dmd import DMD

    cut = [[x[k, :50 - 4 * k] for k in range(len(x))] for x in (trials(s) for s in SEEDS)]
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        model = DMD([t.copy() for t in cut[0]], n_delays=4, rank=10)
        model.fit()
        full_pkg = model.A_havok_dmd.numpy().copy()
    finally:
        torch.set_default_dtype(old)
    np.testing.assert_allclose(dsa.fit_operator(cut[0], n_delays=4, rank=10).full_operator, full_pkg, atol=1e-9)
    kw = dict(n_delays=4, rank=10, score_method="wasserstein", progress=False)
    ours = dsa.compare(cut, **kw)
    theirs = dsa.compare(cut, backend="dsa-metric", **kw)
    assert (np.abs(ours - theirs) <= 1e-5 + 1e-4 * np.abs(theirs)).all()


def test_procrustes_never_above_dsa_metric():
    """One pair (dsa-metric's Adam loop costs seconds per pair).

    dsa-metric's angular score is ``arccos(<A, C B C^T>)`` at the ``C`` its euclidean
    run finds (same seed, same optimisation), i.e. ``arccos(1 - d^2 / 2)``; so one run of
    the package bounds both of our scores.
    """
    x, y = trials(0), trials(2)
    kw = dict(n_delays=5, rank=12, progress=False)
    ours = float(dsa.compare(x, y, score_method="euclidean", **kw))
    theirs = float(dsa.compare(x, y, backend="dsa-metric", seed=0, score_method="euclidean", **kw))
    assert ours <= theirs + 1e-4
    assert abs(ours - theirs) < 2e-2  # same problem: the same neighbourhood
    ours_angular = float(dsa.compare(x, y, score_method="angular", **kw))
    assert ours_angular <= np.arccos(1 - theirs ** 2 / 2) + 1e-4


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("det", [1, -1])
def test_rotated_observations_are_zero(seed, det):
    """Y = X Q^T: the operators are equal up to D A_v D; dsa-metric 2.0.2 gives ~0.1 here."""
    x = trials(seed)
    Q = random_orthogonal(np.random.default_rng(100 + seed), x.shape[-1], det)
    d = dsa.compare(x, x @ Q.T, n_delays=5, rank=12, progress=False)
    assert float(d) <= 1e-4
    ang = dsa.compare(x, x @ Q.T, n_delays=5, rank=12, score_method="angular", progress=False)
    assert float(ang) <= 1e-4


# ---------------------------------------------------------------- the solver's pieces
def block_diagonal_schur(rng, n_pairs, n_real):
    """A real Schur form with 2x2 rotation-like blocks and 1x1 blocks, nothing else."""
    blocks = [np.array([[a, b], [-c, a]]) for a, b, c in rng.uniform(0.2, 1.0, (n_pairs, 3))]
    blocks += [np.array([[x]]) for x in rng.uniform(-1.0, 1.0, n_real)]
    order = rng.permutation(len(blocks))
    from scipy.linalg import block_diag

    return block_diag(*[blocks[k] for k in order])


@pytest.mark.parametrize("seed", SEEDS)
def test_schur_preconditioner_inverts_gauss_newton_on_block_diagonal_forms(seed):
    """For block-diagonal T the Gauss-Newton Hessian of ||T W - W T||^2 is block diagonal
    over pairs of Schur blocks, and the preconditioner is its exact (regularised) inverse."""
    T = block_diagonal_schur(np.random.default_rng(seed), n_pairs=3, n_real=3)
    n = T.shape[0]
    pc = procrustes._SchurPreconditioner(T)
    k = pc.rows.size
    assert k == n * (n - 1) // 2 and (pc.rows < pc.cols).all()
    assert len(set(zip(pc.rows.tolist(), pc.cols.tolist()))) == k  # each entry once
    J = np.empty((n * n, k))
    for c, (i, j) in enumerate(zip(pc.rows, pc.cols)):
        W = np.zeros((n, n))
        W[i, j], W[j, i] = 1.0, -1.0
        J[:, c] = (T @ W - W @ T).ravel()
    H = J.T @ J
    iu = np.triu_indices(n, 1)
    reg = 1e-3 * procrustes._gn_diagonal(T)[iu].mean()
    assert np.allclose(np.diag(H), procrustes._gn_diagonal(T)[pc.rows, pc.cols])
    P = np.column_stack([pc(e) for e in np.eye(k)])
    assert np.allclose(P @ (H + reg * np.eye(k)), np.eye(k), atol=1e-10)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("det", [1, -1])
def test_large_havok_operator_and_its_similarity_copy_are_zero(seed, det):
    """Rank 90 (above the sizes that run every start): the probe-and-polish path."""
    A = dsa.fit_operator(trials(seed), n_delays=20, rank=90).A_v
    P = random_orthogonal(np.random.default_rng(50 + seed), 90, det)
    assert dsa.operator_distance(A, P @ A @ P.T) <= 1e-5


def test_matching_start_is_exact_for_normal_operators():
    """Hoffman-Wielandt: for normal B and A = P B P^T the eigenvalue-matching start is exact."""
    from scipy.linalg import block_diag

    rng = np.random.default_rng(3)
    blocks = [a * np.eye(2) + b * np.array([[0.0, 1.0], [-1.0, 0.0]])  # a + ib, a - ib
              for a, b in rng.uniform(0.2, 1.0, (4, 2))] + [np.array([[x]]) for x in (-0.5, 0.3)]
    n = 10
    Q = random_orthogonal(rng, n, 1)
    B = Q @ block_diag(*blocks) @ Q.T
    assert np.allclose(B @ B.T, B.T @ B)
    for det in (1, -1):
        P = random_orthogonal(rng, n, det)
        A = P @ B @ P.T
        C = procrustes._matching_starts(A, B)[1]  # z = 1: exact for normal operators
        assert np.allclose(C @ C.T, np.eye(n), atol=1e-10)
        assert np.linalg.norm(A - C @ B @ C.T) < 1e-8


def test_compare_threads_give_the_same_numbers():
    xs = [trials(s) for s in SEEDS]
    kw = dict(n_delays=20, rank=90, progress=False)
    one = dsa.compare(xs, n_jobs=1, **kw)
    two = dsa.compare(xs, n_jobs=2, **kw)
    assert np.array_equal(one.values, two.values)


def test_large_procrustes_never_above_dsa_metric():
    """Rank 90: the probe-and-polish path against dsa-metric's Adam on the same pair."""
    x, y = trials(0), trials(2)
    kw = dict(n_delays=20, rank=90, progress=False)
    ours = float(dsa.compare(x, y, **kw))
    theirs = float(dsa.compare(x, y, backend="dsa-metric", seed=0, **kw))
    assert ours <= theirs + 1e-4


@pytest.mark.parametrize("det", [1, -1])
def test_very_large_havok_operator_and_its_similarity_copy_are_zero(det):
    """Rank 130 (one orientation, probe and polish: the path of the paper's rank 150)."""
    A = dsa.fit_operator(trials(0), n_delays=25, rank=130).A_v
    P = random_orthogonal(np.random.default_rng(7), 130, det)
    assert dsa.operator_distance(A, P @ A @ P.T) <= 1e-5


# ---------------------------------------------------------------- the fast paths' pieces
def test_eigh_top_is_scipy_evr_bit_for_bit():
    """The GIL-free dsyevr call is scipy's eigh(..., driver="evr") with the same arguments."""
    import scipy.linalg

    from cabra_analysis import _lapack

    rng = np.random.default_rng(0)
    X = rng.standard_normal((60, 40))
    G = X.T @ X
    G = 0.5 * (G + G.T)
    for k in (1, 7, 40):
        w, U = _lapack.eigh_top(G, k)
        w0, U0 = scipy.linalg.eigh(G, subset_by_index=[40 - k, 39], driver="evr")
        assert np.array_equal(w, w0) and np.array_equal(U, U0)
    G0 = G.copy()
    _lapack.eigh_top(G, 5)
    np.testing.assert_array_equal(G, G0)  # input untouched
    with pytest.raises(ValueError, match="1 <= k <= 40"):
        _lapack.eigh_top(G, 41)


@pytest.mark.parametrize("n", [2, 3, 64, 65, 150])
def test_cayley_kernel_is_the_cayley_transform_and_orthogonal(n):
    """The compiled Cayley map (block inverse without pivoting) at the sizes of both paths,
    also for large steps, where I - Omega/2 is far from the identity."""
    from cabra_analysis import _lbfgs

    rng = np.random.default_rng(n)
    iu = np.triu_indices(n, 1)
    upper = (iu[0] * n + iu[1]).astype(np.int64)
    lower = (iu[1] * n + iu[0]).astype(np.int64)
    for scale in (1e-3, 1.0, 30.0):
        v = scale * rng.standard_normal(upper.size)
        W = np.zeros((n, n))
        W[iu] = v
        W = W - W.T
        R = _lbfgs._cayley(v, upper, lower, n)
        expected = np.linalg.solve(np.eye(n) - W / 2, np.eye(n) + W / 2)
        np.testing.assert_allclose(R, expected, atol=1e-12 * max(1.0, scale))
        np.testing.assert_allclose(R.T @ R, np.eye(n), atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_lbfgs_kernel_moves_along_the_orbit_and_lowers_the_loss(seed):
    """From At = C^T A C the run returns another orthogonal similarity of A (same singular
    values) with the loss it reports, no higher than where it started."""
    import scipy.linalg

    rng = np.random.default_rng(seed)
    n = 30
    A = rng.standard_normal((n, n)) / n
    B = rng.standard_normal((n, n)) / n
    T, Z = scipy.linalg.schur(B, output="real")
    pc = procrustes._SchurPreconditioner(T)
    C = random_orthogonal(rng, n, 1)
    At0 = C.T @ A @ C
    At, phi, it = procrustes._lbfgs_orthogonal(At0, T, pc, 50)
    assert 1 <= it <= 50
    assert phi == pytest.approx(0.5 * np.linalg.norm(At - T) ** 2, rel=1e-12)
    assert phi <= 0.5 * np.linalg.norm(At0 - T) ** 2
    np.testing.assert_allclose(np.linalg.svd(At, compute_uv=False),
                               np.linalg.svd(A, compute_uv=False), atol=1e-12)
    with pytest.raises(ValueError, match="upper Hessenberg"):
        procrustes._lbfgs_orthogonal(At0, B, pc, 5)


def test_compare_threads_rectangular_and_wasserstein():
    """X against Y and the eigenvalue score through the shared pool: the same as in turn."""
    xs = [trials(s, n_time=40) for s in SEEDS]
    ys = [trials(s + 10, n_time=40) for s in SEEDS[:2]]
    kw = dict(n_delays=4, rank=10, progress=False)
    for score in ("euclidean", "wasserstein"):
        one = dsa.compare(xs, ys, score_method=score, n_jobs=1, **kw)
        three = dsa.compare(xs, ys, score_method=score, n_jobs=3, **kw)
        assert one.shape == (3, 2) and np.array_equal(one.values, three.values)
        for i in range(3):
            for j in range(2):
                assert one.values[i, j] == dsa.operator_distance(
                    dsa.fit_operator(xs[i], 4, rank=10), dsa.fit_operator(ys[j], 4, rank=10), score)


def test_tolerance_only_stops_converged_runs_earlier():
    """A run's loss never rises, so stopping it earlier (larger tol) can only raise the
    distance; the default tol stops runs that have converged, at no visible cost."""
    A = dsa.fit_operator(trials(0), n_delays=20, rank=90).A_v
    B = dsa.fit_operator(trials(2), n_delays=20, rank=90).A_v
    full = dsa.operator_distance(A, B, tol=0.0)
    default = dsa.operator_distance(A, B)
    loose = dsa.operator_distance(A, B, tol=1e-2)
    assert loose >= default >= full - 1e-12
    assert default - full <= 1e-6 * full
    assert loose > full  # 1e-2 over 10 iterations stops long before convergence
    small = dsa.operator_distance(A[:30, :30], B[:30, :30], tol=0.0)  # every start polished
    assert dsa.operator_distance(A[:30, :30], B[:30, :30], tol=1e-2) >= small
    for bad in (-1e-3, float("nan"), "x"):
        with pytest.raises(ValueError, match="tol"):
            dsa.operator_distance(A, B, tol=bad)
    D = dsa.compare([trials(0), trials(1)], n_delays=3, rank=6, tol=1e-5, progress=False)
    assert D.attrs["tol"] == 1e-5


# ---------------------------------------------------------------- the alignment C
@pytest.mark.parametrize("n", [1, 8, 60, 100, 150])
def test_alignment_is_orthogonal_and_reproduces_the_distance(n):
    """Every size regime of the solver (one entry; every start in both orientations;
    every start one way; probe and polish both ways; one way): C is orthogonal, gives
    the distance it is returned with, and asking for it changes no distance."""
    rng = np.random.default_rng(n)
    A, B = rng.standard_normal((2, n, n))
    d, C = dsa.operator_distance(A, B, return_alignment=True)
    assert C.shape == (n, n)
    np.testing.assert_allclose(C @ C.T, np.eye(n), atol=1e-10)
    a, b = A / np.linalg.norm(A), B / np.linalg.norm(B)
    assert np.linalg.norm(a - C @ b @ C.T) == pytest.approx(d, abs=1e-10)
    assert d == dsa.operator_distance(A, B)  # the same runs, bit for bit
    ang, C2 = dsa.operator_distance(A, B, "angular", return_alignment=True)
    np.testing.assert_array_equal(C2, C)
    assert ang == pytest.approx(np.arccos(np.sum(a * (C @ b @ C.T))), abs=1e-10)


@pytest.mark.parametrize("det", [1, -1])
def test_alignment_maps_a_similarity_copy_back(det):
    rng = np.random.default_rng(7)
    n = 40
    A = rng.standard_normal((n, n)) / np.sqrt(n)
    P = random_orthogonal(rng, n, det)
    d, C = dsa.operator_distance(A, P.T @ A @ P, return_alignment=True)
    assert d <= 1e-5
    np.testing.assert_allclose(C @ (P.T @ A @ P) @ C.T, A, atol=1e-4)
    assert np.sign(np.linalg.det(C)) == det  # reaches either determinant component


def test_compare_returns_the_alignments():
    xs = {name: trials(s, n_time=40) for s, name in enumerate("abc")}
    kw = dict(n_delays=4, rank=10, progress=False)
    D, C = dsa.compare(xs, return_alignment=True, **kw)
    np.testing.assert_array_equal(D.values, dsa.compare(xs, **kw).values)
    assert C.dims == ("task", "task_other", "mode", "mode_other") and C.shape == (3, 3, 10, 10)
    ops = {k: dsa.fit_operator(v, 4, rank=10).A_v for k, v in xs.items()}
    for i in "abc":
        for j in "abc":
            c = C.sel(task=i, task_other=j).values
            np.testing.assert_allclose(c @ c.T, np.eye(10), atol=1e-10)
            a, b = (ops[k] / np.linalg.norm(ops[k]) for k in (i, j))
            assert np.linalg.norm(a - c @ b @ c.T) == pytest.approx(
                float(D.sel(task=i, task_other=j)), abs=1e-10)
        np.testing.assert_array_equal(C.sel(task=i, task_other=i), np.eye(10))
    np.testing.assert_array_equal(C.sel(task="a", task_other="b").values,
                                  C.sel(task="b", task_other="a").values.T)
    d1, c1 = dsa.compare(xs["a"], xs["b"], return_alignment=True, **kw)
    assert c1.dims == ("mode", "mode_other") and float(d1) == float(D.sel(task="a", task_other="b"))
    for bad in (dict(score_method="wasserstein"), dict(backend="dsa-metric")):
        with pytest.raises(ValueError, match="return_alignment"):
            dsa.compare(xs, return_alignment=True, **{**kw, **bad})
    with pytest.raises(ValueError, match="return_alignment"):
        dsa.operator_distance(ops["a"], ops["b"], "wasserstein", return_alignment=True)


# ---------------------------------------------------------------- wasserstein, unequal sizes
def test_wasserstein_unequal_sizes_both_conventions_match_dsa_metric():
    """SimilarityTransformDist given two matrices zero-pads the smaller eigenvalue set;
    given two eigenvalue sets (what the DSA class hands it) it does not. Ours: "zeros"
    and "none"."""
    import torch
    from DSA.simdist import SimilarityTransformDist

    rng = np.random.default_rng(3)
    A = dsa.fit_operator(trials(0), n_delays=5, rank=5).A_v
    B = dsa.fit_operator(trials(1), n_delays=5, rank=10).A_v
    padded = dsa.operator_distance(A, B, "wasserstein")
    unpadded = dsa.operator_distance(A, B, "wasserstein", wasserstein_padding="none")
    sim = SimilarityTransformDist(score_method="wasserstein", device="cpu")
    theirs_padded = sim.fit_score(torch.from_numpy(A).float(), torch.from_numpy(B).float())
    ea, eb = (np.linalg.eigvals(M).astype(np.complex64) for M in (A, B))
    theirs_unpadded = sim.fit_score(torch.from_numpy(ea), torch.from_numpy(eb))
    assert padded == pytest.approx(float(theirs_padded), rel=1e-4, abs=1e-6)
    assert unpadded == pytest.approx(float(theirs_unpadded), rel=1e-4, abs=1e-6)
    assert abs(padded - unpadded) > 0.05  # the two conventions really differ here
    # equal sizes: one number
    C = dsa.fit_operator(trials(2), n_delays=5, rank=10).A_v
    assert dsa.operator_distance(B, C, "wasserstein") == pytest.approx(
        dsa.operator_distance(B, C, "wasserstein", wasserstein_padding="none"), abs=1e-12)
    # "none" is the transport problem: a replicated assignment gives the same (sizes 2 : 4)
    ea, eb = rng.standard_normal(2) + 1j * rng.standard_normal(2), rng.standard_normal(4) + 0j
    cost = np.abs(np.repeat(ea, 2)[:, None] - eb[None, :]) ** 2
    i, j = linear_sum_assignment(cost)
    assert scores._wasserstein_eigs(ea, eb, "none") == pytest.approx(cost[i, j].sum() / 4, abs=1e-12)
    with pytest.raises(ValueError, match="wasserstein_padding"):
        dsa.operator_distance(A, B, "wasserstein", wasserstein_padding="mean")


def test_compare_wasserstein_padding_per_backend():
    """Systems with 2 and 3 features and no rank cut: operators of sizes 4 and 6. The DSA
    class (backend="dsa-metric") gives the unpadded score; ours gives either."""
    rng = np.random.default_rng(0)
    xs = {"a": rng.standard_normal((3, 40, 2)).cumsum(1),
          "b": rng.standard_normal((3, 40, 3)).cumsum(1)}
    kw = dict(n_delays=2, score_method="wasserstein", progress=False)
    theirs = dsa.compare(xs, backend="dsa-metric", **kw)
    none = dsa.compare(xs, wasserstein_padding="none", **kw)
    zeros = dsa.compare(xs, **kw)
    assert zeros.attrs["wasserstein_padding"] == "zeros" and none.attrs["wasserstein_padding"] == "none"
    assert theirs.attrs["wasserstein_padding"] == "none"
    assert (np.abs(none - theirs) <= 1e-6 + 1e-4 * np.abs(theirs)).all()
    assert float(zeros[0, 1]) > 2 * float(none[0, 1])
    with pytest.raises(ValueError, match="unpadded"):
        dsa.compare(xs, backend="dsa-metric", wasserstein_padding="zeros", **kw)


def test_compare_scores_only_the_pairs_asked_for():
    rng = np.random.default_rng(3)
    data = {name: rng.standard_normal((3, 40, 4)).cumsum(1) for name in "abcd"}
    kw = dict(n_delays=3, rank=6, progress=False)
    full = dsa.compare(data, **kw)
    some = dsa.compare(data, pairs=[("c", "a"), ("b", "d"), ("a", "c")], **kw)  # a repeat is scored once
    asked = {("a", "c"), ("c", "a"), ("b", "d"), ("d", "b")}
    for x in "abcd":
        for y in "abcd":
            got = float(some.sel(task=x, task_other=y))
            if x == y:
                assert got == 0.0
            elif (x, y) in asked:
                assert got == float(full.sel(task=x, task_other=y))
            else:
                assert np.isnan(got)
    rect = dsa.compare({"a": data["a"]}, {"c": data["c"], "d": data["d"]}, pairs=[("a", "d")], **kw)
    assert float(rect.sel(task="a", task_other="d")) == float(full.sel(task="a", task_other="d"))
    assert np.isnan(float(rect.sel(task="a", task_other="c")))
    with pytest.raises(ValueError, match="'e' is not a label of X"):
        dsa.compare(data, pairs=[("e", "a")], **kw)
    with pytest.raises(ValueError, match="'a' is not a label of Y"):
        dsa.compare({"a": data["a"]}, {"c": data["c"]}, pairs=[("a", "a")], **kw)
    with pytest.raises(ValueError, match="needs backend='cabra'"):
        dsa.compare(data, pairs=[("a", "b")], backend="dsa-metric", **kw)
