"""The fused closed loop against the plain-torch reference: every output's gradient, float32, errors."""
from __future__ import annotations

import pytest
import torch

from cabra_models.networks.teacher import Teacher, TeacherConfig
from cabra_models.plant.tasks import make_batch


def _weighted_loss_grads(model, batch, fused, weights):
    """Gradients of a random linear functional of every rollout output (hand, hidden, activation,
    excitation), so that each output's gradient path of the fused loop is exercised (the teacher's
    loss leaves the excitations out)."""
    out = model.rollout(batch, generator=torch.Generator().manual_seed(1), fused=fused)
    loss = sum((getattr(out, name) * w).sum() for name, w in weights.items())
    model.zero_grad()
    loss.backward()
    return out, {k: p.grad.clone() for k, p in model.named_parameters()}


@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-8), (torch.float32, 1e-4)])
def test_every_output_gradient_equals_the_reference(dtype, tol):
    # Random weights on every sample make large, rough gradients: in float64 the reference and
    # the fused loop (this one and the one before it alike) agree to ~1e-9 relative, not ~1e-12.
    torch.manual_seed(0)
    model = Teacher(TeacherConfig(n_hidden=20)).to(dtype)
    batch = make_batch("Figure8", 3, movement_steps=60, delay_steps=20, seed=2)
    ref_out = model.rollout(batch, noise=False, fused=False)
    gen = torch.Generator().manual_seed(3)
    weights = {name: torch.randn(getattr(ref_out, name).shape, generator=gen, dtype=dtype)
               for name in ("hand", "hidden", "activation", "excitation")}
    _, ref = _weighted_loss_grads(model, batch, False, weights)
    _, got = _weighted_loss_grads(model, batch, True, weights)
    for name in ref:
        assert ((got[name] - ref[name]).abs().max() / ref[name].abs().max()) < tol, name


def test_float32_rollout_is_bitwise_reproducible_and_close_to_the_reference():
    torch.manual_seed(0)
    model = Teacher(TeacherConfig(n_hidden=24))
    batch = make_batch("HalfCircleClk", 3, movement_steps=80, delay_steps=25, seed=0)
    a = model.rollout(batch, generator=torch.Generator().manual_seed(1))
    b = model.rollout(batch, generator=torch.Generator().manual_seed(1))
    ref = model.rollout(batch, generator=torch.Generator().manual_seed(1), fused=False)
    for name in ("hand", "hidden", "activation", "excitation", "inputs"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
        torch.testing.assert_close(getattr(a, name), getattr(ref, name), rtol=0, atol=1e-5)


def test_non_finite_excitations_raise():
    model = Teacher(TeacherConfig(n_hidden=12))
    with torch.no_grad():
        model.readout.bias[2] = float("nan")
    batch = make_batch("HalfReach", 2, movement_steps=40, delay_steps=20, seed=0)
    with pytest.raises(ValueError, match=rf"produced {2 * batch.n_steps} non-finite muscle excitation"):
        model.rollout(batch)
