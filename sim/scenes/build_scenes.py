"""Build the robot workcell scenes of ``sim/scenes/``: an MJCF model and a semantic map each.

Run ``.venv/bin/python -m nrp.sim.scenes.build_scenes`` to (re)write ``lab.xml`` + ``lab.ttl`` and
``supermarket.xml`` + ``supermarket.ttl`` next to this file; ``--check`` also loads them into
a knowledge base and prints the robot's reachability (IK) of the scene's targets.

The models are built with ``mujoco.MjSpec``: furniture here, the products with the product
builder of :mod:`nrp.sim.demo_env` (hanging tab whose hole a bar passes through) and the robot
with :func:`nrp.sim.robot.attach_robot`, under a body named after the robot individual at its
mount frame (the frame of :mod:`nrp.sim.kinematics`). The written ``.xml`` is self-contained.
MJCF bodies and sites are named after the individuals of the map (body ``HealingSalve_0``,
sites ``HealingSalve_0_hole``, ``HealingSalve_0_grasp``, ``ShelfMountingBar_0_tip``).

Frames: world z up, metres. A bar's frame is at its root on the wall, the bar extends along
the frame's -y (as in :mod:`nrp.sim.demo_env`). A product's frame is the centre of its bounding
box, x = width, y = thickness (the hole's axis), z = height (tab on top); "lying" means on
its back (thickness axis down, tab horizontal).

Layouts (the demonstration environment has its shelf at +y with a table in front of it;
these differ):

``lab``
    a table (top centre (0, 0, 0.75), 1.1 m x 0.7 m), the robot on a pedestal at the table's
    -y side (mount (0, -0.52, 0.75), facing +y), a shopping basket on the table at
    (-0.22, 0.02) with one healing salve lying in it, and a small display panel (``Shelf_0``)
    at the back of the table carrying ONE horizontal mounting bar at height 1.05 m that
    points at the robot (root (0.22, 0.26, 1.05), tip (0.22, 0.06, 1.05)).
``supermarket``
    a shelf against a wall at +x (front face x = 0.80) with a board at 0.63 m and FIVE
    mounting bars pointing -x at heights 0.95..1.30 m (a battery pack hangs on one), the
    robot on a pedestal in front of it (mount (0.0, 0.0, 0.80), facing +x), a table at -y
    with a basket (a healing salve and a battery pack lying in it) and a hanging dummy lying
    on the table; a second healing salve hangs on the lowest-but-one bar.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from nrp.formats.namespaces import SCENE_NS
from nrp.kb.bridge import KnowledgeBase
from nrp.sim import robot as R
from nrp.sim.demo import env as E
from nrp.sim.geometry import axis_angle_quat, pose_to_matrix, quat_mul, robot_bodies, rotate, wxyz_to_xyzw
from nrp.sim.kinematics import Kinematics
from nrp.sim.scene import grasp_tcp_pose, load_scene, prehang_tcp_pose

SCENE_DIR = Path(__file__).resolve().parent

#: contact parameters of the demonstration environment (its default geom class)
CONTACT = dict(friction=[1.0, 0.005, 0.0001], solref=[0.004, 1.0], solimp=[0.95, 0.99, 0.001, 0.5, 2.0])
FURNITURE_RGBA = [0.55, 0.45, 0.35, 1.0]
BASKET_RGBA = [0.2, 0.6, 0.3, 1.0]
BAR_RGBA = [0.7, 0.7, 0.75, 1.0]
PEDESTAL_RGBA = [0.3, 0.3, 0.32, 1.0]
ROBOT_ID = "UR5eRobotiq_0"

BOX = mujoco.mjtGeom.mjGEOM_BOX
CAPSULE = mujoco.mjtGeom.mjGEOM_CAPSULE


# ------------------------------------------------------------------ small math
def lying_quat(yaw_deg: float = 0.0) -> np.ndarray:
    """A product lying on its back (thickness axis down), tab towards +y rotated by yaw."""
    return quat_mul(axis_angle_quat([0, 0, 1], math.radians(yaw_deg)), axis_angle_quat([1, 0, 0], -math.pi / 2))


def bar_quat(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """Bar frame: the demo's bar orientation (``-y`` along the bar, tip up by ``pitch``), yawed."""
    return quat_mul(axis_angle_quat([0, 0, 1], math.radians(yaw_deg)), E.bar_quat_wxyz(pitch_deg))


