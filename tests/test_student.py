"""The CABRA student: shapes, the detached recurrence, the phase mask, the decoder against
``nn.LSTMCell``, training steps, exact resume, evaluation and the forced-code table."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from cabra_models.experiments.evaluate import EXT, RET, adapter_ranks, evaluate_student, forced_codes
from cabra_models.experiments.rollout import batch_from_demonstrations
from cabra_models.networks._kernels.student_decoder import bf16_matmul_supported, decoder_options
from cabra_models.networks.student import Student, StudentBatch, StudentConfig
from cabra_models.persistence.checkpoint import CheckpointError, load_checkpoint
from cabra_models.persistence.demonstrations import Demonstrations, load_demonstrations
from cabra_models.persistence.zoo import load_student_checkpoint
from cabra_models.plant.arm import Arm
from cabra_models.runtime import seeded
from cabra_models.training.student import StudentTrainConfig, train_student
from tests.reference_decoder import decode_selected_autograd
from tests.stand_ins import student_data as _data
from tests.stand_ins import student_demonstrations as _demos

TINY = StudentConfig(n_hidden=16, n_codes=4)


def _student(cfg=TINY, seed=0):
    with seeded(seed):
        return Student(cfg)


@pytest.fixture(scope="module")
def batch(demos):
    return batch_from_demonstrations([demos["FullReach", 5], demos["FullCircleClk", 5]])


def test_shapes(batch):
    student = _student()
    B, L = batch.obs.shape[:2]
    enc, dec = student(batch, generator=torch.Generator().manual_seed(0))
    assert enc.hidden.shape == (B, L, 16) and enc.boundary.shape == (B, L) and enc.sigma.shape == (B, L)
    assert enc.code_logits.shape == (B, 2, 4) and enc.z.shape == (B, 2, 4) and enc.task_logits.shape == (B, 5)
    assert dec.hand.shape == (B, L + 1, 2) and dec.activation.shape == (B, L + 1, 6)
    assert dec.excitation.shape == (B, L, 6) and dec.hidden.shape == (B, L, 16)
    assert student.diayn_features(dec.excitation, enc.sigma).shape == (B, 2, 18)
    loss, parts = student.loss(batch, enc, dec)
    assert loss.ndim == 0 and set(parts) >= {"hand", "kl_z", "kl_b", "rate", "muscle", "diayn", "excitation",
                                             "task", "hand_l1"}


def test_input_errors_name_expected_and_got(batch):
    student = _student()
    with pytest.raises(ValueError, match=r"obs: expected \(batch, time, 18\), got shape \(2, 3, 17\)"):
        student.encode(torch.zeros(2, 3, 17), torch.zeros(2, 3, 6))
    with pytest.raises(ValueError, match="z: expected shape"):
        student.decode(batch.cues, torch.zeros(1, 2, 4), torch.zeros(batch.obs.shape[:2]))
    with pytest.raises(ValueError, match="StudentBatch.hand: expected shape"):
        StudentBatch(obs=batch.obs, excitation=batch.excitation, cues=batch.cues,
                     hand=batch.hand[:, :-1], task_index=batch.task_index, midpoint=batch.midpoint)
    with pytest.raises(ValueError, match="residual_form"):
        StudentConfig(residual_form="sum")


def test_encoder_codes_respect_the_phase_split(batch):
    student = _student()
    with torch.no_grad():  # push the code head towards the wrong phase
        student.code_head[2].bias.copy_(torch.tensor([-5.0, -5.0, 5.0, 5.0]))
    for seed in range(10):
        z = student.encode(batch.obs, batch.excitation, generator=torch.Generator().manual_seed(seed)).z
        assert torch.all(z[:, 0, 2:] == 0) and torch.all(z[:, 1, :2] == 0)
        assert torch.all(z.sum(-1) == 1)


@pytest.mark.parametrize("standardised", [False, True])
def test_decoder_equals_an_lstmcell_closed_loop_when_adapters_are_zero(batch, standardised):
    """Independent reference: nn.LSTMCell with the core's weights, the same MLP, the same arm; with
    input statistics, the reference standardises each step's observation before the MLP."""
    student = _student().double()
    with torch.no_grad():
        student.adapter_out.zero_()
    shift, scale = torch.zeros(18, dtype=torch.float64), torch.ones(18, dtype=torch.float64)
    if standardised:
        student.set_input_statistics(batch.obs.double(), batch.excitation.double())
        shift, scale = student.input_shift[:18], student.input_scale[:18]
        assert (scale != 1).all() and (shift != 0).any()
    B, L = batch.obs.shape[:2]
    z = torch.zeros(B, 2, 4, dtype=torch.float64)
    z[:, 0, 1] = z[:, 1, 2] = 1
    sigma = (torch.arange(L) >= 20).double().expand(B, L)
    dec = student.decode(batch.cues.double(), z, sigma)
    cell = torch.nn.LSTMCell(16, 16).double()
    cell.weight_ih.data, cell.weight_hh.data = student.core.weight_ih_l0.data, student.core.weight_hh_l0.data
    cell.bias_ih.data, cell.bias_hh.data = student.core.bias_ih_l0.data, student.core.bias_hh_l0.data
    arm = Arm()
    s = arm.reset(batch_size=B, dtype=torch.float64)
    h = c = torch.zeros(B, 16, dtype=torch.float64)
    hands = [arm.hand(s)]
    with torch.no_grad():
        for t in range(L):
            obs = torch.cat([batch.cues[:, t].double(), arm.observe(s)], -1)
            h, c = cell(student.dec_in((obs - shift) / scale), (h, c))
            s = arm.step(s, torch.sigmoid(student.readout(h)))
            hands.append(arm.hand(s))
    torch.testing.assert_close(dec.hand.detach(), torch.stack(hands, 1), rtol=0, atol=1e-10)


