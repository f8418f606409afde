"""Trajectory tensors and the differentiable priors of shadow/ (no simulation)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nrp.shadow import priors as P
from nrp.shadow.tensors import EOS, JOINTS, POS, QUAT, SUCCESS, pad, subsample
from nrp.sim.control import trapezoid
from nrp.sim.skills.cartesian import spiral_points

DOWN = (1.0, 0.0, 0.0, 0.0)          # TCP z = world -z, TCP y = world -y


def start_state(xyz=(0.45, -0.2, 0.12), quat=DOWN, joints=(0.0, -1.57, 1.57, -1.57, -1.57, 0.0)) -> torch.Tensor:
    s = torch.zeros(22, dtype=torch.float64)
    s[POS] = torch.tensor(xyz, dtype=torch.float64)
    s[QUAT] = torch.tensor(quat, dtype=torch.float64)
    s[JOINTS] = torch.tensor(joints, dtype=torch.float64)
    s[15] = 0.016
    return s


def t64(*values) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float64)


# --------------------------------------------------------------------------- tensors


def test_pad_repeats_the_last_state_with_eos_and_cuts_long_ones():
    short = np.arange(3 * 22, dtype=float).reshape(3, 22)
    short[:, EOS] = 0
    short[-1, EOS] = 1
    long = np.ones((9, 22))
    long[:, EOS] = 0
    batch = pad([short, long], length=5)
    assert batch.shape == (2, 5, 22)
    assert batch[0, :, EOS].tolist() == [0, 0, 1, 1, 1]
    assert torch.equal(batch[0, 3:, 2:], torch.as_tensor(short[-1, 2:], dtype=torch.float32).expand(2, 20))
    assert batch[1, :, EOS].tolist() == [0] * 5              # cut: not ended within the horizon
    rows = subsample(np.arange(11 * 22, dtype=float).reshape(11, 22), 4)
    assert rows[:, 2].tolist() == [2 + 22 * k for k in (0, 4, 8, 10)]     # every 4th and the last
    with pytest.raises(ValueError, match=r"\(T, 22\)"):
        pad([np.zeros((3, 5))])


# --------------------------------------------------------------------------- time scaling and paths


@pytest.mark.parametrize("length,vel,acc", [(0.1, 0.05, 0.1), (0.001, 0.05, 0.1), (0.3, 0.2, 1.0)])
def test_trapezoid_progress_is_the_executed_profile(length, vel, acc):
    s, eos = P.trapezoid_progress(t64(length), t64(vel), t64(acc), 60, 0.05)
    profile = trapezoid(length, vel, acc)
    expected = [profile.position(k * 0.05) for k in range(60)]
    assert np.allclose(s[0].numpy(), expected, atol=1e-9)
    end = int(math.ceil(profile.duration / 0.05))
    assert eos[0, :max(end - 1, 0)].max() < 0.5 and eos[0, end + 1:].min() > 0.5


def test_spiral_prior_equals_the_simulated_spiral_batched():
    cases = [(0.006, 0.006, 0.0005), (0.012, 0.008, 0.002), (0.02, 0.01, 0.0003), (0.001, 0.02, 0.005)]
    ex, ey, inc = (torch.tensor(c, dtype=torch.float64) for c in zip(*cases))
    points, arc = P.archimedean_spiral(ex, ey, inc)                 # one batch of four
    for b, (x, y, i) in enumerate(cases):
        pts, s = spiral_points(x, y, i)
        assert float(arc[b, -1]) == pytest.approx(s[-1], rel=2e-3)
        grid = torch.linspace(0, float(arc[b, -1]), 400, dtype=torch.float64)[None]
        ours = P.along(points[b:b + 1], arc[b:b + 1], grid)[0].numpy()
        theirs = np.stack([np.interp(grid[0].numpy(), s, pts[:, 0]), np.interp(grid[0].numpy(), s, pts[:, 1])], 1)
        assert np.abs(ours - theirs).max() < 1e-4, cases[b]          # within 0.1 mm everywhere


def test_spiral_terminates_at_the_domain_corner_and_has_gradients():
    ex = torch.tensor([0.02, 0.005], dtype=torch.float64, requires_grad=True)
    inc = torch.tensor([0.0001, 0.001], dtype=torch.float64, requires_grad=True)   # 100 turns: the worst case
    points, arc = P.archimedean_spiral(ex, ex, inc)
    assert points.shape[1] <= 16384 and torch.isfinite(points).all()
    s, _ = P.trapezoid_progress(arc[:, -1], torch.full((2,), 0.01, dtype=torch.float64),
                                torch.full((2,), 0.1, dtype=torch.float64), 50, 0.1)
    xy = P.along(points, arc, s)
    (xy[..., 0] ** 2).sum().backward()
    assert torch.isfinite(ex.grad).all() and torch.isfinite(inc.grad).all()
    assert (ex.grad.abs() > 0).all() and (inc.grad.abs() > 0).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_spiral_arc_and_along_spiral_are_archimedean_spiral_and_along(dtype):
    """The prior's spiral (spiral_arc + along_spiral: no (B, N, 2) points, a written-out
    backward pass) gives the points of archimedean_spiral + along and their gradients (1e-6)."""
    rng = np.random.default_rng(3)
    B = 12
    ins = [torch.tensor(v, dtype=dtype, requires_grad=True) for v in
           (rng.uniform(0.001, 0.05, B), rng.uniform(0.001, 0.05, B), rng.uniform(0.0001, 0.005, B),
            rng.uniform(0.005, 0.1, B), rng.uniform(0.01, 0.5, B))]
    ex, ey, inc, vel, acc = ins
    weight = torch.randn(B, 200, 2, dtype=dtype)

    def both(points, arc, at):
        s, _ = P.trapezoid_progress(arc[:, -1], vel, acc, 200, 0.1)
        xy = at(points, arc, s)
        return xy, torch.autograd.grad((xy * weight).sum(), ins)

    points, arc = P.archimedean_spiral(ex, ey, inc)
    expected, expected_grads = both(points, arc, P.along)
    u, theta_max, arc2 = P.spiral_arc(ex, ey, inc)
    assert torch.equal(arc2, arc)
    got, grads = both(None, arc2, lambda _, a, s: P.along_spiral(u, theta_max, ex, ey, a, s))
    tol = 1e-6 if dtype == torch.float32 else 1e-12
    assert torch.allclose(got, expected, rtol=tol, atol=tol * 0.05)         # positions of up to 5 cm
    for name, a, b in zip(["extents_x", "extents_y", "path_increment", "vel", "acc"], grads, expected_grads):
        assert torch.allclose(a, b, rtol=tol, atol=tol * float(b.abs().max())), name


def test_spiral_search_prior_is_placed_in_the_start_tcp_frame():
    start = start_state()[None]
    p = {"extents_x": t64(0.012), "extents_y": t64(0.006), "path_increment": t64(0.001), "vel": t64(0.01),
         "acc": t64(0.1), "min_force": t64(3.0), "max_force": t64(25.0), "min_depth": t64(0.002),
         "max_depth": t64(0.01)}
    theta = P.PRIORS["spiral_search_relative"](p, start, 300, 0.1)
    assert theta.shape == (1, 300, 22) and torch.all(theta[..., SUCCESS] == 1)
    rel = theta[0, :, POS] - start[0, POS]
    assert float(rel[:, 2].abs().max()) < 1e-12                          # in the TCP x-y plane = world x-y
    assert float(rel[:, 0].max() - rel[:, 0].min()) == pytest.approx(0.012, abs=1e-3)     # within a winding
    assert float(rel[:, 1].max() - rel[:, 1].min()) == pytest.approx(0.006, abs=1e-3)
    pts, s = spiral_points(0.012, 0.006, 0.001)
    k = 30                                                              # TCP y is world -y for this pose
    prof = trapezoid(s[-1], 0.01, 0.1)
    expect_y = -np.interp(prof.position(k * 0.1), s, pts[:, 1])
    assert float(rel[k, 1]) == pytest.approx(expect_y, abs=1e-5)
    assert float(theta[0, 0, 18]) == pytest.approx(min(3 + 0.25 * 22, 4.5))    # presses with its target force
    assert theta[0, -1, EOS] > 0.99 and theta[0, 0, EOS] < 0.01


def test_linear_and_circular_priors():
    start = torch.tensor([[0.4, 0.0, 0.3, *DOWN]], dtype=torch.float64)
    goal = torch.tensor([[0.5, -0.1, 0.2, 0.0, 1.0, 0.0, 0.0]], dtype=torch.float64)
    poses, eos = P.linear(start, goal, t64(0.1), t64(0.25), 80, 0.05)
    assert torch.allclose(poses[0, -1], goal[0], atol=1e-9) and eos[0, -1] > 0.99
    assert torch.allclose(poses[..., 3:].norm(dim=-1), torch.ones(1, 80, dtype=torch.float64))
    speed = (poses[0, 1:, :3] - poses[0, :-1, :3]).norm(dim=-1) / 0.05
    assert float(speed.max()) <= 0.1 + 1e-9
    center, axis = torch.tensor([[0.4, 0.1, 0.3]], dtype=torch.float64), torch.tensor([[0.0, 0.0, 1.0]],
                                                                                      dtype=torch.float64)
    arc, eos = P.circular(start, center, axis, t64(math.pi / 2), t64(0.05), t64(0.2), 100, 0.05)
    radius = (arc[0, :, :3] - center).norm(dim=-1)
    assert torch.allclose(radius, torch.full_like(radius, 0.1), atol=1e-9)
    assert torch.allclose(arc[0, -1, :3], torch.tensor([0.5, 0.1, 0.3], dtype=torch.float64), atol=1e-9)


def test_joint_space_prior_goes_through_the_fk():
    from nrp.shadow.kinematics import Kinematics

    kin = Kinematics()
    q0 = torch.tensor([[0.0, -1.57, 1.57, -1.57, -1.57, 0.0]], dtype=torch.float64)
    start = start_state(joints=q0[0].tolist())
    start[2:9] = kin.fk_pose7(q0)[0]                          # the mount is the world here
    q1 = (q0 + torch.tensor([[0.3, -0.2, 0.1, 0.0, 0.2, 0.1]], dtype=torch.float64)).requires_grad_(True)
    poses, joints, eos = P.joint_space(start[None], q1, t64(0.25), t64(0.5), 60, 0.1)
    assert torch.allclose(joints[0, -1], q1[0].detach())
    assert torch.allclose(poses[0, 17, :3], kin.fk_pose7(joints[0, 17:18].detach())[0, :3], atol=1e-9)
    assert eos[0, -1] > 0.99 and eos[0, 1] < 0.01
    poses[0, -1, 0].backward()
    assert torch.isfinite(q1.grad).all() and q1.grad.abs().sum() > 0
