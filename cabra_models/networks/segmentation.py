"""CompILE pieces for the CABRA student: Gumbel sampling, the phase mask, segment masks, priors, KLs.

Kipf et al. (ICML 2019, ``tkipf/compile``) segment a trajectory with a boundary distribution over
time and give each segment a discrete code. CABRA uses M = 2 segments (extension, retraction), a
phase split of the K codes (codes ``0..K/2-1`` for segment 0, ``K/2..K-1`` for segment 1, by hard
masking of the invalid logits), and a Poisson boundary prior centred on the movement midpoint.

Conventions (time axis of L decoder steps, ``b`` one boundary distribution over steps)::

    sigma[t]   = sum_{tau <= t} b[tau]        soft "segment 1 has begun" mask, (B, L)
    s_0[t]     = 1 - sigma[t]                 segment 0 (the boundary step belongs to segment 1)
    s_1[t]     = sigma[t]

Every function is small, deterministic given its generator, and tested in
``tests/test_segmentation.py``.

Example
-------
>>> import torch
>>> logits = torch.zeros(2, 2, 4)                        # (B, M, K)
>>> masked = phase_mask_logits(logits)
>>> z = straight_through_gumbel(masked, 0.1, generator=torch.Generator().manual_seed(0))
>>> z[:, 0, 2:].abs().sum().item(), z[:, 1, :2].abs().sum().item()   # the other phase never picked
(0.0, 0.0)
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = [
    "boundary_sample",
    "code_entropy",
    "gumbel_noise",
    "kl_boundary",
    "kl_codes_uniform",
    "kl_usage_uniform",
    "phase_mask",
    "phase_mask_logits",
    "poisson_log_prior",
    "segment_mask",
    "straight_through_gumbel",
]

_EPS = 1e-10


def gumbel_noise(shape: tuple[int, ...], generator: torch.Generator | None = None,
                 dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Standard Gumbel noise ``-log(-log U)`` of ``shape`` from an explicit generator.

    Example
    -------
    >>> gumbel_noise((3,), torch.Generator().manual_seed(0)).shape
    torch.Size([3])
    """
    u = torch.rand(shape, generator=generator, dtype=dtype).clamp_(_EPS, 1 - _EPS)
    return -torch.log(-torch.log(u))


def phase_mask(n_codes: int, n_segments: int = 2, phase_split: bool = True) -> torch.Tensor:
    """Boolean (M, K) table of the codes each segment may use.

    With ``phase_split`` segment m owns codes ``[m K/M, (m+1) K/M)``; without it every code is valid
    in every segment (the K = 1 ablation).

    Example
    -------
    >>> phase_mask(4).int().tolist()
    [[1, 1, 0, 0], [0, 0, 1, 1]]
    """
    if not phase_split:
        return torch.ones(n_segments, n_codes, dtype=torch.bool)
    if n_codes % n_segments:
        raise ValueError(f"the phase split needs K divisible by M={n_segments} segments, got K={n_codes}")
    per = n_codes // n_segments
    mask = torch.zeros(n_segments, n_codes, dtype=torch.bool)
    for m in range(n_segments):
        mask[m, m * per:(m + 1) * per] = True
    return mask


def phase_mask_logits(logits: torch.Tensor, phase_split: bool = True) -> torch.Tensor:
    """Set the logits of codes invalid for each segment to ``-inf``.

    Parameters
    ----------
    logits : tensor (B, M, K)
        Code logits per segment.

    Example
    -------
    >>> phase_mask_logits(torch.zeros(1, 2, 2))[0].tolist()
    [[0.0, -inf], [-inf, 0.0]]
    """
    if logits.ndim != 3:
        raise ValueError(f"code logits must be (batch, segments, codes), got shape {tuple(logits.shape)}")
    valid = phase_mask(logits.shape[2], logits.shape[1], phase_split).to(logits.device)  # (M, K)
    return logits.masked_fill(~valid, -math.inf)


