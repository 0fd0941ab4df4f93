"""Student rollouts as labelled data: schema, time convention, determinism, netCDF, bad inputs."""
import numpy as np
import pytest
import torch
import xarray as xr

from cabra_analysis.rollouts import load_rollouts, save_rollouts, validate_rollouts
from cabra_models.experiments.rollout import (
    record_demonstrations,
    student_rollouts,
    student_rollouts_from_demonstrations,
)
from cabra_models.networks.student import Student, StudentConfig
from cabra_models.networks.teacher import Teacher, TeacherConfig
from cabra_models.persistence.checkpoint import weights_hash
from cabra_models.persistence.demonstrations import check_demonstrations
from cabra_models.runtime import seeded

TASKS = ["FullReach", "Figure8"]
PHIS = [0.0, 1.5]


@pytest.fixture(scope="module")
def nets():
    with seeded(0):
        return Student(StudentConfig(n_hidden=16)), Teacher(TeacherConfig(n_hidden=16))


@pytest.fixture(scope="module")
def ds(nets):
    student, teacher = nets
    return student_rollouts(student, teacher, TASKS, directions=PHIS, repeats=2, delay_steps=25, noise=True, seed=3)


def test_schema_time_convention_and_provenance(nets, ds):
    student, teacher = nets
    validate_rollouts(ds)
    L = 50 + 25 + 200
    want = {"task": 2, "condition": 2, "repeat": 2, "time": L + 1, "unit": 16, "code": 10, "segment": 2}
    assert {k: ds.sizes[k] for k in want} == want
    for name in ("hidden", "core", "delta"):
        assert ds[name].dims == ("task", "condition", "repeat", "time", "unit")
        assert np.all(ds[name].isel(time=0).values == 0)  # the LSTM's initial state
    np.testing.assert_allclose(ds["hidden"], ds["core"] + ds["delta"], atol=1e-6)  # perturb: h~ = h + D
    assert float(np.abs(ds["delta"]).max()) > 0
    for name in ("excitation", "cues", "codes", "boundary", "sigma"):  # step t at sample t + 1
        assert np.isnan(ds[name].isel(time=0).values).all() and not np.isnan(ds[name].isel(time=slice(1, None)).values).any()
    go = ds.attrs["go_step"]
    assert go == 25 + 25 and ds.attrs["midpoint"] == go + 100
    assert ds["epoch"].values[go] == "delay" and ds["epoch"].values[go + 1] == "movement"
    assert (ds["epoch"] == "movement").sum() == 200
    assert ds.attrs["checkpoint_hash"] == weights_hash(student)
    assert ds.attrs["teacher_checkpoint_hash"] == weights_hash(teacher)
    assert ds.attrs["seed"] == 3 and ds.attrs["noise"] == 1 and ds.attrs["model"] == "student"
    np.testing.assert_allclose(ds["direction"], PHIS)


def test_codes_boundary_and_probabilities_agree(ds):
    probs = ds["code_probs"]
    np.testing.assert_allclose(probs.sum("code"), 1, rtol=1e-5)
    assert float(probs.sel(segment=0, code=slice(5, None)).max()) == 0  # phase mask
    assert float(probs.sel(segment=1, code=slice(0, 4)).max()) == 0
    np.testing.assert_array_equal(ds["segment_codes"], probs.argmax("code"))
    pb = ds["boundary"].isel(time=slice(1, None))
    np.testing.assert_allclose(pb.sum("time"), 1, rtol=1e-5)
    np.testing.assert_array_equal(ds["boundary_step"], pb.argmax("time"))
    # the step codes are the extension code before the boundary step and the retraction code from it
    sigma = ds["sigma"].isel(time=slice(1, None))
    first_ret = (sigma > 0.5).argmax("time")
    np.testing.assert_array_equal(first_ret, ds["boundary_step"])
    active = ds["codes"].isel(time=slice(1, None)).argmax("code")
    seg = (sigma > 0.5).astype(int)
    np.testing.assert_array_equal(active, ds["segment_codes"].isel(segment=seg))


def test_the_decoder_is_reproduced_by_the_plain_reference(nets, ds):
    # an independent path: the plain-autograd decoder under the dataset's own codes and boundary
    student, _ = nets
    one = ds.sel(task="Figure8").isel(repeat=1)
    cues = torch.as_tensor(one["cues"].values[:, 1:])
    z = torch.nn.functional.one_hot(torch.as_tensor(one["segment_codes"].values), 10).float()
    sigma = torch.as_tensor(one["sigma"].values[:, 1:])
    with torch.no_grad():
        ref = student.decode_reference(cues, z, sigma, record_core=True)
    np.testing.assert_allclose(one["hand"].values, ref.hand.numpy(), atol=1e-5)
    np.testing.assert_allclose(one["core"].values[:, 1:], ref.core.numpy(), atol=1e-5)


def test_deterministic_given_a_seed_and_repeats_differ_by_noise(nets, ds):
    student, teacher = nets
    again = student_rollouts(student, teacher, TASKS, directions=PHIS, repeats=2, delay_steps=25, noise=True, seed=3)
    xr.testing.assert_identical(again, ds)
    other = student_rollouts(student, teacher, TASKS, directions=PHIS, repeats=2, delay_steps=25, noise=True, seed=4)
    assert not np.allclose(other["teacher_hand"], ds["teacher_hand"])
    rep = ds["teacher_hand"]
    assert not np.allclose(rep.isel(repeat=0), rep.isel(repeat=1))  # the two repeats: two noise draws
    quiet = student_rollouts(student, teacher, TASKS, directions=PHIS, repeats=2, delay_steps=25)
    np.testing.assert_allclose(quiet["hidden"].isel(repeat=0), quiet["hidden"].isel(repeat=1), atol=1e-5)  # same trial twice


