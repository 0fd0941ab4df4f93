"""The CABRA student: a CompILE encoder, a bank of K adapters and a closed-loop decoder around one LSTM.

Encoder pass (reads the teacher's demonstration, never the rule)::

    x_t   = MLP_enc([obs_t (18), teacher excitation_t (6)])           (B, L, H)
    e_t   = LSTM(x)_t                                                 (B, L, H)
    b     = GumbelSoftmax_t(boundary_head(e) / tau_b)                  (B, L)   one boundary (M = 2)
    sigma = cumsum_t b;  s_0 = 1 - sigma, s_1 = sigma                  (B, L)
    r_m   = sum_t s_m[t] e_t / sum_t s_m[t]                           (B, M, H) segment-pooled encodings
    z_m   = ST-GumbelSoftmax(phase_mask(code_head(r_m)) / tau_z)      (B, M, K) one-hot forward
    task  = task_head(r_{task_segment})                               (B, 5)

Decoder pass (closed loop through :class:`~cabra_models.arm.Arm`; the LSTM weights detached, so
gradients flow through time but not into the recurrence)::

    x_t  = MLP_dec([task inputs_t (4), arm feedback_t (14)])
    h_t, c_t = LSTMCell(x_t, (h~_{t-1}, c_{t-1}))
    D_t  = (1 - sigma_t) Delta_{z_0}(h_t) + sigma_t Delta_{z_1}(h_t),  Delta_k(h) = W_out_k tanh(W_in_k h)
    h~_t = h_t + D_t           (residual_form="perturb", the paper's text)
    h~_t = h~_{t-1} + D_t      (residual_form="accumulate", the paper's equation)
    u_t  = sigmoid(W_r h~_t + b_r);  arm.step(u_t)

Deviation from CompILE (Kipf et al. 2019, tkipf/compile), deliberate: one encoder pass and soft-mask
pooled segment encodings (the paper's "segment-pooled" readouts) instead of CompILE's re-encoding
of each segment with a masked LSTM and its readout one step before the boundary. The task head
reads the extension segment's pooled encoding (``task_segment=0``: "at the end of the first
segment", "read out from the midpoint").

Example
-------
>>> import torch
>>> cfg = StudentConfig(n_hidden=16, n_codes=4)
>>> student = Student(cfg)
>>> B, L = 3, 40
>>> batch = StudentBatch(obs=torch.zeros(B, L, 18), excitation=torch.zeros(B, L, 6),
...                      task_inputs=torch.zeros(B, L, 4), hand=torch.zeros(B, L + 1, 2),
...                      task_index=torch.zeros(B, dtype=torch.long), midpoint=torch.full((B,), 20))
>>> enc, dec = student(batch, generator=torch.Generator().manual_seed(0))
>>> enc.z.shape, dec.hand.shape, dec.excitation.shape
(torch.Size([3, 2, 4]), torch.Size([3, 41, 2]), torch.Size([3, 40, 6]))
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from cabra_models.arm import STATE_LAYOUT, Arm
from cabra_models.fused_student import fused_decoder
from cabra_models.segmentation import (boundary_sample, code_entropy, kl_boundary, kl_codes_uniform, phase_mask,
                                       phase_mask_logits, poisson_log_prior, segment_mask,
                                       straight_through_gumbel)
from cabra_models.tasks import FULL_TASKS
from cabra_models.teacher import hand_l1

__all__ = ["DecoderRollout", "Encoding", "EXT", "RET", "Student", "StudentBatch", "StudentConfig",
           "adapter_ranks", "batch_from_demonstrations", "evaluate_student", "forced_codes"]

OBS_SIZE = 18  # the teacher's inputs without the rule
N_TASK_OBS = 4  # speed, go cue, visual target (2): the task part of the observation
N_FEEDBACK = 14
EXT, RET = "ext", "ret"  # dimension names of the forced-code table
RESIDUAL_FORMS = ("perturb", "accumulate")


@dataclass
class StudentConfig:
    """Architecture, sampling and loss weights of the student (the paper's headline values).

    The ablations of the paper are config changes: ``diayn=0``; ``diayn=0, excitation=0``;
    ``n_codes=1, phase_split=False``; ``use_adapters=False, detach_recurrence=False``.
    """

    n_hidden: int = 256  # H
    n_codes: int = 10  # K
    n_segments: int = 2  # M (the decoder mixes two segments; only 2 is supported)
    n_tasks: int = len(FULL_TASKS)
    n_muscles: int = 6
    task_hidden: int = 64
    diayn_hidden: int = 64
    diayn_bins: int = 3
    tau_z: float = 0.1  # code Gumbel-softmax temperature
    tau_z_grad: float | None = None  # temperature of the codes' straight-through gradient (None: tau_z)
    tau_b: float = 0.1  # boundary Gumbel-softmax temperature
    residual_form: str = "perturb"  # "perturb": h~_t = h_t + D_t; "accumulate": h~_t = h~_{t-1} + D_t
    use_adapters: bool = True
    detach_recurrence: bool = True  # decoder pass: LSTM weights detached
    phase_split: bool = True  # codes 0..K/2-1 extension, K/2..K-1 retraction
    adapter_out_scale: float = 2.0  # W_out scaled at initialisation
    normalize_inputs: bool = True  # standardise observations and commands by the training demonstrations' statistics
    task_segment: int = 0  # the segment whose pooled encoding the task head reads
    # loss weights
    hand: float = 1.0
    beta_z: float = 0.3
    kl_z_over: str = "trial"  # "trial": CompILE's per-trial KL_z; "batch": KL_z of the batch's code usage
    entropy_z: float = 0.0  # weight of each trial's code entropy (not in the paper; with kl_z_over="batch",
    #                         the two make an information-maximisation objective: decided, evenly used codes)
    beta_b: float = 0.1
    diayn: float = 1.0
    rate: float = 1e-3
    muscle: float = 1e-2
    excitation: float = 0.5
    task: float = 0.5

    def __post_init__(self):
        if self.residual_form not in RESIDUAL_FORMS:
            raise ValueError(f"residual_form must be one of {RESIDUAL_FORMS}, got {self.residual_form!r}")
        if self.kl_z_over not in ("trial", "batch"):
            raise ValueError(f'kl_z_over must be "trial" or "batch", got {self.kl_z_over!r}')
        if self.n_segments != 2:
            raise ValueError(f"the decoder mixes two segments (extension, retraction); got n_segments={self.n_segments}")
        if self.phase_split and self.n_codes % self.n_segments:
            raise ValueError(f"the phase split needs n_codes divisible by {self.n_segments}, got {self.n_codes} "
                             f"(use phase_split=False for the K=1 ablation)")
        if not 0 <= self.task_segment < self.n_segments:
            raise ValueError(f"task_segment must be in [0, {self.n_segments}), got {self.task_segment}")

    @property
    def codes_per_segment(self) -> int:
        return self.n_codes // self.n_segments if self.phase_split else self.n_codes


@dataclass
class StudentBatch:
    """Demonstration trials sharing one time axis of L steps."""

    obs: torch.Tensor  # (B, L, 18) teacher's observations without the rule
    excitation: torch.Tensor  # (B, L, 6) teacher's muscle commands
    task_inputs: torch.Tensor  # (B, L, 4) the task part of obs (the decoder's task inputs)
    hand: torch.Tensor  # (B, L+1, 2) teacher's hand, reset first
    task_index: torch.Tensor  # (B,) int64 into FULL_TASKS
    midpoint: torch.Tensor  # (B,) int64 step of the movement turn

    def __post_init__(self):
        B, L = self.obs.shape[:2]
        want = {"obs": (B, L, OBS_SIZE), "excitation": (B, L, 6), "task_inputs": (B, L, N_TASK_OBS),
                "hand": (B, L + 1, 2), "task_index": (B,), "midpoint": (B,)}
        for name, shape in want.items():
            got = tuple(getattr(self, name).shape)
            if got != shape:
                raise ValueError(f"StudentBatch.{name}: expected shape {shape}, got {got}")

    @property
    def n_steps(self) -> int:
        return self.obs.shape[1]


@dataclass
class Encoding:
    """The encoder's outputs for one batch."""

    hidden: torch.Tensor  # (B, L, H) encoder LSTM states e_t
    boundary_logits: torch.Tensor  # (B, L)
    boundary: torch.Tensor  # (B, L) sampled b (rows sum to 1)
    sigma: torch.Tensor  # (B, L) cumulative boundary: segment-1 mask
    code_logits: torch.Tensor  # (B, M, K) raw (before the phase mask)
    z: torch.Tensor  # (B, M, K) one-hot forward (straight-through)
    task_logits: torch.Tensor  # (B, n_tasks)


@dataclass
class DecoderRollout:
    """One closed-loop decoder rollout; hand and activation carry the reset sample first."""

    hand: torch.Tensor  # (B, L+1, 2)
    activation: torch.Tensor  # (B, L+1, 6) muscle activations (arm state)
    excitation: torch.Tensor  # (B, L, 6) readout
    hidden: torch.Tensor  # (B, L, H) perturbed state h~_t
    core: torch.Tensor | None = None  # (B, L, H) core state h_t before the adapters (record_core=True)


def _mlp(n_in: int, n_hidden: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, n_hidden), nn.ReLU(), nn.Linear(n_hidden, n_out))


