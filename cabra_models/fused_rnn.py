"""A leaky softplus RNN and the arm in closed loop, as one autograd node with a hand-written BPTT.

The teacher's training is a 385-step loop of a 256-unit RNN step and an arm step. Through
autograd, each step records ~15 graph nodes and replays them backward, and the dispatch overhead
rivals the arithmetic. Here the whole trial is one :class:`torch.autograd.Function`: the forward
loop runs vectorised torch kernels without a graph (MKL matmuls, elementwise) and the arm's
compiled numba kernels of :mod:`cabra_models.arm`; the backward pass through time is written out
by hand, and the weight gradients are a few large matmuls over all steps at once.
``Teacher.rollout(fused=False)`` is the plain-torch reference it is tested against
(``tests/test_teacher.py``); ``python -m cabra_models.bench teacher`` times both.

Per step t = 0..L-1 (time-major inside, batch-major outside)::

    fb_t  = observe(state_{t-1})                       (state_{-1} = reset)
    x_t   = (1 - alpha) x_{t-1} + drive_t + alpha (W_fb fb_t + W_rec h_{t-1})
    h_t   = softplus(x_t)                              (x_{-1} = h_{-1} = 0)
    e_t   = sigmoid(W_out h_t + b_out)
    state_t = arm.step(state_{t-1}, e_t)

``drive`` (B, L, H) carries everything that does not depend on the loop (task inputs, bias and
noise, already multiplied by alpha), so autograd computes its part of the gradient.
"""
from __future__ import annotations

import numpy as np
import torch

from cabra_models.arm import OBS_SLICE, STATE_SIZE, _step_batch, _step_batch_backward

__all__ = ["fused_closed_loop"]