def _num(x: float) -> str:
    return repr(round(float(x), 6) + 0.0)


# ------------------------------------------------------------------ semantic map
@dataclass
class Entry:
    local: str
    types: list[str]
    frame: str | None
    props: list[tuple[str, str]] = field(default_factory=list)


class SemanticMap:
    """The individuals of a scene, written as Turtle (prefix ``scene:``)."""

    def __init__(self, name: str, comment: str):
        self.name = name
        self.comment = comment
        self.entries: dict[str, Entry] = {}

    def add(self, local: str, types: str | list[str], frame: str | None, *props: tuple[str, str]) -> Entry:
        if local in self.entries:
            raise ValueError(f"duplicate individual {local}")
        entry = Entry(local, [types] if isinstance(types, str) else list(types), frame, list(props))
        self.entries[local] = entry
        return entry

    def link(self, subject: str, prop: str, obj: str) -> None:
        self.entries[subject].props.append((prop, f"scene:{obj}"))

    @staticmethod
    def text(value: str) -> str:
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'

    @staticmethod
    def double(value: float) -> str:
        return f'"{_num(value)}"^^xsd:double'

    @staticmethod
    def numbers(values) -> str:
        return '"' + " ".join(_num(v) for v in values) + '"'

    def turtle(self) -> str:
        ns = f"{SCENE_NS}{self.name}#"
        out = [
            f"# Semantic map of the nrp scene '{self.name}' (model: {self.name}.xml).",
            "# Generated by sim/scenes/build_scenes.py -- edit that script, not this file.",
            "# Every individual names its MJCF frame with nrp:hasFrameName: features are sites,",
            "# everything else is a body.",
            "",
            "@prefix rdf:  <http://www.w3.org/1999/02/22-rdf-syntax-ns#> .",
            "@prefix rdfs: <http://www.w3.org/2000/01/rdf-schema#> .",
            "@prefix owl:  <http://www.w3.org/2002/07/owl#> .",
            "@prefix xsd:  <http://www.w3.org/2001/XMLSchema#> .",
            "@prefix dul:  <http://www.ontologydesignpatterns.org/ont/dul/DUL.owl#> .",
            "@prefix soma: <http://www.ease-crc.org/ont/SOMA.owl#> .",
            "@prefix nrp:  <http://w3id.org/nrp/robot#> .",
            "@prefix shop: <http://w3id.org/nrp/shop#> .",
            f"@prefix scene: <{ns}> .",
            "",
            f"<{SCENE_NS}{self.name}> a owl:Ontology ;",
            f"    rdfs:label {self.text('nrp scene ' + self.name)} ;",
            f"    rdfs:comment {self.text(self.comment)} .",
        ]
        for e in self.entries.values():
            lines = [f"a {', '.join(e.types)}"]
            if e.frame is not None:
                lines.append(f"nrp:hasFrameName {self.text(e.frame)}")
            lines += [f"{p} {o}" for p, o in e.props]
            out.append("")
            out.append(f"scene:{e.local}\n    " + " ;\n    ".join(lines) + " .")
        return "\n".join(out) + "\n"


# ------------------------------------------------------------------ builder
@dataclass
class ProductPlacement:
    pid: str
    variant: E.Variant
    pos: np.ndarray
    quat: np.ndarray            # wxyz


