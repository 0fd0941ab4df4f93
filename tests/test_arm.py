"""The arm against its independent references: motornet 0.3.0 itself, and MuJoCo for the skeleton.

Tolerances (issue 2): float32 <= 1e-5 and float64 <= 1e-8 (float64 with the float32-rounded
constants motornet stores); hand and joint angles absolute (m, rad), activations absolute,
forces and joint velocities relative to their largest magnitude in the run (a float32 force of
1500 N carries 1e-4 N of rounding by itself); gradients of a hand loss <= 1e-4 relative.
"""
from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from cabra_models.plant.arm import (
    START_POSTURE,
    STATE_LAYOUT,
    STATE_SIZE,
    Arm,
    ArmParams,
    fingertip,
    inverse_kinematics,
    to_mjcf,
)

mn = pytest.importorskip("motornet", reason="motornet is the reference: pip install -e .[test]")

STEPS = 200


def _postures(batch: int) -> np.ndarray:
    """Several start postures (float32, as motornet stores them), the last rows near the limits."""
    rng = np.random.default_rng(1)
    q = np.tile(np.float32(START_POSTURE), (batch, 1))
    q[1:4] = rng.uniform([0.2, 0.2], [2.1, 2.5], size=(3, 2))
    q[4] = [0.05, 2.6]
    q[5] = [2.3, 0.05]
    return q.astype(np.float32)


def _excitations(batch: int, dtype: torch.dtype) -> torch.Tensor:
    gen = torch.Generator().manual_seed(0)
    u = torch.rand(batch, STEPS, 6, generator=gen)
    # rows that drive the arm into its joint limits and hold it there
    u[6] = 0.0
    u[6, :, 0] = 1.0  # pectoralis: shoulder flexion to its upper limit
    u[7] = 0.0
    u[7, :, 3] = 1.0  # triceps lateral: elbow extension to 0
    u[2, 50:80] = 1.5  # out of range: clipped, as motornet does
    u[3, 20:40] = -0.5
    return u.to(dtype)


def _motornet_rollout(u: torch.Tensor, q0: np.ndarray) -> dict[str, torch.Tensor]:
    eff = mn.effector.RigidTendonArm26(muscle=mn.muscle.MujocoHillMuscle())
    if u.dtype == torch.float64:
        eff = eff.double()
    eff.reset(options={"batch_size": u.shape[0], "joint_state": torch.from_numpy(q0)})
    if u.dtype == torch.float64:
        eff.states = {k: v.double() for k, v in eff.states.items()}
    out: dict[str, list[torch.Tensor]] = {"hand": [], "q": [], "dq": [], "a": [], "F": []}
    for u_t in u.unbind(1):
        eff.step(u_t)
        s = eff.states
        out["hand"].append(s["fingertip"])
        out["q"].append(s["joint"][:, :2])
        out["dq"].append(s["joint"][:, 2:])
        out["a"].append(s["muscle"][:, 0])
        out["F"].append(s["muscle"][:, 6])
    return {k: torch.stack(v, 1) for k, v in out.items()}


@pytest.fixture(scope="module", params=[torch.float32, torch.float64], ids=["float32", "float64"])
def paired(request):
    dtype = request.param
    batch = 8
    q0 = _postures(batch)
    u_ref = _excitations(batch, dtype).requires_grad_(True)
    ref = _motornet_rollout(u_ref, q0)
    arm = Arm(ArmParams.motornet_float32() if dtype == torch.float64 else ArmParams())
    u_ours = u_ref.detach().clone().requires_grad_(True)
    states = arm.rollout(arm.reset(q0=q0.astype(np.float64), dtype=dtype), u_ours)
    ours = {k: states[..., STATE_LAYOUT[k]] for k in ref}
    return dtype, arm, q0, (u_ref, ref), (u_ours, ours)