def straight_through_gumbel(logits: torch.Tensor, tau: float, generator: torch.Generator | None = None,
                            hard_eval: bool = False, tau_grad: float | None = None) -> torch.Tensor:
    """Straight-through Gumbel-softmax over the last axis: one-hot forward, soft gradient.

    ``y = onehot(argmax(y_soft)) - y_soft.detach() + y_soft`` with
    ``y_soft = softmax((logits + g) / tau)``. ``hard_eval=True`` returns ``onehot(argmax logits)``
    without noise (evaluation). ``-inf`` logits (masked codes) are never chosen.

    ``tau_grad`` (default ``tau``) sets the temperature of the soft sample the gradient flows
    through; the forward one-hot sample is the same for every temperature (the argmax of
    ``logits + g``). At a low ``tau`` the soft sample is itself nearly one-hot and its Jacobian
    nearly zero, except on draws where two codes nearly tie.

    Example
    -------
    >>> y = straight_through_gumbel(torch.randn(5, 3), 0.5, torch.Generator().manual_seed(0))
    >>> y.sum(-1).tolist()
    [1.0, 1.0, 1.0, 1.0, 1.0]
    """
    if hard_eval:
        return F.one_hot(logits.argmax(-1), logits.shape[-1]).to(logits.dtype)
    perturbed = logits + gumbel_noise(logits.shape, generator, logits.dtype)
    y_soft = torch.softmax(perturbed / (tau if tau_grad is None else tau_grad), -1)
    hard = F.one_hot(perturbed.argmax(-1), logits.shape[-1]).to(logits.dtype)
    return hard - y_soft.detach() + y_soft


def boundary_sample(logits: torch.Tensor, tau: float, generator: torch.Generator | None = None,
                    hard_eval: bool = False) -> torch.Tensor:
    """Boundary distribution over time: Gumbel-softmax sample (training) or one-hot argmax (evaluation).

    Parameters
    ----------
    logits : tensor (B, L)
        Per-step boundary logits; step 0 is excluded (a segment has at least one step).
    tau : float
        Temperature; low values give a near one-hot sample.

    Returns
    -------
    tensor (B, L), rows summing to 1, zero at step 0.

    Example
    -------
    >>> b = boundary_sample(torch.zeros(2, 6), 0.1, torch.Generator().manual_seed(0))
    >>> b.shape, b[:, 0].tolist()
    (torch.Size([2, 6]), [0.0, 0.0])
    """
    if logits.ndim != 2 or logits.shape[1] < 2:
        raise ValueError(f"boundary logits must be (batch, time >= 2), got shape {tuple(logits.shape)}")
    logits = logits.clone()
    logits[:, 0] = -math.inf
    if hard_eval:
        return F.one_hot(logits.argmax(-1), logits.shape[-1]).to(logits.dtype)
    return torch.softmax((logits + gumbel_noise(logits.shape, generator, logits.dtype)) / tau, -1)


def segment_mask(b: torch.Tensor) -> torch.Tensor:
    """sigma[t] = sum_{tau <= t} b[tau]: near 0 in segment 0, near 1 from the boundary step on.

    Example
    -------
    >>> segment_mask(torch.tensor([[0.0, 0.0, 1.0, 0.0]])).tolist()
    [[0.0, 0.0, 1.0, 1.0]]
    """
    return torch.cumsum(b, -1).clamp(0.0, 1.0)


