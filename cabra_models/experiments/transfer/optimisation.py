"""Fitting a policy over a frozen network's task interface to a target: the policy's weights from its
logits (soft, or straight-through hard), how they enter the teacher and the student, the initial
logits (seeded noise, or the hand-built composition of the trained primitives), the Adam loop, and
the runs gathered as one labelled Dataset.

The package docstring (:mod:`cabra_models.experiments.transfer`) gives the protocol in full.
"""
from __future__ import annotations

import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
import xarray as xr
from tqdm.auto import tqdm

from cabra_analysis.dims import XY
from cabra_models.experiments.transfer.protocol import (
    TARGET_STEPS,
    VARIANTS,
    TransferConfig,
    check_target,
    check_variant,
    n_interfaces,
    network_kind,
    provenance,
    transfer_batch,
)
from cabra_models.plant.tasks import CUE_SLICE, OOD_TARGETS, RULE_SLICE, TrialBatch, get_task

__all__ = [
    "SEGMENT_SOURCES",
    "TransferRun",
    "composed_policy",
    "frozen",
    "interface_rollout",
    "optimise_policy",
    "policy_weights",
    "run_transfer",
    "source_interfaces",
    "transfer_dataset",
]


@dataclass
class TransferRun:
    """One configuration (network, target, variant) over its seeds."""

    loss: np.ndarray  # (S, n_steps+1) hand L1 of the policy after k updates
    hand: np.ndarray  # (S, L+1, 2) final hand path
    weights: np.ndarray  # (S, L, 10) final policy as applied (soft weights, or one-hot)
    seconds_per_step: float  # wall time of one optimisation step (all seeds together), mean over the run


@contextmanager
def frozen(net: torch.nn.Module) -> Iterator[torch.nn.Module]:
    """Within the block no parameter of ``net`` requires a gradient (restored after): gradients reach
    only the policy, and the fused kernels skip their weight gradients."""
    flags = [(p, p.requires_grad) for p in net.parameters()]
    try:
        for p, _ in flags:
            p.requires_grad_(False)
        yield net
    finally:
        for p, flag in flags:
            p.requires_grad_(flag)


def policy_weights(logits: torch.Tensor, tau: float, variant: str) -> torch.Tensor:
    """The applied policy (..., K) from logits: softmax at ``tau`` ("soft"), or the argmax one-hot in
    the forward with the softmax's gradient ("hard", straight-through).

    Example
    -------
    >>> theta = torch.tensor([[0.1, 0.3, -0.2]], requires_grad=True)
    >>> policy_weights(theta, 0.5, "hard").tolist()
    [[0.0, 1.0, 0.0]]
    """
    p = torch.softmax(logits / tau, -1)
    if check_variant(variant) == "soft":
        return p
    hard = F.one_hot(logits.argmax(-1), logits.shape[-1]).to(p.dtype)
    return hard + (p - p.detach())  # forward exactly one-hot: p - p is 0


def _expand_span(w: torch.Tensor, batch: TrialBatch) -> torch.Tensor:
    """Movement-span weights (S, T, K) held to the whole trial (S, L, K): first row before, last after."""
    go, T, L = batch.go_step, batch.movement_steps, batch.n_steps
    return torch.cat([w[:, :1].expand(-1, go, -1), w, w[:, -1:].expand(-1, L - go - T, -1)], 1)


def _phase_mask(batch: TrialBatch, K: int, dtype: torch.dtype) -> torch.Tensor:
    """(L, K) additive logit mask: codes 0..4 on the extension segments (and before), 5..9 on the
    retractions (and the hold), as the student's training phase split."""
    L, go, seg = batch.n_steps, batch.go_step, batch.movement_steps // 4
    ret = torch.zeros(L, dtype=torch.bool)
    for k in range(4):
        if k % 2:
            ret[go + k * seg: go + (k + 1) * seg] = True
    ret[go + 4 * seg:] = True
    mask = torch.zeros(L, K, dtype=dtype)
    half = K // 2
    mask[ret, :half] = float("-inf")
    mask[~ret, half:] = float("-inf")
    return mask


