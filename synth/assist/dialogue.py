"""The interactive assistant (the seed's MetaWizard2, section 4.2.3): a metatask grounded by
dialogue, perception and planning, then executed, with the user's feedback closing the loop.

::

    from nrp.kb.bridge import KnowledgeBase
    from nrp.synth.assist import Assistant
    with KnowledgeBase() as kb:
        assistant = Assistant(kb, seed=0)
        session, reply = assistant.start()
        reply.question.prompt                  # 'What task do you want me to help with?'
        reply = assistant.answer(session, "I want you to sand this blade.")
        ...
        session.to_json()                      # the whole state: restore it with Assistant.restore

**Grounding.** A session's metatask starts as an anonymous individual of ``nrp:MetaTask`` in
the graph ``assist/<session id>``. The assistant asks what the knowledge base cannot infer, in
the seed's order: the metatask's type, the parameters no subtask grounds (e.g. the cutting
depth), the workpiece (among the cell's objects that the type's TBox allows), its material
(unless the cell's map states it) and the tool (among the known tools of the required class);
a choice of one is no question. A question is an *option* query (choose among candidates) or a
*parameter* query (a number with a unit) (:class:`Question`); the answer is parsed
(:mod:`nrp.synth.assist.answers`) and asserted (``metatask_assert/3``), or the question is
asked again with the reason.

**Subtasks.** Then the subtask types, from ``first_subtask/2`` along ``successor/3``; each
subtask's workflow steps run in turn, one handler per step type: ``nrp:AskUser`` (ask the
parameter the subtask grounds), ``nrp:Perceive`` (scan the workpiece, find defects),
``nrp:PlanPath`` (the coverage path over the defects or the whole surface, the force and speed
from the experts' settings, ``mat_to_vel_f``, asking for them when no setting applies, and the
program), ``nrp:SimulateProgram`` (in the planning model: the cell with the workpiece as designed,
no defects), ``nrp:ExecuteProgram`` (in the cell itself, the workpiece with its defects),
``nrp:AskFeedback`` (the done flag) and ``nrp:AskAdapt`` (change an adaptable parameter?).
When no successor follows, the session is ``done``.

**State.** Everything a session knows is plain data (:meth:`Session.to_json`): the facts
asserted with the answer or rule each came from, the position in the workflow, the pending
question, the perception result, the program, the runs and the transcript.
:meth:`Assistant.restore` asserts the facts again into a knowledge base (another process's,
after a restart) and goes on from there.
"""
from __future__ import annotations

import math
import uuid
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nrp.formats.errors import InputError
from nrp.formats.namespaces import NRP, curie
from nrp.formats.program import Program
from nrp.formats.program_text import to_text
from nrp.kb import queries
from nrp.kb.bridge import KnowledgeBase
from nrp.sim.cells.blade import SCENE, BladeCell
from nrp.sim.coverage import meander, path_quality, region_around
from nrp.sim.perception import DefectRegion, SurfaceModel, detect_defects, scan
from nrp.synth.assist.answers import Option, OptionAnswer, QuantityAnswer, convert, match_option, parse_quantity
from nrp.synth.assist.program import TreatmentPlan, run_treatment, treatment_program

__all__ = ["Assistant", "Question", "Reply", "Session"]

SCENE_GRAPH = f"scene/{SCENE}"
#: The most passes a program makes (a deep cut is sanded in this many passes at most).
MAX_PASSES = 3
STATES = ("asking", "done", "failed")


@dataclass(frozen=True)
class Question:
    """A query to the user: ``(prompt, kind, parameters)`` of the seed. ``kind`` is ``option``
    (``options``: ``[{"iri", "label"}]``) or ``parameter`` (a number in ``unit``, within
    ``min``/``max``); ``slot`` says what the answer grounds."""

    slot: str
    kind: str
    prompt: str
    options: tuple[tuple[str, str], ...] = ()
    unit: str | None = None
    min: float | None = None
    max: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {"slot": self.slot, "kind": self.kind, "prompt": self.prompt,
                "options": [{"iri": iri, "label": label} for iri, label in self.options],
                "unit": self.unit, "min": self.min, "max": self.max}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Question:
        return cls(data["slot"], data["kind"], data["prompt"], tuple((o["iri"], o["label"]) for o in data["options"]),
                   data.get("unit"), data.get("min"), data.get("max"))

    def text(self) -> str:
        """The question as the terminal shows it: the prompt, then the options or the unit."""
        if self.kind == "option":
            return self.prompt + " (" + ", ".join(label for _, label in self.options) + ")"
        return self.prompt + (f" ({self.unit})" if self.unit else "")


