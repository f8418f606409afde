"""Robot workcell scenes (``sim/scenes/``): MJCF + semantic map, loading, checks, reachability."""
from __future__ import annotations

import re
import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest

from nrp.formats.namespaces import NRP, scene_namespace
from nrp.sim import robot as R
from nrp.sim.demo import env as E
from nrp.sim.geometry import pose_to_matrix
from nrp.sim.scene import (SCENE_DIR, Individual, Scene, SceneError, grasp_tcp_pose, list_scenes, load_scene,
                           prehang_tcp_pose)

SHOP = "http://w3id.org/nrp/shop#"
LAB = scene_namespace("lab")
SM = scene_namespace("supermarket")


def ids(answers, var="X") -> set[str]:
    return {a[var] for a in answers}


def quat_mat(pose7) -> np.ndarray:
    return pose_to_matrix(pose7)[:3, :3]


@pytest.fixture(scope="module")
def kin():
    from nrp.sim.kinematics import Kinematics

    return Kinematics()


# ------------------------------------------------------------------ loading and the KB
def test_list_scenes():
    assert {"lab", "supermarket"} <= set(list_scenes())
    for name in ("lab", "supermarket"):
        assert (SCENE_DIR / f"{name}.xml").exists() and (SCENE_DIR / f"{name}.ttl").exists()


@pytest.mark.parametrize("name", ["lab", "supermarket"])
def test_scene_loads_and_frames_exist(clean_kb, name):
    scene = load_scene(clean_kb, name)
    assert isinstance(scene, Scene) and scene.name == name
    assert f"scene/{name}" in clean_kb.graphs()
    assert scene.model.nkey == 1 and scene.data.time == 0.0
    # the robot starts at its home pose, the gripper open
    assert np.allclose(scene.data.qpos[R.arm_qpos_indices(scene.model)], R.HOME_Q)
    assert len(scene.individuals) >= 15
    for iri, ind in scene.individuals.items():
        assert isinstance(ind, Individual) and ind.iri == iri and iri.startswith(scene_namespace(name))
        assert ind.types and ind.kind in ("body", "site")
        kind = mujoco.mjtObj.mjOBJ_SITE if ind.kind == "site" else mujoco.mjtObj.mjOBJ_BODY
        assert mujoco.mj_name2id(scene.model, kind, ind.frame) >= 0, (iri, ind.frame)
        pose = scene.pose(iri)
        assert pose.shape == (7,) and np.isfinite(pose).all() and abs(np.linalg.norm(pose[3:]) - 1) < 1e-9
        # the KB has the same frame name
        (a,) = clean_kb.query(f"holds('{iri}', nrp:hasFrameName, F)")
        assert a["F"] == ind.frame
    # features are sites, things are bodies; names follow the individuals
    for iri, ind in scene.individuals.items():
        local = iri.split("#")[1]
        if any(t in (NRP + "Hole", NRP + "Tip", NRP + "GraspPoint") for t in ind.types):
            assert ind.kind == "site" and ind.frame == local
        elif any(t.startswith(SHOP) for t in ind.types) and local != "Floor_0":
            assert ind.kind == "body" and ind.frame == local
    scene.unload(clean_kb)
    assert f"scene/{name}" not in clean_kb.graphs()


def test_kb_finds_lab_individuals(clean_kb):
    load_scene(clean_kb, "lab")
    q = clean_kb.query
    assert ids(q("instance_of(X, nrp:'Hook')")) == {LAB + "ShelfMountingBar_0"}
    assert ids(q("instance_of(X, shop:'ShelfMountingBar')")) == {LAB + "ShelfMountingBar_0"}
    assert ids(q("instance_of(X, shop:'HangingProduct')")) == {LAB + "HealingSalve_0"}
    assert ids(q("instance_of(X, shop:'ShoppingBasket')")) == {LAB + "ShoppingBasket_0"}
    assert ids(q("instance_of(X, shop:'Table')")) == {LAB + "Table_0"}
    assert ids(q("instance_of(X, nrp:'Robot')")) == {LAB + "UR5eRobotiq_0"}
    assert ids(q(f"holds('{LAB}HealingSalve_0', nrp:hasHole, X)")) == {LAB + "HealingSalve_0_hole"}
    # features, with their classes
    assert ids(q(f"holds('{LAB}HealingSalve_0', nrp:hasFeature, X), instance_of(X, soma:'RelevantPart')")) \
        == {LAB + "HealingSalve_0_hole", LAB + "HealingSalve_0_grasp"}
    assert ids(q(f"holds('{LAB}ShelfMountingBar_0', nrp:hasTip, X), instance_of(X, nrp:'Tip')")) \
        == {LAB + "ShelfMountingBar_0_tip"}
    (a,) = q(f"holds('{LAB}HealingSalve_0', nrp:hasSize, S)")
    assert [float(x) for x in a["S"].split()] == pytest.approx(E.VARIANTS["healingsalve"].size)


