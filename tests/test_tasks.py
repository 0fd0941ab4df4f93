"""The task suite: geometry of the paths, input time courses, sampling, and input checks."""
import math

import numpy as np
import pytest
import torch

from cabra_models.plant import tasks
from cabra_models.plant.arm import START_POSTURE, fingertip

PHI = tasks.direction_grid("test")  # 32 directions
X0 = fingertip(np.asarray(START_POSTURE))
HALF = [t.name for t in tasks.TASKS if not t.full]
LEFT = {"HalfCircleClk", "FullCircleClk", "Sinusoid", "Figure8"}
RIGHT = {"HalfCircleCClk", "FullCircleCClk", "SinusoidInv", "Figure8Inv"}


def batch(name, T, D=50, phi=PHI, dtype=torch.float64):
    return tasks.make_batch(name, movement_steps=T, delay_steps=D, directions=phi, dtype=dtype)


def unit(phi):
    return np.stack([np.cos(phi), np.sin(phi)], -1)


def frame(b):
    """Path in each trial's reach frame: (along, side) of x - x0, side positive to the left."""
    rel = b.path.numpy() - X0
    u = unit(b.direction.numpy())[:, None]
    along = (rel * u).sum(-1)
    side = u[..., 0] * rel[..., 1] - u[..., 1] * rel[..., 0]
    return along, side


# ---- the table ------------------------------------------------------------------------------
def test_table_rules_and_names():
    assert tasks.TASK_NAMES == ("HalfReach", "HalfCircleClk", "HalfCircleCClk", "Sinusoid",
                                "SinusoidInv", "FullReach", "FullCircleClk", "FullCircleCClk",
                                "Figure8", "Figure8Inv")
    assert [t.rule for t in tasks.TASKS] == list(range(10))
    assert tasks.FULL_TASKS == tasks.TASK_NAMES[5:]
    assert tasks.get_task("FullReach").movement_steps("train") == (100, 140, 180, 220, 260)
    assert tasks.get_task("HalfReach").movement_steps("test") == tuple(range(50, 150, 10))
    assert tasks.get_task("Figure8").movement_steps("test") == tuple(range(100, 300, 20))
    np.testing.assert_allclose(X0, [-0.244, 0.299], atol=1e-3)
    np.testing.assert_array_equal(
        tasks.direction_grid("train"), np.linspace(0, 2 * np.pi, 17, dtype=np.float32)[:-1])


# ---- geometry -------------------------------------------------------------------------------
@pytest.mark.parametrize("name", tasks.TASK_NAMES)
def test_endpoints(name):
    T = 90 if name in HALF else 180
    p = batch(name, T).path.numpy()
    np.testing.assert_allclose(p[:, 0], np.broadcast_to(X0, (32, 2)), atol=1e-12)
    end = X0 + 0.25 * unit(PHI) if name in HALF else np.broadcast_to(X0, (32, 2))
    np.testing.assert_allclose(p[:, -1], end, atol=1e-12)


@pytest.mark.parametrize("name, T", [("HalfCircleClk", 70), ("HalfCircleCClk", 130),
                                     ("FullCircleClk", 100), ("FullCircleCClk", 260)])
def test_circle_radius(name, T):
    p = batch(name, T).path.numpy()
    centre = X0 + 0.125 * unit(PHI)[:, None]
    np.testing.assert_allclose(np.linalg.norm(p - centre, axis=-1), 0.125, atol=1e-12)


