"""Control of the UR5e + 2F-85 in the MuJoCo physics: joint servos, Cartesian and force control.

One :class:`Controller` per execution owns the physics stepping of a scene and records the
robot's state at a fixed rate. Everything the skills (:mod:`nrp.sim.skills`) do goes through it::

    from nrp.sim.control import Controller
    ctl = Controller(scene)                     # scene: a sim.scene.Scene (or anything with .model, .data)
    T = ctl.tcp_matrix()                        # (4, 4) world pose of the TCP
    q_goal = ...                                # (6,) joint goal
    ctl.begin_record()
    ctl.move_joints(q_goal, duration=2.0)       # interpolated joint targets for the position servos
    rows = ctl.end_record(success=True)         # (T, 22) trajectory, see nrp.formats.trajectories.COLUMNS

Joint-space control
    The arm's actuators are position servos (gravity compensated by the model). The controller
    feeds them interpolated joint targets ``q_cmd`` with velocity feed-forward
    (``ctrl = q_cmd + kv / kp * qdot_cmd``, which cancels the servos' velocity lag).

Cartesian control
    A commanded TCP pose is turned into joint targets by damped-least-squares differential IK on
    a scratch ``MjData`` (MuJoCo's site Jacobian), warm-started from the previous target, once per
    control tick (:attr:`Controller.control_steps` physics steps: at most 1 / :data:`CONTROL_RATE`
    = 10 ms, so 100 Hz in the 600 Hz scenes and 250 Hz in the 500 Hz cells of
    :mod:`nrp.sim.cells`, see :func:`default_control_steps`).

Stepping
    Between control ticks the physics runs in MuJoCo's own loop (``mj_step(m, d, k)``) with the
    servos holding the targets; Python stops it only for the events: a sample of the wrench
    filter (every :data:`FILTER_STEPS` steps, while a force skill uses it) and a recorded row.
    The tick's working set (IK, the tared wrench) lives in preallocated buffers and Python
    floats, so a tick allocates almost nothing (``bench/simulation.py`` measures execution
    against bare ``mj_step`` on the same states).

Force / admittance control
    The wrist force-torque sensor (sensors ``ft_force`` / ``ft_torque`` at site ``ft_sensor``) is
    tared by :meth:`Controller.tare` at a skill's start if the tool (gripper and held object)
    touches nothing (decided from the physics' contacts; a skill starting in contact keeps the
    previous tare). The bias (the gripper's and held object's weight) is rotated with the tool,
    its torque lever being their centre of mass from the model, so re-orienting after taring
    keeps the weight compensated. :meth:`Controller.wrench` is the tared, low-pass filtered
    (:attr:`Controller.filter_tau`) wrench **that the tool exerts on the environment**, at the TCP,
    in the TCP frame: pressing the tool along +z gives ``fz > 0``. The skills build admittance
    laws on it (the commanded pose moves in proportion to the force error);
    :meth:`Controller.press` holds a static force through the servos' stiffness.

Gripper
    ``ctrl`` is the commanded opening. :meth:`Controller.set_grip_force` limits the pad force by
    stiffening the gripper servo and clamping its force range **in the model** (restored with
    ``set_grip_force(None)``, which the opening skills do).

Recording
    :attr:`Controller.rate` Hz (50 by default), rows ``[eos, success, tcp x y z qx qy qz qw,
    6 arm joints, gripper opening, fx fy fz tx ty tz]`` (:data:`nrp.formats.trajectories.COLUMNS`); the wrench is the
    tared one of :meth:`wrench` (unfiltered). Skills start and end on the sampling grid, so a
    skill's trajectory has its first row at its start and its last row at its end.

Poses are world poses; 7-vectors are ``[x, y, z, qx, qy, qz, qw]`` (scalar-last), as
everywhere in nrp.
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Callable

import mujoco
import numpy as np

try:                                   # the gufunc np.linalg.solve calls, without its per-call set-up (same results)
    from numpy.linalg._umath_linalg import solve1 as _solve1
except ImportError:                    # pragma: no cover - a numpy without it
    _solve1 = None

from nrp.formats.trajectories import COLUMNS
from nrp.sim import robot as R
from nrp.sim.geometry import descends, robot_bodies

__all__ = ["CONTROL_RATE", "Contact", "Controller", "FILTER_STEPS", "Trapezoid", "default_control_steps", "trapezoid"]

#: Contacts shallower than this (m) along a planned path are touching, not colliding.
PATH_CONTACT_TOLERANCE = 5e-4
#: Largest joint step (rad) between the samples of a joint path that are checked for contacts.
PATH_STEP = 0.005


#: Geoms of the gripper that may touch a held object (its pads and finger links).
FINGER_GEOMS = ("left_pad", "right_pad", "left_finger_link", "right_finger_link")
#: Rate (Hz) of the skills' control ticks at most (:func:`default_control_steps`); between ticks
#: MuJoCo's position servos hold the joint targets (with the velocity feed-forward).
CONTROL_RATE = 100.0
#: Physics steps between the samples of the wrench low-pass filter (300 Hz at 600 Hz physics).
FILTER_STEPS = 2


# --------------------------------------------------------------------------- small math


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (``np.cross`` is slow for single vectors)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(A, b)`` for a well-conditioned (damped) square ``A`` and a vector ``b``:
    the same LAPACK call and result, without the wrapper's set-up."""
    return _solve1(A, b, signature="dd->d") if _solve1 is not None else np.linalg.solve(A, b)


def _index(ids: np.ndarray) -> slice | np.ndarray:
    """Consecutive indices as a slice (views instead of fancy-index copies), others as they are.

    >>> _index(np.array([3, 4, 5])), _index(np.array([0, 2]))
    (slice(3, 6, None), array([0, 2]))
    """
    ids = np.asarray(ids, int)
    if len(ids) and np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids))):
        return slice(int(ids[0]), int(ids[0]) + len(ids))
    return ids