def test_rollout_matches_motornet(paired):
    dtype, arm, _, (_, ref), (_, ours) = paired
    tol = 1e-5 if dtype == torch.float32 else 1e-8
    for key in ("hand", "q", "a"):
        err = (ref[key] - ours[key]).abs().max().item()
        assert err <= tol, f"{key}: max |ours - motornet| = {err:.3g} > {tol}"
    for key in ("dq", "F"):
        err = ((ref[key] - ours[key]).abs().max() / ref[key].abs().max()).item()
        assert err <= tol, f"{key}: max relative |ours - motornet| = {err:.3g} > {tol}"


def test_rollouts_reach_the_joint_limits(paired):
    """The comparison is only meaningful if the limit handling is exercised."""
    _, arm, _, _, (_, ours) = paired
    q = ours["q"].detach()
    lo, hi = arm.params.pos_lower, arm.params.pos_upper
    assert (q[..., 0] >= hi[0] - 1e-6).any(), "no run reached the shoulder's upper limit"
    assert (q[..., 1] <= lo[1] + 1e-6).any(), "no run reached the elbow's lower limit"


def test_gradients_match_motornet(paired):
    dtype, _, _, (u_ref, ref), (u_ours, ours) = paired
    w = torch.randn(ref["hand"].shape, generator=torch.Generator().manual_seed(3), dtype=dtype)
    (g_ref,) = torch.autograd.grad((ref["hand"] * w).sum(), u_ref)
    (g_ours,) = torch.autograd.grad((ours["hand"] * w).sum(), u_ours)
    rel = ((g_ref - g_ours).abs().max() / g_ref.abs().max()).item()
    assert rel <= (1e-4 if dtype == torch.float32 else 1e-8), f"gradient relative error {rel:.3g}"
    assert (g_ref[2, 50:80] == 0).all() and (g_ours[2, 50:80] == 0).all(), "clipped excitations pass no gradient"


def test_step_equals_rollout_and_gradients_reach_the_start_state():
    arm = Arm()
    gen = torch.Generator().manual_seed(5)
    s0 = arm.reset(batch_size=4, dtype=torch.float64).requires_grad_(True)
    u = torch.rand(4, 30, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    states = arm.rollout(s0, u)
    s, stepped = s0, []
    for u_t in u.unbind(1):
        s = arm.step(s, u_t)
        stepped.append(s)
    stepped = torch.stack(stepped, 1)
    assert torch.equal(states, stepped)
    w = torch.randn(states.shape, generator=gen, dtype=torch.float64)
    g1 = torch.autograd.grad((states * w).sum(), (s0, u))
    g2 = torch.autograd.grad((stepped * w).sum(), (s0, u))
    for a, b in zip(g1, g2):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-14)


