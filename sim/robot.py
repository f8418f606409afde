"""UR5e + 2F-85-sized gripper: model loading and named constants.

The robot is described by two MJCF files written for this project (no
meshes, capsules / boxes only):

* ``sim/robots/ur5e.xml``         -- UR5e arm from UR's DH parameters.
* ``sim/robots/gripper_2f85.xml`` -- parallel gripper of Robotiq 2F-85 size.

They are combined with ``mujoco.MjSpec.attach`` (MuJoCo 3.11): the gripper
is attached to the arm's ``flange`` site and the arm's bare-flange ``tcp``
site is replaced by the gripper's ``tcp`` (between the fingertips).  All
element names stay unprefixed, so the combined robot has the names listed
below.

Putting the robot into a scene
------------------------------
Preferred (Python, MjSpec)::

    scene = mujoco.MjSpec.from_file("my_scene.xml")     # or mujoco.MjSpec()
    attach_robot(scene, base_pose=[0.0, 0.0, 0.8, 0, 0, 0, 1])
    model = scene.compile()

``attach_robot`` copies the robot's bodies, actuators, tendon, equality,
sensors, contact excludes and the ``home`` keyframe into ``scene``.  Use
``prefix="left/"`` etc. for several robots.  ``set_recommended_options``
sets the solver options the robot is tuned for (implicitfast integrator,
elliptic friction cones); a scene loaded from XML keeps its own options
unless you call it.

XML only: ``robot_xml()`` returns the combined robot as a self-contained
MJCF string (no external files).  Save it to a file and either ``<include
file=.../>`` it at the top level of a scene (base at the world origin), or
reference it as ``<asset><model name="ur5e" file="..."/></asset>`` and place
it with ``<attach model="ur5e" body="base" prefix=""/>`` inside a posed
``<frame>`` / body.

Frames
------
All poses returned by :mod:`nrp.sim.kinematics` are in the robot MOUNT frame:
the frame given by ``base_pose`` (the model root, identical to the MuJoCo
Menagerie UR5e world frame).  The UR controller / teach-pendant base frame
(DH frame 0) is ``T_MOUNT_URBASE`` in the mount frame.

Quaternions are scalar-LAST ``[qx, qy, qz, qw]`` everywhere in this project
(MuJoCo itself uses scalar-first; conversion happens here).
"""
from __future__ import annotations

import functools
import re
from pathlib import Path

import mujoco
import numpy as np

from nrp.sim.geometry import pose_to_matrix

ROBOTS_DIR = Path(__file__).resolve().parent / "robots"
UR5E_XML = ROBOTS_DIR / "ur5e.xml"
GRIPPER_2F85_XML = ROBOTS_DIR / "gripper_2f85.xml"

# ---------------------------------------------------------------- names
BASE_BODY = "base"
FLANGE_BODY = "flange"
ARM_JOINT_NAMES: tuple[str, ...] = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
ARM_ACTUATOR_NAMES: tuple[str, ...] = (
    "shoulder_pan",
    "shoulder_lift",
    "elbow",
    "wrist_1",
    "wrist_2",
    "wrist_3",
)
ARM_LINK_NAMES: tuple[str, ...] = (
    "base",
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)
GRIPPER_BASE_BODY = "gripper_base"
GRIPPER_JOINT_NAMES: tuple[str, ...] = ("left_finger_joint", "right_finger_joint")
GRIPPER_FINGER_BODIES: tuple[str, ...] = ("left_finger", "right_finger")
GRIPPER_PAD_GEOMS: tuple[str, ...] = ("left_pad", "right_pad")
GRIPPER_ACTUATOR_NAME = "gripper"
GRIPPER_TENDON_NAME = "gripper_closure"

TCP_SITE = "tcp"
FLANGE_SITE = "flange"
FT_SITE = "ft_sensor"
FT_FORCE_SENSOR = "ft_force"
FT_TORQUE_SENSOR = "ft_torque"
HOME_KEY = "home"

# ---------------------------------------------------------------- numbers
#: UR5e DH parameters of our model (metres / radians): Universal Robots' published values
#: with the lengths rounded to the millimetre as in the MuJoCo Menagerie UR5e (UR's own:
#: d1 0.1625, a3 -0.3922, d4 0.1333, d5 0.0997, d6 0.0996).
UR5E_DH = {
    "d": (0.163, 0.0, 0.0, 0.134, 0.1, 0.1),
    "a": (0.0, -0.425, -0.392, 0.0, 0.0, 0.0),
    "alpha": (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0),
}