def test_kb_robot_structure(clean_kb):
    load_scene(clean_kb, "lab")
    a = clean_kb.query_one(
        "instance_of(Rb, nrp:'UR5eRobotiq'), holds(Rb, nrp:hasArm, A), instance_of(A, nrp:'UR5e'), "
        "holds(Rb, nrp:hasGripper, G), instance_of(G, nrp:'Robotiq2F85'), instance_of(G, soma:'Gripper'), "
        "holds(G, nrp:hasTCPName, T), holds(G, nrp:hasMaxOpening, W), holds(A, nrp:hasFrameName, AF)")
    assert a is not None
    assert a["T"] == "tcp" and a["W"] == pytest.approx(0.085) and a["AF"] == R.BASE_BODY
    fingers = clean_kb.query(f"holds('{a['G']}', nrp:hasFinger, F), instance_of(F, soma:'Finger'), "
                             "holds(F, nrp:hasFrameName, N)")
    assert sorted(f["N"] for f in fingers) == sorted(R.GRIPPER_FINGER_BODIES)
    # dul:hasPart is implied by the subproperties
    assert clean_kb.ask(f"holds('{a['Rb']}', dul:hasPart, '{a['G']}')")


def test_kb_finds_supermarket_individuals(clean_kb):
    scene = load_scene(clean_kb, "supermarket")
    q = clean_kb.query
    bars = ids(q("instance_of(X, nrp:'Hook')"))
    assert bars == {SM + f"ShelfMountingBar_{i}" for i in range(5)}
    assert ids(q(f"holds('{SM}Shelf_0', dul:hasPart, X), instance_of(X, shop:'ShelfMountingBar')")) == bars
    assert ids(q("instance_of(X, shop:'ShelfBoard')")) == {SM + "ShelfBoard_0"}
    products = ids(q("instance_of(X, shop:'Product')"))
    assert len(products) >= 4
    for cls in ("HealingSalve", "HangingDummy", "BatteryPack"):
        assert ids(q(f"instance_of(X, shop:'{cls}')")) & products
    # every product has a hole and a grasp point site
    for p in products:
        feats = ids(q(f"holds('{p}', nrp:hasFeature, X)"))
        assert {scene.individuals[f].kind for f in feats} == {"site"} and len(feats) == 2
    # five bars at different heights
    heights = [scene.pose(b)[2] for b in bars]
    assert len({round(z, 3) for z in heights}) == 5
    # both scenes loaded at once: separate graphs and namespaces
    load_scene(clean_kb, "lab")
    assert len(ids(q("instance_of(X, nrp:'Hook')"))) == 6


# ------------------------------------------------------------------ feature poses
def bar_segment(scene: Scene, bar: str) -> tuple[np.ndarray, np.ndarray]:
    """The world end points of a bar's capsule axis."""
    m, d = scene.model, scene.data
    gid = m.geom(scene.individuals[scene.iri(bar)].frame + "_geom").id
    c, axis, half = d.geom_xpos[gid], d.geom_xmat[gid].reshape(3, 3)[:, 2], m.geom_size[gid][1]
    return c - half * axis, c + half * axis


def point_box_distance(m, d, gid, p) -> float:
    local = d.geom_xmat[gid].reshape(3, 3).T @ (p - d.geom_xpos[gid])
    return float(np.linalg.norm(np.maximum(np.abs(local) - m.geom_size[gid], 0.0)))


def shelf_distance(scene: Scene, p) -> float:
    m, d = scene.model, scene.data
    shelf = m.body("Shelf_0").id
    return min(point_box_distance(m, d, g, p) for g in range(m.ngeom) if m.geom_bodyid[g] == shelf)


