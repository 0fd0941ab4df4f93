"""A leaky softplus RNN and the arm in closed loop, as one autograd node with a hand-written BPTT.

The teacher's training is a 385-step loop of a 256-unit RNN step and an arm step. Through
autograd, each step records ~15 graph nodes and replays them backward, and the dispatch overhead
rivals the arithmetic. Here the whole trial is one :class:`torch.autograd.Function` whose forward
loop and reverse-time loop are written out without a graph, and whose weight gradients are a few
large matmuls over all steps at once. ``Teacher.rollout(fused=False)`` is the plain-torch
reference it is tested against (``tests/test_teacher.py``); ``python -m cabra_models.bench
teacher`` times both.

Per step t = 0..L-1::

    fb_t  = observe(state_{t-1})                       (state_{-1} = reset)
    x_t   = (1 - alpha) x_{t-1} + drive_t + alpha (W_fb fb_t + W_rec h_{t-1})
    h_t   = softplus(x_t)                              (x_{-1} = h_{-1} = 0)
    e_t   = sigmoid(W_out h_t + b_out)
    state_t = arm.step(state_{t-1}, e_t)

``drive`` (L, B, H), time-major, carries everything that does not depend on the loop (task
inputs, bias and noise, already multiplied by alpha), so autograd computes its part of the
gradient. Besides the trajectories, the node returns the two statistics of the rates that the
teacher's loss regularises, over the L+1 samples of ``hidden`` (h_{-1} = 0 included)::

    hidden_mean           = mean_{b,t,j} h_t[b, j]
    hidden_sigmoid_mean_j = mean_{b,t} sigmoid(h_t[b, j])

so that their gradients enter the reverse loop as one constant and one (H,) vector rather than as
a (B, L+1, H) tensor built by autograd (a sigmoid, two means and their backward over 3 M elements
per iteration at the paper's size). A loss on ``hidden`` itself is still differentiated.

Design
------
A step's arithmetic is one (B, H) x (H, H) product each way; the rest is small, so a step costs
that product plus the fewest calls that can carry the rest. The network's input of step t,
``z_t = [h_{t-1} | fb_t]``, is one block of a buffer ``Z`` (L+1, B, H+14) that the loop fills in
place (``h_t`` from the softplus, ``fb_{t+1}`` from the arm's new state), so that:

* forward, in torch and the arm only: ``x_t = drive_t + z_t [alpha W_rec | alpha W_fb]^T`` is one
  addmm, then the leak; the softplus writes into ``Z``; the readout's addmm and sigmoid; the arm's
  compiled step; the feedback copied into ``Z``.
* reverse: a compiled kernel adds the gradients that reach ``state_t`` (through ``fb_{t+1}`` and
  from the loss); the arm's compiled reverse step; a compiled kernel runs the readout and the
  softplus backward (the gradients of the readout's pre-activation ``r_t = W_out h_t + b_out``
  and of ``x_t``, with the small (B, 6) x (6, H) product); one matmul
  ``gx_t [alpha W_rec | alpha W_fb]`` gives the gradients of ``z_t``, i.e. of ``h_{t-1}`` and
  ``fb_t``.

Torch keeps the matmuls (MKL) and the softplus and sigmoid (vectorised transcendentals; numba
without SVML computes them one element at a time, several times slower); the compiled kernels
fuse the reverse loop's elementwise work. The arm's kernels are called from Python rather than
from the kernels here because numba's cache does not notice changes to compiled functions in
other files.

Arrays are time-major inside (each step's block is contiguous) with one padding step, so that
each weight gradient is one matmul over all (L+1) B rows: ``X`` holds ``x_{-1} = 0`` at index 0
and step t at t+1 (after the loop, its sigmoid, softplus' derivative: all the reverse pass needs of
it, in place rather than in a second buffer), ``Z`` holds ``z_t`` at t (so ``Z[:, :, :H]`` is ``hidden``, zero first) and
``S`` the reset state at 0 and ``state_t`` at t+1; the reverse-time gradient ``GX`` holds step t
at t and its terminal condition ``gx_L = 0`` at L, ``GR`` step t at t+1 (beside ``h_t`` in ``Z``)
and zero at 0. The drive and its gradient are time-major; the other outputs are batch-major
(B, L(+1), .) views of the time-major buffers, so nothing is copied on the way out.
"""
from __future__ import annotations

