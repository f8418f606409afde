"""Designators: object, location and motion designators, resolved lazily.

An abstract task sequence names demonstrated objects; the program must use the scene's.
An :class:`ObjectDesignator` says what a demonstrated object was (its type) and what the
tasks need of it (requirements such as ``feature(nrp:'Hole')``); the knowledge base
resolves it against the scene, relaxing the type along the class hierarchy when no object
of the demonstrated type exists (``kb/prolog/grounding.pl``). :func:`resolve_objects`
yields whole assignments, one object per designator, lazily and in the order Prolog
backtracks through them. Location designators are poses of features (grasp points,
holes, tips) and regions; a :class:`MotionDesignator` is one parameterised skill.

Usage::

    designators = [ObjectDesignator("HealingSalve_0", demo_iri, shop + "HangingDummy",
                                    ("feature(nrp:'Hole')",))]
    for assignment in resolve_objects(kb, scene, designators):
        assignment["HealingSalve_0"].iri         # the scene's product
        assignment["HealingSalve_0"].relaxation  # e.g. HangingDummy -> HangingProduct, 1 step
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

from nrp.formats.namespaces import curie
from nrp.formats.program import Provenance, Skill
from nrp.formats.skill_types import SKILL_TYPES
from nrp.kb import queries
from nrp.kb.bridge import KnowledgeBase
from nrp.sim.scene import Scene


@dataclass(frozen=True)
class ObjectDesignator:
    """A demonstrated object to be found in the scene: ``key`` is its trace id."""

    key: str
    demo_iri: str
    demo_type: str
    requirements: tuple[str, ...] = ()


@dataclass(frozen=True)
class Relaxation:
    """The scene object was found as an instance of ``via``, ``steps`` levels above ``demo_type``."""

    demo_type: str
    via: str
    steps: int

    def __str__(self) -> str:
        if self.steps == 0:
            return curie(self.demo_type)
        return f"{curie(self.demo_type)} relaxed to {curie(self.via)} ({self.steps} step{'s' * (self.steps > 1)})"


@dataclass(frozen=True)
class ObjectGrounding:
    """The scene individual a designator resolved to, and how."""

    iri: str
    relaxation: Relaxation


def resolve_objects(kb: KnowledgeBase, scene: Scene, designators: list[ObjectDesignator],
                    page: int = 16) -> Iterator[dict[str, ObjectGrounding]]:
    """Assignments of scene objects to ``designators``, lazily.

    Prolog enumerates them most specific first (``assign_objects/3``); they are fetched
    in pages, the first of ``page`` answers and each next one twice as large (a page
    re-solves the answers before its offset, so doubling keeps the total work linear), so
    a search that stops early asks for little more than it uses.
    """
    asked = [(d.key, d.demo_type, d.requirements) for d in designators]
    offset = 0
    while True:
        answers, _ = queries.assignments(kb, scene.graph, asked, offset, page)
        for answer in answers:
            yield {pair["args"][0]: _grounding(pair["args"][1]) for pair in answer}
        if len(answers) < page:
            return
        offset += page
        page *= 2


def _grounding(term: dict) -> ObjectGrounding:
    obj, relaxation = term["args"]
    demo, via, steps = relaxation["args"]
    return ObjectGrounding(obj, Relaxation(demo, via, int(steps)))


@dataclass
class MotionDesignator:
    """One skill to be: its type and parameters (registry names, values in registry units)."""

    skill: str
    name: str
    params: dict = field(default_factory=dict)
    note: str = ""
    kb_facts: tuple[str, ...] = ()

    def to_skill(self, task: Provenance) -> Skill:
        """The :class:`~nrp.formats.program.Skill`: its provenance is the task's (type, actions, trace
        states) with this motion's own KB facts and note."""
        prov = Provenance(task.task_type, task.actions, task.trace_states, self.kb_facts, self.note)
        return Skill(self.skill, self.name, self.params, prov)


class Knowledge:
    """What grounding asks the KB, cached for one synthesis: skill parameters that are knowledge,
    not geometry (``skill_parameter/4``), and yes/no questions about the scene (types)."""

    def __init__(self, kb: KnowledgeBase):
        self.kb = kb
        self._answers: dict[tuple, Any] = {}    # the KB does not change during grounding: ask once

    def _once(self, question: Callable[..., Any], *args: str) -> Any:
        key = (question.__name__, *args)
        if key not in self._answers:
            self._answers[key] = question(self.kb, *args)
        return self._answers[key]

    def is_instance(self, individual: str, cls: str) -> bool:
        """Whether ``individual`` is a ``cls`` (:func:`nrp.kb.queries.is_instance`)."""
        return self._once(queries.is_instance, individual, cls)

    def is_designed_object(self, individual: str) -> bool:
        """Whether ``individual`` is a thing to handle (:func:`nrp.kb.queries.is_designed_object`)."""
        return self._once(queries.is_designed_object, individual)

    def value(self, task_type: str, skill: str, name: str) -> float | None:
        """The KB's value of ``skill``'s parameter ``name`` when grounding ``task_type``, if any."""
        return self._once(queries.skill_parameter, task_type, SKILL_TYPES[skill].iri, name)

    def params(self, task_type: str, skill: str, names: tuple[str, ...]) -> tuple[dict, tuple[str, ...]]:
        """The KB's values for ``names`` (those it has) and the facts they came from."""
        values, facts = {}, []
        for name in names:
            v = self.value(task_type, skill, name)
            if v is not None:
                values[name] = v
                facts.append(f"skill_parameter({curie(task_type)}, {skill}, {name}) = {v:g}")
        return values, tuple(facts)
