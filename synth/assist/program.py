"""The grounded metatask as an nrp program (``nrp-program/1``): one subprogram per pass over the
planned tool path, each an approach, a contact move, the hybrid force-position path and a
retract; every skill's provenance says which answer or knowledge-base rule set its values.
Running it in the surface-treatment cell and measuring the run (force tracking, coverage of the
seeded defects) is :func:`run_treatment`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from nrp.formats.namespaces import curie
from nrp.formats.program import Program, Provenance, Skill, Subprogram
from nrp.sim.cells.blade import SCENE, BladeCell
from nrp.sim.coverage import defect_coverage
from nrp.sim.geometry import matrix_to_pose, pose_to_matrix
from nrp.sim.skills.execute import run_program

__all__ = ["TreatmentPlan", "run_treatment", "treatment_program"]

#: How far above the path's first pose the approach stops, and how far the retract lifts (m).
APPROACH = 0.02
RETRACT = 0.03
#: The contact move's speed (m/s) and the bounds of its force threshold (N; half the set-point in
#: between). Touching faster, or stopping at a lower force, leaves an impact transient that the path
#: skill's first ticks read as a force far above the set-point (measured in the cell: 20-37 N at
#: 10 mm/s or a 1-2 N threshold, with set-points of 1-4 N).
TOUCH_SPEED = 0.005
TOUCH_FORCE = (3.0, 5.0)
#: The bound of the path skill's deviation from the planned path along the tool axis (m).
MAX_DEVIATION = 0.004


@dataclass(frozen=True)
class TreatmentPlan:
    """What the program is made of: the path (N, 7), the force (N) and speed (m/s), the passes,
    and the provenance texts of the values (``force``, ``path``, ``passes``)."""

    name: str
    metatask_type: str
    workpiece: str
    description: str
    path: np.ndarray
    force: float
    velocity: float
    passes: int
    sources: dict[str, str]
    facts: tuple[str, ...] = ()


def _lifted(pose: Sequence[float], distance: float) -> list[float]:
    T = pose_to_matrix(np.asarray(pose, float))
    T[:3, 3] -= distance * T[:3, 2]
    return [round(float(v), 6 if i < 3 else 7) for i, v in enumerate(matrix_to_pose(T))]


def treatment_program(plan: TreatmentPlan) -> Program:
    """The program of ``plan`` (module docs)."""
    path = [tuple(round(float(v), 6 if i < 3 else 7) for i, v in enumerate(pose)) for pose in plan.path]
    max_force = min(40.0, max(plan.force * 2.0, plan.force + 10.0))
    touch = max(TOUCH_FORCE[0], min(0.5 * plan.force, TOUCH_FORCE[1]))
    subprograms = []
    for k in range(plan.passes):
        skills = [
            Skill("move_linear", "approach", {"goal": _lifted(path[0], APPROACH), "vel": 0.1, "acc": 0.25},
                  Provenance(note=f"{APPROACH * 1000:.0f} mm above the path's first pose, along the surface normal")),
            Skill("move_linear_relative_contact", "touch",
                  {"direction": (0.0, 0.0, 1.0), "max_distance": 0.04, "force_threshold": touch, "vel": TOUCH_SPEED,
                   "acc": 0.1}, Provenance(note="down the tool axis until the pad touches the surface")),
            Skill("follow_path_force", "treat",
                  {"path": path, "force": plan.force, "max_deviation": MAX_DEVIATION, "max_force": max_force,
                   "vel": plan.velocity, "acc": 0.1},
                  Provenance(task_type=plan.metatask_type, kb_facts=list(plan.facts),
                             note=f"force and vel: {plan.sources['force']}; path: {plan.sources['path']}")),
            Skill("move_linear", "retract", {"goal": _lifted(path[-1], RETRACT), "vel": 0.1, "acc": 0.25}),
        ]
        subprograms.append(Subprogram(f"pass_{k + 1}", plan.metatask_type, skills=skills,
                                      provenance=Provenance(note=plan.sources.get("passes", ""))))
    return Program(plan.name, plan.description, SCENE, "ur5e_2f85", subprograms,
                   Provenance(plan.metatask_type, kb_facts=list(plan.facts),
                              note=f"made by the assistant for {curie(plan.workpiece)}"))


def run_treatment(program: Program, cell: BladeCell) -> dict:
    """Run ``program`` in ``cell`` from its initial state; the outcome as plain data: ``success``,
    ``failed`` skill and ``reason``, simulated and wall seconds, and over the path skills the force
    error against the set-point (``force_error_mean``/``_max``, N) and the share of the seeded
    defects' area the pad touched (``defect_coverage``)."""
    report = run_program(program, cell, reset=False, controller=cell.controller())
    treat = [r for r in report.skill_results if r.skill == "follow_path_force"]
    touched = [r.trajectory[:, 2:4] for r in treat if r.success]
    xy = np.concatenate(touched) if touched else np.zeros((0, 2))
    failed = next((r for r in report.skill_results if not r.success), None)
    out = {"success": report.success, "failed": report.failed, "reason": failed.reason if failed else "",
           "sim_time": round(report.sim_time, 3), "wall_time": round(report.wall_time, 3),
           "defect_coverage": round(defect_coverage(cell.defects, xy, cell.pad_diameter), 4)}
    if treat and all(r.success for r in treat):
        out["force_error_mean"] = round(float(np.mean([r.info["force_error_mean"] for r in treat])), 4)
        out["force_error_max"] = round(float(max(r.info["force_error_max"] for r in treat)), 4)
    return out
