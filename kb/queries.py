"""The questions Python asks the knowledge base, one typed function per Prolog predicate.

Every Prolog goal that nrp's Python builds is built here, with each argument quoted once
(:func:`~nrp.kb.bridge.quote_atom`), so no IRI or id can change a goal's meaning, and
answers come back as Python values::

    from nrp.kb import queries
    queries.is_class(kb, "http://w3id.org/nrp/shop#HealingSalve")          # True
    queries.is_instance(kb, bar_iri, NRP + "Peg")                          # True
    queries.feature(kb, bar_iri, NRP + "Tip")                              # the tip's IRI, or None

The predicates themselves live in ``kb/prolog/`` (``query.pl``, ``neem.pl``, ``tf.pl``,
``abstraction.pl``, ``grounding.pl``, ``metatasks.pl``); the boundary between Python and Prolog is this file
and :class:`~nrp.kb.bridge.KnowledgeBase`. Arbitrary goals from users (the console, ``nrp
query``, the HTTP service's sandbox) do not come through here.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from nrp.formats.namespaces import DUL, NRP, RDF, SOMA
from nrp.kb.bridge import KnowledgeBase, quote_atom

__all__ = ["abstraction_page", "asserted_type", "assignments", "count_classes", "coverage_policy", "episode", "feature",
           "first_subtask", "is_class", "is_designed_object", "is_instance", "is_subclass", "labels", "load_neem",
           "material_candidates", "metatask_assert", "metatask_level_parameters", "metatask_new", "metatask_parameters",
           "metatask_requirements", "metatask_restore", "metatask_type", "metatask_types", "option_candidates",
           "parameter_info", "parameter_value", "process_setting", "role_parameter", "skill_parameter",
           "subtask_grounds", "successor", "task_info", "time_interval", "timing_tolerances", "tool_candidates",
           "unload_neem", "unload_tracks", "value", "workflow_steps", "workpiece_candidates"]

_OWL_NAMED_INDIVIDUAL = "http://www.w3.org/2002/07/owl#NamedIndividual"


def _atoms(*values: str) -> tuple[str, ...]:
    return tuple(quote_atom(v) for v in values)


# ------------------------------------------------------------------ classes and individuals
def is_class(kb: KnowledgeBase, iri: str) -> bool:
    """Whether ``iri`` is a class of the knowledge base (``is_class/1``)."""
    return kb.ask("is_class(%s)" % _atoms(iri))


def is_subclass(kb: KnowledgeBase, cls: str, superclass: str) -> bool:
    """Whether ``cls`` is ``superclass`` or below it (``subclass_of/2``)."""
    return kb.ask("subclass_of(%s, %s)" % _atoms(cls, superclass))


def is_instance(kb: KnowledgeBase, individual: str, cls: str) -> bool:
    """Whether ``individual`` is an instance of ``cls`` or of a class below it (``instance_of/2``)."""
    return kb.ask("instance_of(%s, %s)" % _atoms(individual, cls))


def is_designed_object(kb: KnowledgeBase, individual: str) -> bool:
    """Whether ``individual`` is a designed artifact that is neither an effector nor an agent:
    a thing a robot may handle or put things on."""
    i = quote_atom(individual)
    return kb.ask(f"instance_of({i}, {quote_atom(DUL + 'DesignedArtifact')}), "
                  f"\\+ instance_of({i}, {quote_atom(SOMA + 'PhysicalEffector')}), "
                  f"\\+ instance_of({i}, {quote_atom(DUL + 'Agent')})")


def asserted_type(kb: KnowledgeBase, individual: str) -> str | None:
    """The first class ``individual`` is asserted to be (``rdf:type``, not ``owl:NamedIndividual``)."""
    answer = kb.query_one("rdf(%s, %s, T), T \\== %s" % _atoms(individual, RDF + "type", _OWL_NAMED_INDIVIDUAL))
    return None if answer is None else answer["T"]


def value(kb: KnowledgeBase, subject: str, prop: str) -> Any:
    """The first value of ``prop`` for ``subject`` (``holds/3``; a literal as a Python value), or None."""
    answer = kb.query_one("holds(%s, %s, O)" % _atoms(subject, prop))
    return None if answer is None else answer["O"]


def feature(kb: KnowledgeBase, thing: str, feature_class: str) -> str | None:
    """The first feature of ``thing`` (``nrp:hasFeature`` and its subproperties) that is a
    ``feature_class``, or None."""
    answer = kb.query_one("holds(%s, %s, F), instance_of(F, %s)" % _atoms(thing, NRP + "hasFeature", feature_class))
    return None if answer is None else answer["F"]


def count_classes(kb: KnowledgeBase) -> int:
    """How many classes the knowledge base knows."""
    return kb.query_one("aggregate_all(count, is_class(_), N)")["N"]


# ------------------------------------------------------------------ NEEMs and their tasks
def load_neem(kb: KnowledgeBase, document: str, graph: str, timeout: float = 60.0) -> None:
    """Replace graph ``graph`` and its TF tracks by the NEEM ``document`` (JSON text,
    ``neem_load_json/2``), all or nothing."""
    kb.query("neem_load_json(%s, %s)" % _atoms(document, graph), timeout=max(kb.timeout, timeout))


def unload_neem(kb: KnowledgeBase, graph: str) -> None:
    """Drop a NEEM's graph and its TF tracks (``neem_unload/1``)."""
    kb.query("neem_unload(%s)" % _atoms(graph))


