"""The skills of sim.skills in the MuJoCo physics, on a small test cell built with our robot.

The cell (:func:`nrp.sim.cells.peg_cell`): the UR5e + 2F-85 at the world origin, a 16 mm square peg
standing on a stand in front of it, a plate with a 20 mm square hole, a solid plate, and two
tall walls across the arcs the arm sweeps to reach the side at -90 deg. The module fixture
picks the peg up once; each test starts from that snapshot with the peg in the gripper.
"""
from __future__ import annotations

import inspect

import numpy as np
import pytest

from nrp.formats.program import Skill
from nrp.formats.skill_types import SKILL_TYPES
from nrp.formats.trajectories import COLUMNS, load_trajectories, save_trajectories
from nrp.sim import robot as R
from nrp.sim import skills as S
from nrp.sim.cells.peg import (HOLE_HALF, HOLE_PLATE, PEG_HALF, PLATE_TOP, SOLID_PLATE, STAND_TOP, PegCell, above, down,
                               peg_cell)
from nrp.sim.control import Controller, trapezoid
from nrp.sim.skills.cartesian import spiral_points


@pytest.fixture(scope="module")
def cell() -> PegCell:
    """The cell with the peg picked up: ``cell.fresh()`` gives a controller on that state."""
    return PegCell()


def _peg(c) -> np.ndarray:
    return c.data.body("peg").xpos.copy()


# --------------------------------------------------------------------------- the registry


def test_every_skill_type_has_a_simulation_with_its_parameters():
    assert set(S.SKILLS) == set(SKILL_TYPES)
    for name, spec in SKILL_TYPES.items():
        assert S.skill_parameters(name) == tuple(spec.params), name
        sig = inspect.signature(S.SKILLS[name])
        for param, pspec in spec.params.items():       # the defaults agree with the registry
            default = sig.parameters[param].default
            if pspec.optional:                          # optional: absent unless given
                assert default is None, (name, param)
            elif pspec.default is None:                 # required
                assert default is inspect.Parameter.empty, (name, param)
            else:
                assert default == pytest.approx(pspec.default), (name, param)


def test_trapezoid_and_spiral():
    p = trapezoid(0.1, vel=0.05, acc=0.1)
    assert p.duration == pytest.approx(2.5) and p.position(p.duration) == pytest.approx(0.1)
    assert max(p.velocity(t) for t in np.linspace(0, p.duration, 200)) <= 0.05 + 1e-12
    tri = trapezoid(0.001, vel=0.05, acc=0.1)
    assert tri.vel < 0.05 and tri.position(tri.duration / 2) == pytest.approx(0.0005)
    pts, s = spiral_points(0.012, 0.008, 0.002)
    assert np.abs(pts[:, 0]).max() == pytest.approx(0.006, abs=2e-4)
    assert 0.9 * 0.004 < np.abs(pts[:, 1]).max() <= 0.004      # the last winding ends on the x axis
    radius = np.hypot(pts[:, 0] / 0.006, pts[:, 1] / 0.004)
    assert np.all(np.diff(radius) > -1e-9) and np.all(np.diff(s) > 0)     # outwards, by arc length


# --------------------------------------------------------------------------- gripper


def test_grasp_holds_the_peg_while_the_arm_moves_and_release_drops_it(cell):
    assert all(r.success for r in cell.pick), [r.reason for r in cell.pick]
    grasp = cell.pick[3]
    assert "holding peg" in grasp.reason and 0.014 < grasp.info["opening"] < 0.016
    ctl = cell.fresh()
    assert ctl.held == cell.model.body("peg").id
    lifted = _peg(cell)
    assert lifted[2] > STAND_TOP + PEG_HALF[2] + 0.045            # it came up with the lift
    moved = S.move_to_point(ctl, above(SOLID_PLATE, 0.10), vel=0.3, acc=0.6)
    assert moved.success, moved.reason
    drift = np.linalg.inv(ctl.tcp_matrix()) @ cell.body_matrix("peg")
    assert np.linalg.norm(drift[:3, 3] - cell.peg_in_hand[:3, 3]) < 0.002   # no slip in the grip
    before = _peg(cell)
    let_go = S.release(ctl)
    assert let_go.success and ctl.held is None
    ctl.hold(0.6)
    after = _peg(cell)
    assert before[2] - after[2] > 0.05                             # it fell onto the plate
    assert ctl.between_pads() is None


def test_grasp_fails_on_nothing_and_close_open_reach_their_widths():
    c = peg_cell()
    ctl = Controller(c)
    miss = S.grasp(ctl, width=0.02, force=20)
    assert not miss.success and "closed fully" in miss.reason and ctl.held is None
    assert S.open_gripper(ctl, width=0.06).success and abs(ctl.gripper_opening() - 0.06) < 0.002
    close = S.close_gripper(ctl, width=0.03, force=30)
    assert close.success and abs(close.info["opening"] - 0.03) < 0.002
    assert S.open_gripper(ctl).success and ctl.gripper_opening() > 0.083


