"""The ``vr-supermarket`` demonstration environment, built as an MJCF string.

World frame: z up, metres.  The demonstrator stands at negative y and faces +y, where
the shelf's back wall stands (front face at ``y = SHELF_FRONT_Y``).  Five mounting bars
stick out of the wall towards -y at different heights and pitch angles; a shelf board
sits below them; a table with a (static) shopping basket stands in front of the shelf.

Everything the recorder tracks is a *thing*: one id, one ontology type, one MuJoCo
body (its frame is the body frame), a list of features.  Products are free bodies whose
frame origin is the centre of their axis-aligned bounding box (so ``size`` is symmetric);
their hanging tab is a frame of four thin boxes around an empty rectangle, so a bar
really passes through the hole and a hanging product is supported by contact.

Product frame: x = width, y = thickness (the hole's axis), z = height (tab on top).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from nrp.sim.demo import hand as hand_mod

# --------------------------------------------------------------------------- layout
TIMESTEP = 1.0 / 600.0          # physics at 600 Hz: exactly 20 steps per 30 Hz sample

TABLE_POS = (0.0, -0.30, 0.72)  # table frame: centre of the top surface
TABLE_HALF = (0.50, 0.30)       # half extents of the top in x, y
TABLE_TOP_Z = TABLE_POS[2]

BASKET_POS = (-0.22, -0.30, TABLE_TOP_Z)   # basket frame: centre of the bottom's underside
BASKET_INNER = (0.15, 0.20)                # inner half extents in x, y
BASKET_WALL_H = 0.14
BASKET_TH = 0.006
BASKET_FLOOR_Z = TABLE_TOP_Z + BASKET_TH   # world z of the inner bottom surface

SHELF_FRONT_Y = 0.95
SHELF_HALF_W = 0.60
SHELF_H = 1.80
BOARD_POS = (0.0, 0.80, 0.60)   # board frame: centre of the board
BOARD_HALF = (0.60, 0.15, 0.01)
BOARD_TOP_Z = BOARD_POS[2] + BOARD_HALF[2]

BAR_LENGTH = 0.20
BAR_RADIUS = 0.004
#               x      z      pitch (deg, tip up)
BAR_LAYOUT = [(-0.40, 1.10, 3.0),
              (-0.20, 1.28, 8.0),
              (0.00, 1.16, 0.0),
              (0.20, 1.34, 10.0),
              (0.40, 1.22, 5.0)]

# product tab geometry (shared by all variants)
TAB_TH = 0.003                  # thickness of the tab (along the hole axis)
HOLE_W = 0.020
HOLE_H = 0.016
TAB_BAR = 0.004                 # height of the frame's top and bottom members
TAB_H = TAB_BAR + HOLE_H + TAB_BAR

HAND_FRAME = "right_hand"
HAND_PART_ID = "Avatar_0_RightHand"
AGENT_ID = "Avatar_0"


@dataclass(frozen=True)
class Variant:
    key: str                    # file-name key, e.g. "healingsalve"
    name: str                   # id stem, e.g. "HealingSalve"
    type: str                   # CURIE
    box: tuple[float, float, float]   # width (x), thickness (y), height (z) of the body box
    mass: float
    tab_w: float
    rgba: str

    @property
    def size(self) -> tuple[float, float, float]:
        """AABB of the whole product (box + tab) in its own frame."""
        w, t, h = self.box
        return (max(w, self.tab_w), t, h + TAB_H)

    @property
    def half_height(self) -> float:
        return self.size[2] / 2

    @property
    def box_center_z(self) -> float:
        """z of the body box centre in the product frame (the frame is the AABB centre)."""
        return -TAB_H / 2

    @property
    def hole_z(self) -> float:
        return self.half_height - TAB_BAR - HOLE_H / 2


VARIANTS: dict[str, Variant] = {
    "healingsalve": Variant("healingsalve", "HealingSalve", "shop:HealingSalve",
                            (0.05, 0.02, 0.08), 0.06, 0.030, "0.85 0.25 0.25 1"),
    "hangingdummy": Variant("hangingdummy", "HangingDummy", "shop:HangingDummy",
                            (0.08, 0.03, 0.12), 0.12, 0.034, "0.25 0.55 0.85 1"),
    "batterypack": Variant("batterypack", "BatteryPack", "shop:BatteryPack",
                           (0.10, 0.03, 0.16), 0.20, 0.036, "0.95 0.75 0.15 1"),
}


@dataclass
class Feature:
    id: str
    type: str
    pose: list[float]           # [x, y, z, qx, qy, qz, qw] in the thing's frame


@dataclass
class Thing:
    id: str
    type: str
    body: str                   # MuJoCo body name ("world" for the floor)
    frame: str
    dynamic: bool = False
    features: list[Feature] = field(default_factory=list)
    size: tuple[float, float, float] | None = None
    is_agent_part: bool = False


def _f(v) -> str:
    return " ".join(f"{x:.6g}" for x in v)


def bar_quat_wxyz(pitch_deg: float) -> np.ndarray:
    """Bar frame: the world frame rotated about x so that local -y points along the bar
    (outwards from the wall, tilted up by ``pitch_deg``)."""
    a = -math.radians(pitch_deg)
    return np.array([math.cos(a / 2), math.sin(a / 2), 0.0, 0.0])


def bar_direction(pitch_deg: float) -> np.ndarray:
    """Unit vector from the bar's root towards its tip, in the world frame."""
    p = math.radians(pitch_deg)
    return np.array([0.0, -math.cos(p), math.sin(p)])