def interface_rollout(net, batch: TrialBatch, w: torch.Tensor, *, fused: bool = True) -> torch.Tensor:
    """The hand (B, L+1, 2) of ``net`` over ``batch`` with interface weights ``w`` (B, L, K).

    Teacher: ``w`` replaces the rule columns of the task inputs as read. Student: ``w`` weights its
    adapters, the decoder reading the batch's cues as read (see the package docstring).

    Example
    -------
    >>> from cabra_models.networks.teacher import Teacher, TeacherConfig
    >>> from cabra_models.plant.tasks import ood_batch
    >>> batch = ood_batch("two_petal", [0.0])
    >>> w = torch.full((1, batch.n_steps, 10), 0.1)
    >>> interface_rollout(Teacher(TeacherConfig(n_hidden=8)), batch, w).shape
    torch.Size([1, 301, 2])
    """
    kind = network_kind(net)
    read = batch.inputs_as_read.to(w.dtype)  # (B, L, 14)
    K = n_interfaces(net)
    if w.shape != read.shape[:2] + (K,):
        raise ValueError(f"w: expected shape {tuple(read.shape[:2]) + (K,)}, got {tuple(w.shape)}")
    if kind == "teacher":
        task_inputs = torch.cat([w, read[..., RULE_SLICE.stop:]], -1)  # (B, L, 14): policy, then the cues
        return net.rollout(batch, task_inputs=task_inputs, noise=False).hand
    return net.decode_weights(read[..., CUE_SLICE], w, fused=fused).hand


#: the training task and half (0 extension, 1 retraction) each out-of-distribution segment is taken
#: from (:func:`cabra_models.plant.tasks.ood_path`)
SEGMENT_SOURCES: dict[str, tuple[str, int]] = {
    "straight_out": ("FullReach", 0), "straight_back": ("FullReach", 1), "clk_out": ("FullCircleClk", 0),
    "clk_back": ("FullCircleClk", 1), "cclk_back": ("FullCircleCClk", 1), "fig8_out": ("Figure8", 0),
    "fig8inv_out": ("Figure8Inv", 0)}


def source_interfaces(net, code_pairs: Mapping[str, Sequence[int]] | None = None) -> dict[tuple[str, int], int]:
    """(task, half) -> the interface that drives it: the task's rule for the teacher (both halves), the
    natural (extension, retraction) code pair for the student (``code_pairs``: task -> pair, e.g. from
    the shipped evaluation)."""

    if network_kind(net) == "teacher":
        return {(t, h): get_task(t).rule for t, _ in SEGMENT_SOURCES.values() for h in (0, 1)}
    if code_pairs is None:
        raise ValueError("a student's composed policy needs its natural code pairs (task -> (ext, ret))")
    return {(t, h): int(code_pairs[t][h]) for t in code_pairs for h in (0, 1)}


def composed_policy(target: str, interfaces: Mapping[tuple[str, int], int], batch: TrialBatch, K: int) -> torch.Tensor:
    """(L, K) one-hot: each segment's source interface over its steps, the first segment's before the
    movement and the last one's over the hold: the hand-built composition of the trained primitives.

    Example
    -------
    >>> from cabra_models.networks.teacher import Teacher, TeacherConfig
    >>> from cabra_models.plant.tasks import ood_batch
    >>> b = ood_batch("two_petal", [0.0])
    >>> w = composed_policy("two_petal", source_interfaces(Teacher(TeacherConfig(n_hidden=8))), b, 10)
    >>> w[[0, 100, 150, 200, 250, 299]].argmax(-1).tolist()   # delay, the 4 segments, the hold
    [5, 5, 6, 6, 5, 5]
    """
    go, seg = batch.go_step, batch.movement_steps // 4
    idx = torch.empty(batch.n_steps, dtype=torch.long)
    for k, name in enumerate(OOD_TARGETS[check_target(target)]):
        code = interfaces[SEGMENT_SOURCES[name]]
        a = 0 if k == 0 else go + k * seg
        idx[a:] = code
    return F.one_hot(idx, K).to(batch.task_inputs.dtype)


def _seed_logits(seeds: Sequence[int], rows: int, K: int, std: float, dtype: torch.dtype) -> torch.Tensor:
    """(S, rows, K) initial logits, seed s drawn from its own generator (the same whatever the batch)."""
    out = [torch.randn(rows, K, generator=torch.Generator().manual_seed(int(s)), dtype=torch.float64)
           for s in seeds]
    return (torch.stack(out) * std).to(dtype)


