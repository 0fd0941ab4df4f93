"""The CABRA student: a CompILE encoder, a bank of K adapters and a closed-loop decoder around one LSTM.

Encoder pass (reads the teacher's demonstration, never the rule)::

    x_t   = MLP_enc([obs_t (18), teacher excitation_t (6)])           (B, L, H)
    e_t   = LSTM(x)_t                                                 (B, L, H)
    b     = GumbelSoftmax_t(boundary_head(e) / tau_b)                  (B, L)   one boundary (M = 2)
    sigma = cumsum_t b;  s_0 = 1 - sigma, s_1 = sigma                  (B, L)
    r_m   = sum_t s_m[t] e_t / sum_t s_m[t]                           (B, M, H) segment-pooled encodings
    z_m   = ST-GumbelSoftmax(phase_mask(code_head(r_m)) / tau_z)      (B, M, K) one-hot forward
    task  = task_head(r_{task_segment})                               (B, 5)

Decoder pass (closed loop through :class:`~cabra_models.plant.arm.Arm`; the LSTM weights detached, so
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
...                      cues=torch.zeros(B, L, 4), hand=torch.zeros(B, L + 1, 2),
...                      task_index=torch.zeros(B, dtype=torch.long), midpoint=torch.full((B,), 20))
>>> enc, dec = student(batch, generator=torch.Generator().manual_seed(0))
>>> enc.z.shape, dec.hand.shape, dec.excitation.shape
(torch.Size([3, 2, 4]), torch.Size([3, 41, 2]), torch.Size([3, 40, 6]))
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from cabra_models.networks._kernels.student_decoder import fused_decoder
from cabra_models.networks.segmentation import (
    boundary_sample,
    code_entropy,
    kl_boundary,
    kl_codes_uniform,
    phase_mask,
    phase_mask_logits,
    poisson_log_prior,
    segment_mask,
    straight_through_gumbel,
)
from cabra_models.networks.teacher import (
    OBSERVATION_CUES,
    OBSERVATION_FEEDBACK,
    OBSERVATION_SIZE,
    hand_l1,
)
from cabra_models.plant.arm import STATE_LAYOUT, Arm
from cabra_models.plant.tasks import FULL_TASKS, N_CUES
from cabra_models.runtime import check_fields

__all__ = ["DecoderRollout", "DecoderTerms", "Encoding", "Student", "StudentBatch", "StudentConfig"]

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
        check_fields(self, positive=("n_hidden", "n_codes", "n_segments", "n_tasks", "n_muscles", "task_hidden",
                                     "diayn_hidden", "diayn_bins", "tau_z", "tau_z_grad", "tau_b"))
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
    cues: torch.Tensor  # (B, L, 4) the task part of obs (the decoder's task inputs)
    hand: torch.Tensor  # (B, L+1, 2) teacher's hand, reset first
    task_index: torch.Tensor  # (B,) int64 into FULL_TASKS
    midpoint: torch.Tensor  # (B,) int64 step of the movement turn

    def __post_init__(self):
        B, L = self.obs.shape[:2]
        want = {"obs": (B, L, OBSERVATION_SIZE), "excitation": (B, L, 6), "cues": (B, L, N_CUES),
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

    @classmethod
    def from_states(cls, state0: torch.Tensor, states: torch.Tensor, excitation: torch.Tensor,
                    hidden: torch.Tensor, core: torch.Tensor | None = None) -> "DecoderRollout":
        """From the arm's initial state (B, 42), its states after each step (B, L, 42) and the
        network's outputs."""
        return cls(hand=torch.cat([state0[:, None, STATE_LAYOUT["hand"]], states[..., STATE_LAYOUT["hand"]]], 1),
                   activation=torch.cat([state0[:, None, STATE_LAYOUT["a"]], states[..., STATE_LAYOUT["a"]]], 1),
                   excitation=excitation, hidden=hidden, core=core)


def _mlp(n_in: int, n_hidden: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, n_hidden), nn.ReLU(), nn.Linear(n_hidden, n_out))