def test_adapter_perturbation_is_what_the_decoder_adds_to_the_core(batch):
    student = _student().double()
    B, L = batch.obs.shape[:2]
    z = torch.zeros(B, 2, 4, dtype=torch.float64)
    z[:, 0, 1] = z[:, 1, 2] = 1
    sigma = (torch.arange(L) >= 20).double().expand(B, L)
    with torch.no_grad():
        dec = student.decode(batch.cues.double(), z, sigma, record_core=True)
        every = student.adapter_perturbation(dec.core)  # (K, B, L, H)
    active = torch.where(sigma.bool(), 2, 1)  # the segment's code at each step
    want = dec.core + every.permute(1, 2, 0, 3)[torch.arange(B)[:, None], torch.arange(L), active]
    torch.testing.assert_close(dec.hidden, want, rtol=0, atol=1e-10)
    torch.testing.assert_close(student.adapter_perturbation(dec.core, 3), every[3], rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"code must be in \[0, 4\), got 4"):
        student.adapter_perturbation(dec.core, 4)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 16\)"):
        student.adapter_perturbation(dec.core[..., :3])


def test_input_statistics_standardise_the_encoder_input(batch):
    student = _student()
    student.set_input_statistics(batch.obs, batch.excitation)
    x = torch.cat([batch.obs, batch.excitation], -1)
    z = (x - x.mean((0, 1))) / x.std((0, 1)).clamp_min(1e-3)
    torch.testing.assert_close(z.mean((0, 1)), torch.zeros(24), atol=1e-5, rtol=0)
    reference = _student()  # identity statistics, fed the standardised input by hand
    with torch.no_grad():
        got = student.encode(batch.obs, batch.excitation, hard=True)
        e, _ = reference.core(reference.enc_in(z))
    torch.testing.assert_close(got.hidden, e, atol=1e-5, rtol=1e-4)
    off = _student(StudentConfig(n_hidden=16, n_codes=4, normalize_inputs=False))
    off.set_input_statistics(batch.obs, batch.excitation)
    assert torch.equal(off.input_scale, torch.ones(24)) and torch.equal(off.input_shift, torch.zeros(24))


def test_residual_forms_differ_as_specified(batch):
    B, L = batch.obs.shape[:2]
    z = torch.zeros(B, 2, 4)
    z[:, 0, 0] = z[:, 1, 3] = 1
    sigma = (torch.arange(L) >= 20).float().expand(B, L)
    perturb = _student(StudentConfig(n_hidden=16, n_codes=4, residual_form="perturb"))
    accum = _student(StudentConfig(n_hidden=16, n_codes=4, residual_form="accumulate"))
    with torch.no_grad():
        a, p = accum.decode(batch.cues, z, sigma), perturb.decode(batch.cues, z, sigma)
    assert (a.hidden - p.hidden).abs().max() > 1e-3
    # accumulate: h~_t - h~_{t-1} is the adapter perturbation alone; with zero adapters h~ stays 0
    with torch.no_grad():
        accum.adapter_out.zero_()
        a0 = accum.decode(batch.cues, z, sigma)
    assert torch.all(a0.hidden == 0)
    torch.testing.assert_close(a0.excitation, torch.sigmoid(accum.readout.bias).expand(B, L, 6))


