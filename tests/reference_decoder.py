"""The student decoder's selected-adapter path through autograd: a second reference for the
fused decoder, kept next to the test that uses it (``test_student.py``).

Only the two selected adapters run at each step, their rows grouped by code into one batched
matmul per layer and step; the codes' straight-through gradient, which needs every adapter, is
injected by :class:`_CodeGradient` and formed once after the loop. Weight gradients are formed
once from all steps (:class:`_Deferred`). It computes the same rollout and gradients as
``Student.decode_reference`` (every adapter at every step) by a different route.
"""
from __future__ import annotations

import torch

from cabra_models.networks.student import DecoderRollout, Student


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


def decode_selected_autograd(student: Student, cues: torch.Tensor, z: torch.Tensor,
                             sigma: torch.Tensor) -> DecoderRollout:
    """The decoder with one-hot, phase-split codes ``z`` (B, 2, K), through autograd."""
    cfg, arm = student.config, student.arm
    assert cfg.use_adapters and cfg.phase_split
    H, K = cfg.n_hidden, cfg.n_codes
    B, L, _ = cues.shape
    terms = student.decoder_terms(cues)
    w = student.mixing_weights(z, sigma)  # (B, L, K)
    W_fb, A_T = _Deferred(terms.W_fb), _Deferred(terms.A_T)
    W_r_T, b_r = _Deferred(student.readout.weight.T), student.readout.bias  # (H, 6), (6,)
    k_seg = z.detach().argmax(-1)  # (B, M) selected codes
    w_act = torch.gather(w, 2, k_seg[:, None, :].expand(B, L, 2))  # (B, L, 2) their weights
    groups = _padded_groups(k_seg.T.reshape(-1), K)  # both segments' rows (2B) grouped by code
    bank = (_Deferred(student.adapter_in.transpose(1, 2)), _Deferred(student.adapter_out.transpose(1, 2)))
    cores_for_grad: list[torch.Tensor] = []
    inject = _CodeGradient.apply(w, k_seg, student.adapter_in, student.adapter_out, cores_for_grad)  # zeros (B, L, H)
    accumulate = cfg.residual_form == "accumulate"
    dtype = terms.W_hh_T.dtype
    state0 = state = arm.reset(batch_size=B, dtype=dtype)
    ht = torch.zeros(B, H, dtype=dtype)
    c = torch.zeros(B, H, dtype=dtype)
    states, hts, exc = [], [], []
    for pre_t, wa_t, inj_t in zip(terms.pre.unbind(1), w_act.unbind(1), inject.unbind(1)):
        a1 = torch.relu(pre_t + W_fb.mm(arm.observe(state)))  # (B, H)
        gates = torch.addmm(A_T.mm(a1) + terms.gate_bias, ht, terms.W_hh_T)  # (B, 4H): i, f, g, o
        sg = torch.sigmoid(gates)
        c = sg[:, H:2 * H] * c + sg[:, :H] * torch.tanh(gates[:, 2 * H:3 * H])
        h = sg[:, 3 * H:] * torch.tanh(c)  # (B, H)
        cores_for_grad.append(h.detach())
        D = _grouped_delta(h, *groups, *bank).view(2, B, H)  # Delta_{z_0}(h), Delta_{z_1}(h)
        ht = (ht if accumulate else h) + wa_t[:, :1] * D[0] + wa_t[:, 1:] * D[1] + inj_t
        u_t = torch.sigmoid(W_r_T.mm(ht) + b_r)  # (B, 6)
        state = arm.step(state, u_t)
        states.append(state)
        hts.append(ht)
        exc.append(u_t)
    return DecoderRollout.from_states(state0, torch.stack(states, 1), torch.stack(exc, 1), torch.stack(hts, 1), None)