import numba
import numpy as np
import torch
import torch.nn.functional as F

from cabra_models.plant._physics import step_batch, step_batch_backward
from cabra_models.plant.arm import (
    FEEDBACK_SIZE,
    FEEDBACK_SLICE,
    STATE_SIZE,
    NonFiniteExcitation,
)

__all__ = ["fused_closed_loop"]

_jit = numba.njit(cache=True, fastmath=False, nogil=True)


@_jit
def _state_gradient(t, Q_fb, G_S, g_state, obs_start):
    """g_state (B, STATE_SIZE) += the gradients reaching state_t, through fb_{t+1} (Q_fb (B, OBS)) and G_S[t+1]."""
    for b in range(g_state.shape[0]):
        for k in range(Q_fb.shape[1]):
            g_state[b, obs_start + k] += Q_fb[b, k]
        for k in range(g_state.shape[1]):
            g_state[b, k] += G_S[t + 1, b, k]


@_jit
def _hidden_gradient(t, g_e_arm, G_E, E, G_H, has_g_h, g_mean, g_sig_mean, SIGH, W_out, Q, SIG, GX, GR, leak):
    """Reverse of the readout and the softplus at step t: GR[t+1] = dL/dr_t, GX[t] = dL/dx_t.

    Time-major: g_e_arm (B, M) is the arm's gradient of e_t; G_E (L, B, M) the loss's of e;
    G_H (L+1, B, H) the loss's of ``hidden`` (read only if ``has_g_h``); ``g_mean`` (scalar) and
    ``g_sig_mean`` (H,) the loss's of the two rate statistics, already divided by the elements
    they average over; SIGH (L+1, B, H) = sigmoid of ``hidden``; E (L, B, M); Q (B, H+OBS) =
    gx_{t+1} [alpha W_rec | alpha W_fb], whose first H columns reach h_t; SIG (L+1, B, H) =
    sigmoid of X; GX (L+1, B, H) with GX[L] = 0; GR (L+1, B, M); ``leak`` = 1 - alpha in GX's dtype.
    """
    M, H = W_out.shape
    proj = np.empty(H, dtype=GX.dtype)  # dL/dr_t W_out, one row
    for b in range(GX.shape[1]):
        proj[:] = 0
        for m in range(M):
            e = E[t, b, m]
            GR[t + 1, b, m] = (g_e_arm[b, m] + G_E[t, b, m]) * (e * (1.0 - e))
            gr, w = GR[t + 1, b, m], W_out[m]
            for j in range(H):
                proj[j] += gr * w[j]
        q, sig, sh, gx, gx_next = Q[b], SIG[t + 1, b], SIGH[t + 1, b], GX[t, b], GX[t + 1, b]
        for j in range(H):
            g_h = g_mean + g_sig_mean[j] * (sh[j] * (1.0 - sh[j]))
            if has_g_h:
                g_h += G_H[t + 1, b, j]
            gx[j] = ((g_h + proj[j]) + q[j]) * sig[j] + leak * gx_next[j]


def _time_major(g: torch.Tensor | None, shape: tuple[int, ...], dtype: torch.dtype) -> np.ndarray:
    """A batch-major (B, L, n) gradient as a contiguous time-major (L, B, n) array; zeros of the
    time-major ``shape`` where the output got no gradient (None)."""
    if g is None:
        return torch.zeros(shape, dtype=dtype).numpy()
    return g.detach().transpose(0, 1).contiguous().numpy()