class SceneBuilder:
    """An ``MjSpec`` under construction plus the semantic map of what is put into it."""

    def __init__(self, name: str, comment: str):
        self.name = name
        self.spec = spec = mujoco.MjSpec()
        spec.modelname = f"nrp-{name}"
        R.set_recommended_options(spec, timestep=E.TIMESTEP)
        spec.compiler.degree = False
        spec.memory = 16 * 1024 * 1024
        spec.visual.global_.offwidth = 640
        spec.visual.global_.offheight = 480
        spec.worldbody.add_light(name="sun", pos=[0, 0, 3], dir=[0.2, 0.3, -1],
                                 type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, diffuse=[0.7, 0.7, 0.7])
        spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[4, 4, 0.1],
                                rgba=[0.8, 0.8, 0.8, 1], **CONTACT)
        self.map = SemanticMap(name, comment)
        self.map.add("Floor_0", "shop:Floor", "world")
        self.products: list[ProductPlacement] = []
        self.model: mujoco.MjModel | None = None

    # --------------------------------------------------------------- helpers
    @staticmethod
    def box(body, name: str, half, pos, rgba, **kw):
        return body.add_geom(name=name, type=BOX, size=list(half), pos=list(pos), rgba=list(rgba),
                             **{**CONTACT, **kw})

    def table(self, tid: str, top_centre, half_xy) -> None:
        """A table: frame at the centre of the top surface."""
        x, y, z = top_centre
        hx, hy = half_xy
        body = self.spec.worldbody.add_body(name=tid, pos=[x, y, z])
        self.box(body, f"{tid}_top", (hx, hy, 0.02), (0, 0, -0.02), FURNITURE_RGBA)
        leg = (z - 0.04) / 2
        for k, (sx, sy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
            self.box(body, f"{tid}_leg_{k}", (0.025, 0.025, leg),
                     (sx * (hx - 0.05), sy * (hy - 0.05), -0.04 - leg), FURNITURE_RGBA)
        self.map.add(tid, "shop:Table", tid)

    def basket(self, bid: str, pos, inner_half_xy, wall_h: float, th: float = 0.005, yaw_deg: float = 0.0):
        """An open basket of thin walls: frame at the centre of the bottom's underside."""
        ix, iy = inner_half_xy
        body = self.spec.worldbody.add_body(name=bid, pos=list(pos), quat=axis_angle_quat([0, 0, 1],
                                                                                    math.radians(yaw_deg)))
        self.box(body, f"{bid}_bottom", (ix + th, iy + th, th / 2), (0, 0, th / 2), BASKET_RGBA)
        self.box(body, f"{bid}_wall_px", (th / 2, iy + th, wall_h / 2), (ix + th / 2, 0, th + wall_h / 2), BASKET_RGBA)
        self.box(body, f"{bid}_wall_nx", (th / 2, iy + th, wall_h / 2), (-ix - th / 2, 0, th + wall_h / 2), BASKET_RGBA)
        self.box(body, f"{bid}_wall_py", (ix, th / 2, wall_h / 2), (0, iy + th / 2, th + wall_h / 2), BASKET_RGBA)
        self.box(body, f"{bid}_wall_ny", (ix, th / 2, wall_h / 2), (0, -iy - th / 2, th + wall_h / 2), BASKET_RGBA)
        # the inner volume, for containment checks (no collision, invisible by default)
        body.add_site(name=f"{bid}_interior", type=BOX, size=[ix, iy, wall_h / 2], pos=[0, 0, th + wall_h / 2],
                      rgba=[0.2, 0.6, 0.3, 0.1], group=4)
        self.map.add(bid, "shop:ShoppingBasket", bid)
        return np.asarray(pos, float) + np.array([0, 0, th])      # world point at the inner floor's centre

    def bar(self, bar_id: str, root, yaw_deg: float, pitch_deg: float = 0.0, parent=None,
            length: float = E.BAR_LENGTH, radius: float = E.BAR_RADIUS):
        """A mounting bar: frame at its root, extending along the frame's -y; tip site at the free end."""
        body = (parent or self.spec.worldbody).add_body(name=bar_id, pos=list(root), quat=bar_quat(yaw_deg, pitch_deg))
        body.add_geom(name=f"{bar_id}_geom", type=CAPSULE, fromto=[0, 0.002, 0, 0, -length, 0], size=[radius, 0, 0],
                      rgba=BAR_RGBA, condim=6, friction=[0.8, 0.01, 0.002], solref=CONTACT["solref"],
                      solimp=CONTACT["solimp"])
        body.add_site(name=f"{bar_id}_tip", pos=[0, -length, 0], size=[0.004, 0, 0], rgba=[1, 0, 0, 1])
        self.map.add(bar_id, "shop:ShelfMountingBar", bar_id)
        self.map.add(f"{bar_id}_tip", "nrp:Tip", f"{bar_id}_tip")
        self.map.link(bar_id, "nrp:hasTip", f"{bar_id}_tip")
        return body

    def bar_point(self, root, yaw_deg: float, pitch_deg: float, s: float) -> np.ndarray:
        """World point on a bar's axis at distance ``s`` from its root."""
        return np.asarray(root, float) + s * rotate(bar_quat(yaw_deg, pitch_deg), [0, -1, 0])

    def product(self, variant: str, index: int, pos, quat_wxyz_) -> str:
        v = E.VARIANTS[variant]
        pid = f"{v.name}_{index}"
        self.products.append(ProductPlacement(pid, v, np.asarray(pos, float), np.asarray(quat_wxyz_, float)))
        self.map.add(pid, v.type, pid, ("nrp:hasSize", SemanticMap.numbers(v.size)))
        for feat, ftype, prop in (("hole", "nrp:Hole", "nrp:hasHole"),
                                  ("grasp", "nrp:GraspPoint", "nrp:hasGraspPoint")):
            self.map.add(f"{pid}_{feat}", ftype, f"{pid}_{feat}")
            self.map.link(pid, prop, f"{pid}_{feat}")
        return pid

    def lying_product(self, variant: str, index: int, xy, surface_z: float, yaw_deg: float = 0.0) -> str:
        """A product lying on its back on the surface at height ``surface_z`` (touching it: at rest)."""
        v = E.VARIANTS[variant]
        return self.product(variant, index, [xy[0], xy[1], surface_z + v.box[1] / 2], lying_quat(yaw_deg))

    def hanging_product(self, variant: str, index: int, root, yaw_deg: float, pitch_deg: float, s: float) -> str:
        """A product hanging upright from a bar, ``s`` from its root, the top of its hole on the bar."""
        v = E.VARIANTS[variant]
        p = self.bar_point(root, yaw_deg, pitch_deg, s)
        top_of_hole = v.hole_z + E.HOLE_H / 2
        # product +y (hole axis) along the bar towards the wall: the bar's +y, levelled
        return self.product(variant, index, p + np.array([0, 0, E.BAR_RADIUS - top_of_hole]),
                            axis_angle_quat([0, 0, 1], math.radians(yaw_deg)))

    def pedestal(self, pid: str, centre_xy, half_xy, height: float) -> None:
        body = self.spec.worldbody.add_body(name=pid, pos=[centre_xy[0], centre_xy[1], 0])
        self.box(body, f"{pid}_column", (half_xy[0], half_xy[1], height / 2), (0, 0, height / 2), PEDESTAL_RGBA)
        self.map.add(pid, "soma:DesignedFurniture", pid)

    def robot(self, pos, yaw_deg: float) -> None:
        """The UR5e + 2F-85 with its mount frame at ``pos`` (mount +x -- the home pose's side -- at ``yaw``)."""
        q = axis_angle_quat([0, 0, 1], math.radians(yaw_deg))
        mount = self.spec.worldbody.add_body(name=ROBOT_ID, pos=list(pos), quat=q)
        R.attach_robot(self.spec, base_pose=None, parent=mount)
        m = self.map
        m.add(ROBOT_ID, "nrp:UR5eRobotiq", ROBOT_ID, ("nrp:hasTCPName", m.text(R.TCP_SITE)))
        m.add("UR5e_0", "nrp:UR5e", R.BASE_BODY)
        m.add("Robotiq2F85_0", "nrp:Robotiq2F85", R.GRIPPER_BASE_BODY, ("nrp:hasTCPName", m.text(R.TCP_SITE)),
              ("nrp:hasMaxOpening", m.double(R.GRIPPER_MAX_OPENING)))
        m.link(ROBOT_ID, "nrp:hasArm", "UR5e_0")
        m.link(ROBOT_ID, "nrp:hasGripper", "Robotiq2F85_0")
        for side, body in zip(("Left", "Right"), R.GRIPPER_FINGER_BODIES):
            m.add(f"Robotiq2F85_0_{side}Finger", "nrp:GripperFinger", body)
            m.link("Robotiq2F85_0", "nrp:hasFinger", f"Robotiq2F85_0_{side}Finger")

    # --------------------------------------------------------------- finish
    def _attach_products(self) -> None:
        if not self.products:
            return
        body_xml = "".join(E._product_xml(p.pid, p.variant) for p in self.products)
        fragment = mujoco.MjSpec.from_string(
            '<mujoco><default><geom friction="1 0.005 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"/>'
            '<default class="tab"><geom/></default></default>'
            f"<worldbody>{body_xml}</worldbody></mujoco>")
        fragment.default.name = "products"
        for p in self.products:
            b = fragment.body(p.pid)
            b.pos = p.pos.tolist()
            b.quat = (p.quat / np.linalg.norm(p.quat)).tolist()
        self.spec.attach(fragment, frame=self.spec.worldbody.add_frame(), prefix="")

    def compile(self) -> mujoco.MjModel:
        self._attach_products()
        self.model = self.spec.compile()
        # (the robot's 'home' keyframe: arm at HOME_Q, gripper open, everything else at qpos0)
        for e in self.map.entries.values():
            if e.frame is not None and e.frame != "world":
                if (mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, e.frame) < 0
                        and mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, e.frame) < 0):
                    raise RuntimeError(f"{self.name}: {e.local}: no MJCF frame {e.frame!r}")
        return self.model

    def relative_poses(self) -> None:
        """Add ``nrp:hasRelativePose`` (site pose in its body frame) to every feature."""
        m = self.model
        for e in self.map.entries.values():
            sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, e.frame) if e.frame else -1
            if sid >= 0:
                q = wxyz_to_xyzw(m.site_quat[sid])
                e.props.append(("nrp:hasRelativePose", SemanticMap.numbers([*m.site_pos[sid], *q])))

    def write(self, directory: Path = SCENE_DIR) -> tuple[Path, Path]:
        if self.model is None:
            self.compile()
        self.relative_poses()
        directory.mkdir(parents=True, exist_ok=True)
        xml_path = directory / f"{self.name}.xml"
        ttl_path = directory / f"{self.name}.ttl"
        # to_xml writes 6 significant digits; keep the timestep exact (an integer number of
        # steps per 30 Hz sample, as in the demonstration environment)
        xml = re.sub(r'timestep="[^"]*"', f'timestep="{self.spec.option.timestep!r}"', self.spec.to_xml(), count=1)
        xml = exact_keyframes(xml, self.model)
        header = (f"<!-- nrp scene '{self.name}' (semantic map: {self.name}.ttl).\n"
                  "     Generated by sim/scenes/build_scenes.py -- edit that script, not this file. -->\n")
        xml_path.write_text(header + xml)
        ttl_path.write_text(self.map.turtle())
        check_roundtrip(self.model, xml_path)
        return xml_path, ttl_path


