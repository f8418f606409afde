"""Action designators: how each task type becomes motions (skills) in a scene.

Every task type that abstraction yields has one grounding rule here (:data:`GROUNDINGS`).
A rule gets the task, the scene objects its parameters resolved to, the task that comes
next, and the kinematic :class:`~nrp.synth.world.World` as it is after the previous tasks; it
yields alternative groundings lazily, each a world after the motions and the motions
(:class:`~nrp.synth.designators.MotionDesignator`). An alternative whose motion is
unreachable or collides is dropped with its reason; the search (``synth.synthesis``)
backtracks over what is left.

Geometry comes from the scene (feature sites: grasp points, holes, tips; object bounds);
speeds, forces, search extents and clearances come from the knowledge base
(``kb/ontologies/skills.ttl``), so a hanging task approaches 6 cm in front of the bar's
tip, touches it with 3 N, searches the hole in a 6 mm spiral and slides the product 6 cm
onto the bar, as in the seed's Listing 4.9.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from nrp.formats.namespaces import NRP, SOMA, expand
from nrp.kb import queries
from nrp.sim import robot as R
from nrp.sim.geometry import matrix_to_pose, pose_to_matrix
from nrp.sim.scene import Scene, grasp_tcp_pose, prehang_tcp_pose
from nrp.synth.abstraction import TaskCandidate
from nrp.synth.designators import Knowledge, MotionDesignator, ObjectGrounding
from nrp.synth.world import Infeasible, World, body_aabb

TCP_Z = (0.0, 0.0, 1.0)  # the approach axis in the TCP frame
DEPART = 0.08            # m backed off along the approach axis after the last release (default clearance)
FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])  # half a turn about the approach axis (parallel gripper)


@dataclass
class Context:
    """What a grounding rule knows: the task, its objects in the scene, the next task."""

    scene: Scene
    knowledge: Knowledge
    task: TaskCandidate
    objects: dict[str, ObjectGrounding]
    next_task: TaskCandidate | None = None
    reasons: list[str] = field(default_factory=list)

    def role(self, role_curie: str, task: TaskCandidate | None = None) -> str | None:
        """The scene IRI of the object that plays ``role_curie`` (e.g. ``nrp:Supporter``) in ``task``."""
        for p in (task or self.task).parameters:
            if p.role == role_curie:
                return self.objects[p.filler].iri if p.filler in self.objects else None
        return None

    @property
    def task_iri(self) -> str:
        return expand(self.task.type)


class Plan:
    """Motions being grounded on a copy of the world; each call validates its motion."""

    def __init__(self, ctx: Context, world: World):
        self.ctx, self.world, self.motions = ctx, world.copy(), []

    def _kb(self, skill: str, names: tuple[str, ...]) -> tuple[dict, tuple[str, ...]]:
        return self.ctx.knowledge.params(self.ctx.task_iri, skill, names)

    def _add(self, skill: str, name: str, params: dict, note: str, names: tuple[str, ...] = ()) -> None:
        kb_params, facts = self._kb(skill, names)
        self.motions.append(MotionDesignator(skill, name, {**kb_params, **params}, note, facts))

    def move_to_point(self, name: str, T: np.ndarray, note: str, ignore: frozenset[str] = frozenset()) -> None:
        """A planned motion; if the direct joint-space path collides, go over a via point
        15 cm above the higher end (two skills)."""
        try:
            self.world.copy().move(T, ignore=ignore)
        except Infeasible as exc:
            if "collision" not in str(exc):
                raise
            start = self.world.tcp_matrix()
            via = start.copy()
            via[:3, 3] = (start[:3, 3] + T[:3, 3]) / 2
            via[2, 3] = max(start[2, 3], T[2, 3]) + 0.15
            self.world.move(via, ignore=ignore)
            self._add("move_to_point", f"{name}_via", {"goal": _pose(via)}, f"over the obstacle ({exc})", ("vel", "acc"))
        self.world.move(T, ignore=ignore)
        self._add("move_to_point", name, {"goal": _pose(T)}, note, ("vel", "acc"))

    def move_linear(self, name: str, T: np.ndarray, note: str, ignore: frozenset[str] = frozenset()) -> None:
        self.world.move(T, linear=True, ignore=ignore)
        self._add("move_linear", name, {"goal": _pose(T)}, note, ("vel", "acc"))

    def contact(self, name: str, distance: float, note: str, ignore: frozenset[str] = frozenset(),
                onto: str | None = None) -> None:
        """Move along the approach axis until contact, expected after ``distance``; with
        ``onto`` (a scene IRI) the held object must then have reached that thing's top."""
        self.world.move(_along_tcp_z(self.world.tcp_matrix(), distance), linear=True, ignore=ignore)
        if onto is not None and self.world.held is not None:
            gap = self.world.support_gap(onto)
            if gap > 0.005:
                where = onto.rsplit("#", 1)[-1]
                raise Infeasible(f"nothing of {where} to touch within {distance * 1000:.0f} mm"
                                 if np.isfinite(gap) else f"it is not above {where}")
        self._add("move_linear_relative_contact", name,
                  {"direction": TCP_Z, "max_distance": round(distance + 0.02, 4)}, note,
                  ("force_threshold", "vel", "acc"))

    def spiral(self, name: str, note: str, expected: np.ndarray | None = None,
               ignore: frozenset[str] = frozenset()) -> None:
        """A spiral search; ``expected`` (4, 4) is the TCP pose it should end at (the hole
        found), where the kinematic world then continues from."""
        if expected is not None:
            self.world.move(expected, linear=True, ignore=ignore)
        self._add("spiral_search_relative", name, {}, note,
                  ("min_force", "max_force", "min_depth", "max_depth", "extents_x", "extents_y",
                   "path_increment", "vel", "acc"))

    def insert(self, name: str, note: str, ignore: frozenset[str]) -> None:
        distance = self.ctx.knowledge.value(self.ctx.task_iri, "insert", "distance") or 0.02
        self.world.move(_along_tcp_z(self.world.tcp_matrix(), distance), linear=True, ignore=ignore)
        self._add("insert", name, {"axis": TCP_Z, "distance": distance}, note, ("distance", "max_force", "vel", "acc"))

    def open_gripper(self) -> None:
        self._add("open_gripper", "open", {"width": R.GRIPPER_OPEN}, "open before approaching")

    def grasp(self, obj: str) -> None:
        width = _width(self.ctx, obj)
        self.world.grasp(obj, width)
        self._add("grasp", "grasp", {"width": round(width, 4)}, "close on the product across its width", ("force",))

    def release(self, onto: str | None = None) -> None:
        """Let go; only on ``onto`` (or on anything, if None): at most 2 cm above it, or over
        its opening if it is a container; and at a bar (peg) only if the product hangs on it."""
        bars = set(_pegs_near(self.ctx, self.world)) | ({onto} if _is_peg(self.ctx, onto) else set())
        for bar in sorted(bars):
            if not _threaded(self.ctx, self.world, bar):
                raise Infeasible(f"it would fall: the product is at {bar.rsplit('#', 1)[-1]} but does not hang "
                                 "on it (the bar does not pass through its hole)")
        gap = self.world.support_gap(onto)
        if gap > 0.02 and not _over_container(self.ctx, self.world, onto):
            where = "what is beneath it" if onto is None else onto.rsplit("#", 1)[-1]
            raise Infeasible(f"it would be let go {gap * 100:.0f} cm above {where}" if np.isfinite(gap)
                             else f"it would not be let go over {where}")
        released = self.world.release()
        self._add("release", "release", {"width": R.GRIPPER_OPEN}, "let go")
        if self.ctx.next_task is None:   # the last task: do not leave the fingers around it
            T = _along_tcp_z(self.world.tcp_matrix(), -self.clearance(DEPART))
            self.world.move(T, linear=True, ignore=frozenset({_frame(self.ctx, released)}))
            self._add("move_linear", "depart", {"goal": _pose(T)},
                      "not demonstrated: back off from what it let go, so that it rests on its own", ("vel", "acc"))

    def clearance(self, default: float) -> float:
        return self.ctx.knowledge.value(self.ctx.task_iri, "move_linear", "clearance") or default

    def standoff(self) -> float:
        return self.ctx.knowledge.value(self.ctx.task_iri, "move_to_point", "standoff") or 0.06