class _FusedClosedLoop(torch.autograd.Function):
    """The closed loop over all steps; the module docstring describes the buffers."""

    @staticmethod
    def forward(ctx, drive, W_fb, W_rec, W_out, b_out, alpha, state0, params):
        L, B, H = drive.shape
        M = W_out.shape[0]
        dt = drive.dtype
        W_in_T = torch.cat([(alpha * W_rec.detach()).T, (alpha * W_fb.detach()).T])  # (H+OBS, H)
        W_out_T = W_out.detach().T.contiguous()  # (H, M)
        D = drive.detach()  # (L, B, H)
        X = torch.empty(L + 1, B, H, dtype=dt)  # X[t+1] = x_t
        X[0] = 0
        Z = torch.empty(L + 1, B, H + FEEDBACK_SIZE, dtype=dt)  # Z[t] = [h_{t-1} | fb_t]
        Z[0, :, :H] = 0
        S = torch.empty(L + 1, B, STATE_SIZE, dtype=dt)  # S[t+1] = state_t
        S[0] = state0.detach()
        E = torch.empty(L, B, M, dtype=dt)
        r = torch.empty(B, M, dtype=dt)  # the readout's pre-activation r_t
        Z_np, S_np, E_np = Z.numpy(), S.numpy(), E.numpy()
        Z_np[0, :, H:] = S_np[0, :, FEEDBACK_SLICE]
        bad = 0
        for t in range(L):
            x = torch.addmm(D[t], Z[t], W_in_T, out=X[t + 1]).add_(X[t], alpha=1.0 - alpha)
            h = F.softplus(x, out=Z[t + 1, :, :H])
            torch.sigmoid(torch.addmm(b_out.detach(), h, W_out_T, out=r), out=E[t])
            bad += step_batch(S_np[t], E_np[t], S_np[t + 1], params)
            Z_np[t + 1, :, H:] = S_np[t + 1, :, FEEDBACK_SLICE]
        if bad:
            raise NonFiniteExcitation(f"the network produced {bad} non-finite muscle excitation(s)")
        hidden = Z[:, :, :H]  # (L+1, B, H), h_{-1} = 0 first
        SIGH = torch.sigmoid(hidden)
        SIG = X.sigmoid_()  # all the reverse pass needs of x: softplus' derivative, in X's buffer
        ctx.arrays = (SIG, Z, S, E, SIGH)
        ctx.alpha, ctx.params = alpha, params
        ctx.save_for_backward(W_fb, W_rec, W_out)
        ctx.set_materialize_grads(False)
        fb = Z[:L, :, H:].transpose(0, 1)
        ctx.mark_non_differentiable(fb)
        return (S.transpose(0, 1), hidden.transpose(0, 1), E.transpose(0, 1), fb, hidden.mean(),
                SIGH.mean((0, 1)))

    @staticmethod
    def backward(ctx, g_states, g_h, g_e, g_fb, g_hidden_mean, g_sigmoid_mean):
        W_fb, W_rec, W_out = ctx.saved_tensors
        SIG, Z, S, E, SIGH = ctx.arrays
        ctx.arrays = None
        L1, B, H = SIG.shape
        L, M = L1 - 1, W_out.shape[0]
        a, dt = ctx.alpha, SIG.dtype
        W_in = torch.cat([a * W_rec.detach(), a * W_fb.detach()], 1)  # (H, H+OBS)
        GX = torch.empty(L + 1, B, H, dtype=dt)  # GX[t] = dL/dx_t
        GX[L] = 0
        GR = torch.empty(L + 1, B, M, dtype=dt)  # GR[t+1] = dL/dr_t
        GR[0] = 0
        Q = torch.zeros(B, H + FEEDBACK_SIZE, dtype=dt)  # gx_{t+1} W_in = dL/d[h_t | fb_{t+1}] through x_{t+1}
        g_state = np.zeros((B, STATE_SIZE))  # dL/dstate_t, float64 as the arm's reverse pass
        g_prev = np.empty_like(g_state)
        g_e_arm = np.empty((B, M))
        G_S = _time_major(g_states, (L + 1, B, STATE_SIZE), dt)
        G_E = _time_major(g_e, (L, B, M), dt)
        G_H = _time_major(g_h, (1, 1, 1), dt)  # read only where the loss had a gradient for hidden
        n = L1 * B  # the samples each statistic averages over
        g_mean = 0.0 if g_hidden_mean is None else float(g_hidden_mean) / (n * H)
        g_sig_mean = np.zeros(H, dtype=G_H.dtype) if g_sigmoid_mean is None else \
            (g_sigmoid_mean.detach() / n).numpy()
        S_np, E_np, Q_np, GX_np, GR_np = S.numpy(), E.numpy(), Q.numpy(), GX.numpy(), GR.numpy()
        SIG_np, SIGH_np, W_out_np, Q_fb = SIG.numpy(), SIGH.numpy(), W_out.detach().numpy(), Q.numpy()[:, H:]
        leak = GX_np.dtype.type(1.0 - a)
        for t in range(L - 1, -1, -1):
            _state_gradient(t, Q_fb, G_S, g_state, FEEDBACK_SLICE.start)
            step_batch_backward(S_np[t], E_np[t], g_state, g_prev, g_e_arm, ctx.params)
            _hidden_gradient(t, g_e_arm, G_E, E_np, G_H, g_h is not None, g_mean, g_sig_mean, SIGH_np, W_out_np,
                             Q_np, SIG_np, GX_np, GR_np, leak)
            torch.mm(GX[t], W_in, out=Q)
            g_state, g_prev = g_prev, g_state
        # weight gradients, one matmul each over all (L+1) B rows; the padding rows are zero
        gx, gr, z = GX.reshape(-1, H), GR.reshape(-1, M), Z.reshape(-1, H + FEEDBACK_SIZE)
        g_W_in = a * (z.T @ gx).T  # (H, H+OBS): [W_rec | W_fb]; MKL is faster this way round than gx.T @ z
        return GX[:L], g_W_in[:, H:], g_W_in[:, :H], gr.T @ z[:, :H], gr.sum(0), None, None, None


