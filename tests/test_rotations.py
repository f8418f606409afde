"""Gradient-safe rotation conversions (shadow.rotations) and the pose helpers built on them.

The orientations that broke pytorch-kinematics' gradients are the exact, axis-aligned ones (the
identity, 90 and 180 degrees about an axis, a top-down grasp): their matrices hold exact zeros
and ones, so the tests build them by hand rather than through sin/cos.
"""
from __future__ import annotations

import math

import pytest
import torch
from pytorch_kinematics.transforms import rotation_conversions as rc

from nrp.shadow.kinematics import Kinematics, matrix_to_pose7, pose7_to_matrix, pose_error
from nrp.shadow.objectives import quaternion_distance
from nrp.shadow.planner import _rot_angle, to_matrix
from nrp.shadow.priors import linear, slerp
from nrp.shadow.rotations import matrix_to_quaternion, matrix_to_rotvec, quaternion_angle, quaternion_to_rotvec, sinc

F64 = torch.float64


def m(*rows) -> torch.Tensor:
    return torch.tensor(rows, dtype=F64)


AXIS_ALIGNED = {
    "identity": m([1, 0, 0], [0, 1, 0], [0, 0, 1]),
    "x90": m([1, 0, 0], [0, 0, -1], [0, 1, 0]),
    "y90": m([0, 0, 1], [0, 1, 0], [-1, 0, 0]),
    "z90": m([0, -1, 0], [1, 0, 0], [0, 0, 1]),
    "x-90": m([1, 0, 0], [0, 0, 1], [0, -1, 0]),
    "x180 (top-down grasp)": m([1, 0, 0], [0, -1, 0], [0, 0, -1]),
    "y180": m([-1, 0, 0], [0, 1, 0], [0, 0, -1]),
    "z180": m([-1, 0, 0], [0, -1, 0], [0, 0, 1]),
    "top-down grasp turned 90 deg": m([0, 1, 0], [1, 0, 0], [0, 0, -1]),
    "top-down grasp turned -90 deg": m([0, -1, 0], [-1, 0, 0], [0, 0, -1]),
}
HALF_TURNS = {name for name in AXIS_ALIGNED if "180" in name or "top-down" in name}


def random_rotations(n: int, seed: int = 0) -> torch.Tensor:
    q = torch.randn(n, 4, generator=torch.Generator().manual_seed(seed), dtype=F64)
    return rc.quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True))


def all_rotations() -> torch.Tensor:
    return torch.cat([torch.stack(list(AXIS_ALIGNED.values())), random_rotations(200)])


def homogeneous(Rm: torch.Tensor, p=(0.4, -0.2, 0.3)) -> torch.Tensor:
    top = torch.cat([Rm, torch.as_tensor(p, dtype=Rm.dtype).expand(Rm.shape[:-2] + (3,))[..., None]], -1)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=Rm.dtype).expand(Rm.shape[:-2] + (1, 4))
    return torch.cat([top, bottom], -2)


def turned(R0: torch.Tensor, omega: torch.Tensor) -> torch.Tensor:
    """R0 followed by the rotation vector omega (in R0's frame): a path on the rotation manifold."""
    wx, wy, wz = omega.unbind(-1)
    zero = torch.zeros_like(wx)
    skew = torch.stack([zero, -wz, wy, wz, zero, -wx, -wy, wx, zero], -1).reshape(omega.shape[:-1] + (3, 3))
    return R0 @ torch.linalg.matrix_exp(skew)


# --------------------------------------------------------------------------- values


def test_values_match_pytorch_kinematics():
    Rm = all_rotations()
    q_pk = rc.standardize_quaternion(rc.matrix_to_quaternion(Rm))
    assert torch.allclose(matrix_to_quaternion(Rm), q_pk, rtol=0, atol=1e-12)
    assert torch.allclose(matrix_to_rotvec(Rm), rc.quaternion_to_axis_angle(q_pk), rtol=0, atol=1e-12)
    assert torch.allclose(quaternion_to_rotvec(q_pk), rc.quaternion_to_axis_angle(q_pk), rtol=0, atol=1e-12)
    turns = q_pk[:, 0] > 0                                       # (at w = 0, q and -q have opposite log maps)
    assert torch.allclose(quaternion_to_rotvec(-q_pk[turns]), rc.quaternion_to_axis_angle(q_pk[turns]),
                          rtol=0, atol=1e-12)
    # tiny angles (the series branch) and angles just past it
    axis = torch.tensor([2.0, -1.0, 2.0], dtype=F64) / 3
    for angle in (0.0, 1e-12, 1e-7, 1.99e-4, 2.01e-4, 3e-4):                # the series ends at 2e-4 rad
        Rs = turned(torch.eye(3, dtype=F64), angle * axis)
        q_pk = rc.standardize_quaternion(rc.matrix_to_quaternion(Rs))
        assert torch.allclose(matrix_to_rotvec(Rs), rc.quaternion_to_axis_angle(q_pk), rtol=1e-12, atol=1e-15)
    T = homogeneous(Rm)
    pose = matrix_to_pose7(T)
    assert torch.allclose(pose[..., 3:], rc.wxyz_to_xyzw(rc.standardize_quaternion(rc.matrix_to_quaternion(Rm))),
                          rtol=0, atol=1e-12)
    assert torch.allclose(pose7_to_matrix(pose), T, rtol=0, atol=1e-12)


