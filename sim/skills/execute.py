"""Execute a source program (:class:`nrp.formats.program.Program`) in the MuJoCo physics.

::

    from nrp.formats.program import Program
    from nrp.sim.execute import run_program
    program = Program.load("tests/data/sim/lab_hang.json")
    goal = {"relation": "hangs_on", "object": scene.iri("HealingSalve_0"), "target": scene.iri("ShelfMountingBar_0")}
    report = run_program(program, scene, perturb_seed=3, goal=goal)
    report.success, report.task_success, report.failed     # (True, True, None)
    report.skill_results[0].trajectory.shape                 # (T, 22), see nrp.formats.trajectories.COLUMNS
    save_trajectories("run.npz", report.skill_results)       # for training

The scene is reset to its initial state (keyframe ``home``, bars at their nominal places)
and, with ``perturb_seed``, perturbed (:func:`nrp.sim.perturb.perturb`). Skills run in program
order (subprograms, then their skills) on one :class:`nrp.sim.control.Controller`; execution stops
at the first failing skill. With a ``goal`` (see :func:`nrp.sim.goals.check_goal`) the physics runs
on for ``settle`` s after the last skill and the goal is checked (``task_success``); without one
``task_success`` is ``None``. The physics state is left as the execution ended.

**Shared beginnings.** Runs of one program in one perturbed world that differ only in the
parameters of later skills begin with the same physics: :func:`run_prefix` runs the first
``count`` skills once and keeps the exact state after them (MuJoCo data, the model's bars and
gripper settings, the controller), and ``run_program(..., resume=prefix)`` runs the rest from
there. The outcome is the one a whole run gives, to the bit (MuJoCo is deterministic;
``tests/test_close_loop.py`` checks it), in less time::

    prefix = run_prefix(program, scene, 6, perturb_seed=3)      # the skills before the search
    for values in candidates:                                    # parameters of later skills only
        report = run_program(program.with_values(values), scene, goal=goal, resume=prefix)
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import mujoco
import numpy as np

from nrp.formats.trajectories import load_trajectories, save_trajectories
from nrp.sim.control import Controller
from nrp.sim.skills import execute_skill
from nrp.sim.skills.goals import GoalCheck, check_goal
from nrp.sim.skills.outcome import SkillResult
from nrp.sim.skills.perturb import Perturbation, perturb, unperturb

__all__ = ["Checkpoint", "ExecutionReport", "Prefix", "checkpoint", "load_trajectories", "restore", "run_prefix",
           "run_program", "run_skills", "save_trajectories"]


@dataclass
class ExecutionReport:
    """The outcome of :func:`run_program`.

    ``success``: every skill succeeded; ``task_success``: the goal holds afterwards (``None``
    without a goal); ``failed``: ``"subprogram/skill"`` of the failing skill; ``sim_time`` and
    ``wall_time`` in seconds (``real_time_factor`` = their ratio).
    """

    success: bool
    skill_results: list[SkillResult]
    task_success: bool | None
    sim_time: float
    wall_time: float
    failed: str | None = None
    goal: GoalCheck | None = None
    perturbation: Perturbation | None = None
    paths: list[str] = field(default_factory=list)    # "subprogram/skill" of each result

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_time / self.wall_time if self.wall_time > 0 else float("inf")

    def summary(self) -> str:
        """One line per executed skill, then the outcome."""
        lines = [f"{path:<28} {r.skill:<28} {'ok  ' if r.success else 'FAIL'} {r.duration:6.2f} s  {r.reason}"
                 for path, r in zip(self.paths, self.skill_results)]
        task = "n/a" if self.task_success is None else ("yes" if self.task_success else "no")
        lines.append(f"success={self.success} task_success={task} sim {self.sim_time:.2f} s, wall "
                     f"{self.wall_time:.2f} s ({self.real_time_factor:.1f}x real time)"
                     + (f"; goal: {self.goal.reason}" if self.goal is not None else ""))
        return "\n".join(lines)


_MODEL_STATE = ("body_pos", "actuator_gainprm", "actuator_biasprm", "actuator_forcerange")
_OWN = ("scene", "model", "data", "scratch")      # controller attributes that are not its state


@dataclass
class Prefix:
    """The state after the first ``count`` skills of a run (:func:`run_prefix`): their results,
    the MuJoCo data, the model arrays skills and perturbations change, the controller's state
    (with its scratch data, whose warm start the kinematic checks use).
    ``skills`` holds those skills' JSON (a resumed program must begin with them)."""

    count: int
    skills: list[dict]
    results: list[SkillResult]
    paths: list[str]
    failed: str | None
    data: Any
    model_state: dict[str, Any]
    controller: dict[str, Any]
    scratch: Any
    perturbation: Perturbation | None
    start_time: float
    wall_time: float

    def restore(self, scene, record: bool) -> Controller:
        """Put ``scene`` in this state; returns a controller continuing the run."""
        m = scene.model
        for name, value in self.model_state.items():
            getattr(m, name)[:] = value
        mujoco.mj_copyData(scene.data, m, self.data)
        ctl = Controller.__new__(Controller)
        ctl.__dict__.update(copy.deepcopy(self.controller))
        ctl.scene, ctl.model, ctl.data, ctl.scratch = scene, m, scene.data, copy.copy(self.scratch)
        ctl.recording_enabled = record
        return ctl