def test_step_reads_strided_states_and_excitations_in_place():
    """A closed loop hands the arm columns of (batch, time, ...) tensors; the kernels read them
    without a copy, to the same states and gradients."""
    arm = Arm()
    gen = torch.Generator().manual_seed(6)
    states = arm.rollout(arm.reset(batch_size=3, dtype=torch.float64),
                         torch.rand(3, 5, 6, generator=gen, dtype=torch.float64)).detach()
    s_all = states.clone().requires_grad_(True)
    u_all = torch.rand(3, 4, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    assert not s_all[:, 2].is_contiguous() and not u_all[:, 1].is_contiguous()
    strided = arm.step(s_all[:, 2], u_all[:, 1])
    s_c = states[:, 2].contiguous().requires_grad_(True)
    u_c = u_all.detach()[:, 1].contiguous().requires_grad_(True)
    dense = arm.step(s_c, u_c)
    assert torch.equal(strided, dense)
    w = torch.randn(3, STATE_SIZE, generator=gen, dtype=torch.float64)
    g_s, g_u = torch.autograd.grad((strided * w).sum(), (s_all, u_all))
    g_s_c, g_u_c = torch.autograd.grad((dense * w).sum(), (s_c, u_c))
    assert torch.equal(g_s[:, 2], g_s_c) and torch.equal(g_u[:, 1], g_u_c)
    assert g_u_c.abs().sum() > 0 and g_s[:, [0, 1, 3, 4]].abs().sum() == 0


def test_gradcheck_one_step_float64():
    """Finite differences of the hand-written reverse pass, away from clip kinks."""
    arm = Arm()
    s0 = arm.rollout(arm.reset(batch_size=2, dtype=torch.float64),
                     torch.full((2, 20, 6), 0.3, dtype=torch.float64))[:, -1].detach()
    s0.requires_grad_(True)
    u = torch.tensor([[0.2, 0.5, 0.1, 0.7, 0.4, 0.6], [0.9, 0.05, 0.3, 0.2, 0.8, 0.5]],
                     dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda s, e: arm.step(s, e), (s0, u), eps=1e-7, atol=1e-6, rtol=1e-5)


def test_reset_matches_motornet_and_observation_layout():
    q0 = _postures(8)
    eff = mn.effector.RigidTendonArm26(muscle=mn.muscle.MujocoHillMuscle())
    eff.reset(options={"batch_size": 8, "joint_state": torch.from_numpy(q0)})
    s = Arm().reset(q0=q0.astype(np.float64))
    torch.testing.assert_close(s[:, STATE_LAYOUT["F"]], eff.states["muscle"][:, 6], rtol=1e-6, atol=1e-4)
    torch.testing.assert_close(s[:, STATE_LAYOUT["hand"]], eff.states["fingertip"], rtol=0, atol=1e-6)
    obs = Arm.observe(s)
    muscle = eff.muscle
    want = torch.cat([eff.states["fingertip"], eff.states["muscle"][:, 1] / muscle.l0_ce[0, 0],
                      eff.states["muscle"][:, 2] / muscle.vmax[0, 0]], dim=1)
    torch.testing.assert_close(obs, want, rtol=0, atol=1e-6)


def test_observation_lags_like_motornet():
    """After a step, proprioception is the muscle state motornet's environment reads (one step behind)."""
    q0 = _postures(8)
    u = _excitations(8, torch.float32)[:, :5]
    eff = mn.effector.RigidTendonArm26(muscle=mn.muscle.MujocoHillMuscle())
    eff.reset(options={"batch_size": 8, "joint_state": torch.from_numpy(q0)})
    arm = Arm()
    s = arm.reset(q0=q0.astype(np.float64))
    for u_t in u.unbind(1):
        eff.step(u_t)
        s = arm.step(s, u_t)
    m = eff.muscle
    want = torch.cat([eff.states["fingertip"], eff.states["muscle"][:, 1] / m.l0_ce[0, 0],
                      eff.states["muscle"][:, 2] / m.vmax[0, 0]], dim=1)
    torch.testing.assert_close(Arm.observe(s), want, rtol=0, atol=1e-5)


# --------------------------------------------------------------------------------------- MuJoCo
@pytest.fixture(scope="module")
def mj():
    model = mujoco.MjModel.from_xml_string(to_mjcf(joint_limits=False))
    return model, mujoco.MjData(model)


def test_skeleton_matches_mujoco(mj):
    """A torque-driven 200-step trajectory, explicit Euler on both sides, float64: <= 1e-9 m."""
    model, data = mj
    arm = Arm()
    rng = np.random.default_rng(0)
    torques = rng.normal(0.0, 1.0, size=(STEPS, 2))
    q_ours = q_mj = np.array([1.0, 1.4])
    dq_ours = dq_mj = np.zeros(2)
    worst = 0.0
    for tau in torques:
        data.qpos[:], data.qvel[:] = q_mj, dq_mj
        data.qfrc_applied[:] = tau
        mujoco.mj_forward(model, data)
        full = np.zeros((2, 2))
        mujoco.mj_fullM(model, data, full)
        np.testing.assert_allclose(full, arm.mass_matrix(q_mj), rtol=0, atol=1e-12)
        np.testing.assert_allclose(data.site_xpos[0, :2], fingertip(q_mj), rtol=0, atol=1e-12)
        q_mj, dq_mj = q_mj + model.opt.timestep * dq_mj, dq_mj + model.opt.timestep * data.qacc
        ddq = arm.joint_acceleration(q_ours, dq_ours, tau)
        q_ours, dq_ours = q_ours + arm.dt * dq_ours, dq_ours + arm.dt * ddq
        worst = max(worst, np.abs(fingertip(q_ours) - fingertip(q_mj)).max())
    assert worst <= 1e-9, f"hand differs from MuJoCo by {worst:.3g} m"
    assert np.abs(q_ours - np.array([1.0, 1.4])).max() > 0.1, "the trajectory should actually move"


def test_activation_matches_mujoco_muscle_dynamics(mj):
    model, data = mj
    mujoco.mj_resetData(model, data)
    arm = Arm()
    rng = np.random.default_rng(2)
    u = rng.uniform(-0.2, 1.2, size=(STEPS, 6))
    states = arm.rollout(arm.reset(batch_size=1, dtype=torch.float64), torch.from_numpy(u)[None])
    ours = states[0, :, STATE_LAYOUT["a"]].numpy()
    theirs = []
    for u_t in u:
        data.ctrl[:2] = 0.0
        data.ctrl[2:] = u_t
        mujoco.mj_step(model, data)
        theirs.append(data.act.copy())
    np.testing.assert_allclose(ours, np.array(theirs), rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------- bad input
def test_bad_inputs_are_refused_with_clear_messages():
    arm = Arm()
    s = arm.reset(batch_size=3)
    with pytest.raises(ValueError, match=r"\(batch, 6\)"):
        arm.step(s, torch.zeros(3, 5))
    with pytest.raises(ValueError, match="batch 3"):
        arm.step(s, torch.zeros(2, 6))
    with pytest.raises(TypeError, match="float64"):
        arm.step(s, torch.zeros(3, 6, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"\(batch, 42\)"):
        arm.step(s[:, :10], torch.zeros(3, 6))
    with pytest.raises(ValueError, match="non-finite"):
        arm.step(s, torch.tensor([[0.1] * 6, [float("nan")] + [0.1] * 5, [0.1] * 6]))
    with pytest.raises(ValueError, match="tensor from Arm.reset"):
        arm.step(s.numpy(), torch.zeros(3, 6))
    with pytest.raises(ValueError, match=r"excitations must be a \(batch, 6\) tensor"):
        arm.step(s, [0.1] * 6)
    with pytest.raises(TypeError, match="float32 or float64"):
        arm.step(s.half(), torch.zeros(3, 6, dtype=torch.float16))
    with pytest.raises(ValueError, match="non-finite"):
        arm.rollout(s, torch.full((3, 4, 6), float("inf")))
    with pytest.raises(ValueError, match="joint limits"):
        arm.reset(q0=[3.0, 1.0])
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        arm.reset(q0=[1.0, 1.0, 1.0])
    with pytest.raises(TypeError, match="float32 or torch.float64"):
        arm.reset(dtype=torch.float16)


def test_step_refuses_a_backward_through_inputs_modified_in_place():
    # the reverse pass reuses the forward's numpy views of the inputs; an in-place change of the
    # state or the excitations between forward and backward must raise, as for any torch op
    arm = Arm()
    for which in ("state", "excitations"):
        state = arm.reset(batch_size=2).requires_grad_(True) * 1.0
        u = torch.full((2, 6), 0.3, requires_grad=True) * 1.0
        out = arm.step(state, u)
        with torch.no_grad():
            (state if which == "state" else u).add_(0.01)
        with pytest.raises(RuntimeError, match="modified by an inplace operation"):
            out.sum().backward()


def test_inverse_kinematics_inverts_the_fingertip():
    q = np.stack(np.meshgrid(np.linspace(0.1, 2.2, 7), np.linspace(0.05, 2.6, 6)), -1).reshape(-1, 2)
    back = inverse_kinematics(fingertip(q))
    np.testing.assert_allclose(back[:, 1], q[:, 1], atol=1e-9)  # the elbow, in its joint range
    np.testing.assert_allclose(np.exp(1j * back[:, 0]), np.exp(1j * q[:, 0]), atol=1e-9)  # the shoulder, mod 2 pi
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 2\)"):
        inverse_kinematics(np.zeros(3))