def exact_keyframes(xml: str, model: mujoco.MjModel) -> str:
    """Rewrite the keyframes' qpos / ctrl with full precision (``to_xml`` keeps 6 digits,
    which would put the robot's home pose 4e-6 rad off ``HOME_Q``)."""
    def fmt(values) -> str:
        return " ".join(re.sub(r"\.0$", "", repr(float(x))) for x in values)

    for k in range(model.nkey):
        name = model.key(k).name
        match = re.search(rf'<key name="{re.escape(name)}"[^>]*/>', xml)
        if match is None:
            raise RuntimeError(f"keyframe {name!r} not found in the written MJCF")
        element = match.group(0)
        element = re.sub(r'qpos="[^"]*"', f'qpos="{fmt(model.key_qpos[k])}"', element)
        element = re.sub(r'ctrl="[^"]*"', f'ctrl="{fmt(model.key_ctrl[k])}"', element)
        xml = xml[:match.start()] + element + xml[match.end():]
    return xml


def check_roundtrip(model: mujoco.MjModel, xml_path: Path, tol: float = 2e-5) -> None:
    """The written MJCF compiles to the same model (names, sizes, initial state) within ``tol``."""
    again = mujoco.MjModel.from_xml_path(str(xml_path))
    for attr in ("nbody", "ngeom", "nsite", "njnt", "nq", "nv", "nu", "nkey"):
        if getattr(model, attr) != getattr(again, attr):
            raise RuntimeError(f"{xml_path.name}: {attr} {getattr(again, attr)} != {getattr(model, attr)}")
    if not np.array_equal(model.key_qpos, again.key_qpos) or not np.array_equal(model.key_ctrl, again.key_ctrl):
        raise RuntimeError(f"{xml_path.name}: the keyframes are not exact")
    if model.opt.timestep != again.opt.timestep:
        raise RuntimeError(f"{xml_path.name}: timestep {again.opt.timestep!r} != {model.opt.timestep!r}")
    for attr in ("qpos0", "body_pos", "body_quat", "body_mass", "geom_size", "site_pos", "jnt_range",
                 "actuator_ctrlrange"):
        a, b = getattr(model, attr), getattr(again, attr)
        if not np.allclose(a, b, atol=tol, rtol=1e-5):
            raise RuntimeError(f"{xml_path.name}: {attr} differs after writing by {np.abs(a - b).max():.3g}")


