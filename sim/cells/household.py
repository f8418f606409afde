"""The household pick-and-place cell of the seed's experiment 3.3.2.1, built in code.

A UR5e + 2F-85 stands on a table; a cup stands on the table to its right (-y); a cupboard
with two compartments (three boards, two side walls, a back wall, a 3 cm rail along the front
edge of each compartment's floor) stands on the table to its left (+y), its opening facing
the robot. The transfer motion takes the grasped, lifted cup to
a pre-place pose inside a compartment (the cup 4 cm above the board, upright)::

    from nrp.sim.household import household_cell, TARGETS
    cell = household_cell()                     # .model, .data (keyframe home), .spec
    cell.targets                                # (4, 7) world TCP pre-place poses
    cell.pick(ctl)                              # open, approach, grasp and lift the cup

Frames: world = the robot mount frame (on the table top, z = 0); TCP poses hold the cup from
the side: TCP z (approach) along world +y, TCP x (closing) along world x, so the cup stays
upright with its centre at the TCP.

:func:`demonstrations` generates the 10 "human" demonstrations programmatically: paths of the
cup's grasp point
from pick-up spots on the table (around the fixed cup position) to a point inside one of the
compartments (drawn around the four targets), lifting the cup, carrying it in front of the
cupboard and sliding it in through the opening, with 8 mm segmentation noise, irregular
sampling and 60-140 samples each (the seed's came from colour segmentation of RGB-D video).
"""
from __future__ import annotations

from types import SimpleNamespace

import mujoco
import numpy as np

from nrp.sim import robot as R
from nrp.sim import skills as S
from nrp.sim.geometry import cylinder_spheres, matrix_to_pose

__all__ = ["CUP_HALF_HEIGHT", "CUP_RADIUS", "CUP_START", "TARGETS", "cup_spheres", "demonstrations", "household_cell", "resample",
           "tcp_pose"]

TABLE_HALF = (0.55, 0.75, 0.02)            # table top, its surface at z = 0
TABLE_CENTRE = (0.25, 0.05, -0.02)
CUP_RADIUS, CUP_HALF_HEIGHT = 0.035, 0.05
CUP_START = (0.40, -0.25)                  # the cup on the table (x, y)
LIFT = 0.15                                # TCP height of the lifted cup
GRASP_HEIGHT = 0.075                       # TCP height at the grasp (the cup's centre 2.5 cm below)
CUP_BELOW_TCP = GRASP_HEIGHT - CUP_HALF_HEIGHT

# the cupboard: opening at y = SHELF_FRONT facing -y, x from SHELF_X[0] to SHELF_X[1]
SHELF_X = (0.12, 0.68)
SHELF_FRONT, SHELF_BACK = 0.42, 0.74
BOARDS = (0.22, 0.50, 0.78)                # board top heights: two compartments of 0.28 m
BOARD_T = 0.02                             # board / wall thickness
RAIL = 0.03                                # height of the rail along each board's front edge
GAP = 0.04                                 # cup bottom above the board at the pre-place pose
DEPTH = 0.14                               # how far the TCP goes in past the opening


def _tcp_rotation() -> np.ndarray:
    """Columns: TCP x = world x, TCP y = world -z, TCP z = world +y."""
    return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def tcp_pose(x: float, y: float, z: float) -> np.ndarray:
    """(7,) world TCP pose holding the upright cup centred at (x, y, z) from the -y side."""
    T = np.eye(4)
    T[:3, :3] = _tcp_rotation()
    T[:3, 3] = (x, y, z)
    return matrix_to_pose(T)


def _targets() -> np.ndarray:
    y = SHELF_FRONT + DEPTH
    out = []
    for board in BOARDS[:2]:
        z = board + GAP + CUP_HALF_HEIGHT + CUP_BELOW_TCP
        for x in (0.30, 0.50):
            out.append(tcp_pose(x, y, z))
    return np.array(out)


#: (4, 7) the pre-place TCP poses: two compartments x two positions.
TARGETS = _targets()


def cup_spheres() -> np.ndarray:
    """(K, 4) spheres ``[x, y, z, r]`` in the TCP frame covering the grasped cup (its axis along
    TCP y = world -z, its centre ``CUP_BELOW_TCP`` below the TCP), for the planner's ``attached``."""

    T = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, CUP_BELOW_TCP], [0, -1.0, 0, 0], [0, 0, 0, 1.0]])
    return cylinder_spheres(CUP_RADIUS, CUP_HALF_HEIGHT, T)


def _box(body, name: str, centre, half, rgba=(0.7, 0.55, 0.35, 1.0)) -> None:
    body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(centre), size=list(half), rgba=list(rgba))


