"""Small MuJoCo work cells for skill tests and the shadow-program experiments.

:func:`peg_cell` builds the peg-in-hole cell: the UR5e + 2F-85 at the world origin, a 16 mm
square peg standing on a stand in front of it, a plate with a 20 mm square hole (2 mm
clearance around the peg on each side), a solid plate, and two tall walls across the arcs the
arm sweeps to reach the side at -90 deg. :class:`PegCell` picks the peg up once and hands out
controllers on snapshots, with the hole plate moved by a per-execution offset (the world
perturbation of the spiral-search experiment, seed 3.1.3.2)::

    from nrp.sim.cells import PegCell
    cell = PegCell()                         # builds the cell, picks the peg (about 2 s)
    ctl = cell.fresh()                       # a Controller, the peg in the gripper, lifted
    ctl = cell.at_hole(offset=(0.003, -0.001))   # the peg 5 mm above the hole, the hole moved 3, -1 mm
    cell.hole_offset                         # (2,) the offset in effect (world x, y, metres)
"""
from __future__ import annotations

import copy
import math
from types import SimpleNamespace
from typing import Sequence

import mujoco
import numpy as np

from nrp.sim import robot as R
from nrp.sim import skills as S
from nrp.sim.control import Controller

__all__ = ["GRASP_BELOW_TOP", "HOLE_HALF", "HOLE_PLATE", "HOLE_PLATE_GEOMS", "PEG_HALF", "PLATE_TOP", "PegCell",
           "SOLID_PLATE", "STAND", "STAND_TOP", "TCP_ABOVE_PEG_BOTTOM", "above", "down", "peg_cell",
           "set_hole_offset"]

PEG_HALF = (0.008, 0.008, 0.025)
STAND = (0.45, 0.0)
STAND_TOP = 0.10
HOLE_PLATE = (0.45, -0.20)
SOLID_PLATE = (0.45, 0.20)
PLATE_TOP = 0.08
HOLE_HALF = 0.010             # 20 mm hole, 2 mm clearance around the peg
GRASP_BELOW_TOP = 0.015       # the TCP 15 mm below the peg's top
TCP_ABOVE_PEG_BOTTOM = 2 * PEG_HALF[2] - GRASP_BELOW_TOP
#: The four boxes that make up the plate with the hole.
HOLE_PLATE_GEOMS = ("hole_plate_px", "hole_plate_nx", "hole_plate_py", "hole_plate_ny")


def peg_cell() -> SimpleNamespace:
    """The cell (module docs) as an object with ``model``, ``data`` and ``hole_nominal``
    ((4, 3) the hole-plate geoms' positions without offset)."""
    spec = mujoco.MjSpec()
    spec.modelname = "peg_cell"
    R.set_recommended_options(spec)
    wb = spec.worldbody
    box = mujoco.mjtGeom.mjGEOM_BOX
    contact = dict(solref=[0.004, 1.0], solimp=[0.95, 0.99, 0.001, 0.5, 2.0], friction=[0.8, 0.005, 0.0001])
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1], **contact)
    wb.add_geom(name="stand", type=box, size=[0.03, 0.03, STAND_TOP / 2], pos=[*STAND, STAND_TOP / 2], **contact)
    t, w, h = 0.01, 0.06, HOLE_HALF
    cx, cy = HOLE_PLATE
    z = PLATE_TOP - t
    side = (w - h) / 2
    for name, pos, size in [("hole_plate_px", (cx + h + side, cy, z), (side, w, t)),
                            ("hole_plate_nx", (cx - h - side, cy, z), (side, w, t)),
                            ("hole_plate_py", (cx, cy + h + side, z), (h, side, t)),
                            ("hole_plate_ny", (cx, cy - h - side, z), (h, side, t))]:
        wb.add_geom(name=name, type=box, size=list(size), pos=list(pos), **contact)
    wb.add_geom(name="solid_plate", type=box, size=[w, w, t], pos=[*SOLID_PLATE, z], **contact)
    for k, deg in enumerate((-60, 70)):
        a = math.radians(deg)
        wb.add_geom(name=f"wall_{k}", type=box, size=[0.3, 0.01, 0.5], pos=[0.5 * math.cos(a), 0.5 * math.sin(a), 0.5],
                    quat=[math.cos(a / 2), 0, 0, math.sin(a / 2)], **contact)
    peg = wb.add_body(name="peg", pos=[*STAND, STAND_TOP + PEG_HALF[2]])
    peg.add_freejoint(name="peg_free")
    peg.add_geom(name="peg_geom", type=box, size=list(PEG_HALF), mass=0.05, **contact)
    R.attach_robot(spec)
    model = spec.compile()
    data = R.home_data(model)
    nominal = np.array([model.geom(name).pos.copy() for name in HOLE_PLATE_GEOMS])
    return SimpleNamespace(model=model, data=data, hole_nominal=nominal)


