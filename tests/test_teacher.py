"""The teacher: fused closed loop equals the plain-torch reference, training, resume, checkpoints."""
from __future__ import annotations

import dataclasses
import json

import pytest
import torch

import cabra_models.training.teacher as train_module
from cabra_models.experiments.evaluate import evaluate_teacher
from cabra_models.networks.teacher import Teacher, TeacherConfig
from cabra_models.persistence.checkpoint import CheckpointError, load_checkpoint, load_shipped
from cabra_models.persistence.zoo import TEACHER_DIR, load_teacher
from cabra_models.plant.tasks import make_batch
from cabra_models.training.loop import NonFiniteLoss
from cabra_models.training.teacher import TeacherTrainConfig as TrainConfig
from cabra_models.training.teacher import parse_task_weights, train_teacher

TINY = TeacherConfig(n_hidden=12)


def _grads(model, fused, batch, dtype=torch.float64):
    out = model.rollout(batch, generator=torch.Generator().manual_seed(1), fused=fused)
    loss, parts = model.loss(out, batch.target)
    model.zero_grad()
    loss.backward()
    return out, loss.detach(), {k: p.grad.clone() for k, p in model.named_parameters()}


@pytest.mark.parametrize("task", ["Figure8", "HalfCircleClk"])
def test_fused_closed_loop_equals_the_torch_reference(task):
    torch.manual_seed(0)
    model = Teacher(TeacherConfig(n_hidden=24)).double()
    batch = make_batch(task, 3, movement_steps=100, delay_steps=25, seed=0)
    ref_out, ref_loss, ref = _grads(model, False, batch)
    out, loss, got = _grads(model, True, batch)
    torch.testing.assert_close(out.hand, ref_out.hand, rtol=0, atol=1e-12)
    torch.testing.assert_close(out.hidden, ref_out.hidden, rtol=0, atol=1e-12)
    torch.testing.assert_close(out.inputs, ref_out.inputs, rtol=0, atol=1e-12)
    torch.testing.assert_close(loss, ref_loss, rtol=1e-12, atol=0)
    for name in ref:
        scale = ref[name].abs().max()
        assert ((got[name] - ref[name]).abs().max() / scale) < 1e-10, name


def test_fused_closed_loop_differentiates_any_loss_on_its_outputs():
    # the teacher's loss reaches the rates through two statistics; a loss on the trajectories
    # themselves (hidden, excitation, hand alone) must still be differentiated exactly
    torch.manual_seed(1)
    model = Teacher(TeacherConfig(n_hidden=16)).double()
    batch = make_batch("Sinusoid", 2, movement_steps=60, delay_steps=20, seed=2)
    losses = {
        "hidden and excitation": lambda out: (out.hidden ** 2).mean() + out.excitation.sum() + out.hand.sum(),
        "hand only": lambda out: out.hand.abs().sum(),
        "rate statistics only": lambda out: out.hidden_mean + (out.hidden_sigmoid_mean ** 3).sum(),
    }
    for name, loss_of in losses.items():
        grads = {}
        for fused in (False, True):
            out = model.rollout(batch, generator=torch.Generator().manual_seed(4), fused=fused)
            model.zero_grad()
            loss_of(out).backward()
            grads[fused] = {k: p.grad.clone() for k, p in model.named_parameters()}
        for k, ref in grads[False].items():
            err = (grads[True][k] - ref).abs().max() / ref.abs().max().clamp_min(1e-300)
            assert err < 1e-10, (name, k, float(err))


def test_rollout_shapes_and_noise_reproducible():
    model = Teacher(TINY)
    batch = make_batch("FullReach", 4, movement_steps=100, delay_steps=50, seed=1)
    a = model.rollout(batch, generator=torch.Generator().manual_seed(7))
    b = model.rollout(batch, generator=torch.Generator().manual_seed(7))
    c = model.rollout(batch, noise=False)
    L = batch.n_steps
    assert a.hand.shape == (4, L + 1, 2) and a.hidden.shape == (4, L + 1, 12)
    assert a.excitation.shape == (4, L, 6) and a.inputs.shape == (4, L, 28)
    assert torch.equal(a.hand, b.hand) and not torch.equal(a.hand, c.hand)
    assert torch.equal(a.hidden[:, 0], torch.zeros(4, 12)), "h_0 = 0"


def test_a_few_training_steps_reduce_the_loss():
    torch.manual_seed(0)
    model = Teacher(TINY)
    batch = make_batch("HalfReach", 8, movement_steps=50, delay_steps=25, seed=0)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(15):
        loss, _ = model.loss(model.rollout(batch, noise=False), batch.target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0], losses