def household_cell() -> SimpleNamespace:
    """The cell (module docs): ``model``, ``data`` (at keyframe ``home``), ``targets`` (4, 7),
    ``cup_start`` (7,) the lifted-cup TCP pose, ``pick(ctl)`` the pick-up skills."""
    spec = mujoco.MjSpec()
    spec.modelname = "household_cell"
    R.set_recommended_options(spec)
    wb = spec.worldbody
    wb.add_light(pos=[0, 0, 3], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1], pos=[0, 0, -0.75])
    _box(wb, "table", TABLE_CENTRE, TABLE_HALF, (0.8, 0.8, 0.8, 1))
    shelf = wb.add_body(name="cupboard")
    cx, hx = (SHELF_X[0] + SHELF_X[1]) / 2, (SHELF_X[1] - SHELF_X[0]) / 2
    cy, hy = (SHELF_FRONT + SHELF_BACK) / 2, (SHELF_BACK - SHELF_FRONT) / 2
    for i, top in enumerate(BOARDS):
        _box(shelf, f"board_{i}", (cx, cy, top - BOARD_T / 2), (hx, hy, BOARD_T / 2))
        if i < len(BOARDS) - 1:        # a rail along the front edge keeps things from sliding out
            _box(shelf, f"rail_{i}", (cx, SHELF_FRONT + BOARD_T / 2, top + RAIL / 2), (hx, BOARD_T / 2, RAIL / 2))
    height = BOARDS[-1]
    for i, x in enumerate(SHELF_X):
        _box(shelf, f"side_{i}", (x + (BOARD_T / 2 if i else -BOARD_T / 2), cy, height / 2), (BOARD_T / 2, hy, height / 2))
    _box(shelf, "back", (cx, SHELF_BACK + BOARD_T / 2, height / 2), (hx + BOARD_T, BOARD_T / 2, height / 2))
    cup = wb.add_body(name="cup", pos=[CUP_START[0], CUP_START[1], CUP_HALF_HEIGHT + 1e-4])
    cup.add_freejoint(name="cup_free")
    cup.add_geom(name="cup_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[CUP_RADIUS, CUP_HALF_HEIGHT], mass=0.15,
                 rgba=[0.8, 0.1, 0.1, 1], friction=[1.0, 0.01, 0.001], condim=4)
    R.attach_robot(spec)
    model = spec.compile()
    data = R.home_data(model)
    cell = SimpleNamespace(model=model, data=data, spec=spec, targets=TARGETS.copy(),
                           cup_start=tcp_pose(CUP_START[0], CUP_START[1], LIFT))

    def pick(ctl) -> list:
        """Open, approach from -y, move in, grasp and lift the cup (sim.skills results)."""

        x, y = CUP_START
        z = GRASP_HEIGHT
        return [S.open_gripper(ctl),
                S.move_to_point(ctl, tcp_pose(x, y - 0.12, z + 0.05)),
                S.move_linear(ctl, tcp_pose(x, y - 0.12, z), vel=0.1, acc=0.25),
                S.move_linear(ctl, tcp_pose(x, y, z), vel=0.05, acc=0.2),
                S.grasp(ctl, width=2 * CUP_RADIUS, force=30),
                S.move_linear(ctl, tcp_pose(x, y, LIFT), vel=0.1, acc=0.25)]

    cell.pick = pick
    return cell


def demonstrations(n: int = 10, seed: int = 0) -> list[np.ndarray]:
    """``n`` demonstrated paths of the cup's grasp point (= the TCP), each (K, 3) world positions
    (module docs)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        pick = np.array([CUP_START[0] + rng.uniform(-0.08, 0.08), CUP_START[1] + rng.uniform(-0.06, 0.06),
                         GRASP_HEIGHT])
        target = TARGETS[k % len(TARGETS), :3] + rng.uniform(-0.03, 0.03, 3) * (1, 1, 0.3)
        front = np.array([target[0] + rng.uniform(-0.05, 0.05), SHELF_FRONT - 0.12, target[2] + rng.uniform(0.0, 0.04)])
        lifted = pick + (0, 0, rng.uniform(0.12, 0.2))
        keys = np.array([pick, lifted, (lifted + front) / 2 + (0, 0, rng.uniform(0.0, 0.08)), front, target])
        # smooth through the key points by arc length, irregular sampling, segmentation noise
        seg = np.linalg.norm(np.diff(keys, axis=0), axis=1)
        s = np.concatenate([[0], np.cumsum(seg)]) / seg.sum()
        count = int(rng.integers(60, 141))
        u = np.sort(np.concatenate([[0, 1], rng.uniform(0, 1, count - 2)]))
        path = np.stack([np.interp(u, s, keys[:, i]) for i in range(3)], axis=1)
        kernel = np.exp(-0.5 * (np.arange(-6, 7) / 3.0) ** 2)
        kernel /= kernel.sum()
        padded = np.concatenate([np.repeat(path[:1], 6, 0), path, np.repeat(path[-1:], 6, 0)])
        path = np.stack([np.convolve(padded[:, i], kernel, "valid") for i in range(3)], axis=1)
        out.append(path + rng.normal(0, 0.008, path.shape))
    return out


def resample(path: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) a demonstration (K, 3) resampled at n points equally spaced in its sample index
    (the demonstration's own timing: the seed keeps the human's velocity profile)."""
    k = np.linspace(0, len(path) - 1, n)
    return np.stack([np.interp(k, np.arange(len(path)), path[:, i]) for i in range(path.shape[1])], axis=1)

