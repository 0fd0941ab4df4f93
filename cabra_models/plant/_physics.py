"""The arm's physics as compiled kernels (numba), each with a hand-written reverse pass.

One step of one trial is :func:`_step_one` (forward) and :func:`_step_one_backward` (reverse);
the batch and rollout entry points loop over trials and steps without the GIL. ``P`` is the packed
parameter vector of :meth:`cabra_models.plant.arm.ArmParams.packed` (offsets below). The public face of
these kernels is :class:`cabra_models.plant.arm.Arm`; the fused closed loops of the networks call the
batch step directly.
"""
from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["P_SIZE", "joint_acceleration", "rollout_batch", "rollout_batch_backward", "step_batch",
           "step_batch_backward"]

# Offsets into the packed parameter vector.
_DT, _C11, _C12, _C22, _M11, _M12, _COR1, _COR2, _L1, _L2 = range(10)
_LB0, _LB1, _UB0, _UB1, _VB, _A3_0, _A3_1 = range(10, 17)
_LMIN, _LMAX, _FVMAX, _B, _P1, _P2, _C, _MID2, _PF, _TACT, _TDEACT = range(17, 28)
_A0, _A1S, _A1E, _A2S, _A2E, _FMAX, _L0, _LSE, _VMAX = (28 + 6 * k for k in range(9))
P_SIZE = 28 + 6 * 9

# ----------------------------------------------------------------------------------------------
# Scalar physics (numba). Each piece returns its value and its derivative for the reverse pass.
# ----------------------------------------------------------------------------------------------
_jit = numba.njit(cache=True, fastmath=False, nogil=True)


@_jit
def _bump(L, lo, mid, hi):
    """motornet's skewed quadratic bump and its derivative d/dL."""
    left = 0.5 * (lo + mid)
    right = 0.5 * (mid + hi)
    if L <= lo or L >= hi:
        return 0.0, 0.0
    if L < left:
        x = (L - lo) / (left - lo)
        return 0.5 * x * x, x / (left - lo)
    if L < mid:
        x = (mid - L) / (mid - left)
        return 1.0 - 0.5 * x * x, x / (mid - left)
    if L < right:
        x = (L - mid) / (right - mid)
        return 1.0 - 0.5 * x * x, -x / (right - mid)
    x = (hi - L) / (hi - right)
    return 0.5 * x * x, -x / (hi - right)


@_jit
def _muscle_curves(Ln, Vn, P):
    """(FL, dFL, FV, dFV, FP, dFP) of MujocoHillMuscle at normalized length and velocity."""
    b, p1, p2, c, fvmax = P[_B], P[_P1], P[_P2], P[_C], P[_FVMAX]
    if Ln <= 1.0:
        fp, dfp = 0.0, 0.0
    elif Ln <= b:
        x = (Ln - 1.0) / p1
        fp, dfp = p2 * x * x * x, 3.0 * p2 * x * x / p1
    else:
        x = (Ln - b) / p1
        fp, dfp = p2 * (1.0 + 3.0 * x), 3.0 * p2 / p1
    y1, d1 = _bump(Ln, P[_LMIN], 1.0, P[_LMAX])
    y2, d2 = _bump(Ln, P[_LMIN], P[_MID2], 0.95)
    fl, dfl = y1 + 0.15 * y2, d1 + 0.15 * d2
    if Vn <= -1.0:
        fv, dfv = 0.0, 0.0
    elif Vn <= 0.0:
        fv, dfv = (Vn + 1.0) * (Vn + 1.0), 2.0 * (Vn + 1.0)
    elif Vn <= c:
        fv, dfv = fvmax - (c - Vn) * (c - Vn) / c, 2.0 * (c - Vn) / c
    else:
        fv, dfv = fvmax, 0.0
    return fl, dfl, fv, dfv, fp, dfp


@_jit
def _clamp_grad(x, lo, hi):
    """torch.clamp's gradient mask: 1 inside [lo, hi] (inclusive), else 0."""
    return 1.0 if (x >= lo and x <= hi) else 0.0