def bar_root(i: int) -> np.ndarray:
    x, z, _ = BAR_LAYOUT[i]
    return np.array([x, SHELF_FRONT_Y, z])


def bar_point(i: int, s: float) -> np.ndarray:
    """World point on the axis of bar ``i`` at distance ``s`` from its root."""
    return bar_root(i) + s * bar_direction(BAR_LAYOUT[i][2])


def _product_xml(pid: str, v: Variant) -> str:
    w, t, h = v.box
    H2 = v.half_height
    bz = v.box_center_z
    m_box = v.mass * 0.94
    m_tab = v.mass * 0.06
    tw = v.tab_w
    post_w = (tw - HOLE_W) / 2
    post_x = HOLE_W / 2 + post_w / 2
    top_z = H2 - TAB_BAR / 2
    bot_z = H2 - TAB_H + TAB_BAR / 2
    hole_z = v.hole_z
    # a little velocity damping stands in for air drag and for the rubbing of a tab's
    # hole on a bar, which point contacts underestimate: a product swinging on a bar
    # comes to rest within about a second (time constant ~ 1/4 s)
    damping = 8.0 * v.mass * H2 * H2
    tab = f'class="tab" rgba="{v.rgba}"'
    return f"""
    <body name="{pid}" pos="0 0 0">
      <joint name="{pid}_free" type="free" damping="{damping:.4g}"/>
      <geom name="{pid}_box" type="box" size="{_f((w/2, t/2, h/2))}" pos="0 0 {bz:.6g}"
            mass="{m_box:.6g}" rgba="{v.rgba}"/>
      <geom name="{pid}_tab_top" type="box" size="{_f((tw/2, TAB_TH/2, TAB_BAR/2))}"
            pos="0 0 {top_z:.6g}" mass="{m_tab*0.3:.6g}" {tab}/>
      <geom name="{pid}_tab_bottom" type="box" size="{_f((tw/2, TAB_TH/2, TAB_BAR/2))}"
            pos="0 0 {bot_z:.6g}" mass="{m_tab*0.3:.6g}" {tab}/>
      <geom name="{pid}_tab_left" type="box" size="{_f((post_w/2, TAB_TH/2, HOLE_H/2))}"
            pos="{-post_x:.6g} 0 {hole_z:.6g}" mass="{m_tab*0.2:.6g}" {tab}/>
      <geom name="{pid}_tab_right" type="box" size="{_f((post_w/2, TAB_TH/2, HOLE_H/2))}"
            pos="{post_x:.6g} 0 {hole_z:.6g}" mass="{m_tab*0.2:.6g}" {tab}/>
      <site name="{pid}_hole" pos="0 0 {hole_z:.6g}" size="0.003" rgba="0 1 0 1"/>
      <site name="{pid}_grasp" pos="0 0 {bz:.6g}" size="0.004" rgba="0 0 1 1"/>
    </body>"""


