"""Tests of the nrp UR5e + 2F-85-sized gripper model and its kinematics.

Reference: the MuJoCo Menagerie UR5e at ``<repo>/../shared/robots/
menagerie_ur5e/ur5e.xml`` (shipped without meshes; mesh geoms are stripped
in memory).  Our arm is written from UR's DH parameters with the lengths rounded
to the millimetre as the Menagerie model does (d1 0.163, a3 0.392, d4 0.134,
d5 0.1, d6 0.1).  Therefore every link frame and the flange of our model equal
the reference's to < 1e-6 m / 1e-6 rad on 1000 random configurations (same base
frame, frame conventions, joint axes, zero configuration and lengths), and the
flange pose equals the analytic DH FK of ``R.UR5E_DH`` to ~1e-12.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nrp.sim import robot as R
from nrp.sim.geometry import matrix_to_pose, pose_to_matrix
from nrp.sim.kinematics import IKResult, Kinematics, pose_error

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
MENAGERIE_UR5E = SHARED / "robots" / "menagerie_ur5e" / "ur5e.xml"
LINKS = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")
N_FK = 1000


@pytest.fixture(scope="module")
def kin() -> Kinematics:
    return Kinematics()


def random_q(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(R.JOINT_LIMITS_LOWER, R.JOINT_LIMITS_UPPER, size=(n, 6))


def body_pose(m, d, name) -> np.ndarray:
    b = m.body(name).id
    T = np.eye(4)
    T[:3, :3] = d.xmat[b].reshape(3, 3)
    T[:3, 3] = d.xpos[b]
    return T


def rot_err(R1: np.ndarray, R2: np.ndarray) -> float:
    return float(Rotation.from_matrix(R1.T @ R2).magnitude())


def dh_fk(q, d=R.UR5E_DH["d"], a=R.UR5E_DH["a"], alpha=R.UR5E_DH["alpha"]) -> np.ndarray:
    """UR analytic FK: DH frame 6 (tool flange) in DH frame 0."""
    T = np.eye(4)
    for i in range(6):
        ct, st, ca, sa = np.cos(q[i]), np.sin(q[i]), np.cos(alpha[i]), np.sin(alpha[i])
        T = T @ np.array([[ct, -st * ca, st * sa, a[i] * ct],
                          [st, ct * ca, -ct * sa, a[i] * st],
                          [0.0, sa, ca, d[i]],
                          [0.0, 0.0, 0.0, 1.0]])
    return T


# ---------------------------------------------------------------- reference
def load_menagerie() -> mujoco.MjModel:
    if not MENAGERIE_UR5E.is_file():
        pytest.skip(f"Menagerie UR5e reference not found at {MENAGERIE_UR5E} (../shared absent)")
    root = ET.parse(MENAGERIE_UR5E).getroot()
    for asset in root.findall("asset"):
        for mesh in asset.findall("mesh"):
            asset.remove(mesh)
    for parent in root.iter():
        for child in list(parent):
            if child.tag == "geom" and (child.get("mesh") is not None or child.get("type") == "mesh"
                                        or child.get("class") == "visual"):
                parent.remove(child)
    compiler = root.find("compiler")
    if compiler is not None:
        compiler.attrib.pop("meshdir", None)
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


def reference_flange(mref, dref) -> np.ndarray:
    """Reference flange frame: its ``attachment_site`` if present, else the
    upstream Menagerie definition of that site on wrist_3_link
    (pos 0 0.1 0, quat -1 1 0 0)."""
    if mujoco.mj_name2id(mref, mujoco.mjtObj.mjOBJ_SITE, "attachment_site") >= 0:
        s = mref.site("attachment_site").id
        T = np.eye(4)
        T[:3, :3] = dref.site_xmat[s].reshape(3, 3)
        T[:3, 3] = dref.site_xpos[s]
        return T
    A = np.eye(4)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.array([-1.0, 1.0, 0.0, 0.0]) / np.sqrt(2))
    A[:3, :3] = mat.reshape(3, 3)
    A[:3, 3] = [0.0, 0.1, 0.0]
    return body_pose(mref, dref, "wrist_3_link") @ A


def compare_with_reference(m, mref, n=N_FK, seed=0):
    d, dref = mujoco.MjData(m), mujoco.MjData(mref)
    qa, qr = R.arm_qpos_indices(m), R.arm_qpos_indices(mref)
    perr = {k: 0.0 for k in LINKS + ("flange",)}
    rerr = dict(perr)
    for q in random_q(n, seed):
        d.qpos[qa] = q
        dref.qpos[qr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_kinematics(mref, dref)
        pairs = [(body_pose(m, d, k), body_pose(mref, dref, k), k) for k in LINKS]
        pairs.append((R.site_pose(m, d, R.FLANGE_SITE), reference_flange(mref, dref), "flange"))
        for T, Tref, k in pairs:
            perr[k] = max(perr[k], float(np.linalg.norm(T[:3, 3] - Tref[:3, 3])))
            rerr[k] = max(rerr[k], rot_err(T[:3, :3], Tref[:3, :3]))
    return perr, rerr


def test_fk_matches_menagerie():
    mref = load_menagerie()
    perr, rerr = compare_with_reference(R.arm_spec().compile(), mref)
    assert max(perr.values()) < 1e-6, perr
    assert max(rerr.values()) < 1e-6, rerr


def test_flange_equals_ur_dh_fk():
    m = R.arm_spec().compile()
    d = mujoco.MjData(m)
    worst_p = worst_r = 0.0
    for q in random_q(N_FK, seed=1):
        d.qpos[:6] = q
        mujoco.mj_kinematics(m, d)
        T = R.site_pose(m, d, R.FLANGE_SITE)
        Tdh = R.T_MOUNT_URBASE @ dh_fk(q)
        worst_p = max(worst_p, float(np.linalg.norm(T[:3, 3] - Tdh[:3, 3])))
        worst_r = max(worst_r, rot_err(T[:3, :3], Tdh[:3, :3]))
    assert worst_p < 1e-9 and worst_r < 1e-9, (worst_p, worst_r)
    # UR5e at q = 0: flange at (-a2-a3, -d4-d6, d1-d5) in the UR base frame
    d.qpos[:] = 0
    mujoco.mj_kinematics(m, d)
    p_ur = np.linalg.inv(R.T_MOUNT_URBASE) @ np.r_[R.site_pose(m, d, R.FLANGE_SITE)[:3, 3], 1.0]
    np.testing.assert_allclose(p_ur[:3], [-0.817, -0.234, 0.063], atol=1e-12)


# ---------------------------------------------------------------- model content
def test_model_structure():
    m = R.load_robot_model()
    for n in R.ARM_JOINT_NAMES + R.GRIPPER_JOINT_NAMES:
        assert m.joint(n).id >= 0
    np.testing.assert_allclose(m.jnt_range[R.arm_qpos_indices(m)], R.JOINT_LIMITS)  # hinge: qpos adr == jnt order
    assert [m.actuator(i).name for i in range(m.nu)] == list(R.ARM_ACTUATOR_NAMES) + [R.GRIPPER_ACTUATOR_NAME]
    for s in (R.TCP_SITE, R.FLANGE_SITE, R.FT_SITE):
        assert m.site(s).id >= 0
    assert m.sensor(R.FT_FORCE_SENSOR).type[0] == mujoco.mjtSensor.mjSENS_FORCE
    assert m.sensor(R.FT_TORQUE_SENSOR).type[0] == mujoco.mjtSensor.mjSENS_TORQUE
    assert np.all(m.eq_type == mujoco.mjtEq.mjEQ_JOINT)  # finger coupling only, no welds
    # published UR5e link masses
    masses = [m.body_mass[m.body(n).id] for n in LINKS]
    np.testing.assert_allclose(masses, [3.761, 8.058, 2.846, 1.37, 1.3, 0.365])
    assert abs(m.body_subtreemass[m.body(R.GRIPPER_BASE_BODY).id] - R.GRIPPER_MASS) < 1e-9
    # every arm/gripper geom can collide with the world
    for g in range(m.ngeom):
        if m.geom_bodyid[g] != 0:
            assert m.geom_contype[g] & 1 and m.geom_conaffinity[g] & 1
    # no self-contacts in the home and zero configurations
    d = mujoco.MjData(m)
    for q in (R.HOME_Q, np.zeros(6)):
        d.qpos[R.arm_qpos_indices(m)] = q
        mujoco.mj_forward(m, d)
        assert d.ncon == 0


def test_gripper_geometry():
    m = R.load_robot_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key(R.HOME_KEY).id)
    mujoco.mj_kinematics(m, d)
    flange, tcp = R.site_pose(m, d, R.FLANGE_SITE), R.site_pose(m, d, R.TCP_SITE)
    off = np.linalg.inv(flange) @ tcp
    np.testing.assert_allclose(off[:3, 3], [0, 0, R.GRIPPER_TCP_OFFSET], atol=1e-12)
    np.testing.assert_allclose(off[:3, :3], np.eye(3), atol=1e-12)

    def pad_gap():
        lp, rp = m.geom("left_pad").id, m.geom("right_pad").id
        half = m.geom_size[lp][0]
        x_tcp = lambda g: (np.linalg.inv(tcp) @ np.r_[d.geom_xpos[g], 1])[0]
        return (x_tcp(lp) - half) - (x_tcp(rp) + half)

    assert abs(pad_gap() - 0.085) < 1e-9 and abs(R.gripper_opening(m, d) - 0.085) < 1e-12
    d.qpos[[m.joint(n).qposadr[0] for n in R.GRIPPER_JOINT_NAMES]] = 0.0425
    mujoco.mj_kinematics(m, d)
    assert abs(pad_gap()) < 1e-9


def test_static_hold_and_ft_sensor():
    m = R.load_robot_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key(R.HOME_KEY).id)
    for _ in range(500):
        mujoco.mj_step(m, d)
    qa = R.arm_qpos_indices(m)
    assert np.abs(d.qpos[qa] - R.HOME_Q).max() < 1e-5  # gravity compensated servos
    f = d.sensor(R.FT_FORCE_SENSOR).data
    # wrench the wrist applies to the tool = minus the tool's weight
    assert abs(np.linalg.norm(f) - R.GRIPPER_MASS * 9.81) < 1e-3


def test_attach_at_base_pose(kin):
    base = np.array([0.3, -0.2, 0.75, 0.0, 0.0, np.sin(0.4), np.cos(0.4)])  # xyzw
    m = R.load_robot_model(base_pose=base, floor=True)
    d = mujoco.MjData(m)
    Tb = pose_to_matrix(base)
    np.testing.assert_allclose(matrix_to_pose(Tb), base, atol=1e-12)
    qs = random_q(20, seed=3)
    Tk = kin.fk(qs)
    for q, T in zip(qs, Tk):
        d.qpos[R.arm_qpos_indices(m)] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(R.site_pose(m, d), Tb @ T, atol=1e-9)
    # XML route: self-contained MJCF string
    m2 = mujoco.MjModel.from_xml_string(R.robot_xml())
    assert m2.nu == 7 and m2.site(R.TCP_SITE).id >= 0


# ---------------------------------------------------------------- kinematics
@pytest.mark.parametrize("gripper", [True, False])
def test_fk_matches_mujoco(gripper):
    k = Kinematics(gripper=gripper)
    m = R.load_robot_model(gripper=gripper)
    d = mujoco.MjData(m)
    qs = random_q(N_FK, seed=4)
    Tk = k.fk(qs)
    assert Tk.shape == (N_FK, 4, 4)
    qa = R.arm_qpos_indices(m)
    perr = rerr = 0.0
    for q, T in zip(qs, Tk):
        d.qpos[qa] = q
        mujoco.mj_kinematics(m, d)
        Tm = R.site_pose(m, d, R.TCP_SITE)
        perr = max(perr, float(np.linalg.norm(Tm[:3, 3] - T[:3, 3])))
        rerr = max(rerr, rot_err(Tm[:3, :3], T[:3, :3]))
    assert perr < 1e-6 and rerr < 1e-6, (perr, rerr)
    assert perr < 1e-12  # float64 chain: agreement to round-off


def test_jacobian_vs_finite_differences_and_mujoco(kin):
    qs = random_q(64, seed=5)
    J = kin.jacobian(qs)
    assert J.shape == (64, 6, 6)
    T, J1 = kin.fk_and_jacobian(qs)
    np.testing.assert_array_equal(J1, J)
    np.testing.assert_array_equal(T, kin.fk(qs))
    h = 1e-6
    Jfd = np.zeros_like(J)
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        Tp, Tm = kin.fk(qs + dq), kin.fk(qs - dq)
        Jfd[:, :, j] = pose_error(Tp, Tm) / (2 * h)
    assert np.abs(J - Jfd).max() < 1e-6
    # MuJoCo's site Jacobian of the same model
    m = R.load_robot_model()
    d = mujoco.MjData(m)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    dofs = R.arm_dof_indices(m)
    for q, Jk in zip(qs[:16], J[:16]):
        d.qpos[R.arm_qpos_indices(m)] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jacp, jacr, m.site(R.TCP_SITE).id)
        np.testing.assert_allclose(np.vstack([jacp[:, dofs], jacr[:, dofs]]), Jk, atol=1e-10)


def test_ik_round_trip(kin):
    qs = random_q(50, seed=6)
    targets = kin.fk(qs)
    res = kin.ik(targets, seeds=8)
    assert isinstance(res, IKResult)
    assert res.q.shape == (50, 6) and res.success.shape == (50,) and res.success.dtype == bool
    assert res.success.mean() >= 0.95
    ok = res.success
    assert (res.pos_err[ok] < 1e-4).all() and (res.rot_err[ok] < 1e-3).all()
    assert kin.within_limits(res.q).all()
    err = pose_error(targets, kin.fk(res.q))
    np.testing.assert_allclose(np.linalg.norm(err[ok, :3], axis=-1), res.pos_err[ok], atol=1e-12, rtol=0)
    # (B, 7) [x, y, z, qx, qy, qz, qw] targets give the same answer
    res7 = kin.ik(np.array([matrix_to_pose(T) for T in targets]), seeds=8)
    np.testing.assert_array_equal(res7.success, res.success)
    np.testing.assert_allclose(res7.q, res.q, atol=1e-9, rtol=0)
    # one target, (4, 4) and (6,) without the batch axis: the same as in a batch of one
    one = kin.ik(targets[3], q0=qs[3] + 0.1)
    np.testing.assert_array_equal(one.q, kin.ik(targets[3:4], q0=qs[3:4] + 0.1).q)
    assert one.q.shape == (1, 6) and bool(one.success[0])


def test_ik_prefers_reference_and_keeps_limits(kin):
    q_true = np.array([[0.3, -1.2, 1.5, -1.9, -1.6, 0.4]])
    res = kin.ik(kin.fk(q_true), seeds=8, q0=q_true + 0.05)
    assert res.success.all()
    np.testing.assert_allclose(res.q, q_true, atol=1e-6, rtol=0)
    # reference one turn away on the base joint: the solution follows it (shifted by -2 pi)
    q_ref = q_true.copy()
    q_ref[0, 0] -= 2 * np.pi
    res = kin.ik(kin.fk(q_true), seeds=4, q0=q_ref)
    assert res.success.all() and kin.within_limits(res.q).all()
    np.testing.assert_allclose(res.q, q_ref, atol=1e-6, rtol=0)
    # 0.3 + 2 pi would be outside the +-2 pi limit: the in-limits equivalent is returned
    q_out = q_true.copy()
    q_out[0, 0] += 2 * np.pi
    res = kin.ik(kin.fk(q_true), seeds=4, q0=q_out)
    assert res.success.all() and kin.within_limits(res.q).all()
    assert abs(res.q[0, 0] - 0.3) < 1e-6


def test_ik_unreachable(kin):
    T = np.repeat(np.eye(4)[None], 2, axis=0)
    T[0, :3, 3] = [2.0, 0.0, 0.3]
    T[1, :3, 3] = [0.0, -1.5, 1.2]
    res = kin.ik(T, seeds=8)
    assert not res.success.any()
    assert (res.pos_err > 0.3).all()
    assert kin.within_limits(res.q).all()


# ---------------------------------------------------------------- grasping
TABLE_TOP, BOX, BOX_XY = 0.2, 0.05, (0.5, 0.1)
DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # tcp z down, fingers close along y


def grasp_scene(box_mass: float) -> mujoco.MjModel:
    scene = R.scene_spec(floor=True)
    table = scene.worldbody.add_body(name="table", pos=[0.5, 0.0, TABLE_TOP / 2])
    table.add_geom(name="table_top", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.2, 0.3, TABLE_TOP / 2])
    box = scene.worldbody.add_body(name="box", pos=[BOX_XY[0], BOX_XY[1], TABLE_TOP + BOX / 2])
    box.add_freejoint(name="box_free")
    box.add_geom(name="box_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[BOX / 2] * 3, mass=box_mass)
    return scene.compile()


@pytest.mark.parametrize("box_mass", [0.2, 0.05, 0.3])
def test_gripper_grasps_lifts_and_releases_box(kin, box_mass):
    m = grasp_scene(box_mass)
    assert np.all(m.eq_type == mujoco.mjtEq.mjEQ_JOINT)  # no weld constraints anywhere
    d = mujoco.MjData(m)

    def tcp_target(p):
        T = np.eye(4)
        T[:3, :3] = DOWN
        T[:3, 3] = p
        return T

    def joint_path(p0, p1, q0, n=20):
        W = np.stack([tcp_target(p0 + (p1 - p0) * s) for s in np.linspace(0, 1, n)])
        res = kin.ik(W, q0=q0)
        assert res.success.all()
        return res.q

    grasp = np.array([BOX_XY[0], BOX_XY[1], TABLE_TOP + BOX / 2])
    above = grasp + [0, 0, 0.1]
    q_above = kin.ik(tcp_target(above), q0=R.HOME_Q).q[0]
    down = joint_path(above, grasp, q_above)
    up = joint_path(grasp, above, down[-1])

    qa, ca, cg = R.arm_qpos_indices(m), R.arm_actuator_indices(m), m.actuator(R.GRIPPER_ACTUATOR_NAME).id
    box_adr = m.joint("box_free").qposadr[0]
    d.qpos[qa] = q_above
    d.ctrl[ca] = q_above
    d.ctrl[cg] = R.GRIPPER_OPEN
    mujoco.mj_forward(m, d)

    def run(duration, path=None):
        n = int(round(duration / m.opt.timestep))
        for i in range(n):
            if path is not None:  # linear interpolation along the joint path
                x = (i + 1) / n * (len(path) - 1)
                k = min(int(x), len(path) - 2)
                d.ctrl[ca] = path[k] + (x - k) * (path[k + 1] - path[k])
            mujoco.mj_step(m, d)

    run(0.3)
    z0 = d.qpos[box_adr + 2]
    assert abs(z0 - (TABLE_TOP + BOX / 2)) < 2e-3
    run(1.0, down)
    run(0.3)
    assert np.linalg.norm(R.site_pose(m, d)[:3, 3] - grasp) < 2e-3
    d.ctrl[cg] = R.GRIPPER_CLOSED
    run(0.6)
    assert abs(R.gripper_opening(m, d) - BOX) < 2e-3  # stopped by the box
    run(1.0, up)
    run(0.5)

    T = R.site_pose(m, d)
    p_box = d.qpos[box_adr:box_adr + 3]
    assert abs(p_box[2] - z0 - 0.1) < 5e-3  # lifted 0.1 m
    in_tcp = T[:3, :3].T @ (p_box - T[:3, 3])
    assert np.abs(in_tcp).max() < 5e-3  # still centred between the pads
    box_g = m.geom("box_geom").id
    touching = {m.geom(c.geom2 if c.geom1 == box_g else c.geom1).name
                for c in d.contact[:d.ncon] if box_g in (c.geom1, c.geom2)}
    assert touching == {"left_pad", "right_pad"}  # held by the pads only, off the table
    # wrist F/T sensor carries gripper + box weight
    assert abs(np.linalg.norm(d.sensor(R.FT_FORCE_SENSOR).data) - (R.GRIPPER_MASS + box_mass) * 9.81) < 0.2

    d.ctrl[cg] = R.GRIPPER_OPEN
    run(1.0)
    assert abs(d.qpos[box_adr + 2] - z0) < 2e-3  # released: back on the table
    assert R.gripper_opening(m, d) > 0.08