def unload_tracks(kb: KnowledgeBase) -> None:
    """Drop every TF track (``tf_unload/1``), the NEEMs' poses."""
    kb.query("tf_unload(_)")


def episode(kb: KnowledgeBase, trace_id: str) -> str | None:
    """The episode individual of the NEEM of trace ``trace_id`` (``neem_episode/2``), or None."""
    answer = kb.query_one("neem_episode(%s, E)" % _atoms(trace_id))
    return None if answer is None else answer["E"]


def abstraction_page(kb: KnowledgeBase, episode_iri: str, max_answers: int,
                     timeout: float | None = None) -> tuple[list[Any], bool]:
    """The episode's candidate task sequences with their proofs or the explained failure
    (``abstraction/2``), at most ``max_answers``, and whether there are more."""
    answers, more = kb.query_page("abstraction(%s, R)" % _atoms(episode_iri), max_answers=max_answers,
                                  timeout=timeout)
    return [a["R"] for a in answers], more


def time_interval(kb: KnowledgeBase, event: str) -> tuple[float, float] | None:
    """``(begin, end)`` of an event's time interval (``has_time_interval/3``), or None."""
    answer = kb.query_one("has_time_interval(%s, B, E)" % _atoms(event))
    return None if answer is None else (float(answer["B"]), float(answer["E"]))


def task_info(kb: KnowledgeBase, task: str) -> list[Any]:
    """What abstraction made of a task individual (``task_info/2``): its type, action, start,
    end, parameters and proof, as the info term's arguments."""
    return kb.query_one("task_info(%s, I)" % _atoms(task))["I"]["args"]


#: The timing tolerances' properties in the knowledge base, by ``Tolerances`` field.
TOLERANCE_PROPERTIES = {"contact_gap": "contactGap", "support_gap": "supportGap",
                        "containment_gap": "containmentGap", "grasp_gap": "graspGap", "lag": "eventLag"}


def timing_tolerances(kb: KnowledgeBase) -> dict[str, float]:
    """The default timing tolerances (s) of ``nrp:DefaultTimingTolerances`` (``holds/3``), by
    :class:`nrp.formats.timeline.Tolerances` field; a missing one is 0."""
    out = {}
    for name, prop in TOLERANCE_PROPERTIES.items():
        answer = kb.query_one("holds(%s, %s, V)" % _atoms(NRP + "DefaultTimingTolerances", NRP + prop))
        out[name] = 0.0 if answer is None else float(answer["V"])
    return out


# ------------------------------------------------------------------ grounding
def assignments(kb: KnowledgeBase, scene_graph: str, designators: Sequence[tuple[str, str, Iterable[str]]],
                offset: int, page: int) -> tuple[list[Any], bool]:
    """Answers ``offset`` to ``offset + page`` of ``assign_objects/3``: scene objects for the
    designators ``(key, demonstrated type, requirements)``, most specific first.

    ``requirements`` are grounding.pl requirement terms, nrp's own constants
    (``"feature(nrp:'Hole')"``, ``"type(nrp:'Peg')"``), never user text.
    """
    terms = ", ".join(f"d({quote_atom(key)}, {quote_atom(demo_type)}, [{', '.join(reqs)}])"
                      for key, demo_type, reqs in designators)
    goal = f"limit({int(page)}, offset({int(offset)}, assign_objects({quote_atom(scene_graph)}, [{terms}], A)))"
    answers, more = kb.query_page(goal, max_answers=page)
    return [a["A"] for a in answers], more


