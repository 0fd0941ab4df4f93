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

The loss is the hand L1 (``|dx| + |dy|``, :func:`cabra_models.networks.teacher.hand_l1`) over the whole trial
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

Layout
------
- :mod:`~cabra_models.experiments.transfer.protocol`: what an experiment is (targets, variants,
  networks, trials, :class:`TransferConfig`) and what a result set records of it;
- :mod:`~cabra_models.experiments.transfer.optimisation`: the policy, how it enters each network,
  the Adam loop (:func:`optimise_policy`, :func:`run_transfer`) and the Dataset of the runs;
- :mod:`~cabra_models.experiments.transfer.results`: saving, loading, merging and summarising
  result sets, without torch.

All their public names import from here.

Example
-------
>>> from cabra_models.networks.teacher import Teacher, TeacherConfig
>>> net = Teacher(TeacherConfig(n_hidden=8))
>>> run = optimise_policy(net, "two_petal", seeds=[0, 1], config=TransferConfig(steps=2), progress=False)
>>> run.loss.shape, run.hand.shape, run.weights.shape        # (S, steps+1), (S, L+1, 2), (S, L, 10)
((2, 3), (2, 301, 2), (2, 300, 10))
"""
from __future__ import annotations

from cabra_models.experiments.transfer.optimisation import (
    SEGMENT_SOURCES,
    TransferRun,
    composed_policy,
    frozen,
    interface_rollout,
    optimise_policy,
    policy_weights,
    run_transfer,
    source_interfaces,
    transfer_dataset,
)
from cabra_models.experiments.transfer.protocol import (
    NETWORKS,
    TARGET_STEPS,
    VARIANTS,
    TransferConfig,
    n_interfaces,
    network_kind,
    provenance,
    run_identity,
    transfer_batch,
)
from cabra_models.experiments.transfer.results import (
    ABLATION_TRANSFER_FILE,
    SEED_TRANSFER_FILE,
    TRANSFER_DIR,
    TRANSFER_FILE,
    drop_networks,
    format_transfer_report,
    load_transfer,
    merge_conflict,
    merge_transfer,
    recorded_parts,
    save_transfer,
    smooth_curve,
    summarise,
)

__all__ = [
    "ABLATION_TRANSFER_FILE",
    "SEED_TRANSFER_FILE",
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
    "format_transfer_report",
    "frozen",
    "interface_rollout",
    "load_transfer",
    "merge_conflict",
    "merge_transfer",
    "n_interfaces",
    "network_kind",
    "optimise_policy",
    "policy_weights",
    "provenance",
    "run_identity",
    "run_transfer",
    "save_transfer",
    "smooth_curve",
    "source_interfaces",
    "summarise",
    "transfer_batch",
    "transfer_dataset",
]