@dataclass
class DecoderTerms:
    """What the decoder's loop reads, folded once per rollout from the weights and the cues.

    The input standardisation is folded into the first MLP layer and the second layer into the LSTM
    gates, so each step is ``a_t = relu(pre_t + fb_t W_fb)``, ``gates = a_t A + h~_{t-1} W_hh + bias``.
    """

    pre: torch.Tensor  # (B, L, H) cue part of the first layer, all steps at once
    W_fb: torch.Tensor  # (14, H) feedback part of the first layer
    A_T: torch.Tensor  # (H, 4H) second layer folded into the input gates
    gate_bias: torch.Tensor  # (4H,)
    W_hh_T: torch.Tensor  # (H, 4H) recurrence (detached with config.detach_recurrence)



class Student(nn.Module):
    """Encoder, adapter bank and closed-loop decoder around one shared ``nn.LSTM`` core."""

    def __init__(self, config: StudentConfig | None = None, arm: Arm | None = None):
        super().__init__()
        self.config = cfg = config if config is not None else StudentConfig()
        self.arm = arm if arm is not None else Arm()
        H, K, M = cfg.n_hidden, cfg.n_codes, cfg.n_segments
        self.enc_in = _mlp(OBSERVATION_SIZE + cfg.n_muscles, H, H)  # 24 -> H -> H
        self.dec_in = _mlp(OBSERVATION_SIZE, H, H)  # 18 -> H -> H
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
        self.register_buffer("input_shift", torch.zeros(OBSERVATION_SIZE + cfg.n_muscles))
        self.register_buffer("input_scale", torch.ones(OBSERVATION_SIZE + cfg.n_muscles))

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
        x = torch.cat([obs, excitation], -1).reshape(-1, OBSERVATION_SIZE + self.config.n_muscles).double()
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
        if obs.ndim != 3 or obs.shape[-1] != OBSERVATION_SIZE:
            raise ValueError(f"obs: expected (batch, time, {OBSERVATION_SIZE}), got shape {tuple(obs.shape)}")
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
    def decoder_terms(self, cues: torch.Tensor) -> DecoderTerms:
        """The folded weights and cue drive of one decoder rollout (see :class:`DecoderTerms`)."""
        cfg = self.config
        if cues.ndim != 3 or cues.shape[-1] != N_CUES:
            raise ValueError(f"cues: expected (batch, time, {N_CUES}), got {tuple(cues.shape)}")
        B, L, _ = cues.shape
        H = cfg.n_hidden
        core = self.core
        W_ih, W_hh, b_ih, b_hh = core.weight_ih_l0, core.weight_hh_l0, core.bias_ih_l0, core.bias_hh_l0
        if cfg.detach_recurrence:
            W_ih, W_hh, b_ih, b_hh = W_ih.detach(), W_hh.detach(), b_ih.detach(), b_hh.detach()
        W1, b1 = self.dec_in[0].weight, self.dec_in[0].bias  # (H, 18), (H,)
        # the input standardisation folded into the first layer: W1 (x - m) / s = (W1 / s) x - (W1 / s) m
        W1 = W1 / self.input_scale[:OBSERVATION_SIZE].to(W1.dtype)
        b1 = b1 - W1 @ self.input_shift[:OBSERVATION_SIZE].to(W1.dtype)
        W2, b2 = self.dec_in[2].weight, self.dec_in[2].bias  # (H, H), (H,)
        # the second MLP layer folded into the gates: W_ih (W2 a + b2) = (W_ih W2) a + W_ih b2
        pre = torch.addmm(b1, cues.reshape(B * L, N_CUES), W1[:, OBSERVATION_CUES].T).view(B, L, H)
        return DecoderTerms(pre=pre, W_fb=W1[:, OBSERVATION_FEEDBACK].T, A_T=(W_ih @ W2).T,
                            gate_bias=W_ih @ b2 + b_ih + b_hh, W_hh_T=W_hh.T)

    def _check_codes(self, cues: torch.Tensor, z: torch.Tensor, sigma: torch.Tensor) -> None:
        B, L = cues.shape[:2]
        if z.shape != (B, self.config.n_segments, self.config.n_codes):
            raise ValueError(f"z: expected shape {(B, self.config.n_segments, self.config.n_codes)}, "
                             f"got {tuple(z.shape)}")
        if sigma.shape != (B, L):
            raise ValueError(f"sigma: expected shape {(B, L)}, got {tuple(sigma.shape)}")

    def decode(self, cues: torch.Tensor, z: torch.Tensor, sigma: torch.Tensor, *,
               record_core: bool = False) -> DecoderRollout:
        """Closed-loop rollout under codes ``z`` (B, M, K) and segment mask ``sigma`` (B, L).

        The decoder reads the ``cues`` (B, L, 4: speed, go cue, visual target) and its own arm's
        feedback, never the rule or the teacher's commands. With ``config.detach_recurrence`` the
        LSTM weights enter as constants: gradients flow through time, into the decoder MLP, adapters
        and readout only.

        With one-hot (straight-through) codes only the selected adapters run at each step, and the
        whole rollout is one autograd node with a hand-written reverse pass
        (:mod:`cabra_models.networks._kernels.student_decoder`); the codes' straight-through gradient, which
        needs every adapter's output, is formed once from all steps after the loop. Soft codes take
        :meth:`decode_reference`, the plain-autograd rollout the fused path is tested against.
        """
        cfg = self.config
        terms = self.decoder_terms(cues)
        self._check_codes(cues, z, sigma)
        zd = z.detach()  # straight-through codes are one-hot up to rounding (1 - s + s)
        one_hot = bool((zd - F.one_hot(zd.argmax(-1), cfg.n_codes).to(zd.dtype)).abs().max() <= 1e-6)
        if not cfg.use_adapters or (one_hot and (cfg.phase_split or cfg.n_codes == 1)):
            return self._decode_fused(terms, self.mixing_weights(z, sigma), zd.argmax(-1), sigma, record_core)
        return self.decode_reference(cues, z, sigma, record_core=record_core)

    def adapter_perturbation(self, h: torch.Tensor, code: int | None = None) -> torch.Tensor:
        """Adapter ``code``'s perturbation of core states ``h`` (..., H), Delta_k(h) = W_out_k tanh(W_in_k h)
        (..., H), or with ``code=None`` every adapter's, stacked first: (K, ..., H). The decoder adds the
        active codes' perturbations, weighted by their mixing weights, to the core state the readout reads.

        Example
        -------
        >>> student = Student(StudentConfig(n_hidden=8))
        >>> h = torch.randn(3, 8)
        >>> tuple(student.adapter_perturbation(h).shape), tuple(student.adapter_perturbation(h, 2).shape)
        ((10, 3, 8), (3, 8))
        """
        K, H = self.config.n_codes, self.config.n_hidden
        if not self.config.use_adapters:
            raise ValueError("adapter_perturbation: this student has no adapters (use_adapters=False)")
        if h.shape[-1:] != (H,):
            raise ValueError(f"adapter_perturbation: expected core states of shape (..., {H}), got {tuple(h.shape)}")
        if code is not None:
            if not 0 <= code < K:
                raise ValueError(f"adapter_perturbation: code must be in [0, {K}), got {code}")
            return torch.tanh(h @ self.adapter_in[code].T) @ self.adapter_out[code].T
        flat = h.reshape(-1, H)
        return torch.stack([torch.tanh(flat @ self.adapter_in[k].T) @ self.adapter_out[k].T
                            for k in range(K)], 0).reshape(K, *h.shape)

    @staticmethod
    def mixing_weights(z: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """Each step's adapter weights w (B, L, K) = (1 - sigma_t) z_0 + sigma_t z_1."""
        return (1 - sigma)[..., None] * z[:, None, 0] + sigma[..., None] * z[:, None, 1]

    def decode_reference(self, cues: torch.Tensor, z: torch.Tensor, sigma: torch.Tensor, *,
                         record_core: bool = False) -> DecoderRollout:
        """The decoder as plain autograd: every adapter at every step, weighted by its mixing weight.

        The same rollout as :meth:`decode`, written step by step with torch operations only; soft
        codes use it, and the tests hold the fused path to it (to 1e-9 in float64).
        """
        self._check_codes(cues, z, sigma)
        return self._decode_plain(cues, self.mixing_weights(z, sigma), record_core)

    def decode_weights(self, cues: torch.Tensor, w: torch.Tensor, *, record_core: bool = False,
                       fused: bool = True) -> DecoderRollout:
        """Closed-loop rollout under per-step adapter weights ``w`` (B, L, K) over all K codes.

        ``D_t = sum_k w[:, t, k] Delta_k(h_t)``, with no phase mask and no segments: the transfer
        policy of :mod:`cabra_models.experiments.transfer` (soft weights, or one-hot ones for its hard
        variant). The decoder reads ``cues`` (B, L, 4) and its arm's feedback, as in :meth:`decode`.

        ``fused`` runs :func:`~cabra_models.networks._kernels.student_decoder.fused_decoder` with every code
        as a slot (slot k holds code k in every row, segment weight 1): its forward adds
        ``w[:, t, k] Delta_k(h_t)`` for each slot and its reverse loop forms ``dL/dw[:, t, k]`` of
        every selected slot, i.e. of all codes, exactly. Each slot may take only its own code
        (``valid`` = the identity), so the kernel's after-the-loop pass over a slot's *other*
        valid codes, which would recompute those same terms K times over, is skipped.
        ``fused=False`` is the plain-autograd rollout (:meth:`decode_reference`'s loop) it is
        tested against.

        Example
        -------
        >>> student = Student(StudentConfig(n_hidden=16, n_codes=4))
        >>> w = torch.full((2, 30, 4), 0.25, requires_grad=True)
        >>> out = student.decode_weights(torch.zeros(2, 30, 4), w)
        >>> out.hand.shape, out.hidden.shape
        (torch.Size([2, 31, 2]), torch.Size([2, 30, 16]))
        """
        cfg = self.config
        if not cfg.use_adapters:
            raise ValueError("decode_weights weights the adapters; this student has none (use_adapters=False)")
        if cues.ndim != 3:
            raise ValueError(f"cues: expected (batch, time, {N_CUES}), got {tuple(cues.shape)}")
        B, L = cues.shape[:2]
        K = cfg.n_codes
        if w.shape != (B, L, K):
            raise ValueError(f"w: expected shape {(B, L, K)} (batch, time, codes), got {tuple(w.shape)}")
        if not fused:
            return self._decode_plain(cues, w, record_core)
        terms = self.decoder_terms(cues)
        arm = self.arm
        codes = torch.arange(K).expand(B, K).contiguous()  # (B, K): slot k holds code k
        seg = w.new_ones(B, L, K).detach()
        valid = torch.eye(K, dtype=torch.bool)  # (K, K): slot k may take code k only
        state0 = arm.reset(batch_size=B, dtype=terms.W_hh_T.dtype)
        S, hidden, exc, core = fused_decoder(
            terms.pre, terms.W_fb, terms.A_T, terms.gate_bias, terms.W_hh_T, self.readout.weight,
            self.readout.bias, w.to(terms.W_hh_T.dtype), self.adapter_in, self.adapter_out, codes, seg, valid,
            state0, arm.packed_params, accumulate=cfg.residual_form == "accumulate", record_core=record_core)
        return DecoderRollout.from_states(state0, S, exc, hidden, core if record_core else None)

    def _decode_plain(self, cues: torch.Tensor, w: torch.Tensor, record_core: bool) -> DecoderRollout:
        """The plain-autograd decoder loop under per-step adapter weights ``w`` (B, L, K)."""
        cfg, arm = self.config, self.arm
        H, K = cfg.n_hidden, cfg.n_codes
        terms = self.decoder_terms(cues)
        B, L, _ = cues.shape
        W_in_all = self.adapter_in.permute(2, 0, 1).reshape(H, K * H)  # (H, K H): block k = W_in_k^T
        W_out_all = self.adapter_out.transpose(1, 2).reshape(K * H, H)  # (K H, H): block k = W_out_k^T
        accumulate = cfg.residual_form == "accumulate"
        dtype = terms.W_hh_T.dtype
        state0 = state = arm.reset(batch_size=B, dtype=dtype)
        ht = torch.zeros(B, H, dtype=dtype)
        c = torch.zeros(B, H, dtype=dtype)
        states, hts, exc, cores = [], [], [], []
        for pre_t, w_t in zip(terms.pre.unbind(1), w.unbind(1)):
            a1 = torch.relu(pre_t + arm.observe(state) @ terms.W_fb)  # (B, H)
            gates = torch.addmm(a1 @ terms.A_T + terms.gate_bias, ht, terms.W_hh_T)  # (B, 4H): i, f, g, o
            sg = torch.sigmoid(gates)
            c = sg[:, H:2 * H] * c + sg[:, :H] * torch.tanh(gates[:, 2 * H:3 * H])
            h = sg[:, 3 * H:] * torch.tanh(c)  # (B, H)
            if cfg.use_adapters:
                u = torch.tanh(h @ W_in_all).view(B, K, H) * w_t[:, :, None]  # (B, K, H)
                ht = (ht if accumulate else h) + u.view(B, K * H) @ W_out_all
            else:
                ht = h
            u_t = torch.sigmoid(ht @ self.readout.weight.T + self.readout.bias)  # (B, 6)
            state = arm.step(state, u_t)
            states.append(state)
            hts.append(ht)
            exc.append(u_t)
            cores.append(h)
        return DecoderRollout.from_states(state0, torch.stack(states, 1), torch.stack(exc, 1), torch.stack(hts, 1),
                             torch.stack(cores, 1) if record_core else None)

    def _decode_fused(self, terms: DecoderTerms, w: torch.Tensor, codes: torch.Tensor, sigma: torch.Tensor,
                      record_core: bool) -> DecoderRollout:
        """The decoder through :func:`~cabra_models.networks._kernels.student_decoder.fused_decoder` (one-hot
        ``codes`` (B, M), their weights ``w`` (B, L, K))."""
        cfg, arm = self.config, self.arm
        B, L, _ = terms.pre.shape
        if not cfg.use_adapters:
            codes, valid, seg = codes[:, :0], self.valid_codes[:0], sigma.new_zeros(B, L, 0)
        elif cfg.phase_split:
            valid, seg = self.valid_codes, torch.stack([1 - sigma, sigma], -1).detach()
        else:  # a single code (K = 1): both segments use it
            codes, valid, seg = codes[:, :1], self.valid_codes[:1], sigma.new_ones(B, L, 1)
        state0 = arm.reset(batch_size=B, dtype=terms.W_hh_T.dtype)
        S, hidden, exc, core = fused_decoder(
            terms.pre, terms.W_fb, terms.A_T, terms.gate_bias, terms.W_hh_T, self.readout.weight,
            self.readout.bias, w if cfg.use_adapters else None, self.adapter_in, self.adapter_out, codes, seg,
            valid, state0, arm.packed_params, accumulate=cfg.residual_form == "accumulate", record_core=record_core)
        return DecoderRollout.from_states(state0, S, exc, hidden, core if record_core else None)

    def forward(self, batch: StudentBatch, *, generator: torch.Generator | None = None,
                hard: bool | None = None) -> tuple[Encoding, DecoderRollout]:
        """Encoder pass, then the decoder under the sampled codes and boundary."""
        enc = self.encode(batch.obs, batch.excitation, generator=generator, hard=hard)
        return enc, self.decode(batch.cues, enc.z, enc.sigma)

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