def skill_parameter(kb: KnowledgeBase, task_type: str, skill_class: str, name: str) -> float | None:
    """The knowledge base's value of parameter ``name`` of the skill class ``skill_class`` when
    grounding ``task_type`` (``skill_parameter/4``, from ``kb/ontologies/skills.ttl``), or None."""
    answer = kb.query_one("skill_parameter(%s, %s, %s, V)" % _atoms(task_type, skill_class, name))
    return None if answer is None else float(answer["V"])


# ------------------------------------------------------------------ metatasks (kb/prolog/metatasks.pl)
def metatask_types(kb: KnowledgeBase) -> list[str]:
    """The metatask types the assistant can ground (``metatask_types/1``)."""
    return kb.query_one("metatask_types(Ts)")["Ts"]


def metatask_new(kb: KnowledgeBase, graph: str) -> str:
    """A fresh anonymous metatask individual, asserted into ``graph`` (``metatask_new/2``)."""
    return kb.query_one("metatask_new(%s, M)" % _atoms(graph))["M"]


def metatask_type(kb: KnowledgeBase, metatask: str) -> str | None:
    """The metatask's most specific type, or None while it is unknown (``metatask_type/2``)."""
    answer = kb.query_one("metatask_type(%s, T)" % _atoms(metatask))
    return None if answer is None else answer["T"]


def metatask_requirements(kb: KnowledgeBase, metatask: str, prop: str) -> list[str]:
    """The classes the metatask's type requires values of ``prop`` to be (``metatask_requirement/3``)."""
    return sorted({a["C"] for a in kb.query("metatask_requirement(%s, %s, C)" % _atoms(metatask, prop))})


def metatask_parameters(kb: KnowledgeBase, metatask: str) -> list[str]:
    """The parameter classes the metatask's type requires (``metatask_parameters/2``)."""
    return kb.query_one("metatask_parameters(%s, Ps)" % _atoms(metatask))["Ps"]


def metatask_level_parameters(kb: KnowledgeBase, metatask: str) -> list[str]:
    """The required parameters no subtask grounds, asked before the subtasks (``metatask_level_parameters/2``)."""
    return kb.query_one("metatask_level_parameters(%s, Ps)" % _atoms(metatask))["Ps"]


def role_parameter(kb: KnowledgeBase, metatask: str, role: str) -> str | None:
    """The metatask's required parameter class that plays ``role`` (``nrp:LaneOverlap``,
    ``nrp:RemovalDepth``: the class or below it), or None (``role_parameter/3``)."""
    answer = kb.query_one("role_parameter(%s, %s, P)" % _atoms(metatask, role))
    return None if answer is None else answer["P"]


def metatask_restore(kb: KnowledgeBase, graph: str, metatask: str) -> None:
    """Assert the metatask individual ``metatask`` (of a session being restored) into ``graph``
    (``metatask_new/2`` with the IRI given)."""
    kb.query("metatask_new(%s, %s)" % _atoms(graph, metatask))


def parameter_info(kb: KnowledgeBase, parameter: str) -> dict[str, Any]:
    """How a parameter is asked (``parameter_info/2``): ``kind`` (``option``/``parameter``),
    ``prompt``, ``unit``, ``min``, ``max`` (None where not given) and ``label``."""
    args = kb.query_one("parameter_info(%s, I)" % _atoms(parameter))["I"]["args"]
    kind, prompt, unit, low, high, label = (None if a == "none" else a for a in args)
    return {"kind": kind, "prompt": prompt, "unit": unit, "min": low, "max": high, "label": label}


def option_candidates(kb: KnowledgeBase, metatask: str, parameter: str) -> list[str]:
    """The options of an option query about ``parameter`` (``option_candidates/3``)."""
    answer = kb.query_one("option_candidates(%s, %s, Os)" % _atoms(metatask, parameter))
    return [] if answer is None else answer["Os"]