@_jit
def _minmax_grad(x, lo, hi):
    """Gradient of torch.min(torch.max(x, lo), hi): ties pass half, as torch.maximum/minimum do."""
    g = 1.0 if x > lo else (0.5 if x == lo else 0.0)
    m = x if x > lo else lo
    return g * (1.0 if m < hi else (0.5 if m == hi else 0.0))


@_jit
def _joint_limits(v, q, lo, hi, vb):
    """motornet's limits for one joint after the Euler update: velocity clipped to +-vb and zeroed
    where it pushes past a bound (judged on the unclipped position), then the position clipped.
    Returns (v', q', dv'/dv, dq'/dq)."""
    gv = _minmax_grad(v, -vb, vb)
    v = min(max(v, -vb), vb)
    if (v < 0.0 and q <= lo) or (v > 0.0 and q >= hi):
        v, gv = 0.0, 0.0
    return v, min(max(q, lo), hi), gv, _minmax_grad(q, lo, hi)


@_jit
def _muscle_torques(S, qt0, qt1, P):
    """Joint torques -R(q)^T F from the stored muscle forces S[10:16]."""
    T0 = 0.0
    T1 = 0.0
    for i in range(6):
        T0 -= S[10 + i] * (qt0 * P[_A2S + i] * 2.0 + P[_A1S + i])
        T1 -= S[10 + i] * (qt1 * P[_A2E + i] * 2.0 + P[_A1E + i])
    return T0, T1


@_jit
def joint_acceleration(q1, dq0, dq1, T0, T1, P):
    """ddq = M(q)^-1 (T - C(q, dq)) of the two-link arm; also returns M entries for the reverse pass."""
    c2, s2 = math.cos(q1), math.sin(q1)
    M00 = P[_C11] + c2 * P[_M11]
    M01 = P[_C12] + c2 * P[_M12]
    M11 = P[_C22]
    C0 = (P[_COR1] * s2 * (2.0 * dq0 + dq1)) * dq1
    C1 = (P[_COR2] * s2 * dq0) * dq0
    r0, r1 = T0 - C0, T1 - C1
    den = 1.0 / (M00 * M11 - M01 * M01)
    return den * (M11 * r0 - M01 * r1), den * (-M01 * r0 + M00 * r1), M00, M01, M11, den, c2, s2


@_jit
def _step_one(S, u, out, P):
    """Advance one batch row: S (STATE_SIZE,), u (6,) -> out (STATE_SIZE,). Returns 1 if u is non-finite."""
    dt = P[_DT]
    bad = 0
    # 1-2. activation and force, from the previous geometry
    for i in range(6):
        ui = u[i]
        if not math.isfinite(ui):
            bad = 1
        uc = min(max(ui, 0.0), 1.0)
        ac = min(max(S[4 + i], 0.0), 1.0)
        tmp = 0.5 + 1.5 * ac
        tau = P[_TACT] * tmp if uc > ac else P[_TDEACT] / tmp
        an = min(max(S[4 + i] + dt * ((uc - ac) / tau), 0.0), 1.0)
        Ln = max(S[16 + i] - P[_LSE + i], 0.001) / P[_L0 + i]
        Vn = S[22 + i] / P[_VMAX + i]
        fl, _, fv, _, fp, _ = _muscle_curves(Ln, Vn, P)
        out[4 + i] = an
        out[10 + i] = (an * fl * fv + P[_PF] * fp) * P[_FMAX + i]
        out[30 + i] = Ln
        out[36 + i] = Vn
    # 3. joint acceleration from the stored force
    q0, q1, dq0, dq1 = S[0], S[1], S[2], S[3]
    qt0, qt1 = q0 - P[_A3_0], q1 - P[_A3_1]
    T0, T1 = _muscle_torques(S, qt0, qt1, P)
    ddq0, ddq1, _, _, _, _, _, _ = joint_acceleration(q1, dq0, dq1, T0, T1, P)
    # 4. explicit Euler and joint limits
    nv0, np0, _, _ = _joint_limits(dq0 + dt * ddq0, q0 + dt * dq0, P[_LB0], P[_UB0], P[_VB])
    nv1, np1, _, _ = _joint_limits(dq1 + dt * ddq1, q1 + dt * dq1, P[_LB1], P[_UB1], P[_VB])
    out[0], out[1], out[2], out[3] = np0, np1, nv0, nv1
    # 5. geometry and fingertip at the new joint state
    qt0, qt1 = np0 - P[_A3_0], np1 - P[_A3_1]
    for i in range(6):
        R0 = qt0 * P[_A2S + i] * 2.0 + P[_A1S + i]
        R1 = qt1 * P[_A2E + i] * 2.0 + P[_A1E + i]
        out[16 + i] = ((P[_A1S + i] + qt0 * P[_A2S + i]) * qt0 + (P[_A1E + i] + qt1 * P[_A2E + i]) * qt1) + P[_A0 + i]
        out[22 + i] = nv0 * R0 + nv1 * R1
    out[28] = P[_L1] * math.cos(np0) + P[_L2] * math.cos(np0 + np1)
    out[29] = P[_L1] * math.sin(np0) + P[_L2] * math.sin(np0 + np1)
    return bad