@pytest.mark.parametrize("name", ["lab", "supermarket"])
def test_bar_tip_at_free_end(clean_kb, name):
    scene = load_scene(clean_kb, name)
    bars = scene.of_type(SHOP + "ShelfMountingBar")
    assert len(bars) == (1 if name == "lab" else 5)
    for bar in bars:
        tip = scene.pose(bar + "_tip")[:3]
        a, b = bar_segment(scene, bar)
        near, far = (a, b) if shelf_distance(scene, a) < shelf_distance(scene, b) else (b, a)
        assert shelf_distance(scene, near) < 1e-3            # the root is in the shelf's wall
        assert np.linalg.norm(tip - far) < 1e-6               # the tip is the other end ...
        assert shelf_distance(scene, tip) > 0.15              # ... free, sticking out
        assert np.linalg.norm(tip - scene.pose(bar)[:3]) == pytest.approx(E.BAR_LENGTH, abs=1e-6)
    if name == "lab":
        a, b = bar_segment(scene, bars[0])
        assert a[2] == pytest.approx(b[2], abs=1e-9)          # horizontal
        assert scene.pose(bars[0])[2] - scene.pose("Table_0")[2] > 0.2


def test_lab_product_features(clean_kb):
    scene = load_scene(clean_kb, "lab")
    p = scene.iri("HealingSalve_0")
    v = E.VARIANTS["healingsalve"]
    P = pose_to_matrix(scene.pose(p))
    hole = (np.linalg.inv(P) @ pose_to_matrix(scene.pose(p + "_hole")))[:3, 3]
    grasp = (np.linalg.inv(P) @ pose_to_matrix(scene.pose(p + "_grasp")))[:3, 3]
    # in the product frame (z = up along the product): the hole is above the box, in the tab
    box_top = v.box_center_z + v.box[2] / 2
    assert hole[2] > box_top and hole[2] < v.size[2] / 2
    assert grasp[2] < hole[2] and abs(grasp[2] - v.box_center_z) < 1e-6
    assert np.allclose(hole[:2], 0, atol=1e-9) and np.allclose(grasp[:2], 0, atol=1e-9)
    # the product lies on its back (thickness axis down) inside the basket
    assert P[2, 1] < -0.99
    interior = scene.model.site("ShoppingBasket_0_interior").id
    local = scene.data.site_xmat[interior].reshape(3, 3).T @ (P[:3, 3] - scene.data.site_xpos[interior])
    assert (np.abs(local) < scene.model.site_size[interior]).all()


def test_supermarket_hanging_product(clean_kb):
    scene = load_scene(clean_kb, "supermarket")
    m, d = scene.model, scene.data
    hanging = [p for p in scene.of_type(SHOP + "HealingSalve") + scene.of_type(SHOP + "HangingDummy")
               + scene.of_type(SHOP + "BatteryPack") if scene.frame_matrix(p)[2, 2] > 0.99]
    assert len(hanging) == 1
    p = hanging[0]
    hole = scene.pose(p + "_hole")[:3]
    assert hole[2] > scene.pose(p)[2] + 0.02                   # the hole is above the product
    # ... and a bar passes through it: the hole is on some bar's axis, between root and tip
    best = min(scene.of_type(SHOP + "ShelfMountingBar"),
               key=lambda b: np.linalg.norm(np.cross(*[x - hole for x in bar_segment(scene, b)])))
    a, b = bar_segment(scene, best)
    axis = (b - a) / np.linalg.norm(b - a)
    t = np.dot(hole - a, axis)
    assert 0.02 < t < np.linalg.norm(b - a) - 0.02
    assert np.linalg.norm(hole - (a + t * axis)) < E.HOLE_H / 2
    # one product lies on the table, some in the basket
    interior = m.site("ShoppingBasket_0_interior").id
    in_basket = []
    on_table = []
    for prod in scene.of_type(SHOP + "HealingSalve") + scene.of_type(SHOP + "HangingDummy") + \
            scene.of_type(SHOP + "BatteryPack"):
        pos = scene.pose(prod)[:3]
        local = d.site_xmat[interior].reshape(3, 3).T @ (pos - d.site_xpos[interior])
        if (np.abs(local) < m.site_size[interior]).all():
            in_basket.append(prod)
        elif abs(pos[2] - scene.pose("Table_0")[2] - 0.02) < 0.02:
            on_table.append(prod)
    assert len(in_basket) >= 2 and len(on_table) >= 1


# ------------------------------------------------------------------ robot
@pytest.mark.parametrize("name", ["lab", "supermarket"])
def test_robot_base_pose_matches_kinematics(clean_kb, kin, name):
    scene = load_scene(clean_kb, name)
    assert scene.robot == scene.iri("UR5eRobotiq_0")
    base = pose_to_matrix(scene.robot_base_pose)
    fk = kin.fk(R.HOME_Q)[0]
    tcp = R.site_pose(scene.model, scene.data, R.TCP_SITE)
    assert np.allclose(base @ fk, tcp, atol=1e-6)