def _tiny_run(tmp_path, name, **kw):
    cfg = TrainConfig(iterations=6, batch_size=3, eval_every=0, checkpoint_every=2, seed=3, lr=3e-3)
    return train_teacher(tmp_path / name, TINY, cfg, progress=False, **kw)


def test_resume_equals_uninterrupted(tmp_path):
    whole = _tiny_run(tmp_path, "whole")
    _tiny_run(tmp_path, "split", stop_after=3)
    assert load_checkpoint(tmp_path / "split" / "checkpoint.pt", "teacher")["iteration"] == 3
    resumed = train_teacher(tmp_path / "split", resume=True, progress=False)
    for (k, a), (_, b) in zip(whole.state_dict().items(), resumed.state_dict().items()):
        assert torch.equal(a, b), f"{k} differs after resume"


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    _tiny_run(tmp_path, "run", stop_after=2)
    real_loss = Teacher.loss

    def poisoned(self, out, target):
        total, parts = real_loss(self, out, target)
        return total * float("nan"), parts

    monkeypatch.setattr(Teacher, "loss", poisoned)
    with pytest.raises(NonFiniteLoss, match="last good checkpoint"):
        train_teacher(tmp_path / "run", resume=True, progress=False)
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt", "teacher")["iteration"] == 2


def test_truncated_or_foreign_checkpoints_are_refused(tmp_path):
    _tiny_run(tmp_path, "run", stop_after=2)
    path = tmp_path / "run" / "checkpoint.pt"
    data = path.read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated or corrupted"):
        load_checkpoint(tmp_path / "cut.pt", "teacher")
    with pytest.raises(CheckpointError, match="expected 'student'"):
        load_checkpoint(path, "student")
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "nothing.pt", "teacher")


def test_shipped_files_with_a_bad_checksum_are_refused(tmp_path):
    from cabra_models.persistence.checkpoint import ship_model

    folder = ship_model(tmp_path / "t", kind="teacher", config=TINY, model=Teacher(TINY), history={"eval": []})
    load_shipped(folder, "teacher")
    weights = folder / "weights.safetensors"
    raw = bytearray(weights.read_bytes())
    raw[-1] ^= 0xFF
    weights.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="checksum"):
        load_shipped(folder, "teacher")


@pytest.mark.skipif(not (TEACHER_DIR / "manifest.json").exists(), reason="no shipped teacher yet")
def test_shipped_teacher_reproduces_its_shipped_evaluation():
    teacher = load_teacher()
    shipped = json.loads((TEACHER_DIR / "config.json").read_text())["evaluation"]
    tasks = ["HalfReach", "Figure8"]  # two tasks keep CI short; each task's delays are seeded on their own
    ours = evaluate_teacher(teacher, tasks=tasks)
    for task in tasks:
        for key in ("whole", "movement_hold"):
            assert ours[task][key] == pytest.approx(shipped[task][key], rel=1e-5), (task, key)


def test_task_weights_parse_and_reject_bad_input():
    assert parse_task_weights("Figure8=1, Figure8Inv=0.5") == {"Figure8": 1.0, "Figure8Inv": 0.5}
    assert parse_task_weights("uniform") == {}
    with pytest.raises(ValueError, match="TASK=WEIGHT"):
        parse_task_weights("Figure8")
    with pytest.raises(ValueError, match="unknown task"):
        TrainConfig(task_weights={"Figure9": 1.0})
    with pytest.raises(ValueError, match="positive sum"):
        TrainConfig(task_weights={"Figure8": 0.0})
    with pytest.raises(ValueError, match="give one"):
        TrainConfig(task_weights={"Figure8": 1.0}, curriculum=0.5)


def test_task_weights_draw_only_the_weighted_tasks(tmp_path, monkeypatch):
    drawn = []
    real = train_module.sample_training_batch

    def recording(*args, **kw):
        batch = real(*args, **kw)
        drawn.append(batch.task)
        return batch

    monkeypatch.setattr(train_module, "sample_training_batch", recording)
    cfg = TrainConfig(iterations=8, batch_size=3, eval_every=0, seed=3, lr=3e-3, task_weights={"Figure8": 1.0, "Sinusoid": 1.0})
    train_teacher(tmp_path / "run", TINY, cfg, progress=False)
    assert set(drawn) == {"Figure8", "Sinusoid"}, drawn