# --------------------------------------------------------------------------- force skills


def test_contact_move_stops_at_the_force_threshold(cell):
    ctl = cell.fresh()
    assert S.move_to_point(ctl, above(SOLID_PLATE, 0.02)).success
    r = S.move_linear_relative_contact(ctl, direction=(0, 0, 1), max_distance=0.05, force_threshold=8.0,
                                       vel=0.01, acc=0.1)
    assert r.success, r.reason
    assert abs(r.info["force"] - 8.0) < 2.0                 # measured at the stop
    assert r.info["distance"] == pytest.approx(0.02, abs=0.003)
    assert abs(r.trajectory[-1, COLUMNS.index("fz")] - 8.0) < 3.0      # and still pressing at the end
    peg_bottom = _peg(cell)[2] - PEG_HALF[2]
    assert peg_bottom == pytest.approx(PLATE_TOP, abs=0.002)


def test_contact_move_fails_without_contact(cell):
    ctl = cell.fresh()
    assert S.move_to_point(ctl, above(SOLID_PLATE, 0.04)).success
    r = S.move_linear_relative_contact(ctl, direction=(0, 0, 1), max_distance=0.02, force_threshold=5.0)
    assert not r.success and "no contact within 20 mm" in r.reason
    assert r.info["distance"] == pytest.approx(0.02, abs=0.002)


def _press_on(ctl, plate_xy, offset=(0.0, 0.0), threshold=5.0):
    """Move the peg above a plate (offset in world x, y) and bring it into contact."""
    goal = above(plate_xy, 0.02)
    goal[:2] += offset
    assert S.move_to_point(ctl, goal).success
    contact = S.move_linear_relative_contact(ctl, direction=(0, 0, 1), max_distance=0.05,
                                             force_threshold=threshold, vel=0.01, acc=0.1)
    assert contact.success, contact.reason
    return contact


SEARCH = dict(min_force=3.0, max_force=25.0, min_depth=0.002, max_depth=0.03, extents_x=0.012, extents_y=0.012,
              path_increment=0.0015, vel=0.01, acc=0.1)


def test_spiral_search_finds_the_hole_and_insert_goes_in(cell):
    ctl = cell.fresh()
    _press_on(ctl, HOLE_PLATE, offset=(0.003, -0.0025))     # the peg 3.9 mm off, the clearance is 2 mm
    r = S.spiral_search_relative(ctl, **SEARCH)
    assert r.success, r.reason
    assert SEARCH["min_depth"] < r.info["depth"] < SEARCH["max_depth"]
    peg = _peg(cell)
    assert np.hypot(peg[0] - HOLE_PLATE[0], peg[1] - HOLE_PLATE[1]) < HOLE_HALF - PEG_HALF[0] + 0.0005
    push = S.insert(ctl, axis=(0, 0, 1), distance=0.01, max_force=20, vel=0.01, acc=0.1)
    assert push.success, push.reason
    assert _peg(cell)[2] - PEG_HALF[2] < PLATE_TOP - 0.01    # its bottom is 1 cm down the hole


def test_spiral_search_fails_where_there_is_no_hole(cell):
    ctl = cell.fresh()
    _press_on(ctl, SOLID_PLATE)
    r = S.spiral_search_relative(ctl, **SEARCH)
    assert not r.success and "spiral finished" in r.reason
    assert r.info["peak_force"] < SEARCH["max_force"] and abs(r.info["depth"]) < SEARCH["min_depth"]
    lateral = r.trajectory[:, COLUMNS.index("x")], r.trajectory[:, COLUMNS.index("y")]
    assert np.ptp(lateral[0]) == pytest.approx(0.012, abs=0.0025)    # it covered the extents
    assert np.ptp(lateral[1]) == pytest.approx(0.012, abs=0.0025)
    blocked = S.insert(ctl, axis=(0, 0, 1), distance=0.01, max_force=15)
    assert not blocked.success and "exceeds max_force" in blocked.reason


def test_spiral_search_fails_above_max_force(cell):
    ctl = cell.fresh()
    _press_on(ctl, SOLID_PLATE, threshold=10.0)
    r = S.spiral_search_relative(ctl, **{**SEARCH, "max_force": 6.0})
    assert not r.success and "exceeds max_force" in r.reason and r.duration < 0.5


# --------------------------------------------------------------------------- motion


