"""The kinematic world that grounding validates motions in.

A :class:`World` holds the robot's joint configuration in a scene, what the gripper
holds, and a scratch MuJoCo state for collision queries. Grounding asks it to reach a
TCP pose (:meth:`World.move`); it answers with the new configuration or raises
:class:`Infeasible` saying why: no IK solution, a joint limit, a collision on the
interpolated joint path (robot against the environment), or a gripper too small for the
object. Worlds are cheap to :meth:`copy`, so a search can backtrack.

Usage::

    world = World(scene)
    world.move(pregrasp_pose)                 # joint-space motion (Move to Point)
    world.move(grasp_pose, linear=True)       # Cartesian straight line (Move Linear)
    world.grasp("http://w3id.org/nrp/scene/lab#HealingSalve_0")
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import mujoco
import numpy as np

from nrp.formats.errors import NrpError
from nrp.sim import robot as R
from nrp.sim.control import PATH_CONTACT_TOLERANCE, PATH_STEP
from nrp.sim.geometry import descends, matrix_to_pose, pose_to_matrix, robot_bodies, slerp_matrix
from nrp.sim.kinematics import shared_kinematics
from nrp.sim.scene import Scene

#: Largest joint step (rad) between the checked samples of a path: the physics' own
#: (``sim.control.PATH_STEP``), so grounding refuses what move_to_point would refuse.
JOINT_PATH_STEP = PATH_STEP
#: TCP travel (m) between the IK waypoints of a straight line.
LINE_STEP = 0.01
#: Contacts shallower than this (m) are touching, not colliding: the physics' own threshold.
CONTACT_TOLERANCE = PATH_CONTACT_TOLERANCE
#: How much deeper (m) a contact that exists where a path starts may get along it.
DEEPER = 0.002


#: IK answers by (question, target, reference, seeds): grounding asks the same poses again on
#: every alternative it backtracks over, and the IK is deterministic (fixed RNG seed).
_IK_CACHE: dict[tuple[str, bytes, bytes, int], Any] = {}
_IK_CACHE_SIZE = 20_000


def _memo_ik(question: str, target: np.ndarray, ref: np.ndarray, seeds: int, answer: Callable[[], Any]) -> Any:
    """``answer()`` for an IK ``question`` about a mount-frame target (4, 4) from ``ref`` (6,), memoised."""
    key = (question, np.round(target, 10).tobytes(), np.round(ref, 10).tobytes(), seeds)
    hit = _IK_CACHE.get(key)
    if hit is None:
        if len(_IK_CACHE) >= _IK_CACHE_SIZE:
            _IK_CACHE.clear()
        hit = _IK_CACHE[key] = answer()
    return hit


def _solve_ik(target: np.ndarray, ref: np.ndarray, seeds: int) -> tuple[bool, np.ndarray]:
    """``(success, q (6,))`` for a mount-frame TCP target (4, 4) nearest ``ref`` (6,), memoised."""
    def answer() -> tuple[bool, np.ndarray]:
        res = shared_kinematics().ik(target, seeds=seeds, q0=ref)
        return bool(res.success[0]), res.q[0]

    ok, q = _memo_ik("nearest", target, ref, seeds, answer)
    return ok, q.copy()


def clear_ik_cache() -> None:
    """Forget the memoised IK answers (for cold-start timings)."""
    _IK_CACHE.clear()


class Infeasible(NrpError):
    """A motion or grasp that the robot cannot do in this scene; the message says why."""

    def __init__(self, message: str):
        super().__init__("", message)


@dataclass
class World:
    """Robot configuration ``q`` (6,), held object and its pose in the TCP frame, in a scene."""

    scene: Scene
    q: np.ndarray = field(default_factory=lambda: R.HOME_Q.copy())
    held: str | None = None
    held_in_tcp: np.ndarray | None = None
    path_steps: int = 12

    def __post_init__(self) -> None:
        m = self.scene.model
        self._data = mujoco.MjData(m)
        self._data.qpos[:] = self.scene.data.qpos
        self._arm_qpos = np.array([m.jnt_qposadr[m.joint(n).id] for n in R.ARM_JOINT_NAMES])
        self._robot_bodies = robot_bodies(m, R.BASE_BODY)
        self._robot_mask = np.zeros(m.nbody, dtype=bool)
        self._robot_mask[list(self._robot_bodies)] = True
        self._tcp_site = m.site(R.TCP_SITE).id
        gripper = m.body(R.GRIPPER_BASE_BODY).id
        self._tool_mask = np.array([descends(m, b, gripper) for b in range(m.nbody)])
        self._mount = self.scene.robot_mount_matrix()
        self._mount_inv = np.linalg.inv(self._mount)

    def copy(self) -> "World":
        """An independent copy (same scene), for backtracking."""
        w = World(self.scene, self.q.copy(), self.held,
                  None if self.held_in_tcp is None else self.held_in_tcp.copy(), self.path_steps)
        w._data.qpos[:] = self._data.qpos
        return w

    # -------------------------------------------------------------- kinematics
    def tcp_matrix(self, q: np.ndarray | None = None) -> np.ndarray:
        """(4, 4) world pose of the TCP at ``q`` (default: the current configuration)."""
        q = self.q if q is None else q
        T = shared_kinematics().fk(q)[0]
        return self._mount @ T

    def tcp_pose(self) -> np.ndarray:
        """(7,) world pose of the TCP now."""
        return matrix_to_pose(self.tcp_matrix())

    def solve(self, pose_world, q_near: np.ndarray | None = None, seeds: int = 8) -> np.ndarray:
        """Joint configuration (6,) for a world TCP pose, closest to ``q_near``; raises Infeasible."""
        target = self._mount_inv @ pose_to_matrix(pose_world)
        ref = self.q if q_near is None else q_near
        ok, q = _solve_ik(target, np.asarray(ref, dtype=float), seeds)
        if not ok:
            p = np.asarray(pose_world)[:3] if np.ndim(pose_world) == 1 else np.asarray(pose_world)[:3, 3]
            raise Infeasible(f"no IK solution for the TCP at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f})")
        return q

    # -------------------------------------------------------------- collisions
    def _body_id(self, iri_or_body: str) -> int:
        """MuJoCo body id of a scene individual (IRI) or of a body name."""
        ind = self.scene.individuals.get(iri_or_body)
        return self.scene.model.body(ind.frame if ind is not None else iri_or_body).id

    def _place(self, q: np.ndarray) -> None:
        """Put the arm at ``q`` and the held object where the TCP carries it; run MuJoCo's
        kinematics and collision detection on the scratch data."""
        d, m = self._data, self.scene.model
        d.qpos[self._arm_qpos] = q
        mujoco.mj_kinematics(m, d)
        if self.held is not None:
            T_tcp = np.eye(4)
            T_tcp[:3, :3] = d.site_xmat[self._tcp_site].reshape(3, 3)
            T_tcp[:3, 3] = d.site_xpos[self._tcp_site]
            T = T_tcp @ self.held_in_tcp
            adr = m.jnt_qposadr[m.body_jntadr[self._body_id(self.held)]]
            d.qpos[adr:adr + 3] = T[:3, 3]
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).ravel())
            d.qpos[adr + 3:adr + 7] = quat
            mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)

    def _contacts(self, q: np.ndarray, ignore: frozenset[str]) -> dict[tuple[int, int], float]:
        """``{(body, body): depth}`` of the unexpected contacts at ``q``: robot with world, held
        object with world, robot with itself (not the gripper with itself, nor robot with held
        object; MuJoCo already leaves out neighbouring links), bodies in ``ignore`` left out,
        deeper than :data:`CONTACT_TOLERANCE`."""
        self._place(q)
        m, d = self.scene.model, self._data
        n = d.ncon
        if n == 0:
            return {}
        dist = d.contact.dist[:n]
        b1, b2 = m.geom_bodyid[d.contact.geom1[:n]], m.geom_bodyid[d.contact.geom2[:n]]
        held = -1 if self.held is None else self._body_id(self.held)
        ignored = np.array([self._body_id(i) for i in ignore], dtype=int)
        r1, r2 = self._robot_mask[b1], self._robot_mask[b2]
        h1, h2 = b1 == held, b2 == held
        robot_world = (r1 != r2) & ~h1 & ~h2
        held_world = (h1 != h2) & ~r1 & ~r2
        robot_self = r1 & r2 & ~(self._tool_mask[b1] & self._tool_mask[b2])
        keep = (dist < -CONTACT_TOLERANCE) & (robot_world | held_world | robot_self) & \
            ~np.isin(b1, ignored) & ~np.isin(b2, ignored)
        out: dict[tuple[int, int], float] = {}
        for i in np.flatnonzero(keep):
            pair = (int(min(b1[i], b2[i])), int(max(b1[i], b2[i])))
            out[pair] = max(out.get(pair, 0.0), float(-dist[i]))
        return out

    def collisions(self, q: np.ndarray, ignore: frozenset[str] = frozenset()) -> list[str]:
        """Names of the bodies in unexpected contact at ``q`` (``"link <-> Table_0"``): the
        robot or the held object with the world, or the arm with itself (see :meth:`_contacts`);
        the bodies named in ``ignore`` (e.g. the object about to be grasped) do not count."""
        m = self.scene.model
        return [f"{m.body(a).name} <-> {m.body(b).name}" for a, b in self._contacts(q, ignore)]

    def penetration(self, q: np.ndarray, ignore: frozenset[str] = frozenset()) -> float:
        """How deep (m, >= 0) the robot reaches into the environment at ``q``."""
        self._place(q)
        m, d = self.scene.model, self._data
        ignored = {m.body(n).id for n in ignore}
        depth = 0.0
        for c in d.contact[:d.ncon]:
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            if b1 in ignored or b2 in ignored or (b1 in self._robot_bodies) == (b2 in self._robot_bodies):
                continue
            depth = max(depth, -c.dist)
        return depth

    def _check_path(self, qs: list[np.ndarray], ignore: frozenset[str]) -> None:
        """Raise :class:`Infeasible` at the first unexpected contact along ``qs``. As in the
        physics' check (:meth:`nrp.sim.control.Controller.path_contacts`), pairs already in contact
        where the path starts (a product leaving what it stands on) count only if they get
        :data:`DEEPER` deeper."""
        start = self._contacts(self.q, ignore)
        m = self.scene.model
        for q in qs:
            for (a, b), depth in self._contacts(q, ignore).items():
                if depth > start.get((a, b), -np.inf) + (DEEPER if (a, b) in start else 0.0):
                    raise Infeasible(f"collision on the path: {m.body(a).name} <-> {m.body(b).name} "
                                     f"({depth * 1000:.1f} mm deep)")

    # ------------------------------------------------------------------ motions
    def move(self, pose_world, *, linear: bool = False, ignore: frozenset[str] = frozenset()) -> np.ndarray:
        """Move the TCP to a world pose; returns the new q or raises :class:`Infeasible`.

        Joint-space motions check the straight joint-space path; linear ones solve IK along
        the straight Cartesian line, which must stay continuous (no jump between solutions).
        """
        goal = pose_to_matrix(pose_world)
        if linear:
            qs = self._linear_path(goal)
            if not np.all((qs[-1] >= R.JOINT_LIMITS_LOWER) & (qs[-1] <= R.JOINT_LIMITS_UPPER)):
                raise Infeasible("the goal configuration is outside the joint limits")
            self._check_path(qs, ignore)
            self.q = qs[-1]
            return self.q
        return self._joint_move(goal, ignore)

    def _joint_move(self, goal: np.ndarray, ignore: frozenset[str]) -> np.ndarray:
        """A straight joint-space motion to the world TCP pose ``goal`` (4, 4) by the first IK
        solution, nearest first, whose path is free (as the physics' move_to_point chooses)."""
        target = self._mount_inv @ goal
        solutions = _memo_ik("all", target, self.q, 0, lambda: shared_kinematics().ik_solutions(target, self.q))
        if not solutions:
            p = goal[:3, 3]
            raise Infeasible(f"no IK solution for the TCP at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f})")
        first: Infeasible | None = None
        for q_goal in solutions:
            n = max(self.path_steps, int(np.ceil(np.max(np.abs(q_goal - self.q)) / JOINT_PATH_STEP)))
            qs = [self.q + u * (q_goal - self.q) for u in np.linspace(0.0, 1.0, n + 1)[1:]]
            try:
                self._check_path(qs, ignore)
            except Infeasible as exc:
                first = first or exc
                continue
            self.q = q_goal.copy()
            return self.q
        raise Infeasible(f"{first} (every one of {len(solutions)} IK solutions)")

    def _linear_path(self, goal: np.ndarray) -> list[np.ndarray]:
        """Joint configurations along the straight Cartesian line to ``goal`` (4, 4): IK
        waypoints every :data:`LINE_STEP` of travel, joint-interpolated between them at
        :data:`JOINT_PATH_STEP`; raises :class:`Infeasible` at a joint jump.

        All waypoints are solved in one batched IK call, each seeded with the joint-space
        interpolation to the goal's solution; where that fails (or jumps), the waypoints
        are solved one by one, each warm-started from the previous one.
        """
        start = self.tcp_matrix()
        steps = max(self.path_steps // 2, int(np.ceil(np.linalg.norm(goal[:3, 3] - start[:3, 3]) / LINE_STEP)))
        us = np.linspace(0.0, 1.0, steps + 1)[1:]
        Ts = np.repeat(start[None], len(us), axis=0)
        Ts[:, :3, 3] = (1 - us)[:, None] * start[:3, 3] + us[:, None] * goal[:3, 3]
        for k, u in enumerate(us):
            Ts[k, :3, :3] = slerp_matrix(start[:3, :3], goal[:3, :3], u)
        q_goal = self.solve(goal, self.q, seeds=2)
        guesses = self.q + us[:, None] * (q_goal - self.q)
        res = shared_kinematics().ik(self._mount_inv @ Ts, seeds=1, q0=guesses)
        waypoints = res.q
        if not bool(res.success.all()) or not self._continuous(waypoints):
            waypoints, q = [], self.q
            for T in Ts:
                q = self.solve(T, q, seeds=2)   # warm-started from the previous waypoint
                waypoints.append(q)
            waypoints = np.array(waypoints)
            if not self._continuous(waypoints):
                raise Infeasible("the straight line passes a singularity (joint jump > 0.5 rad)")
        qs, q = [], self.q
        for q_next in waypoints:   # joint interpolation between the waypoints, densely checked
            n = max(2, int(np.ceil(np.max(np.abs(q_next - q)) / JOINT_PATH_STEP)))
            qs.extend(q + u * (q_next - q) for u in np.linspace(0.0, 1.0, n + 1)[1:])
            q = q_next
        return qs

    def _continuous(self, waypoints: np.ndarray) -> bool:
        """No joint moves more than 0.5 rad between consecutive waypoints (N, 6) from ``q``."""
        steps = np.diff(np.vstack([self.q[None], waypoints]), axis=0)
        return bool(np.max(np.abs(steps)) <= 0.5)

    # ------------------------------------------------------------------ gripper
    def grasp(self, obj: str, width: float) -> None:
        """Hold ``obj`` (scene IRI) where it is now, if the gripper opens wide enough for ``width``."""
        if width > R.GRIPPER_MAX_OPENING - 0.005:
            raise Infeasible(f"the object is {width * 1000:.0f} mm wide; the gripper opens to "
                             f"{R.GRIPPER_MAX_OPENING * 1000:.0f} mm")
        self._place(self.q)
        T_obj = self.scene.frame_matrix(obj, self._data)
        self.held = obj
        self.held_in_tcp = np.linalg.inv(self.tcp_matrix()) @ T_obj

    def release(self) -> str | None:
        """Let go of the held object (it stays where it is); returns its IRI."""
        self._place(self.q)
        obj, self.held, self.held_in_tcp = self.held, None, None
        return obj

    def frame_matrix(self, iri: str) -> np.ndarray:
        """(4, 4) world pose of a scene individual or feature now (a held one moves with the TCP)."""
        self._place(self.q)
        return self.scene.frame_matrix(iri, self._data)

    def support_gap(self, onto: str | None = None) -> float:
        """How far (m) the held object's bottom is above the highest thing beneath it (may be
        < 0); with ``onto`` (a scene IRI), above the highest part of that thing beneath it."""
        lo, hi = self.held_aabb()
        m = self.scene.model
        held_root = m.body(self.scene.individuals[self.held].frame).id
        onto_root = None if onto is None else m.body(self.scene.individuals[onto].frame).id
        top = -np.inf
        for g in range(m.ngeom):
            b = m.geom_bodyid[g]
            if b in self._robot_bodies or descends(m, b, held_root) or m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
                continue
            if onto_root is not None and not descends(m, b, onto_root):
                continue
            g_lo, g_hi = _geom_aabb(m, self._data, g)
            if g_lo[0] < hi[0] and g_hi[0] > lo[0] and g_lo[1] < hi[1] and g_hi[1] > lo[1] and g_lo[2] < hi[2]:
                top = max(top, g_hi[2])
        return float(lo[2] - top)

    def held_aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """World bounds ``(lo (3,), hi (3,))`` of the held object where the TCP carries it now."""
        self._place(self.q)
        return body_aabb(self.scene, self.held, self._data)

    def held_bottom_below_tcp(self) -> float:
        """How far the held object's lowest point is below the TCP (m), 0 if nothing is held."""
        if self.held is None:
            return 0.0
        return float(self.tcp_matrix()[2, 3] - self.held_aabb()[0][2])


def body_aabb(scene: Scene, iri: str, data: mujoco.MjData | None = None,
              own: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """World axis-aligned bounds ``(lo (3,), hi (3,))`` of an individual's body and its
    children (``own``: of its body alone, e.g. a table without what is mounted on it)."""
    m, d = scene.model, scene.data if data is None else data
    root = m.body(scene.individuals[scene.iri(iri)].frame).id
    bodies = {root} if own else {b for b in range(m.nbody) if descends(m, b, root)}
    boxes = [_geom_aabb(m, d, g) for g in range(m.ngeom) if m.geom_bodyid[g] in bodies]
    if not boxes:
        p = d.xpos[root]
        return p.copy(), p.copy()
    return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def _geom_aabb(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> tuple[np.ndarray, np.ndarray]:
    """World axis-aligned bounds of one geom."""
    center, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
    pts = d.geom_xpos[g] + (center + half * _CORNERS) @ d.geom_xmat[g].reshape(3, 3).T
    return pts.min(axis=0), pts.max(axis=0)