# ------------------------------------------------------------------ the scenes
LAB_TABLE = (0.0, 0.0, 0.75)
LAB_TABLE_HALF = (0.55, 0.35)
LAB_ROBOT = (0.0, -0.52, 0.75)          # mount frame position; yaw 90 deg: the robot faces +y
LAB_ROBOT_YAW = 90.0
LAB_BASKET = (-0.22, 0.02)
LAB_BASKET_INNER = (0.12, 0.15)
LAB_BASKET_WALL = 0.10
LAB_PANEL = (0.22, 0.26)                 # front face centre of the display panel on the table
LAB_BAR_Z = 1.05


def build_lab() -> SceneBuilder:
    b = SceneBuilder("lab", "A lab workcell: a UR5e with a 2F-85 on a pedestal at a table with a "
                            "shopping basket and one mounting bar on a small display panel.")
    tz = LAB_TABLE[2]
    b.table("Table_0", LAB_TABLE, LAB_TABLE_HALF)
    b.pedestal("Pedestal_0", LAB_ROBOT[:2], (0.12, 0.12), LAB_ROBOT[2])
    floor = b.basket("ShoppingBasket_0", (*LAB_BASKET, tz), LAB_BASKET_INNER, LAB_BASKET_WALL)
    b.lying_product("healingsalve", 0, (floor[0] + 0.01, floor[1] - 0.01), floor[2], yaw_deg=10.0)

    # the display panel: a foot plate on the table and an upright panel whose front face
    # (at y = LAB_PANEL[1]) carries the bar
    px, py = LAB_PANEL
    shelf = b.spec.worldbody.add_body(name="Shelf_0", pos=[px, py, tz])
    b.box(shelf, "Shelf_0_foot", (0.12, 0.06, 0.005), (0, 0.02, 0.005), FURNITURE_RGBA)
    b.box(shelf, "Shelf_0_panel", (0.12, 0.01, 0.22), (0, 0.01, 0.22), FURNITURE_RGBA)
    b.map.add("Shelf_0", "shop:Shelf", "Shelf_0")
    b.bar("ShelfMountingBar_0", (px, py, LAB_BAR_Z), yaw_deg=0.0, pitch_deg=0.0)
    b.map.link("Shelf_0", "dul:hasPart", "ShelfMountingBar_0")

    b.robot(LAB_ROBOT, LAB_ROBOT_YAW)
    b.compile()
    return b