def test_move_to_point_refuses_colliding_paths_and_unreachable_goals():
    c = peg_cell()
    ctl = Controller(c)
    behind_walls = S.move_to_point(ctl, down(0.0, -0.45, 0.25))      # every way there sweeps through a wall
    assert not behind_walls.success and "every path collides" in behind_walls.reason
    assert "wall" in behind_walls.reason
    into_plate = S.move_to_point(ctl, down(*SOLID_PLATE, PLATE_TOP - 0.005))
    assert not into_plate.success and "every path collides" in into_plate.reason
    far = S.move_to_point(ctl, down(1.5, 0.0, 0.3))
    assert not far.success and "unreachable" in far.reason
    assert np.allclose(ctl.q(), R.HOME_Q, atol=1e-3)                 # it did not move
    fine = S.move_to_point(ctl, down(0.45, -0.2, 0.25), vel=0.25, acc=0.5)
    assert fine.success and fine.info["pos_error"] < 0.002
    tcp = fine.trajectory[:, 2:5]
    speed = np.linalg.norm(np.diff(tcp, axis=0), axis=1) * 50
    assert speed.max() < 0.25 * 1.15                                 # the TCP speed limit, 50 Hz samples


def test_move_linear_follows_the_line_and_refuses_an_unreachable_one():
    c = peg_cell()
    ctl = Controller(c)
    start = ctl.tcp_pose()
    goal = start.copy()
    goal[:3] += (0.05, -0.15, -0.1)
    r = S.move_linear(ctl, goal, vel=0.1, acc=0.25)
    assert r.success, r.reason
    p = r.trajectory[:, 2:5]
    u = (goal[:3] - start[:3]) / np.linalg.norm(goal[:3] - start[:3])
    off_line = np.linalg.norm((p - start[:3]) - np.outer((p - start[:3]) @ u, u), axis=1)
    assert off_line.max() < 0.002
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) * 50
    assert speed.max() == pytest.approx(0.1, abs=0.015)
    far = goal.copy()
    far[0] += 1.0
    bad = S.move_linear(ctl, far)
    assert not bad.success and "unreachable" in bad.reason


def test_move_to_region_picks_a_free_pose_in_the_box(cell):
    ctl = cell.fresh()
    centre = down(0.45, 0.05, 0.25)
    r = S.move_to_region(ctl, centre, extents=(0.1, 0.1, 0.05), vel=0.25, acc=0.5, attempts=20)
    assert r.success, r.reason
    tcp = ctl.tcp_pose()
    assert np.all(np.abs(tcp[:3] - centre[:3]) <= np.array([0.05, 0.05, 0.025]) + 0.002)
    nowhere = S.move_to_region(ctl, down(2.0, 0.0, 0.3), extents=(0.1, 0.1, 0.1), attempts=10)
    assert not nowhere.success and "0 reachable" in nowhere.reason


# --------------------------------------------------------------------------- recording


def test_trajectories_have_the_seed_layout_and_round_trip(cell, tmp_path):
    ctl = cell.fresh()
    results = [S.execute_skill(ctl, Skill("move_to_point", "approach", {"goal": tuple(above(HOLE_PLATE, 0.02))})),
               S.execute_skill(ctl, Skill("move_linear_relative_contact", "touch",
                                          {"direction": (0, 0, 1), "max_distance": 0.005}))]
    assert results[0].success and not results[1].success
    for r in results:
        t = r.trajectory
        assert t.shape[1] == len(COLUMNS) == 22
        assert t[-1, 0] == 1.0 and not t[:-1, 0].any()                # EOS on the last row only
        assert np.all(t[:, 1] == float(r.success))                     # the success token on every row
        assert len(t) == pytest.approx(r.duration * 50 + 1, abs=1)     # 50 Hz, both ends included
        assert np.allclose(np.linalg.norm(t[:, 5:9], axis=1), 1.0)
    assert results[0].name == "approach" and results[0].skill == "move_to_point"
    assert np.allclose(results[1].trajectory[0, 2:9], results[0].trajectory[-1, 2:9], atol=1e-3)
    path = save_trajectories(tmp_path / "run.npz", results, meta={"program": "test"})
    back = load_trajectories(path)
    assert len(back) == 2 and back.columns == COLUMNS and back.meta == {"program": "test"}
    assert back.skill_types == ["move_to_point", "move_linear_relative_contact"]
    assert back.params[1]["max_distance"] == 0.005 and back.params[0]["goal"][3:] == [1.0, 0.0, 0.0, 0.0]
    assert list(back.success) == [True, False] and back.rate == 50.0
    for i, r in enumerate(results):
        assert np.array_equal(back.trajectory(i), r.trajectory)
    padded = back.trajectories[int(np.argmin(back.lengths))]
    short = int(back.lengths.min())
    assert np.all(padded[short - 1:, 0] == 1.0) and np.allclose(padded[short:, 2:], padded[short - 1, 2:])