@pytest.mark.parametrize("name", tasks.TASK_NAMES)
def test_bulge_side(name):
    b = batch(name, 90 if name in HALF else 180)
    _, side = frame(b)
    quarter = side[:, b.movement_steps // 8 if b.full else b.movement_steps // 4]
    if name in LEFT:
        assert (quarter > 0.05).all()
    elif name in RIGHT:
        assert (quarter < -0.05).all()
    else:
        np.testing.assert_allclose(side, 0, atol=1e-12)


@pytest.mark.parametrize("name", ["Figure8", "Figure8Inv"])
def test_figure8_crosses_reach_line_at_middle_of_each_half(name):
    b = batch(name, 102)  # 51 samples per half: sample 25 is s = 1/2
    along, side = frame(b)
    for i in (25, 51 + 25):
        np.testing.assert_allclose(side[:, i], 0, atol=1e-12)
        np.testing.assert_allclose(along[:, i], 0.125, atol=1e-12)
    # and nowhere else inside a half (the sign changes only at the middle)
    for half in (side[:, 1:50], side[:, 52:101]):
        flips = np.diff(np.sign(np.round(half, 12)), axis=1) != 0
        assert flips.sum(1).tolist() == [2] * 32  # into zero at 25, out of it after
    # the return half mirrors the outward half across the reach line: the two loops of an 8,
    # not a retrace (return sample i and outward sample 50 - i lie at the same reach distance)
    np.testing.assert_allclose(along[:, 51:], along[:, 50::-1], atol=1e-12)
    np.testing.assert_allclose(side[:, 51:], -side[:, 50::-1], atol=1e-12)
    assert (np.abs(side[:, 51 + 12]) > 0.1).all()


@pytest.mark.parametrize("name", tasks.FULL_TASKS)
def test_turn_point_repeated_only_for_reach_and_figure8(name):
    for T in (100, 200):
        p = batch(name, T).path.numpy()
        gap = np.linalg.norm(p[:, T // 2] - p[:, T // 2 - 1], axis=-1)
        if name in ("FullReach", "Figure8", "Figure8Inv"):
            np.testing.assert_allclose(gap, 0, atol=1e-12)
            np.testing.assert_allclose(p[:, T // 2], X0 + 0.25 * unit(PHI), atol=1e-12)
        else:
            assert (gap > 1e-3).all()


# ---- time courses ---------------------------------------------------------------------------
@pytest.mark.parametrize("name, T, D", [("HalfReach", 50, 25), ("Sinusoid", 130, 75),
                                        ("FullCircleClk", 100, 50), ("Figure8Inv", 260, 25)])
def test_input_time_courses(name, T, D):
    b = batch(name, T, D)
    x, spec = b.task_inputs.numpy(), tasks.get_task(name)
    L = 50 + D + T
    assert x.shape == (32, L, 14) and b.target.shape == (32, L + 1, 2)
    onehot = np.zeros(10)
    onehot[spec.rule] = 1
    np.testing.assert_array_equal(x[:, :, :10], np.broadcast_to(onehot, (32, L, 10)))
    speed = 1 - T / (300 if spec.full else 150)
    assert (x[:, :25, 10] == 0).all() and np.allclose(x[:, 25:, 10], speed)
    assert b.speed == pytest.approx(speed)
    assert (x[:, : 25 + D, 11] == 0).all() and (x[:, 25 + D :, 11] == 1).all()
    visual = b.path.numpy()[:, T // 2 if spec.full else -1]
    assert (x[:, :25, 12:] == 0).all()
    np.testing.assert_array_equal(x[:, 25:, 12:], np.broadcast_to(visual[:, None], (32, L - 25, 2)))
    assert b.epoch_bounds == {"stable": (0, 25), "delay": (25, 25 + D),
                              "movement": (25 + D, 25 + D + T), "hold": (25 + D + T, L)}
    # the network reads the reset observation twice, then lags by one step
    np.testing.assert_array_equal(b.inputs_as_read[:, 0], b.task_inputs[:, 0])
    np.testing.assert_array_equal(b.inputs_as_read[:, 26 + D], b.task_inputs[:, 25 + D])


@pytest.mark.parametrize("name", ["FullCircleClk", "FullCircleCClk"])
def test_full_circle_visual_target_is_the_turn_point(name):
    b = batch(name, 100)
    vis = b.task_inputs.numpy()[:, 30, 12:]
    off = np.linalg.norm(vis - (X0 + 0.25 * unit(PHI)), axis=-1)
    np.testing.assert_allclose(off, 0.25 * math.sin(math.pi / 198), rtol=1e-9)  # chord of pi/99
    assert off[0] == pytest.approx(3.97e-3, abs=5e-6)
    _, side = frame(b)
    sign = -1 if name == "FullCircleClk" else 1  # angle -+ pi/(T-1): just past the target
    assert (sign * side[:, 50] > 0).all()


@pytest.mark.parametrize("name, T, D", [("HalfCircleCClk", 110, 25), ("FullReach", 140, 75)])
def test_loss_target(name, T, D):
    b = batch(name, T, D)
    tg, p, go = b.target.numpy(), b.path.numpy(), 25 + D
    np.testing.assert_array_equal(tg[:, : go + 1], np.broadcast_to(p[:, :1], (32, go + 1, 2)))
    np.testing.assert_allclose(tg[:, 0], np.broadcast_to(X0, (32, 2)), atol=1e-12)
    np.testing.assert_array_equal(tg[:, go + 1 : go + 1 + T], p)
    np.testing.assert_array_equal(tg[:, go + 1 + T :], np.broadcast_to(p[:, -1:], (32, 25, 2)))


# ---- batches, samplers, dtypes, seeds -------------------------------------------------------
def test_dtypes_and_fields():
    b = tasks.make_batch("Sinusoid", 5, movement_steps=70, delay_steps=25, seed=3)
    assert all(t.dtype == torch.float32 for t in (b.task_inputs, b.target, b.path, b.direction))
    assert b.rule.dtype == torch.int64 and (b.rule == 3).all() and b.midpoint is None
    assert batch("Sinusoid", 70).target.dtype == torch.float64
    assert np.isin(b.direction.numpy(), tasks.direction_grid("train").astype(np.float32)).all()


def test_training_sampler_is_seeded_and_draws_from_the_training_set():
    draws = [tasks.sample_training_batch(s) for s in range(40)]
    again = tasks.sample_training_batch(7)
    assert torch.equal(again.target, draws[7].target) and again.task == draws[7].task
    assert len({(b.task, b.movement_steps, b.delay_steps) for b in draws}) > 20
    rng = np.random.default_rng(0)
    stream = [tasks.sample_training_batch(rng, batch_size=8) for _ in range(3)]
    assert not torch.equal(stream[0].direction, stream[1].direction)
    grid = tasks.direction_grid("train").astype(np.float32)
    for b in draws:
        assert b.movement_steps in tasks.get_task(b.task).movement_steps("train")
        assert b.delay_steps in tasks.DELAYS and b.task_inputs.shape[0] == 32
        assert np.isin(b.direction.numpy(), grid).all()


def test_eval_batches_cover_the_test_conditions():
    out = list(tasks.eval_batches(seed=0))
    assert len(out) == 100
    assert {(b.task, b.movement_steps) for b in out} == {
        (t.name, T) for t in tasks.TASKS for T in t.movement_steps("test")}
    assert all(b.task_inputs.shape[0] == 32 and b.delay_steps in tasks.DELAYS for b in out)
    assert [b.delay_steps for b in out] == [b.delay_steps for b in tasks.eval_batches(seed=0)]


@pytest.mark.parametrize("name", tasks.FULL_TASKS)
def test_compound_trials(name):
    b = tasks.compound_batch(name, 32, delay_steps=50, seed=0)
    assert b.movement_steps == 200 and b.path.shape == (32, 200, 2) and b.midpoint == 175
    along, _ = frame(b)
    if name != "FullCircleClk" and name != "FullCircleCClk":
        np.testing.assert_allclose(along[:, 99:101], 0.25, atol=1e-12)  # out 100, back 100
    assert b.speed == pytest.approx(1 / 3)
    c = tasks.compound_batch(name, 32, seed=5)
    assert torch.equal(c.target, tasks.compound_batch(name, 32, seed=5).target)


# ---- out-of-distribution targets ------------------------------------------------------------
@pytest.mark.parametrize("name", ["two_petal", "butterfly"])
def test_ood_targets_are_continuous_and_join_at_home_and_target(name):
    p = tasks.ood_path(name)
    assert p.shape == (200, 2)
    target = np.array([0.25, 0.0])
    for i, where in [(0, 0), (49, target), (50, target), (99, 0), (100, 0), (149, target),
                     (150, target), (199, 0)]:
        np.testing.assert_allclose(p[i], where, atol=1e-12)
    assert np.linalg.norm(np.diff(p, axis=0), axis=-1).max() < 0.02  # no jumps


def test_ood_segments_are_the_half_task_pieces():
    piece = lambda name, T: batch(name, T, phi=[0.0]).path.numpy()[0] - X0  # noqa: E731
    petal, fly = tasks.ood_path("two_petal"), tasks.ood_path("butterfly")
    np.testing.assert_allclose(petal[:50], piece("HalfReach", 50), atol=1e-12)
    np.testing.assert_allclose(petal[50:100], piece("HalfCircleCClk", 50)[::-1], atol=1e-12)
    np.testing.assert_allclose(petal[100:150], piece("HalfCircleClk", 50), atol=1e-12)
    np.testing.assert_allclose(petal[150:], piece("HalfReach", 50)[::-1], atol=1e-12)
    np.testing.assert_allclose(fly[:50], piece("Figure8", 100)[:50], atol=1e-12)
    np.testing.assert_allclose(fly[50:100], petal[50:100], atol=1e-12)
    np.testing.assert_allclose(fly[100:150], piece("Figure8Inv", 100)[:50], atol=1e-12)
    np.testing.assert_allclose(fly[150:], piece("HalfCircleClk", 50)[::-1], atol=1e-12)
    # petals on either side of the reach line, each a half circle of radius 0.125
    assert petal[50:100, 1].max() < 1e-12 and petal[50:100, 1].min() < -0.12
    assert petal[100:150, 1].min() > -1e-12 and petal[100:150, 1].max() > 0.12


def test_ood_batch_inputs():
    b = tasks.ood_batch("two_petal", [math.pi / 2, 1.0], delay_steps=25, dtype=torch.float64)
    x = b.task_inputs.numpy()
    assert b.target.shape == (2, 276, 2) and (b.rule == -1).all() and (x[..., :10] == 0).all()
    np.testing.assert_allclose(x[:, 40, 12:], X0 + 0.25 * unit(np.array([math.pi / 2, 1.0])))
    np.testing.assert_allclose(b.path.numpy()[0] - X0, tasks.ood_path("two_petal")[:, ::-1]
                               * [-1, 1], atol=1e-12)  # rotation by +90 deg
    assert b.midpoint == 150 and (x[:, 50:, 11] == 1).all() and (x[:, :50, 11] == 0).all()


# ---- bad input ------------------------------------------------------------------------------
@pytest.mark.parametrize("call, error, words", [
    (lambda: tasks.get_task("Reach"), KeyError, ["'Reach'", "HalfReach", "Figure8Inv"]),
    (lambda: batch("HalfReach", 0), ValueError, ["movement_steps", "got 0"]),
    (lambda: batch("HalfReach", -5), ValueError, ["movement_steps", "got -5"]),
    (lambda: batch("HalfReach", 150), ValueError, ["[2, 149]", "got 150"]),
    (lambda: batch("Figure8", 101), ValueError, ["even", "got 101"]),
    (lambda: batch("Figure8", 90.0), TypeError, ["integer", "90.0"]),
    (lambda: batch("HalfReach", 50, D=0), ValueError, ["delay_steps", "got 0"]),
    (lambda: batch("HalfReach", 50, phi=[0.0, 90.0]), ValueError, ["[0, 2 pi)", "90.0"]),
    (lambda: batch("HalfReach", 50, phi=[math.nan]), ValueError, ["[0, 2 pi)", "nan"]),
    (lambda: batch("HalfReach", 50, phi=np.zeros((2, 2))), ValueError, ["1-D", "(2, 2)"]),
    (lambda: tasks.make_batch("HalfReach", 3, movement_steps=50, delay_steps=25,
                              directions=[0.0]), ValueError, ["batch_size 3", "1 directions"]),
    (lambda: tasks.make_batch("HalfReach", movement_steps=50, delay_steps=25), TypeError,
     ["batch_size", "NoneType"]),
    (lambda: batch("HalfReach", 50, dtype=torch.int32), TypeError, ["floating", "int32"]),
    (lambda: tasks.sample_training_batch(0, split="val"), ValueError, ["'train' or 'test'",
                                                                      "'val'"]),
    (lambda: tasks.compound_batch("HalfReach"), ValueError, ["FullReach", "'HalfReach'"]),
    (lambda: tasks.ood_path("petal"), KeyError, ["two_petal", "butterfly", "'petal'"]),
])
def test_bad_input_names_expected_and_got(call, error, words):
    with pytest.raises(error) as info:
        call()
    for word in words:
        assert word in str(info.value)


def test_task_weights_steer_the_training_mix_and_are_checked():
    from cabra_models.plant.tasks import TASKS, sample_training_batch

    w = [0.0] * len(TASKS)
    w[8] = 1.0
    rng = np.random.default_rng(0)
    assert {sample_training_batch(rng, 2, task_weights=w).task for _ in range(5)} == {TASKS[8].name}
    with pytest.raises(ValueError, match="non-negative"):
        sample_training_batch(0, 2, task_weights=[1.0] * 3)