@dataclass(frozen=True)
class Trapezoid:
    """A trapezoidal velocity profile over ``length`` (``s`` from 0 to ``length``).

    >>> p = trapezoid(0.1, vel=0.05, acc=0.1)
    >>> round(p.duration, 3), round(p.position(p.duration), 6)
    (2.5, 0.1)
    """

    length: float
    vel: float            # reached peak velocity (<= the given maximum)
    acc: float
    t_acc: float          # duration of the acceleration (and of the deceleration) phase
    duration: float

    def position(self, t: float) -> float:
        """Distance travelled after ``t`` seconds (clamped to ``[0, length]``)."""
        if t <= 0.0 or self.length <= 0.0:
            return 0.0
        if t >= self.duration:
            return self.length
        if t < self.t_acc:
            return 0.5 * self.acc * t * t
        cruise = self.duration - 2 * self.t_acc
        s_acc = 0.5 * self.acc * self.t_acc ** 2
        if t < self.t_acc + cruise:
            return s_acc + self.vel * (t - self.t_acc)
        left = self.duration - t
        return self.length - 0.5 * self.acc * left * left

    def velocity(self, t: float) -> float:
        """Speed at ``t`` (0 outside the profile)."""
        if t <= 0.0 or t >= self.duration or self.length <= 0.0:
            return 0.0
        return min(self.vel, self.acc * t, self.acc * (self.duration - t))


def default_control_steps(dt: float, record_every: int, filter_steps: int = FILTER_STEPS,
                          rate: float | None = None) -> int:
    """Physics steps per control tick: the largest multiple of ``filter_steps`` that divides the
    steps per recorded sample and lasts at most ``1 / rate`` s (default :data:`CONTROL_RATE`),
    else ``filter_steps``. At 600 Hz physics (the scenes) 6 steps, 100 Hz; at 500 Hz (the cells
    of :mod:`nrp.sim.cells`, 10 steps per sample) 2 steps, 250 Hz.

    >>> default_control_steps(1 / 600, 12), default_control_steps(0.002, 10)
    (6, 2)
    """
    rate = CONTROL_RATE if rate is None else rate
    fits = [k for k in range(filter_steps, record_every + 1, filter_steps)
            if record_every % k == 0 and k * dt <= 1.0 / rate + 1e-12]
    return max(fits, default=filter_steps)


def trapezoid(length: float, vel: float, acc: float) -> Trapezoid:
    """The fastest trapezoidal (or triangular) profile over ``length`` with speed ``<= vel``
    and acceleration ``<= acc`` (all > 0)."""
    length = max(float(length), 0.0)
    if length == 0.0:
        return Trapezoid(0.0, 0.0, acc, 0.0, 0.0)
    if vel * vel / acc >= length:         # triangular: never reaches vel
        peak = math.sqrt(length * acc)
        t_acc = peak / acc
        return Trapezoid(length, peak, acc, t_acc, 2 * t_acc)
    t_acc = vel / acc
    return Trapezoid(length, vel, acc, t_acc, 2 * t_acc + (length - vel * t_acc) / vel)


@dataclass(frozen=True)
class Contact:
    """A contact found by a collision query: geom names, their bodies and the signed distance (m)."""

    geom1: str
    geom2: str
    body1: str
    body2: str
    dist: float
    index: int = 0        # the path sample it was found at

    def __str__(self) -> str:
        return f"{self.geom1}/{self.geom2} ({self.dist * 1000:.1f} mm)"


# --------------------------------------------------------------------------- the controller

_GRIP_DEFAULTS: "weakref.WeakKeyDictionary[mujoco.MjModel, tuple[np.ndarray, ...]]" = weakref.WeakKeyDictionary()


