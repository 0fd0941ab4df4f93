"""What a transfer experiment is: its targets and their optimisation steps, the two variants of the
policy, the networks it takes, the trials they read, the settings (:class:`TransferConfig`) and
the provenance a result set records: which networks, targets, variants and seeds it ran, with
which settings and which weights (:func:`run_identity`, :func:`provenance`).

The package docstring (:mod:`cabra_models.experiments.transfer`) gives the protocol in full.
"""
from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from cabra_models import __version__
from cabra_models.experiments.transfer.results import COMMAND
from cabra_models.networks.student import Student
from cabra_models.networks.teacher import Teacher
from cabra_models.persistence.checkpoint import weights_hash
from cabra_models.plant.tasks import (
    FULL_TASKS,
    N_RULES,
    OOD_SEGMENT_STEPS,
    OOD_TARGETS,
    TASK_NAMES,
    TrialBatch,
    ood_batch,
)

__all__ = [
    "N_INTERFACES",
    "NETWORKS",
    "TARGET_STEPS",
    "VARIANTS",
    "TransferConfig",
    "check_target",
    "check_variant",
    "n_interfaces",
    "network_kind",
    "provenance",
    "run_identity",
    "transfer_batch",
]

#: optimisation steps per target (the paper's)
TARGET_STEPS: dict[str, int] = {"two_petal": 350, "butterfly": 600}
VARIANTS = ("soft", "hard")
NETWORKS = ("teacher", "student")
N_INTERFACES = N_RULES  # ten rules for the teacher, ten codes for the student


def check_target(target: str) -> str:
    """``target`` if it is an out-of-distribution target, else a KeyError that lists them."""
    if target not in OOD_TARGETS:
        raise KeyError(f"unknown transfer target {target!r}; expected one of {', '.join(OOD_TARGETS)}")
    return target


def check_variant(variant: str) -> str:
    """``variant`` if it is one of :data:`VARIANTS`, else a ValueError."""
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    return variant


@dataclass(frozen=True)
class TransferConfig:
    """The transfer protocol (the paper's values, and ours where it is silent; see the package docstring).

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
        check_target(target)
        return TARGET_STEPS[target] if self.steps is None else int(self.steps)

    @property
    def torch_dtype(self) -> torch.dtype:
        return getattr(torch, self.dtype)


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
    base = ood_batch(check_target(target), [config.direction] * n, delay_steps=config.delay_steps,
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


def run_identity(networks: Mapping[str, object], seeds: Sequence[int], config: TransferConfig) -> dict[str, str]:
    """The attrs that decide whether runs may merge (:func:`~cabra_models.experiments.transfer.merge_conflict`):
    the settings, the initialisation seeds and each network's weights' hash. Known before anything runs.

    Example
    -------
    >>> from cabra_models.networks.teacher import TeacherConfig
    >>> ids = run_identity({"teacher": Teacher(TeacherConfig(n_hidden=8))}, [0, 1], TransferConfig())
    >>> sorted(ids), ids["seeds"]
    (['seeds', 'settings', 'weights_hash_teacher'], '[0, 1]')
    """
    return {"settings": json.dumps(dataclasses.asdict(config)), "seeds": json.dumps([int(s) for s in seeds]),
            **{f"weights_hash_{n}": weights_hash(net) for n, net in networks.items()}}


def provenance(networks: Mapping[str, object], *, targets: Sequence[str], variants: Sequence[str],
               seeds: Sequence[int], config: TransferConfig) -> dict:
    """The attrs of a result set that ran ``networks`` (name -> network) on ``targets`` x ``variants``
    over ``seeds``: what it ran (``ran``, the record each merged part keeps), the steps per target,
    the trial's time line (go step, movement steps, segment bounds), what the loss and the
    interfaces are, the package version and :func:`run_identity`.

    Example
    -------
    >>> from cabra_models.networks.teacher import TeacherConfig
    >>> attrs = provenance({"teacher": Teacher(TeacherConfig(n_hidden=8))}, targets=["two_petal"],
    ...                    variants=["soft"], seeds=[0], config=TransferConfig())
    >>> attrs["ran"], attrs["segment_bounds"]
    ('{"networks": ["teacher"], "targets": ["two_petal"], "variants": ["soft"]}', '[75, 125, 175, 225, 275]')
    """
    names, targets, variants = list(networks), list(targets), list(variants)
    probe = transfer_batch(targets[0], 1, config)
    K = max(n_interfaces(net) for net in networks.values())
    return {
        "title": "compositional transfer: policies over frozen networks' task interfaces",
        "command": COMMAND,
        "ran": json.dumps({"networks": names, "targets": targets, "variants": variants}),
        "cabra_version": __version__,
        "steps_per_target": json.dumps({t: config.n_steps(t) for t in targets}),
        "go_step": int(probe.go_step),
        "movement_steps": int(probe.movement_steps),
        "segment_bounds": json.dumps([probe.go_step + k * probe.movement_steps // 4 for k in range(5)]),
        "loss": "hand L1 (m), per-step |dx| + |dy| over the whole trial (reset sample and all L steps), of the "
                "policy after `step` Adam updates",
        "time_convention": "sample 0 is the reset, sample t+1 follows trial step t; policy row t is read at step t",
        "teacher_interfaces": json.dumps(list(TASK_NAMES)),
        "student_interfaces": json.dumps([f"z{k}" for k in range(K)]),
        "student_training_tasks": json.dumps(list(FULL_TASKS)),
        **run_identity(networks, seeds, config),
    }
