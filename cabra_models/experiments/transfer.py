"""Compositional transfer: a policy over a frozen network's task interface, optimised to a new path.

The paper's transfer test (§4.4, App. A.4 "Transfer optimization"). A network is frozen and a
logit matrix ``theta`` (S, L, 10), one row of L steps per initialisation seed, is optimised so that
the hand follows an out-of-distribution target (:func:`cabra_models.plant.tasks.ood_path`: "two_petal",
"butterfly")::

    soft:  w_t = softmax(theta_t / tau)                               (S, L, 10), tau = 0.5
    hard:  w_t = onehot(argmax theta_t) + p_t - stopgrad(p_t),  p_t = softmax(theta_t / tau)
           (the forward is the one-hot; the gradient is the softmax's: straight-through)
    loss = sum_s hand_L1(rollout(w_s), target)                       Adam(theta), lr 0.1

350 optimisation steps for the two-petal target, 600 for the butterfly, the same optimiser, target,
initialisation (``theta = 0 + N(0, 0.01^2)``, seeded) and evaluation for both networks. The S seeds
are optimised as one batch: each row's rollout depends on its own logits only, Adam is
elementwise and the per-seed losses are *summed* (not averaged), so each row follows exactly
the run it would follow alone (``tests/test_transfer.py`` checks this against separate runs).

What each network reads during transfer
---------------------------------------
One trial of :func:`cabra_models.plant.tasks.ood_batch` (direction ``phi = 0``, delay D = 50, T = 200:
L = 300 steps, stable [0, 25), delay [25, 75), movement [75, 275), hold [275, 300)), the inputs of
a full task with a 200-step movement, i.e. of the student's compound trials. Each network reads
the task inputs with the one-step lag it was trained with (``TrialBatch.inputs_as_read``: at
step k the row of step ``max(k - 1, 0)``):

- speed ``1 - 200/300 = 1/3`` from step 25 (26 as read), 0 before;
- go cue 1 from step 75 (76 as read), 0 before;
- visual target at the reach target ``x0 + (0.25, 0)`` from step 25 (26 as read), 0 before;
- its own arm's feedback (fingertip, fibre lengths and velocities), in closed loop;
- no noise (the teacher's state and input noise are off; the student's decoder has none).

The policy then enters as follows:

- **teacher**: ``w_t`` replaces the ten rule one-hot columns (``tasks.RULE_SLICE``) of the task
  inputs as read at step t (``Teacher.rollout(batch, task_inputs=..., noise=False)``); the cue
  columns (``tasks.CUE_SLICE``) are those above.
- **student**: ``Delta(h_t) = sum_k w_t[k] Delta_k(h_t)`` over all ten adapters, no phase mask
  and no segments (``Student.decode_weights``); its decoder reads the same four cue columns as
  read, ``batch.inputs_as_read[..., CUE_SLICE]``, exactly as
  :func:`cabra_models.experiments.rollout.record_demonstrations` builds a demonstration's cues from what the
  teacher read. Its encoder takes no part.

The policy covers every step of the trial (``policy_span="trial"``), not only the movement: in
training both networks always read a rule (the teacher, constant over the trial) or a code (the
student: the extension code through stable, delay and the first half of the movement), so each
step of preparation reads an interface setting they know; with ``policy_span="movement"`` the
policy has T = 200 rows and the steps before the movement read its first row, the hold its last
(the README gives what that changes).

The loss is the hand L1 (|dx| + |dy|, :func:`cabra_models.networks.teacher.hand_l1`) over the whole trial
(the reset sample and the L steps; home before the movement, the path during it, its last point
during the hold), as both networks were trained. The loss curve holds the loss of the policy after
k updates, k = 0 .. n_steps; "final" is its last entry (the policy after all updates), whose hand
path and weights are kept.

The student's rollout runs ``Student.decode_weights`` through plain autograd by default
(``student_fused=False``): with all ten adapters weighted at every step, the fused kernel, which
runs each slot's adapter as its own pair of matmuls, was slower per optimisation step than the
plain loop's one (B, H) x (H, 10 H) product in every measurement here (README); the two agree to
1e-9 in float64 (``tests/test_transfer.py``), ``student_fused=True`` takes the kernel.

Diagnostics, not the paper's protocol (each a :class:`TransferConfig` field, so a flag of
``python -m cabra_models transfer``): ``student_phase_mask`` (codes 0-4 on the extension
segments and before them, 5-9 on the retractions and the hold); ``init="composed"`` (the logits
start at ``init_scale`` on each segment's source interface: the rule of the task it is taken
from, or the student's natural code for it; ``steps=0`` with a large scale and the hard variant
evaluates that hand-built composition itself); ``segment_steps`` (each segment stretched to that
many steps: the OOD segments last 50 steps, half of a compound trial's 100-step extension or
retraction, so the primitives must run twice as fast as trained); ``init_std`` (larger initial
noise makes the seeds real restarts).

Example
-------
>>> from cabra_models.networks.teacher import Teacher, TeacherConfig
>>> net = Teacher(TeacherConfig(n_hidden=8))
>>> run = optimise_policy(net, "two_petal", seeds=[0, 1], config=TransferConfig(steps=2), progress=False)
>>> run.loss.shape, run.hand.shape, run.weights.shape        # (S, steps+1), (S, L+1, 2), (S, L, 10)
((2, 3), (2, 301, 2), (2, 300, 10))
"""
from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from cabra_models import __version__
from cabra_models.networks.student import Student
from cabra_models.networks.teacher import Teacher
from cabra_models.persistence.checkpoint import weights_hash
from cabra_models.persistence.zoo import DATA_DIR
from cabra_models.plant.tasks import (
    CUE_SLICE,
    FULL_TASKS,
    N_RULES,
    OOD_SEGMENT_STEPS,
    OOD_TARGETS,
    RULE_SLICE,
    TASK_NAMES,
    TrialBatch,
    get_task,
    ood_batch,
)