def set_hole_offset(cell: SimpleNamespace, offset: Sequence[float]) -> np.ndarray:
    """Move the hole plate of a :func:`peg_cell` by ``offset`` (world x, y in metres) from its
    nominal place (in the model, so it holds for every later state); returns the offset (2,)."""
    dxy = np.asarray(offset, float).reshape(-1)
    if dxy.shape != (2,) or not np.all(np.isfinite(dxy)):
        raise ValueError(f"hole offset: expected 2 finite numbers (x, y in m), got {offset!r}")
    for name, pos in zip(HOLE_PLATE_GEOMS, cell.hole_nominal):
        cell.model.geom(name).pos[:] = pos + (dxy[0], dxy[1], 0.0)
    mujoco.mj_forward(cell.model, cell.data)
    return dxy


def down(x: float, y: float, z: float) -> np.ndarray:
    """A TCP pose pointing down (TCP z = world -z, TCP x = world x, TCP y = world -y)."""
    return np.array([x, y, z, 1.0, 0.0, 0.0, 0.0])


def above(xy: Sequence[float], gap: float) -> np.ndarray:
    """The TCP pose holding the peg's bottom ``gap`` above a plate at ``xy``."""
    return down(xy[0], xy[1], PLATE_TOP + TCP_ABOVE_PEG_BOTTOM + gap)


class PegCell:
    """The peg cell with the peg picked up once, restorable to that state cheaply.

    ``pick`` holds the :class:`nrp.sim.skills.SkillResult` s of the pick-up, ``peg_in_hand`` the
    (4, 4) pose of the peg in the TCP frame after grasping, ``snapshot`` the lifted state.
    :meth:`at_hole` restores a second snapshot with the peg ``gap`` above the (nominal) hole.
    """

    def __init__(self, gap: float = 0.005) -> None:
        c = peg_cell()
        self.cell, self.model, self.data = c, c.model, c.data
        self.hole_nominal = c.hole_nominal
        self.hole_offset = np.zeros(2)
        self.gap = gap
        ctl = Controller(c)
        top = STAND_TOP + 2 * PEG_HALF[2]
        self.pick = [S.open_gripper(ctl),
                     S.move_to_point(ctl, down(*STAND, top - GRASP_BELOW_TOP + 0.08)),
                     S.move_linear(ctl, down(*STAND, top - GRASP_BELOW_TOP), vel=0.05, acc=0.2),
                     S.grasp(ctl, width=0.016, force=20)]
        self.peg_in_hand = np.linalg.inv(ctl.tcp_matrix()) @ self.body_matrix("peg")
        self.pick.append(S.move_linear(ctl, down(*STAND, top + 0.05), vel=0.1, acc=0.25))
        failed = [r.reason for r in self.pick if not r.success]
        if failed:
            raise RuntimeError(f"the peg cell could not pick up the peg: {failed}")
        self.lifted_ctl = ctl
        self.snapshot = copy.copy(c.data)
        self._hole_snapshot: mujoco.MjData | None = None

    def body_matrix(self, name: str) -> np.ndarray:
        """(4, 4) world pose of body ``name`` in the current state."""
        T = np.eye(4)
        b = self.model.body(name).id
        T[:3, :3] = self.data.xmat[b].reshape(3, 3)
        T[:3, 3] = self.data.xpos[b]
        return T

    def _restore(self, snapshot: mujoco.MjData) -> Controller:
        mujoco.mj_copyData(self.data, self.model, snapshot)
        ctl = Controller(self.cell)
        ctl.held = ctl.between_pads()
        return ctl

    def set_hole_offset(self, offset: Sequence[float]) -> None:
        """Move the hole plate by ``offset`` (world x, y, m) from its nominal place."""
        self.hole_offset = set_hole_offset(self.cell, offset)

    def fresh(self) -> Controller:
        """A controller on the lifted state (the peg in the gripper above its stand)."""
        return self._restore(self.snapshot)

    def at_hole(self, offset: Sequence[float] = (0.0, 0.0)) -> Controller:
        """A controller with the peg :attr:`gap` above the nominal hole and the hole moved by ``offset``."""
        if self._hole_snapshot is None:
            self.set_hole_offset((0.0, 0.0))
            ctl = self.fresh()
            moved = S.move_to_point(ctl, above(HOLE_PLATE, self.gap))
            if not moved.success:
                raise RuntimeError(f"the peg cell could not reach the hole: {moved.reason}")
            ctl.hold(0.2)
            self._hole_snapshot = copy.copy(self.data)
        self.set_hole_offset(offset)
        return self._restore(self._hole_snapshot)
