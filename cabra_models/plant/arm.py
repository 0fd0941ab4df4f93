"""The two-link, six-muscle arm: motornet's ``RigidTendonArm26`` with ``MujocoHillMuscle``.

A batched, differentiable re-implementation of the plant the paper (and Lazzari et al. 2025)
used, at ``dt = 0.01`` s, proven equal to motornet 0.3.0 in ``tests/test_arm.py``. The physics
of one step is a fused, compiled kernel (numba) with a hand-written reverse pass, wrapped once as
a :class:`torch.autograd.Function`; one step costs a few microseconds instead of motornet's
~300 small torch ops. ``python -m cabra_models.bench plant`` compares the two.

State
-----
The state of a batch is one tensor ``(batch, STATE_SIZE)`` whose columns are named by
:data:`STATE_LAYOUT`::

    q (2)      joint angles, shoulder and elbow (rad)
    dq (2)     joint velocities (rad/s)
    a (6)      muscle activations
    F (6)      muscle forces (N)
    l (6)      musculotendon lengths (m), at the current joint state
    v (6)      musculotendon velocities (m/s), at the current joint state
    hand (2)   fingertip position (m)
    Ln (6)     fibre length / optimal length, from the geometry *before* the last step
    Vn (6)     musculotendon velocity / vmax, from the geometry *before* the last step

``hand``, ``Ln`` and ``Vn`` are contiguous: :meth:`Arm.observe` returns them as the 14
feedback inputs the networks read (fingertip, muscle lengths / l0, velocities / vmax). As in
motornet, proprioception comes from the muscle state, which is computed from the previous
geometry, so it lags the fingertip by one step; the observation buffer delay of Lazzari et al.'s
environment is motornet's default of one step, which adds no further lag.

Step order (motornet 0.3.0's explicit Euler, one substep, as read from its source)
-----------------------------------------------------------------------------------
1. activation: ``a' = clip(a + dt (u - a) / tau(u, a), 0, 1)`` with ``u, a`` clipped to [0, 1];
2. force ``F' = f(a', l, v)`` from the *previous* geometry (Hill curves of MujocoHillMuscle);
3. joint acceleration from the stored force ``F``: ``ddq = M(q)^-1 (-R(q)^T F - C(q, dq))``;
4. ``dq' = dq + dt ddq``, ``q' = q + dt dq`` (old velocity), then the joint limits: velocities
   that push past a bound are zeroed, positions are clipped;
5. geometry and fingertip at the new joint state.

Example
-------
>>> import torch
>>> arm = Arm()
>>> state = arm.reset(batch_size=4)
>>> u = torch.full((4, 6), 0.2)
>>> for _ in range(10):
...     state = arm.step(state, u)
>>> arm.observe(state).shape
torch.Size([4, 14])
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch

from cabra_models.plant._physics import (
    P_SIZE,
    joint_acceleration,
    rollout_batch,
    rollout_batch_backward,
    step_batch,
    step_batch_backward,
)

__all__ = [
    "Arm",
    "ArmParams",
    "MUSCLE_NAMES",
    "NonFiniteExcitation",
    "N_MUSCLES",
    "FEEDBACK_NAMES",
    "FEEDBACK_SIZE",
    "FEEDBACK_SLICE",
    "START_POSTURE",
    "STATE_LAYOUT",
    "STATE_SIZE",
    "fingertip",
    "inverse_kinematics",
    "to_mjcf",
]

N_MUSCLES = 6
MUSCLE_NAMES = ("pectoralis", "deltoid", "brachioradialis", "triceps_lateral", "biceps", "triceps_long")

#: Column slices of the packed state tensor.
STATE_LAYOUT: dict[str, slice] = {
    "q": slice(0, 2),
    "dq": slice(2, 4),
    "a": slice(4, 10),
    "F": slice(10, 16),
    "l": slice(16, 22),
    "v": slice(22, 28),
    "hand": slice(28, 30),
    "Ln": slice(30, 36),
    "Vn": slice(36, 42),
}
STATE_SIZE = 42
FEEDBACK_SLICE = slice(28, 42)
FEEDBACK_SIZE = 14
#: the 14 feedback inputs of :meth:`Arm.observe`, in order
FEEDBACK_NAMES = tuple(["hand_x", "hand_y"] + [f"length_{m}" for m in MUSCLE_NAMES]
                       + [f"velocity_{m}" for m in MUSCLE_NAMES])

#: Lazzari et al.'s start posture (shoulder, elbow) in radians: (67.5 deg + 0.1, 77.5 deg + 0.5).
START_POSTURE: tuple[float, float] = (math.radians(67.5) + 0.1, math.radians(77.5) + 0.5)


@dataclass(frozen=True)
class ArmParams:
    """Every constant of the arm, with the values motornet 0.3.0 builds ``RigidTendonArm26`` from.

    The defaults are the exact decimal values. motornet stores most of them as float32
    buffers; :meth:`motornet_float32` gives the same constants rounded as motornet rounds them,
    which is what a float64 comparison against motornet needs.
    """

    dt: float = 0.01
    # skeleton (Nijhof & Kouwenhoven 2000)
    m1: float = 1.82
    m2: float = 1.43
    l1: float = 0.309
    l2: float = 0.333
    l1g: float = 0.135
    l2g: float = 0.165
    i1: float = 0.051
    i2: float = 0.057
    pos_lower: tuple[float, float] = (0.0, 0.0)
    pos_upper: tuple[float, float] = (math.radians(135.0), math.radians(155.0))
    vel_bound: float = 1000.0
    # moment-arm polynomials, per joint (shoulder, elbow) and muscle
    a0: tuple[float, ...] = (0.151, 0.2322, 0.2859, 0.2355, 0.3329, 0.2989)
    a1: tuple[tuple[float, ...], ...] = ((-0.03, 0.03, 0.0, 0.0, -0.03, 0.03),
                                         (0.0, 0.0, -0.014, 0.025, -0.016, 0.03))
    a2: tuple[tuple[float, ...], ...] = ((0.0,) * 6, (0.0, 0.0, -0.004, -0.0022, -0.0057, -0.0032))
    a3: tuple[float, float] = (math.pi / 2, 0.0)
    # muscles (MujocoHillMuscle)
    max_force: tuple[float, ...] = (838.0, 1207.0, 1422.0, 1549.0, 414.0, 603.0)
    optimal_length: tuple[float, ...] = (0.134, 0.140, 0.092, 0.093, 0.137, 0.127)
    tendon_length: tuple[float, ...] = (0.039, 0.066, 0.172, 0.187, 0.204, 0.217)
    lmin: float = 0.5
    lmax: float = 1.6
    vmax: float = 1.5
    fvmax: float = 1.2
    slack_length: float = 1.3  # normalized length where passive force turns linear
    passive_gain: float = 1.0
    tau_activation: float = 0.01
    tau_deactivation: float = 0.04

    @classmethod
    def motornet_float32(cls) -> "ArmParams":
        """The constants as motornet stores them: float32-rounded buffers, derived values in float32."""
        f = np.float32
        d = cls()
        r = lambda x: tuple(float(f(v)) for v in x)  # noqa: E731
        inertia = d._inertia_terms()
        return dataclasses.replace(
            d,
            pos_lower=r(d.pos_lower), pos_upper=r(d.pos_upper),
            a0=r(d.a0), a1=tuple(r(x) for x in d.a1), a2=tuple(r(x) for x in d.a2), a3=r(d.a3),
            max_force=r(d.max_force), optimal_length=r(d.optimal_length), tendon_length=r(d.tendon_length),
            lmin=float(f(d.lmin)), lmax=float(f(d.lmax)), vmax=float(f(d.vmax)), fvmax=float(f(d.fvmax)),
            slack_length=float(f(d.slack_length)),
            tau_activation=float(f(d.tau_activation)), tau_deactivation=float(f(d.tau_deactivation)),
            _inertia_override=tuple(float(f(v)) for v in inertia),
            _derived_float32=True,
        )

    # internal: motornet's float32 inertia terms and derived muscle constants
    _inertia_override: tuple[float, ...] | None = None
    _derived_float32: bool = False

    def _inertia_terms(self) -> tuple[float, float, float, float, float]:
        """(I11_c, I12_c, I22_c, I11_m, I12_m): M(q) = I_c + cos(q2) I_m."""
        if self._inertia_override is not None:
            return self._inertia_override  # type: ignore[return-value]
        c11 = self.m1 * self.l1g**2 + self.i1 + self.m2 * (self.l2g**2 + self.l1**2) + self.i2
        c12 = self.m2 * self.l2g**2 + self.i2
        return (c11, c12, c12, 2 * self.m2 * self.l1 * self.l2g, self.m2 * self.l1 * self.l2g)

    def packed(self) -> np.ndarray:
        """All constants as one float64 vector, in the order the kernels read them (offsets in :mod:`cabra_models.plant._physics`)."""
        c11, c12, c22, m11, m12 = self._inertia_terms()
        f = np.float32 if self._derived_float32 else np.float64
        lmin, lmax, fvmax, slack = f(self.lmin), f(self.lmax), f(self.fvmax), f(self.slack_length)
        b = f(0.5) * (f(1) + lmax)
        p1 = b - f(1)
        p2 = f(0.25) * slack
        c = fvmax - f(1)
        mid2 = f(0.5) * (lmin + f(0.95))
        head = [self.dt, c11, c12, c22, m11, m12, -self.m2 * self.l1 * self.l2g, self.m2 * self.l1 * self.l2g,
                self.l1, self.l2, *self.pos_lower, *self.pos_upper, self.vel_bound, *self.a3,
                float(lmin), float(lmax), float(fvmax), float(b), float(p1), float(p2), float(c), float(mid2),
                self.passive_gain, self.tau_activation, self.tau_deactivation]
        per_muscle = [self.a0, *self.a1, *self.a2, self.max_force, self.optimal_length, self.tendon_length,
                      (self.vmax,) * N_MUSCLES]
        out = np.array(head + [v for row in per_muscle for v in row], dtype=np.float64)
        assert out.shape == (P_SIZE,)
        return out




def fingertip(q) -> np.ndarray:
    """Hand position ``(..., 2)`` in metres for joint angles ``q`` of shape ``(..., 2)``.

    Example
    -------
    >>> fingertip(START_POSTURE).round(3)
    array([-0.244,  0.299])
    """
    p = ArmParams()
    q = np.asarray(q, dtype=np.float64)
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    return np.stack([p.l1 * np.cos(q1) + p.l2 * np.cos(q12), p.l1 * np.sin(q1) + p.l2 * np.sin(q12)], axis=-1)


def inverse_kinematics(hand) -> np.ndarray:
    """Joint angles (shoulder, elbow) ``(..., 2)`` for hand positions ``(..., 2)`` in metres, the inverse of
    :func:`fingertip` (shoulder at the origin, elbow angle in [0, pi], as the arm's joint range allows; the
    shoulder angle in (-pi, pi]). Hands out of reach are placed at the nearest reachable distance.

    Example
    -------
    >>> bool(np.allclose(inverse_kinematics(fingertip(START_POSTURE)), START_POSTURE))
    True
    """
    p = ArmParams()
    hand = np.asarray(hand, dtype=np.float64)
    if hand.shape[-1:] != (2,):
        raise ValueError(f"inverse_kinematics: expected hand positions of shape (..., 2), got {hand.shape}")
    x, y = hand[..., 0], hand[..., 1]
    c2 = np.clip((x**2 + y**2 - p.l1**2 - p.l2**2) / (2 * p.l1 * p.l2), -1.0, 1.0)
    q2 = np.arccos(c2)
    q1 = np.arctan2(y, x) - np.arctan2(p.l2 * np.sin(q2), p.l1 + p.l2 * np.cos(q2))
    return np.stack([q1, q2], -1)


class NonFiniteExcitation(ValueError):
    """The arm was driven with NaN or infinite muscle excitations (a diverged network, usually)."""


def _raise_non_finite(count: int) -> None:
    raise NonFiniteExcitation(f"muscle excitations must be finite; got {count} non-finite excitation value(s)")


_FLOATS = (np.dtype(np.float32), np.dtype(np.float64))


class _Step(torch.autograd.Function):
    # The per-step path is dominated by Python around a ~20 us kernel pair (`bench plant`), so
    # it does each thing once: the inputs are checked on their numpy views (the descriptive
    # check runs only to word an error), the excitations of a closed loop (a column of a
    # (batch, time, 6) tensor, usually) are read in place rather than copied, and the reverse
    # pass reuses the forward's numpy views. The tensors are still saved with
    # save_for_backward, so an in-place change of a state or excitation before backward raises
    # as it does for any torch op.
    @staticmethod
    def forward(ctx, state, u, arm):
        try:
            S, U = state.detach().numpy(), u.detach().numpy()
        except (AttributeError, TypeError, RuntimeError):
            S = U = None
        if S is None or S.ndim != 2 or S.shape[1] != STATE_SIZE or U.shape != (S.shape[0], N_MUSCLES) \
                or S.dtype not in _FLOATS or U.dtype != S.dtype:
            arm._check(state, u, time_axis=False)
            raise ValueError(f"unsupported state / excitations: {type(state).__name__}, {type(u).__name__}")
        out = np.empty_like(S)
        bad = step_batch(S, U, out, arm.packed_params)
        if bad:
            _raise_non_finite(int(bad))
        ctx.save_for_backward(state, u)
        ctx.views = S, U, arm.packed_params
        return torch.from_numpy(out)

    @staticmethod
    def backward(ctx, g):
        ctx.saved_tensors  # raises if a saved input was modified in place since the forward
        S, U, params = ctx.views
        gS = np.empty_like(S)
        gu = np.empty(U.shape, dtype=S.dtype)
        step_batch_backward(S, U, g.numpy(), gS, gu, params)
        return torch.from_numpy(gS), torch.from_numpy(gu), None


class _Rollout(torch.autograd.Function):
    @staticmethod
    def forward(ctx, state, U, params):
        S0, Un = state.detach().numpy(), U.detach().numpy()
        out = np.empty((S0.shape[0], Un.shape[1], STATE_SIZE), dtype=S0.dtype)
        bad = rollout_batch(S0, Un, out, params)
        if bad:
            _raise_non_finite(int(bad))
        states = torch.from_numpy(out)
        ctx.save_for_backward(state, U, states)
        ctx.params = params
        return states

    @staticmethod
    def backward(ctx, G):
        state, U, states = ctx.saved_tensors
        S0 = state.detach().numpy()
        gS0 = np.empty_like(S0)
        gU = np.empty_like(U.detach().numpy())
        rollout_batch_backward(S0, U.detach().numpy(), states.numpy(), np.ascontiguousarray(G.numpy()),
                                gS0, gU, ctx.params)
        return torch.from_numpy(gS0), torch.from_numpy(gU), None


class Arm:
    """Batched differentiable two-link six-muscle arm (motornet ``RigidTendonArm26`` + ``MujocoHillMuscle``).

    Parameters
    ----------
    params : ArmParams, optional
        The arm's constants; the default is the exact decimal values motornet is built from.
        ``ArmParams.motornet_float32()`` reproduces motornet's float32-rounded buffers.

    Example
    -------
    >>> import torch
    >>> arm = Arm()
    >>> s0 = arm.reset(batch_size=2, dtype=torch.float64)
    >>> states = arm.rollout(s0, torch.rand(2, 50, 6, dtype=torch.float64))  # (batch, time, STATE_SIZE)
    >>> states[..., STATE_LAYOUT["hand"]].shape
    torch.Size([2, 50, 2])
    """

    n_muscles = N_MUSCLES
    state_size = STATE_SIZE
    feedback_size = FEEDBACK_SIZE

    def __init__(self, params: ArmParams | None = None):
        self.params = params if params is not None else ArmParams()
        #: the constants as the compiled kernels read them (float64, see ArmParams.packed)
        self.packed_params = self.params.packed()

    @property
    def dt(self) -> float:
        return self.params.dt

    # ------------------------------------------------------------------ state
    def reset(self, batch_size: int | None = None, q0=None, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """The state at rest in posture ``q0``: zero velocity and activation, passive forces.

        Parameters
        ----------
        batch_size : int, optional
            Rows to make when ``q0`` is one posture (default 1).
        q0 : array-like, shape (2,) or (batch, 2), optional
            Joint angles in radians (default :data:`START_POSTURE`); must lie within the joint limits.
        dtype : torch.float32 or torch.float64
        """
        if dtype not in (torch.float32, torch.float64):
            raise TypeError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        q = np.asarray(START_POSTURE if q0 is None else (q0.detach().cpu().numpy() if torch.is_tensor(q0) else q0),
                       dtype=np.float64)
        if q.shape == (2,):
            q = np.broadcast_to(q, (1 if batch_size is None else batch_size, 2))
        if q.ndim != 2 or q.shape[1] != 2:
            raise ValueError(f"q0 must have shape (2,) or (batch, 2) joint angles, got shape {q.shape}")
        if batch_size is not None and q.shape[0] != batch_size:
            raise ValueError(f"q0 has {q.shape[0]} rows but batch_size={batch_size}")
        if not np.all(np.isfinite(q)):
            raise ValueError("q0 must be finite")
        p = self.params
        lo, hi = np.array(p.pos_lower), np.array(p.pos_upper)
        if np.any(q < lo) or np.any(q > hi):
            raise ValueError(f"q0 must lie within the joint limits {lo.tolist()}..{hi.tolist()} rad, got "
                             f"min {q.min(axis=0).tolist()}, max {q.max(axis=0).tolist()}")
        np_dtype = np.float32 if dtype == torch.float32 else np.float64
        S = np.zeros((q.shape[0], STATE_SIZE), dtype=np_dtype)
        S[:, 0:2] = q  # rounded to the state dtype before the geometry is computed from it
        qt = S[:, 0:2].astype(np.float64) - np.array(p.a3)
        a1, a2 = np.array(p.a1), np.array(p.a2)  # (joint, muscle)
        S[:, 16:22] = ((a1[None] + qt[:, :, None] * a2[None]) * qt[:, :, None]).sum(1) + np.array(p.a0)
        # the muscle state motornet's reset builds: zero activation, passive force, zero velocity
        zero = np.zeros((q.shape[0], N_MUSCLES), dtype=np_dtype)
        out = np.empty_like(S)
        rest = S.copy()
        rest[:, 0:4] = 0.0  # a dummy skeleton: only the muscle half of the step is used
        step_batch(rest, zero, out, self.packed_params)
        S[:, 10:16] = out[:, 10:16]
        S[:, 30:42] = out[:, 30:42]
        S[:, 28:30] = fingertip(S[:, 0:2].astype(np.float64))
        return torch.from_numpy(S)

    def _check(self, state: torch.Tensor, u: torch.Tensor, time_axis: bool) -> None:
        want = 3 if time_axis else 2
        if not (torch.is_tensor(state) and state.ndim == 2 and state.shape[1] == STATE_SIZE):
            raise ValueError(f"state must be a (batch, {STATE_SIZE}) tensor from Arm.reset/step, got "
                             f"{type(state).__name__} of shape {tuple(getattr(state, 'shape', ()))}")
        if not (torch.is_tensor(u) and u.ndim == want and u.shape[0] == state.shape[0] and u.shape[-1] == N_MUSCLES):
            shape = "(batch, time, 6)" if time_axis else "(batch, 6)"
            raise ValueError(f"excitations must be a {shape} tensor with batch {state.shape[0]}, got "
                             f"{type(u).__name__} of shape {tuple(getattr(u, 'shape', ()))}")
        if state.dtype not in (torch.float32, torch.float64) or u.dtype != state.dtype:
            raise TypeError(f"state and excitations must share a float32 or float64 dtype, got "
                            f"{state.dtype} and {u.dtype}")
        if state.device.type != "cpu" or u.device.type != "cpu":
            raise ValueError("the arm runs on the CPU; move state and excitations with .cpu()")

    def step(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """One 10 ms step. ``state`` (batch, STATE_SIZE), excitations ``u`` (batch, 6), clipped to [0, 1].

        Differentiable with respect to both. Non-finite excitations raise ``ValueError``.
        """
        return _Step.apply(state, u, self)

    def rollout(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Open-loop rollout: excitations ``u`` (batch, time, 6) -> states (batch, time, STATE_SIZE).

        ``states[:, t]`` is the state after step ``t``; one fused call, differentiable.
        """
        self._check(state, u, time_axis=True)
        if not torch.isfinite(state).all():
            raise ValueError("state must be finite")
        return _Rollout.apply(state.contiguous(), u.contiguous(), self.packed_params)

    @staticmethod
    def observe(state: torch.Tensor) -> torch.Tensor:
        """The 14 feedback inputs (fingertip 2, fibre length / l0 6, velocity / vmax 6) of ``state``."""
        return state[..., FEEDBACK_SLICE]

    @staticmethod
    def hand(state: torch.Tensor) -> torch.Tensor:
        """Fingertip position (..., 2) in metres."""
        return state[..., STATE_LAYOUT["hand"]]

    def joint_acceleration(self, q: np.ndarray, dq: np.ndarray, torque: np.ndarray) -> np.ndarray:
        """Skeleton only: ddq of the two-link arm for joint torques (float64 numpy, shapes (..., 2)).

        The same compiled code the step uses; the MuJoCo test drives the skeleton through it.
        """
        q, dq, torque = (np.asarray(x, dtype=np.float64) for x in (q, dq, torque))
        out = np.empty(np.broadcast_shapes(q.shape, dq.shape, torque.shape))
        qb, dqb, tb = (np.broadcast_to(x, out.shape).reshape(-1, 2) for x in (q, dq, torque))
        flat = out.reshape(-1, 2)
        for k in range(flat.shape[0]):
            flat[k, 0], flat[k, 1] = joint_acceleration(qb[k, 1], dqb[k, 0], dqb[k, 1], tb[k, 0], tb[k, 1],
                                                         self.packed_params)[:2]
        return out

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q), shape (..., 2, 2), float64."""
        c11, c12, c22, m11, m12 = self.params._inertia_terms()
        c2 = np.cos(np.asarray(q, dtype=np.float64)[..., 1])
        return np.stack([np.stack([c11 + c2 * m11, c12 + c2 * m12], -1),
                         np.stack([c12 + c2 * m12, c22 + 0 * c2], -1)], -2)


def to_mjcf(params: ArmParams | None = None, joint_limits: bool = True) -> str:
    """MJCF (MuJoCo XML) of the arm's skeleton, for viewing and for cross-checking with MuJoCo.

    Two hinge joints about z (shoulder absolute, elbow relative), the same masses, lengths,
    centres of mass and inertias, no gravity and no damping; two torque motors, and six
    ``dyntype="muscle"`` actuators with zero gain that carry only MuJoCo's muscle activation
    dynamics (MuJoCo's own muscle force curves differ from MujocoHillMuscle's, so forces are not
    modelled there). Joint ranges are the arm's limits; ``joint_limits=False`` leaves them out
    (MuJoCo enforces limits with soft constraints, not with motornet's clip, so trajectories that
    reach a limit differ by design).

    Example
    -------
    >>> import mujoco
    >>> model = mujoco.MjModel.from_xml_string(to_mjcf())
    >>> model.nq, model.nu
    (2, 8)
    """
    p = params if params is not None else ArmParams()
    lo, hi = p.pos_lower, p.pos_upper
    rng = [f'limited="true" range="{lo[k]!r} {hi[k]!r}"' if joint_limits else 'limited="false"' for k in (0, 1)]
    acts = "\n".join(
        f'    <general name="{name}" dyntype="muscle" dynprm="{p.tau_activation!r} {p.tau_deactivation!r} 0" '
        f'gainprm="0" biasprm="0 0 0" joint="shoulder" ctrllimited="true" ctrlrange="0 1" '
        f'actlimited="true" actrange="0 1"/>'
        for name in MUSCLE_NAMES)
    return f"""<mujoco model="cabra_arm26">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{p.dt!r}" gravity="0 0 0" integrator="Euler"/>
  <worldbody>
    <body name="upper_arm" pos="0 0 0">
      <joint name="shoulder" type="hinge" axis="0 0 1" {rng[0]}/>
      <inertial pos="{p.l1g!r} 0 0" mass="{p.m1!r}" diaginertia="{p.i1!r} {p.i1!r} {p.i1!r}"/>
      <geom type="capsule" fromto="0 0 0 {p.l1!r} 0 0" size="0.02" contype="0" conaffinity="0"/>
      <body name="forearm" pos="{p.l1!r} 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1" {rng[1]}/>
        <inertial pos="{p.l2g!r} 0 0" mass="{p.m2!r}" diaginertia="{p.i2!r} {p.i2!r} {p.i2!r}"/>
        <geom type="capsule" fromto="0 0 0 {p.l2!r} 0 0" size="0.015" contype="0" conaffinity="0"/>
        <site name="fingertip" pos="{p.l2!r} 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder_torque" joint="shoulder" gear="1"/>
    <motor name="elbow_torque" joint="elbow" gear="1"/>
{acts}
  </actuator>
</mujoco>
"""