def _pose(T: np.ndarray) -> tuple[float, ...]:
    return tuple(round(float(v), 5) for v in matrix_to_pose(T))


def _along_tcp_z(T: np.ndarray, d: float) -> np.ndarray:
    out = T.copy()
    out[:3, 3] += d * T[:3, 2]
    return out


def _width(ctx: Context, obj: str) -> float:
    """The product's width across the fingers: the x of its ``nrp:hasSize`` in the semantic map."""
    size = queries.value(ctx.knowledge.kb, obj, NRP + "hasSize")
    if size is None:
        lo, hi = body_aabb(ctx.scene, obj)
        return float(np.min((hi - lo)[:2]))
    return float(str(size).split()[0])


def _above(T: np.ndarray, dz: float) -> np.ndarray:
    out = T.copy()
    out[:3, 3] += (0.0, 0.0, dz)
    return out


def _attempt(ctx: Context, world: World, build: Callable[[Plan], None]) -> Iterator[tuple[World, list]]:
    plan = Plan(ctx, world)
    try:
        build(plan)
    except Infeasible as exc:
        ctx.reasons.append(f"{ctx.task.type} ({ctx.task.action}): {exc}")
        return
    yield plan.world, plan.motions


def _grasp_poses(ctx: Context, world: World, product: str, standoff: float) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(pre-grasp, grasp) TCP matrices: the nominal grasp, then the same turned half a turn.

    The grasp is backed off along the approach axis until the fingertips clear what the
    product rests on (2 mm), so they close on the product, not on its support.
    """
    grasp = pose_to_matrix(grasp_tcp_pose(ctx.scene, product))
    for flip in (np.eye(4), FLIP):
        G = grasp @ flip
        try:
            for _ in range(3):
                depth = world.penetration(world.solve(G), frozenset({_frame(ctx, product)}))
                if depth == 0.0:
                    break
                G = _along_tcp_z(G, -(depth + 0.002))
        except Infeasible as exc:
            ctx.reasons.append(f"{ctx.task.type} ({ctx.task.action}): grasp pose: {exc}")
            continue
        yield _along_tcp_z(G, -standoff), G


def _tcp_holding(world: World, product_pose: np.ndarray) -> np.ndarray:
    """The TCP matrix that puts the held object at ``product_pose`` (4, 4)."""
    return product_pose @ np.linalg.inv(world.held_in_tcp)


#: Hanging by touch (seed's Listing 4.9: approach, touch the tip, spiral, slide on) needs the
#: tip to *meet the product*: the tabs' window (every hanging product of the scenes) is 16 mm
#: high and the bar 8 mm thick, so a bar whose axis is within 4 mm of the hole's height threads
#: the window, the touch finds nothing and fails in the physics ("no contact within 80 mm").
#: Bars sit up to 1 cm off their nominal place (the variation the real cell shows, seed 4.1.7.1;
#: ``sim.skills.perturb``), so the approach raises the product by TOUCH_OFFSET (world z) =
#: 4 mm + 10 mm + 1 mm margin: the tip then always meets the tab's frame below the window or the
#: package below it, and the spiral (its extents set for this task in skills.ttl: 44 mm up and
#: down, the hole is up to 25 mm above the touch point; 24 mm across) finds the hole. Measured in the lab
#: (hang_healingsalve_00, bar shifted by -10 .. +10 mm vertically): with 8 mm the touch missed
#: every bar 4 mm or more high; with 15 mm it touched all of them (tests/test_close_loop.py checks
#: bars 4 and 8 mm high; bench/hang_touch.py the held-out worlds).
TOUCH_OFFSET = 0.015


def _touch_approach(T: np.ndarray) -> np.ndarray:
    """The pre-touch TCP matrix: ``T`` raised by :data:`TOUCH_OFFSET`."""
    return _above(T, TOUCH_OFFSET)


def _prehang(ctx: Context, world: World, product: str, bar: str, standoff: float) -> np.ndarray:
    """The TCP matrix with the held product's hole on the bar's axis, ``standoff`` before the tip."""
    nominal_tcp = pose_to_matrix(prehang_tcp_pose(ctx.scene, product, bar, standoff=standoff))
    nominal_hold = np.linalg.inv(pose_to_matrix(grasp_tcp_pose(ctx.scene, product))) @ \
        ctx.scene.frame_matrix(product)
    return _tcp_holding(world, nominal_tcp @ nominal_hold)


# --------------------------------------------------------------- the rules
def ground_reaching(ctx: Context, world: World):
    obj = ctx.role("nrp:ConnectedObject")
    for pre, _ in _grasp_poses(ctx, world, obj, 0.1):
        yield from _attempt(ctx, world, lambda p, pre=pre: (
            p.open_gripper(), p.move_to_point("approach", pre, "above the object to be reached")))


def ground_grasping(ctx: Context, world: World):
    obj = ctx.role("nrp:GraspedObject")
    for pre, grasp in _grasp_poses(ctx, world, obj, 0.1):
        def build(p: Plan, pre=pre, grasp=grasp):
            p.open_gripper()
            p.move_to_point("approach", pre, "pre-grasp pose above the grasp point")
            p.move_linear("reach", grasp, "down onto the grasp point", ignore=frozenset({_frame(ctx, obj)}))
            p.grasp(obj)
        yield from _attempt(ctx, world, build)


def ground_lifting(ctx: Context, world: World):
    yield from _attempt(ctx, world, lambda p: p.move_linear(
        "lift", _above(p.world.tcp_matrix(), p.clearance(0.04)), "lift it off what it rests on"))


def ground_taking_out_of(ctx: Context, world: World):
    container = ctx.role("nrp:ContainerRole")

    def build(p: Plan):
        rim = body_aabb(ctx.scene, container)[1][2]
        T = p.world.tcp_matrix()
        target_z = rim + p.clearance(0.06) + p.world.held_bottom_below_tcp()
        p.move_linear("lift_out", _above(T, max(0.0, target_z - T[2, 3])), "lift it above the container's rim")
    yield from _attempt(ctx, world, build)


def ground_extract_from_peg(ctx: Context, world: World):
    product, bar = ctx.role("nrp:GraspedObject"), ctx.role("nrp:Supporter")

    def build(p: Plan):
        hole = ctx.scene.frame_matrix(_feature(ctx, product, "Hole"))[:3, 3]
        if _distance_to_segment(hole, ctx.scene.frame_matrix(bar)[:3, 3],
                                ctx.scene.frame_matrix(_feature(ctx, bar, "Tip"))[:3, 3]) > 0.03:
            raise Infeasible("the product does not hang on the bar in this scene")
        p.move_linear("slide_off", _prehang(ctx, p.world, product, bar, p.standoff()),
                      "slide the product off along the bar, past its tip", ignore=frozenset({_frame(ctx, bar)}))
        p.move_linear("lift", _above(p.world.tcp_matrix(), 0.03), "clear the bar")
    yield from _attempt(ctx, world, build)


def _approach_for(ctx: Context, plan: Plan, task: TaskCandidate | None) -> np.ndarray | None:
    """The free-space pose before the geometric task ``task`` (hang, put into, place), if any."""
    if task is None:
        return None
    product = ctx.role("nrp:GraspedObject", task)
    if task.type in ("nrp:InsertHoleOntoPeg", "nrp:MakingContact") and _is_peg(ctx, ctx.role("nrp:Supporter", task)
                                                                              or ctx.role("nrp:ConnectedObject", task)):
        bar = ctx.role("nrp:Supporter", task) or ctx.role("nrp:ConnectedObject", task)
        return _prehang(ctx, plan.world, product, bar, plan.standoff())
    if task.type == "nrp:PuttingInto":
        return _above_container(ctx, plan, ctx.role("nrp:ContainerRole", task))
    if task.type in ("soma:Placing", "soma:PuttingDown", "nrp:Stacking", "soma:Releasing"):
        surface = ctx.role("nrp:Supporter", task)
        return None if surface is None else next(_place_poses(ctx, plan, surface), None)
    return None


def ground_transporting(ctx: Context, world: World):
    def build(p: Plan):
        T = _approach_for(ctx, p, ctx.next_task)
        if T is None:
            T = _above(p.world.tcp_matrix(), 0.1)
        p.move_to_point("transport", T, "carry it to where the next task starts")
    yield from _attempt(ctx, world, build)


def ground_making_contact(ctx: Context, world: World):
    target = ctx.role("nrp:ConnectedObject")
    product = ctx.role("nrp:GraspedObject")

    def build(p: Plan):
        if _is_peg(ctx, target):
            p.move_to_point("approach", _touch_approach(_prehang(ctx, p.world, product, target, p.standoff())),
                            f"in front of the bar's tip, the hole {TOUCH_OFFSET * 1000:.0f} mm above its axis")
            p.contact("touch", p.standoff(), "until the tab touches the bar tip", ignore=frozenset({_frame(ctx, target)}))
            return
        spots = _place_poses(ctx, p, target)
        T = next(spots, None)
        if T is None:
            raise Infeasible(f"no free spot to touch on {target.rsplit('#', 1)[-1]}")
        p.move_to_point("approach", T, "above a free spot on the target")
        p.contact("touch", 0.05, "down until it touches the target", ignore=frozenset({_frame(ctx, target)}), onto=target)

    yield from _attempt(ctx, world, build)


def ground_insert_hole_onto_peg(ctx: Context, world: World):
    product, bar = ctx.role("nrp:GraspedObject"), ctx.role("nrp:Supporter")
    ignore = frozenset({_frame(ctx, bar)})

    def build(p: Plan):
        standoff = p.standoff()
        pre = _touch_approach(_prehang(ctx, p.world, product, bar, standoff))
        at_tip = _touch_approach(_prehang(ctx, p.world, product, bar, 0.0))
        if np.linalg.norm(p.world.tcp_matrix()[:3, 3] - at_tip[:3, 3]) > 2e-3:  # not touching the tip yet
            p.move_to_point("approach", pre, f"{standoff * 100:.0f} cm before the bar's tip, the hole "
                                             f"{TOUCH_OFFSET * 1000:.0f} mm above its axis")
            p.contact("touch", standoff, "until the tab touches the bar tip", ignore=ignore)
        p.spiral("search", "find the bar tip with the hole", expected=_prehang(ctx, p.world, product, bar, 0.0),
                 ignore=ignore)
        p.insert("slide_on", "slide the product onto the bar", ignore=ignore)
        p.release()
    yield from _attempt(ctx, world, build)


def _above_container(ctx: Context, plan: Plan, container: str, height: float = 0.06) -> np.ndarray:
    lo, hi = body_aabb(ctx.scene, container)
    T = plan.world.tcp_matrix().copy()
    T[:3, 3] = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] + height + plan.world.held_bottom_below_tcp())
    return T


def ground_putting_into(ctx: Context, world: World):
    """Above the opening, then lower it in: to 2 cm above the floor, or if the wrist would
    hit the rim, only part of the way (it drops the rest)."""
    container = ctx.role("nrp:ContainerRole")
    for height, fraction in ((0.06, 1.0), (0.06, 0.5), (0.15, 0.5), (0.15, 0.0)):
        def build(p: Plan, height=height, fraction=fraction):
            above = _above_container(ctx, p, container, height)
            p.move_to_point("above", above, "above the container's opening")
            lo, _ = body_aabb(ctx.scene, container)
            depth = fraction * max(0.0, above[2, 3] - (lo[2] + 0.02 + p.world.held_bottom_below_tcp()))
            p.move_linear("lower", _above(above, -depth), "lower it into the container")
        yield from _attempt(ctx, world, build)


def _over_container(ctx: Context, world: World, container: str | None = None) -> bool:
    """Whether the held object is above the opening of ``container`` (None: any container)."""
    lo, hi = world.held_aabb()
    centre = (lo + hi) / 2
    for iri in ([container] if container else ctx.scene.individuals):
        if ctx.knowledge.is_instance(iri, SOMA + "DesignedContainer"):
            c_lo, c_hi = body_aabb(ctx.scene, iri)
            if c_lo[0] < centre[0] < c_hi[0] and c_lo[1] < centre[1] < c_hi[1] and lo[2] > c_lo[2]:
                return True
    return False


def _place_poses(ctx: Context, plan: Plan, surface: str) -> Iterator[np.ndarray]:
    """TCP matrices 5 cm above free spots on ``surface``'s top, nearest the robot first.

    A spot is free if no other object stands within 6 cm of it (the things the surface
    is part of, like the shelf around a board, do not count).
    """
    lo, hi = body_aabb(ctx.scene, surface, own=True)
    centre = (lo + hi) / 2
    others = []
    for i, ind in ctx.scene.individuals.items():
        if ind.kind != "body" or i in (surface, plan.world.held) or not _is_object(ctx, i):
            continue
        o_lo, o_hi = body_aabb(ctx.scene, i)
        if not np.all((o_lo[:2] <= centre[:2]) & (centre[:2] <= o_hi[:2]) & (o_lo[2] <= hi[2])):
            others.append((o_lo, o_hi))
    base = ctx.scene.robot_base_pose[:3]
    spots = [(x, y) for x in np.linspace(lo[0] + 0.08, hi[0] - 0.08, 5) for y in np.linspace(lo[1] + 0.08, hi[1] - 0.08, 5)]
    spots = [s for s in spots if np.linalg.norm(np.array([s[0], s[1], hi[2]]) - base) < 0.85]  # UR5e reach
    spots.sort(key=lambda s: abs(np.hypot(s[0] - base[0], s[1] - base[1]) - 0.5))  # comfortable reach first
    found = False
    for x, y in spots:
        if any(o_lo[0] - 0.06 < x < o_hi[0] + 0.06 and o_lo[1] - 0.06 < y < o_hi[1] + 0.06 and o_hi[2] > hi[2] - 0.01
               for o_lo, o_hi in others):
            continue
        found = True
        T = plan.world.tcp_matrix().copy()
        T[:3, 3] = (x, y, hi[2] + 0.05 + plan.world.held_bottom_below_tcp())
        yield T
    if not found:
        ctx.reasons.append(f"{ctx.task.type} ({ctx.task.action}): no free spot on {surface.rsplit('#', 1)[-1]}")


def _ground_place(release: bool):
    def ground(ctx: Context, world: World):
        surface = ctx.role("nrp:Supporter")
        for T in _place_poses(ctx, Plan(ctx, world), surface):
            def build(p: Plan, T=T):
                p.move_to_point("above", T, "above a free spot on the surface")
                p.contact("put_down", 0.05, "down until it rests on the surface", ignore=frozenset({_frame(ctx, surface)}),
                          onto=surface)
                if release:
                    p.release(surface)
            yield from _attempt(ctx, world, build)
    return ground


def ground_releasing(ctx: Context, world: World):
    yield from _attempt(ctx, world, lambda p: p.release(ctx.role("nrp:Supporter")) if p.world.held else None)


def ground_retracting(ctx: Context, world: World):
    def build(p: Plan):
        T = _along_tcp_z(p.world.tcp_matrix(), -p.clearance(0.08))
        p.move_linear("retract", T, "back off along the approach axis", ignore=frozenset({_frame(ctx, ctx.role("nrp:ConnectedObject"))}))
    yield from _attempt(ctx, world, build)


def ground_nothing(ctx: Context, world: World):
    yield world.copy(), []


def _feature(ctx: Context, thing: str, local_type: str) -> str:
    found = queries.feature(ctx.knowledge.kb, thing, NRP + local_type)
    if found is None:
        raise Infeasible(f"{thing.rsplit('#', 1)[-1]} has no nrp:{local_type}")
    return found


def _pegs_near(ctx: Context, world: World, margin: float = 0.01) -> list[str]:
    """The pegs (bars) of the scene whose bounding box comes within ``margin`` of the held product's."""
    lo, hi = world.held_aabb()
    near = []
    for iri in ctx.scene.individuals:
        if iri != world.held and _is_peg(ctx, iri):
            b_lo, b_hi = body_aabb(ctx.scene, iri)
            if np.all(b_lo - margin < hi) and np.all(lo < b_hi + margin):
                near.append(iri)
    return near