def poisson_log_prior(n_steps: int, midpoint: torch.Tensor | int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Log prior over the boundary step: a Poisson over segment length, centred on ``midpoint``.

    ``log p_t = log_softmax_t(k log lam - lam - log k!)`` with ``k = t + 1`` (the length of segment 0
    if the boundary is at step t) and ``lam = midpoint + 1``, so the mean boundary step is the
    midpoint; step 0 is excluded (``-inf``) and the rest renormalised over ``t = 1..L-1``.

    Parameters
    ----------
    n_steps : int
        L.
    midpoint : int or tensor (B,)
        Per-trial step of the movement turn.

    Returns
    -------
    tensor (B, L) (or (1, L) for an int midpoint).

    Example
    -------
    >>> p = poisson_log_prior(300, 150).exp()
    >>> int(p.argmax()), round(float((p * torch.arange(300)).sum()), 1)
    (149, 150.0)
    """
    mid = torch.as_tensor(midpoint, dtype=torch.float64).reshape(-1, 1)  # (B, 1)
    if not (mid >= 1).all() or not (mid < n_steps - 1).all():
        raise ValueError(f"midpoint must lie in [1, {n_steps - 2}] for {n_steps} steps, got {mid.flatten().tolist()[:4]}")
    lam = mid + 1
    k = torch.arange(1, n_steps + 1, dtype=torch.float64)[None]  # (1, L)
    logp = k * torch.log(lam) - lam - torch.lgamma(k + 1)
    logp[:, 0] = -math.inf
    return torch.log_softmax(logp, -1).to(dtype)


def kl_codes_uniform(logits: torch.Tensor, phase_split: bool = True, *, over: str = "trial") -> torch.Tensor:
    """KL(q || uniform over the valid codes), summed over segments.

    ``q = softmax`` of the (unmasked) logits restricted to each segment's valid codes;
    ``KL = sum_i q_i log q_i + log K_valid``.

    Parameters
    ----------
    logits : tensor (B, M, K)
    over : {"trial", "batch"}
        ``"trial"`` (CompILE's prior): the KL of each trial's q, averaged over the batch; it is
        smallest when every trial's codes are equally likely, whatever the trial.
        ``"batch"``: the KL of the batch-mean q (the marginal code usage); it is zero for
        deterministic codes as long as the batch uses the valid codes equally.

    Example
    -------
    >>> kl_codes_uniform(torch.zeros(3, 2, 4)).item()                # uniform: no divergence
    0.0
    >>> one_to_one = torch.eye(2).repeat(1, 2).reshape(2, 2, 2) * 50   # trial i picks code i
    >>> round(kl_codes_uniform(one_to_one, False, over="batch").item(), 6)
    0.0
    """
    if over not in ("trial", "batch"):
        raise ValueError(f'over must be "trial" or "batch", got {over!r}')
    total = logits.new_zeros(())
    for lq in _valid_log_q(logits, phase_split):  # (B, K_valid)
        if over == "batch":
            lq = torch.logsumexp(lq, 0, keepdim=True) - math.log(lq.shape[0])  # log of the batch-mean q
        total = total + _mean_kl_to_uniform(lq)
    return total


def _mean_kl_to_uniform(log_q: torch.Tensor) -> torch.Tensor:
    """KL(q || uniform) over the last axis from log q, ``sum_i q_i log q_i + log K``, averaged over rows."""
    return (log_q.exp() * log_q).sum(-1).mean() + math.log(log_q.shape[-1])


def kl_usage_uniform(usage) -> float:
    """The batch KL_z term of one segment's code usage: KL(usage || uniform over its codes), nats.

    ``usage`` is the marginal code distribution over a segment's valid codes (the batch-mean q that
    :func:`kl_codes_uniform` with ``over="batch"`` penalises, or code counts normalised to sum to 1);
    codes it never uses contribute nothing (``0 log 0 = 0``).

    Example
    -------
    >>> abs(kl_usage_uniform([0.2] * 5)) < 1e-12                  # every code equally: nothing
    True
    >>> round(kl_usage_uniform([0.5, 0.5, 0, 0, 0]), 6) == round(math.log(2.5), 6)   # two of five
    True
    """
    q = torch.as_tensor(usage, dtype=torch.float64)
    if q.ndim != 1 or q.numel() == 0 or bool((q < 0).any()) or abs(float(q.sum()) - 1) > 1e-6:
        raise ValueError(f"kl_usage_uniform: expected one distribution over a segment's codes (1-D, "
                         f"non-negative, summing to 1), got shape {tuple(q.shape)} summing to {float(q.sum()):g}")
    return float(_mean_kl_to_uniform(torch.where(q > 0, q.log(), torch.zeros_like(q))))


def _valid_log_q(logits: torch.Tensor, phase_split: bool):
    """Per segment, each trial's log code distribution over that segment's valid codes, (B, K_valid)."""
    B, M, K = logits.shape
    valid = phase_mask(K, M, phase_split)
    return [torch.log_softmax(logits[:, m, valid[m]], -1) for m in range(M)]


def code_entropy(logits: torch.Tensor, phase_split: bool = True) -> torch.Tensor:
    """Mean entropy (nats) of a trial's code distribution over its valid codes, averaged over segments.

    ``log K_valid`` for flat logits, 0 for deterministic codes: how decided the encoder is.

    Example
    -------
    >>> round(code_entropy(torch.zeros(3, 2, 4)).item(), 4)  # log 2
    0.6931
    """
    segments = _valid_log_q(logits, phase_split)
    return -sum((lq.exp() * lq).sum(-1).mean() for lq in segments) / len(segments)


def kl_boundary(logits: torch.Tensor, log_prior: torch.Tensor) -> torch.Tensor:
    """KL(q_b || Poisson prior) of the boundary distribution ``q_b = softmax(logits)`` (step 0 excluded).

    Parameters
    ----------
    logits : tensor (B, L)
    log_prior : tensor (B, L) or (1, L), from :func:`poisson_log_prior`

    Example
    -------
    >>> lp = poisson_log_prior(20, 10)
    >>> float(kl_boundary(lp.expand(2, -1).clone(), lp)) < 1e-6     # q equal to the prior
    True
    """
    if logits.shape[-1] != log_prior.shape[-1]:
        raise ValueError(f"boundary logits have {logits.shape[-1]} steps, the prior {log_prior.shape[-1]}")
    logits = logits.clone()
    logits[:, 0] = -math.inf
    lq = torch.log_softmax(logits[:, 1:], -1)  # (B, L-1)
    return (lq.exp() * (lq - log_prior[:, 1:])).sum(-1).mean()