def test_lab_reachability(clean_kb, kin):
    scene = load_scene(clean_kb, "lab")
    product, bar = scene.iri("HealingSalve_0"), scene.iri("ShelfMountingBar_0")
    grasp = grasp_tcp_pose(scene, product)
    assert np.allclose(grasp[:3], scene.pose(product + "_grasp")[:3])
    assert quat_mat(grasp)[2, 2] < -0.999                     # top-down: the approach axis points down
    prehang = prehang_tcp_pose(scene, product, bar, standoff=0.05)
    Tp = pose_to_matrix(prehang)
    tip, root = scene.pose(bar + "_tip")[:3], scene.pose(bar)[:3]
    along = (tip - root) / np.linalg.norm(tip - root)
    # approach towards the wall along the bar; the hole (above the grasp point) 5 cm before the tip
    assert np.allclose(Tp[:3, 2], -along, atol=1e-9)
    v = E.VARIANTS["healingsalve"]
    assert np.allclose(Tp[:3, 3] + (v.hole_z - v.box_center_z) * np.array([0, 0, 1]), tip + 0.05 * along,
                       atol=1e-9)
    targets = {"grasp": grasp, "pre-grasp": grasp_tcp_pose(scene, product, 0.10), "pre-hang": prehang}
    # and each still reachable 10 cm further out from the robot (comfortably reachable)
    for label, pose in targets.items():
        T = pose_to_matrix(scene.to_robot(pose))
        out = T.copy()
        radial = np.array([T[0, 3], T[1, 3], 0]) / np.linalg.norm(T[:2, 3])
        out[:3, 3] += 0.10 * radial
        res = kin.ik(np.stack([T, out]), seeds=8)
        assert res.success.all(), (label, res.pos_err, res.rot_err)
        # the solution is the pose in the world
        world = pose_to_matrix(scene.robot_base_pose) @ kin.fk(res.q[:1])[0]
        assert np.allclose(world[:3, 3], pose[:3], atol=1e-4)
        if label != "grasp":   # at the grasp the fingertips go below the product's middle
            from nrp.sim.scenes.build_scenes import robot_contacts

            assert robot_contacts(scene, res.q[0]) == [], label


@pytest.mark.parametrize("name", ["lab", "supermarket"])
def test_products_at_rest_with_robot_at_home(clean_kb, name):
    scene = load_scene(clean_kb, name)
    m, d = scene.model, scene.data
    products = [i for i in scene.individuals if any(t.startswith(SHOP) and
                                                    t[len(SHOP):] in ("HealingSalve", "HangingDummy", "BatteryPack")
                                                    for t in scene.individuals[i].types)]
    before = {p: scene.pose(p) for p in products}
    d.ctrl[R.arm_actuator_indices(m)] = R.HOME_Q
    d.ctrl[m.actuator(R.GRIPPER_ACTUATOR_NAME).id] = R.GRIPPER_OPEN
    steps = int(round(1.0 / m.opt.timestep))
    for _ in range(steps):
        mujoco.mj_step(m, d)
    assert d.time == pytest.approx(1.0, abs=m.opt.timestep)
    assert np.isfinite(d.qpos).all() and not any(w.number for w in d.warning)
    assert np.allclose(d.qpos[R.arm_qpos_indices(m)], R.HOME_Q, atol=2e-3)
    for p in products:
        after = scene.pose(p)
        assert np.linalg.norm(after[:3] - before[p][:3]) < 1e-3, p
        assert abs(np.dot(after[3:], before[p][3:])) > np.cos(0.01 / 2), p
        j = m.joint(scene.individuals[p].frame + "_free").dofadr[0]
        assert np.abs(d.qvel[j:j + 6]).max() < 1e-3, p
    if name == "lab":
        interior = m.site("ShoppingBasket_0_interior").id
        pos = scene.pose(products[0])[:3]
        local = d.site_xmat[interior].reshape(3, 3).T @ (pos - d.site_xpos[interior])
        assert (np.abs(local) < m.site_size[interior]).all()
    scene.reset()
    assert scene.data.time == 0.0 and np.allclose(scene.pose(products[0]), before[products[0]])


# ------------------------------------------------------------------ errors
@pytest.fixture
def broken(tmp_path):
    """A copy of the lab scene in tmp_path and a helper to edit one of its files."""
    for suffix in (".xml", ".ttl"):
        shutil.copy(SCENE_DIR / f"lab{suffix}", tmp_path / f"lab{suffix}")

    def edit(suffix: str, old: str, new: str, count: int = 1) -> Path:
        path = tmp_path / f"lab{suffix}"
        text = path.read_text()
        assert old in text, old
        path.write_text(text.replace(old, new, count))
        return path

    edit.dir = tmp_path
    return edit