def test_half_turns_and_angles():
    for name in HALF_TURNS:
        rotvec = matrix_to_rotvec(AXIS_ALIGNED[name])
        assert float(rotvec.norm()) == pytest.approx(math.pi, abs=1e-15), name
    Rm = random_rotations(50, seed=1)
    R2 = random_rotations(50, seed=2)
    rel = R2 @ Rm.transpose(-1, -2)
    expected = torch.acos(((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1))
    q1, q2 = matrix_to_quaternion(Rm), matrix_to_quaternion(R2)
    assert torch.allclose(quaternion_angle(q1, q2), expected, atol=1e-7)
    assert torch.allclose(quaternion_angle(q1, -q2), expected, atol=1e-7)               # sign-free
    assert torch.equal(quaternion_angle(q1, q1), torch.zeros(50, dtype=F64))              # exactly 0
    assert torch.allclose(matrix_to_rotvec(rel).norm(dim=-1), expected, atol=1e-7)
    x = torch.tensor([0.0, 1e-9, 9.9e-4, 1e-3, 0.5, 2.0], dtype=F64)
    expected_sinc = torch.tensor([1.0] + [math.sin(v) / v for v in x[1:].tolist()], dtype=F64)
    assert torch.allclose(sinc(x), expected_sinc, rtol=1e-15, atol=0)


# --------------------------------------------------------------------------- gradients


@pytest.mark.parametrize("name", list(AXIS_ALIGNED))
def test_gradients_are_finite_at_axis_aligned_orientations(name):
    R0 = AXIS_ALIGNED[name]
    weights = torch.linspace(0.5, 1.5, 7, dtype=F64)
    T = homogeneous(R0).requires_grad_(True)
    (matrix_to_pose7(T) * weights).sum().backward()
    assert torch.isfinite(T.grad).all(), T.grad
    for target, current in ((R0, R0), (R0, torch.eye(3, dtype=F64)), (torch.eye(3, dtype=F64), R0)):
        Tt, Tc = homogeneous(target).requires_grad_(True), homogeneous(current).requires_grad_(True)
        (pose_error(Tt, Tc) * weights[:6]).sum().backward()
        assert torch.isfinite(Tt.grad).all() and torch.isfinite(Tc.grad).all(), name
    Rg = R0.clone().requires_grad_(True)
    matrix_to_rotvec(Rg).sum().backward()
    assert torch.isfinite(Rg.grad).all()
    q = matrix_to_quaternion(R0).requires_grad_(True)
    (quaternion_to_rotvec(q).sum() + quaternion_angle(q, matrix_to_quaternion(R0)) +
     quaternion_distance(q, torch.tensor([1.0, 0, 0, 0], dtype=F64))).backward()
    assert torch.isfinite(q.grad).all()
    pose = matrix_to_pose7(homogeneous(R0)).detach().requires_grad_(True)
    (to_matrix(pose[None]).sum() + _rot_angle(to_matrix(pose[None])[:, :3, :3], R0[None]).sum() +
     _rot_angle(to_matrix(pose[None])[:, :3, :3], torch.eye(3, dtype=F64)[None]).sum()).backward()
    assert torch.isfinite(pose.grad).all()


def test_a_rotation_vector_at_zero_has_derivative_two_per_quaternion_component():
    q = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=F64, requires_grad=True)
    J = torch.autograd.functional.jacobian(quaternion_to_rotvec, q)
    assert torch.allclose(J, torch.cat([torch.zeros(3, 1, dtype=F64), 2 * torch.eye(3, dtype=F64)], 1))


SMOOTH = [n for n in AXIS_ALIGNED if n not in HALF_TURNS]