def _threaded(ctx: Context, world: World, bar: str, tolerance: float = 0.006) -> bool:
    """Whether the held product's hole is on ``bar`` between its base and tip (within
    ``tolerance``, about the hole's clearance around the bar), in the world's current state."""
    hole = world.frame_matrix(_feature(ctx, world.held, "Hole"))[:3, 3]
    base, tip = ctx.scene.frame_matrix(bar)[:3, 3], ctx.scene.frame_matrix(_feature(ctx, bar, "Tip"))[:3, 3]
    u = np.dot(hole - base, tip - base) / np.dot(tip - base, tip - base)
    return 0.0 <= u <= 1.0 and _distance_to_segment(hole, base, tip) <= tolerance


def _distance_to_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    u = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + u * (b - a))))


def _frame(ctx: Context, iri: str | None) -> str:
    return "" if iri is None else ctx.scene.individuals[iri].frame


def _is_peg(ctx: Context, iri: str | None) -> bool:
    return iri is not None and ctx.knowledge.is_instance(iri, NRP + "Peg")


def _is_object(ctx: Context, iri: str) -> bool:
    return ctx.knowledge.is_designed_object(iri)


#: The grounding rule of every task type abstraction yields.
GROUNDINGS: dict[str, Callable[[Context, World], Iterator[tuple[World, list]]]] = {
    "soma:Reaching": ground_reaching,
    "soma:Grasping": ground_grasping,
    "soma:Releasing": ground_releasing,
    "soma:PickingUp": ground_lifting,
    "soma:Lifting": ground_lifting,
    "nrp:TakingOutOf": ground_taking_out_of,
    "nrp:ExtractHoleFromPeg": ground_extract_from_peg,
    "nrp:ExtractPegFromHole": ground_lifting,
    "soma:Transporting": ground_transporting,
    "nrp:MakingContact": ground_making_contact,
    "nrp:InsertHoleOntoPeg": ground_insert_hole_onto_peg,
    "nrp:PegInHoleInsertion": ground_insert_hole_onto_peg,
    "nrp:PuttingInto": ground_putting_into,
    "soma:Placing": _ground_place(release=True),
    "nrp:Stacking": _ground_place(release=True),
    "soma:PuttingDown": _ground_place(release=False),
    "soma:Retracting": ground_retracting,
    "soma:Holding": ground_nothing,
    "soma:Pushing": ground_lifting,
    "nrp:Sliding": ground_lifting,
}

