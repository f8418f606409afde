"""What every skill shares: its result, the way it ends (success or failure with a reason), and
the runner that records its trajectory.

A skill's body raises :class:`Outcome` (made by :func:`succeed` or :func:`fail`) to end;
:func:`run_skill` records the trajectory around it and returns the :class:`SkillResult`.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from nrp.sim.control import Controller
from nrp.sim.geometry import rotation_error

__all__ = ["GRIP_TOL", "INSERT_GAIN", "JOINT_ACC", "JOINT_VEL", "Outcome", "POS_TOL", "ROT_LENGTH", "ROT_TOL",
           "SkillResult", "arrived", "fail", "plain", "run_skill", "succeed", "control_period", "unit_vector"]


POS_TOL = 0.002            # arrival tolerances of the motion skills (m, rad)
ROT_TOL = 0.01
JOINT_VEL = 1.0            # joint speed / acceleration limits of joint-space motions (rad/s, rad/s^2)
JOINT_ACC = 2.5
ROT_LENGTH = 0.1           # metres of path per radian of rotation (move_linear)
GRIP_TOL = 0.002           # gripper width tolerance (m)
INSERT_GAIN = 0.002        # lateral admittance of insert (m/s per N)


@dataclass
class SkillResult:
    """The outcome of one skill execution.

    ``trajectory`` is (T, 22) with the columns :data:`nrp.formats.trajectories.COLUMNS` (EOS token 1 on
    the last row, success token on every row); ``duration`` is simulated seconds (``start_time``
    the simulation time at the start, ``wall_time`` the wall-clock seconds it took); ``skill``,
    ``name`` and ``params`` (plain values) say what ran; ``info`` holds skill-specific
    measurements (e.g. ``force`` at a contact stop, ``depth`` of a search).
    """

    success: bool
    reason: str
    duration: float
    trajectory: np.ndarray
    skill: str = ""
    name: str = ""
    params: dict[str, Any] = field(default_factory=dict)
    start_time: float = 0.0
    info: dict[str, float] = field(default_factory=dict)
    wall_time: float = 0.0


class Outcome(Exception):
    """Raised inside a skill body to end it: success flag, reason, measurements."""

    def __init__(self, success: bool, reason: str, **info: float) -> None:
        super().__init__(reason)
        self.success, self.reason, self.info = success, reason, info


def run_skill(ctl: Controller, skill: str, name: str | None, params: Mapping[str, Any],
              body: Callable[[], None]) -> SkillResult:
    """Run a skill's ``body`` with its trajectory recorded; its :class:`Outcome` (or reaching the
    end: success) decides the result."""
    wall = time.perf_counter()
    ctl.begin_record()
    t0 = ctl.time
    try:
        body()
        raise Outcome(True, "done")
    except Outcome as outcome:
        success, reason, info = outcome.success, outcome.reason, outcome.info
    trajectory = ctl.end_record(success)
    values = {k: plain(v) for k, v in params.items()}
    return SkillResult(success, reason, ctl.time - t0, trajectory, skill, name or skill, values, t0,
                       {k: float(v) for k, v in info.items()}, time.perf_counter() - wall)


def plain(value: Any) -> Any:
    """A parameter value as plain JSON-able Python (lists of floats for vectors and poses)."""
    if isinstance(value, (tuple, list, np.ndarray)):
        return [plain(x) if isinstance(x, (tuple, list, np.ndarray)) else float(x) for x in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    return float(value) if isinstance(value, (float, np.floating)) else value


def fail(reason: str, **info: float) -> Outcome:
    return Outcome(False, reason, **info)


def succeed(reason: str, **info: float) -> Outcome:
    return Outcome(True, reason, **info)


def unit_vector(v: Sequence[float], what: str) -> np.ndarray:
    v = np.asarray(v, float)
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise fail(f"{what} is the zero vector")
    return v / n


def control_period(ctl: Controller) -> float:
    return ctl.control_steps * ctl.dt


def arrived(ctl: Controller, T_goal: np.ndarray, how: str) -> None:
    """End a motion: success if the TCP is within POS_TOL / ROT_TOL of ``T_goal`` (4, 4)."""
    T = ctl.tcp_matrix()
    pe = float(np.linalg.norm(T[:3, 3] - T_goal[:3, 3]))
    re = float(np.linalg.norm(rotation_error(T_goal[:3, :3], T[:3, :3])))
    if pe > POS_TOL or re > ROT_TOL:
        raise fail(f"did not arrive: {pe * 1000:.1f} mm, {math.degrees(re):.2f} deg from the goal",
                    pos_error=pe, rot_error=re)
    raise succeed(f"{how} ({pe * 1000:.2f} mm)", pos_error=pe, rot_error=re)