@pytest.mark.parametrize("name", SMOOTH + ["random"])
def test_gradcheck_matrix_to_pose7_and_pose_error(name):
    """Derivatives along the rotation manifold, in float64, at each orientation (180-degree
    turns are below: there the standardised quaternion and the log map jump)."""
    R0s = random_rotations(4, seed=5) if name == "random" else AXIS_ALIGNED[name][None]
    for R0 in R0s:
        omega = torch.zeros(3, dtype=F64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda w: matrix_to_pose7(homogeneous(turned(R0, w))), (omega,))
        assert torch.autograd.gradcheck(lambda w: matrix_to_rotvec(turned(R0, w)), (omega,))
        assert torch.autograd.gradcheck(                            # the target at R0, the pose turned from it
            lambda w, v: pose_error(homogeneous(turned(R0, w)), homogeneous(turned(R0, v), (0.1, 0.2, 0.3))),
            (omega, torch.zeros(3, dtype=F64, requires_grad=True)))
        assert torch.autograd.gradcheck(                            # R0 away from the identity
            lambda w: pose_error(homogeneous(turned(R0, w)), homogeneous(torch.eye(3, dtype=F64))), (omega,))
        pose = matrix_to_pose7(homogeneous(R0)).detach().requires_grad_(True)
        assert torch.autograd.gradcheck(pose7_to_matrix, (pose,))


def outer(q: torch.Tensor) -> torch.Tensor:
    """q q^T: the same for q and -q, a smooth function of the rotation everywhere."""
    return q[..., :, None] * q[..., None, :]


@pytest.mark.parametrize("name", list(AXIS_ALIGNED) + ["random"])
def test_gradcheck_of_the_sign_free_quaternion_everywhere(name):
    R0s = random_rotations(4, seed=7) if name == "random" else AXIS_ALIGNED[name][None]
    for R0 in R0s:
        omega = torch.zeros(3, dtype=F64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda w: outer(matrix_to_quaternion(turned(R0, w))), (omega,))


@pytest.mark.parametrize("name", sorted(HALF_TURNS))
def test_gradcheck_just_short_of_half_turns(name):
    """At 180 degrees the standardised quaternion and the log map jump (``w`` changes sign);
    turns just short of it are smooth."""
    R0 = AXIS_ALIGNED[name]
    omega = torch.zeros(3, dtype=F64, requires_grad=True)
    axis = matrix_to_rotvec(R0) / math.pi
    short = turned(R0, -0.01 * axis)                                      # 179.4 degrees
    assert torch.autograd.gradcheck(lambda w: matrix_to_rotvec(turned(short, w)), (omega,))
    assert torch.autograd.gradcheck(lambda w: matrix_to_pose7(homogeneous(turned(short, w))), (omega,))


def test_gradcheck_slerp_and_quaternion_angle():
    q0 = torch.tensor([[0.2, -0.4, 0.1, 0.8]], dtype=F64)
    q0 = q0 / q0.norm()
    u = torch.linspace(0, 1, 7, dtype=F64)[None]
    for q1 in (q0, -q0, torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=F64), matrix_to_quaternion(random_rotations(1))):
        a, b = q0.clone().requires_grad_(True), q1.clone().requires_grad_(True)
        assert torch.autograd.gradcheck(lambda x, y: slerp(x, y, u), (a, b))
        q = slerp(q0, q1, u)
        assert torch.allclose(q[:, 0], q0) and torch.allclose(q[:, -1].abs(), q1.abs())
    a = q0.clone().requires_grad_(True)
    b = matrix_to_quaternion(random_rotations(1, seed=9)).requires_grad_(True)
    assert torch.autograd.gradcheck(quaternion_angle, (a, b))
    x = torch.tensor([0.0, 1e-9, 9.99e-4, 1.001e-3, 1.0], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(sinc, (x,))


def test_gradients_through_the_kinematics_at_a_top_down_grasp():
    """A straight-line prior from one top-down pose to another, and the FK's pose at a joint
    configuration whose TCP points straight down (the planner's goals in the SPI-DP tests)."""
    start = torch.tensor([[0.5, -0.3, 0.3, 1.0, 0.0, 0.0, 0.0]], dtype=F64, requires_grad=True)
    goal = torch.tensor([[0.5, 0.3, 0.3, 1.0, 0.0, 0.0, 0.0]], dtype=F64, requires_grad=True)
    poses, _ = linear(start, goal, torch.tensor([0.1], dtype=F64), torch.tensor([0.25], dtype=F64), 40, 0.05)
    poses.sum().backward()
    assert torch.isfinite(start.grad).all() and torch.isfinite(goal.grad).all()
    kin = Kinematics()
    target = pose7_to_matrix(torch.tensor([[0.5, 0.3, 0.3, 1.0, 0.0, 0.0, 0.0]], dtype=F64))
    solution = kin.ik(target)
    assert bool(solution.success[0])
    q = solution.q.clone().requires_grad_(True)
    pose = kin.fk_pose7(q)
    assert torch.allclose(pose[0, 3:].abs(), torch.tensor([1.0, 0, 0, 0], dtype=F64), atol=1e-6)
    (pose * torch.linspace(1, 2, 7, dtype=F64)).sum().backward()
    assert torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0
    err = pose_error(target, kin.fk(q))
    err.sum().backward()
    assert torch.isfinite(q.grad).all()