def run_prefix(program, scene, count: int, *, perturb_seed: int | None = None, record: bool = True,
               perturbation: Mapping[str, Any] | None = None) -> Prefix:
    """Run the first ``count`` skills of ``program`` (from the reset, perturbed world, as
    :func:`run_program` does) and keep the state after them (module docs). Stops early at a
    failing skill (a resumed run then fails there too)."""
    skills = list(program.skills())
    if not 0 <= count <= len(skills):
        raise ValueError(f"prefix of {count} skills: program {program.name!r} has {len(skills)}")
    wall = time.perf_counter()
    unperturb(scene)
    scene.reset()
    applied = perturb(scene, perturb_seed, **dict(perturbation or {})) if perturb_seed is not None else None
    ctl = Controller(scene, record=record)
    t0 = ctl.time
    results, paths, failed = [], [], None
    for sub, skill in skills[:count]:
        results.append(execute_skill(ctl, skill))
        paths.append(f"{sub.name}/{skill.name}")
        if not results[-1].success:
            failed = paths[-1]
            break
    state = {k: copy.deepcopy(v) for k, v in ctl.__dict__.items() if k not in _OWN}
    return Prefix(count, [skill.to_json() for _, skill in skills[:count]], results, paths, failed,
                  copy.copy(scene.data), {k: getattr(scene.model, k).copy() for k in _MODEL_STATE}, state,
                  copy.copy(ctl.scratch), applied,
                  t0, time.perf_counter() - wall)


def run_program(program, scene, *, perturb_seed: int | None = None, record: bool = True,
                goal: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None, reset: bool = True,
                settle: float = 0.5, perturbation: Mapping[str, Any] | None = None,
                controller: Controller | None = None, resume: Prefix | None = None,
                progress: Callable[[int, int, str], None] | None = None) -> ExecutionReport:
    """Run ``program`` in ``scene``'s physics (module docs).

    Args:
        program: the source program.
        scene: a :class:`nrp.sim.scene.Scene` (or a ``model``/``data`` holder with our robot).
        perturb_seed: perturb the initial world with this seed (``None``: nominal world).
        record: record the skills' trajectories.
        goal: the task's goal, checked after the execution.
        reset: start from the scene's initial state (and nominal bar positions).
        settle: seconds the physics runs on before the goal check.
        perturbation: keyword arguments of :func:`nrp.sim.perturb.perturb` (``bar_tip``, ``product``,
            ``bar_shift``; :meth:`nrp.sim.skills.perturb.Variation.kwargs`).
        controller: run on this controller instead of a new one (``reset`` must be False).
        progress: called as ``progress(i, n, "subprogram/skill")`` before each of the ``n`` skills.
        resume: continue the run a :func:`run_prefix` of this program began (module docs); the
            program must begin with that prefix's skills (``perturb_seed`` is the prefix's).
    """
    if resume is not None:
        return _resume(program, scene, resume, record, goal, settle)
    if program.scene and getattr(scene, "name", None) and program.scene != scene.name:
        raise ValueError(f"program {program.name!r} is for scene {program.scene!r}, not {scene.name!r}")
    wall = time.perf_counter()
    applied = None
    if reset:
        if controller is not None:
            raise ValueError("a given controller runs on the current state: pass reset=False")
        unperturb(scene)
        scene.reset()
        if perturb_seed is not None:
            applied = perturb(scene, perturb_seed, **dict(perturbation or {}))
    elif perturb_seed is not None:
        raise ValueError("perturb_seed needs reset=True")
    ctl = controller or Controller(scene, record=record)
    t0 = ctl.time
    results: list[SkillResult] = []
    paths: list[str] = []
    failed = _run_skills(ctl, list(program.skills()), results, paths, progress)
    return _report(ctl, scene, goal, settle, results, paths, failed, t0, wall, applied)