def assert_fails(kb, target, *fragments):
    before = kb.graphs()
    with pytest.raises(SceneError) as info:
        load_scene(kb, target)
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, message
    assert kb.graphs() == before                # the knowledge base is unchanged
    assert "scene/lab" not in kb.graphs()
    return info.value


def test_copy_loads(clean_kb, broken):
    scene = load_scene(clean_kb, broken.dir / "lab.ttl")
    assert scene.xml_path == broken.dir / "lab.xml" and "scene/lab" in clean_kb.graphs()
    load_scene(clean_kb, broken.dir / "lab.xml")


def test_error_feature_site_missing(clean_kb, broken):
    broken(".xml", 'site name="HealingSalve_0_hole"', 'site name="HealingSalve_0_hool"')
    err = assert_fails(clean_kb, broken.dir / "lab.xml",
                       "lab.ttl: scene:HealingSalve_0_hole: site 'HealingSalve_0_hole' is not in lab.xml")
    assert err.file.name == "lab.ttl" and len(err.problems) == 1


def test_error_unknown_type(clean_kb, broken):
    broken(".ttl", "a shop:HealingSalve ;", "a shop:HealingSalf ;")
    assert_fails(clean_kb, broken.dir / "lab.ttl",
                 "lab.ttl: scene:HealingSalve_0: type shop:HealingSalf is not a class the knowledge base knows")


def test_error_body_missing(clean_kb, broken):
    broken(".ttl", 'nrp:hasFrameName "ShoppingBasket_0"', 'nrp:hasFrameName "Basket_9"')
    assert_fails(clean_kb, broken.dir / "lab.ttl", "lab.ttl: scene:ShoppingBasket_0: body 'Basket_9' is not in lab.xml")


def test_error_individual_not_in_mjcf(clean_kb, broken):
    broken(".ttl", "scene:Table_0\n", 'scene:Stool_0 a shop:Table ; nrp:hasFrameName "Stool_0" .\n\nscene:Table_0\n')
    assert_fails(clean_kb, broken.dir / "lab.ttl", "lab.ttl: scene:Stool_0: body 'Stool_0' is not in lab.xml")


def test_error_no_frame_name(clean_kb, broken):
    broken(".ttl", 'a shop:Table ;\n    nrp:hasFrameName "Table_0" .', "a shop:Table .")
    assert_fails(clean_kb, broken.dir / "lab.ttl", "lab.ttl: scene:Table_0: no frame name (nrp:hasFrameName)")


def test_error_malformed_turtle(clean_kb, broken):
    path = broken.dir / "lab.ttl"
    lines = path.read_text().splitlines()
    n = lines.index("scene:Table_0") + 1          # 1-based line of "scene:Table_0"
    broken(".ttl", "scene:Table_0\n", "scene:Table_0 shop:Table shop:Table shop:Table .\nscene:Table_1\n")
    err = assert_fails(clean_kb, path, "lab.ttl: line ", "malformed Turtle")
    line = int(re.search(r"line (\d+)", str(err)).group(1))
    assert line in (n, n + 1)


def test_error_missing_files(clean_kb, broken):
    (broken.dir / "lab.ttl").unlink()
    assert_fails(clean_kb, broken.dir / "lab.xml", "lab.ttl: no such file")
    shutil.copy(SCENE_DIR / "lab.ttl", broken.dir / "lab.ttl")
    (broken.dir / "lab.xml").unlink()
    assert_fails(clean_kb, broken.dir / "lab.ttl", "lab.xml: no such file")
    assert_fails(clean_kb, "no_such_scene", "no_such_scene.xml: no such file")


def test_error_bad_mjcf(clean_kb, broken):
    broken(".xml", "<worldbody>", "<worldbody><bogus/>")
    assert_fails(clean_kb, broken.dir / "lab.xml", "lab.xml: MJCF does not load")


def test_error_keeps_loaded_scene(clean_kb, broken):
    load_scene(clean_kb, "lab")
    before = clean_kb.graphs()
    broken(".ttl", "a shop:HealingSalve ;", "a shop:HealingSalf ;")
    with pytest.raises(SceneError):
        load_scene(clean_kb, broken.dir / "lab.ttl")
    assert clean_kb.graphs() == before
    assert clean_kb.ask(f"instance_of('{LAB}HealingSalve_0', shop:'HealingSalve')")