@dataclass
class Reply:
    """What the assistant says after a start or an answer: its ``messages`` in order, the
    ``question`` it now asks (None when the session is over) and the session's ``state``."""

    messages: list[str]
    question: Question | None
    state: str
    understood: bool = True

    def to_json(self) -> dict[str, Any]:
        return {"messages": self.messages, "question": None if self.question is None else self.question.to_json(),
                "state": self.state, "understood": self.understood}


@dataclass
class Session:
    """A dialogue's whole state (module docs), JSON-able by :meth:`to_json`."""

    id: str
    metatask: str
    seed: int = 0
    defects: int = 6
    facts: list[dict[str, Any]] = field(default_factory=list)
    phase: str = "ground"                    # ground, subtasks, done, failed
    subtask: str | None = None
    step: int = 0
    adapt: list[str] | None = None           # adaptable parameters still to ask about (nrp:AskAdapt)
    pending: Question | None = None
    perception: dict[str, Any] | None = None
    program: dict[str, Any] | None = None
    runs: list[dict[str, Any]] = field(default_factory=list)
    transcript: list[dict[str, str]] = field(default_factory=list)
    answers: int = 0

    @property
    def graph(self) -> str:
        return f"assist/{self.id}"

    @property
    def state(self) -> str:
        return {"done": "done", "failed": "failed"}.get(self.phase, "asking")

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "metatask": self.metatask, "seed": self.seed, "defects": self.defects,
                "facts": self.facts, "phase": self.phase, "subtask": self.subtask, "step": self.step,
                "adapt": self.adapt, "pending": None if self.pending is None else self.pending.to_json(),
                "perception": self.perception, "program": self.program, "runs": self.runs,
                "transcript": self.transcript, "answers": self.answers, "state": self.state}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Session:
        pending = data.get("pending")
        return cls(data["id"], data["metatask"], data.get("seed", 0), data.get("defects", 6), list(data["facts"]),
                   data["phase"], data.get("subtask"), data.get("step", 0), data.get("adapt"),
                   None if pending is None else Question.from_json(pending), data.get("perception"),
                   data.get("program"), list(data.get("runs", [])), list(data.get("transcript", [])),
                   data.get("answers", 0))


class _Ask(Exception):
    """A handler needs an answer first: raised with the question."""

    def __init__(self, question: Question) -> None:
        super().__init__(question.prompt)
        self.question = question


def _local(iri: str) -> str:
    return iri.rsplit("#", 1)[-1]