#: What each role needs of the scene object that plays it, as grounding.pl requirements.
ROLE_REQUIREMENTS = {
    "nrp:GripperRole": ("type(soma:'PrehensileEffector')",),
}
_CARRIER = "any_type([nrp:'PlacementSurface', soma:'DesignedContainer', soma:'DesignedFurniture', nrp:'Peg'])"
TASK_REQUIREMENTS = {
    ("soma:Placing", "nrp:Supporter"): (_CARRIER,),
    ("soma:PuttingDown", "nrp:Supporter"): (_CARRIER,),
    ("soma:Releasing", "nrp:Supporter"): (_CARRIER,),
    ("soma:PickingUp", "nrp:Supporter"): (_CARRIER,),
    ("soma:Lifting", "nrp:Supporter"): (_CARRIER,),
    # (task type, role): requirements
    ("nrp:InsertHoleOntoPeg", "nrp:GraspedObject"): ("feature(nrp:'Hole')",),
    ("nrp:InsertHoleOntoPeg", "nrp:Supporter"): ("type(nrp:'Peg')", "feature(nrp:'Tip')"),
    ("nrp:ExtractHoleFromPeg", "nrp:GraspedObject"): ("feature(nrp:'Hole')",),
    ("nrp:ExtractHoleFromPeg", "nrp:Supporter"): ("type(nrp:'Peg')", "feature(nrp:'Tip')"),
    ("nrp:PuttingInto", "nrp:ContainerRole"): ("type(soma:'DesignedContainer')",),
    ("nrp:TakingOutOf", "nrp:ContainerRole"): ("type(soma:'DesignedContainer')",),
    ("soma:Grasping", "nrp:GraspedObject"): ("feature(nrp:'GraspPoint')",),
}
OBJECT_REQUIREMENTS = ("not_type(soma:'PhysicalEffector')", "not_type(dul:'Agent')")