SM_SHELF_X = 0.80                        # front face of the shelf's back wall
SM_SHELF_HALF_W = 0.60
SM_SHELF_H = 1.80
SM_BOARD = (0.65, 0.0, 0.62)             # centre of the shelf board
SM_BOARD_HALF = (0.15, 0.60, 0.01)
#                 y      z     pitch (deg, tip up)
SM_BARS = [(-0.36, 1.00, 0.0),
           (-0.18, 1.22, 5.0),
           (0.00, 0.95, 0.0),
           (0.18, 1.30, 8.0),
           (0.36, 1.12, 3.0)]
SM_BAR_YAW = -90.0                        # bars point towards -x
SM_ROBOT = (0.0, 0.0, 0.80)
SM_ROBOT_YAW = 0.0                        # the robot faces +x (the shelf)
SM_TABLE = (0.05, -0.72, 0.72)
SM_TABLE_HALF = (0.40, 0.25)
SM_BASKET = (-0.08, -0.70)
SM_BASKET_INNER = (0.16, 0.12)
SM_BASKET_WALL = 0.12
SM_HANGING_BAR = 0                        # HealingSalve_1 hangs on this bar ...
SM_HANGING_S = 0.10                       # ... this far from its root


def build_supermarket() -> SceneBuilder:
    b = SceneBuilder("supermarket", "A supermarket aisle: a UR5e with a 2F-85 on a pedestal in front of a "
                                    "shelf with five mounting bars and a board, and a table with a basket.")
    # shelf: back wall (front face at x = SM_SHELF_X), two side panels; the board and the bars
    shelf = b.spec.worldbody.add_body(name="Shelf_0", pos=[SM_SHELF_X, 0, 0])
    hw, h = SM_SHELF_HALF_W, SM_SHELF_H
    b.box(shelf, "Shelf_0_back", (0.02, hw, h / 2), (0.02, 0, h / 2), FURNITURE_RGBA)
    for side, sy in (("l", 1), ("r", -1)):
        b.box(shelf, f"Shelf_0_side_{side}", (0.20, 0.01, h / 2), (-0.16, sy * (hw + 0.01), h / 2), FURNITURE_RGBA)
    b.map.add("Shelf_0", "shop:Shelf", "Shelf_0")
    board = b.spec.worldbody.add_body(name="ShelfBoard_0", pos=list(SM_BOARD))
    b.box(board, "ShelfBoard_0_geom", SM_BOARD_HALF, (0, 0, 0), [0.75, 0.6, 0.45, 1])
    b.map.add("ShelfBoard_0", "shop:ShelfBoard", "ShelfBoard_0")
    b.map.link("Shelf_0", "dul:hasPart", "ShelfBoard_0")
    for i, (y, z, pitch) in enumerate(SM_BARS):
        b.bar(f"ShelfMountingBar_{i}", (SM_SHELF_X, y, z), SM_BAR_YAW, pitch)
        b.map.link("Shelf_0", "dul:hasPart", f"ShelfMountingBar_{i}")

    b.table("Table_0", SM_TABLE, SM_TABLE_HALF)
    tz = SM_TABLE[2]
    floor = b.basket("ShoppingBasket_0", (*SM_BASKET, tz), SM_BASKET_INNER, SM_BASKET_WALL)
    b.lying_product("healingsalve", 0, (floor[0] - 0.09, floor[1] - 0.01), floor[2], yaw_deg=-8.0)
    b.lying_product("batterypack", 0, (floor[0] + 0.07, floor[1]), floor[2], yaw_deg=5.0)
    b.lying_product("hangingdummy", 0, (0.30, -0.66), tz, yaw_deg=25.0)
    y, z, pitch = SM_BARS[SM_HANGING_BAR]
    b.hanging_product("healingsalve", 1, (SM_SHELF_X, y, z), SM_BAR_YAW, pitch, SM_HANGING_S)

    b.pedestal("Pedestal_0", SM_ROBOT[:2], (0.12, 0.12), SM_ROBOT[2])
    b.robot(SM_ROBOT, SM_ROBOT_YAW)
    b.compile()
    return b