#: Joint limits (rad), shape (6,): +-2 pi, elbow +-pi.
JOINT_LIMITS_LOWER = np.array([-2 * np.pi, -2 * np.pi, -np.pi, -2 * np.pi, -2 * np.pi, -2 * np.pi])
JOINT_LIMITS_UPPER = -JOINT_LIMITS_LOWER
#: Joint limits as (6, 2) [lower, upper].
JOINT_LIMITS = np.stack([JOINT_LIMITS_LOWER, JOINT_LIMITS_UPPER], axis=1)
#: Joint torque limits (Nm) enforced on servo + gravity compensation.
JOINT_TORQUE_LIMITS = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])
#: The model's ``home`` keyframe (elbow up, tool pointing down).
HOME_Q = np.array([-np.pi / 2, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])

#: Gripper actuator ``gripper``: ctrl = commanded pad-to-pad opening (m).
GRIPPER_OPEN = 0.085
GRIPPER_CLOSED = 0.0
GRIPPER_MAX_OPENING = 0.085
#: Distance flange face -> tcp (fingertip pad centre) along flange z (m).
GRIPPER_TCP_OFFSET = 0.15
GRIPPER_MASS = 0.9

#: UR controller base frame (DH frame 0) expressed in the mount frame:
#: p_mount = T_MOUNT_URBASE @ p_urbase (rotation of -90 deg about z).
T_MOUNT_URBASE = np.array(
    [[0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


# ---------------------------------------------------------------- specs
def arm_spec() -> mujoco.MjSpec:
    """The bare UR5e arm (``tcp`` = flange)."""
    return mujoco.MjSpec.from_file(str(UR5E_XML))


def gripper_spec() -> mujoco.MjSpec:
    """The 2F-85-sized gripper alone (root body ``gripper_base``)."""
    return mujoco.MjSpec.from_file(str(GRIPPER_2F85_XML))


def robot_spec(gripper: bool = True) -> mujoco.MjSpec:
    """The robot as an ``MjSpec`` whose worldbody holds body ``base``.

    With ``gripper=True`` (default) the 2F-85-sized gripper is attached to the
    arm's ``flange`` site and its ``tcp`` site (between the fingertips)
    replaces the arm's bare-flange ``tcp``.  The world frame of this spec is
    the robot mount frame.
    """
    arm = arm_spec()
    if gripper:
        grip = gripper_spec()
        grip.default.name = "g2f85_main"
        arm.delete(arm.site(TCP_SITE))
        arm.attach(grip, site=arm.site(FLANGE_SITE), prefix="")
        arm.modelname = "nrp_ur5e_2f85"
        # home keyframe: fingers open (qpos 0) and gripper commanded open
        key = arm.key(HOME_KEY)
        key.qpos = list(HOME_Q) + [0.0, 0.0]
        key.ctrl = list(HOME_Q) + [GRIPPER_OPEN]
    return arm


def robot_xml(gripper: bool = True) -> str:
    """The combined robot as a self-contained MJCF string.

    Note that ``MjSpec.to_xml`` writes numbers with 6 significant digits;
    use :func:`robot_spec` when full precision matters.
    """
    spec = robot_spec(gripper)
    spec.compile()
    # to_xml writes <size nkey="1"/>, which makes MJCF <attach> warn; the
    # keyframe itself does not need it.
    return re.sub(r"\n\s*<size nkey=\"\d+\"/>\n", "\n", spec.to_xml(), count=1)


def set_recommended_options(spec: mujoco.MjSpec, timestep: float = 0.002) -> mujoco.MjSpec:
    """Solver options the robot is tuned for (servo gains, grasp contacts)."""
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    return spec


@functools.lru_cache(maxsize=None)
def base_in_mount() -> np.ndarray:
    """(4, 4) pose of the robot's ``base`` body in its mount frame (the kinematics frame)."""
    m = robot_spec().compile()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    b = m.body(BASE_BODY).id
    T = np.eye(4)
    T[:3, :3] = d.xmat[b].reshape(3, 3)
    T[:3, 3] = d.xpos[b]
    return T


def attach_robot(
    scene: mujoco.MjSpec,
    base_pose=None,
    prefix: str = "",
    gripper: bool = True,
    parent=None,
) -> mujoco.MjsFrame:
    """Attach the robot into ``scene`` at ``base_pose``.

    Args:
        scene: spec to modify in place.
        base_pose: mount pose in the parent frame: None, (3,), (7,)
            ``[x, y, z, qx, qy, qz, qw]`` or (4, 4).
        prefix: prepended to every robot element name (e.g. ``"left/"``).
        gripper: attach the 2F-85-sized gripper.
        parent: ``MjsBody`` to mount on (default: ``scene.worldbody``).

    Returns:
        the ``MjsFrame`` holding the robot (move it to move the base).

    Every robot element name gets ``prefix`` (joints, actuators, sites,
    sensors, the keyframe ``prefix + "home"``, which sets only this robot's
    qpos / ctrl entries).  Use :func:`arm_qpos_indices` etc. with the same
    prefix to address them.
    """
    T = pose_to_matrix(base_pose)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).reshape(9))
    body = scene.worldbody if parent is None else parent
    frame = body.add_frame(pos=T[:3, 3].tolist(), quat=quat.tolist())
    child = robot_spec(gripper)
    # the child's root default class becomes a nested class of the scene: name it
    child.default.name = "ur5e_main"
    scene.attach(child, frame=frame, prefix=prefix)
    return frame


def scene_spec(base_pose=None, gripper: bool = True, floor: bool = True) -> mujoco.MjSpec:
    """A minimal scene (light, optional floor) with the robot attached."""
    scene = mujoco.MjSpec()
    scene.modelname = "nrp_robot_scene"
    set_recommended_options(scene)
    scene.worldbody.add_light(pos=[0, 0, 3], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    if floor:
        scene.worldbody.add_geom(
            name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.05], rgba=[0.6, 0.6, 0.6, 1]
        )
    attach_robot(scene, base_pose=base_pose, gripper=gripper)
    return scene


def load_robot_model(base_pose=None, gripper: bool = True, floor: bool = False) -> mujoco.MjModel:
    """Compile the robot (optionally with a floor) mounted at ``base_pose``."""
    return scene_spec(base_pose=base_pose, gripper=gripper, floor=floor).compile()


def home_data(model: mujoco.MjModel, data: mujoco.MjData | None = None) -> mujoco.MjData:
    """``data`` (default: a new one) of a model with the robot attached, reset to the home
    keyframe (:data:`HOME_KEY`) and with its positions computed (``mj_forward``)."""
    data = mujoco.MjData(model) if data is None else data
    mujoco.mj_resetDataKeyframe(model, data, model.key(HOME_KEY).id)
    mujoco.mj_forward(model, data)
    return data


# ---------------------------------------------------------------- indices
def arm_qpos_indices(model: mujoco.MjModel, prefix: str = "") -> np.ndarray:
    """qpos addresses of the six arm joints, shape (6,)."""
    return np.array([model.joint(prefix + n).qposadr[0] for n in ARM_JOINT_NAMES])


def arm_dof_indices(model: mujoco.MjModel, prefix: str = "") -> np.ndarray:
    """qvel / dof addresses of the six arm joints, shape (6,)."""
    return np.array([model.joint(prefix + n).dofadr[0] for n in ARM_JOINT_NAMES])


def arm_actuator_indices(model: mujoco.MjModel, prefix: str = "") -> np.ndarray:
    """ctrl indices of the six arm position servos, shape (6,)."""
    return np.array([model.actuator(prefix + n).id for n in ARM_ACTUATOR_NAMES])


def gripper_opening(model: mujoco.MjModel, data: mujoco.MjData, prefix: str = "") -> float:
    """Current pad-to-pad opening (m)."""
    ql = data.qpos[model.joint(prefix + GRIPPER_JOINT_NAMES[0]).qposadr[0]]
    qr = data.qpos[model.joint(prefix + GRIPPER_JOINT_NAMES[1]).qposadr[0]]
    return GRIPPER_MAX_OPENING - ql - qr


def site_pose(model: mujoco.MjModel, data: mujoco.MjData, site: str = TCP_SITE) -> np.ndarray:
    """World (4, 4) pose of a site from ``data`` (after mj_kinematics / mj_forward)."""
    sid = model.site(site).id
    T = np.eye(4)
    T[:3, :3] = data.site_xmat[sid].reshape(3, 3)
    T[:3, 3] = data.site_xpos[sid]
    return T