def test_tasks_per_step_adds_the_gradients_of_several_batches(tmp_path):
    cfg = TrainConfig(iterations=4, batch_size=3, eval_every=0, seed=3, lr=3e-3, tasks_per_step=2)
    whole = train_teacher(tmp_path / "whole", TINY, cfg, progress=False)
    train_teacher(tmp_path / "split", TINY, cfg, progress=False, stop_after=2)
    resumed = train_teacher(tmp_path / "split", resume=True, progress=False)
    one = train_teacher(tmp_path / "one", TINY, dataclasses.replace(cfg, tasks_per_step=1), progress=False)
    assert all(torch.equal(a, b) for a, b in zip(whole.parameters(), resumed.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(whole.parameters(), one.parameters()))


def test_noisy_rollout_follows_the_documented_equations():
    """x_{t+1} = x_t + a (-x_t + W_rec h_t + b + n_h) + a W_in (u_t + n_u), written out step by step
    with the noise drawn in the rollout's order (inputs, then state)."""
    torch.manual_seed(0)
    model = Teacher(TINY).double()
    batch = make_batch("Figure8", 2, movement_steps=100, delay_steps=25, seed=0)
    out = model.rollout(batch, generator=torch.Generator().manual_seed(5))
    cfg, arm, a = model.config, model.arm, model.config.alpha
    u_task = batch.inputs_as_read.double()
    B, L, _ = u_task.shape
    gen = torch.Generator().manual_seed(5)
    n_u = torch.randn(B, L, cfg.n_inputs, generator=gen).double() * cfg.noise_input
    n_h = torch.randn(B, L, cfg.n_hidden, generator=gen).double() * cfg.noise_state
    x = torch.zeros(B, cfg.n_hidden, dtype=torch.float64)
    h, state = torch.zeros_like(x), arm.reset(batch_size=B, dtype=torch.float64)
    with torch.no_grad():
        for t in range(L):
            u = torch.cat([u_task[:, t], arm.observe(state)], -1)
            x = x + a * (-x + h @ model.W_rec.T + model.b + n_h[:, t]) + a * (u + n_u[:, t]) @ model.W_in.T
            h = torch.nn.functional.softplus(x)
            state = arm.step(state, torch.sigmoid(model.readout(h)))
            torch.testing.assert_close(out.hidden[:, t + 1], h, rtol=1e-9, atol=1e-9)


def test_long_resume_equals_uninterrupted_bit_for_bit(tmp_path):
    """50 iterations in one go against 17 + 33 with a resume: weights, Adam state and history equal."""
    cfg = TrainConfig(iterations=50, warm_iterations=20, batch_size=2, eval_every=0, checkpoint_every=10,
                      log_every=10, seed=4, lr=3e-3)
    tiny = TeacherConfig(n_hidden=8)
    train_teacher(tmp_path / "a", tiny, cfg, progress=False)
    train_teacher(tmp_path / "b", tiny, cfg, progress=False, stop_after=17)
    train_teacher(tmp_path / "b", resume=True, progress=False)
    pa, pb = (load_checkpoint(tmp_path / r / "checkpoint.pt", "teacher") for r in "ab")
    for k in pa["model"]:
        assert torch.equal(pa["model"][k], pb["model"][k]), k
    for a, b in zip(pa["optimizer"]["state"].values(), pb["optimizer"]["state"].values()):
        assert torch.equal(a["exp_avg"], b["exp_avg"]) and torch.equal(a["exp_avg_sq"], b["exp_avg_sq"])
    strip = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in rows]  # noqa: E731
    assert strip(pa["history"]["train"]) == strip(pb["history"]["train"]) and len(pa["history"]["train"]) == 5


def test_cli_refuses_unknown_flags_and_bad_schedules(tmp_path, capsys):
    from cabra_models.cli import main

    with pytest.raises(SystemExit):
        main(["-q", "train-teacher", "--out", str(tmp_path), "--model-diayn", "0"])
    assert "unrecognized arguments" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["-q", "train-teacher", "--out", str(tmp_path), "--task-weights", "Figure8=1", "--curriculum", "0.5"])
    assert "give one" in capsys.readouterr().err


def test_teacher_training_leaves_the_global_generator_alone(tmp_path):
    torch.manual_seed(7)
    before = torch.random.get_rng_state()
    cfg = TrainConfig(iterations=1, warm_iterations=0, batch_size=2, eval_every=0, log_every=1)
    train_teacher(tmp_path / "run", TeacherConfig(n_hidden=8), cfg, progress=False)
    assert torch.equal(torch.random.get_rng_state(), before)


def test_cli_ship_writes_into_a_model_folder_only_when_it_is_named(tmp_path, capsys):
    from cabra_models.cli import main

    for command in ("ship-teacher", "ship-student"):
        with pytest.raises(SystemExit):
            main(["-q", command, str(tmp_path / "best.pt")])
        assert "the following arguments are required: --dest" in capsys.readouterr().err