class Assistant:
    """The dialogue engine over one knowledge base (module docs).

    Args:
        kb: the knowledge base (the bundled ontologies loaded); the cell's map is loaded into
            graph ``scene/blade`` if it is not there.
        seed: the cell's seed (its defects) for new sessions.
        defects: how many defects the cell's blade section has.
    """

    def __init__(self, kb: KnowledgeBase, *, seed: int = 0, defects: int = 6) -> None:
        self.kb = kb
        self.seed = seed
        self.defects = defects
        if SCENE_GRAPH not in kb.graphs():
            BladeCell.load_map(kb)

    # ------------------------------------------------------------------ sessions
    def start(self, session_id: str | None = None) -> tuple[Session, Reply]:
        """A new session (id ``session_id`` or a fresh one) and the assistant's first reply."""
        sid = session_id or uuid.uuid4().hex
        session = Session(sid, "", self.seed, self.defects)
        self.kb.unload(session.graph)
        session.metatask = queries.metatask_new(self.kb, session.graph)
        return session, self._advance(session, [])

    def restore(self, data: dict[str, Any]) -> Session:
        """The session of :meth:`Session.to_json` data, its facts asserted again into the knowledge base."""
        session = Session.from_json(data)
        self.kb.unload(session.graph)
        queries.metatask_restore(self.kb, session.graph, session.metatask)
        for fact in session.facts:
            queries.metatask_assert(self.kb, session.graph, session.metatask, fact["fact"], *fact["values"])
        return session

    def close(self, session: Session) -> None:
        """Drop the session's graph from the knowledge base."""
        self.kb.unload(session.graph)

    def answer(self, session: Session, text: str) -> Reply:
        """Take the user's answer to the pending question; the reply (a re-ask if it did not parse)."""
        if not isinstance(text, str):
            raise InputError("answer", f"expected the answer as text, got {type(text).__name__}")
        if session.pending is None:
            raise InputError("answer", f"the session is {session.state}: there is no question to answer")
        session.transcript.append({"role": "user", "text": text})
        question = session.pending
        messages = self._ground(session, question, text)
        if messages is None:                           # not understood: asked again
            return Reply(session.transcript[-1]["text"].splitlines(), question, session.state, understood=False)
        session.pending = None
        return self._advance(session, messages)

    # ------------------------------------------------------------------ answers
    def _say(self, session: Session, messages: list[str], text: str) -> None:
        messages.append(text)
        session.transcript.append({"role": "assistant", "text": text})

    def _words(self, iri: str) -> tuple[str, ...]:
        """What the user may call ``iri``: its label and synonyms, then its class's (an orbital
        sander of some make is "the orbital sander")."""
        words = list(queries.labels(self.kb, iri)) or [_local(iri)]
        cls = queries.asserted_type(self.kb, iri)
        if cls is not None and not queries.is_class(self.kb, iri):
            words += [w for w in queries.labels(self.kb, cls) if w not in words]
        return tuple(words)

    def _options(self, iris: list[str]) -> tuple[Option, ...]:
        return tuple(Option(iri, self._words(iri)) for iri in iris)

    def understand(self, question: Question, text: str) -> OptionAnswer | QuantityAnswer:
        """``text`` parsed as an answer to ``question``, nothing asserted: an option (its IRI in
        ``choice``) or a quantity in the question's unit (``value``); ``ok`` False for a re-ask."""
        if question.kind == "option":
            return match_option(text, list(self._options([iri for iri, _ in question.options])))
        return parse_quantity(text, question.unit or "", question.min, question.max)

    def question(self, metatask_type: str, slot: str) -> Question:
        """The question the assistant asks for ``slot`` (``type``, ``workpiece``, ``material``,
        ``tool``, ``parameter:<IRI>``, ``adapt:<IRI>``) of a metatask of ``metatask_type``."""
        graph = "assist/question"
        self.kb.unload(graph)
        m = queries.metatask_new(self.kb, graph)
        queries.metatask_assert(self.kb, graph, m, "type", metatask_type)
        try:
            session = Session("question", m)
            kind, _, arg = slot.partition(":")
            if kind == "type":
                return self._option_question(slot, "What task do you want me to help with?", queries.metatask_types(self.kb))
            if kind == "workpiece":
                return self._option_question(slot, "Which workpiece should I work on?",
                                             queries.workpiece_candidates(self.kb, m, SCENE_GRAPH))
            if kind == "material":
                return self._option_question(slot, "Please specify the material of the workpiece.",
                                             queries.material_candidates(self.kb))
            if kind == "tool":
                return self._option_question(slot, "What tool should the robot use?", queries.tool_candidates(self.kb, m))
            if kind == "adapt":
                label = queries.parameter_info(self.kb, arg)["label"]
                return self._option_question(slot, f"Should I change the {label}?", [NRP + "Yes", NRP + "No"])
            try:
                self._ask_parameter(session, arg)
            except _Ask as ask:
                return ask.question
            raise ValueError(f"no question for slot {slot!r}")
        finally:
            self.kb.unload(graph)

    def _ground(self, session: Session, question: Question, text: str) -> list[str] | None:
        """Parse ``text`` for ``question`` and assert it; the confirmations, or None after a re-ask."""
        session.answers += 1
        source = {"answer": session.answers, "text": text, "run": len(session.runs)}
        if question.kind == "option":
            parsed = self.understand(question, text)
            if not parsed.ok:
                self._reask(session, parsed.reason, question)
                return None
            label = next(label for iri, label in question.options if iri == parsed.choice)
            return self._assert_choice(session, question.slot, parsed.choice, label, source)
        parsed = self.understand(question, text)
        if not parsed.ok:
            self._reask(session, parsed.reason, question)
            return None
        parameter = question.slot.removeprefix("parameter:")
        self._fact(session, "quantity", [parameter, parsed.value], source)
        messages: list[str] = []
        label = queries.parameter_info(self.kb, parameter)["label"] or _local(parameter)
        self._say(session, messages, f"I've set the {label} to {parsed.text}.")
        return messages

    def _reask(self, session: Session, reason: str, question: Question) -> None:
        reason = reason if reason.startswith(("I ", "I'")) else reason[0].lower() + reason[1:]
        text = f"Sorry, {reason}. {question.text()}"
        session.transcript.append({"role": "assistant", "text": text})

    def _fact(self, session: Session, fact: str, values: list, source: dict[str, Any]) -> None:
        queries.metatask_assert(self.kb, session.graph, session.metatask, fact, *values)
        session.facts.append({"fact": fact, "values": values, "source": source})

    def _assert_choice(self, session: Session, slot: str, choice: str, label: str,
                       source: dict[str, Any]) -> list[str]:
        messages: list[str] = []
        kind, _, arg = slot.partition(":")
        if kind == "type":
            self._fact(session, "type", [choice], source)
            self._say(session, messages, f"Let's do {label}.")
        elif kind == "workpiece":
            self._fact(session, "workpiece", [choice], source)
            self._say(session, messages, f"I've set the workpiece to the {label}.")
        elif kind == "material":
            self._fact(session, "material", [arg, choice], source)
            self._say(session, messages, f"I've set the material of the workpiece to {label}.")
        elif kind == "tool":
            self._fact(session, "tool", [choice], source)
            self._say(session, messages, f"Tool {label} chosen. I've inserted its model at the default position "
                                         "relative to the robot.")
        elif kind == "adapt":
            if choice == NRP + "Yes":
                param = queries.parameter_info(self.kb, arg)
                session.adapt = [f"again:{arg}", *(session.adapt or [])]
                self._say(session, messages, f"All right, let's change the {param['label']}.")
            else:
                self._say(session, messages, "I'll keep it.")
        else:                                          # parameter:<iri>
            self._fact(session, "option", [arg, choice], source)
            name = queries.parameter_info(self.kb, arg)["label"] or _local(arg)
            if arg != NRP + "DoneFlag":
                self._say(session, messages, f"I've set the {name} to {label}.")
        return messages

    # ------------------------------------------------------------------ the workflow
    def _advance(self, session: Session, messages: list[str]) -> Reply:
        try:
            if session.phase == "ground":
                self._ground_metatask(session, messages)
                session.phase = "subtasks"
                session.subtask = queries.first_subtask(self.kb, session.metatask)
                session.step = 0
            while session.phase == "subtasks":
                if session.subtask is None:
                    session.phase = "done"
                    self._say(session, messages, "The task is complete.")
                    break
                steps = queries.workflow_steps(self.kb, session.subtask)
                while session.step < len(steps):
                    self._run_step(session, steps[session.step], messages)
                    session.step += 1
                session.subtask = queries.successor(self.kb, session.metatask, session.subtask)
                session.step = 0
        except _Ask as ask:
            session.pending = ask.question
            session.transcript.append({"role": "assistant", "text": ask.question.text()})
            return Reply(messages, ask.question, session.state)
        except _Failed as failure:
            session.phase = "failed"
            self._say(session, messages, str(failure))
        return Reply(messages, None, session.state)

    def _option_question(self, slot: str, prompt: str, iris: list[str]) -> Question:
        options = self._options(iris)
        return Question(slot, "option", prompt, tuple((o.key, o.label) for o in options))

    def _ask_parameter(self, session: Session, parameter: str) -> None:
        info = queries.parameter_info(self.kb, parameter)
        slot = f"parameter:{parameter}"
        if info["kind"] == "option":
            raise _Ask(self._option_question(slot, info["prompt"],
                                             queries.option_candidates(self.kb, session.metatask, parameter)))
        raise _Ask(Question(slot, "parameter", info["prompt"], unit=info["unit"], min=info["min"], max=info["max"]))

    def _quantity(self, session: Session, parameter: str, target: str) -> float:
        """The metatask's number for ``parameter`` (in the unit the knowledge base asks it in) in ``target``."""
        unit = queries.parameter_info(self.kb, parameter)["unit"] or ""
        return convert(float(queries.parameter_value(self.kb, session.metatask, parameter)), unit, target)

    def _known(self, session: Session, parameter: str) -> bool:
        return queries.parameter_value(self.kb, session.metatask, parameter) is not None

    def _ground_metatask(self, session: Session, messages: list[str]) -> None:
        """Type, metatask-level parameters, workpiece, its material, tool (module docs)."""
        kb, m = self.kb, session.metatask
        if queries.metatask_type(kb, m) is None:
            raise _Ask(self._option_question("type", "What task do you want me to help with?",
                                             queries.metatask_types(kb)))
        for parameter in queries.metatask_level_parameters(kb, m):
            if not self._known(session, parameter):
                self._ask_parameter(session, parameter)
        workpiece = queries.value(kb, m, NRP + "hasWorkpiece")
        if workpiece is None:
            workpieces = queries.workpiece_candidates(kb, m, SCENE_GRAPH)
            if not workpieces:
                raise _Failed("There is no workpiece in the cell I could do this task on.")
            if len(workpieces) > 1:
                raise _Ask(self._option_question("workpiece", "Which workpiece should I work on?", workpieces))
            self._fact(session, "workpiece", [workpieces[0]], {"rule": "the only workpiece for the task"})
            workpiece = workpieces[0]
            self._say(session, messages, f"I'll work on the {self._label(workpiece)}, the only workpiece here.")
        if queries.value(kb, workpiece, NRP + "hasMaterial") is None:
            raise _Ask(self._option_question(f"material:{workpiece}", "Please specify the material of the workpiece.",
                                             queries.material_candidates(kb)))
        if queries.value(kb, m, NRP + "hasTool") is None:
            tools = queries.tool_candidates(kb, m)
            if not tools:
                raise _Failed("I know no tool for this task.")
            if len(tools) > 1:
                raise _Ask(self._option_question("tool", "What tool should the robot use?", tools))
            self._fact(session, "tool", [tools[0]], {"rule": "the only tool of the required class"})
            self._say(session, messages, f"Tool {self._label(tools[0])} chosen, the only one for this task.")

    def _label(self, iri: str) -> str:
        words = queries.labels(self.kb, iri)
        return words[0] if words else _local(iri)

    def _run_step(self, session: Session, step: str, messages: list[str]) -> None:
        name = _local(step)
        handler = getattr(self, f"_step_{name}", None)
        if handler is None:
            raise _Failed(f"I have no handler for the workflow step {curie(step)}.")
        handler(session, messages)

    # ------------------------------------------------------------------ step handlers
    def _step_AskUser(self, session: Session, messages: list[str]) -> None:
        parameter = queries.subtask_grounds(self.kb, session.subtask)
        if parameter is not None and not self._known(session, parameter):
            self._ask_parameter(session, parameter)

    def _step_AskFeedback(self, session: Session, messages: list[str]) -> None:
        parameter = queries.subtask_grounds(self.kb, session.subtask) or NRP + "DoneFlag"
        asked = any(f["fact"] == "option" and f["values"][0] == parameter and f["source"].get("run") == len(session.runs)
                    and "answer" in f["source"] for f in session.facts)
        if not asked:
            info = queries.parameter_info(self.kb, parameter)
            question = self._option_question(f"parameter:{parameter}", info["prompt"],
                                             queries.option_candidates(self.kb, session.metatask, parameter))
            raise _Ask(question)

    def _step_AskAdapt(self, session: Session, messages: list[str]) -> None:
        if session.adapt is None:
            session.adapt = [p for p in queries.metatask_parameters(self.kb, session.metatask)
                             if queries.value(self.kb, p, NRP + "adaptable") in (True, "true")]
        while session.adapt:
            head = session.adapt[0]
            if head.startswith("again:"):
                parameter = head.removeprefix("again:")
                if not any(f["source"].get("run") == len(session.runs) and f["values"][0] == parameter
                           for f in session.facts):
                    self._ask_parameter(session, parameter)
                session.adapt.pop(0)
                continue
            label = queries.parameter_info(self.kb, head)["label"]
            session.adapt.pop(0)
            raise _Ask(self._option_question(f"adapt:{head}", f"Should I change the {label}?",
                                             [NRP + "Yes", NRP + "No"]))
        session.adapt = None

    def _cell(self, session: Session, *, model: bool = False) -> BladeCell:
        """The cell with the chosen tool's pad; ``model``: the planning model (the workpieces as
        designed, without the defects the robot is to treat)."""
        tool = queries.value(self.kb, session.metatask, NRP + "hasTool")
        pad = float(queries.value(self.kb, tool, NRP + "padDiameter") or 0.05)
        return BladeCell(session.seed, [] if model else session.defects, pad_diameter=pad)

    def _workpiece(self, session: Session) -> str:
        return queries.value(self.kb, session.metatask, NRP + "hasWorkpiece")

    def _step_Perceive(self, session: Session, messages: list[str]) -> None:
        cell = self._cell(session)
        workpiece = self._workpiece(session)
        cloud = scan(cell, cell.workpieces[_local(workpiece)], seed=session.seed + 1 + len(session.runs))
        found = detect_defects(cloud)
        s = found.surface
        session.perception = {"points": int(len(cloud)), "sigma": found.sigma,
                              "regions": [r.to_json() for r in found.regions],
                              "surface": {"coefficients": [float(c) for c in s.coefficients],
                                          "powers": [list(p) for p in s.powers], "center": list(s.center),
                                          "scale": list(s.scale), "bounds": list(s.bounds)}}
        self._say(session, messages, f"I scanned the {self._label(workpiece)}: {len(cloud)} points, "
                                     f"{len(found.regions)} defect region{'s' * (len(found.regions) != 1)} found.")

    def _surface(self, session: Session) -> tuple[SurfaceModel, list[DefectRegion]]:
        p = session.perception
        s = p["surface"]
        model = SurfaceModel(np.array(s["coefficients"]), tuple(tuple(x) for x in s["powers"]), tuple(s["center"]),
                             tuple(s["scale"]), tuple(s["bounds"]))
        regions = [DefectRegion(tuple(r["center"]), r["radius"], r["depth"], r["points"]) for r in p["regions"]]
        return model, regions

    def _source(self, session: Session, fact: str, first: str) -> str:
        """'answer 3 "fine"' or the rule, for the fact asserting ``first``."""
        for f in reversed(session.facts):
            if f["fact"] == fact and f["values"][0] == first:
                src = f["source"]
                return f'answer {src["answer"]}: "{src["text"]}"' if "answer" in src else src.get("rule", "")
        return "the knowledge base"

    def _step_PlanPath(self, session: Session, messages: list[str]) -> None:
        kb, m = self.kb, session.metatask
        workpiece, tool = self._workpiece(session), queries.value(kb, m, NRP + "hasTool")
        mtype = queries.metatask_type(kb, m)
        surface, regions = self._surface(session)
        pad = float(queries.value(kb, tool, NRP + "padDiameter") or 0.05)
        policy, overlap = queries.coverage_policy(kb, m)
        overlap_source = f"nrp:defaultOverlap of {curie(mtype)}"
        overlap_param = queries.role_parameter(kb, m, NRP + "LaneOverlap")
        if overlap_param is not None and self._known(session, overlap_param):
            overlap = self._quantity(session, overlap_param, "")
            overlap_source = self._source(session, "quantity", overlap_param)
        overlap = 0.5 if overlap is None else min(max(overlap, 0.0), 0.9)
        setting = queries.process_setting(kb, m)
        facts = []
        if setting is not None:
            force, velocity = setting["force"], setting["velocity"]
            value = queries.value(kb, setting["setting"], NRP + "forValue")
            material = queries.value(kb, workpiece, NRP + "hasMaterial")
            chosen = next((f["values"][0] for f in reversed(session.facts)
                           if f["fact"] == "option" and f["values"][1] == value), None)
            force_source = (f"mat_to_vel_f: process setting {curie(setting['setting'])} for {curie(material)} "
                            f"({self._source(session, 'material', workpiece)})"
                            + (f" and {curie(value)} ({self._source(session, 'option', chosen)})" if chosen else ""))
            facts.append(f"process_setting({curie(setting['setting'])}, {force:g} N, {velocity:g} m/s)")
        else:
            for parameter in (NRP + "ContactForce", NRP + "ToolSpeed"):
                if not self._known(session, parameter):
                    self._ask_parameter(session, parameter)
            force = self._quantity(session, NRP + "ContactForce", "N")
            velocity = self._quantity(session, NRP + "ToolSpeed", "m/s")
            force_source = (f"asked: force ({self._source(session, 'quantity', NRP + 'ContactForce')}), speed "
                            f"({self._source(session, 'quantity', NRP + 'ToolSpeed')}); no process setting applies")
        cell = self._cell(session)
        bounds = cell.workpieces[_local(workpiece)].bounds
        use = regions if policy == NRP + "DefectRegions" else []
        if policy == NRP + "DefectRegions" and not regions:
            self._say(session, messages, "I found no defect, so I'll treat the whole surface.")
        region = region_around(use, pad, bounds)
        path = meander(surface, region, pad, overlap)
        quality = path_quality(path)
        depth_param = queries.role_parameter(kb, m, NRP + "RemovalDepth")
        passes, passes_source = 1, "one pass"
        if (depth_param is not None and self._known(session, depth_param) and setting is not None
                and setting["removal"] > 0):
            depth = self._quantity(session, depth_param, "m")
            passes = max(1, min(MAX_PASSES, math.ceil(depth / setting["removal"] - 1e-9)))
            passes_source = (f"{passes} pass(es): {curie(depth_param)} {depth * 1000:g} mm "
                             f"({self._source(session, 'quantity', depth_param)}) at "
                             f"{setting['removal'] * 1000:g} mm a pass, at most {MAX_PASSES}")
        where = (f"{len(use)} detected defect regions" if use else "the whole surface")
        path_source = (f"meander over {where} of {curie(workpiece)} ({self._source(session, 'workpiece', workpiece)}), "
                       f"pad {pad * 1000:g} mm of {curie(tool)} ({self._source(session, 'tool', tool)}), "
                       f"overlap {overlap * 100:g} % ({overlap_source})")
        facts += [f"{curie(tool)} nrp:padDiameter {pad:g}", f"coverage_policy({curie(mtype)}, {curie(policy)})"]
        plan = TreatmentPlan(f"{_local(mtype).lower()}_{_local(workpiece)}", mtype, workpiece,
                             f"{self._label(mtype).capitalize()} of the {self._label(workpiece)}", path, force,
                             velocity, passes, {"force": force_source, "path": path_source, "passes": passes_source},
                             tuple(facts))
        program = treatment_program(plan)
        session.program = {"program": program.to_json(), "text": to_text(program)}
        self._say(session, messages, f"I planned a {quality['length']:.2f} m meander path ({quality['poses']} poses, "
                                     f"lanes {pad * (1 - overlap) * 1000:.0f} mm apart) over {where}; "
                                     f"{force:g} N at {velocity * 1000:g} mm/s, {passes} pass(es).")

    def _program(self, session: Session) -> Program:
        if session.program is None:
            raise _Failed("There is no program to run: the path was not planned.")
        return Program.from_json(session.program["program"])

    def _step_SimulateProgram(self, session: Session, messages: list[str]) -> None:
        result = run_treatment(self._program(session), self._cell(session, model=True))
        if not result["success"]:
            raise _Failed(f"The simulation failed at {result['failed']}: {result['reason']}. I stop here.")
        self._say(session, messages, f"The simulation on the workpiece's model succeeded ({result['sim_time']:.1f} s, "
                                     f"force within {result['force_error_mean']:.1f} N of the set-point on average).")

    def _step_ExecuteProgram(self, session: Session, messages: list[str]) -> None:
        result = run_treatment(self._program(session), self._cell(session))
        session.runs.append(result)
        if not result["success"]:
            raise _Failed(f"The execution failed at {result['failed']}: {result['reason']}.")
        self._say(session, messages, f"Executed: the force stayed within {result['force_error_mean']:.1f} N of the "
                                     f"set-point on average; the pad covered {result['defect_coverage'] * 100:.0f} % "
                                     "of the defect regions.")


class _Failed(Exception):
    """The metatask cannot go on: the message says why."""
