"""The goal a synthesized program should reach in a scene, inferred from the program itself.

(Used by the physics verification of :mod:`nrp.synth.synthesis` and the evaluation of
:mod:`nrp.synth.evaluate`; see the latter's docs for the rules.)::

    from nrp.synth.goal import goal_for
    goal_for(program, scene)     # {"relation": "hangs_on", "object": salve_iri, "target": bar_iri}
"""
from __future__ import annotations

import mujoco

from nrp.formats.namespaces import NRP, SOMA
from nrp.sim import robot as R
from nrp.sim.geometry import robot_bodies

__all__ = ["GOAL_TASKS", "goal_for"]


#: Task types (full IRIs) whose end state is the task's goal.
GOAL_TASKS = tuple(NRP + t for t in ("InsertHoleOntoPeg", "PegInHoleInsertion", "PuttingInto", "Stacking")) + \
    tuple(SOMA + t for t in ("Placing", "PuttingDown", "Releasing"))


def _scene_objects(sub) -> list[str]:
    """The scene objects (local names) of a subprogram's provenance ``kb_facts``."""
    out = []
    for fact in sub.provenance.kb_facts:
        if " -> " not in fact:
            continue
        local = fact.split(" -> ", 1)[1].split(" ", 1)[0].strip()
        if local and local not in out:
            out.append(local)
    return out


def _is_free(scene, iri: str) -> bool:
    m = scene.model
    ind = scene.individuals.get(iri)
    if ind is None or ind.kind != "body":
        return False
    b = m.body(ind.frame).id
    j = m.body_jntadr[b]
    return j >= 0 and m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE


def _is_robot(scene, iri: str) -> bool:

    ind = scene.individuals.get(iri)
    if ind is None:
        return False
    m = scene.model
    body = m.body(ind.frame).id if ind.kind == "body" else int(m.site_bodyid[m.site(ind.frame).id])
    return body in robot_bodies(m, R.BASE_BODY)


def _relation(scene, target: str) -> str:
    if any(owner == target and NRP + "Tip" in scene.individuals[f].types for f, owner in scene.features.items()):
        return "hangs_on"
    ind = scene.individuals[target]
    if ind.kind == "body" and mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_SITE, ind.frame + "_interior") >= 0:
        return "in"
    if any(k in t.rsplit("#", 1)[-1] for t in ind.types for k in ("Basket", "Container")):
        return "in"
    return "on"


def goal_for(program, scene) -> dict[str, str] | None:
    """The goal ``{"relation", "object", "target"}`` (IRIs) ``program`` should reach in ``scene``,
    from its last goal task (module docs), or ``None``."""
    for sub in reversed(program.subprograms):
        if sub.task_type not in GOAL_TASKS:
            continue
        iris = [scene.iri(n) for n in _scene_objects(sub)]
        iris = [i for i in iris if i in scene.individuals and not _is_robot(scene, i)]
        products = [i for i in iris if _is_free(scene, i)]
        targets = [i for i in iris if i not in products]
        if not products or not targets:
            continue          # e.g. a Releasing without a supporter: look further back
        return {"relation": _relation(scene, targets[0]), "object": products[0], "target": targets[0]}
    return None