class _Deferred:
    """A weight matrix used at every decoder step whose gradient is formed once, from all steps.

    Autograd would form ``x_t^T g_t`` (an outer product over the batch) and add it into the
    weight's gradient at every step; here each step's backward only stashes ``(x_t, g_t)`` and one
    ``X^T G`` over all steps gives the same gradient (a big matmul instead of L small ones).
    """

    def __init__(self, W: torch.Tensor):  # W (in, out) or (groups, in, out)
        self.xs: list[torch.Tensor] = []
        self.gs: list[torch.Tensor] = []
        self.active = W.requires_grad and torch.is_grad_enabled()
        self.W = _Collect.apply(W, self) if self.active else W

    def mm(self, x: torch.Tensor) -> torch.Tensor:
        return _StepMM.apply(x, self.W, self) if self.active else x @ self.W


class _Collect(torch.autograd.Function):
    @staticmethod
    def forward(ctx, W, deferred):
        ctx.deferred = deferred
        ctx.set_materialize_grads(False)
        return W.clone()

    @staticmethod
    def backward(ctx, _unused):  # runs after every step's backward (they all depend on its output)
        d = ctx.deferred
        if not d.xs:
            return None, None
        grad = torch.cat(d.xs, -2).transpose(-1, -2) @ torch.cat(d.gs, -2)  # sum over steps of x^T g
        d.xs.clear()
        d.gs.clear()
        return grad, None


class _StepMM(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, W, deferred):
        ctx.save_for_backward(x, W)
        ctx.deferred = deferred
        return x @ W

    @staticmethod
    def backward(ctx, g):
        x, W = ctx.saved_tensors
        ctx.deferred.xs.append(x)
        ctx.deferred.gs.append(g)
        return (g @ W.transpose(-1, -2) if ctx.needs_input_grad[0] else None), None, None