def _grads(student, loss):
    student.zero_grad(set_to_none=True)
    loss.backward()
    return {n: (p.grad.abs().sum().item() if p.grad is not None else 0.0) for n, p in student.named_parameters()}


RECURRENT = ("core.weight_ih_l0", "core.weight_hh_l0", "core.bias_ih_l0", "core.bias_hh_l0")


@pytest.mark.parametrize("detach", [True, False])
def test_decoder_pass_leaves_the_recurrence_alone(batch, detach):
    student = _student(StudentConfig(n_hidden=16, n_codes=4, detach_recurrence=detach))
    enc = student.encode(batch.obs, batch.excitation, generator=torch.Generator().manual_seed(0))
    z, sigma = enc.z.detach().requires_grad_(True), enc.sigma.detach()
    dec = student.decode(batch.cues, z, sigma)
    g = _grads(student, (dec.hand - batch.hand).abs().mean() + dec.hidden.abs().mean())
    for name in RECURRENT:
        assert (g[name] == 0) == detach, name
    for name in ("dec_in.0.weight", "dec_in.2.weight", "adapter_in", "adapter_out", "readout.weight"):
        assert g[name] > 0, name
    assert z.grad is not None and z.grad.abs().sum() > 0  # the codes get a (straight-through) gradient
    # gradients still flow through time: an early excitation moves a late hand
    enc2 = student.encode(batch.obs, batch.excitation, generator=torch.Generator().manual_seed(0))
    assert all(v == 0 for k, v in g.items() if k.startswith(("enc_in", "boundary_head", "code_head")))
    # the encoder pass shapes the recurrence
    g_enc = _grads(student, enc2.task_logits.square().sum() + enc2.code_logits.square().sum())
    for name in RECURRENT:
        assert g_enc[name] > 0, name


def test_gradient_flows_back_through_time(batch):
    student = _student()
    B, L = batch.obs.shape[:2]
    cues = batch.cues.clone().requires_grad_(True)
    z = torch.zeros(B, 2, 4)
    z[:, 0, 0] = z[:, 1, 2] = 1
    dec = student.decode(cues, z, (torch.arange(L) >= 20).float().expand(B, L))
    dec.hand[:, -1].sum().backward()
    assert cues.grad[:, 5].abs().sum() > 0  # step 5's inputs reach the last hand sample


def test_sparse_evaluation_path_equals_the_dense_one(batch):
    student = _student()
    B, L = batch.obs.shape[:2]
    z = torch.zeros(B, 2, 4)
    z[:, 0, 1], z[:B // 2, 1, 2], z[B // 2:, 1, 3] = 1, 1, 1
    sigma = (torch.arange(L) >= 17).float().expand(B, L)
    dense = student.decode(batch.cues, z, sigma)  # grad enabled: every adapter, weighted
    with torch.no_grad():
        sparse = student.decode(batch.cues, z, sigma)  # only the active adapter per row
    torch.testing.assert_close(sparse.hand, dense.hand.detach(), rtol=0, atol=1e-5)
    torch.testing.assert_close(sparse.hidden, dense.hidden.detach(), rtol=0, atol=1e-5)


def test_a_few_steps_reduce_the_loss(batch):
    student = _student()
    opt = torch.optim.Adam(student.parameters(), lr=1e-2)
    losses = []
    for i in range(12):
        enc, dec = student(batch, generator=torch.Generator().manual_seed(i % 2))
        loss, _ = student.loss(batch, enc, dec)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-3:]) < 0.9 * np.mean(losses[:3]), losses


def test_code_entropy_weight_adds_the_trials_entropy(batch):
    from cabra_models.networks.segmentation import code_entropy

    plain = _student()
    decided = _student(StudentConfig(n_hidden=16, n_codes=4, entropy_z=0.7, kl_z_over="batch"))
    decided.load_state_dict(plain.state_dict())
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    enc, dec = plain(batch, generator=g())
    loss_plain, parts_plain = plain.loss(batch, enc, dec)
    enc2, dec2 = decided(batch, generator=g())
    loss, parts = decided.loss(batch, enc2, dec2)
    entropy = code_entropy(enc2.code_logits, True)
    assert "entropy_z" not in parts_plain
    value = float(entropy.detach())
    assert parts["entropy_z"] == pytest.approx(0.7 * value, rel=1e-6)
    assert parts["code_entropy"] == pytest.approx(value, rel=1e-6) == parts_plain["code_entropy"]
    # its gradient on the code logits lowers the entropy
    (grad,) = torch.autograd.grad(0.7 * entropy, enc2.code_logits)
    stepped = enc2.code_logits.detach() - 10.0 * grad
    assert float(code_entropy(stepped, True)) < value - 1e-4


