"""Execution in the MuJoCo physics: the skills of :data:`nrp.formats.skill_types.SKILL_TYPES`, whole
programs (:mod:`nrp.sim.skills.execute`), the goals a run is judged by (:mod:`nrp.sim.skills.goals`)
and the perturbations it is tried under (:mod:`nrp.sim.skills.perturb`).

Each skill is a function ``skill(ctl, **params) -> SkillResult`` taking exactly the parameters
of its registry entry (same names, the registry's units: metres, m/s, N; poses are world TCP
poses ``[x, y, z, qx, qy, qz, qw]``, directions and axes are in the TCP frame at the skill's
start)::

    from nrp.sim.control import Controller
    from nrp.sim.skills import execute_skill
    from nrp.sim.skills.cartesian import move_linear_relative_contact
    ctl = Controller(scene)
    result = move_linear_relative_contact(ctl, direction=(0, 0, 1), max_distance=0.05, force_threshold=5,
                                          vel=0.01, acc=0.1)
    result.success, result.reason, result.duration, result.trajectory.shape   # (True, '...', 1.2, (61, 22))
    execute_skill(ctl, skill)            # a nrp.formats.program.Skill

What each skill does (forces are those the tool exerts on the environment, tared at the
skill's start when the tool touches nothing, see :mod:`nrp.sim.control`):

``move_to_point``
    With a ``path`` (joint waypoints planned e.g. by :mod:`nrp.shadow.planner`): the path must start
    at the current configuration and end at the goal (2 mm, 0.01 rad); the polyline through it
    is checked for contacts like below and followed with a trapezoidal profile in path length
    (peak TCP speed ``vel``, acceleration ``acc``, joint speed <= 1 rad/s). Without one:
    IK of the goal (batched DLS of :mod:`nrp.sim.kinematics` from several seeds), the solutions
    ordered by joint distance from the current configuration; the first whose straight
    joint-space path is free of unexpected contacts (:meth:`Controller.path_contacts`, the
    held object carried along) is executed with a trapezoidal profile whose peak TCP speed
    and acceleration are ``vel`` and ``acc`` (joint speed <= 1 rad/s). Fails when no IK
    solution exists ("unreachable"), when every path collides, or when the arm does not
    arrive (2 mm, 0.01 rad).
``move_linear``
    Straight line (position) and constant-axis rotation from the current pose to ``goal``,
    trapezoidal in the path length (rotation counts 0.1 m per rad), differential IK every
    control tick. The line is first followed kinematically (reachability, collisions); fails
    if that fails or the arm does not arrive.
``move_linear_relative_contact``
    Moves along ``direction`` with a trapezoidal profile over ``max_distance`` and stops as
    soon as the force along the motion reaches ``force_threshold`` (success), then holds the
    arm there pushing with the threshold force; fails if ``max_distance`` passes without contact.
``spiral_search_relative``
    First presses along TCP z (admittance) until the force reaches ``min_force``; from there
    an Archimedean spiral in the TCP's x-y plane (radius ``extents/2``, ``path_increment``
    between windings, trapezoidal in arc length with ``vel``/``acc``) while an admittance law
    keeps the pressing force near ``min_force + 0.25 (max_force - min_force)`` (at most
    1.5 ``min_force``). Success when the TCP has advanced more than ``min_depth`` along z
    beyond the contact; failure when the force exceeds ``max_force``, the advance exceeds
    ``max_depth``, or the spiral ends.
``insert``
    Moves ``distance`` along ``axis`` (trapezoidal) while yielding to lateral forces
    (admittance, up to 1 cm off the line); fails as soon as the force exceeds ``max_force``
    or if the arm does not arrive (2 mm short).
``grasp``
    Closes with the pad force limited to ``force``; success if the fingers stopped on a
    body touched by both fingers (it becomes the *held* object) without closing fully.
``release`` / ``open_gripper``
    Open to ``width``; success when the opening is reached (release: and the held object
    no longer touches both fingers).
``close_gripper``
    Closes to ``width`` with the force limit; success when the width is reached or the
    fingers are stopped by an object between them (then held).
``follow_path_force``
    Hybrid force-position control along a planned Cartesian ``path`` of TCP poses (e.g. a
    coverage path of :mod:`nrp.sim.coverage`): trapezoidal in arc length (``vel``, ``acc``),
    with an admittance law along each pose's z axis that keeps the force the tool exerts at
    ``force``, the commanded pose moved at most ``max_deviation`` off the path along that axis.
    Starts where a contact move stopped (within ``max_deviation`` of the first pose along its
    axis, 2 mm across); fails above ``max_force`` or when contact is lost. Its ``info`` holds the
    force error against the set-point (mean, RMS, max) and the largest offset.
``move_to_region``
    Samples ``attempts`` goal poses in the box (the centre first, then uniform), and moves
    like ``move_to_point`` to the first reachable one with a collision-free path.

The skills live in :mod:`~nrp.sim.skills.joint`, :mod:`~nrp.sim.skills.cartesian` and
:mod:`~nrp.sim.skills.gripper`, the hybrid force-position path in
:mod:`~nrp.sim.skills.path_force`; what they share (the result, how a skill ends, the recorder)
in :mod:`~nrp.sim.skills.outcome`. Every skill records its trajectory
(:data:`nrp.formats.trajectories.COLUMNS`, 50 Hz), which
:func:`nrp.formats.trajectories.save_trajectories` writes to disk.
"""
from __future__ import annotations

import inspect
from typing import Callable, Mapping

from nrp.sim.control import Controller
from nrp.sim.skills.cartesian import insert, move_linear, move_linear_relative_contact, spiral_search_relative
from nrp.sim.skills.gripper import close_gripper, grasp, open_gripper, release
from nrp.sim.skills.joint import move_to_point, move_to_region
from nrp.sim.skills.outcome import SkillResult
from nrp.sim.skills.path_force import follow_path_force

__all__ = ["SKILLS", "execute_skill", "skill_parameters"]


#: The skill functions by skill type; their parameters are those of :data:`nrp.formats.skill_types.SKILL_TYPES`.
SKILLS: Mapping[str, Callable[..., SkillResult]] = {
    "move_to_point": move_to_point,
    "move_linear": move_linear,
    "move_linear_relative_contact": move_linear_relative_contact,
    "spiral_search_relative": spiral_search_relative,
    "insert": insert,
    "grasp": grasp,
    "release": release,
    "open_gripper": open_gripper,
    "close_gripper": close_gripper,
    "follow_path_force": follow_path_force,
    "move_to_region": move_to_region,
}


def skill_parameters(skill_type: str) -> tuple[str, ...]:
    """The parameter names of a skill function (without ``ctl`` and ``name``)."""
    sig = inspect.signature(SKILLS[skill_type])
    return tuple(p for p in sig.parameters if p not in ("ctl", "name"))


def execute_skill(ctl: Controller, skill) -> SkillResult:
    """Execute a :class:`nrp.formats.program.Skill` (its type's function with its parameter values)."""
    if skill.type not in SKILLS:
        raise ValueError(f"no simulation of skill type {skill.type!r}")
    values = {k: p.value for k, p in skill.params.items()}
    return SKILLS[skill.type](ctl, **values, name=skill.name)