def tool_candidates(kb: KnowledgeBase, metatask: str) -> list[str]:
    """The known tools that satisfy the metatask type's tool restriction (``tool_candidates/2``)."""
    return kb.query_one("tool_candidates(%s, Ts)" % _atoms(metatask))["Ts"]


def workpiece_candidates(kb: KnowledgeBase, metatask: str, scene_graph: str) -> list[str]:
    """The scene's objects that satisfy the metatask type's workpiece restriction (``workpiece_candidates/3``)."""
    return kb.query_one("workpiece_candidates(%s, %s, Ws)" % _atoms(metatask, scene_graph))["Ws"]


def material_candidates(kb: KnowledgeBase) -> list[str]:
    """The known workpiece materials (``material_candidates/1``)."""
    return kb.query_one("material_candidates(Ms)")["Ms"]


def parameter_value(kb: KnowledgeBase, metatask: str, parameter: str) -> Any:
    """The metatask's value of ``parameter`` (an option IRI or a number), or None (``parameter_value/3``)."""
    answer = kb.query_one("parameter_value(%s, %s, V)" % _atoms(metatask, parameter))
    return None if answer is None else answer["V"]


def metatask_assert(kb: KnowledgeBase, graph: str, metatask: str, fact: str, *values: str | float) -> None:
    """Assert a grounded fact about the metatask into ``graph`` (``metatask_assert/3``): ``fact`` is
    ``type``, ``option``, ``quantity``, ``tool``, ``workpiece`` or ``material``, ``values`` its
    arguments (IRIs, or a number for a quantity)."""
    if fact not in ("type", "option", "quantity", "tool", "workpiece", "material"):
        raise ValueError(f"unknown metatask fact {fact!r}")
    args = ", ".join(repr(float(v)) if isinstance(v, (int, float)) and not isinstance(v, bool) else quote_atom(v)
                     for v in values)
    kb.query("metatask_assert(%s, %s, %s(%s))" % (*_atoms(graph, metatask), fact, args))


def first_subtask(kb: KnowledgeBase, metatask: str) -> str | None:
    """The subtask type the metatask starts with (``first_subtask/2``)."""
    answer = kb.query_one("first_subtask(%s, S)" % _atoms(metatask))
    return None if answer is None else answer["S"]


def successor(kb: KnowledgeBase, metatask: str, subtask: str) -> str | None:
    """The subtask type after ``subtask``, or None at the metatask's end (``successor/3``)."""
    answer = kb.query_one("successor(%s, %s, S)" % _atoms(metatask, subtask))
    return None if answer is None else answer["S"]


def workflow_steps(kb: KnowledgeBase, subtask: str) -> list[str]:
    """The step types of the subtask's workflow, in order (``workflow_steps/2``)."""
    return kb.query_one("workflow_steps(%s, Ss)" % _atoms(subtask))["Ss"]


def subtask_grounds(kb: KnowledgeBase, subtask: str) -> str | None:
    """The parameter class the subtask's asking steps ground (``subtask_grounds/2``)."""
    answer = kb.query_one("subtask_grounds(%s, P)" % _atoms(subtask))
    return None if answer is None else answer["P"]


def process_setting(kb: KnowledgeBase, metatask: str) -> dict[str, Any] | None:
    """The experts' force (N), velocity (m/s) and removal per pass (m) for the metatask, with the
    setting's IRI (``process_setting/5``, the seed's mat_to_vel_f), or None."""
    answer = kb.query_one("process_setting(%s, F, V, R, S)" % _atoms(metatask))
    if answer is None:
        return None
    return {"force": float(answer["F"]), "velocity": float(answer["V"]), "removal": float(answer["R"]),
            "setting": answer["S"]}


def coverage_policy(kb: KnowledgeBase, metatask: str) -> tuple[str, float | None]:
    """What the tool path covers (``nrp:DefectRegions``/``nrp:WholeSurface``) and the default lane
    overlap (0..1, or None) of the metatask's type (``coverage_policy/3``)."""
    answer = kb.query_one("coverage_policy(%s, R, O)" % _atoms(metatask))
    return answer["R"], None if answer["O"] == "none" else float(answer["O"])


def labels(kb: KnowledgeBase, term: str) -> list[str]:
    """The label and synonyms a user may say for ``term`` (``labels/2``)."""
    return kb.query_one("labels(%s, Ws)" % _atoms(term))["Ws"]
