"""The student's closed-loop decoder as one autograd node with a hand-written BPTT.

Through autograd, one decoder step of :meth:`cabra_models.networks.student.Student.decode` records some 40
graph nodes (LSTM gates, two selected adapters, readout, arm) and the backward replays them one by
one; at batch 32 the dispatch costs more than the arithmetic. Here the whole rollout is one
:class:`torch.autograd.Function`, as :mod:`cabra_models.networks._kernels.teacher_loop` does for the teacher: the
forward loop runs vectorised torch kernels without a graph and the arm's compiled numba kernels,
the reverse loop through time is written out, and every weight gradient is a few large matmuls
over all steps at once. :meth:`~cabra_models.networks.student.Student.decode_reference` (plain autograd,
every adapter at every step) is the reference it is tested against (``tests/test_student.py``).

Per step t (time-major inside, batch-major outside), with the codes ``k_s`` of each slot s fixed
over a trial (one slot per segment; their rows are sorted by code once, so each code's adapter is
one matmul on a contiguous block)::

    fb_t    = observe(state_{t-1})
    a_t     = relu(pre_t + fb_t W_fb)                           (B, H)
    gates_t = a_t A + h~_{t-1} W_hh + bias;  i, f, g, o         (B, 4H)
    c_t     = f c_{t-1} + i g;   h_t = o tanh(c_t)
    u_s     = tanh(h_t W_in[k_s]^T);  D_s = u_s W_out[k_s]^T     (B, H) per slot
    h~_t    = (h_t or h~_{t-1}) + sum_s w_s[t] D_s              ("perturb" or "accumulate")
    e_t     = sigmoid(h~_t W_r^T + b_r);   state_t = arm.step(state_{t-1}, e_t)

The straight-through gradient of the codes needs, for every code k, dL/dw[b, t, k] =
<g_t[b], Delta_k(h_t[b])>, where g_t is the gradient reaching the perturbation. For the selected
codes it is formed inside the reverse loop; for the others it is formed after it, from all stored
core states, in two large matmuls per segment, over that segment's valid codes and only the steps
whose segment weight exceeds ``code_grad_tol`` (the other steps' terms are smaller than the
tolerance times the gradient; ``code_grad_tol=0`` keeps every step).

Those after-the-loop products (the weight gradients and the codes' gradient, each a sum over all
B L steps) are most of the arithmetic. In float32 on a CPU with bfloat16 matrix units (AMX,
AVX512-BF16) they run with bfloat16 operands and float32 accumulation (``grad_bf16=True``, the
default where supported): about 7x faster here, with relative errors near 4e-3 per entry, well
below the minibatch noise of the gradient. The reverse loop through time, which compounds over
hundreds of steps, and all of float64 stay exact.

Inside the loops, the adapters' products (a few rows each), the readout's and every tanh run in
numpy (:mod:`cabra_models.networks._kernels.numpy_ops`), which on this project's CPUs does them faster
than torch; float32 rounding only.
"""
from __future__ import annotations

from contextlib import contextmanager
from contextvars import ContextVar
from typing import Iterator

import numpy as np
import torch

from cabra_models.networks._kernels.numpy_ops import (
    mm_into,
    one_blas_thread,
    tanh_,
    tanh_into,
)
from cabra_models.plant._physics import step_batch, step_batch_backward
from cabra_models.plant.arm import FEEDBACK_SLICE, STATE_SIZE, NonFiniteExcitation

__all__ = ["bf16_matmul_supported", "decoder_options", "fused_decoder"]

#: the fused decoder's numerical options (see :func:`decoder_options`)
_OPTIONS: ContextVar[dict] = ContextVar("decoder_options", default={"code_grad_tol": 1e-7, "grad_bf16": None})


@contextmanager
def decoder_options(*, code_grad_tol: float | None = None, grad_bf16: bool | None = None) -> Iterator[dict]:
    """Within the block, the fused decoder skips code-gradient terms below ``code_grad_tol``
    (default 1e-7; 0 keeps every step) and forms its after-the-loop products in bfloat16 or not
    (``grad_bf16``; default: where :func:`bf16_matmul_supported`). Restored on exit.

    Example
    -------
    >>> with decoder_options(code_grad_tol=0.0) as opts:
    ...     opts["code_grad_tol"]
    0.0
    """
    current = dict(_OPTIONS.get())
    if code_grad_tol is not None:
        current["code_grad_tol"] = float(code_grad_tol)
    if grad_bf16 is not None:
        current["grad_bf16"] = bool(grad_bf16)
    token = _OPTIONS.set(current)
    try:
        yield current
    finally:
        _OPTIONS.reset(token)