def test_netcdf_round_trip(ds, tmp_path):
    path = tmp_path / "student.nc"
    save_rollouts(ds, path)
    back = load_rollouts(path)
    xr.testing.assert_equal(back, ds)
    assert back.attrs["checkpoint_hash"] == ds.attrs["checkpoint_hash"]
    assert list(back["epoch"].values) == list(ds["epoch"].values)


def test_the_teacher_hand_is_the_recorded_demonstration(nets, ds):
    _, teacher = nets
    demos = record_demonstrations(teacher, tasks=TASKS, delays=[25], directions=np.repeat(PHIS, 2), noise=True, seed=3)
    d = demos["Figure8", 25]
    np.testing.assert_array_equal(ds["teacher_hand"].sel(task="Figure8").values.reshape(4, -1, 2), d.hand.numpy())


def test_bad_demonstrations_and_inputs_fail_clearly(nets):
    student, teacher = nets
    demos = record_demonstrations(teacher, tasks=TASKS, delays=[25], directions=PHIS)
    d = demos["FullReach", 25]
    for field, cut, msg in (("hand", lambda x: x[:, :-1], r"hand has shape \(2, 275, 2\), expected \(2, 276, 2\)"),
                            ("obs", lambda x: x[..., :17], r"obs has shape \(2, 275, 17\), expected \(2, 275, 18\)"),
                            ("excitation", lambda x: x[:1], r"excitation has shape \(1, 275, 6\)")):
        bad = dict(demos)
        broken = type(d)(**{**d.__dict__, field: cut(getattr(d, field))})
        bad["FullReach", 25] = broken
        with pytest.raises(ValueError, match=msg):
            student_rollouts_from_demonstrations(student, bad)
    with pytest.raises(ValueError, match="share one delay"):
        student_rollouts_from_demonstrations(student, {**demos, **record_demonstrations(
            teacher, tasks=["Figure8Inv"], delays=[50], directions=PHIS)})
    with pytest.raises(ValueError, match="other trials"):
        student_rollouts_from_demonstrations(student, {**demos, **record_demonstrations(
            teacher, tasks=["Figure8Inv"], delays=[25], directions=[0.0, 2.0])})
    with pytest.raises(ValueError, match="multiple of repeats"):
        student_rollouts_from_demonstrations(student, demos, repeats=3)
    with pytest.raises(ValueError, match="directions"):
        student_rollouts(student, teacher, TASKS, directions=[[0.0, 1.0]])
    with pytest.raises(ValueError, match="repeats"):
        student_rollouts(student, teacher, TASKS, directions=PHIS, repeats=0)
    with pytest.raises(ValueError, match="FullReach"):
        student_rollouts(student, teacher, ["HalfReach"], directions=PHIS)
    with pytest.raises(TypeError, match="teacher"):
        student_rollouts(student, student, TASKS, directions=PHIS)
    assert check_demonstrations(d) is d


def test_rollout_ranks_as_recorded_equal_training_s_adapter_ranks(nets, ds):
    """Two implementations, one definition: rollout_ranks(all steps, every adapter, centred) on the
    dataset equals adapter_ranks on the decoder's raw recorded core states."""
    from cabra_models.experiments.evaluate import adapter_ranks, rollout_ranks

    student, _ = nets
    lead = ("task", "condition", "repeat", "time", "unit")
    core = torch.as_tensor(ds["core"].transpose(*lead).values[:, :, :, 1:].reshape(8, -1, 16))  # steps 0..L-1
    ref = adapter_ranks(student, [{"core": core}], time_stride=10, n_boot=4, seed=1)
    got = rollout_ranks(student, ds, state="core", epoch=None, center=True, active_only=False, adapters="all",
                        time_stride=10, n_boot=4, seed=1)
    for key in ("core_mean", "core_se", "adapter_mean", "adapter_se", "union_mean", "union_se"):
        assert got[key] == pytest.approx(ref[key]), key
    assert got["adapters"] == list(range(10))


def test_rollout_ranks_active_only_use_each_adapter_where_it_acts(nets, ds):
    from cabra_models.experiments.evaluate import rollout_ranks

    student, _ = nets
    r = rollout_ranks(student, ds, n_boot=3)
    moving = ds["codes"].isel(time=(ds["epoch"] == "movement").values)
    used = sorted(set(moving.argmax("code").values.ravel().tolist()))  # the codes active in the movement
    assert r["adapters"] == used and r["epoch"] == "movement"
    # one adapter's perturbation lives in the span of its W_out: rank at most H, and at least 1
    assert all(1 <= v <= 16 for v in r["per_adapter"].values())
    assert r["union_full"] >= max(r["per_adapter"].values())  # the union holds every adapter's samples
    with pytest.raises(ValueError, match="epoch"):
        rollout_ranks(student, ds, epoch="nope")
    with pytest.raises(ValueError, match="variable"):
        rollout_ranks(student, ds.drop_vars("delta"))