BUILDERS = {"lab": build_lab, "supermarket": build_supermarket}


# ------------------------------------------------------------------ reachability
def robot_contacts(scene, q, gripper_opening: float = R.GRIPPER_OPEN) -> list[tuple[str, str]]:
    """Contacts (geom name pairs) between the robot and anything else with the arm at ``q``."""
    m = scene.model
    d = mujoco.MjData(m)
    d.qpos[:] = scene.data.qpos
    d.qpos[R.arm_qpos_indices(m)] = np.asarray(q, float)
    mujoco.mj_forward(m, d)
    robot = robot_bodies(m, ROBOT_ID)
    pairs = []
    for c in d.contact[:d.ncon]:
        b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
        if (b1 in robot) != (b2 in robot):
            pairs.append((m.geom(c.geom1).name, m.geom(c.geom2).name))
    return pairs


#: TCP standoff of a top-down grasp of a product lying on its back so that the fingertips
#: (19 mm beyond the TCP) stay 3 mm above the support: finger end - half thickness + 3 mm
#: for the thinnest product (the healing salve, 20 mm).
GRASP_CLEARANCE = 0.019 - 0.010 + 0.003


def reach_margin(kin, scene, pose_world, step: float = 0.01, max_shift: float = 0.60):
    """IK of a world TCP pose and how far it can be pushed further out (radially from the
    robot's base axis, same orientation) before IK fails: ``(success, q, margin_m)``;
    ``margin_m`` is ``max_shift`` when every shifted pose is still reachable, -1 if the pose
    itself is not."""
    T = pose_to_matrix(scene.to_robot(pose_world))
    radial = np.array([T[0, 3], T[1, 3], 0.0])
    radial /= np.linalg.norm(radial)
    shifts = np.arange(0.0, max_shift + 1e-9, step)
    targets = np.repeat(T[None], len(shifts), axis=0)
    targets[:, :3, 3] += shifts[:, None] * radial
    res = kin.ik(targets, seeds=8)
    ok = res.success
    first_fail = int(np.argmin(ok)) if not ok.all() else len(ok)
    margin = float(shifts[first_fail - 1]) if first_fail > 0 else -1.0
    return bool(ok[0]), res.q[0], margin