def _padded_groups(codes: torch.Tensor, n_codes: int) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Entries grouped by code (R,) in a padded (n_codes, n_max) layout: the entry feeding each slot
    (padding slots repeat entry 0 and are never read back) and each entry's slot."""
    counts = torch.bincount(codes, minlength=n_codes)  # (P,)
    n_max = int(counts.max())
    order = torch.argsort(codes, stable=True)
    starts = torch.cumsum(counts, 0) - counts  # (P,)
    rank = torch.arange(codes.numel()) - starts[codes[order]]  # rank of each sorted row within its code
    slot = torch.empty_like(codes)
    slot[order] = codes[order] * n_max + rank
    feed = torch.zeros(n_codes * n_max, dtype=torch.long)
    feed[slot] = torch.arange(codes.numel())
    return feed, slot, n_max


def _grouped_delta(h: torch.Tensor, feed: torch.Tensor, slot: torch.Tensor, n_max: int,
                   W_in: "_Deferred", W_out: "_Deferred") -> torch.Tensor:
    """Delta_{k_r}(h_{r mod B}) for each of the R entries r of the code list ``_padded_groups`` was
    built from, by two batched matmuls over the codes: (B, H) -> (R, H)."""
    H = h.shape[1]
    x = h.index_select(0, feed % h.shape[0]).view(-1, n_max, H)  # (K, n_max, H)
    y = W_out.mm(torch.tanh(W_in.mm(x)))  # (K, n_max, H)
    return y.view(-1, H).index_select(0, slot)


class _CodeGradient(torch.autograd.Function):
    """Zeros (B, L, H) whose backward gives the mixing weights w (B, L, K) the gradient of the codes
    that are *not* selected: dL/dw[b, t, k] = <g[b, t], Delta_k(h_t[b])>.

    With straight-through one-hot codes those terms have zero value (w = 0), so they contribute
    nothing forward and nothing to h or the adapter weights; only the codes' gradient needs them.
    The backward runs after every step's (each step consumes the output), when all core states
    h_t are known, and computes the K adapters on all steps in two large matmuls.
    """

    @staticmethod
    def forward(ctx, w, k_seg, adapter_in, adapter_out, cores):
        ctx.save_for_backward(k_seg, adapter_in, adapter_out)
        ctx.cores = cores
        ctx.set_materialize_grads(False)
        B, L, _ = w.shape
        return w.new_zeros(B, L, adapter_in.shape[1])

    @staticmethod
    def backward(ctx, G):  # G (B, L, H)
        if G is None:
            return None, None, None, None, None
        k_seg, W_in, W_out = ctx.saved_tensors
        K, H, _ = W_in.shape
        hs = torch.stack(ctx.cores, 1)  # (B, L, H)
        B, L, _ = hs.shape
        W_in_all = W_in.permute(2, 0, 1).reshape(H, K * H)  # (H, K H)
        W_out_cat = W_out.permute(1, 0, 2).reshape(H, K * H)  # (H, K H): block k = W_out_k
        grad = torch.empty(B * L, K, dtype=G.dtype)
        flat_h, flat_g = hs.reshape(B * L, H), G.reshape(B * L, H)
        step = 4096
        for a in range(0, B * L, step):  # chunks bound the (rows, K H) temporaries
            U = torch.tanh(flat_h[a:a + step] @ W_in_all)  # (n, K H)
            GW = flat_g[a:a + step] @ W_out_cat  # (n, K H): <g, W_out_k u> = (g W_out_k) . u
            grad[a:a + step] = (U * GW).view(-1, K, H).sum(-1)
        grad = grad.view(B, L, K)
        grad.scatter_(2, k_seg[:, None, :].expand(B, L, k_seg.shape[1]), 0.0)  # selected: in the graph
        ctx.cores.clear()
        return grad, None, None, None, None


