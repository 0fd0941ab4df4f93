"""CompILE pieces: phase mask, straight-through codes, boundary samples, Poisson prior, KLs by hand."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.stats import poisson

from cabra_models.networks.segmentation import (
    boundary_sample,
    code_entropy,
    kl_boundary,
    kl_codes_uniform,
    kl_usage_uniform,
    phase_mask,
    phase_mask_logits,
    poisson_log_prior,
    segment_mask,
    straight_through_gumbel,
)


def test_phase_mask_never_lets_a_segment_pick_the_other_phase():
    # logits that strongly favour the *other* phase's codes: the mask must still win
    logits = torch.tensor([[[0.0, 0.0, 50.0, 50.0], [50.0, 50.0, 0.0, 0.0]]]).repeat(64, 1, 1)
    masked = phase_mask_logits(logits)
    for seed in range(20):
        z = straight_through_gumbel(masked, 0.1, torch.Generator().manual_seed(seed))
        assert torch.all(z[:, 0, 2:] == 0) and torch.all(z[:, 1, :2] == 0)
        assert torch.all(z[:, 0, :2].sum(-1) == 1) and torch.all(z[:, 1, 2:].sum(-1) == 1)
    hard = straight_through_gumbel(masked, 0.1, hard_eval=True)
    assert torch.all(hard[:, 0, 2:] == 0) and torch.all(hard[:, 1, :2] == 0)


def test_phase_mask_table_and_errors():
    assert phase_mask(6).int().tolist() == [[1, 1, 1, 0, 0, 0], [0, 0, 0, 1, 1, 1]]
    assert phase_mask(1, phase_split=False).all()
    with pytest.raises(ValueError, match="divisible"):
        phase_mask(5)
    with pytest.raises(ValueError, match="batch, segments, codes"):
        phase_mask_logits(torch.zeros(2, 4))


def test_straight_through_is_one_hot_forward_with_soft_gradient():
    logits = torch.randn(8, 5, generator=torch.Generator().manual_seed(0), requires_grad=True)
    weights = torch.randn(8, 5, generator=torch.Generator().manual_seed(1))
    y = straight_through_gumbel(logits, 0.5, torch.Generator().manual_seed(2))
    assert torch.equal(y.detach(), torch.nn.functional.one_hot(y.detach().argmax(-1), 5).float())
    (y * weights).sum().backward()
    # the same noise, the soft relaxation: its gradient is the straight-through gradient
    from cabra_models.networks.segmentation import gumbel_noise
    l2 = logits.detach().clone().requires_grad_(True)
    soft = torch.softmax((l2 + gumbel_noise((8, 5), torch.Generator().manual_seed(2))) / 0.5, -1)
    (soft * weights).sum().backward()
    torch.testing.assert_close(logits.grad, l2.grad)
    assert logits.grad.abs().sum() > 0


def test_straight_through_gradient_temperature_changes_the_gradient_only():
    from cabra_models.networks.segmentation import gumbel_noise
    logits = torch.randn(64, 5, generator=torch.Generator().manual_seed(3), requires_grad=True)
    weights = torch.randn(64, 5, generator=torch.Generator().manual_seed(4))
    y_low = straight_through_gumbel(logits, 0.1, torch.Generator().manual_seed(5))
    y_grad = straight_through_gumbel(logits, 0.1, torch.Generator().manual_seed(5), tau_grad=1.0)
    assert torch.equal(y_low.detach(), y_grad.detach())  # the same sample forward
    (g_low,) = torch.autograd.grad((y_low * weights).sum(), logits)
    (g_one,) = torch.autograd.grad((y_grad * weights).sum(), logits)
    l2 = logits.detach().clone().requires_grad_(True)
    soft = torch.softmax(l2 + gumbel_noise((64, 5), torch.Generator().manual_seed(5)), -1)
    (soft * weights).sum().backward()
    torch.testing.assert_close(g_one, l2.grad)
    # at tau = 0.1 most draws are decided and pass almost no gradient
    assert g_low.abs().sum(-1).median() < 0.1 * g_one.abs().sum(-1).median()


def test_boundary_sample_and_segment_mask():
    logits = torch.randn(4, 30, generator=torch.Generator().manual_seed(0))
    b = boundary_sample(logits, 0.1, torch.Generator().manual_seed(0))
    torch.testing.assert_close(b.sum(-1), torch.ones(4))
    assert torch.all(b[:, 0] == 0)
    hard = boundary_sample(logits, 0.1, hard_eval=True)
    logits_no0 = logits.clone()
    logits_no0[:, 0] = -math.inf
    assert torch.equal(hard.argmax(-1), logits_no0.argmax(-1))
    sigma = segment_mask(hard)
    k = hard.argmax(-1)
    for i in range(4):
        assert torch.all(sigma[i, :k[i]] == 0) and torch.all(sigma[i, k[i]:] == 1)
    # same generator, same sample
    torch.testing.assert_close(b, boundary_sample(logits, 0.1, torch.Generator().manual_seed(0)))


def test_poisson_prior_against_scipy():
    L, mid = 40, 17
    lp = poisson_log_prior(L, torch.tensor([mid, 5]), dtype=torch.float64)
    assert lp.shape == (2, L) and lp[:, 0].eq(-math.inf).all()
    for row, m in zip(lp, (mid, 5)):
        pmf = poisson.pmf(np.arange(1, L + 1), m + 1)  # segment length k = t + 1, lambda = midpoint + 1
        pmf[0] = 0
        np.testing.assert_allclose(row.exp().numpy(), pmf / pmf.sum(), rtol=1e-10, atol=1e-15)
    p = poisson_log_prior(300, 150, dtype=torch.float64).exp()[0]
    assert abs(float((p * torch.arange(300)).sum()) - 150) < 0.01
    with pytest.raises(ValueError, match="midpoint"):
        poisson_log_prior(20, 25)


def test_kl_codes_against_hand_computation():
    logits = torch.randn(3, 2, 6, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    want = 0.0
    for m, sl in enumerate((slice(0, 3), slice(3, 6))):
        for b in range(3):
            q = np.exp(logits[b, m, sl].numpy())
            q /= q.sum()
            want += np.sum(q * np.log(q / (1 / 3))) / 3
    np.testing.assert_allclose(float(kl_codes_uniform(logits)), want, rtol=1e-12)
    # without the phase split: uniform over all six codes
    q = torch.softmax(logits, -1).numpy()
    np.testing.assert_allclose(float(kl_codes_uniform(logits, phase_split=False)),
                               np.sum(q * np.log(q * 6)) / 3, rtol=1e-12)
    assert float(kl_codes_uniform(torch.zeros(2, 2, 6))) == pytest.approx(0.0, abs=1e-7)


def test_kl_codes_over_batch_is_the_kl_of_the_mean_usage():
    logits = torch.randn(4, 2, 6, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    want = 0.0
    for m, sl in enumerate((slice(0, 3), slice(3, 6))):
        q = torch.softmax(logits[:, m, sl], -1).numpy().mean(0)
        want += np.sum(q * np.log(q * 3))
    np.testing.assert_allclose(float(kl_codes_uniform(logits, over="batch")), want, rtol=1e-12)
    # deterministic codes cost nothing when the batch uses them evenly, and log 3 per segment if one code takes all
    even = torch.full((3, 2, 6), -1e3, dtype=torch.float64)
    even[torch.arange(3), 0, torch.arange(3)] = 0
    even[torch.arange(3), 1, 3 + torch.arange(3)] = 0
    assert float(kl_codes_uniform(even, over="batch")) == pytest.approx(0.0, abs=1e-9)
    assert float(kl_codes_uniform(even, over="trial")) == pytest.approx(2 * np.log(3), rel=1e-9)
    collapsed = torch.zeros(3, 2, 6, dtype=torch.float64)
    collapsed[:, 0, 0] = collapsed[:, 1, 3] = 1e3
    assert float(kl_codes_uniform(collapsed, over="batch")) == pytest.approx(2 * np.log(3), rel=1e-9)
    with pytest.raises(ValueError, match="over"):
        kl_codes_uniform(logits, over="marginal")


def test_code_entropy_is_log_k_minus_the_per_trial_kl():
    logits = torch.randn(5, 2, 8, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    want = np.log(4) - float(kl_codes_uniform(logits)) / 2  # two segments of four valid codes
    assert float(code_entropy(logits)) == pytest.approx(want, rel=1e-12)
    sure = torch.zeros(2, 2, 8, dtype=torch.float64)
    sure[:, 0, 1] = sure[:, 1, 6] = 1e3
    assert float(code_entropy(sure)) == pytest.approx(0.0, abs=1e-9)


def test_kl_boundary_against_hand_computation():
    L = 25
    logits = torch.randn(2, L, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    lp = poisson_log_prior(L, torch.tensor([10, 12]), dtype=torch.float64)
    want = 0.0
    for b in range(2):
        q = np.exp(logits[b, 1:].numpy())
        q /= q.sum()
        want += np.sum(q * (np.log(q) - lp[b, 1:].numpy())) / 2
    np.testing.assert_allclose(float(kl_boundary(logits, lp)), want, rtol=1e-12)
    assert float(kl_boundary(lp.clone(), lp)) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="steps"):
        kl_boundary(logits, lp[:, :-1])


def test_kl_of_a_usage_is_the_batch_kl_of_the_trials_that_make_it():
    logits = torch.randn(7, 1, 5, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    usage = torch.softmax(logits[:, 0], -1).mean(0).numpy()
    assert kl_usage_uniform(usage) == pytest.approx(float(kl_codes_uniform(logits, False, over="batch")), rel=1e-12)
    assert kl_usage_uniform(np.full(5, 0.2)) == pytest.approx(0.0, abs=1e-12)
    assert kl_usage_uniform([0.5, 0.5, 0, 0, 0]) == pytest.approx(math.log(2.5))  # unused codes: 0 log 0 = 0
    for bad in ([0.5, 0.6], [[0.5, 0.5]], [], [1.5, -0.5]):
        with pytest.raises(ValueError, match="one distribution over a segment's codes"):
            kl_usage_uniform(bad)

