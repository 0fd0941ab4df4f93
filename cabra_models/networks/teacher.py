"""The rule-conditioned teacher: Lazzari et al.'s 256-unit leaky softplus RNN driving the arm.

Dynamics (alpha = dt / tau = 0.5, x_0 = 0, h_0 = 0)::

    x_{t+1} = x_t + alpha (-x_t + W_rec h_t + b + n_h) + alpha W_in (u_t + n_u),   h = softplus(x)
    excitation_t = sigmoid(W_out h_{t+1} + b_out)

with Gaussian noise n_h (std 0.1) on the state and n_u (std 0.01) on the 28 inputs: one-hot rule
(10), speed, go cue, visual target (2), then the arm's feedback: fingertip (2), fibre lengths /
l0 (6), velocities / vmax (6). At step k the network reads the task inputs of row max(k-1, 0)
and the arm's observation after step k-1 (the reset observation at k = 0), as in their loop.

Loss (their ``l1_dist`` and regularisers, weights in :class:`TeacherConfig`)::

    mean_{b,t} (|dx| + |dy|)            over the reset sample and the L steps
    + 1e-2 mean_{b,t} sum_i |a_i|      muscle activations (state, reset included)
    + 1e-3 mean |h|                    rates (h_0 = 0 included)
    + 1e-3 sum_params mean |theta|
    + 1e-3 || W_rec * dbar^2 ||_F,      dbar_j = mean_{b,t} sigmoid(h_j)

Example
-------
>>> from cabra_models.plant.tasks import make_batch
>>> teacher = Teacher(TeacherConfig(n_hidden=16))
>>> batch = make_batch("HalfReach", 2, movement_steps=50, delay_steps=25)
>>> out = teacher.rollout(batch, noise=False)
>>> out.hand.shape, out.hidden.shape      # (B, L+1, 2), (B, L+1, H)
(torch.Size([2, 126, 2]), torch.Size([2, 126, 16]))
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from cabra_models.networks._kernels.teacher_loop import fused_closed_loop
from cabra_models.plant.arm import FEEDBACK_NAMES, STATE_LAYOUT, Arm
from cabra_models.plant.tasks import (
    N_CUES,
    N_RULES,
    N_TASK_INPUTS,
    TASK_INPUT_NAMES,
    TrialBatch,
)
from cabra_models.runtime import check_fields

__all__ = ["INPUT_NAMES", "N_INPUTS", "OBSERVATION_CUES", "OBSERVATION_FEEDBACK", "OBSERVATION_NAMES",
           "OBSERVATION_SIZE", "OBSERVATION_SLICE", "Teacher", "TeacherConfig", "TeacherRollout", "hand_l1"]

#: the teacher's 28 inputs, in order: the trial's task inputs (rule, cues), then the arm's feedback
INPUT_NAMES = TASK_INPUT_NAMES + FEEDBACK_NAMES
N_INPUTS = len(INPUT_NAMES)
#: the teacher's inputs without the rule (cues, feedback): the 18 observations the student reads
OBSERVATION_SLICE = slice(N_RULES, N_INPUTS)
OBSERVATION_NAMES = INPUT_NAMES[OBSERVATION_SLICE]
OBSERVATION_SIZE = len(OBSERVATION_NAMES)
#: the columns of an observation: the cues (speed, go cue, visual target), then the feedback
OBSERVATION_CUES = slice(0, N_CUES)
OBSERVATION_FEEDBACK = slice(N_CUES, OBSERVATION_SIZE)


@dataclass
class TeacherConfig:
    """Architecture and loss weights of the teacher (Lazzari et al.'s ``rnn256_softplus_sd1e-3_ma1e-2``)."""

    n_hidden: int = 256
    alpha: float = 0.5
    noise_state: float = 0.1
    noise_input: float = 0.01
    n_muscles: int = 6
    # loss weights
    w_muscle: float = 1e-2
    w_rate: float = 1e-3
    w_weight: float = 1e-3
    w_dynamics: float = 1e-3

    def __post_init__(self):
        check_fields(self, positive=("n_hidden", "alpha", "n_muscles"))
        if self.alpha > 1:
            raise ValueError(f"TeacherConfig.alpha: expected a leak in (0, 1], got {self.alpha!r}")

    @property
    def n_inputs(self) -> int:
        return N_INPUTS


@dataclass
class TeacherRollout:
    """One closed-loop rollout; time axis has L+1 samples (the reset, then each step)."""

    hand: torch.Tensor  # (B, L+1, 2)
    hidden: torch.Tensor  # (B, L+1, H) rates h, h_0 = 0
    activation: torch.Tensor  # (B, L+1, 6) muscle activations (state)
    excitation: torch.Tensor  # (B, L, 6) network output
    inputs: torch.Tensor  # (B, L, 28) what the network read (noise-free)
    hidden_mean: torch.Tensor  # () mean of hidden, the loss's rate term
    hidden_sigmoid_mean: torch.Tensor  # (H,) mean over trials and samples of sigmoid(hidden), its dynamics term


def hand_l1(hand: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Hand L1 in metres: per-step ``|dx| + |dy|``, averaged over steps and trials (Lazzari's ``l1_dist``)."""
    return (hand - target).abs().sum(-1).mean()


class Teacher(nn.Module):
    """Leaky softplus RNN with a sigmoid muscle readout, closed loop through :class:`Arm`."""

    def __init__(self, config: TeacherConfig | None = None, arm: Arm | None = None):
        super().__init__()
        self.config = cfg = config if config is not None else TeacherConfig()
        self.arm = arm if arm is not None else Arm()
        H = cfg.n_hidden
        self.W_in = nn.Parameter(nn.init.xavier_normal_(torch.empty(H, cfg.n_inputs)))  # (H, 28)
        self.W_rec = nn.Parameter(nn.init.xavier_normal_(torch.empty(H, H)))  # (H, H)
        self.b = nn.Parameter(torch.zeros(H))
        self.readout = nn.Linear(H, cfg.n_muscles)  # (6, H)

    def rollout(self, batch: TrialBatch, *, noise: bool = True, generator: torch.Generator | None = None,
                task_inputs: torch.Tensor | None = None, fused: bool = True) -> TeacherRollout:
        """Run the trials of ``batch`` in closed loop.

        Parameters
        ----------
        batch : TrialBatch
            From :mod:`cabra_models.plant.tasks`; its ``inputs_as_read`` are the task inputs.
        noise : bool
            State and input noise (training); off for evaluation, as in Lazzari et al.
        generator : torch.Generator, optional
            Source of the noise, for reproducible rollouts.
        task_inputs : tensor (B, L, 14), optional
            Replaces the batch's task inputs (transfer optimisation feeds soft rule inputs here).
        fused : bool
            The compiled closed loop of :mod:`cabra_models.networks._kernels.teacher_loop` (default), or the plain-torch
            step-by-step reference it is tested against.
        """
        cfg, arm = self.config, self.arm
        u_task = (batch.inputs_as_read if task_inputs is None else task_inputs).to(self.W_rec.dtype)  # (B, L, 14)
        B, L, _ = u_task.shape
        H, a = cfg.n_hidden, cfg.alpha
        W_fb = self.W_in[:, N_TASK_INPUTS:]
        # alpha times everything that does not depend on the closed loop, for all steps at once and
        # time-major (L, B, H), as the fused loop reads it; alpha scales the small weights rather
        # than the result, and the noise (drawn batch-major, the training's draws) adds in place
        W_in_a = a * self.W_in  # (H, 28)
        drive = u_task.transpose(0, 1) @ W_in_a[:, :N_TASK_INPUTS].T  # (L, B, H)
        drive.add_(a * self.b)
        if noise:
            n_u = torch.randn(B, L, cfg.n_inputs, generator=generator).to(u_task.dtype)
            n_h = torch.randn(B, L, H, generator=generator).to(u_task.dtype)
            drive.view(L * B, H).addmm_(n_u.transpose(0, 1).reshape(L * B, -1), W_in_a.T, alpha=cfg.noise_input)
            drive.add_(n_h.transpose(0, 1), alpha=a * cfg.noise_state)
        dtype = self.W_rec.dtype
        state = arm.reset(batch_size=B, dtype=dtype)
        if fused:
            states, hidden, exc, fb, hidden_mean, sigmoid_mean = fused_closed_loop(
                drive, W_fb, self.W_rec, self.readout.weight, self.readout.bias, a, state, arm.packed_params)
            return TeacherRollout(
                hand=states[..., STATE_LAYOUT["hand"]], hidden=hidden, activation=states[..., STATE_LAYOUT["a"]],
                excitation=exc, inputs=torch.cat([u_task, fb.detach()], -1),
                hidden_mean=hidden_mean, hidden_sigmoid_mean=sigmoid_mean)
        # the plain-torch reference, step by step
        x = torch.zeros(B, H, dtype=dtype)
        h = torch.zeros(B, H, dtype=dtype)
        W_rec_a, W_fb_a = a * self.W_rec.T, a * W_fb.T
        s, hand_l, h_l, a_l, e_l, fb_l = state, [], [], [], [], []
        for d_t in drive.unbind(0):
            fb_t = arm.observe(s)  # (B, 14)
            x = torch.addmm(torch.addmm(d_t, fb_t, W_fb_a), h, W_rec_a).add_(x, alpha=1 - a)
            h = F.softplus(x)
            u = torch.sigmoid(self.readout(h))  # (B, 6)
            s = arm.step(s, u)
            fb_l.append(fb_t)
            h_l.append(h)
            e_l.append(u)
            hand_l.append(s[:, STATE_LAYOUT["hand"]])
            a_l.append(s[:, STATE_LAYOUT["a"]])
        hands, hs, acts, exc, fb = (torch.stack(v, 1) for v in (hand_l, h_l, a_l, e_l, fb_l))
        hidden = torch.cat([torch.zeros(B, 1, H, dtype=dtype), hs], 1)
        return TeacherRollout(
            hand=torch.cat([state[:, None, STATE_LAYOUT["hand"]], hands], 1),
            hidden=hidden,
            activation=torch.cat([state[:, None, STATE_LAYOUT["a"]], acts], 1),
            excitation=exc,
            inputs=torch.cat([u_task, fb.detach()], -1),
            hidden_mean=hidden.mean(),
            hidden_sigmoid_mean=torch.sigmoid(hidden).mean((0, 1)),
        )

    def loss(self, out: TeacherRollout, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """Total training loss and its named parts (floats) for ``out`` against ``target`` (B, L+1, 2)."""
        cfg = self.config
        parts = {
            "hand_l1": hand_l1(out.hand, target),
            "muscle": cfg.w_muscle * out.activation.abs().sum(-1).mean(),
            "rate": cfg.w_rate * out.hidden_mean,  # mean |h|: h = softplus(x) >= 0
            "weight": cfg.w_weight * sum(p.abs().mean() for p in self.parameters()),
            "dynamics": cfg.w_dynamics * torch.linalg.norm(self.W_rec * out.hidden_sigmoid_mean ** 2),
        }
        total = sum(parts.values())
        return total, {k: float(v.detach()) for k, v in parts.items()}