def targets(scene) -> list[tuple[str, np.ndarray]]:
    """The scene's reachability targets (world TCP poses): for each product lying on its
    back a grasp with the fingertips clear of the support and a pre-grasp 10 cm above it,
    a frontal grasp of each hanging product, and for each bar the pre-hang pose of the
    first healing salve 5 cm in front of the tip."""

    shop = "http://w3id.org/nrp/shop#"
    products = [i for i in scene.individuals.values()
                if any(t in (shop + "HealingSalve", shop + "HangingDummy", shop + "BatteryPack") for t in i.types)]
    bars = [i for i in scene.individuals.values() if shop + "ShelfMountingBar" in i.types]
    out = []
    for p in products:
        local = p.iri.split("#")[1]
        lying = scene.frame_matrix(p.iri)[2, 1] < -0.9      # thickness axis (y) down
        if lying:
            out.append((f"{local} grasp (top-down)", grasp_tcp_pose(scene, p.iri, GRASP_CLEARANCE)))
            out.append((f"{local} pre-grasp (10 cm above)", grasp_tcp_pose(scene, p.iri, 0.10)))
        else:
            out.append((f"{local} grasp (frontal, hanging)", grasp_tcp_pose(scene, p.iri)))
    salve = next(p for p in products if p.types == [shop + "HealingSalve"])
    for bar in bars:
        out.append((f"{bar.iri.split('#')[1]} pre-hang (5 cm before tip)", prehang_tcp_pose(scene, salve.iri, bar.iri)))
    return out


def report(scene, kin) -> list[str]:
    """Reachability lines for a loaded scene: per target IK success, distance from the mount,
    radial reach margin, smallest joint-limit margin, smallest singular value of the
    Jacobian, and the robot's contacts with the scene at the solution."""
    lines = [f"scene {scene.name}: robot mount {np.round(scene.robot_base_pose, 4).tolist()}"]
    lo, hi = R.JOINT_LIMITS_LOWER, R.JOINT_LIMITS_UPPER
    widths = {}
    for ind in scene.individuals.values():
        for variant in E.VARIANTS.values():
            if ind.types == [variant.type.replace("shop:", "http://w3id.org/nrp/shop#")]:
                widths[ind.iri.split("#")[1]] = variant.size[0]
    for label, pose in targets(scene):
        ok, q, margin = reach_margin(kin, scene, pose)
        jl = float(np.min(np.minimum(q - lo, hi - q)))
        sv = np.linalg.svd(kin.jacobian(q)[0], compute_uv=False)
        hits = sorted(set(robot_contacts(scene, q))) if ok else []
        note = ""
        for local, width in widths.items():
            if label.startswith(local + " grasp") and width > R.GRIPPER_MAX_OPENING:
                note = f"  (width {width:.3f} m > max opening {R.GRIPPER_MAX_OPENING} m: not graspable this way)"
                hits = []
        dist = np.linalg.norm(scene.to_robot(pose)[:3])
        lines.append(f"  {label:<40} ik={'ok  ' if ok else 'FAIL'} dist={dist:.3f} m  reach margin="
                     f"{'>=' if margin >= 0.6 else '  '}{margin:.2f} m  joint-limit margin={jl:.2f} rad  "
                     f"min sv(J)={sv[-1]:.3f}  "
                     + (note or (f"contacts={hits}" if hits else "collision-free" if ok else "")))
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scenes", nargs="*", default=list(BUILDERS), help="scenes to build (default: all)")
    parser.add_argument("-o", "--out", type=Path, default=SCENE_DIR, help="output directory")
    parser.add_argument("--check", action="store_true", help="load the scenes and print the reachability")
    args = parser.parse_args(argv)
    written = []
    for name in args.scenes:
        if name not in BUILDERS:
            parser.error(f"unknown scene {name!r}; known: {', '.join(BUILDERS)}")
        xml, ttl = BUILDERS[name]().write(args.out)
        written.append(xml)
        print(f"wrote {xml} and {ttl.name}")
    if args.check:
        kin = Kinematics()
        with KnowledgeBase() as kb:
            for xml in written:
                scene = load_scene(kb, xml)
                print("\n".join(report(scene, kin)))
                scene.unload(kb)
    return 0


if __name__ == "__main__":
    sys.exit(main())