def optimise_policy(net, target: str, *, variant: str = "soft", seeds: Sequence[int] = range(5),
                    config: TransferConfig = TransferConfig(), progress: bool = True,
                    bar=None, code_pairs: Mapping[str, Sequence[int]] | None = None) -> TransferRun:
    """Optimise the transfer policy of frozen ``net`` to ``target`` for every seed (one batch).

    Parameters
    ----------
    net : Teacher or Student
        Frozen during the run (its parameters' ``requires_grad`` restored after).
    target : "two_petal" or "butterfly"
    variant : "soft" or "hard" (straight-through)
    seeds : initialisation seeds, one batch row each
    config : TransferConfig
    progress : a tqdm bar over the optimisation steps (ignored when ``bar`` is given)
    bar : an outer tqdm bar to advance by one per step instead
    code_pairs : a student's natural (extension, retraction) code per task, for ``config.init="composed"``

    Returns
    -------
    TransferRun

    Example
    -------
    >>> from cabra_models.networks.teacher import Teacher, TeacherConfig
    >>> run = optimise_policy(Teacher(TeacherConfig(n_hidden=8)), "two_petal", seeds=[0, 1],
    ...                       config=TransferConfig(steps=2), progress=False)
    >>> run.loss.shape, run.hand.shape, run.weights.shape        # (S, steps+1), (S, L+1, 2), (S, L, 10)
    ((2, 3), (2, 301, 2), (2, 300, 10))
    """
    kind = network_kind(net)
    check_variant(variant)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must not be empty")
    dtype = config.torch_dtype
    n_steps = config.n_steps(target)
    batch = transfer_batch(target, len(seeds), config)
    goal = batch.target  # (S, L+1, 2)
    rows = batch.movement_steps if config.policy_span == "movement" else batch.n_steps
    logits = _seed_logits(seeds, rows, n_interfaces(net), config.init_std, dtype)
    if config.init == "composed":
        start = composed_policy(target, source_interfaces(net, code_pairs), batch, n_interfaces(net))
        if config.policy_span == "movement":
            start = start[batch.go_step:batch.go_step + batch.movement_steps]
        logits = logits + config.init_scale * start.to(dtype)
    logits.requires_grad_()
    mask = _phase_mask(batch, n_interfaces(net), dtype) if (kind == "student" and config.student_phase_mask) else None
    if mask is not None and config.policy_span == "movement":
        mask = mask[batch.go_step:batch.go_step + batch.movement_steps]
    opt = torch.optim.Adam([logits], lr=config.lr)
    losses = np.full((len(seeds), n_steps + 1), np.nan)
    own_bar = bar is None and progress
    if own_bar:
        bar = tqdm(total=n_steps, desc=f"{kind} {target} {variant}", leave=False)

    def forward(grad: bool):
        with torch.set_grad_enabled(grad):
            theta = logits if mask is None else logits + mask
            w = policy_weights(theta, config.tau, variant)
            w_trial = _expand_span(w, batch) if config.policy_span == "movement" else w
            hand = interface_rollout(net, batch, w_trial, fused=config.student_fused)
            per_seed = (hand - goal).abs().sum(-1).mean(-1)  # (S,) hand_l1 of each row
        return per_seed, hand, w_trial

    elapsed = 0.0
    with frozen(net):
        for k in range(n_steps):
            t0 = time.perf_counter()
            per_seed, _, _ = forward(True)
            opt.zero_grad(set_to_none=True)
            per_seed.sum().backward()  # summed: each seed's logits get its own loss's gradient
            opt.step()
            elapsed += time.perf_counter() - t0
            losses[:, k] = per_seed.detach().double().numpy()
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"L1 {losses[:, k].mean():.4f}", refresh=False)
        per_seed, hand, w = forward(False)
    if own_bar:
        bar.close()
    losses[:, n_steps] = per_seed.double().numpy()
    return TransferRun(loss=losses, hand=hand.detach().double().numpy(), weights=w.detach().double().numpy(),
                       seconds_per_step=elapsed / max(n_steps, 1))