def _run_skills(ctl: Controller, skills: Sequence, results: list[SkillResult], paths: list[str],
                progress: Callable[[int, int, str], None] | None = None) -> str | None:
    """Execute ``skills`` ((subprogram, skill) pairs) in order on ``ctl``, appending to ``results``
    and ``paths``, up to the first that fails; returns its path (``None``: all succeeded)."""
    done = len(results)
    for i, (sub, skill) in enumerate(skills):
        if progress is not None:
            progress(done + i, done + len(skills), f"{sub.name}/{skill.name}")
        results.append(execute_skill(ctl, skill))
        paths.append(f"{sub.name}/{skill.name}")
        if not results[-1].success:
            return paths[-1]
    return None


def _report(ctl: Controller, scene, goal, settle: float, results: list[SkillResult], paths: list[str],
            failed: str | None, t0: float, wall: float, applied) -> ExecutionReport:
    """The run's report, after the goal check (``settle`` s of physics first) if there is a goal;
    ``t0`` the controller's time at the start, ``wall`` the wall clock's."""
    checked = None
    if goal is not None:
        ctl.hold(settle)
        checked = check_goal(scene, goal)
    return ExecutionReport(success=failed is None, skill_results=results,
                           task_success=None if checked is None else bool(checked), sim_time=ctl.time - t0,
                           wall_time=time.perf_counter() - wall, failed=failed, goal=checked,
                           perturbation=applied, paths=paths)


def _resume(program, scene, prefix: Prefix, record: bool, goal, settle: float) -> ExecutionReport:
    skills = list(program.skills())
    if [skill.to_json() for _, skill in skills[:prefix.count]] != prefix.skills:
        raise ValueError(f"program {program.name!r} does not begin with the {prefix.count} skills of the prefix")
    wall = time.perf_counter() - prefix.wall_time           # the prefix's own wall time counts
    ctl = prefix.restore(scene, record)
    results, paths, failed = list(prefix.results), list(prefix.paths), prefix.failed
    if failed is None:
        failed = _run_skills(ctl, skills[prefix.count:], results, paths)
    return _report(ctl, scene, goal, settle, results, paths, failed, prefix.start_time, wall, prefix.perturbation)


# ------------------------------------------------------------------ checkpoints
#: The controller's own state besides the physics (what a skill may change).
_CONTROLLER_STATE = ("q_cmd", "held", "steps", "_bias_force", "_bias_torque", "_bias_rot", "_bias_world", "_bias_com",
                     "_filter_in", "_filter_live", "_filter_read")


@dataclass
class Checkpoint:
    """The physics and controller state at one moment, to go back to (:func:`restore`)."""

    data: mujoco.MjData
    controller: dict[str, Any]
    grip: tuple[np.ndarray, np.ndarray, np.ndarray]


def checkpoint(ctl: Controller) -> Checkpoint:
    """The state of ``ctl`` and its physics now: the physics data, the controller's commands
    and force-sensor bias, and the gripper servo (which ``grasp`` tunes in the model)::

        cp = checkpoint(ctl); run_skills(ctl, skills); restore(ctl, cp)   # as if nothing ran
    """
    m, a = ctl.model, ctl.grip_act
    return Checkpoint(copy.copy(ctl.data), {k: copy.deepcopy(getattr(ctl, k)) for k in _CONTROLLER_STATE},
                      (m.actuator_gainprm[a].copy(), m.actuator_biasprm[a].copy(), m.actuator_forcerange[a].copy()))


def restore(ctl: Controller, cp: Checkpoint) -> None:
    """Put ``ctl`` and its physics back to the checkpoint ``cp``."""
    m, a = ctl.model, ctl.grip_act
    mujoco.mj_copyData(ctl.data, m, cp.data)
    for k, v in cp.controller.items():
        setattr(ctl, k, copy.deepcopy(v))
    m.actuator_gainprm[a], m.actuator_biasprm[a], m.actuator_forcerange[a] = cp.grip


def run_skills(ctl: Controller, skills: Iterable) -> tuple[bool, list[SkillResult]]:
    """Run ``skills`` (:class:`~nrp.formats.program.Skill`) on ``ctl`` from its current state,
    stopping at the first that fails; ``(all succeeded, results)``."""
    results = []
    for skill in skills:
        results.append(execute_skill(ctl, skill))
        if not results[-1].success:
            return False, results
    return True, results
