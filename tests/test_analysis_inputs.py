"""One input contract for every metric: the same table of input forms goes through effective rank,
subspace overlap and DSA, and each form gives what the plain per-group arrays give. Then the
invariances each metric promises, as properties over random data."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import ortho_group

from cabra_analysis import dsa
from cabra_analysis.rank import effective_rank, effective_rank_np
from cabra_analysis.subspace import overlap_np, principal_components_np, random_overlap_baseline, subspace_overlap

F = 6  # features (units)
DSA_ARGS = dict(n_delays=2, rank=4, progress=False, n_jobs=1)


def _groups(trial_counts=(5, 5), n_time=30, seed=0) -> list[np.ndarray]:
    """Per group (trials, time, features): a noisy random linear system, different per group."""
    rng = np.random.default_rng(seed)
    out = []
    for g, n in enumerate(trial_counts):
        A = np.linalg.qr(rng.standard_normal((F, F)))[0] * 0.95
        x = np.zeros((n, n_time, F))
        x[:, 0] = rng.standard_normal((n, F))
        for t in range(1, n_time):
            x[:, t] = x[:, t - 1] @ A.T + 0.1 * rng.standard_normal((n, F))
        out.append(x * (1 + g))
    return out


def _forms() -> dict[str, tuple[object, dict, list[list[np.ndarray]]]]:
    """name -> (data, the keywords it needs, per group the trials it holds as (time_i, features) arrays)."""
    eq = _groups()
    ragged = _groups((4, 7), seed=1)
    trials = lambda gs: [list(g) for g in gs]  # noqa: E731
    own = xr.DataArray(np.stack(eq), dims=("cond", "trl", "t", "neuron"), coords={"cond": ["a", "b"]})
    lengths = [[30, 22, 30, 17, 25], [30, 30, 12, 30, 28]]  # unequal trial lengths, NaN-padded in one array
    padded = np.stack(eq).copy()
    for g, ls in enumerate(lengths):
        for i, n in enumerate(ls):
            padded[g, i, n:] = np.nan
    cut = [[eq[g][i, :n] for i, n in enumerate(ls)] for g, ls in enumerate(lengths)]
    return {
        "dict of numpy": ({"a": eq[0], "b": eq[1]}, {}, trials(eq)),
        "list of numpy": (list(eq), {}, trials(eq)),
        "dict, ragged trial counts": ({"a": ragged[0], "b": ragged[1]}, {}, trials(ragged)),
        "numpy (groups, trials, time, features)": (np.stack(eq), {}, trials(eq)),
        "torch (groups, trials, time, features)": (torch.as_tensor(np.stack(eq)), {}, trials(eq)),
        "dict of torch": ({"a": torch.as_tensor(eq[0]), "b": torch.as_tensor(eq[1])}, {}, trials(eq)),
        "DataArray, own dim names": (own, dict(dim="cond", trial="trl", time_dim="t", feature_dim="neuron"),
                                     trials(eq)),
        "DataArray, NaN-padded trials": (xr.DataArray(padded, dims=("task", "trial", "time", "unit")),
                                         dict(trial="trial"), cut),
        "dict of lists of unequal trials": ({"a": cut[0], "b": cut[1]}, {}, cut),
    }


FORMS = _forms()


def _rank_kwargs(kw: dict) -> dict:
    out = {k: v for k, v in kw.items() if k in ("dim", "time_dim", "feature_dim")}
    if "trial" in kw:
        out["trial_dims"] = kw["trial"]
    return out


def _overlap_kwargs(kw: dict) -> dict:
    out = {k: v for k, v in kw.items() if k in ("dim", "feature_dim")}
    if "trial" in kw:
        out["sample_dims"] = (kw["trial"], kw.get("time_dim", "time"))
    return out


@pytest.mark.parametrize("form", list(FORMS))
def test_effective_rank_takes_every_form(form):
    data, kw, groups = FORMS[form]
    er = effective_rank(data, n_boot=3, **_rank_kwargs(kw))
    want = [int(effective_rank_np(np.concatenate(g))) for g in groups]
    assert er["rank"].values.tolist() == want
    assert er["resampled"].shape == (len(groups), 3) and er["bootstrap"].values.tolist() == [0, 1, 2]


@pytest.mark.parametrize("form", list(FORMS))
def test_subspace_overlap_takes_every_form(form):
    data, kw, groups = FORMS[form]
    ov = subspace_overlap(data, m=2, **_overlap_kwargs(kw))
    P = [principal_components_np(np.concatenate(g), 2) for g in groups]
    want = np.array([[overlap_np(p, q) for q in P] for p in P])
    np.testing.assert_allclose(ov.values, want, atol=1e-12)
    assert ov.attrs["chance"] == pytest.approx(2 / F)


@pytest.mark.parametrize("form", list(FORMS))
def test_dsa_takes_every_form(form):
    data, kw, groups = FORMS[form]
    d = dsa.compare(data, **DSA_ARGS, **{k: v for k, v in kw.items() if k in ("dim", "time_dim", "feature_dim")})
    want = dsa.compare({i: g for i, g in enumerate(groups)}, **DSA_ARGS)
    np.testing.assert_allclose(d.values, want.values, atol=1e-9)


def test_the_same_data_in_every_form_gives_the_same_numbers():
    ranks = {f: effective_rank(d, n_boot=1, **_rank_kwargs(kw))["rank"].values.tolist()
             for f, (d, kw, _) in FORMS.items() if "ragged" not in f and "unequal" not in f and "NaN" not in f}
    assert len({tuple(r) for r in ranks.values()}) == 1, ranks


def test_dim_errors_name_the_keyword_that_fixes_them():
    own, kw, _ = FORMS["DataArray, own dim names"]
    with pytest.raises(ValueError, match=r"missing 'trl'|missing 'condition', 'repeat' \(named by trial_dims"):
        effective_rank(own, time_dim="t", feature_dim="neuron")
    with pytest.raises(ValueError, match=r"missing 'unit' \(named by feature_dim='unit'\)"):
        subspace_overlap(own, m=2, dim="cond", sample_dims=("trl", "t"))
    with pytest.raises(ValueError, match=r"missing 'task' \(named by dim='task'\)"):
        subspace_overlap(own, m=2, feature_dim="neuron", sample_dims=("trl", "t"))


def test_partial_nan_is_refused_and_single_trials_are_not_bootstrapped():
    x = _groups((3,))[0]
    x[1, 4, 2] = np.nan
    with pytest.raises(ValueError, match="some features NaN"):
        effective_rank(x, n_boot=2)
    with pytest.raises(ValueError, match="some features NaN"):
        subspace_overlap([x, x], m=2)
    with pytest.raises(ValueError, match="one trial leaves nothing to resample"):
        effective_rank(_groups((3,))[0][0], n_boot=5)  # (time, features): one trial
    assert effective_rank(_groups((3,))[0][0], n_boot=1)["rank"].ndim == 0


def test_random_baseline_matches_the_overlap_chance_level():
    data, _, _ = FORMS["dict of numpy"]
    b = random_overlap_baseline(F, 2, n_samples=4000, seed=1)
    assert float(b["analytic"]) == subspace_overlap(data, m=2).attrs["chance"]
    assert abs(float(b["mean"]) - 2 / F) < 0.01


# -- invariances, as properties over random data ---------------------------------------------------

SEEDS = st.integers(0, 2**31 - 1)


@settings(max_examples=25, deadline=None)
@given(seed=SEEDS, n_rank=st.integers(1, F), threshold=st.sampled_from([0.5, 0.9, 0.95, 0.99]))
def test_effective_rank_is_invariant_under_rotations_of_the_unit_basis(seed, n_rank, threshold):
    rng = np.random.default_rng(seed)
    scales = np.geomspace(1, 1e-2, F)[None, None, :]
    x = (rng.standard_normal((4, 25, n_rank)) @ rng.standard_normal((n_rank, F))) * scales
    rotated = x @ ortho_group.rvs(F, random_state=seed)
    a = effective_rank(x, n_boot=4, threshold=threshold, seed=seed)
    b = effective_rank(rotated, n_boot=4, threshold=threshold, seed=seed)
    assert int(a["rank"]) == int(b["rank"]) <= n_rank
    assert a["resampled"].values.tolist() == b["resampled"].values.tolist()


@settings(max_examples=25, deadline=None)
@given(seed=SEEDS, m=st.integers(1, 4))
def test_subspace_overlap_is_invariant_under_a_common_rotation(seed, m):
    rng = np.random.default_rng(seed)
    groups = [rng.standard_normal((3, 20, F)) * rng.uniform(0.1, 3, F) for _ in range(3)]
    Q = ortho_group.rvs(F, random_state=seed)
    a = subspace_overlap(groups, m=m).values
    b = subspace_overlap([g @ Q for g in groups], m=m).values
    np.testing.assert_allclose(a, b, atol=1e-8)
    assert np.all((a >= -1e-12) & (a <= 1 + 1e-12)) and np.allclose(a, a.T) and np.allclose(np.diag(a), 1)


@settings(max_examples=10, deadline=None)
@given(seed=SEEDS, scale=st.floats(0.1, 10))
def test_dsa_is_invariant_under_similarity_transforms(seed, scale):
    """An invertible orthogonal change of basis, times a scale, is the same dynamical system: the
    Euclidean and angular scores see the unit-norm operators, so the distance is zero."""
    (x,) = _groups((4,), seed=seed % 1000)
    Q = ortho_group.rvs(F, random_state=seed)
    for method in ("euclidean", "angular"):
        d = dsa.compare(x, scale * x @ Q, score_method=method, **DSA_ARGS)
        assert float(d) < 1e-5, (method, float(d))