__all__ = [
    "NETWORKS",
    "recorded_parts",
    "SEGMENT_SOURCES",
    "TARGET_STEPS",
    "TRANSFER_DIR",
    "TRANSFER_FILE",
    "VARIANTS",
    "TransferConfig",
    "TransferRun",
    "composed_policy",
    "drop_networks",
    "frozen",
    "interface_rollout",
    "load_transfer",
    "merge_conflict",
    "merge_transfer",
    "n_interfaces",
    "network_kind",
    "optimise_policy",
    "policy_weights",
    "run_identity",
    "run_transfer",
    "save_transfer",
    "smooth_curve",
    "source_interfaces",
    "summarise",
    "transfer_batch",
    "transfer_dataset",
]

#: optimisation steps per target (the paper's)
TARGET_STEPS: dict[str, int] = {"two_petal": 350, "butterfly": 600}
VARIANTS = ("soft", "hard")
NETWORKS = ("teacher", "student")
N_INTERFACES = N_RULES  # ten rules for the teacher, ten codes for the student
#: the shipped results (the zoo's data folder, :data:`cabra_models.persistence.zoo.DATA_DIR`)
TRANSFER_DIR = DATA_DIR / "transfer"
TRANSFER_FILE = TRANSFER_DIR / "transfer.nc"
COMMAND = "python -m cabra_models transfer --out data/transfer/transfer.nc"


@dataclass(frozen=True)
class TransferConfig:
    """The transfer protocol (the paper's values, and ours where it is silent; see the module docstring).

    Example
    -------
    >>> TransferConfig().tau, TransferConfig().n_steps("butterfly")
    (0.5, 600)
    """

    tau: float = 0.5  # softmax temperature of the policy
    lr: float = 0.1  # Adam learning rate
    init_std: float = 0.01  # initial logits: 0 + N(0, init_std^2)
    steps: int | None = None  # optimisation steps; None: TARGET_STEPS of the target
    direction: float = 0.0  # reach direction phi (rad)
    delay_steps: int = 50
    policy_span: str = "trial"  # "trial": one logit row per step; "movement": T rows, held outside
    student_phase_mask: bool = False  # restrict the student's codes to 0..4 on extension segments, 5..9 on retractions
    init: str = "noise"  # "noise": 0 + N(0, init_std^2); "composed": init_scale on each segment's source interface, plus the noise
    init_scale: float = 1.0
    segment_steps: int = OOD_SEGMENT_STEPS  # steps per segment; 50 is the target of tasks.ood_batch (T = 200)
    student_fused: bool = False  # Student.decode_weights through the fused kernel, or plain autograd (measured
    #                              faster here with all ten adapters at every step)
    dtype: str = "float32"

    def __post_init__(self):
        if self.policy_span not in ("trial", "movement"):
            raise ValueError(f'policy_span must be "trial" or "movement", got {self.policy_span!r}')
        if self.init not in ("noise", "composed"):
            raise ValueError(f'init must be "noise" or "composed", got {self.init!r}')
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f'dtype must be "float32" or "float64", got {self.dtype!r}')
        if not (self.tau > 0 and self.lr > 0 and self.init_std >= 0):
            raise ValueError(f"tau and lr must be positive and init_std >= 0, got {self.tau}, {self.lr}, "
                             f"{self.init_std}")
        if self.segment_steps < 2:
            raise ValueError(f"segment_steps must be at least 2, got {self.segment_steps}")
        if self.steps is not None and self.steps < 0:
            raise ValueError(f"steps must be >= 0, got {self.steps}")

    def n_steps(self, target: str) -> int:
        """The optimisation steps for ``target``."""
        _check_target(target)
        return TARGET_STEPS[target] if self.steps is None else int(self.steps)

    @property
    def torch_dtype(self) -> torch.dtype:
        return getattr(torch, self.dtype)