@dataclass
class DemoEnv:
    """A compiled environment plus the recorder's bookkeeping."""
    model: mujoco.MjModel
    xml: str
    variant: Variant
    product_id: str
    things: list[Thing]
    thing_of_geom: np.ndarray           # geom id -> index into things (-1: untracked)
    left_finger_geom: int
    right_finger_geom: int
    hand_index: int
    basket_index: int
    bar_ids: list[str]

    def thing(self, tid: str) -> Thing:
        for th in self.things:
            if th.id == tid:
                return th
        raise KeyError(tid)

    def index(self, tid: str) -> int:
        for i, th in enumerate(self.things):
            if th.id == tid:
                return i
        raise KeyError(tid)

    def body_id(self, tid: str) -> int:
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, self.thing(tid).body)


def build_env(variant: str | Variant = "hangingdummy", product_index: int = 0) -> DemoEnv:
    """Build the supermarket scene with one product of the given variant."""

    v = VARIANTS[variant] if isinstance(variant, str) else variant
    pid = f"{v.name}_{product_index}"

    bars_xml = []
    bar_ids = []
    for i, (x, z, pitch) in enumerate(BAR_LAYOUT):
        bid = f"ShelfMountingBar_{i}"
        bar_ids.append(bid)
        q = bar_quat_wxyz(pitch)
        bars_xml.append(f"""
    <body name="{bid}" pos="{_f((x, SHELF_FRONT_Y, z))}" quat="{_f(q)}">
      <geom name="{bid}_geom" type="capsule" fromto="0 0.002 0 0 {-BAR_LENGTH:.6g} 0"
            size="{BAR_RADIUS}" rgba="0.7 0.7 0.75 1" condim="6" friction="0.8 0.01 0.002"/>
      <site name="{bid}_tip" pos="0 {-BAR_LENGTH:.6g} 0" size="0.004" rgba="1 0 0 1"/>
    </body>""")

    ix, iy = BASKET_INNER
    th = BASKET_TH
    wh = BASKET_WALL_H
    basket_xml = f"""
    <body name="ShoppingBasket_0" pos="{_f(BASKET_POS)}">
      <geom name="basket_bottom" type="box" size="{_f((ix+th, iy+th, th/2))}" pos="0 0 {th/2:.6g}" class="basket"/>
      <geom name="basket_wall_px" type="box" size="{_f((th/2, iy+th, wh/2))}" pos="{ix+th/2:.6g} 0 {th+wh/2:.6g}" class="basket"/>
      <geom name="basket_wall_nx" type="box" size="{_f((th/2, iy+th, wh/2))}" pos="{-ix-th/2:.6g} 0 {th+wh/2:.6g}" class="basket"/>
      <geom name="basket_wall_py" type="box" size="{_f((ix, th/2, wh/2))}" pos="0 {iy+th/2:.6g} {th+wh/2:.6g}" class="basket"/>
      <geom name="basket_wall_ny" type="box" size="{_f((ix, th/2, wh/2))}" pos="0 {-iy-th/2:.6g} {th+wh/2:.6g}" class="basket"/>
    </body>"""

    tx, ty = TABLE_HALF
    tz = TABLE_TOP_Z
    legs = "\n".join(
        f'      <geom name="table_leg_{k}" type="box" size="0.025 0.025 {(tz-0.04)/2:.6g}" '
        f'pos="{sx*(tx-0.05):.6g} {sy*(ty-0.05):.6g} {-(tz-0.04)/2-0.04:.6g}" class="furniture"/>'
        for k, (sx, sy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]))
    table_xml = f"""
    <body name="Table_0" pos="{_f(TABLE_POS)}">
      <geom name="table_top" type="box" size="{_f((tx, ty, 0.02))}" pos="0 0 -0.02" class="furniture"/>
{legs}
    </body>"""

    shelf_xml = f"""
    <body name="Shelf_0" pos="0 {SHELF_FRONT_Y} 0">
      <geom name="shelf_back" type="box" size="{_f((SHELF_HALF_W, 0.02, SHELF_H/2))}" pos="0 0.02 {SHELF_H/2:.6g}" class="furniture"/>
      <geom name="shelf_side_l" type="box" size="{_f((0.01, 0.2, SHELF_H/2))}" pos="{-SHELF_HALF_W-0.01:.6g} -0.16 {SHELF_H/2:.6g}" class="furniture"/>
      <geom name="shelf_side_r" type="box" size="{_f((0.01, 0.2, SHELF_H/2))}" pos="{SHELF_HALF_W+0.01:.6g} -0.16 {SHELF_H/2:.6g}" class="furniture"/>
    </body>
    <body name="ShelfBoard_0" pos="{_f(BOARD_POS)}">
      <geom name="board" type="box" size="{_f(BOARD_HALF)}" class="furniture" rgba="0.75 0.6 0.45 1"/>
    </body>"""

    xml = f"""<mujoco model="vr-supermarket">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP:.10g}" cone="elliptic" impratio="10" integrator="implicitfast"/>
  <size memory="8M"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <default>
    <geom friction="1 0.005 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"/>
    <default class="furniture"><geom rgba="0.55 0.45 0.35 1"/></default>
    <default class="basket"><geom rgba="0.2 0.6 0.3 1"/></default>
    <default class="tab"><geom/></default>
    <default class="finger"><geom friction="1.5 0.02 0.0001" condim="6" rgba="0.9 0.7 0.6 1"/></default>
  </default>
  <worldbody>
    <light pos="0 -1 3" dir="0 0.3 -1" directional="true"/>
    <geom name="floor" type="plane" size="4 4 0.1" rgba="0.8 0.8 0.8 1"/>
{table_xml}
{basket_xml}
{shelf_xml}
{''.join(bars_xml)}
{_product_xml(pid, v)}
{hand_mod.hand_xml()}
  </worldbody>
{hand_mod.hand_extra_xml()}
</mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)

    things: list[Thing] = [
        Thing(HAND_PART_ID, "soma:Hand", hand_mod.HAND_BODY, HAND_FRAME,
              dynamic=True, is_agent_part=True),
        Thing(pid, v.type, pid, pid, dynamic=True, size=tuple(round(x, 5) for x in v.size),
              features=[Feature(f"{pid}_hole", "nrp:Hole", [0.0, 0.0, round(v.hole_z, 5), 0, 0, 0, 1]),
                        Feature(f"{pid}_grasp", "nrp:GraspPoint",
                                [0.0, 0.0, round(v.box_center_z, 5), 0, 0, 0, 1])]),
    ]
    for bid in bar_ids:
        things.append(Thing(bid, "shop:ShelfMountingBar", bid, bid,
                            features=[Feature(f"{bid}_tip", "nrp:Tip",
                                              [0.0, -BAR_LENGTH, 0.0, 0, 0, 0, 1])]))
    things += [
        Thing("ShoppingBasket_0", "shop:ShoppingBasket", "ShoppingBasket_0", "ShoppingBasket_0"),
        Thing("Shelf_0", "shop:Shelf", "Shelf_0", "Shelf_0"),
        Thing("ShelfBoard_0", "shop:ShelfBoard", "ShelfBoard_0", "ShelfBoard_0"),
        Thing("Table_0", "shop:Table", "Table_0", "Table_0"),
        Thing("Floor_0", "shop:Floor", "world", "Floor_0"),
    ]
    body_thing = {}
    for i, t_ in enumerate(things):
        body_thing[t_.body] = i
    hand_bodies = hand_mod.hand_body_names()
    thing_of_geom = np.full(model.ngeom, -1, dtype=int)
    for g in range(model.ngeom):
        b = model.geom_bodyid[g]
        bname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "world"
        if bname in hand_bodies:
            thing_of_geom[g] = 0
        elif bname in body_thing:
            thing_of_geom[g] = body_thing[bname]
    gid = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
    return DemoEnv(model=model, xml=xml, variant=v, product_id=pid, things=things,
                   thing_of_geom=thing_of_geom,
                   left_finger_geom=gid(hand_mod.LEFT_FINGER_GEOM),
                   right_finger_geom=gid(hand_mod.RIGHT_FINGER_GEOM),
                   hand_index=0, basket_index=[t_.id for t_ in things].index("ShoppingBasket_0"),
                   bar_ids=bar_ids)


def basket_interior() -> tuple[np.ndarray, np.ndarray]:
    """Inner AABB of the basket in the basket frame (lo, hi)."""
    ix, iy = BASKET_INNER
    return (np.array([-ix, -iy, BASKET_TH]), np.array([ix, iy, BASKET_TH + BASKET_WALL_H]))