SCHEDULE = dict(iterations=6, batch_size=5, lr=3e-3, lr_final=1e-3, warm_iterations=2, eval_every=3,
                checkpoint_every=2, snapshot_every=3)


def test_resume_equals_uninterrupted(tmp_path, demos):
    tc = StudentTrainConfig(**SCHEDULE)
    full = train_student(tmp_path / "a", model_config=TINY, train_config=tc, data=_data(demos), progress=False)
    train_student(tmp_path / "b", model_config=TINY, train_config=tc, data=_data(demos), progress=False,
                  stop_after=3)
    # the second call reads the stored demonstrations and the Adam state
    resumed = train_student(tmp_path / "b", resume=True, progress=False)
    for (k, v), (_, w) in zip(full.state_dict().items(), resumed.state_dict().items()):
        assert torch.equal(v, w), k
    pa = load_checkpoint(tmp_path / "a" / "checkpoint.pt", kind="student")
    pb = load_checkpoint(tmp_path / "b" / "checkpoint.pt", kind="student")
    assert pa["iteration"] == pb["iteration"] == 6
    assert [e["mean"] for e in pa["history"]["eval"]] == [e["mean"] for e in pb["history"]["eval"]]
    ev = pa["history"]["eval"][-1]
    assert set(ev["ranks"]) == {"core_mean", "core_se", "adapter_mean", "adapter_se", "union_mean", "union_se"}
    assert sorted(p.name for p in (tmp_path / "a" / "snapshots").iterdir()) == ["iter_000003.safetensors",
                                                                               "iter_000006.safetensors"]
    rebuilt = load_student_checkpoint(tmp_path / "a" / "checkpoint.pt")
    assert rebuilt.config == TINY
    # a run's snapshot loads as the student it was (the transfer CLI's --student takes the file)
    from cabra_models.cli.models import student_from

    at6 = student_from(tmp_path / "a" / "snapshots" / "iter_000006.safetensors")
    assert at6.config == TINY and all(torch.equal(v, w) for v, w in zip(at6.state_dict().values(),
                                                                       full.state_dict().values()))
    with pytest.raises(ValueError, match="expected a weight snapshot"):
        student_from(tmp_path / "a" / "weights.safetensors")
    # the input statistics come from the training demonstrations and travel with the weights
    obs = torch.cat([d.obs.reshape(-1, 18) for d in demos.values()])
    torch.testing.assert_close(rebuilt.input_shift[:18], obs.mean(0), atol=1e-5, rtol=1e-5)
    stored = load_demonstrations(tmp_path / "a" / "demonstrations.pt")
    assert torch.equal(stored["train"]["FullReach", 5].hand, demos["FullReach", 5].hand)


def test_resume_with_a_new_schedule_uses_it(tmp_path, demos, caplog):
    tc = StudentTrainConfig(**SCHEDULE)
    train_student(tmp_path / "b", model_config=TINY, train_config=tc, data=_data(demos), progress=False, stop_after=3)
    longer = StudentTrainConfig(**{**SCHEDULE, "iterations": 8})
    with caplog.at_level("WARNING"):
        train_student(tmp_path / "b", train_config=longer, resume=True, progress=False)
    assert "changed schedule" in caplog.text and "'iterations': 8" in caplog.text
    payload = load_checkpoint(tmp_path / "b" / "checkpoint.pt", kind="student")
    assert payload["iteration"] == 8 and payload["train_config"]["iterations"] == 8


def test_non_finite_loss_stops_training(tmp_path, demos):
    from cabra_models.training.loop import NonFiniteLoss

    bad = {k: Demonstrations(**{**v.__dict__, "hand": v.hand * float("nan")}) for k, v in demos.items()}
    with pytest.raises(NonFiniteLoss, match="iteration 0"):
        train_student(tmp_path, model_config=TINY, train_config=StudentTrainConfig(**SCHEDULE),
                      data={"train": bad, "heldout": bad}, progress=False)