class Student(nn.Module):
    """Encoder, adapter bank and closed-loop decoder around one shared ``nn.LSTM`` core."""

    def __init__(self, config: StudentConfig | None = None, arm: Arm | None = None):
        super().__init__()
        self.config = cfg = config if config is not None else StudentConfig()
        self.arm = arm if arm is not None else Arm()
        H, K, M = cfg.n_hidden, cfg.n_codes, cfg.n_segments
        self.enc_in = _mlp(OBS_SIZE + cfg.n_muscles, H, H)  # 24 -> H -> H
        self.dec_in = _mlp(OBS_SIZE, H, H)  # 18 -> H -> H
        self.core = nn.LSTM(H, H, batch_first=True)  # weight_ih_l0 (4H, H), weight_hh_l0 (4H, H)
        self.boundary_head = _mlp(H, H, 1)
        self.code_head = _mlp(H, H, K)
        self.task_head = _mlp(H, cfg.task_hidden, cfg.n_tasks)
        bound = 1 / math.sqrt(H)  # nn.Linear's default initialisation
        self.adapter_in = nn.Parameter(torch.empty(K, H, H).uniform_(-bound, bound))  # (K, H_out, H_in)
        self.adapter_out = nn.Parameter(torch.empty(K, H, H).uniform_(-bound, bound) * cfg.adapter_out_scale)
        self.readout = nn.Linear(H, cfg.n_muscles)
        n_feat = cfg.diayn_bins * cfg.n_muscles
        self.discriminators = nn.ModuleList(_mlp(n_feat, cfg.diayn_hidden, cfg.codes_per_segment)
                                            for _ in range(M))
        self.register_buffer("valid_codes", phase_mask(K, M, cfg.phase_split), persistent=False)  # (M, K)
        # x -> (x - shift) / scale on the 18 observations and 6 commands, set by set_input_statistics
        self.register_buffer("input_shift", torch.zeros(OBS_SIZE + cfg.n_muscles))
        self.register_buffer("input_scale", torch.ones(OBS_SIZE + cfg.n_muscles))

    @torch.no_grad()
    def set_input_statistics(self, obs: torch.Tensor, excitation: torch.Tensor, floor: float = 1e-3) -> None:
        """Standardise the inputs of both passes by the mean and standard deviation (over trials and
        steps, floored at ``floor``) of demonstrations ``obs`` (B, L, 18) and ``excitation`` (B, L, 6).

        Without it the encoder reads the teacher's commands (standard deviations 0.006-0.15) and the
        body feedback (muscle velocities about 0.01) nearly unchanged across tasks: a task head on the
        encoder did not learn the five tasks in 150 iterations, and did within 75 once standardised.
        The statistics are buffers, saved with the weights. No-op unless ``config.normalize_inputs``.
        """
        if not self.config.normalize_inputs:
            return
        x = torch.cat([obs, excitation], -1).reshape(-1, OBS_SIZE + self.config.n_muscles).double()
        self.input_shift.copy_(x.mean(0))
        self.input_scale.copy_(x.std(0).clamp_min(floor))

    # ------------------------------------------------------------------ encoder
    def encode(self, obs: torch.Tensor, excitation: torch.Tensor, *, generator: torch.Generator | None = None,
               hard: bool | None = None) -> Encoding:
        """Segment demonstrations: boundary, codes and task logits.

        Parameters
        ----------
        obs : tensor (B, L, 18)
        excitation : tensor (B, L, 6)
            The teacher's muscle commands.
        hard : bool, optional
            Argmax boundary and codes without noise; default ``not self.training``.
        """
        cfg = self.config
        if obs.ndim != 3 or obs.shape[-1] != OBS_SIZE:
            raise ValueError(f"obs: expected (batch, time, {OBS_SIZE}), got shape {tuple(obs.shape)}")
        if excitation.shape != obs.shape[:2] + (cfg.n_muscles,):
            raise ValueError(f"excitation: expected shape {tuple(obs.shape[:2]) + (cfg.n_muscles,)}, "
                             f"got {tuple(excitation.shape)}")
        hard = (not self.training) if hard is None else hard
        x = (torch.cat([obs, excitation], -1) - self.input_shift.to(obs.dtype)) / self.input_scale.to(obs.dtype)
        e, _ = self.core(self.enc_in(x))  # (B, L, H)
        b_logits = self.boundary_head(e).squeeze(-1)  # (B, L)
        b = boundary_sample(b_logits, cfg.tau_b, generator, hard_eval=hard)  # (B, L)
        sigma = segment_mask(b)  # (B, L)
        s = torch.stack([1 - sigma, sigma], 1)  # (B, M, L)
        r = (s @ e) / s.sum(-1, keepdim=True).clamp_min(1e-6)  # (B, M, H)
        logits = self.code_head(r)  # (B, M, K)
        z = straight_through_gumbel(phase_mask_logits(logits, cfg.phase_split), cfg.tau_z, generator,
                                    hard_eval=hard, tau_grad=cfg.tau_z_grad)  # (B, M, K)
        task_logits = self.task_head(r[:, cfg.task_segment])  # (B, n_tasks)
        return Encoding(e, b_logits, b, sigma, logits, z, task_logits)

    # ------------------------------------------------------------------ decoder
    def decode(self, task_inputs: torch.Tensor, z: torch.Tensor, sigma: torch.Tensor, *,
               record_core: bool = False, _impl: str = "fused", _code_grad_tol: float = 1e-7,
               _grad_bf16: bool | None = None) -> DecoderRollout:
        """Closed-loop rollout under codes ``z`` (B, M, K) and segment mask ``sigma`` (B, L).

        The decoder reads ``task_inputs`` (B, L, 4) and its own arm's feedback, never the rule or
        the teacher's commands. With ``config.detach_recurrence`` the LSTM weights enter as
        constants: gradients flow through time, into the decoder MLP, adapters and readout only.

        With one-hot (straight-through) codes only the selected adapters run at each step, and the
        whole rollout is one autograd node with a hand-written reverse pass
        (:func:`cabra_models.fused_student.fused_decoder`); the codes' straight-through gradient,
        which needs every adapter's output, is formed once from all steps after the loop.
        In float32 its after-the-loop gradient products use bfloat16 operands where the CPU has
        bfloat16 matrix units (``_grad_bf16``, see :mod:`cabra_models.fused_student`).
        ``_impl="autograd"`` runs the same selected-adapter step through autograd
        (:class:`_CodeGradient`), ``_impl="dense"`` every adapter at every step (the references
        the tests compare against); soft codes always take the dense path.
        """
        if _impl not in ("fused", "autograd", "dense"):
            raise ValueError(f"_impl must be 'fused', 'autograd' or 'dense', got {_impl!r}")
        cfg, arm = self.config, self.arm
        H, K = cfg.n_hidden, cfg.n_codes
        if task_inputs.ndim != 3 or task_inputs.shape[-1] != N_TASK_OBS:
            raise ValueError(f"task_inputs: expected (batch, time, {N_TASK_OBS}), got {tuple(task_inputs.shape)}")
        B, L, _ = task_inputs.shape
        if z.shape != (B, cfg.n_segments, K):
            raise ValueError(f"z: expected shape {(B, cfg.n_segments, K)}, got {tuple(z.shape)}")
        if sigma.shape != (B, L):
            raise ValueError(f"sigma: expected shape {(B, L)}, got {tuple(sigma.shape)}")
        core = self.core
        W_ih, W_hh, b_ih, b_hh = core.weight_ih_l0, core.weight_hh_l0, core.bias_ih_l0, core.bias_hh_l0
        if cfg.detach_recurrence:
            W_ih, W_hh, b_ih, b_hh = W_ih.detach(), W_hh.detach(), b_ih.detach(), b_hh.detach()
        W1, b1 = self.dec_in[0].weight, self.dec_in[0].bias  # (H, 18), (H,)
        # the input standardisation folded into the first layer: W1 (x - m) / s = (W1 / s) x - (W1 / s) m
        W1 = W1 / self.input_scale[:OBS_SIZE].to(W1.dtype)
        b1 = b1 - W1 @ self.input_shift[:OBS_SIZE].to(W1.dtype)
        W2, b2 = self.dec_in[2].weight, self.dec_in[2].bias  # (H, H), (H,)
        # the second MLP layer folded into the gates: W_ih (W2 a + b2) = (W_ih W2) a + W_ih b2
        A_T = (W_ih @ W2).T  # (H, 4H)
        gate_bias = W_ih @ b2 + b_ih + b_hh  # (4H,)
        W_hh_T = W_hh.T  # (H, 4H)
        W_fb = W1[:, N_TASK_OBS:].T  # (14, H)
        pre = torch.addmm(b1, task_inputs.reshape(B * L, N_TASK_OBS), W1[:, :N_TASK_OBS].T).view(B, L, H)
        # adapter mixing weights of every step, (B, L, K)
        w = (1 - sigma)[..., None] * z[:, None, 0] + sigma[..., None] * z[:, None, 1]
        use = cfg.use_adapters
        zd = z.detach()  # straight-through codes are one-hot up to rounding (1 - s + s)
        one_hot = bool((zd - F.one_hot(zd.argmax(-1), K).to(zd.dtype)).abs().max() <= 1e-6)
        if _impl == "fused" and (not use or (one_hot and (cfg.phase_split or K == 1))):
            return self._decode_fused(pre, W_fb, A_T, gate_bias, W_hh_T, w, zd.argmax(-1), sigma, record_core,
                                      _code_grad_tol, _grad_bf16)
        W_fb, A_T = _Deferred(W_fb), _Deferred(A_T)
        W_r_T, b_r = _Deferred(self.readout.weight.T), self.readout.bias  # (H, 6), (6,)
        mode = None
        if use:
            if not torch.is_grad_enabled() and bool(((w == 0) | (w == 1)).all() and (w.sum(-1) == 1).all()):
                mode = "sparse"  # evaluation: one adapter per row and step
                active = w.argmax(-1)  # (B, L)
            elif one_hot and cfg.phase_split and _impl != "dense":
                mode = "active"  # training: the two selected adapters; the codes' gradient in one batch
                k_seg = z.detach().argmax(-1)  # (B, M) selected codes
                w_act = torch.gather(w, 2, k_seg[:, None, :].expand(B, L, 2))  # (B, L, 2) their weights
                # both segments' rows (2B) grouped by code, one batched matmul per layer and step
                groups = _padded_groups(k_seg.T.reshape(-1), K)
                bank = (_Deferred(self.adapter_in.transpose(1, 2)), _Deferred(self.adapter_out.transpose(1, 2)))
                cores_for_grad: list[torch.Tensor] = []
                inject = _CodeGradient.apply(w, k_seg, self.adapter_in, self.adapter_out, cores_for_grad)  # zeros (B, L, H)
                extra = zip(w_act.unbind(1), inject.unbind(1))
            else:
                mode = "dense"  # every adapter, weighted by w
                W_in_all = _Deferred(self.adapter_in.permute(2, 0, 1).reshape(H, K * H))  # (H, K H): block k = W_in_k^T
                W_out_all = _Deferred(self.adapter_out.transpose(1, 2).reshape(K * H, H))  # (K H, H): block k = W_out_k^T
        if mode != "active":
            extra = ((None, None) for _ in range(L))
        accumulate = cfg.residual_form == "accumulate"
        dtype = W_hh.dtype
        state = arm.reset(batch_size=B, dtype=dtype)
        s0 = state
        ht = torch.zeros(B, H, dtype=dtype)
        c = torch.zeros(B, H, dtype=dtype)
        states, hts, exc, cores = [], [], [], []
        for t, (pre_t, w_t, (wa_t, inj_t)) in enumerate(zip(pre.unbind(1), w.unbind(1), extra)):
            a1 = torch.relu(pre_t + W_fb.mm(arm.observe(state)))  # (B, H)
            gates = torch.addmm(A_T.mm(a1) + gate_bias, ht, W_hh_T)  # (B, 4H): i, f, g, o
            sg = torch.sigmoid(gates)
            c = sg[:, H:2 * H] * c + sg[:, :H] * torch.tanh(gates[:, 2 * H:3 * H])
            h = sg[:, 3 * H:] * torch.tanh(c)  # (B, H)
            if use:
                if mode == "active":
                    cores_for_grad.append(h.detach())
                    D = _grouped_delta(h, *groups, *bank).view(2, B, H)  # Delta_{z_0}(h), Delta_{z_1}(h)
                    delta = wa_t[:, :1] * D[0] + wa_t[:, 1:] * D[1] + inj_t
                elif mode == "sparse":
                    delta = torch.zeros_like(h)
                    a_t = active[:, t]
                    for k in a_t.unique().tolist():
                        rows = (a_t == k).nonzero().squeeze(1)
                        hk = h.index_select(0, rows)
                        delta.index_copy_(0, rows, torch.tanh(hk @ self.adapter_in[k].T) @ self.adapter_out[k].T)
                else:
                    u = torch.tanh(W_in_all.mm(h)).view(B, K, H) * w_t[:, :, None]  # (B, K, H)
                    delta = W_out_all.mm(u.view(B, K * H))  # (B, H)
                ht = (ht if accumulate else h) + delta
            else:
                ht = h
            u_t = torch.sigmoid(W_r_T.mm(ht) + b_r)  # (B, 6)
            state = arm.step(state, u_t)
            states.append(state)
            hts.append(ht)
            exc.append(u_t)
            if record_core:
                cores.append(h)
        S = torch.stack(states, 1)  # (B, L, 42)
        return DecoderRollout(
            hand=torch.cat([s0[:, None, STATE_LAYOUT["hand"]], S[..., STATE_LAYOUT["hand"]]], 1),
            activation=torch.cat([s0[:, None, STATE_LAYOUT["a"]], S[..., STATE_LAYOUT["a"]]], 1),
            excitation=torch.stack(exc, 1), hidden=torch.stack(hts, 1),
            core=torch.stack(cores, 1) if record_core else None)

    def _decode_fused(self, pre, W_fb, A_T, gate_bias, W_hh_T, w, codes, sigma, record_core, tol, grad_bf16):
        """The decoder through :func:`~cabra_models.fused_student.fused_decoder` (one-hot codes),
        from the terms :meth:`decode` prepared."""
        cfg, arm = self.config, self.arm
        B, L, _ = pre.shape
        if not cfg.use_adapters:
            codes, valid, seg = codes[:, :0], self.valid_codes[:0], sigma.new_zeros(B, L, 0)
        elif cfg.phase_split:
            valid, seg = self.valid_codes, torch.stack([1 - sigma, sigma], -1).detach()
        else:  # a single code (K = 1): both segments use it
            codes, valid, seg = codes[:, :1], self.valid_codes[:1], sigma.new_ones(B, L, 1)
        state0 = arm.reset(batch_size=B, dtype=W_hh_T.dtype)
        S, hidden, exc, core = fused_decoder(
            pre, W_fb, A_T, gate_bias, W_hh_T, self.readout.weight,
            self.readout.bias, w if cfg.use_adapters else None, self.adapter_in, self.adapter_out, codes, seg,
            valid, state0, arm._packed, accumulate=cfg.residual_form == "accumulate", record_core=record_core,
            code_grad_tol=tol, grad_bf16=grad_bf16)
        return DecoderRollout(
            hand=torch.cat([state0[:, None, STATE_LAYOUT["hand"]], S[..., STATE_LAYOUT["hand"]]], 1),
            activation=torch.cat([state0[:, None, STATE_LAYOUT["a"]], S[..., STATE_LAYOUT["a"]]], 1),
            excitation=exc, hidden=hidden, core=core if record_core else None)

    def forward(self, batch: StudentBatch, *, generator: torch.Generator | None = None,
                hard: bool | None = None) -> tuple[Encoding, DecoderRollout]:
        """Encoder pass, then the decoder under the sampled codes and boundary."""
        enc = self.encode(batch.obs, batch.excitation, generator=generator, hard=hard)
        return enc, self.decode(batch.task_inputs, enc.z, enc.sigma)

    # ------------------------------------------------------------------ losses
    def diayn_features(self, excitation: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """Segment-pooled muscle commands: (B, L, 6), (B, L) -> (B, M, bins * 6).

        Each segment's steps (weighted by its soft mask, detached) are split into ``diayn_bins``
        equal parts of its mass; each bin is the weighted mean excitation over its steps.
        """
        n_bins = self.config.diayn_bins
        with torch.no_grad():
            s = torch.stack([1 - sigma, sigma], 1)  # (B, M, L)
            pos = torch.cumsum(s, -1) / s.sum(-1, keepdim=True).clamp_min(1e-6)  # (B, M, L) in (0, 1]
            bin_of = (pos * n_bins).ceil().clamp(1, n_bins).long() - 1  # (B, M, L)
            W = F.one_hot(bin_of, n_bins).to(s.dtype) * s[..., None]  # (B, M, L, bins)
            W = W / W.sum(2, keepdim=True).clamp_min(1e-6)
        B, M, L, _ = W.shape
        feats = W.permute(0, 1, 3, 2).reshape(B, M * n_bins, L) @ excitation  # (B, M*bins, 6)
        return feats.reshape(B, M, -1)

    def loss(self, batch: StudentBatch, enc: Encoding, dec: DecoderRollout) -> tuple[torch.Tensor, dict[str, float]]:
        """Total loss and its weighted parts (floats; ``hand_l1`` unweighted, in metres)."""
        cfg = self.config
        L = batch.n_steps
        hand = hand_l1(dec.hand, batch.hand)
        log_prior = poisson_log_prior(L, batch.midpoint, dtype=enc.boundary_logits.dtype)
        feats = self.diayn_features(dec.excitation, enc.sigma)  # (B, M, 18)
        offsets = self.valid_codes.float().argmax(-1)  # (M,) first valid code of each segment
        diayn = sum(F.cross_entropy(disc(feats[:, m]), enc.z[:, m].detach().argmax(-1) - offsets[m])
                    for m, disc in enumerate(self.discriminators))
        parts = {
            "hand": cfg.hand * hand,
            "kl_z": cfg.beta_z * kl_codes_uniform(enc.code_logits, cfg.phase_split, over=cfg.kl_z_over),
            "kl_b": cfg.beta_b * kl_boundary(enc.boundary_logits, log_prior),
            "rate": cfg.rate * dec.hidden.abs().mean(),
            "muscle": cfg.muscle * dec.activation.abs().sum(-1).mean(),
            "diayn": cfg.diayn * diayn,
            "excitation": cfg.excitation * (dec.excitation - batch.excitation).abs().sum(-1).mean(),
            "task": cfg.task * F.cross_entropy(enc.task_logits, batch.task_index),
        }
        entropy = code_entropy(enc.code_logits, cfg.phase_split)
        if cfg.entropy_z:
            parts["entropy_z"] = cfg.entropy_z * entropy
        total = sum(parts.values())
        out = {k: float(v.detach()) for k, v in parts.items()}
        out["hand_l1"] = float(hand.detach())
        out["code_entropy"] = float(entropy.detach())
        return total, out


# ---------------------------------------------------------------------- data
def batch_from_demonstrations(demos, index: np.ndarray | torch.Tensor | None = None) -> StudentBatch:
    """A :class:`StudentBatch` from one :class:`~cabra_models.rollout.Demonstrations` (or several
    sharing a delay, concatenated), optionally the rows ``index``.

    Example
    -------
    >>> from cabra_models.rollout import record_demonstrations
    >>> from cabra_models.teacher import Teacher, TeacherConfig
    >>> demos = record_demonstrations(Teacher(TeacherConfig(n_hidden=8)), tasks=["FullReach"], delays=[25])
    >>> batch_from_demonstrations(demos["FullReach", 25], [0, 3]).obs.shape
    torch.Size([2, 275, 18])
    """
    group = list(demos) if isinstance(demos, (list, tuple)) else [demos]
    if len({d.n_steps for d in group}) != 1:
        raise ValueError(f"demonstrations to batch must share their length, got {sorted({d.n_steps for d in group})}")
    cat = lambda name: torch.cat([getattr(d, name) for d in group], 0)  # noqa: E731
    n = [d.obs.shape[0] for d in group]
    batch = dict(obs=cat("obs"), excitation=cat("excitation"), task_inputs=cat("task_inputs"), hand=cat("hand"),
                 task_index=torch.cat([torch.full((k,), d.task_index, dtype=torch.long) for k, d in zip(n, group)]),
                 midpoint=torch.cat([torch.full((k,), d.midpoint, dtype=torch.long) for k, d in zip(n, group)]))
    if index is not None:
        idx = torch.as_tensor(np.asarray(index), dtype=torch.long)
        batch = {k: v.index_select(0, idx) for k, v in batch.items()}
    return StudentBatch(**batch)


def _by_delay(demos: Mapping) -> dict[int, list]:
    groups: dict[int, list] = {}
    for (task, D), d in sorted(demos.items(), key=lambda kv: (kv[0][1], FULL_TASKS.index(kv[0][0]))):
        groups.setdefault(D, []).append(d)
    return groups


# ---------------------------------------------------------------------- evaluation
@torch.no_grad()
def evaluate_student(student: Student, demos: Mapping, *, record: bool = False) -> dict:
    """Held-out hand L1 to the teacher per task, with the encoder's natural (argmax) codes and boundary.

    Parameters
    ----------
    demos : dict (task, delay) -> Demonstrations
        Held-out demonstrations (e.g. the 32 test directions at every delay).
    record : bool
        Also return the decoder's core states and codes (``"rollouts"``), for :func:`adapter_ranks`.

    Returns
    -------
    dict with ``tasks`` (per task: ``hand_l1`` in m, the majority ``code_pair`` (ext, ret) and the
    fraction of trials that chose it, ``code_agreement``; the majority extension and retraction codes
    on their own, ``ext_code``/``ret_code``, with ``ext_agreement``/``ret_agreement``; the mean
    boundary step minus the midpoint), ``mean`` and ``worst`` hand L1, and ``distinct_ext_codes``
    (how many different majority extension codes the tasks use).

    Example
    -------
    >>> ev = evaluate_student(student, heldout)            # doctest: +SKIP
    >>> ev["tasks"]["FullReach"]["hand_l1"], ev["tasks"]["FullReach"]["code_pair"]   # doctest: +SKIP
    (0.0081, (2, 5))
    """
    was = student.training
    student.eval()
    err: dict[int, list] = {}
    pairs: dict[int, list] = {}
    shift: dict[int, list] = {}
    rollouts = []
    for D, group in _by_delay(demos).items():
        batch = batch_from_demonstrations(group)
        enc = student.encode(batch.obs, batch.excitation, hard=True)
        dec = student.decode(batch.task_inputs, enc.z, enc.sigma, record_core=record)
        e = (dec.hand - batch.hand).abs().sum(-1).mean(-1)  # (B,)
        codes = enc.z.argmax(-1)  # (B, M)
        bstep = enc.boundary.argmax(-1) - batch.midpoint  # (B,)
        for i, k in enumerate(batch.task_index.tolist()):
            err.setdefault(k, []).append(float(e[i]))
            pairs.setdefault(k, []).append(tuple(codes[i].tolist()))
            shift.setdefault(k, []).append(float(bstep[i]))
        if record:
            rollouts.append({"core": dec.core, "task_index": batch.task_index, "codes": codes,
                             "sigma": enc.sigma})
    student.train(was)
    tasks = {}
    for k in sorted(err):
        n = len(pairs[k])
        (pair, count), = Counter(pairs[k]).most_common(1)
        (ext, n_ext), = Counter(p[0] for p in pairs[k]).most_common(1)
        (ret, n_ret), = Counter(p[1] for p in pairs[k]).most_common(1)
        tasks[FULL_TASKS[k]] = {"hand_l1": float(np.mean(err[k])), "code_pair": pair, "code_agreement": count / n,
                                "ext_code": ext, "ext_agreement": n_ext / n, "ret_code": ret,
                                "ret_agreement": n_ret / n, "boundary_shift": float(np.mean(shift[k]))}
    l1 = [v["hand_l1"] for v in tasks.values()]
    out = {"tasks": tasks, "mean": float(np.mean(l1)), "worst": float(np.max(l1)),
           "distinct_ext_codes": len({v["ext_code"] for v in tasks.values()})}
    if record:
        out["rollouts"] = rollouts
    return out


@torch.no_grad()
def adapter_ranks(student: Student, rollouts: list[dict], *, time_stride: int = 10, max_trials: int = 160,
                  n_boot: int = 10, seed: int = 0, threshold: float = 0.95) -> dict[str, float]:
    """Effective ranks for the paper's Figure 4B from recorded closed-loop rollouts.

    From the decoder's core states h_t (every ``time_stride``-th step of at most ``max_trials``
    trials, evenly spaced over all tasks and delays, for the cost of the bootstrap): the
    core manifold's rank; each adapter's perturbation Delta_k(h_t) (averaged over adapters); the
    union of all adapters' perturbations (stacked as samples). Mean and bootstrap standard error
    over trials (``n_boot`` resamples).

    Example
    -------
    >>> ev = evaluate_student(student, heldout, record=True)       # doctest: +SKIP
    >>> adapter_ranks(student, ev["rollouts"])["core_mean"]        # doctest: +SKIP
    31.2
    """
    from cabra_analysis.rank import bootstrap_effective_rank_np

    H, K = student.config.n_hidden, student.config.n_codes
    n_t = min(r["core"].shape[1] for r in rollouts)
    h = torch.cat([r["core"][:, :n_t:time_stride] for r in rollouts], 0)  # (N, T', H)
    if h.shape[0] > max_trials:
        h = h[torch.linspace(0, h.shape[0] - 1, max_trials).round().long()]
    N, T, _ = h.shape
    flat = h.reshape(N * T, H)
    deltas = torch.stack([torch.tanh(flat @ student.adapter_in[k].T) @ student.adapter_out[k].T
                          for k in range(K)], 0).reshape(K, N, T, H)  # (K, N, T, H)

    def stats(x: np.ndarray) -> tuple[float, float]:
        boots = bootstrap_effective_rank_np(x, n_boot=n_boot, seed=seed, threshold=threshold).astype(float)
        return float(boots.mean(-1).mean()), float(boots.std(-1, ddof=1).mean() if n_boot > 1 else 0.0)

    out = {}
    out["core_mean"], out["core_se"] = stats(h.numpy())
    out["adapter_mean"], out["adapter_se"] = stats(deltas.numpy())  # (K, ...) -> averaged over adapters
    union = deltas.permute(1, 0, 2, 3).reshape(N, K * T, H)  # samples of every adapter, per trial
    out["union_mean"], out["union_se"] = stats(union.numpy())
    return out


@torch.no_grad()
def forced_codes(student: Student, demos: Mapping):
    """Hand L1 under every forced (extension, retraction) code pair: a task x ext x ret DataArray.

    The boundary is the encoder's natural (argmax) one; the codes are overridden by one-hot codes,
    the decoder runs in closed loop and its hand is compared with the teacher's (mean over steps
    and trials, metres).

    Parameters
    ----------
    demos : dict (task, delay) -> Demonstrations
        A few directions and one delay are enough (the work is 25 rollouts per trial).

    Example
    -------
    >>> table = forced_codes(student, heldout)                   # doctest: +SKIP
    >>> table.dims                                              # doctest: +SKIP
    ('task', 'ext', 'ret')
    """
    import xarray as xr

    from cabra_analysis import dims

    cfg = student.config
    if not cfg.phase_split:
        raise ValueError("forced (extension, retraction) code pairs need the phase split (phase_split=True)")
    P = cfg.codes_per_segment
    ext_codes, ret_codes = list(range(P)), list(range(P, 2 * P))
    was = student.training
    student.eval()
    sums = np.zeros((cfg.n_tasks, P, P))
    counts = np.zeros(cfg.n_tasks)
    tasks_seen = set()
    for D, group in _by_delay(demos).items():
        batch = batch_from_demonstrations(group)
        B = batch.obs.shape[0]
        enc = student.encode(batch.obs, batch.excitation, hard=True)
        z = torch.zeros(P, P, B, 2, cfg.n_codes)
        for i, e in enumerate(ext_codes):
            for j, r in enumerate(ret_codes):
                z[i, j, :, 0, e] = 1.0
                z[i, j, :, 1, r] = 1.0
        rep = lambda x: x[None].expand(P * P, *x.shape).reshape(P * P * B, *x.shape[1:])  # noqa: E731
        dec = student.decode(rep(batch.task_inputs), z.reshape(P * P * B, 2, cfg.n_codes), rep(enc.sigma))
        err = (dec.hand - rep(batch.hand)).abs().sum(-1).mean(-1).reshape(P, P, B)  # (ext, ret, B)
        for k in batch.task_index.unique().tolist():
            rows = batch.task_index == k
            sums[k] += err[:, :, rows].sum(-1).numpy()
            counts[k] += int(rows.sum())
            tasks_seen.add(k)
    student.train(was)
    ks = sorted(tasks_seen)
    table = sums[ks] / counts[ks, None, None]
    return xr.DataArray(table, dims=(dims.TASK, EXT, RET),
                        coords={dims.TASK: [FULL_TASKS[k] for k in ks], EXT: ext_codes, RET: ret_codes},
                        name="hand_l1",
                        attrs={"units": "m", "method": "forced one-hot codes, natural boundary, closed loop",
                               "residual_form": cfg.residual_form,
                               "checkpoint_hash": getattr(student, "checkpoint_sha256", "") or ""})
