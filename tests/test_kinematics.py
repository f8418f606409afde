"""The numpy kinematics (sim.kinematics) against MuJoCo and against the torch kinematics of shadow/.

Grounding, the skills and the scene builder solve FK and IK in numpy; the shadow skills and the
planner differentiate through the torch chain (pytorch-kinematics) and solve IK through the
numpy one. Both chains come from the same compiled model and must agree to round-off; the
IK's random start configurations are those ``torch.rand`` gives for the same seed.
"""
from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from nrp.shadow import kinematics as TK
from nrp.sim import kinematics as K
from nrp.sim import robot as R


def random_q(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(R.JOINT_LIMITS_LOWER, R.JOINT_LIMITS_UPPER, size=(n, 6))


@pytest.mark.parametrize("seed", [0, 7, 2**31 + 5])
def test_uniform_stream_is_torch_rand(seed):
    stream, gen = K.UniformStream(seed), torch.Generator().manual_seed(seed)
    for shape in ((3, 6), (1, 6), (0, 6), (17, 6)):      # successive draws continue the same stream
        expected = torch.rand(shape, generator=gen, dtype=torch.float64).numpy()
        np.testing.assert_array_equal(stream.random(shape), expected)


@pytest.mark.parametrize("gripper, site", [(True, R.TCP_SITE), (False, R.TCP_SITE), (True, R.FT_SITE)])
def test_numpy_and_torch_chains_agree(gripper, site):
    """(Not the ``flange`` site: pytorch-kinematics' frame of that name is the flange body.)"""
    kin, tkin = K.Kinematics(gripper=gripper, end_site=site), TK.Kinematics(gripper=gripper, end_site=site)
    qs = random_q(200, seed=1)
    T, J = kin.fk_and_jacobian(qs)
    np.testing.assert_allclose(T, tkin.fk(torch.as_tensor(qs)).numpy(), atol=1e-13, rtol=0)
    np.testing.assert_allclose(J, tkin.jacobian(torch.as_tensor(qs)).numpy(), atol=1e-13, rtol=0)
    np.testing.assert_array_equal(kin.lower, tkin.lower.numpy())
    np.testing.assert_array_equal(kin.upper, tkin.upper.numpy())


def test_pose_errors_agree_at_axis_aligned_and_random_turns():
    qs = random_q(100, seed=2)
    kin = K.shared_kinematics()
    T = kin.fk(qs)
    turns = [np.diag([1.0, 1.0, 1.0]), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
             np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])]
    for turn in turns:                          # targets turned exactly 0, 180 and 90 degrees from T
        target = T.copy()
        target[:, :3, :3] = turn @ T[:, :3, :3]
        expected = TK.pose_error(torch.as_tensor(target), torch.as_tensor(T)).numpy()
        np.testing.assert_allclose(K.pose_error(target, T), expected, atol=1e-12, rtol=0)
    shuffled = T[np.random.default_rng(3).permutation(len(T))]
    np.testing.assert_allclose(K.pose_error(shuffled, T),
                               TK.pose_error(torch.as_tensor(shuffled), torch.as_tensor(T)).numpy(), atol=1e-12)
    tiny = T.copy()                             # the series branch: turns of 1e-9 .. 1e-5 rad
    for k, angle in enumerate(np.logspace(-9, -5, 5)):
        c, s = np.cos(angle), np.sin(angle)
        tiny[k, :3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ T[k, :3, :3]
        np.testing.assert_allclose(np.linalg.norm(K.pose_error(tiny[k:k + 1], T[k:k + 1])[0, 3:]), angle,
                                   rtol=1e-9, atol=1e-15)          # R_t R^T is exact to ~1e-16


def test_a_chain_with_offset_hinges_matches_mujoco():
    """Hinges away from their body's origin (``jnt_pos``) and tilted axes, fixed bodies between
    them: the chain's FK and Jacobian are MuJoCo's."""
    spec = mujoco.MjSpec()
    body = spec.worldbody
    rng = np.random.default_rng(4)
    for i in range(6):
        body = body.add_body(name=f"b{i}", pos=rng.normal(0, 0.2, 3), quat=rng.normal(size=4))
        body.add_joint(name=f"j{i}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=rng.normal(size=3),
                       pos=rng.normal(0, 0.1, 3), range=[-3.0, 3.0])
        body.add_geom(size=[0.01, 0, 0])
        if i == 2:
            body = body.add_body(name="fixed", pos=[0.1, 0.0, 0.05], quat=[0.9, 0.1, 0.3, 0.0])
    body.add_site(name="end", pos=[0.02, -0.03, 0.1], quat=[0.5, 0.5, 0.5, -0.5])
    spec.compiler.autolimits = True
    m = spec.compile()
    chain = K.Chain(m, "end")
    assert chain.names == tuple(f"j{i}" for i in range(6))
    d = mujoco.MjData(m)
    qs = rng.uniform(-3, 3, (20, 6))
    T, J = chain.forward(qs, jacobian=True)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for q, Tq, Jq in zip(qs, T, J):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        np.testing.assert_allclose(Tq[:3, 3], d.site_xpos[0], atol=1e-12)
        np.testing.assert_allclose(Tq[:3, :3], d.site_xmat[0].reshape(3, 3), atol=1e-12)
        mujoco.mj_jacSite(m, d, jacp, jacr, 0)
        np.testing.assert_allclose(Jq, np.vstack([jacp, jacr]), atol=1e-12)


def test_torch_ik_is_the_numpy_ik():
    kin, tkin = K.shared_kinematics(), TK.shared_kinematics()
    assert tkin.numpy is kin and tkin.model is kin.model
    qs = random_q(12, seed=5)
    targets = kin.fk(qs)
    q0 = qs + np.random.default_rng(6).normal(0, 0.3, qs.shape)
    res = kin.ik(targets, seeds=8, q0=q0)
    tres = tkin.ik(torch.as_tensor(targets), seeds=8, q0=torch.as_tensor(q0))
    assert tres.q.dtype == torch.float64 and tres.success.dtype == torch.bool
    np.testing.assert_array_equal(tres.q.numpy(), res.q)
    np.testing.assert_array_equal(tres.success.numpy(), res.success)
    assert res.success.all()
    again = kin.ik(targets, seeds=8, q0=q0)                    # the same seeds: the same answer
    np.testing.assert_array_equal(again.q, res.q)
    sols = tkin.ik_solutions(torch.as_tensor(targets[0]), torch.as_tensor(q0[0]))
    assert [s.tolist() for s in sols] == [s.tolist() for s in kin.ik_solutions(targets[0], q0[0])]
    assert len(sols) >= 2 and np.abs(sols[0] - q0[0]).sum() <= np.abs(sols[1] - q0[0]).sum()
    for s in sols:
        np.testing.assert_allclose(kin.fk(s)[0], targets[0], atol=1e-9)