def test_evaluation_and_forced_codes_agree_at_the_natural_pair(demos):
    student = _student()
    with torch.no_grad():  # make the natural codes (1, 3) for every trial
        student.code_head[2].weight.zero_()
        student.code_head[2].bias.copy_(torch.tensor([0.0, 3.0, 0.0, 3.0]))
    ev = evaluate_student(student, demos)
    assert set(ev["tasks"]) == {"FullReach", "FullCircleClk"}
    for v in ev["tasks"].values():
        assert v["code_pair"] == (1, 3) and v["code_agreement"] == 1.0
        assert (v["ext_code"], v["ret_code"], v["ext_agreement"], v["ret_agreement"]) == (1, 3, 1.0, 1.0)
    assert ev["distinct_ext_codes"] == 1
    # the per-segment counts, on a stub encoder whose extension code follows the sign of the
    # trial's target x (code 0 above THRESHOLD, else 1) and whose retraction code is always 3
    THRESHOLD = 0.1
    real_encode = student.encode

    def by_target(obs, excitation, **kw):
        enc = real_encode(obs, excitation, **kw)
        z = torch.zeros_like(enc.z)
        z[:, 0, 0] = (obs[:, -1, 2] > THRESHOLD).to(z.dtype)
        z[:, 0, 1] = 1 - z[:, 0, 0]
        z[:, 1, 3] = 1
        return type(enc)(**{**enc.__dict__, "z": z})

    student.encode = by_target
    split = evaluate_student(student, demos)
    for task, v in split["tasks"].items():
        positive = torch.cat([d.obs[:, -1, 2] > THRESHOLD for (t, _), d in demos.items() if t == task])
        frac = float(positive.double().mean())
        assert frac != 0.5, "the check needs a majority"
        assert v["ext_code"] == (0 if frac > 0.5 else 1)
        assert v["ext_agreement"] == pytest.approx(max(frac, 1 - frac))
        assert v["ret_code"] == 3 and v["ret_agreement"] == 1.0
    del student.encode
    table = forced_codes(student, demos)
    assert table.dims == ("task", EXT, RET) and table.shape == (2, 2, 2)
    assert table.coords[EXT].values.tolist() == [0, 1] and table.coords[RET].values.tolist() == [2, 3]
    assert table.coords["task"].values.tolist() == ["FullReach", "FullCircleClk"]
    for task, v in ev["tasks"].items():
        np.testing.assert_allclose(float(table.sel(task=task, ext=1, ret=3)), v["hand_l1"], rtol=1e-5)
    assert float(table.std()) > 0  # the codes matter


def test_adapter_ranks_are_bounded(demos):
    student = _student()
    ev = evaluate_student(student, demos, record=True)
    r = adapter_ranks(student, ev["rollouts"], time_stride=2, n_boot=3)
    assert 1 <= r["adapter_mean"] <= 16 and 1 <= r["core_mean"] <= 16 and r["union_mean"] >= r["adapter_mean"]


DECODERS = {"fused": lambda s: s.decode, "dense": lambda s: s.decode_reference,
            "autograd": lambda s: lambda *a: decode_selected_autograd(s, *a)}


