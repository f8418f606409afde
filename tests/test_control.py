"""The speed-critical parts of sim.control against their plain definitions, in the MuJoCo physics.

The controller steps the physics in MuJoCo's own loop between events, samples the wrench filter
on its inputs, writes the tared wrench, the world force and the IK step out on preallocated
buffers and Python floats, and checks paths for contacts on whole contact arrays at once. Each
test here runs the fast code next to the straightforward formula it replaces (numpy, one step,
one contact at a time) on real states of the peg cell: pressing on a plate, carrying the peg,
sweeping it through a wall.
"""
from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from nrp.sim import robot as R
from nrp.sim import skills as S
from nrp.sim.cells.peg import SOLID_PLATE, PegCell, above
from nrp.sim.control import FILTER_STEPS, Controller, default_control_steps
from nrp.sim.geometry import matrix_to_pose, rotation_error, rotvec_matrix
from nrp.sim.skills.execute import checkpoint, restore


@pytest.fixture(scope="module")
def cell() -> PegCell:
    return PegCell()


def _pressing(cell: PegCell) -> Controller:
    """The peg pressed onto the solid plate (the contact move's stop: a tared, filtered wrench)."""
    ctl = cell.fresh()
    assert S.move_to_point(ctl, above(SOLID_PLATE, 0.02)).success
    assert S.move_linear_relative_contact(ctl, direction=(0, 0, 1), max_distance=0.05, force_threshold=5.0).success
    return ctl


def _cross(a, b):
    return np.cross(np.asarray(a, float), np.asarray(b, float))


def _reference_tared(ctl: Controller) -> np.ndarray:
    """The tared wrench at the TCP, TCP frame, as the module docs define it, in plain numpy."""
    d = ctl.data
    raw = np.concatenate([d.sensordata[ctl.force_adr:ctl.force_adr + 3], d.sensordata[ctl.torque_adr:ctl.torque_adr + 3]])
    Rs = d.site_xmat[ctl.ft_site].reshape(3, 3)
    f_b = Rs.T @ (ctl._bias_rot @ ctl._bias_force)
    w = raw - np.concatenate([f_b, _cross(ctl._bias_com, f_b) + ctl._bias_torque])
    Rt = d.site_xmat[ctl.tcp_site].reshape(3, 3)
    r = Rs.T @ (d.site_xpos[ctl.tcp_site] - d.site_xpos[ctl.ft_site])
    rel = Rt.T @ Rs
    return np.concatenate([rel @ w[:3], rel @ (w[3:] - _cross(r, w[:3]))])


def test_control_ticks_follow_the_physics_rate():
    assert default_control_steps(1 / 600, 12) == 6           # the scenes: 100 Hz
    assert default_control_steps(0.002, 10) == 2             # the cells: 250 Hz, as before
    assert default_control_steps(0.002, 10, rate=50.0) == 10
    assert default_control_steps(0.01, 2) == FILTER_STEPS    # never shorter than a filter sample


def test_a_tick_that_does_not_divide_the_recording_is_refused(cell):
    with pytest.raises(ValueError, match="control_steps 3 must divide the 10 steps"):
        Controller(cell.cell, control_steps=3)
    with pytest.raises(ValueError, match="filter_steps 4 must divide"):
        Controller(cell.cell, control_steps=2, filter_steps=4)


def test_stepping_in_chunks_is_stepping_one_by_one(cell):
    """mj_step(m, d, k) between events: the same physics, rows and filter as single steps."""
    outcomes = []
    for chunked in (True, False):
        ctl = _pressing(cell)
        ctl.begin_record()
        ctl.set_arm_target(ctl.q_cmd + 0.002, np.full(6, 0.01))
        if chunked:
            ctl.step(97)
        else:
            for _ in range(97):
                ctl.step(1)
        rows = ctl.end_record(True)
        outcomes.append((ctl.data.qpos.copy(), ctl.data.qvel.copy(), rows, ctl.wrench(), ctl.steps))
    (q1, v1, rows1, w1, n1), (q2, v2, rows2, w2, n2) = outcomes
    assert n1 == n2 and np.array_equal(q1, q2) and np.array_equal(v1, v2)
    assert rows1.shape == rows2.shape and len(rows1) > 5 and np.array_equal(rows1, rows2)
    assert np.array_equal(w1, w2)