def run_transfer(networks: Mapping[str, object], *, targets: Sequence[str] = tuple(TARGET_STEPS),
                 variants: Sequence[str] = VARIANTS, seeds: Sequence[int] = range(5),
                 config: TransferConfig = TransferConfig(), progress: bool = True,
                 code_pairs: Mapping[str, Sequence[int]] | None = None) -> xr.Dataset:
    """Every (network, target, variant) over ``seeds``, as one labelled Dataset (:func:`transfer_dataset`).

    Parameters
    ----------
    networks : {"teacher": Teacher, "student": Student} (either or both; names are the keys)
    code_pairs : the student's natural code pairs, for ``config.init="composed"``

    Example
    -------
    >>> from cabra_models.networks.teacher import Teacher, TeacherConfig
    >>> ds = run_transfer({"teacher": Teacher(TeacherConfig(n_hidden=8))}, targets=["two_petal"],
    ...                   variants=["hard"], seeds=[0], config=TransferConfig(steps=1), progress=False)
    >>> ds["loss"].dims
    ('network', 'target', 'variant', 'seed', 'step')
    """
    total = len(networks) * len(variants) * sum(config.n_steps(t) for t in targets)
    runs: dict[tuple[str, str, str], TransferRun] = {}
    with tqdm(total=total, desc="transfer", disable=not progress) as bar:
        for name, net in networks.items():
            for target in targets:
                for variant in variants:
                    bar.set_description(f"{name} {target} {variant}")
                    runs[name, target, variant] = optimise_policy(net, target, variant=variant, seeds=seeds,
                                                                  config=config, progress=False, bar=bar,
                                                                  code_pairs=code_pairs)
    return transfer_dataset(runs, networks, seeds=seeds, config=config)


def transfer_dataset(runs: Mapping[tuple[str, str, str], TransferRun], networks: Mapping[str, object], *,
                     seeds: Sequence[int], config: TransferConfig) -> xr.Dataset:
    """The runs as one xarray Dataset: dims network, target, variant, seed, step, sample, trial_step,
    interface, xy; NaN past a target's last step; provenance in attrs
    (:func:`~cabra_models.experiments.transfer.provenance`)."""
    names = list(dict.fromkeys(k[0] for k in runs))
    targets = list(dict.fromkeys(k[1] for k in runs))
    variants = list(dict.fromkeys(k[2] for k in runs))
    S = len(seeds)
    n_max = max(config.n_steps(t) for t in targets)
    L = transfer_batch(targets[0], 1, config).n_steps
    shape = (len(names), len(targets), len(variants), S)
    loss = np.full(shape + (n_max + 1,), np.nan, dtype=np.float32)
    hand = np.full(shape + (L + 1, 2), np.nan, dtype=np.float32)
    K = max(n_interfaces(networks[n]) for n in names)
    weights = np.full(shape + (L, K), np.nan, dtype=np.float32)  # NaN past a network's own width
    sec = np.full(shape[:3], np.nan)
    for (n, t, v), run in runs.items():
        i = (names.index(n), targets.index(t), variants.index(v))
        loss[i][:, :run.loss.shape[1]] = run.loss
        hand[i], sec[i] = run.hand, run.seconds_per_step
        weights[i][..., :run.weights.shape[-1]] = run.weights
    goal = np.stack([transfer_batch(t, 1, config).target[0].numpy()
                     for t in targets])  # (target, L+1, 2)
    attrs = provenance({n: networks[n] for n in names}, targets=targets, variants=variants, seeds=seeds,
                       config=config)
    return xr.Dataset(
        {"loss": (("network", "target", "variant", "seed", "step"), loss),
         "hand": (("network", "target", "variant", "seed", "sample", XY), hand),
         "weights": (("network", "target", "variant", "seed", "trial_step", "interface"), weights),
         "seconds_per_step": (("network", "target", "variant"), sec),
         "target_path": (("target", "sample", XY), goal.astype(np.float32))},
        coords={"network": names, "target": targets, "variant": variants, "seed": [int(s) for s in seeds],
                "step": np.arange(n_max + 1), "sample": np.arange(L + 1), "trial_step": np.arange(L),
                "interface": np.arange(K), XY: ["x", "y"]},
        attrs=attrs)