def fused_closed_loop(drive: torch.Tensor, W_fb: torch.Tensor, W_rec: torch.Tensor, W_out: torch.Tensor,
                      b_out: torch.Tensor, alpha: float, state0: torch.Tensor, arm_params: np.ndarray):
    """Run the closed loop on a time-major ``drive`` (L, B, H).

    Returns ``(states, hidden, excitations, feedback, hidden_mean, hidden_sigmoid_mean)``: states
    (B, L+1, 42) with the reset state first, hidden (B, L+1, H) with h_{-1} = 0 first, excitations
    (B, L, 6), feedback (B, L, 14), and the rate statistics of the module docstring, a scalar and
    (H,). The first three are views of time-major buffers (strided, not contiguous).

    Differentiable with respect to ``drive``, ``W_fb`` (H, 14), ``W_rec`` (H, H), ``W_out`` (6, H)
    and ``b_out`` (6,); ``state0`` is the arm's reset state and the feedback is an output without a
    gradient. All tensors share one float dtype. Non-finite excitations raise :class:`~cabra_models.plant.arm.NonFiniteExcitation`.
    """
    dtypes = {t.dtype for t in (drive, W_fb, W_rec, W_out, b_out, state0)}
    if len(dtypes) != 1 or dtypes.pop() not in (torch.float32, torch.float64):
        raise TypeError("drive, weights and state0 must share one float32 or float64 dtype")
    return _FusedClosedLoop.apply(drive.contiguous(), W_fb.contiguous(), W_rec.contiguous(), W_out.contiguous(),
                                  b_out.contiguous(), float(alpha), state0.contiguous(), arm_params)