def test_the_tared_wrench_and_world_force_are_their_definitions(cell):
    ctl = _pressing(cell)
    for _ in range(20):
        ctl.step(ctl.control_steps)
        ref = _reference_tared(ctl)
        assert ref[2] > 1.0                                  # pressing: the tool pushes along +z
        np.testing.assert_allclose(ctl.wrench(filtered=False), ref, rtol=0, atol=1e-12 * (1 + np.abs(ref).max()))
        Rt = ctl.data.site_xmat[ctl.tcp_site].reshape(3, 3)
        np.testing.assert_allclose(ctl.world_force(filtered=False), Rt @ ref[:3], rtol=0, atol=1e-12 * 10)
        np.testing.assert_allclose(ctl.world_force(), Rt @ ctl.wrench()[:3], rtol=0, atol=1e-12 * 10)
    row = ctl._row()
    np.testing.assert_allclose(row[16:22], _reference_tared(ctl), rtol=0, atol=1e-11)
    np.testing.assert_array_equal(row[2:9], matrix_to_pose(ctl.tcp_matrix()))
    np.testing.assert_array_equal(row[9:15], ctl.q())


def test_the_filtered_wrench_is_the_low_pass_of_the_tared_wrench(cell):
    """Filtering the inputs (force, torque, sensor rotation) is filtering the wrench, while the
    arm moves and turns in contact."""
    ctl = _pressing(cell)
    ctl.tare()                                               # in contact: keeps the tare, the filter runs on
    y = ctl.wrench().copy()
    alpha = ctl.filter_alpha
    T = ctl.fk(ctl.q_cmd)
    for i in range(150):
        T_i = T.copy()                                      # slide, press deeper and turn about the tool axis
        T_i[:3, 3] += 0.00002 * i * T[:3, 0] + 0.000005 * i * T[:3, 2]
        T_i[:3, :3] = rotvec_matrix(0.002 * i * T[:3, 2]) @ T[:3, :3]
        q, _, _ = ctl.ik_step(T_i, ctl.q_cmd)
        ctl.set_arm_target(q + 0.0001 * math.sin(i / 7.0))  # and wobble the joints a little
        for _ in range(ctl.control_steps // ctl.filter_steps):
            ctl.step(ctl.filter_steps)
            y += alpha * (_reference_tared(ctl) - y)
    assert abs(y[2]) > 1.0
    np.testing.assert_allclose(ctl.wrench(), y, rtol=0, atol=1e-9 * (1 + np.abs(y).max()))


def test_the_filter_rests_after_a_skill_without_forces_and_restarts_from_the_reading(cell):
    ctl = _pressing(cell)
    assert ctl._filter_live
    before = ctl._filter_in.copy()
    ctl.begin_record()                                       # a skill that reads no force ...
    ctl.step(4 * ctl.control_steps)
    assert ctl._filter_live and not np.array_equal(ctl._filter_in, before)   # ... runs the filter on
    ctl.end_record(True)
    assert not ctl._filter_live                              # and lets it rest after it
    rested = ctl._filter_in.copy()
    ctl.step(3 * ctl.control_steps)
    assert np.array_equal(ctl._filter_in, rested)
    np.testing.assert_array_equal(ctl.wrench(), ctl.wrench(filtered=False))    # restarted from the reading
    assert ctl._filter_live


def _reference_ik_step(ctl: Controller, T_target, q, damping: float, max_step: float):
    q = np.asarray(q, float).copy()
    ctl._scratch_arm(q, jacobian=True)
    s, sid = ctl.scratch, ctl.tcp_site
    jp, jr = np.zeros((3, ctl.model.nv)), np.zeros((3, ctl.model.nv))
    mujoco.mj_jacSite(ctl.model, s, jp, jr, sid)
    J = np.vstack([jp[:, ctl.arm_dof], jr[:, ctl.arm_dof]])
    e = np.concatenate([T_target[:3, 3] - s.site_xpos[sid],
                        rotation_error(T_target[:3, :3], s.site_xmat[sid].reshape(3, 3))])
    dq = J.T @ np.linalg.solve(J @ J.T + damping ** 2 * np.eye(6), e)
    big = float(np.max(np.abs(dq)))
    if big > max_step:
        dq *= max_step / big
    return np.clip(q + dq, ctl.q_lower, ctl.q_upper), float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))


