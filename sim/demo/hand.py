"""A scripted floating hand for the demonstration recorder.

The hand is a free body (``right_hand``) pulled by a soft weld equality towards a mocap
body (``hand_mocap``) that the script moves; so it has real velocities and real contact
dynamics.  Two box fingers slide along the hand's local x axis on slide joints driven by
force-limited position actuators; they grasp by contact and friction only (no welds
between hand and product).

Hand frame: palm at the origin, fingers extend along local +y (fingertips at
``y = FINGERTIP_Y``), finger joint value q = distance of each finger's inner face from
the hand's y-z plane (0 = closed, ``FINGER_OPEN`` = fully open).

Motion scripting: a script yields :class:`Segment` objects; each moves the mocap target
from wherever it is when the segment starts to a target pose by minimum-jerk
interpolation (slerp in orientation), with an optional smooth path noise that vanishes
at both ends, while commanding the fingers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import mujoco
import numpy as np

from nrp.sim.geometry import slerp

HAND_BODY = "right_hand"
MOCAP_BODY = "hand_mocap"
LEFT_FINGER_GEOM = "finger_left_geom"
RIGHT_FINGER_GEOM = "finger_right_geom"

PALM_HALF = (0.075, 0.01, 0.02)
FINGER_HALF = (0.005, 0.03, 0.015)          # thickness (x), length (y), height (z)
FINGER_Y = PALM_HALF[1] + FINGER_HALF[1]    # finger centre along local y
FINGERTIP_Y = FINGER_Y + FINGER_HALF[1]     # 0.07
FINGER_OPEN = 0.075
GRIP_FORCE = 12.0                           # N, actuator force limit per finger
FINGER_KP = 400.0                           # N/m
GRIP_SQUEEZE = 0.02                         # m: closing target inside the object's face,
                                            # i.e. ~8 N per finger, below the force limit
                                            # (so the pinch also holds the object in place)


def hand_body_names() -> set[str]:
    return {HAND_BODY, "finger_left", "finger_right"}


def hand_xml() -> str:
    px, py, pz = PALM_HALF
    fx, fy, fz = FINGER_HALF
    return f"""
    <body name="{MOCAP_BODY}" mocap="true" pos="0 -0.85 1.05"/>
    <body name="{HAND_BODY}" pos="0 -0.85 1.05" gravcomp="1">
      <freejoint name="hand_free"/>
      <geom name="palm" type="box" size="{px} {py} {pz}" mass="0.4" rgba="0.9 0.7 0.6 1"
            friction="1.5 0.02 0.0001"/>
      <site name="hand_site" size="0.005"/>
      <body name="finger_left" gravcomp="1">
        <joint name="finger_left_joint" type="slide" axis="-1 0 0" range="0 {FINGER_OPEN}"
               damping="8" armature="0.001"/>
        <geom name="{LEFT_FINGER_GEOM}" class="finger" type="box" size="{fx} {fy} {fz}"
              pos="{-fx} {FINGER_Y} 0" mass="0.05"/>
      </body>
      <body name="finger_right" gravcomp="1">
        <joint name="finger_right_joint" type="slide" axis="1 0 0" range="0 {FINGER_OPEN}"
               damping="8" armature="0.001"/>
        <geom name="{RIGHT_FINGER_GEOM}" class="finger" type="box" size="{fx} {fy} {fz}"
              pos="{fx} {FINGER_Y} 0" mass="0.05"/>
      </body>
    </body>"""


def hand_extra_xml() -> str:
    return f"""
  <contact>
    <exclude body1="finger_left" body2="finger_right"/>
  </contact>
  <equality>
    <weld name="hand_weld" body1="{MOCAP_BODY}" body2="{HAND_BODY}" relpose="0 0 0 1 0 0 0"
          solref="0.008 1" solimp="0.95 0.99 0.001"/>
  </equality>
  <actuator>
    <position name="finger_left_act" joint="finger_left_joint" kp="{FINGER_KP}"
              ctrlrange="-0.05 {FINGER_OPEN}" forcerange="-{GRIP_FORCE} {GRIP_FORCE}"/>
    <position name="finger_right_act" joint="finger_right_joint" kp="{FINGER_KP}"
              ctrlrange="-0.05 {FINGER_OPEN}" forcerange="-{GRIP_FORCE} {GRIP_FORCE}"/>
  </actuator>"""


# --------------------------------------------------------------------------- maths
def min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


class PathNoise:
    """Smooth 3-D noise: a few random sinusoids per axis, amplitude ``amp`` metres,
    multiplied by ``sin(pi s)^2`` so that the path still starts and ends on its waypoints."""

    def __init__(self, rng: np.random.Generator, amp: float, duration: float):
        self.amp = amp
        k = 3
        self.freq = rng.uniform(0.4, 1.6, size=(3, k)) / max(duration, 0.2)
        self.phase = rng.uniform(0, 2 * math.pi, size=(3, k))
        self.weight = rng.normal(size=(3, k)) / math.sqrt(k)

    def __call__(self, s: float, t: float) -> np.ndarray:
        if self.amp <= 0:
            return np.zeros(3)
        win = math.sin(math.pi * min(max(s, 0), 1)) ** 2
        val = (self.weight * np.sin(2 * math.pi * self.freq * t + self.phase)).sum(axis=1)
        return self.amp * win * val


# --------------------------------------------------------------------------- segments
Target = Callable[[], tuple[np.ndarray, np.ndarray]]


@dataclass
class Segment:
    """Move the hand target to ``pos``/``quat`` (None = stay) in ``duration`` seconds while
    the finger command ramps to ``grip`` (None = keep).  ``noise`` = path noise amplitude."""
    duration: float
    pos: np.ndarray | None = None
    quat: np.ndarray | None = None
    grip: float | None = None
    noise: float = 0.0
    label: str = ""


class ScriptedHand:
    """Drives the mocap target and finger actuators of the hand in one MjData."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator):
        self.m = model
        self.d = data
        self.rng = rng
        self.mocap = model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, MOCAP_BODY)]
        self.body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, HAND_BODY)
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "hand_free")
        self.qadr = model.jnt_qposadr[jid]
        self.vadr = model.jnt_dofadr[jid]
        self.finger_q = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)]
                         for n in ("finger_left_joint", "finger_right_joint")]
        self.act = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n)
                    for n in ("finger_left_act", "finger_right_act")]
        self.grip = FINGER_OPEN
        self._seg: Segment | None = None

    # -- state
    def reset(self, pos, quat, grip: float = FINGER_OPEN) -> None:
        pos = np.asarray(pos, float)
        quat = np.asarray(quat, float) / np.linalg.norm(quat)
        self.d.mocap_pos[self.mocap] = pos
        self.d.mocap_quat[self.mocap] = quat
        self.d.qpos[self.qadr:self.qadr + 3] = pos
        self.d.qpos[self.qadr + 3:self.qadr + 7] = quat
        self.d.qvel[self.vadr:self.vadr + 6] = 0
        for a in self.finger_q:
            self.d.qpos[a] = grip
        self.set_grip(grip)

    def set_grip(self, q: float) -> None:
        self.grip = float(q)
        for a in self.act:
            self.d.ctrl[a] = self.grip

    @property
    def target_pos(self) -> np.ndarray:
        return self.d.mocap_pos[self.mocap].copy()

    @property
    def target_quat(self) -> np.ndarray:
        return self.d.mocap_quat[self.mocap].copy()

    @property
    def pos(self) -> np.ndarray:
        return self.d.xpos[self.body].copy()

    @property
    def quat(self) -> np.ndarray:
        return self.d.xquat[self.body].copy()

    def finger_opening(self) -> tuple[float, float]:
        return float(self.d.qpos[self.finger_q[0]]), float(self.d.qpos[self.finger_q[1]])

    # -- segments
    def begin(self, seg: Segment, t0: float) -> None:
        self._seg = seg
        self._t0 = t0
        self._p0 = self.target_pos
        self._q0 = self.target_quat
        self._p1 = self._p0 if seg.pos is None else np.asarray(seg.pos, float)
        q1 = self._q0 if seg.quat is None else np.asarray(seg.quat, float)
        self._q1 = q1 / np.linalg.norm(q1)
        self._g0 = self.grip
        self._g1 = self.grip if seg.grip is None else float(seg.grip)
        self._noise = PathNoise(self.rng, seg.noise, seg.duration) if seg.noise > 0 else None

    def apply(self, t: float) -> None:
        seg = self._seg
        if seg is None:
            return
        s = 1.0 if seg.duration <= 0 else (t - self._t0) / seg.duration
        s = min(max(s, 0.0), 1.0)
        u = min_jerk(s)
        p = self._p0 + u * (self._p1 - self._p0)
        if self._noise is not None:
            p = p + self._noise(s, t - self._t0)
        self.d.mocap_pos[self.mocap] = p
        self.d.mocap_quat[self.mocap] = slerp(self._q0, self._q1, u)
        g = self._g0 + u * (self._g1 - self._g0)
        for a in self.act:
            self.d.ctrl[a] = g
        self.grip = g
