"""Compositional transfer (cabra_models.experiments.transfer) on tiny networks: the soft-weighted student decoder
against plain autograd, what each network reads, frozen networks, the hard forward, batched seeds
against separate runs, determinism, the dataset, and Figures 6, S1 and S4 from stand-in data."""
from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from cabra_models.experiments import transfer as tr
from cabra_models.experiments.rollout import record_demonstrations
from cabra_models.networks.student import Student, StudentConfig
from cabra_models.networks.teacher import Teacher, TeacherConfig, hand_l1
from cabra_models.persistence.checkpoint import weights_hash
from cabra_models.plant.tasks import CUE_SLICE, make_batch, ood_batch
from cabra_models.runtime import seeded


def _teacher(seed=0):
    with seeded(seed):
        return Teacher(TeacherConfig(n_hidden=8))


def _student(seed=0, **kw):
    with seeded(seed):
        return Student(StudentConfig(n_hidden=16, n_codes=4, **kw))


def _state(net):
    return {k: v.clone() for k, v in net.state_dict().items()}


# ------------------------------------------------------------------ the student's weighted decoder

@pytest.mark.parametrize("form", ["perturb", "accumulate"])
@pytest.mark.parametrize("kind", ["soft", "one-hot"])
def test_fused_weighted_decoder_equals_plain_autograd(form, kind):
    """decode_weights through the fused kernel (every code a slot) against the plain loop, float64:
    values and the gradient with respect to the per-step weights, to 1e-9."""
    student = _student(residual_form=form).double()
    g = torch.Generator().manual_seed(1)
    B, L, K = 3, 45, 4
    cues = torch.rand(B, L, 4, generator=g, dtype=torch.float64)
    logits = torch.randn(B, L, K, generator=g, dtype=torch.float64)
    w = torch.softmax(logits, -1) if kind == "soft" else torch.nn.functional.one_hot(logits.argmax(-1), K).double()
    outs, grads = [], []
    for fused in (True, False):
        wi = w.clone().requires_grad_()
        with tr.frozen(student):
            out = student.decode_weights(cues, wi, fused=fused, record_core=True)
        loss = (out.hand - 0.3).abs().sum() + out.excitation.square().sum() + out.hidden.abs().mean()
        grads.append(torch.autograd.grad(loss, wi)[0])
        outs.append(out)
    fused, plain = outs
    for name in ("hand", "hidden", "excitation", "core"):
        a, b = getattr(fused, name), getattr(plain, name)
        assert (a - b).abs().max() <= 1e-9 * b.abs().max(), name
    scale = grads[1].abs().max()
    assert scale > 0 and (grads[1] != 0).all()  # every code at every step has a gradient
    assert (grads[0] - grads[1]).abs().max() <= 1e-9 * scale