@_jit
def _step_one_backward(S, u, g, gS, gu, P):
    """Reverse pass of :func:`_step_one` for one row: g = dL/d out -> gS = dL/dS, gu = dL/du."""
    dt = P[_DT]
    for k in range(42):
        gS[k] = 0.0
    # --- recompute the skeleton forward
    q0, q1, dq0, dq1 = S[0], S[1], S[2], S[3]
    qt0, qt1 = q0 - P[_A3_0], q1 - P[_A3_1]
    T0, T1 = _muscle_torques(S, qt0, qt1, P)
    ddq0, ddq1, M00, M01, M11, den, c2, s2 = joint_acceleration(q1, dq0, dq1, T0, T1, P)
    nv0, np0, gv0f, gp0f = _joint_limits(dq0 + dt * ddq0, q0 + dt * dq0, P[_LB0], P[_UB0], P[_VB])
    nv1, np1, gv1f, gp1f = _joint_limits(dq1 + dt * ddq1, q1 + dt * dq1, P[_LB1], P[_UB1], P[_VB])
    # --- 5. geometry and fingertip at the new state
    gq0n, gq1n, gv0n, gv1n = g[0], g[1], g[2], g[3]
    s1, c1 = math.sin(np0), math.cos(np0)
    s12, c12 = math.sin(np0 + np1), math.cos(np0 + np1)
    gx, gy = g[28], g[29]
    gq0n += gx * (-P[_L1] * s1 - P[_L2] * s12) + gy * (P[_L1] * c1 + P[_L2] * c12)
    gq1n += gx * (-P[_L2] * s12) + gy * (P[_L2] * c12)
    nqt0, nqt1 = np0 - P[_A3_0], np1 - P[_A3_1]
    for i in range(6):
        R0 = nqt0 * P[_A2S + i] * 2.0 + P[_A1S + i]
        R1 = nqt1 * P[_A2E + i] * 2.0 + P[_A1E + i]
        gl, gv = g[16 + i], g[22 + i]
        gq0n += gl * R0 + gv * nv0 * 2.0 * P[_A2S + i]
        gq1n += gl * R1 + gv * nv1 * 2.0 * P[_A2E + i]
        gv0n += gv * R0
        gv1n += gv * R1
    # --- 4. limits and Euler
    gnp0, gnp1 = gq0n * gp0f, gq1n * gp1f
    gnv0, gnv1 = gv0n * gv0f, gv1n * gv1f
    gS[0] += gnp0
    gS[1] += gnp1
    gS[2] += dt * gnp0 + gnv0
    gS[3] += dt * gnp1 + gnv1
    gdd0, gdd1 = dt * gnv0, dt * gnv1
    # --- 3. ddq = M^-1 r (M symmetric)
    gr0 = den * (M11 * gdd0 - M01 * gdd1)
    gr1 = den * (-M01 * gdd0 + M00 * gdd1)
    gM00 = -gr0 * ddq0
    gM01 = -gr0 * ddq1 - gr1 * ddq0
    gc2 = gM00 * P[_M11] + gM01 * P[_M12]
    gC0, gC1 = -gr0, -gr1
    gs2 = gC0 * P[_COR1] * (2.0 * dq0 + dq1) * dq1 + gC1 * P[_COR2] * dq0 * dq0
    gS[1] += -s2 * gc2 + c2 * gs2
    gS[2] += gC0 * P[_COR1] * s2 * 2.0 * dq1 + gC1 * 2.0 * P[_COR2] * s2 * dq0
    gS[3] += gC0 * P[_COR1] * s2 * (2.0 * dq0 + 2.0 * dq1)
    gT0, gT1 = gr0, gr1
    for i in range(6):
        F = S[10 + i]
        R0 = qt0 * P[_A2S + i] * 2.0 + P[_A1S + i]
        R1 = qt1 * P[_A2E + i] * 2.0 + P[_A1E + i]
        gS[10 + i] += -gT0 * R0 - gT1 * R1
        gS[0] += -gT0 * F * 2.0 * P[_A2S + i]
        gS[1] += -gT1 * F * 2.0 * P[_A2E + i]
    # --- 1-2. activation and force
    for i in range(6):
        ui = u[i]
        uc = min(max(ui, 0.0), 1.0)
        ac = min(max(S[4 + i], 0.0), 1.0)
        tmp = 0.5 + 1.5 * ac
        if uc > ac:
            tau, dtau = P[_TACT] * tmp, P[_TACT] * 1.5
        else:
            tau, dtau = P[_TDEACT] / tmp, -P[_TDEACT] * 1.5 / (tmp * tmp)
        da = (uc - ac) / tau
        apre = S[4 + i] + dt * da
        an = min(max(apre, 0.0), 1.0)
        Lraw = S[16 + i] - P[_LSE + i]
        Ln = max(Lraw, 0.001) / P[_L0 + i]
        Vn = S[22 + i] / P[_VMAX + i]
        fl, dfl, fv, dfv, fp, dfp = _muscle_curves(Ln, Vn, P)
        gF = g[10 + i] * P[_FMAX + i]
        gan = g[4 + i] + gF * fl * fv
        gLn = g[30 + i] + gF * (an * fv * dfl + P[_PF] * dfp)
        gVn = g[36 + i] + gF * an * fl * dfv
        gS[16 + i] += gLn / P[_L0 + i] * (1.0 if Lraw >= 0.001 else 0.0)
        gS[22 + i] += gVn / P[_VMAX + i]
        gapre = gan * _clamp_grad(apre, 0.0, 1.0)
        gda = gapre * dt
        gS[4 + i] += gapre + gda * (-1.0 / tau - da * dtau / tau) * _clamp_grad(S[4 + i], 0.0, 1.0)
        gu[i] = gda / tau * _clamp_grad(ui, 0.0, 1.0)