def bf16_matmul_supported() -> bool:
    """Whether this CPU multiplies bfloat16 matrices natively (otherwise they are emulated, slowly)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def _product(low: bool):
    """a @ b, with bfloat16 operands and float32 accumulation when ``low``."""
    if not low:
        return torch.matmul
    return lambda a, b: torch.matmul(a.to(torch.bfloat16), b.to(torch.bfloat16)).to(torch.float32)


def _code_blocks(codes: torch.Tensor) -> tuple[torch.Tensor, list[tuple[int, int, int]]]:
    """Rows sorted by code (a stable permutation) and the (code, start, stop) block of each code."""
    perm = torch.argsort(codes, stable=True)
    values, counts = torch.unique_consecutive(codes[perm], return_counts=True)
    stops = torch.cumsum(counts, 0).tolist()
    starts = [0] + stops[:-1]
    return perm, [(int(k), a, b) for k, a, b in zip(values.tolist(), starts, stops)]


class _FusedDecoder(torch.autograd.Function):
    @staticmethod
    @one_blas_thread()
    def forward(ctx, pre, W_fb, A, gate_bias, W_hh_T, W_r, b_r, w, adapter_in, adapter_out,
                codes, seg_weight, valid, state0, params, accumulate, record_core, code_grad_tol, grad_bf16):
        B, L, H = pre.shape
        dt = pre.dtype
        n_slots = codes.shape[1]
        keep = any(ctx.needs_input_grad)  # the backward needs the trajectory; otherwise two rolling rows
        n_keep = L if keep else 2
        PRE = pre.detach().transpose(0, 1).contiguous()  # (L, B, H)
        W_fb, A, bias, W_hh_T = W_fb.detach(), A.detach(), gate_bias.detach(), W_hh_T.detach()
        W_rT, br = W_r.detach().T.contiguous(), b_r.detach()
        A1 = torch.empty(n_keep, B, H, dtype=dt)
        ACT = torch.empty(n_keep, B, 4 * H, dtype=dt)  # i, f, g, o after their nonlinearities
        C = torch.empty(n_keep, B, H, dtype=dt)
        TC = torch.empty(n_keep, B, H, dtype=dt)
        HC = torch.empty(L if (keep or record_core) else 2, B, H, dtype=dt)
        HT = torch.empty(L, B, H, dtype=dt)
        E = torch.empty(L, B, W_r.shape[0], dtype=dt)
        S = torch.empty(L, B, STATE_SIZE, dtype=dt)
        FB = torch.empty(n_keep, B, FEEDBACK_SLICE.stop - FEEDBACK_SLICE.start, dtype=dt)
        # adapters: each slot's rows sorted by code; u and D kept in that order
        blocks = [_code_blocks(codes[:, s]) for s in range(n_slots)]
        # contiguous for numpy's BLAS (mm_into), which copies a transposed operand at every call
        W_in_T = adapter_in.detach().transpose(1, 2).contiguous() if n_slots else None  # (K, H_in, H_out)
        W_out_T = adapter_out.detach().transpose(1, 2).contiguous() if n_slots else None
        W_ACT = (torch.gather(w.detach(), 2, codes[:, None, :].expand(B, L, n_slots)).transpose(0, 1).contiguous()
                 if n_slots else None)  # (L, B, slots): weights of the selected codes
        U = [torch.empty(n_keep, B, H, dtype=dt) for _ in range(n_slots)]  # sorted rows
        D = [torch.empty(n_keep, B, H, dtype=dt) for _ in range(n_slots)]  # original rows
        d_sorted = torch.empty(B, H, dtype=dt)
        c = torch.zeros(B, H, dtype=dt)
        ht = torch.zeros(B, H, dtype=dt)
        state = state0.detach()
        S_np = S.numpy()
        bad = 0
        for t in range(L):
            k = t if keep else t % 2
            fb = FB[k]
            fb.copy_(state[:, FEEDBACK_SLICE])
            a1 = torch.addmm(PRE[t], fb, W_fb, out=A1[k]).relu_()
            gates = torch.addmm(bias, a1, A).addmm_(ht, W_hh_T)
            act = ACT[k]
            torch.sigmoid(gates, out=act)
            tanh_into(gates[:, 2 * H:3 * H], act[:, 2 * H:3 * H])
            i, f, g, o = act[:, :H], act[:, H:2 * H], act[:, 2 * H:3 * H], act[:, 3 * H:]
            c = torch.addcmul(i * g, f, c, out=C[k])
            tc = tanh_into(c, TC[k])
            h = torch.mul(o, tc, out=HC[t if HC.shape[0] == L else k])
            new = (ht if accumulate else h).clone() if n_slots else h.clone()
            for s, (perm, blk) in enumerate(blocks):
                hs = h.index_select(0, perm)
                u = U[s][k]
                for code, a, b in blk:
                    mm_into(hs[a:b], W_in_T[code], u[a:b])
                tanh_(u)
                for code, a, b in blk:
                    mm_into(u[a:b], W_out_T[code], d_sorted[a:b])
                Ds = D[s][k]
                Ds.index_copy_(0, perm, d_sorted)
                new.addcmul_(W_ACT[t, :, s:s + 1], Ds)
            HT[t] = new
            ht = HT[t]
            mm_into(ht, W_rT, E[t])  # numpy's BLAS: the faster at (B, H) x (H, 6), as for the adapters
            torch.sigmoid(E[t].add_(br), out=E[t])
            bad += step_batch(state.numpy(), E[t].numpy(), S_np[t], params)
            state = S[t]
        if bad:
            raise NonFiniteExcitation(f"the decoder produced {bad} non-finite muscle excitation(s)")
        if keep:
            ctx.arrays = (PRE, A1, ACT, C, TC, HC, HT, E, S, FB, U, D, W_ACT, blocks)
            ctx.flags = (accumulate, code_grad_tol, params, grad_bf16 and dt == torch.float32)
            ctx.save_for_backward(W_fb, A, W_hh_T, W_r, adapter_in, adapter_out, codes, seg_weight, valid, state0)
        bm = lambda x: x.transpose(0, 1).contiguous()  # noqa: E731
        core = bm(HC) if record_core else HC.new_empty(0)
        return bm(S), bm(HT), bm(E), core

    @staticmethod
    @one_blas_thread()
    def backward(ctx, g_S, g_HT, g_E, g_HC):
        W_fb, A, W_hh_T, W_r, adapter_in, adapter_out, codes, seg_weight, valid, state0 = ctx.saved_tensors
        PRE, A1, ACT, C, TC, HC, HT, E, S, FB, U, D, W_ACT, blocks = ctx.arrays
        accumulate, tol, P, low = ctx.flags
        mm = _product(low)
        L, B, H = HT.shape
        dt = HT.dtype
        n_slots = len(blocks)
        need = ctx.needs_input_grad
        tm = lambda g, n: (torch.zeros(L, B, n, dtype=dt) if g is None or g.numel() == 0  # noqa: E731
                           else g.transpose(0, 1).contiguous())
        G_S, G_HT, G_E = tm(g_S, STATE_SIZE), tm(g_HT, H), tm(g_E, E.shape[2])
        G_HC = tm(g_HC, H) if (g_HC is not None and g_HC.numel()) else None
        A_T, W_hh = A.T, W_hh_T.T  # (4H, H) views for the reverse products
        W_fb_T = W_fb.T
        W_in = adapter_in.detach() if n_slots else None  # (K, H_out, H_in): g_h = g_pre W_in[k]
        W_out = adapter_out.detach() if n_slots else None  # (K, H_out, H_mid): g_u = g_D W_out[k]
        GG = torch.empty(L, B, 4 * H, dtype=dt)
        GP = torch.empty(L, B, H, dtype=dt)
        GZ = torch.empty(L, B, E.shape[2], dtype=dt)
        GDELTA = torch.empty(L, B, H, dtype=dt)
        GD = [torch.empty(L, B, H, dtype=dt) for _ in range(n_slots)]  # sorted rows: dL/dD_s
        GPRE = [torch.empty(L, B, H, dtype=dt) for _ in range(n_slots)]  # sorted rows: dL/d(h W_in^T)
        GW_SEL = torch.empty(L, B, max(n_slots, 1), dtype=dt)
        g_state = torch.zeros(B, STATE_SIZE, dtype=torch.float64)
        g_prev = torch.empty(B, STATE_SIZE, dtype=torch.float64)
        g_e_arm = torch.empty(B, E.shape[2], dtype=torch.float64)
        g_ht_carry = torch.zeros(B, H, dtype=dt)
        g_c_carry = torch.zeros(B, H, dtype=dt)
        g_hs = torch.empty(B, H, dtype=dt)
        W_r_ = W_r.detach()
        S_np, E_np = S.numpy(), E.numpy()
        s0 = state0.detach().numpy()
        zero = torch.zeros(B, H, dtype=dt)
        for t in range(L - 1, -1, -1):
            g_state += G_S[t]
            step_batch_backward(S_np[t - 1] if t > 0 else s0, E_np[t], g_state.numpy(), g_prev.numpy(),
                                 g_e_arm.numpy(), P)
            e = E[t]
            gz = torch.mul(g_e_arm.to(dt).add_(G_E[t]), e * (1.0 - e), out=GZ[t])
            g_ht = torch.addmm(G_HT[t], gz, W_r_).add_(g_ht_carry)  # dL/dh~_t
            GDELTA[t] = g_ht
            # h~_t = h_t + D_t ("perturb", or no adapters) passes g straight to h_t; "accumulate" to h~_{t-1}
            g_h = zero.clone() if (n_slots and accumulate) else g_ht.clone()
            if G_HC is not None:
                g_h += G_HC[t]
            for s, (perm, blk) in enumerate(blocks):
                torch.sum(g_ht * D[s][t], -1, out=GW_SEL[t, :, s])
                gd = GD[s][t]
                torch.mul(g_ht.index_select(0, perm), W_ACT[t, :, s].index_select(0, perm)[:, None], out=gd)
                gp = GPRE[s][t]
                for code, a, b in blk:
                    mm_into(gd[a:b], W_out[code], gp[a:b])
                u = U[s][t]
                gp.mul_(1.0 - u * u)
                for code, a, b in blk:
                    mm_into(gp[a:b], W_in[code], g_hs[a:b])
                g_h.index_add_(0, perm, g_hs)
            act = ACT[t]
            i, f, g, o = act[:, :H], act[:, H:2 * H], act[:, 2 * H:3 * H], act[:, 3 * H:]
            tc = TC[t]
            c_prev = C[t - 1] if t > 0 else zero
            g_c = torch.addcmul(g_c_carry, g_h, o * (1.0 - tc * tc))
            gg = GG[t]
            torch.mul(g_c * g, i * (1.0 - i), out=gg[:, :H])
            torch.mul(g_c * c_prev, f * (1.0 - f), out=gg[:, H:2 * H])
            torch.mul(g_c * i, 1.0 - g * g, out=gg[:, 2 * H:3 * H])
            torch.mul(g_h * tc, o * (1.0 - o), out=gg[:, 3 * H:])
            g_c_carry = g_c.mul_(f)
            g_ht_carry = gg @ W_hh
            if accumulate and n_slots:
                g_ht_carry += g_ht
            gp1 = torch.mm(gg, A_T, out=GP[t]).mul_(A1[t] > 0)
            g_prev[:, FEEDBACK_SLICE] += gp1 @ W_fb_T
            g_state, g_prev = g_prev, g_state
        ctx.arrays = None
        flat = lambda x: x.reshape(-1, x.shape[-1])  # noqa: E731
        gg = flat(GG)
        grads = [None] * 19
        grads[0] = GP.transpose(0, 1) if need[0] else None
        if need[1]:
            grads[1] = flat(FB).T @ flat(GP)
        if need[2]:
            grads[2] = mm(flat(A1).T, gg)
        if need[3]:
            grads[3] = gg.sum(0)
        if need[4]:
            ht_prev = torch.cat([torch.zeros(1, B, H, dtype=dt), HT[:-1]])
            grads[4] = mm(flat(ht_prev).T, gg)
        if need[5]:
            grads[5] = flat(GZ).T @ flat(HT)
        if need[6]:
            grads[6] = flat(GZ).sum(0)
        if n_slots and (need[8] or need[9]):
            g_in, g_out = torch.zeros_like(adapter_in), torch.zeros_like(adapter_out)
            for s, (perm, blk) in enumerate(blocks):
                hs = HC.index_select(1, perm)  # (L, B, H) sorted rows
                for code, a, b in blk:
                    g_in[code] += mm(flat(GPRE[s][:, a:b]).T, flat(hs[:, a:b]))
                    g_out[code] += mm(flat(GD[s][:, a:b]).T, flat(U[s][:, a:b]))
            grads[8], grads[9] = (g_in if need[8] else None), (g_out if need[9] else None)
        if n_slots and need[7]:
            grads[7] = _code_gradient(HC, GDELTA, GW_SEL, codes, seg_weight, valid, adapter_in.detach(),
                                      adapter_out.detach(), tol, mm)
        return tuple(grads)


def _code_gradient(HC, GDELTA, GW_SEL, codes, seg_weight, valid, W_in, W_out, tol, mm=torch.matmul,
                   chunk: int = 4096):
    """dL/dw (B, L, K): exact for the selected codes; for each slot's other valid codes, formed on
    the steps whose segment weight exceeds ``tol`` (zero elsewhere)."""
    L, B, H = HC.shape
    K = W_in.shape[0]
    grad = torch.zeros(L, B, K, dtype=HC.dtype)
    for s in range(codes.shape[1]):
        ks = valid[s].nonzero().squeeze(1)  # the codes this slot may take
        if ks.numel() <= 1:
            continue
        rows = (seg_weight[:, :, s].T > tol).reshape(-1).nonzero().squeeze(1)  # (t, b) flattened
        W_in_cat = W_in[ks].permute(2, 0, 1).reshape(H, -1)  # (H_in, |ks| H): block j = W_in[ks[j]]^T
        W_out_cat = W_out[ks].permute(1, 0, 2).reshape(H, -1)  # (H_out, |ks| H): g W_out_k
        h, g = HC.reshape(L * B, H), GDELTA.reshape(L * B, H)
        out = grad.view(L * B, K)
        for a in range(0, rows.numel(), chunk):
            r = rows[a:a + chunk]
            u = tanh_(mm(h.index_select(0, r), W_in_cat))
            gw = mm(g.index_select(0, r), W_out_cat)
            out[r[:, None], ks[None, :]] = u.mul_(gw).view(-1, ks.numel(), H).sum(-1)
    # the selected codes' terms, exact at every step
    sel = codes[None].expand(L, -1, -1)  # (L, B, slots)
    grad.scatter_(2, sel, GW_SEL[:, :, :codes.shape[1]])
    return grad.transpose(0, 1)


def fused_decoder(pre, W_fb, A, gate_bias, W_hh_T, W_r, b_r, w, adapter_in, adapter_out, codes, seg_weight,
                  valid, state0, arm_params: np.ndarray, *, accumulate: bool, record_core: bool = False):
    """Run the student's decoder in closed loop; returns (states (B, L, 42), h~ (B, L, H),
    excitations (B, L, 6), core h (B, L, H), or an empty tensor unless ``record_core``).

    Parameters
    ----------
    pre : (B, L, H)
        The decoder MLP's first-layer pre-activation from the task inputs (bias included).
    W_fb : (14, H)
        First-layer weights of the arm feedback.
    A, gate_bias : (H, 4H), (4H,)
        The MLP's second layer folded into the LSTM's input weights, and all gate biases.
    W_hh_T : (H, 4H)
        The LSTM's recurrent weights, transposed.
    W_r, b_r : (6, H), (6,)
        Muscle readout.
    w : (B, L, K) or None
        Adapter mixing weights; only the selected codes' entries enter the forward.
    adapter_in, adapter_out : (K, H, H)
        The bank: Delta_k(h) = adapter_out[k] tanh(adapter_in[k] h).
    codes : (B, slots) int64
        The selected code of each slot (segment), distinct within a row; ``slots`` may be 0 (no
        adapters) or 1 (a single code, e.g. K = 1).
    seg_weight : (B, L, slots)
        Detached segment weights (1 - sigma, sigma), used to skip negligible code-gradient terms.
    valid : (slots, K) bool
        The codes each slot may take (the phase mask).

    The code-gradient tolerance and the bfloat16 gradient products are set by
    :func:`decoder_options`.

    Differentiable with respect to every float tensor but ``seg_weight`` and ``state0``.
    """
    dtypes = {t.dtype for t in (pre, W_fb, A, gate_bias, W_hh_T, W_r, b_r, state0)}
    if len(dtypes) != 1 or dtypes.pop() not in (torch.float32, torch.float64):
        raise TypeError("the decoder's tensors must share one float32 or float64 dtype")
    n_slots = codes.shape[1]
    if n_slots > 1 and bool((codes[:, :1] == codes[:, 1:]).any()):
        raise ValueError("the fused decoder needs distinct codes per row (use the dense path otherwise)")
    opts = _OPTIONS.get()
    grad_bf16 = bf16_matmul_supported() if opts["grad_bf16"] is None else opts["grad_bf16"]
    c = lambda x: x.contiguous() if torch.is_tensor(x) else x  # noqa: E731
    return _FusedDecoder.apply(c(pre), c(W_fb), c(A), c(gate_bias), c(W_hh_T), c(W_r), c(b_r), c(w),
                               c(adapter_in), c(adapter_out), c(codes), c(seg_weight), c(valid), c(state0),
                               arm_params, bool(accumulate), bool(record_core), float(opts["code_grad_tol"]),
                               bool(grad_bf16))