def _mount_from_base(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """(4, 4) world pose of the robot's mount frame (the frame of :mod:`nrp.sim.kinematics`)."""
    bid = model.body(R.BASE_BODY).id
    base = np.eye(4)
    base[:3, :3] = data.xmat[bid].reshape(3, 3)
    base[:3, 3] = data.xpos[bid]
    return base @ np.linalg.inv(R.base_in_mount())


class Controller:
    """Steps a scene's physics and controls its UR5e + 2F-85 (see the module docs).

    Args:
        scene: a :class:`nrp.sim.scene.Scene`, or any object with ``model`` and ``data`` (MuJoCo)
            whose model holds the robot without a name prefix (:func:`nrp.sim.robot.attach_robot`).
        rate: recording rate (Hz); ``1 / (rate * timestep)`` must be a whole number of steps.
        control_steps: physics steps per control tick of the skills (joint targets, Cartesian
            and force control); it must divide the steps per recorded sample. Default
            :func:`control_steps`: the longest tick up to ``1 / CONTROL_RATE`` s (6 steps at
            600 Hz physics, 5 at 500 Hz).
        filter_steps: physics steps between the samples of the wrench filter (it must divide the
            steps per recorded sample).
        record: record trajectories (``False``: :meth:`end_record` returns an empty array).
        seed: seed of the skills' sampling (``move_to_region``).

    Attributes:
        held: body id of the object between the gripper pads since the last successful grasp
            (``None`` when nothing is held); collision checks carry it along with the TCP.
    """

    filter_tau = 0.008          # low-pass time constant of the wrench (s)

    def __init__(self, scene, rate: float = 50.0, control_steps: int | None = None, record: bool = True,
                 seed: int = 0, filter_steps: int = FILTER_STEPS) -> None:
        self.scene = scene
        self.seed = int(seed)
        self.model: mujoco.MjModel = scene.model
        self.data: mujoco.MjData = scene.data
        m, d = self.model, self.data
        self.dt = float(m.opt.timestep)
        self.record_every = int(round(1.0 / (rate * self.dt)))
        if self.record_every < 1 or abs(self.record_every * rate * self.dt - 1.0) > 1e-6:
            raise ValueError(f"rate {rate} Hz is not a whole number of {self.dt:.6g} s steps")
        self.rate = rate
        self.filter_steps = int(filter_steps)
        self.control_steps = default_control_steps(self.dt, self.record_every, self.filter_steps) \
            if control_steps is None else int(control_steps)
        for name, steps in (("control_steps", self.control_steps), ("filter_steps", self.filter_steps)):
            if steps < 1 or self.record_every % steps:
                raise ValueError(f"{name} {steps} must divide the {self.record_every} steps per recorded sample")
        self.filter_alpha = self.filter_steps * self.dt / (self.filter_tau + self.filter_steps * self.dt)
        self.recording_enabled = record
        self.arm_qpos = R.arm_qpos_indices(m)
        self.arm_dof = R.arm_dof_indices(m)
        self.arm_act = R.arm_actuator_indices(m)
        self.grip_act = m.actuator(R.GRIPPER_ACTUATOR_NAME).id
        self.tcp_site = m.site(R.TCP_SITE).id
        self.ft_site = m.site(R.FT_SITE).id
        self.force_adr = m.sensor(R.FT_FORCE_SENSOR).adr[0]
        self.torque_adr = m.sensor(R.FT_TORQUE_SENSOR).adr[0]
        # the servos: ctrl = q + kv/kp * qdot cancels the velocity lag of kp (ctrl - q) - kv qdot
        kp = m.actuator_gainprm[self.arm_act, 0]
        kv = -m.actuator_biasprm[self.arm_act, 2]
        self.feedforward = kv / kp
        self.kp = kp
        self.q_lower = m.jnt_range[[m.joint(n).id for n in R.ARM_JOINT_NAMES], 0].copy()
        self.q_upper = m.jnt_range[[m.joint(n).id for n in R.ARM_JOINT_NAMES], 1].copy()
        # the gripper servo as compiled (remembered per model: set_grip_force changes the model)
        self._grip_defaults = _GRIP_DEFAULTS.setdefault(m, (
            m.actuator_gainprm[self.grip_act].copy(), m.actuator_biasprm[self.grip_act].copy(),
            m.actuator_forcerange[self.grip_act].copy()))
        # bodies: the robot's subtree (from its base), the fingers
        self.robot_bodies = robot_bodies(m, R.BASE_BODY)
        self.finger_geoms = frozenset(m.geom(g).id for g in FINGER_GEOMS)
        self.pad_geoms = (m.geom(R.GRIPPER_PAD_GEOMS[0]).id, m.geom(R.GRIPPER_PAD_GEOMS[1]).id)
        gripper = m.body(R.GRIPPER_BASE_BODY).id
        self.tool_bodies = frozenset(b for b in range(m.nbody) if descends(m, b, gripper))
        self._robot_mask = np.zeros(m.nbody, bool)      # the same sets as masks over body ids
        self._robot_mask[list(self.robot_bodies)] = True
        self._tool_mask = np.zeros(m.nbody, bool)
        self._tool_mask[list(self.tool_bodies)] = True
        self.scratch = mujoco.MjData(m)
        self._jp, self._jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        # the control tick's working set: index slices, addresses and preallocated buffers
        self._qs, self._vs, self._us = _index(self.arm_qpos), _index(self.arm_dof), _index(self.arm_act)
        self._grip_qpos = tuple(int(m.joint(n).qposadr[0]) for n in R.GRIPPER_JOINT_NAMES)
        self._grip_dof = tuple(int(m.joint(n).dofadr[0]) for n in R.GRIPPER_JOINT_NAMES)
        self._J = np.empty((6, 6))
        self._JJ = np.empty((6, 6))
        self._e = np.empty(6)
        self._R = np.empty((3, 3))
        self._quat = np.empty(4)
        self._damped: dict[float, np.ndarray] = {}
        mujoco.mj_forward(m, d)
        self.mount = _mount_from_base(m, d)
        self.q_cmd = d.ctrl[self.arm_act].copy()
        self.held: int | None = None
        self.steps = 0                 # physics steps taken by this controller
        self._rows = np.zeros((0, len(COLUMNS)))    # the skill's trajectory so far: its first _nrows rows
        self._nrows = 0
        self._recording = False
        self._bias_force = np.zeros(3)  # sensor frame, at tare
        self._bias_torque = np.zeros(3)
        self._bias_rot = np.eye(3)      # world rotation of the sensor at tare
        self._bias_world = np.zeros(3)  # the bias force in the world frame (_bias_rot @ _bias_force)
        self._bias_com = np.zeros(3)    # lever of the bias force (sensor frame)
        self._filter_in = np.zeros(15)  # the low-pass filtered inputs of the wrench (see _sample)
        self._filter_x = np.zeros(15)   # the sample being taken
        self._filter_live = False       # the filter takes samples (see _use_filter)
        self._filter_read = False       # the filter was read (or a tare asked for) in this skill
        self._sensor_run = self.torque_adr == self.force_adr + 3   # force and torque adjacent
        self.tare()

    # ------------------------------------------------------------------ state

    @property
    def time(self) -> float:
        """Simulation time (s)."""
        return float(self.data.time)

    def q(self) -> np.ndarray:
        """(6,) measured arm joint positions."""
        return self.data.qpos[self._qs].copy()

    def qdot(self) -> np.ndarray:
        """(6,) measured arm joint velocities."""
        return self.data.qvel[self._vs].copy()

    def tcp_matrix(self) -> np.ndarray:
        """(4, 4) world pose of the TCP (measured)."""
        d, sid = self.data, self.tcp_site
        T = np.eye(4)
        T[:3, :3] = d.site_xmat[sid].reshape(3, 3)
        T[:3, 3] = d.site_xpos[sid]
        return T

    def tcp_pose(self) -> np.ndarray:
        """(7,) world pose of the TCP (measured)."""
        out = np.empty(7)
        self._tcp_pose_into(out)
        return out

    def _tcp_pose_into(self, out: np.ndarray) -> None:
        d, sid, quat = self.data, self.tcp_site, self._quat
        out[:3] = d.site_xpos[sid]
        mujoco.mju_mat2Quat(quat, d.site_xmat[sid])
        out[3:6] = quat[1:]
        out[6] = quat[0]

    def gripper_opening(self) -> float:
        """Pad-to-pad opening (m)."""
        qpos = self.data.qpos
        return float(R.GRIPPER_MAX_OPENING - qpos[self._grip_qpos[0]] - qpos[self._grip_qpos[1]])

    def raw_wrench(self) -> np.ndarray:
        """(6,) the F/T sensor's reading (force the wrist exerts on the tool, torque about the
        sensor origin), sensor frame, untared."""
        d = self.data
        return np.concatenate([d.sensordata[self.force_adr:self.force_adr + 3],
                               d.sensordata[self.torque_adr:self.torque_adr + 3]])

    def _sensor_rot(self) -> np.ndarray:
        return self.data.site_xmat[self.ft_site].reshape(3, 3)

    def _inputs(self, x: np.ndarray) -> np.ndarray:
        """Write the wrench's inputs now into ``x`` (15,): the sensor's force and torque and the
        sensor's world rotation (row-major)."""
        d, fa, ta = self.data, self.force_adr, self.torque_adr
        x[0:3] = d.sensordata[fa:fa + 3]
        x[3:6] = d.sensordata[ta:ta + 3]
        x[6:15] = d.site_xmat[self.ft_site]
        return x

    def _tared(self, out: np.ndarray | None = None, inputs: np.ndarray | None = None) -> np.ndarray:
        """(6,) wrench the tool exerts on the environment, at the TCP, TCP frame (unfiltered), into
        ``out`` if given; of the filtered ``inputs`` (:meth:`_inputs`) if given.

        ``[rel (f - f_b); rel (t - (c x f_b + t_b) - r x (f - f_b))]`` with the sensor's reading
        ``f, t``, the bias ``f_b = Rs^T w`` (the tare-time weight ``w`` in the sensor frame of
        rotation ``Rs``), the tool's centre of mass ``c``, the TCP ``r`` (sensor frame) and
        ``rel`` the rotation from the sensor to the TCP frame. ``r`` and ``rel`` are fixed (the
        gripper is rigid on the flange), so the wrench is linear in ``f, t, Rs``: the wrench of
        low-pass filtered inputs is the low-pass filtered wrench. Written out in Python floats
        (IEEE double arithmetic, the same on every CPU, unlike the kernels BLAS picks for 3 x 3
        products)."""
        d = self.data
        if inputs is None:
            fa, ta, sd = self.force_adr, self.torque_adr, d.sensordata
            fx, fy, fz = sd[fa:fa + 3].tolist()
            tx, ty, tz = sd[ta:ta + 3].tolist()
            b0, b1, b2, b3, b4, b5, b6, b7, b8 = d.site_xmat[self.ft_site].tolist()
        else:
            fx, fy, fz, tx, ty, tz, b0, b1, b2, b3, b4, b5, b6, b7, b8 = inputs.tolist()
        s0, s1, s2, s3, s4, s5, s6, s7, s8 = d.site_xmat[self.ft_site].tolist()       # Rs, row-major
        t0, t1, t2, t3, t4, t5, t6, t7, t8 = d.site_xmat[self.tcp_site].tolist()      # Rt
        wx, wy, wz = self._bias_world.tolist()
        cx, cy, cz = self._bias_com.tolist()
        ox, oy, oz = self._bias_torque.tolist()
        # f_b = Rs^T w (the bias force, sensor frame)
        bx, by, bz = b0 * wx + b3 * wy + b6 * wz, b1 * wx + b4 * wy + b7 * wz, b2 * wx + b5 * wy + b8 * wz
        fx, fy, fz = fx - bx, fy - by, fz - bz
        tx, ty, tz = tx - (cy * bz - cz * by + ox), ty - (cz * bx - cx * bz + oy), tz - (cx * by - cy * bx + oz)
        # r = Rs^T (p_tcp - p_ft), the TCP in the sensor frame
        px, py, pz = (d.site_xpos[self.tcp_site] - d.site_xpos[self.ft_site]).tolist()
        rx, ry, rz = s0 * px + s3 * py + s6 * pz, s1 * px + s4 * py + s7 * pz, s2 * px + s5 * py + s8 * pz
        tx, ty, tz = tx - (ry * fz - rz * fy), ty - (rz * fx - rx * fz), tz - (rx * fy - ry * fx)
        # rel = Rt^T Rs
        r0, r1, r2 = t0 * s0 + t3 * s3 + t6 * s6, t0 * s1 + t3 * s4 + t6 * s7, t0 * s2 + t3 * s5 + t6 * s8
        r3, r4, r5 = t1 * s0 + t4 * s3 + t7 * s6, t1 * s1 + t4 * s4 + t7 * s7, t1 * s2 + t4 * s5 + t7 * s8
        r6, r7, r8 = t2 * s0 + t5 * s3 + t8 * s6, t2 * s1 + t5 * s4 + t8 * s7, t2 * s2 + t5 * s5 + t8 * s8
        if out is None:
            out = np.empty(6)
        out[:] = (r0 * fx + r1 * fy + r2 * fz, r3 * fx + r4 * fy + r5 * fz, r6 * fx + r7 * fy + r8 * fz,
                  r0 * tx + r1 * ty + r2 * tz, r3 * tx + r4 * ty + r5 * tz, r6 * tx + r7 * ty + r8 * tz)
        return out

    def wrench(self, filtered: bool = True) -> np.ndarray:
        """(6,) tared wrench the tool exerts on the environment ``[fx, fy, fz, tx, ty, tz]`` at the
        TCP in the TCP frame (N, Nm); low-pass filtered unless ``filtered=False``."""
        if not filtered:
            return self._tared()
        self._use_filter()
        return self._tared(inputs=self._filter_in)

    def world_force(self, filtered: bool = True) -> np.ndarray:
        """(3,) the force of :meth:`wrench` in the world frame: ``Rs (f - Rs_f^T w)`` with the
        sensor's rotation now ``Rs`` and the (filtered) inputs of :meth:`_tared`."""
        if filtered:
            self._use_filter()
            fx, fy, fz, _, _, _, b0, b1, b2, b3, b4, b5, b6, b7, b8 = self._filter_in.tolist()
        else:
            d, fa = self.data, self.force_adr
            fx, fy, fz = d.sensordata[fa:fa + 3].tolist()
            b0, b1, b2, b3, b4, b5, b6, b7, b8 = d.site_xmat[self.ft_site].tolist()
        s0, s1, s2, s3, s4, s5, s6, s7, s8 = self.data.site_xmat[self.ft_site].tolist()
        wx, wy, wz = self._bias_world.tolist()
        fx -= b0 * wx + b3 * wy + b6 * wz
        fy -= b1 * wx + b4 * wy + b7 * wz
        fz -= b2 * wx + b5 * wy + b8 * wz
        return np.array([s0 * fx + s1 * fy + s2 * fz, s3 * fx + s4 * fy + s5 * fz, s6 * fx + s7 * fy + s8 * fz])

    def _use_filter(self) -> None:
        """Note that the wrench filter is read in this skill; a filter that was not taking
        samples starts from the reading now.

        The filter takes samples from the first read (or :meth:`tare`) on, up to the end of the
        first skill that neither reads it nor tares (:meth:`end_record`): so the skills that
        exert forces see it as if it had always run (they tare at their start, which restarts
        it, or follow a skill that kept it running), and joint motions and gripper skills
        between them skip its cost."""
        if not self._filter_live:
            self._inputs(self._filter_in)
            self._filter_live = True
        self._filter_read = True

    def tool_contacts(self) -> list[Contact]:
        """Contacts of the tool (gripper and held object) with anything else, now."""
        m, d = self.model, self.data
        tool = set(self.tool_bodies) | ({self.held} if self.held is not None else set())
        out = []
        for c in d.contact[:d.ncon]:
            b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
            if (b1 in tool) != (b2 in tool):
                if self.held is not None and {b1, b2} & {self.held} and (c.geom1 in self.finger_geoms
                                                                           or c.geom2 in self.finger_geoms):
                    continue
                out.append(self._contact(c.geom1, c.geom2, c.dist))
        return out

    def tare(self, samples: int = 1) -> bool:
        """Take the current sensor reading as the bias (weight of the gripper and held object),
        if the tool touches nothing; returns whether it tared. Resets the wrench filter."""
        self._use_filter()
        if self.tool_contacts():
            return False
        w = self.raw_wrench()
        self._bias_force = w[:3].copy()
        self._bias_rot = self._sensor_rot().copy()
        self._bias_world = self._bias_rot @ self._bias_force
        self._bias_com = self._tool_com()
        self._bias_torque = w[3:] - _cross(self._bias_com, self._bias_force)   # residual offset
        self._inputs(self._filter_in)          # the filter starts from the reading now
        return True

    def _tool_com(self) -> np.ndarray:
        """(3,) centre of mass of the gripper and the held object, in the sensor frame (the
        lever of the weight that the tare removes)."""
        m, d = self.model, self.data
        bodies = list(self.tool_bodies) + ([self.held] if self.held is not None else [])
        mass = m.body_mass[bodies]
        com = (mass[:, None] * d.xipos[bodies]).sum(0) / mass.sum()
        return self._sensor_rot().T @ (com - d.site_xpos[self.ft_site])

    # ------------------------------------------------------------------ stepping and recording

    def step(self, n: int = 1) -> None:
        """Advance the physics ``n`` steps (recording on the sampling grid, filtering the wrench).

        The physics runs in MuJoCo's own loop (``mj_step(m, d, k)``, the servos holding the joint
        targets) from one event to the next: a sample of the wrench filter (every
        :attr:`filter_steps` steps, while it runs, see :meth:`_use_filter`) or a recording
        instant (``record_every``, a multiple of ``filter_steps``)."""
        m, d = self.model, self.data
        every, rec = self.filter_steps, self.record_every
        live, recording = self._filter_live, self._recording
        steps = self.steps
        while n > 0:
            if live:
                k = every - steps % every
            elif recording:
                k = rec - steps % rec
            else:
                k = n
            if k > n:
                k = n
            mujoco.mj_step(m, d, k)
            steps += k
            self.steps = steps
            n -= k
            if steps % every == 0:
                if recording and steps % rec == 0:
                    self._row_into(self._next_row())
                if live:
                    self._sample()

    def _sample(self) -> None:
        """One sample of the wrench's inputs into the low-pass filter: first order, time constant
        :attr:`filter_tau` (the wrench of the filtered inputs is the filtered wrench, see
        :meth:`_tared`; it is computed when read)."""
        x, f = self._filter_x, self._filter_in
        if self._sensor_run:
            d = self.data
            x[0:6] = d.sensordata[self.force_adr:self.force_adr + 6]
            x[6:15] = d.site_xmat[self.ft_site]
        else:
            self._inputs(x)
        x -= f
        x *= self.filter_alpha
        f += x

    def hold(self, seconds: float) -> None:
        """Keep the current targets for ``seconds`` (rounded up to control ticks)."""
        self.step(self.control_steps * max(1, int(math.ceil(seconds / (self.control_steps * self.dt) - 1e-9))))

    def _next_row(self) -> np.ndarray:
        """The next free row of the trajectory buffer (doubled when full)."""
        if self._nrows == len(self._rows):
            grown = np.zeros((max(64, 2 * len(self._rows)), len(COLUMNS)))
            grown[:self._nrows] = self._rows[:self._nrows]
            self._rows = grown
        self._nrows += 1
        return self._rows[self._nrows - 1]

    def _row_into(self, row: np.ndarray) -> np.ndarray:
        """Write the state now into a row of :data:`COLUMNS` (tokens left as they are); returns
        its wrench part (the tared wrench)."""
        self._tcp_pose_into(row[2:9])
        row[9:15] = self.data.qpos[self._qs]
        row[15] = self.gripper_opening()
        return self._tared(row[16:22])

    def _row(self) -> np.ndarray:
        row = np.zeros(len(COLUMNS))
        self._row_into(row)
        return row

    def align(self) -> None:
        """Step (holding the targets) up to the next sampling instant."""
        left = (-self.steps) % self.record_every
        if left:
            self.step(left)

    def begin_record(self) -> None:
        """Start a skill's trajectory: align to the sampling grid and record the first row."""
        self.align()
        self._rows = np.zeros((256, len(COLUMNS)))
        self._nrows = 0
        self._row_into(self._next_row())
        self._recording = self.recording_enabled

    def end_record(self, success: bool) -> np.ndarray:
        """End a skill's trajectory on the sampling grid: (T, 22) rows with the EOS token set on
        the last row and the success token on every row (:data:`COLUMNS`)."""
        was = self._recording
        self.align()                   # the step reaching the grid records the last row
        self._recording = False
        if not self._filter_read:      # a skill without forces: the filter may rest (_use_filter)
            self._filter_live = False
        self._filter_read = False
        rows, n = self._rows, self._nrows
        self._rows, self._nrows = np.zeros((0, len(COLUMNS))), 0
        if not was:
            return np.zeros((0, len(COLUMNS)))
        rows = rows[:n].copy()
        rows[:, 1] = float(success)
        rows[-1, 0] = 1.0
        return rows

    # ------------------------------------------------------------------ arm commands

    def set_arm_target(self, q: np.ndarray, qdot: np.ndarray | None = None) -> None:
        """Command joint targets (6,) (and their velocity (6,), for the feed-forward)."""
        q_cmd = np.maximum(q, self.q_lower)                      # np.clip, without its dispatch
        np.minimum(q_cmd, self.q_upper, out=q_cmd)
        self.q_cmd = q_cmd
        if qdot is None:
            self.data.ctrl[self._us] = q_cmd
        else:
            ctrl = self.feedforward * qdot
            ctrl += q_cmd                                        # q_cmd + ff * qdot
            self.data.ctrl[self._us] = ctrl

    def move_joints(self, q_goal: np.ndarray, duration: float, profile: Callable[[float], float] | None = None,
                    stop: Callable[[], bool] | None = None) -> bool:
        """Interpolate the joint targets from ``q_cmd`` to ``q_goal`` (6,) in ``duration`` s.

        ``profile(t / duration)`` maps time to path fraction (default: a smooth quintic);
        ``stop()`` is polled every tick (True aborts; the method then returns False).
        """
        q0 = self.q_cmd.copy()
        q1 = np.asarray(q_goal, float)
        delta = q1 - q0
        profile = profile or (lambda u: u * u * u * (10 - 15 * u + 6 * u * u))
        tick = self.control_steps * self.dt
        n = max(1, int(math.ceil(duration / tick - 1e-9)))
        prev = 0.0
        for i in range(1, n + 1):
            s = profile(min(1.0, i / n))
            self.set_arm_target(q0 + s * delta, (s - prev) * delta / tick)
            prev = s
            self.step(self.control_steps)
            if stop is not None and stop():
                self.set_arm_target(self.q_cmd)
                return False
        self.set_arm_target(q1)
        return True

    def press(self, force: np.ndarray) -> None:
        """Hold the arm where it is, pushing the tool with ``force`` (3,) (world, N) against what
        it touches: joint targets ``q + J^T [force; 0] / kp`` (the servos' static stiffness)."""
        q = self.q()
        tau = self.jacobian(q)[:3].T @ np.asarray(force, float)
        self.set_arm_target(q + tau / self.kp)

    def settle(self, q_goal: np.ndarray | None = None, timeout: float = 1.5, tol: float = 2e-3,
               vel_tol: float = 0.02) -> bool:
        """Hold the targets until the arm is within ``tol`` rad of ``q_goal`` (default the
        targets) and slower than ``vel_tol`` rad/s, or ``timeout`` s passed; whether it settled."""
        goal = self.q_cmd if q_goal is None else np.asarray(q_goal, float)
        tick = self.control_steps
        d, qs, vs = self.data, self._qs, self._vs
        for _ in range(int(timeout / (tick * self.dt)) + 1):
            if (np.abs(d.qpos[qs] - goal).max() < tol) and np.abs(d.qvel[vs]).max() < vel_tol:
                return True
            self.step(tick)
        return False

    # ------------------------------------------------------------------ kinematics (scratch data)

    def _scratch_arm(self, q: np.ndarray, jacobian: bool = False) -> None:
        s = self.scratch
        s.qpos[self._qs] = q
        mujoco.mj_kinematics(self.model, s)
        if jacobian:
            mujoco.mj_comPos(self.model, s)

    def fk(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) world TCP pose at arm configuration ``q`` (6,)."""
        self._scratch_arm(q)
        s, sid = self.scratch, self.tcp_site
        T = np.eye(4)
        T[:3, :3] = s.site_xmat[sid].reshape(3, 3)
        T[:3, 3] = s.site_xpos[sid]
        return T

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """(6, 6) world-frame geometric Jacobian of the TCP (rows [v; w]) at ``q`` (6,)."""
        self._scratch_arm(q, jacobian=True)
        return self._site_jacobian()

    def _site_jacobian(self, out: np.ndarray | None = None) -> np.ndarray:
        mujoco.mj_jacSite(self.model, self.scratch, self._jp, self._jr, self.tcp_site)
        J = np.empty((6, 6)) if out is None else out
        J[:3] = self._jp[:, self._vs]
        J[3:] = self._jr[:, self._vs]
        return J

    def ik_step(self, T_target: np.ndarray, q: np.ndarray, iterations: int = 1, damping: float = 1e-3,
                max_step: float = 0.2) -> tuple[np.ndarray, float, float]:
        """Damped-least-squares differential IK towards ``T_target`` (4, 4) from ``q`` (6,):
        ``(q_new, position error m, rotation error rad)``, the errors measured at the start of
        the last iteration (an upper bound of the errors at ``q_new``)."""
        q = np.array(q, float)
        m, s, sid = self.model, self.scratch, self.tcp_site
        eye = self._damped.get(damping)
        if eye is None:
            eye = self._damped[damping] = damping ** 2 * np.eye(6)
        J, JJ, e, Rerr, quat = self._J, self._JJ, self._e, self._R, self._quat
        jp, jr, vs = self._jp, self._jr, self._vs
        p_target, R_target = T_target[:3, 3], T_target[:3, :3]
        pe = re = 0.0
        for _ in range(iterations):
            s.qpos[self._qs] = q                               # _scratch_arm(q, jacobian=True)
            mujoco.mj_kinematics(m, s)
            mujoco.mj_comPos(m, s)
            mujoco.mj_jacSite(m, s, jp, jr, sid)
            J[:3] = jp[:, vs]
            J[3:] = jr[:, vs]
            np.subtract(p_target, s.site_xpos[sid], out=e[:3])
            # rotation_error(R_target, R_now) into e[3:]
            np.matmul(R_target, s.site_xmat[sid].reshape(3, 3).T, out=Rerr)
            mujoco.mju_mat2Quat(quat, Rerr.reshape(9))
            if quat[0] < 0:
                np.negative(quat, out=quat)
            mujoco.mju_quat2Vel(e[3:], quat, 1.0)
            e0, e1, e2, e3, e4, e5 = e.tolist()
            pe, re = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2), math.sqrt(e3 * e3 + e4 * e4 + e5 * e5)
            np.matmul(J, J.T, out=JJ)
            JJ += eye
            dq = J.T @ _solve(JJ, e)
            big = max(map(abs, dq.tolist()))
            if big > max_step:
                dq *= max_step / big
            q += dq
            np.maximum(q, self.q_lower, out=q)
            np.minimum(q, self.q_upper, out=q)
        return q, pe, re

    def solve_ik(self, T_target: np.ndarray, q: np.ndarray, iterations: int = 50, pos_tol: float = 1e-5,
                 rot_tol: float = 1e-4) -> tuple[np.ndarray, bool]:
        """Local IK (iterated :meth:`ik_step`) from ``q``: ``(q (6,), converged)``."""
        q = np.asarray(q, float).copy()
        for _ in range(iterations):
            q_next, pe, re = self.ik_step(T_target, q, iterations=1, damping=1e-4, max_step=0.3)
            if pe < pos_tol and re < rot_tol:
                return q, True
            q = q_next
        return q, False

    def track(self, T_target: np.ndarray, iterations: int = 1) -> tuple[float, float]:
        """One control tick of Cartesian control: joint targets from differential IK towards
        ``T_target`` (4, 4), then :attr:`control_steps` physics steps; the IK errors (m, rad)."""
        q_prev = self.q_cmd
        q, pe, re = self.ik_step(T_target, q_prev, iterations=iterations)
        self.set_arm_target(q, (q - q_prev) / (self.control_steps * self.dt))
        self.step(self.control_steps)
        return pe, re

    # ------------------------------------------------------------------ gripper

    def set_gripper(self, width: float) -> None:
        """Command the pad-to-pad opening (m)."""
        self.data.ctrl[self.grip_act] = float(np.clip(width, R.GRIPPER_CLOSED, R.GRIPPER_MAX_OPENING))

    def set_grip_force(self, force: float | None) -> None:
        """Limit the squeeze of each pad to ``force`` N (``None``: the model's own servo).

        The gripper's servo is stiffened so that it saturates at the limit while closing on an
        object (the model's default servo saturates at about 30 N per pad only when nearly open).
        """
        gain, bias, frc = (a.copy() for a in self._grip_defaults)
        if force is not None:
            tendon = 2.0 * float(force)                 # tendon coefficients 0.5: pad force = tendon / 2
            kp = max(-2 * gain[0], tendon / 0.004)      # saturate 4 mm before the target
            kp = min(kp, 60000.0)
            gain[0] = -kp / 2
            bias[0], bias[1] = kp * R.GRIPPER_MAX_OPENING / 2, -kp
            frc = np.array([-tendon, tendon])
        m = self.model
        m.actuator_gainprm[self.grip_act] = gain
        m.actuator_biasprm[self.grip_act] = bias
        m.actuator_forcerange[self.grip_act] = frc

    def gripper_speed(self) -> float:
        """Opening speed (m/s, negative while closing)."""
        a, b = self._grip_dof
        return float(-(self.data.qvel[a] + self.data.qvel[b]))

    def between_pads(self) -> int | None:
        """The body (id) that both pads (or finger links) touch, if any and not the robot's."""
        m, d = self.model, self.data
        left = {m.geom("left_pad").id, m.geom("left_finger_link").id}
        right = {m.geom("right_pad").id, m.geom("right_finger_link").id}
        touching: dict[str, set[int]] = {"l": set(), "r": set()}
        for c in d.contact[:d.ncon]:
            for mine, other in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                body = int(m.geom_bodyid[other])
                if body in self.robot_bodies:
                    continue
                if mine in left:
                    touching["l"].add(body)
                elif mine in right:
                    touching["r"].add(body)
        both = touching["l"] & touching["r"]
        return min(both) if both else None

    # ------------------------------------------------------------------ collision queries

    def _contact(self, g1: int, g2: int, dist: float, index: int = 0) -> Contact:
        m = self.model
        return Contact(m.geom(g1).name or f"geom{g1}", m.geom(g2).name or f"geom{g2}",
                       m.body(int(m.geom_bodyid[g1])).name, m.body(int(m.geom_bodyid[g2])).name, float(dist), index)

    def path_contacts(self, path: np.ndarray, tolerance: float = PATH_CONTACT_TOLERANCE,
                      first_only: bool = True) -> list[Contact]:
        """Unexpected contacts along a joint path (N, 6), checked in the scratch data.

        Every sample puts the arm at the path's configuration, the rest of the world as it is
        now, and the held object (if any) where the TCP carries it. Reported: contacts between
        robot geoms and the world, between the held object and the world, and between robot
        links (self-collision; the model already excludes neighbouring links), deeper than
        ``tolerance``. Ignored: the held object with the robot, the gripper with itself, and
        pairs already in contact at the path's first sample unless they get more than 2 mm
        deeper (e.g. a grasped product leaving the surface it lies on).
        """
        m, s, d = self.model, self.scratch, self.data
        path = np.atleast_2d(np.asarray(path, float))
        s.qpos[:] = d.qpos
        s.qvel[:] = 0
        held = self.held
        if held is not None:
            jnt = m.body_jntadr[held]
            free = jnt >= 0 and m.jnt_type[jnt] == mujoco.mjtJoint.mjJNT_FREE
            T_tcp = self.tcp_matrix()
            T_obj = np.eye(4)
            T_obj[:3, :3] = d.xmat[held].reshape(3, 3)
            T_obj[:3, 3] = d.xpos[held]
            rel = np.linalg.inv(T_tcp) @ T_obj
            adr = m.jnt_qposadr[jnt] if free else None
        found: list[Contact] = []
        start: dict[tuple[int, int], float] = {}
        ours = self._robot_mask.copy()                 # the robot's bodies and the held object
        if held is not None:
            ours[held] = True
        tool, bodyid = self._tool_mask, m.geom_bodyid
        T_tcp, sid = np.eye(4), self.tcp_site
        for i, q in enumerate(path):
            s.qpos[self.arm_qpos] = q
            mujoco.mj_kinematics(m, s)
            if held is not None and free:
                T_tcp[:3, :3] = s.site_xmat[sid].reshape(3, 3)
                T_tcp[:3, 3] = s.site_xpos[sid]
                T = T_tcp @ rel
                s.qpos[adr:adr + 3] = T[:3, 3]
                quat = np.zeros(4)
                mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).reshape(9))
                s.qpos[adr + 3:adr + 7] = quat
                mujoco.mj_kinematics(m, s)
            mujoco.mj_collision(m, s)
            if not s.ncon:
                continue
            geom, dist = s.contact.geom, s.contact.dist          # (ncon, 2), (ncon,)
            b = bodyid[geom]
            r = ours[b]
            mine = r[:, 0] & r[:, 1]       # the held object with the robot, the gripper with itself:
            if held is not None:
                mine &= (b == held).any(axis=1) | (tool[b[:, 0]] & tool[b[:, 1]])
            else:
                mine &= tool[b[:, 0]] & tool[b[:, 1]]
            keep = (r[:, 0] | r[:, 1]) & ~mine                   # not world-world, not ours
            if i > 0 and not start:
                keep &= dist < -tolerance
            for k in np.flatnonzero(keep).tolist():
                g1, g2 = int(geom[k, 0]), int(geom[k, 1])
                key, c_dist = (min(g1, g2), max(g1, g2)), float(dist[k])
                if i == 0:
                    start[key] = min(start.get(key, 0.0), c_dist)
                    continue
                limit = start[key] - 0.002 if key in start else -tolerance
                if c_dist < limit:
                    found.append(self._contact(g1, g2, c_dist, i))
            if found and first_only:
                return found
        return found

    def interpolate(self, q0: np.ndarray, q1: np.ndarray, max_step: float = PATH_STEP) -> np.ndarray:
        """(N, 6) straight joint-space path from ``q0`` to ``q1``, joints moving <= ``max_step`` rad
        between samples (both ends included)."""
        q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
        n = max(1, int(math.ceil(np.max(np.abs(q1 - q0)) / max_step)))
        u = np.linspace(0.0, 1.0, n + 1)[:, None]
        return q0 + u * (q1 - q0)

    def world_to_mount(self, T_world: np.ndarray) -> np.ndarray:
        """A world pose (4, 4) in the robot's mount frame (the frame of :mod:`nrp.sim.kinematics`)."""
        return np.linalg.inv(self.mount) @ T_world