@dataclass
class TransferRun:
    """One configuration (network, target, variant) over its seeds."""

    loss: np.ndarray  # (S, n_steps+1) hand L1 of the policy after k updates
    hand: np.ndarray  # (S, L+1, 2) final hand path
    weights: np.ndarray  # (S, L, 10) final policy as applied (soft weights, or one-hot)
    seconds_per_step: float  # wall time of one optimisation step (all seeds together), mean over the run


def _check_target(target: str) -> str:
    if target not in OOD_TARGETS:
        raise KeyError(f"unknown transfer target {target!r}; expected one of {', '.join(OOD_TARGETS)}")
    return target


def _check_variant(variant: str) -> str:
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    return variant


def network_kind(net) -> str:
    """ "teacher" or "student"; anything else is refused."""
    if isinstance(net, Teacher):
        return "teacher"
    if isinstance(net, Student):
        if not net.config.use_adapters:
            raise ValueError("transfer weights a student's adapters; this student has none")
        return "student"
    raise TypeError(f"transfer takes a Teacher or a Student, got {type(net).__name__}")


def n_interfaces(net) -> int:
    """The policy's width: the teacher's ten rules, or the student's K codes."""
    return N_RULES if network_kind(net) == "teacher" else net.config.n_codes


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
    if _check_variant(variant) == "soft":
        return p
    hard = F.one_hot(logits.argmax(-1), logits.shape[-1]).to(p.dtype)
    return hard + (p - p.detach())  # forward exactly one-hot: p - p is 0