@_jit
def step_batch(S, u, out, P):
    bad = 0
    for b in range(S.shape[0]):
        bad += _step_one(S[b], u[b], out[b], P)
    return bad


@_jit
def step_batch_backward(S, u, g, gS, gu, P):
    for b in range(S.shape[0]):
        _step_one_backward(S[b], u[b], g[b], gS[b], gu[b], P)


@_jit
def rollout_batch(S0, U, out, P):
    """out[:, t] = state after step t for excitations U (B, T, 6); returns the non-finite count."""
    bad = 0
    for b in range(S0.shape[0]):
        bad += _step_one(S0[b], U[b, 0], out[b, 0], P)
        for t in range(1, U.shape[1]):
            bad += _step_one(out[b, t - 1], U[b, t], out[b, t], P)
    return bad


@_jit
def rollout_batch_backward(S0, U, states, G, gS0, gU, P):
    """Reverse pass of :func:`rollout_batch`: G (B, T, STATE_SIZE) are the gradients of every state."""
    g = np.empty(42)
    gprev = np.empty(42)
    for b in range(S0.shape[0]):
        for k in range(42):
            g[k] = G[b, U.shape[1] - 1, k]
        for t in range(U.shape[1] - 1, 0, -1):
            _step_one_backward(states[b, t - 1], U[b, t], g, gprev, gU[b, t], P)
            for k in range(42):
                g[k] = gprev[k] + G[b, t - 1, k]
        _step_one_backward(S0[b], U[b, 0], g, gS0[b], gU[b, 0], P)