def test_weighted_decoder_with_segment_weights_is_the_trained_decoder():
    """The mixing weights of a code pair and boundary, given as per-step weights, give decode()'s rollout."""
    student = _student().double()
    B, L = 2, 40
    cues = torch.rand(B, L, 4, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    z = torch.zeros(B, 2, 4, dtype=torch.float64)
    z[:, 0, 1], z[:, 1, 3] = 1, 1
    sigma = (torch.arange(L) >= 23).double().expand(B, L)
    with torch.no_grad():
        ref = student.decode(cues, z, sigma)
        got = student.decode_weights(cues, student.mixing_weights(z, sigma))
    assert (got.hand - ref.hand).abs().max() <= 1e-12


def test_decode_weights_checks_its_inputs():
    student = _student()
    with pytest.raises(ValueError, match="w: expected shape"):
        student.decode_weights(torch.zeros(2, 10, 4), torch.zeros(2, 10, 3))
    with pytest.raises(ValueError, match="has none"):
        _student(use_adapters=False, detach_recurrence=False).decode_weights(torch.zeros(2, 10, 4),
                                                                             torch.zeros(2, 10, 4))


# ------------------------------------------------------------------ what the networks read

def test_teacher_reads_the_policy_in_place_of_its_rule():
    """A one-hot policy on FullReach's rule is FullReach with a 200-step movement: the transfer trial
    carries the full-task cues (speed, go cue, visual target at the reach target), lagged as read."""
    teacher = _teacher()
    ood = ood_batch("two_petal", [0.0])
    full = make_batch("FullReach", movement_steps=200, delay_steps=50, directions=[0.0])
    w = torch.zeros(1, ood.n_steps, 10)
    w[..., 5] = 1.0
    with torch.no_grad():
        got = tr.interface_rollout(teacher, ood, w)
        ref = teacher.rollout(full, noise=False).hand
        other = tr.interface_rollout(teacher, ood, torch.roll(w, 1, -1))
    assert torch.equal(got, ref)
    assert (other - ref).abs().max() > 1e-4  # the policy does reach the network


def test_student_reads_the_cues_of_its_demonstrations():
    """The student's transfer cues are those record_demonstrations gives it (lagged as the teacher read)."""
    demos = record_demonstrations(_teacher(), tasks=["FullReach"], delays=[50], directions=[0.0])
    ood = ood_batch("butterfly", [0.0])
    torch.testing.assert_close(ood.inputs_as_read[..., CUE_SLICE], demos["FullReach", 50].cues, rtol=0, atol=0)
    assert not torch.equal(ood.task_inputs[..., CUE_SLICE], demos["FullReach", 50].cues)  # the lag matters


# ------------------------------------------------------------------ the optimisation

@pytest.mark.parametrize("make", [_teacher, _student], ids=["teacher", "student"])
def test_gradients_reach_only_the_policy_and_the_network_is_unchanged(make):
    net = make()
    before = _state(net)
    flags = [p.requires_grad for p in net.parameters()]
    batch = ood_batch("two_petal", [0.0])
    w = torch.full((1, batch.n_steps, tr.n_interfaces(net)), 0.25, requires_grad=True)
    with tr.frozen(net):
        tr.interface_rollout(net, batch, w).sum().backward()
    assert w.grad is not None and w.grad.abs().max() > 0
    assert all(p.grad is None for p in net.parameters())
    run = tr.optimise_policy(net, "two_petal", seeds=[0], config=tr.TransferConfig(steps=3), progress=False)
    assert np.isfinite(run.loss).all() and run.loss[0, -1] != run.loss[0, 0]  # the policy moved
    assert all(p.grad is None for p in net.parameters())
    assert [p.requires_grad for p in net.parameters()] == flags
    after = net.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_hard_forward_is_one_hot_with_the_softmax_gradient():
    theta = torch.randn(4, 7, 10, generator=torch.Generator().manual_seed(0), requires_grad=True)
    w = tr.policy_weights(theta, 0.5, "hard")
    assert torch.equal(w, torch.nn.functional.one_hot(theta.argmax(-1), 10).float())
    probe = torch.randn(4, 7, 10, generator=torch.Generator().manual_seed(1))
    g_hard = torch.autograd.grad((w * probe).sum(), theta)[0]
    g_soft = torch.autograd.grad((tr.policy_weights(theta, 0.5, "soft") * probe).sum(), theta)[0]
    torch.testing.assert_close(g_hard, g_soft, rtol=0, atol=0)
    run = tr.optimise_policy(_student(), "two_petal", variant="hard", seeds=[0, 1],
                             config=tr.TransferConfig(steps=2), progress=False)
    assert set(np.unique(run.weights)) == {0.0, 1.0} and (run.weights.sum(-1) == 1).all()


@pytest.mark.parametrize("make", [_teacher, _student], ids=["teacher", "student"])
@pytest.mark.parametrize("variant", ["soft", "hard"])
def test_seeds_as_one_batch_are_the_separate_runs(make, variant):
    """Summed per-seed losses and elementwise Adam: each row of the batch is the run of its seed alone.
    (A mean over seeds would scale each gradient by 1/S, which Adam's epsilon turns into differences
    of about 1e-6 here, far above the tolerance.)"""
    net = make().double()
    cfg = tr.TransferConfig(steps=4, dtype="float64", lr=0.5, init_std=1.0)
    together = tr.optimise_policy(net, "butterfly", variant=variant, seeds=[3, 0, 7], config=cfg, progress=False)
    for row, seed in enumerate([3, 0, 7]):
        alone = tr.optimise_policy(net, "butterfly", variant=variant, seeds=[seed], config=cfg, progress=False)
        np.testing.assert_allclose(together.loss[row], alone.loss[0], rtol=1e-10, atol=0)
        np.testing.assert_allclose(together.weights[row], alone.weights[0], rtol=0, atol=1e-10)
    assert not np.allclose(together.loss[0], together.loss[1])  # the seeds differ


def test_same_seed_same_result():
    net = _student()
    cfg = tr.TransferConfig(steps=3)
    a = tr.optimise_policy(net, "two_petal", seeds=[5], config=cfg, progress=False)
    b = tr.optimise_policy(net, "two_petal", seeds=[5], config=cfg, progress=False)
    c = tr.optimise_policy(net, "two_petal", seeds=[6], config=cfg, progress=False)
    assert np.array_equal(a.loss, b.loss) and np.array_equal(a.weights, b.weights)
    assert not np.array_equal(a.loss, c.loss)


def test_policy_span_and_phase_mask_options():
    batch = ood_batch("two_petal", [0.0])
    go, T = batch.go_step, batch.movement_steps
    run = tr.optimise_policy(_student(), "two_petal", seeds=[0],
                             config=tr.TransferConfig(steps=2, policy_span="movement", student_phase_mask=True),
                             progress=False)
    w = run.weights[0]  # (L, K)
    assert np.array_equal(w[:go], np.repeat(w[go:go + 1], go, 0))  # held before the movement
    assert np.array_equal(w[go + T:], np.repeat(w[go + T - 1:go + T], w.shape[0] - go - T, 0))
    ext = np.r_[go:go + 50, go + 100:go + 150]
    ret = np.r_[go + 50:go + 100, go + 150:go + 200]
    assert (w[ext][:, 2:] == 0).all() and (w[ret][:, :2] == 0).all()
    assert (w[ext][:, :2] > 0).all() and (w[ret][:, 2:] > 0).all()


def test_smoothing_is_median_then_gaussian():
    from scipy.ndimage import gaussian_filter1d, median_filter

    x = np.random.default_rng(0).normal(size=(2, 120)).cumsum(-1)
    x[:, 40] += 50.0  # one straight-through spike
    got = tr.smooth_curve(x)
    ref = np.stack([gaussian_filter1d(median_filter(r, 25, mode="nearest"), 8, mode="nearest") for r in x])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    assert got[:, 40].max() < x[:, 40].min() - 40  # the spike is gone


# ------------------------------------------------------------------ the dataset and the figures

@pytest.fixture(scope="module")
def standin(tmp_path_factory):
    """A tiny stand-in for the shipped dataset: tiny networks, 6 steps per target, 2 seeds."""
    nets = {"teacher": _teacher(), "student": _student()}
    ds = tr.run_transfer(nets, seeds=[0, 1], config=tr.TransferConfig(steps=6), progress=False)
    path = tr.save_transfer(ds, tmp_path_factory.mktemp("transfer") / "transfer.nc")
    return path, ds, nets


def test_dataset_is_labelled_with_provenance(standin):
    import json

    path, ds, nets = standin
    back = tr.load_transfer(path)
    assert back["loss"].dims == ("network", "target", "variant", "seed", "step")
    assert back.sizes["seed"] == 2 and list(back.network.values) == ["teacher", "student"]
    np.testing.assert_array_equal(back["loss"].values, ds["loss"].values)
    assert back.attrs["weights_hash_teacher"] == weights_hash(nets["teacher"])
    assert back.attrs["weights_hash_student"] == weights_hash(nets["student"])
    assert json.loads(back.attrs["settings"])["tau"] == 0.5
    # the student has 4 codes here: its weights past them are NaN, the teacher's rows sum to 1
    w = back["weights"]
    assert np.isnan(w.sel(network="student", interface=slice(4, None))).all()
    np.testing.assert_allclose(w.sel(network="teacher").sum("interface"), 1, atol=1e-5)
    table = tr.summarise(back)
    row = table["two_petal", "soft"]["final"]
    assert row["ratio"] == pytest.approx(row["teacher"][0] / row["student"][0])
    with pytest.raises(FileNotFoundError, match="python -m cabra_models transfer"):
        tr.load_transfer(path.parent / "missing.nc")


def test_the_command_writes_and_prints(standin, tmp_path, capsys, monkeypatch):
    from cabra_models import cli

    _, _, nets = standin
    monkeypatch.setattr("cabra_models.cli.transfer.teacher_from", lambda path: nets["teacher"])
    monkeypatch.setattr("cabra_models.persistence.zoo.load_student", lambda: nets["student"])
    out = tmp_path / "t.nc"
    assert cli.main(["-q", "transfer", "--out", str(out), "--steps", "2", "--seeds", "2",
                     "--targets", "two_petal", "--variants", "hard"]) == 0
    text = capsys.readouterr().out
    assert "teacher/student" in text and "last50" in text and "seconds per optimisation step" in text
    ds = tr.load_transfer(out)
    assert ds.attrs["command"].endswith("--variants hard") and ds.sizes["step"] == 3


@pytest.mark.parametrize("module", ["fig6_transfer", "figS1_butterfly", "figS4_hard_transfer"])
def test_figures_render_from_standin_data(standin, tmp_path, module):
    import importlib

    from figures.numbers import load_paper_numbers

    mod = importlib.import_module(f"figures.{module}")
    path = standin[0]
    start = time.perf_counter()
    data = mod.prepare(cache_dir=tmp_path, path=path)
    fig = mod.draw(data)
    nums = mod.numbers(data)
    assert time.perf_counter() - start < 20
    assert len(fig.axes) >= 6
    assert {t.get_text() for ax in fig.axes for t in ax.texts} >= {"A", "B", "C", "D"}
    paper = {p["id"] for p in load_paper_numbers()}
    ids = [n.paper_id for n in nums if n.paper_id is not None]
    assert ids and set(ids) <= paper
    assert all(np.isfinite(n.value) for n in nums)
    again = mod.prepare(cache_dir=tmp_path, path=path)  # from the cache
    assert again.summary == data.summary


def test_append_builds_the_set_in_parts(standin, tmp_path, monkeypatch):
    from cabra_models import cli

    _, _, nets = standin
    monkeypatch.setattr("cabra_models.cli.transfer.teacher_from", lambda path: nets["teacher"])
    out = tmp_path / "parts.nc"
    base = ["-q", "transfer", "--out", str(out), "--steps", "2", "--seeds", "2", "--networks", "teacher"]
    assert cli.main(base + ["--targets", "two_petal", "--variants", "soft"]) == 0
    assert cli.main(base + ["--append", "--targets", "butterfly", "--variants", "hard"]) == 0
    ds = tr.load_transfer(out)
    assert ds.target.values.tolist() == ["two_petal", "butterfly"] and ds.variant.values.tolist() == ["soft", "hard"]
    assert np.isfinite(ds["loss"].sel(target="two_petal", variant="soft")).all()
    assert np.isnan(ds["loss"].sel(target="two_petal", variant="hard")).all()  # never run
    alone = tr.run_transfer({"teacher": nets["teacher"]}, targets=["butterfly"], variants=["hard"], seeds=[0, 1],
                            config=tr.TransferConfig(steps=2), progress=False)
    np.testing.assert_array_equal(ds["loss"].sel(target="butterfly", variant="hard").values,
                                  alone["loss"].sel(target="butterfly", variant="hard").values)
    assert len(__import__("json").loads(ds.attrs["parts"])) == 2
    with pytest.raises(SystemExit):  # other settings do not merge
        cli.main(base + ["--append", "--targets", "butterfly", "--variants", "soft", "--lr", "0.2"])


def test_composed_policy_and_its_initialisation():
    student = _student()
    pairs = {"FullReach": (0, 2), "FullCircleClk": (1, 3)}
    batch = ood_batch("two_petal", [0.0])
    w = tr.composed_policy("two_petal", tr.source_interfaces(student, pairs), batch, 4)
    go = batch.go_step
    assert w[:go + 50].argmax(-1).unique().tolist() == [0]  # straight extension, and before it
    assert w[go + 50:go + 100].argmax(-1).unique().tolist() == [3]  # clockwise retraction
    assert w[go + 100:go + 150].argmax(-1).unique().tolist() == [1]  # clockwise extension
    assert w[go + 150:].argmax(-1).unique().tolist() == [2]  # straight retraction, and the hold
    run = tr.optimise_policy(student, "two_petal", variant="hard", seeds=[0], code_pairs=pairs,
                             config=tr.TransferConfig(steps=0, init="composed", init_scale=100.0), progress=False)
    with torch.no_grad():
        ref = hand_l1(tr.interface_rollout(student, batch, w[None]), batch.target)
    assert run.loss[0, 0] == pytest.approx(float(ref), rel=1e-6)
    with pytest.raises(ValueError, match="code pairs"):
        tr.optimise_policy(student, "two_petal", seeds=[0], config=tr.TransferConfig(steps=0, init="composed"),
                           progress=False)


def test_stretched_segments_keep_the_path_and_the_cues():
    base = tr.transfer_batch("butterfly", 1)
    slow = tr.transfer_batch("butterfly", 1, tr.TransferConfig(segment_steps=100))
    assert slow.movement_steps == 400 and slow.n_steps == base.n_steps + 200
    torch.testing.assert_close(slow.path[0, ::100], base.path[0, ::50])  # segment starts
    torch.testing.assert_close(slow.path[0, 99::100], base.path[0, 49::50])  # segment ends
    assert torch.equal(slow.task_inputs[:, :base.n_steps], base.task_inputs)
    assert torch.equal(slow.task_inputs[0, -1], base.task_inputs[0, -1])  # speed cue 1/3 throughout


def test_a_figure_whose_runs_are_missing_names_the_command(tmp_path):
    from figures import figS1_butterfly
    from figures.paths import MissingInput

    ds = tr.run_transfer({"teacher": _teacher()}, targets=["two_petal"], variants=["soft"], seeds=[0],
                         config=tr.TransferConfig(steps=1), progress=False)
    path = tr.save_transfer(ds, tmp_path / "part.nc")
    with pytest.raises(MissingInput, match="--networks teacher --targets butterfly --variants soft"):
        figS1_butterfly.prepare(cache_dir=tmp_path, path=path)
    other = tr.run_transfer({"teacher": _teacher(), "student": _student()}, targets=["butterfly"], variants=["soft"],
                            seeds=[0], config=tr.TransferConfig(steps=1), progress=False).sel(network=["student"])
    tr.save_transfer(tr.merge_transfer(ds, other), path)
    with pytest.raises(MissingInput, match="--networks teacher --targets butterfly"):  # the student alone is there
        figS1_butterfly.prepare(cache_dir=tmp_path, path=path)
    table = tr.summarise(tr.load_transfer(path))  # a partial set still prints: no ratio where one side is absent
    assert "ratio" not in table["butterfly", "soft"]["movement"] and "teacher" not in table["butterfly", "soft"]["final"]


def test_a_partial_transfer_figure_draws_the_networks_that_ran(tmp_path, caplog):
    """Figure S2 reads a file that networks join one target at a time: one network without its
    butterfly runs must not take the others' butterfly panels with it."""
    from figures import fig6_transfer
    from figures.paths import MissingInput

    nets = {"teacher": _teacher(), "student": _student()}
    both = tr.run_transfer(nets, targets=["two_petal"], variants=["soft"], seeds=[0],
                           config=tr.TransferConfig(steps=1), progress=False)
    butterfly = tr.run_transfer(nets, targets=["butterfly"], variants=["soft"], seeds=[0],
                                config=tr.TransferConfig(steps=1), progress=False).sel(network=["student"])
    path = tr.save_transfer(tr.merge_transfer(both, butterfly), tmp_path / "part.nc")
    with pytest.raises(MissingInput, match="--networks teacher --targets butterfly"):
        fig6_transfer.load_transfer_figure("t", "butterfly", "soft", cache_dir=None, path=path)
    with caplog.at_level("WARNING", logger="figures.fig6_transfer"):
        data = fig6_transfer.load_transfer_figure("t", "butterfly", "soft", cache_dir=tmp_path, path=path, partial=True)
    assert data.networks == ["student"] and data.loss.shape[0] == 1 and "teacher" in caplog.text
    again = fig6_transfer.load_transfer_figure("t", "butterfly", "soft", cache_dir=tmp_path, path=path, partial=True)
    assert again.networks == ["student"]  # the partial cache entry, not a full one
    assert fig6_transfer.load_transfer_figure("t", "two_petal", "soft", cache_dir=tmp_path, path=path,
                                              partial=True).networks == ["teacher", "student"]
    with pytest.raises(MissingInput, match="--networks teacher student --targets two_petal --variants hard"):
        fig6_transfer.load_transfer_figure("t", "two_petal", "hard", cache_dir=None, path=path, partial=True)


def test_merged_results_keep_network_names_longer_than_a_loaded_files(tmp_path):
    """A loaded file's string coordinate carries its width in its encoding; saving a merge with a
    longer name under it truncated 'no-diayn-no-exc' to 'no-diayn-n'."""
    run = lambda name: tr.run_transfer({name: _teacher()}, targets=["two_petal"], variants=["soft"], seeds=[0],  # noqa: E731
                                       config=tr.TransferConfig(steps=1), progress=False)
    short = tr.load_transfer(tr.save_transfer(run("ab"), tmp_path / "short.nc"))
    longer = tr.load_transfer(tr.save_transfer(run("a-much-longer-name"), tmp_path / "long.nc"))
    path = tr.save_transfer(tr.merge_transfer(longer, short), tmp_path / "merged.nc")
    assert tr.load_transfer(path).network.values.tolist() == ["a-much-longer-name", "ab"]


def test_a_reshipped_network_is_refused_before_it_runs_and_replaced_with_replace(standin, tmp_path, monkeypatch):
    from cabra_models import cli
    from cabra_models.networks.teacher import TeacherConfig

    _, _, nets = standin
    out = tmp_path / "parts.nc"
    base = ["-q", "transfer", "--out", str(out), "--steps", "1", "--seeds", "1", "--networks", "teacher",
            "--variants", "soft"]
    monkeypatch.setattr("cabra_models.cli.transfer.teacher_from", lambda path: nets["teacher"])
    assert cli.main(base + ["--targets", "two_petal"]) == 0
    assert cli.main(base + ["--append", "--targets", "butterfly"]) == 0
    torch.manual_seed(5)
    reshipped = Teacher(TeacherConfig(n_hidden=nets["teacher"].config.n_hidden))
    monkeypatch.setattr("cabra_models.cli.transfer.teacher_from", lambda path: reshipped)
    ran = []
    monkeypatch.setattr("cabra_models.cli.transfer.run_transfer", lambda *a, **k: ran.append(1))
    with pytest.raises(SystemExit):  # refused at the check, before any run
        cli.main(base + ["--append", "--targets", "two_petal"])
    assert not ran
    monkeypatch.undo()
    monkeypatch.setattr("cabra_models.cli.transfer.teacher_from", lambda path: reshipped)
    assert cli.main(base + ["--append", "--replace", "--targets", "two_petal"]) == 0
    ds = tr.load_transfer(out)
    assert ds.attrs["weights_hash_teacher"] == weights_hash(reshipped)
    assert ds.target.values.tolist() == ["two_petal"]  # the old weights' butterfly went with them
    with pytest.raises(SystemExit):
        cli.main(base + ["--replace", "--targets", "two_petal"])  # --replace needs --append


def test_drop_networks_keeps_the_others_and_their_parts():
    """Each merged part records what it ran; dropping a network drops the parts that ran only it."""
    import json

    nets = {"teacher": _teacher(), "student": _student()}
    parts = tr.merge_transfer(
        tr.run_transfer({"teacher": nets["teacher"]}, targets=["two_petal"], variants=["soft"], seeds=[0],
                        config=tr.TransferConfig(steps=1), progress=False),
        tr.run_transfer({"student": nets["student"]}, targets=["two_petal"], variants=["soft"], seeds=[0],
                        config=tr.TransferConfig(steps=1), progress=False))
    recorded = json.loads(parts.attrs["parts"])
    assert [p["ran"] for p in recorded] == [{"networks": [n], "targets": ["two_petal"], "variants": ["soft"]}
                                            for n in ("teacher", "student")]
    unknown = {"command": "a part recorded before parts said what they ran"}
    parts.attrs["parts"] = json.dumps(recorded + [unknown])
    kept = tr.drop_networks(parts, ["student"])
    assert kept.network.values.tolist() == ["teacher"] and "weights_hash_student" not in kept.attrs
    assert json.loads(kept.attrs["parts"]) == [recorded[0], unknown]  # what cannot be told to be the student's stays
    with pytest.raises(ValueError, match="no runs"):
        tr.drop_networks(kept, ["teacher"])


def test_the_transfer_report_holds_every_part_of_the_shipped_results():
    from cabra_models.experiments.transfer import (
        TRANSFER_FILE,
        format_transfer_report,
        load_transfer,
        recorded_parts,
        summarise,
    )

    ds = load_transfer(TRANSFER_FILE)
    text = format_transfer_report(ds)
    table = summarise(ds)
    for (target, variant), entry in table.items():
        row = entry["final"]
        assert f"{target:<10} {variant:<8} {'final':<8}" in text
        assert f"{row['teacher'][0]:>8.4f} +- {row['teacher'][1]:.4f}" in text
    timed = [part for part in recorded_parts(ds.attrs) if "wall_seconds" in part]
    assert "seconds per optimisation step" in text and text.count("wall time") == len(timed)