def transfer_batch(target: str, n: int, config: TransferConfig = TransferConfig()) -> TrialBatch:
    """``n`` identical trials of ``target`` (:func:`cabra_models.plant.tasks.ood_batch`, direction and delay
    from ``config``).

    With ``config.segment_steps`` other than 50 each segment is resampled (linearly, along its own
    samples) to that many steps, the movement is ``4 segment_steps`` long, and the inputs are
    those of the 200-step trial continued (speed cue 1/3, the speed of the student's compound
    trials, not ``1 - T/300``): a diagnostic of the segments' duration, not the paper's target.

    Example
    -------
    >>> transfer_batch("two_petal", 2, TransferConfig(segment_steps=100)).target.shape
    torch.Size([2, 501, 2])
    """
    base = ood_batch(_check_target(target), [config.direction] * n, delay_steps=config.delay_steps,
                     dtype=config.torch_dtype)
    if config.segment_steps == OOD_SEGMENT_STEPS:
        return base
    m, S = config.segment_steps, OOD_SEGMENT_STEPS
    old = base.path.double().numpy()  # (n, 200, 2)
    q = np.linspace(0, S - 1, m)
    path = np.concatenate([np.stack([np.stack([np.interp(q, np.arange(S), old[b, k * S:(k + 1) * S, d])
                                               for d in range(2)], -1) for b in range(n)])
                           for k in range(4)], 1)  # (n, 4m, 2)
    T, go = 4 * m, base.go_step
    extra = T - base.movement_steps
    inputs = torch.cat([base.task_inputs, base.task_inputs[:, -1:].expand(-1, extra, -1)], 1) if extra > 0 else \
        base.task_inputs[:, :base.n_steps + extra]
    as_t = lambda a: torch.as_tensor(a, dtype=config.torch_dtype)
    goal = np.concatenate([np.repeat(path[:, :1], go + 1, 1), path, np.repeat(path[:, -1:], base.n_steps - go - base.movement_steps, 1)], 1)
    return dataclasses.replace(base, task_inputs=inputs.contiguous(), target=as_t(goal), path=as_t(path),
                               movement_steps=T)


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
    adapters, the decoder reading the batch's cues as read (see the module docstring).

    Example
    -------
    >>> from cabra_models.networks.teacher import TeacherConfig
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
    >>> from cabra_models.networks.teacher import TeacherConfig
    >>> b = ood_batch("two_petal", [0.0])
    >>> w = composed_policy("two_petal", source_interfaces(Teacher(TeacherConfig(n_hidden=8))), b, 10)
    >>> w[[0, 100, 150, 200, 250, 299]].argmax(-1).tolist()   # delay, the 4 segments, the hold
    [5, 5, 6, 6, 5, 5]
    """
    go, seg = batch.go_step, batch.movement_steps // 4
    idx = torch.empty(batch.n_steps, dtype=torch.long)
    for k, name in enumerate(OOD_TARGETS[_check_target(target)]):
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
    """
    from tqdm.auto import tqdm

    kind = network_kind(net)
    _check_variant(variant)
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
                 code_pairs: Mapping[str, Sequence[int]] | None = None):
    """Every (network, target, variant) over ``seeds``, as one labelled Dataset (:func:`transfer_dataset`).

    Parameters
    ----------
    networks : {"teacher": Teacher, "student": Student} (either or both; names are the keys)
    code_pairs : the student's natural code pairs, for ``config.init="composed"``

    Example
    -------
    >>> from cabra_models.networks.teacher import TeacherConfig
    >>> ds = run_transfer({"teacher": Teacher(TeacherConfig(n_hidden=8))}, targets=["two_petal"],
    ...                   variants=["hard"], seeds=[0], config=TransferConfig(steps=1), progress=False)
    >>> ds["loss"].dims
    ('network', 'target', 'variant', 'seed', 'step')
    """
    from tqdm.auto import tqdm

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
                     seeds: Sequence[int], config: TransferConfig):
    """The runs as one xarray Dataset: dims network, target, variant, seed, step, sample, trial_step,
    interface, xy; NaN past a target's last step; provenance in attrs."""
    import xarray as xr

    names = list(dict.fromkeys(k[0] for k in runs))
    targets = list(dict.fromkeys(k[1] for k in runs))
    variants = list(dict.fromkeys(k[2] for k in runs))
    S = len(seeds)
    n_max = max(config.n_steps(t) for t in targets)
    probe = transfer_batch(targets[0], 1, config)
    L = probe.n_steps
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
    seg_bounds = [probe.go_step + k * probe.movement_steps // 4 for k in range(5)]
    attrs = {
        "title": "compositional transfer: policies over frozen networks' task interfaces",
        "command": COMMAND,
        "ran": json.dumps({"networks": names, "targets": targets, "variants": variants}),
        "cabra_version": __version__,
        "steps_per_target": json.dumps({t: config.n_steps(t) for t in targets}),
        "go_step": int(probe.go_step),
        "movement_steps": int(probe.movement_steps),
        "segment_bounds": json.dumps(seg_bounds),
        "loss": "hand L1 (m), per-step |dx| + |dy| over the whole trial (reset sample and all L steps), of the "
                "policy after `step` Adam updates",
        "time_convention": "sample 0 is the reset, sample t+1 follows trial step t; policy row t is read at step t",
        "teacher_interfaces": json.dumps(list(TASK_NAMES)),
        "student_interfaces": json.dumps([f"z{k}" for k in range(K)]),
        "student_training_tasks": json.dumps(list(FULL_TASKS)),
        **run_identity({n: networks[n] for n in names}, seeds, config),
    }
    ds = xr.Dataset(
        {"loss": (("network", "target", "variant", "seed", "step"), loss),
         "hand": (("network", "target", "variant", "seed", "sample", "xy"), hand),
         "weights": (("network", "target", "variant", "seed", "trial_step", "interface"), weights),
         "seconds_per_step": (("network", "target", "variant"), sec),
         "target_path": (("target", "sample", "xy"), goal.astype(np.float32))},
        coords={"network": names, "target": targets, "variant": variants, "seed": [int(s) for s in seeds],
                "step": np.arange(n_max + 1), "sample": np.arange(L + 1), "trial_step": np.arange(L),
                "interface": np.arange(K), "xy": ["x", "y"]},
        attrs=attrs)
    return ds


def save_transfer(ds, path: str | Path = TRANSFER_FILE) -> Path:
    """Write the dataset as compressed netCDF (h5netcdf)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ds = ds.copy()
    for var in ds.variables.values():  # a loaded file's encodings (fixed string widths) would truncate longer names
        var.encoding = {}
    enc = {v: {"zlib": True, "complevel": 9, "shuffle": True} for v in ds.data_vars}
    ds.to_netcdf(path, engine="h5netcdf", encoding=enc, invalid_netcdf=False)
    return path


def load_transfer(path: str | Path = TRANSFER_FILE):
    """The transfer dataset written by :func:`save_transfer` (loaded into memory, file closed)."""
    import xarray as xr

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no transfer results at {path} (make them with: {COMMAND})")
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()


#: attrs of one invocation, kept per part (``attrs["parts"]``) when datasets merge: the command line,
#: its wall time and what it ran (``{"networks": [...], "targets": [...], "variants": [...]}``)
_RUN_ATTRS = ("command", "wall_seconds", "ran")


def _part(attrs: Mapping) -> dict:
    """One invocation's record from a dataset's attrs (``ran`` decoded from its JSON)."""
    return {k: json.loads(attrs[k]) if k == "ran" else attrs[k] for k in _RUN_ATTRS if k in attrs}


def recorded_parts(attrs: Mapping) -> list[dict]:
    """The invocations that made a dataset: its merged ``parts``, or itself as the one part."""
    return json.loads(attrs["parts"]) if attrs.get("parts") else [_part(attrs)]


def drop_networks(ds, names):
    """``ds`` without the runs of the networks ``names`` (every target and variant), their weights'
    hashes and the recorded invocations that ran only them: what ``transfer --append --replace``
    does before merging the runs of a re-shipped network.

    Example
    -------
    >>> from cabra_models.networks.teacher import TeacherConfig
    >>> nets = {"teacher": Teacher(TeacherConfig(n_hidden=8)), "other": Teacher(TeacherConfig(n_hidden=8))}
    >>> ds = run_transfer(nets, targets=["two_petal"], variants=["soft"], seeds=[0], config=TransferConfig(steps=1),
    ...                   progress=False)
    >>> kept = drop_networks(ds, ["other"])
    >>> kept.network.values.tolist(), "weights_hash_other" in kept.attrs
    (['teacher'], False)
    """
    names = set(names)
    keep = [n for n in ds.network.values.tolist() if n not in names]
    if not keep:
        raise ValueError(f"dropping {sorted(names)} would leave no runs (the results hold "
                         f"{ds.network.values.tolist()})")
    out = ds.sel(network=keep)
    attrs = {k: v for k, v in ds.attrs.items() if k not in {f"weights_hash_{n}" for n in names}}
    if "parts" in attrs:  # a part that ran only dropped networks goes; one that does not say what it ran stays
        attrs["parts"] = json.dumps([p for p in json.loads(attrs["parts"])
                                     if not (p.get("ran", {}).get("networks") and set(p["ran"]["networks"]) <= names)])
    elif "ran" in attrs:
        ran = json.loads(attrs["ran"])
        attrs["ran"] = json.dumps({**ran, "networks": [n for n in ran["networks"] if n not in names]})
    out.attrs = attrs
    return out


def run_identity(networks: Mapping[str, object], seeds: Sequence[int], config: TransferConfig) -> dict[str, str]:
    """The attrs that decide whether runs may merge (:func:`merge_conflict`): the settings, the
    initialisation seeds and each network's weights' hash. Known before anything runs."""
    return {"settings": json.dumps(dataclasses.asdict(config)), "seeds": json.dumps([int(s) for s in seeds]),
            **{f"weights_hash_{n}": weights_hash(net) for n, net in networks.items()}}


def merge_conflict(old_attrs: dict, new_attrs: dict) -> str | None:
    """Why two transfer result sets (their attrs) cannot merge, or None. Only the keys ``new_attrs``
    holds are compared, so a run can be checked against a file before it is made."""
    for key in ("settings", "seeds", "go_step", "movement_steps", "segment_bounds"):
        if key in new_attrs and old_attrs.get(key) != new_attrs[key]:
            return f"different {key}: {old_attrs.get(key)} vs {new_attrs[key]}"
    for key in set(old_attrs) & set(new_attrs):
        if key.startswith("weights_hash_") and old_attrs[key] != new_attrs[key]:
            return f"different networks ({key} differs: the network was re-shipped; replace its runs)"
    return None


def merge_transfer(old, new):
    """One dataset from two of :func:`transfer_dataset` with the same settings, seeds and networks'
    weights (checked): the union of their (network, target, variant) runs, ``new`` winning where
    both hold one. The commands and wall times of the parts are kept as a list in ``attrs["parts"]``.

    Example
    -------
    >>> from cabra_models.networks.teacher import TeacherConfig
    >>> net = Teacher(TeacherConfig(n_hidden=8))
    >>> cfg = TransferConfig(steps=1)
    >>> a = run_transfer({"teacher": net}, targets=["two_petal"], variants=["soft"], seeds=[0], config=cfg, progress=False)
    >>> b = run_transfer({"teacher": net}, targets=["butterfly"], variants=["soft"], seeds=[0], config=cfg, progress=False)
    >>> merge_transfer(a, b).target.values.tolist()
    ['two_petal', 'butterfly']
    """
    conflict = merge_conflict(old.attrs, new.attrs)
    if conflict:
        raise ValueError(f"cannot merge transfer results with {conflict}")
    merged = new.combine_first(old)
    order = lambda dim: list(dict.fromkeys(old[dim].values.tolist() + new[dim].values.tolist()))
    merged = merged.reindex(network=order("network"), target=order("target"), variant=order("variant"))
    steps = {**json.loads(old.attrs["steps_per_target"]), **json.loads(new.attrs["steps_per_target"])}
    parts = recorded_parts(old.attrs) + recorded_parts(new.attrs)
    attrs = {**old.attrs, **new.attrs, "steps_per_target": json.dumps(steps), "parts": json.dumps(parts)}
    for k in _RUN_ATTRS:
        attrs.pop(k, None)
    merged.attrs = attrs
    if "seconds_per_step" in merged:
        merged["seconds_per_step"] = merged["seconds_per_step"].astype(np.float64)
    return merged


def smooth_curve(loss: np.ndarray, *, median: int = 25, sigma: float = 8.0) -> np.ndarray:
    """The paper's smoothing of a straight-through loss curve along the last axis: a median filter of
    window ``median``, then a Gaussian of ``sigma`` steps (scipy.ndimage, edge mode "nearest").

    Example
    -------
    >>> float(smooth_curve(np.r_[np.ones(30), 5.0, np.ones(30)]).max().round(9))   # the outlier is gone
    1.0
    """
    from scipy.ndimage import gaussian_filter1d, median_filter

    x = np.asarray(loss, dtype=np.float64)
    size = [1] * x.ndim
    size[-1] = median
    return gaussian_filter1d(median_filter(x, size=size, mode="nearest"), sigma, axis=-1, mode="nearest")


def summarise(ds) -> dict:
    """Per (target, variant): each network's final / last-50 mean / best hand L1 (whole trial) and the
    final policy's hand L1 over the movement only, mean and std over seeds, and the teacher / student
    ratio of the seed means. Configurations that were not run (all NaN) are left out.

    Returns {(target, variant): {"final": {...}, "last50": {...}, "best": {...}, "movement": {...}}},
    each metric {network: (mean, std), "ratio": teacher mean / student mean}.
    """
    out = {}
    steps = json.loads(ds.attrs["steps_per_target"])
    for target in ds.target.values.tolist():
        n = steps[target]
        for variant in ds.variant.values.tolist():
            curve = ds["loss"].sel(target=target, variant=variant).isel(step=slice(0, n + 1))
            if bool(curve.isnull().all()):
                continue
            go, T = int(ds.attrs["go_step"]), int(ds.attrs["movement_steps"])
            moving = {"sample": slice(go + 1, go + 1 + T)}  # the samples after each movement step
            err = abs(ds["hand"].sel(target=target, variant=variant).isel(**moving)
                      - ds["target_path"].sel(target=target).isel(**moving)).sum("xy", skipna=False).mean("sample")
            metrics = {"final": curve.isel(step=n), "last50": curve.isel(step=slice(n - 49, n + 1)).mean("step"),
                       "best": curve.min("step"), "movement": err}
            entry = {}
            for m, da in metrics.items():
                row = {net: (float(da.sel(network=net).mean("seed")), float(da.sel(network=net).std("seed", ddof=1)))
                       for net in ds.network.values.tolist() if not bool(da.sel(network=net).isnull().all())}
                if "teacher" in row and "student" in row and row["student"][0] > 0:
                    row["ratio"] = row["teacher"][0] / row["student"][0]
                entry[m] = row
            out[target, variant] = entry
    return out