def test_the_ik_step_is_damped_least_squares(cell):
    ctl = cell.fresh()
    rng = np.random.default_rng(3)
    T0 = ctl.fk(ctl.q_cmd)
    for _ in range(30):
        T = T0.copy()
        T[:3, 3] += rng.normal(scale=0.05, size=3)
        T[:3, :3] = R.pose_to_matrix([0, 0, 0, *(rng.normal(scale=0.2, size=3)), 1.0])[:3, :3] @ T0[:3, :3]
        q = ctl.q_cmd + rng.normal(scale=0.1, size=6)
        for damping, max_step in ((1e-3, 0.2), (1e-4, 0.02)):
            got = ctl.ik_step(T, q, damping=damping, max_step=max_step)
            want = _reference_ik_step(ctl, T, q, damping, max_step)
            np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-12)
            assert got[1] == pytest.approx(want[1], abs=1e-15) and got[2] == pytest.approx(want[2], abs=1e-15)


def _reference_path_contacts(ctl: Controller, path, tolerance: float):
    """path_contacts with first_only=False, contact by contact (the rule of its docs)."""
    m, s, d = ctl.model, ctl.scratch, ctl.data
    s.qpos[:] = d.qpos
    s.qvel[:] = 0
    held = ctl.held
    jnt = m.body_jntadr[held]
    adr = m.jnt_qposadr[jnt]
    rel = np.linalg.inv(ctl.tcp_matrix()) @ np.block([[d.xmat[held].reshape(3, 3), d.xpos[held][:, None]],
                                                      [np.zeros((1, 3)), np.ones((1, 1))]])
    found, start = [], {}
    for i, q in enumerate(path):
        s.qpos[ctl.arm_qpos] = q
        mujoco.mj_kinematics(m, s)
        T = R.site_pose(m, s, R.TCP_SITE) @ rel
        s.qpos[adr:adr + 3] = T[:3, 3]
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).reshape(9))
        s.qpos[adr + 3:adr + 7] = quat
        mujoco.mj_kinematics(m, s)
        mujoco.mj_collision(m, s)
        for c in s.contact[:s.ncon]:
            b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
            r1, r2 = b1 in ctl.robot_bodies or b1 == held, b2 in ctl.robot_bodies or b2 == held
            if not r1 and not r2:
                continue
            if r1 and r2 and (held in (b1, b2) or (b1 in ctl.tool_bodies and b2 in ctl.tool_bodies)):
                continue
            key = (min(c.geom1, c.geom2), max(c.geom1, c.geom2))
            if i == 0:
                start[key] = min(start.get(key, 0.0), float(c.dist))
                continue
            if c.dist < (start[key] - 0.002 if key in start else -tolerance):
                found.append((int(c.geom1), int(c.geom2), float(c.dist), i))
    return found


def test_path_contacts_are_the_contact_by_contact_rule(cell):
    """The peg (held) pressed on the plate and swept down through it and across: the contacts
    already there at the start are tolerated up to 2 mm deeper, new ones are not."""
    ctl = _pressing(cell)
    assert ctl.held is not None
    T = ctl.fk(ctl.q_cmd)
    waypoints = [ctl.q_cmd.copy()]
    for dx, dz in ((0.0, 0.001), (0.03, 0.015), (0.2, 0.015)):   # 1 mm deeper (tolerated), then through
        goal = T.copy()
        goal[:3, 3] += dx * T[:3, 0] + dz * T[:3, 2]
        waypoints.append(ctl.solve_ik(goal, waypoints[-1])[0])
    path = np.concatenate([ctl.interpolate(a, b) for a, b in zip(waypoints[:-1], waypoints[1:])])
    got = [(c.geom1, c.geom2, c.dist, c.index) for c in ctl.path_contacts(path, first_only=False)]
    want = [(ctl._contact(g1, g2, dist).geom1, ctl._contact(g1, g2, dist).geom2, dist, i)
            for g1, g2, dist, i in _reference_path_contacts(ctl, path, 5e-4)]
    assert got == want
    assert len(want) > 3 and want[0][3] > 1                  # it collides, later than the tolerated start
    first = ctl.path_contacts(path)
    assert [(c.geom1, c.geom2, c.dist, c.index) for c in first] == [w for w in want if w[3] == want[0][3]]


def test_a_checkpoint_restores_the_controller_with_its_filter(cell):
    """After restore, the same skill gives the same trajectory to the bit (the filter's state,
    its resting flag and the tare are the controller's state)."""
    ctl = _pressing(cell)
    cp = checkpoint(ctl)
    runs = []
    for _ in range(2):
        restore(ctl, cp)
        r = S.insert(ctl, axis=(0, 0, -1), distance=0.01, max_force=20, vel=0.01, acc=0.1)
        runs.append((r.success, r.reason, r.trajectory, ctl.wrench()))
    assert runs[0][:2] == runs[1][:2] and runs[0][0]
    assert np.array_equal(runs[0][2], runs[1][2]) and np.array_equal(runs[0][3], runs[1][3])