class _FusedClosedLoop(torch.autograd.Function):
    """Forward and backward are explicit loops over time without an autograd graph: each step is a
    handful of vectorised torch kernels (MKL matmuls, Sleef elementwise) and one compiled arm call."""

    @staticmethod
    def forward(ctx, drive, W_fb, W_rec, W_out, b_out, alpha, state0, params):
        B, L, H = drive.shape
        dt = drive.dtype
        D = drive.detach().transpose(0, 1).contiguous()  # (L, B, H)
        Wfb_aT = (alpha * W_fb.detach()).T.contiguous()  # (14, H)
        Wrec_aT = (alpha * W_rec.detach()).T.contiguous()  # (H, H)
        WoutT = W_out.detach().T.contiguous()  # (H, 6)
        bo = b_out.detach()
        X = torch.empty(L, B, H, dtype=dt)
        Hs = torch.empty(L, B, H, dtype=dt)
        E = torch.empty(L, B, W_out.shape[0], dtype=dt)
        S = torch.empty(L, B, STATE_SIZE, dtype=dt)
        FB = torch.empty(L, B, 14, dtype=dt)
        x = torch.zeros(B, H, dtype=dt)
        h = torch.zeros(B, H, dtype=dt)
        state = state0.detach()
        S_np = S.numpy()
        bad = 0
        for t in range(L):
            fb = FB[t]
            fb.copy_(state[:, OBS_SLICE])
            xt = X[t]
            torch.addmm(D[t], fb, Wfb_aT, out=xt)
            xt.addmm_(h, Wrec_aT).add_(x, alpha=1.0 - alpha)
            Hs[t].copy_(torch.nn.functional.softplus(xt))
            x, h = xt, Hs[t]
            torch.sigmoid(torch.addmm(bo, h, WoutT), out=E[t])
            bad += _step_batch(state.numpy(), E[t].numpy(), S_np[t], params)
            state = S[t]
        if bad:
            raise ValueError(f"the network produced {bad} non-finite muscle excitation(s)")
        ctx.arrays = (X, Hs, E, S, FB)
        ctx.alpha, ctx.params = alpha, params
        ctx.save_for_backward(W_fb, W_rec, W_out, state0)
        bm = lambda a: a.transpose(0, 1).contiguous()  # noqa: E731
        return bm(S), bm(Hs), bm(E), bm(FB)

    @staticmethod
    def backward(ctx, g_states, g_h, g_e, g_fb):
        W_fb, W_rec, W_out, state0 = ctx.saved_tensors
        X, Hs, E, S, FB = ctx.arrays
        L, B, H = X.shape
        a, P = ctx.alpha, ctx.params
        dt = X.dtype
        tm = lambda g, n: (torch.zeros(L, B, n, dtype=dt) if g is None  # noqa: E731
                           else g.transpose(0, 1).contiguous())
        G_S, G_H, G_E = tm(g_states, STATE_SIZE), tm(g_h, H), tm(g_e, E.shape[2])
        W_fb_a, W_rec_a, Wout = a * W_fb.detach(), a * W_rec.detach(), W_out.detach()
        GX = torch.empty(L, B, H, dtype=dt)
        GZ = torch.empty(L, B, E.shape[2], dtype=dt)
        g_state = torch.zeros(B, STATE_SIZE, dtype=torch.float64)  # d loss / d state_t
        g_prev = torch.empty(B, STATE_SIZE, dtype=torch.float64)
        g_e_arm = torch.empty(B, E.shape[2], dtype=torch.float64)
        g_x_next = torch.zeros(B, H, dtype=dt)
        SIG = torch.sigmoid(X)  # softplus' derivative, all steps at once
        S_np, E_np = S.numpy(), E.numpy()
        s0 = state0.detach().numpy()
        for t in range(L - 1, -1, -1):
            g_state += G_S[t]
            _step_batch_backward(S_np[t - 1] if t > 0 else s0, E_np[t], g_state.numpy(), g_prev.numpy(),
                                 g_e_arm.numpy(), P)
            e = E[t]
            gz = GZ[t]
            torch.mul(g_e_arm.to(dt).add_(G_E[t]), e * (1.0 - e), out=gz)
            g_h_t = torch.addmm(G_H[t], gz, Wout).addmm_(g_x_next, W_rec_a)
            gx = GX[t]
            torch.mul(g_h_t, SIG[t], out=gx).add_(g_x_next, alpha=1.0 - a)
            g_x_next = gx
            g_prev[:, OBS_SLICE] += gx @ W_fb_a
            g_state, g_prev = g_prev, g_state
        # weight gradients as a few large matmuls over all steps
        gx = GX.reshape(L * B, H)
        h_prev = torch.cat([torch.zeros(1, B, H, dtype=dt), Hs[:-1]]).reshape(L * B, H)
        gz = GZ.reshape(L * B, -1)
        ctx.arrays = None
        return (GX.transpose(0, 1), a * (gx.T @ FB.reshape(L * B, -1)), a * (gx.T @ h_prev),
                gz.T @ Hs.reshape(L * B, H), gz.sum(0), None, None, None)


def fused_closed_loop(drive: torch.Tensor, W_fb: torch.Tensor, W_rec: torch.Tensor, W_out: torch.Tensor,
                      b_out: torch.Tensor, alpha: float, state0: torch.Tensor, arm_params: np.ndarray):
    """Run the closed loop; returns (states (B, L, 42), h (B, L, H), excitations (B, L, 6), feedback (B, L, 14)).

    Differentiable with respect to ``drive``, ``W_fb`` (H, 14), ``W_rec`` (H, H), ``W_out`` (6, H)
    and ``b_out`` (6,); ``state0`` is the arm's reset state. All tensors share one float dtype.
    """
    dtypes = {t.dtype for t in (drive, W_fb, W_rec, W_out, b_out, state0)}
    if len(dtypes) != 1 or dtypes.pop() not in (torch.float32, torch.float64):
        raise TypeError("drive, weights and state0 must share one float32 or float64 dtype")
    return _FusedClosedLoop.apply(drive.contiguous(), W_fb.contiguous(), W_rec.contiguous(), W_out.contiguous(),
                                  b_out.contiguous(), float(alpha), state0.contiguous(), arm_params)