def _decoder_grads(student, batch, impl, code_grad_tol=None):
    enc = student.encode(batch.obs.double(), batch.excitation.double(), generator=torch.Generator().manual_seed(3))
    assert enc.sigma.requires_grad and enc.z.requires_grad
    with decoder_options(code_grad_tol=code_grad_tol):
        dec = DECODERS[impl](student)(batch.cues.double(), enc.z, enc.sigma)
    loss = ((dec.hand - batch.hand.double()).abs().mean() + dec.excitation.square().mean()
            + dec.hidden.abs().mean() + dec.activation.square().mean())
    student.zero_grad(set_to_none=True)
    loss.backward()
    return dec, {n: p.grad.clone() for n, p in student.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("impl", ["fused", "autograd"])
@pytest.mark.parametrize("form", ["perturb", "accumulate"])
@pytest.mark.parametrize("detach", [True, False])
def test_selected_adapter_paths_have_the_dense_gradients(batch, form, impl, detach):
    """Training runs only the two selected adapters per step and forms the codes' straight-through
    gradient after the loop (by hand in the fused reverse pass, or through autograd); every
    gradient must equal running all K adapters at every step through autograd."""
    student = _student(StudentConfig(n_hidden=16, n_codes=4, residual_form=form,
                                     detach_recurrence=detach)).double()
    dec_fast, fast = _decoder_grads(student, batch, impl, code_grad_tol=0.0)
    dec_dense, dense = _decoder_grads(student, batch, "dense")
    torch.testing.assert_close(dec_fast.hand, dec_dense.hand, rtol=0, atol=1e-12)
    torch.testing.assert_close(dec_fast.hidden, dec_dense.hidden, rtol=0, atol=1e-12)
    assert fast.keys() == dense.keys() and "code_head.2.weight" in dense and "boundary_head.2.weight" in dense
    for name in dense:
        scale = dense[name].abs().max()
        assert scale > 0, name
        assert (fast[name] - dense[name]).abs().max() <= 1e-9 * scale + 1e-15, name  # boundary bias: 0 in exact maths


def test_fused_code_gradient_tolerance_changes_the_gradient_negligibly(batch):
    """The default skips code-gradient terms whose segment weight is below 1e-7."""
    student = _student().double()
    _, exact = _decoder_grads(student, batch, "fused", code_grad_tol=0.0)
    _, fast = _decoder_grads(student, batch, "fused")
    for name in exact:
        assert (fast[name] - exact[name]).abs().max() <= 1e-6 * exact[name].abs().max() + 1e-15, name


@pytest.mark.skipif(not bf16_matmul_supported(), reason="no native bfloat16 matrix multiply on this CPU")
def test_bfloat16_gradient_products_stay_close_to_float32(batch):
    """float32 training forms its big after-the-loop gradient products from bfloat16 operands."""
    student = _student(StudentConfig(n_hidden=64, n_codes=4))
    grads = []
    for low in (False, True):
        enc = student.encode(batch.obs, batch.excitation, generator=torch.Generator().manual_seed(3))
        with decoder_options(grad_bf16=low):
            dec = student.decode(batch.cues, enc.z, enc.sigma)
        loss = (dec.hand - batch.hand).abs().mean() + dec.excitation.square().mean()
        student.zero_grad(set_to_none=True)
        loss.backward()
        grads.append({n: p.grad.clone() for n, p in student.named_parameters() if p.grad is not None})
    exact, low = grads
    for name in exact:
        if name == "boundary_head.2.bias":  # shifts every boundary logit: its gradient is 0 in exact maths
            continue
        err = (low[name] - exact[name]).norm() / exact[name].norm()
        assert err <= 2e-2, (name, float(err))
    assert any((low[n] != exact[n]).any() for n in exact)  # the bfloat16 path did run


@pytest.mark.parametrize("config", [dict(use_adapters=False, detach_recurrence=False),
                                    dict(n_codes=1, phase_split=False)], ids=["no-adapters", "one-code"])
def test_fused_decoder_matches_autograd_in_the_ablations(batch, config):
    student = _student(StudentConfig(n_hidden=16, **{"n_codes": 4, **config})).double()
    dec_fast, fast = _decoder_grads(student, batch, "fused", code_grad_tol=0.0)
    dec_ref, ref = _decoder_grads(student, batch, "dense")
    torch.testing.assert_close(dec_fast.hand, dec_ref.hand, rtol=0, atol=1e-12)
    assert fast.keys() == ref.keys()
    for name in ref:
        assert (fast[name] - ref[name]).abs().max() <= 1e-9 * ref[name].abs().max() + 1e-15, name


def test_fused_evaluation_path_records_the_core(batch):
    student = _student()
    B, L = batch.obs.shape[:2]
    z = torch.zeros(B, 2, 4)
    z[:, 0, 1], z[:B // 2, 1, 2], z[B // 2:, 1, 3] = 1, 1, 1
    sigma = (torch.arange(L) >= 17).float().expand(B, L)
    with torch.no_grad():
        fused = student.decode(batch.cues, z, sigma, record_core=True)
        ref = student.decode_reference(batch.cues, z, sigma, record_core=True)
    torch.testing.assert_close(fused.core, ref.core, rtol=0, atol=1e-5)
    torch.testing.assert_close(fused.hand, ref.hand, rtol=0, atol=1e-5)


def test_ship_and_load_reproduce_the_shipped_evaluation(tmp_path, demos):
    import json

    from cabra_models.persistence.zoo import load_student
    from cabra_models.release.ship import ship_student

    tc = StudentTrainConfig(**{**SCHEDULE, "iterations": 3})
    train_student(tmp_path / "run", model_config=TINY, train_config=tc, data=_data(demos), progress=False)
    folder = ship_student(tmp_path / "run" / "checkpoint.pt", tmp_path / "ship")
    student = load_student(folder)
    assert student.config == TINY and not student.training
    shipped = json.loads((folder / "config.json").read_text())["evaluation"]
    ours = evaluate_student(student, load_demonstrations(tmp_path / "run" / "demonstrations.pt")["heldout"])
    for task, v in shipped["tasks"].items():
        assert ours["tasks"][task]["hand_l1"] == pytest.approx(v["hand_l1"], rel=1e-6)
        assert list(ours["tasks"][task]["code_pair"]) == v["code_pair"]
    assert json.loads((folder / "snapshots.json").read_text()).keys() == {"iter_000003.safetensors"}
    from cabra_models.persistence.zoo import load_student_snapshot, student_snapshots

    assert list(student_snapshots(folder)) == [3]
    snap = load_student_snapshot(3, folder)  # float16 on disk: equal to the final weights to half precision
    for name, p in student.state_dict().items():
        torch.testing.assert_close(snap.state_dict()[name], p, rtol=1e-3, atol=1e-4)
    with pytest.raises(KeyError, match="available"):
        load_student_snapshot(5, folder)
    f = folder / "snapshots" / "iter_000003.safetensors"
    f.write_bytes(f.read_bytes()[:-8] + b"\0" * 8)
    with pytest.raises(CheckpointError, match="checksum"):
        load_student_snapshot(3, folder)


def test_cli_flags_reach_the_configs(tmp_path, monkeypatch):
    import cabra_models.cli.training as ts
    from cabra_models.cli import main

    seen = {}
    monkeypatch.setattr(ts, "train_student", lambda out, teacher, **kw: seen.update(kw, teacher=teacher))
    monkeypatch.setattr("cabra_models.cli.training.teacher_from", lambda path: "teacher")
    assert main(["-q", "train-student", "--out", str(tmp_path), "--iterations", "7", "--demo-noise", "true",
                 "--model-residual-form", "accumulate", "--model-use-adapters", "false", "--model-diayn", "0"]) == 0
    assert seen["train_config"].iterations == 7 and seen["train_config"].demo_noise is True
    m = seen["model_config"]
    assert m.residual_form == "accumulate" and m.use_adapters is False and m.diayn == 0.0 and m.n_hidden == 256


def test_shipped_student_reproduces_its_shipped_evaluation():
    """The final student is trained on the shipped teacher, whose held-out demonstrations are
    deterministic (noise-free, 32 test directions, every delay)."""
    import json

    from cabra_models.experiments.rollout import record_demonstrations
    from cabra_models.persistence.zoo import STUDENT_DIR, load_student, load_teacher
    from cabra_models.plant.tasks import DELAYS, direction_grid

    shipped = json.loads((STUDENT_DIR / "config.json").read_text())["evaluation"]
    heldout = record_demonstrations(load_teacher(), tasks=["FullReach", "Figure8"], delays=DELAYS,
                                    directions=direction_grid("test"), seed=1)
    ours = evaluate_student(load_student(), heldout)
    for task in ("FullReach", "Figure8"):
        # the shipped value was computed on another CPU; float32 kernels differ between CPUs, and
        # over a 300-step closed loop that moved Figure8 by 2.3e-7 m (an AMD EPYC against the
        # shipping machine); the same code on one machine reproduces it bit for bit
        assert ours["tasks"][task]["hand_l1"] == pytest.approx(shipped["tasks"][task]["hand_l1"], abs=1e-6)
        assert list(ours["tasks"][task]["code_pair"]) == shipped["tasks"][task]["code_pair"]


def test_cli_refuses_flags_the_student_does_not_use(tmp_path, capsys):
    from cabra_models.cli import main

    for flags in (["--task-weights", "Figure8=1"], ["--curriculum", "0.5"], ["--tasks-per-step", "2"]):
        with pytest.raises(SystemExit) as exit_:
            main(["-q", "train-student", "--out", str(tmp_path / "run"), *flags])
        assert exit_.value.code == 2
        assert "unrecognized arguments" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # a bad value names the field
        main(["-q", "train-student", "--out", str(tmp_path / "run"), "--model-residual-form", "sideways"])
    assert "residual_form" in capsys.readouterr().err


def test_cli_refuses_model_flags_on_resume(tmp_path, demos, capsys):
    from cabra_models.cli import main

    tc = StudentTrainConfig(**{**SCHEDULE, "iterations": 2})
    train_student(tmp_path / "run", model_config=TINY, train_config=tc, data=_data(demos), progress=False)
    with pytest.raises(SystemExit):
        main(["-q", "train-student", "--out", str(tmp_path / "run"), "--resume", "--model-diayn", "0"])
    assert "keeps its model" in capsys.readouterr().err


def test_run_folder_has_a_readable_config(tmp_path, demos):
    import json

    tc = StudentTrainConfig(**{**SCHEDULE, "iterations": 2})
    train_student(tmp_path / "run", model_config=TINY, train_config=tc, data=_data(demos), progress=False)
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["kind"] == "student" and cfg["train"]["iterations"] == 2
    assert StudentConfig(**cfg["model"]) == TINY and StudentTrainConfig(**cfg["train"]) == tc


def test_an_error_inside_a_step_is_not_called_a_non_finite_loss(tmp_path, demos, monkeypatch):
    from cabra_models.training.loop import NonFiniteLoss

    def broken(self, batch, enc, dec):
        raise ValueError("a bug in the loss")

    monkeypatch.setattr(Student, "loss", broken)
    with pytest.raises(ValueError, match="a bug in the loss") as err:
        train_student(tmp_path, model_config=TINY, train_config=StudentTrainConfig(**SCHEDULE), data=_data(demos),
                      progress=False)
    assert not isinstance(err.value, NonFiniteLoss)


def test_training_leaves_the_callers_torch_settings_alone(tmp_path, demos):
    torch.manual_seed(123)
    rng_before, threads_before = torch.random.get_rng_state(), torch.get_num_threads()
    tc = StudentTrainConfig(**{**SCHEDULE, "iterations": 2, "threads": 1 if threads_before > 1 else 2})
    train_student(tmp_path / "run", model_config=TINY, train_config=tc, data=_data(demos), progress=False)
    assert torch.get_num_threads() == threads_before
    assert torch.equal(torch.random.get_rng_state(), rng_before)
    tiny = torch.tensor([1e-40])  # denormal flushing is off again
    assert float(tiny * 1.0) != 0.0


def test_long_resume_equals_uninterrupted_bit_for_bit(tmp_path, demos):
    """50 iterations in one go against 20 + 30 with a resume: weights, Adam state and history equal."""
    tc = StudentTrainConfig(**{**SCHEDULE, "iterations": 50, "eval_every": 25, "log_every": 10, "snapshot_every": 0})
    cfg = StudentConfig(n_hidden=8, n_codes=4)
    train_student(tmp_path / "a", model_config=cfg, train_config=tc, data=_data(demos), progress=False)
    train_student(tmp_path / "b", model_config=cfg, train_config=tc, data=_data(demos), progress=False, stop_after=23)
    train_student(tmp_path / "b", resume=True, progress=False)
    pa, pb = (load_checkpoint(tmp_path / r / "checkpoint.pt", kind="student") for r in "ab")
    for k in pa["model"]:
        assert torch.equal(pa["model"][k], pb["model"][k]), k
    for a, b in zip(pa["optimizer"]["state"].values(), pb["optimizer"]["state"].values()):
        assert torch.equal(a["exp_avg_sq"], b["exp_avg_sq"])
    strip = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in rows]  # noqa: E731
    assert strip(pa["history"]["train"]) == strip(pb["history"]["train"]) and len(pa["history"]["train"]) == 5
    assert pa["history"]["eval"] == pb["history"]["eval"]


def test_task_blind_floor_is_no_worse_than_any_other_common_path():
    """The floor's common path (per-sample median over tasks) minimises the summed L1 over the
    tasks, so no other task-blind path (the mean, or any one task's own path) scores lower."""
    from types import SimpleNamespace

    from cabra_models.experiments.evaluate import task_blind_floor

    gen = torch.Generator().manual_seed(0)
    hands = torch.randn(5, 4, 7, 2, generator=gen)  # (task, trial, sample, xy)
    demos = {(f"T{k}", 25): SimpleNamespace(hand=hands[k]) for k in range(5)}
    floor = task_blind_floor(demos)
    for common in [hands.mean(0)] + list(hands):
        other = float(np.mean([(h - common).abs().sum(-1).mean(-1).mean() for h in hands]))
        assert floor["mean"] <= other + 1e-12
    assert floor["worst"] == max(floor["tasks"].values())
    with pytest.raises(ValueError, match="every task at every delay"):
        task_blind_floor({**demos, ("T0", 50): demos["T0", 25]})


def test_init_from_starts_a_run_from_another_students_weights(tmp_path):
    """A fine-tune (``init_from``) starts from the given weights, loss weights changed, and refuses
    weights of another architecture, naming the source."""
    from cabra_models.training.student import StudentJob

    data = _data(_demos())
    tc = StudentTrainConfig(iterations=2, batch_size=4, warm_iterations=1, eval_every=0, snapshot_every=0)
    source = train_student(tmp_path / "a", model_config=TINY, train_config=tc, data=data, progress=False)
    fine = StudentTrainConfig(**{**vars(tc), "init_from": str(tmp_path / "a" / "checkpoint.pt")})
    start = StudentJob(StudentConfig(n_hidden=16, n_codes=4, kl_z_over="trial"), fine, data).build(seed=7)
    for (name, a), b in zip(source.state_dict().items(), start.state_dict().values()):
        assert torch.equal(a, b), name
    fresh = StudentJob(TINY, tc, data).build(seed=7)
    assert not all(torch.equal(a, b) for a, b in zip(fresh.parameters(), start.parameters()))
    with pytest.raises(ValueError, match="do not fit this model config"):
        StudentJob(StudentConfig(n_hidden=8, n_codes=4), fine, data).build(seed=7)
