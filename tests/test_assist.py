"""The interactive assistant end to end: dialogues driven by scripts of answers, from the
anonymous metatask to executed programs, in the real knowledge base and the MuJoCo cell; the
answer parser on the hand-written corpus; sessions saved and restored."""

from __future__ import annotations

from collections import Counter

import pytest
from conftest import DATA, ONTOLOGY_GRAPHS

from nrp.formats.errors import InputError
from nrp.formats.namespaces import NRP, SFT, scene_namespace
from nrp.formats.program import Program
from nrp.formats.program_text import from_text
from nrp.synth.assist import Assistant
from nrp.synth.assist.corpus import evaluate, load_corpus

BLADE = scene_namespace("blade")


@pytest.fixture
def assistant(kb):
    yield Assistant(kb, seed=0, defects=1)
    for graph in kb.graphs():
        if graph.startswith("assist/"):
            kb.unload(graph)
    if not ONTOLOGY_GRAPHS <= set(kb.graphs()):
        kb.load_ontologies()


def converse(assistant, session, reply, answers):
    """Answer the questions in turn; every (question slot, understood) and the last reply."""
    log = []
    for text in answers:
        assert reply.question is not None, f"no question left for {text!r}: {reply.messages}"
        slot = reply.question.slot
        reply = assistant.answer(session, text)
        log.append((slot, reply.understood))
    return log, reply


def test_the_parser_understands_the_hand_written_answers(assistant):
    entries = load_corpus(DATA / "assist" / "answers.json")
    assert len(entries) >= 100
    categories = Counter(e["category"] for e in entries)
    assert categories["refusal"] >= 5 and categories["garbage"] >= 10 and categories["typos"] >= 10
    assert categories["number words"] >= 10 and categories["units"] >= 10
    outcomes = evaluate(assistant, entries)
    wrong = [o for o in outcomes if not o.correct]
    assert len(wrong) <= 0.05 * len(outcomes), wrong


def test_an_iterative_sanding_dialogue_ends_in_executed_programs(assistant):
    session, reply = assistant.start()
    assert reply.question.slot == "type" and reply.question.kind == "option"
    assert {label for _, label in reply.question.options} == {"sanding", "polishing"}
    log, reply = converse(assistant, session, reply, [
        "I want you to sand this blade.",
        "I don't know",                         # a refusal: asked again
        "point two millimetres",
        "the rotor blade",
        "It's fibreglass",
        "Use an orbital sander.",
        "purple",                               # garbage: asked again
        "fine",
        "Yes, one more pass",
        "yes",
        "coarse",
        "No, that's it.",
    ])
    assert [understood for _, understood in log] == [True, False, True, True, True, True, False, True, True, True,
                                                     True, True]
    assert [slot for slot, _ in log] == [
        "type", f"parameter:{SFT}CuttingDepth", f"parameter:{SFT}CuttingDepth", "workpiece", f"material:{BLADE}BladeSection_0",
        "tool", f"parameter:{SFT}Finish", f"parameter:{SFT}Finish", f"parameter:{NRP}DoneFlag", f"adapt:{SFT}Finish",
        f"parameter:{SFT}Finish", f"parameter:{NRP}DoneFlag"]
    assert reply.state == "done" and reply.question is None and session.state == "done"
    assert len(session.runs) == 2 and all(run["success"] for run in session.runs)
    for run in session.runs:
        assert run["force_error_mean"] < 3.0 and run["defect_coverage"] > 0.9
    program = Program.from_json(session.program["program"])
    assert from_text(session.program["text"]) == program
    assert program.provenance.task_type == SFT + "Sanding" and program.scene == "blade"
    treat = program.subprograms[0].skills[2]
    assert treat.type == "follow_path_force"
    assert treat.params["force"].value == 20.0 and treat.params["vel"].value == pytest.approx(0.03)   # rough
    assert "sft:RoughFiberglassSanding" in treat.provenance.note and 'answer 11: "coarse"' in treat.provenance.note
    assert 'answer 5: "It\'s fibreglass"' in treat.provenance.note and "sft:OnRobotSander" in treat.provenance.note
    said = [t["text"] for t in session.transcript if t["role"] == "assistant"]
    assert "I've set the cutting depth to 0.2 mm." in said and any(t.startswith("Sorry, ") for t in said)


def test_a_session_survives_being_saved_and_restored(assistant, kb):
    session, reply = assistant.start()
    _, reply = converse(assistant, session, reply, ["polishing", "thirty percent"])
    saved = session.to_json()
    assistant.close(session)
    assert f"assist/{session.id}" not in kb.graphs()
    again = Assistant(kb, seed=0, defects=1).restore(saved)
    assert again.pending == session.pending and again.pending.slot == "workpiece"
    log, reply = converse(assistant, again, reply, ["the test panel", "satin", "no"])
    assert reply.state == "done" and len(again.runs) == 1 and again.runs[0]["success"]
    facts = {(f["fact"], f["values"][0]) for f in again.facts}
    assert ("tool", SFT + "FoamPolisher") in facts                          # the only polisher: no question
    assert not any(f["fact"] == "material" for f in again.facts)           # the map knows the panel's material
    program = Program.from_json(again.program["program"])
    treat = program.subprograms[0].skills[2]
    assert treat.params["force"].value == 6.0 and "sft:SatinAluminiumPolishing" in treat.provenance.note
    assert "the whole surface" in treat.provenance.note and 'overlap 30 % (answer' in treat.provenance.note


def test_one_shot_sanding_without_a_process_setting_asks_for_force_and_speed(assistant, kb):
    kb.unload("ontology/surface_iterative")                  # sanding is one-shot without these assertions
    session, reply = assistant.start()
    log, reply = converse(assistant, session, reply, [
        "sanding", "0.1 mm", "blade", "it is wood", "the mirka", "fine", "eight newtons", "15 mm/s"])
    assert [slot for slot, _ in log][-2:] == [f"parameter:{NRP}ContactForce", f"parameter:{NRP}ToolSpeed"]
    assert reply.state == "done" and len(session.runs) == 1 and session.runs[0]["success"]
    treat = Program.from_json(session.program["program"]).subprograms[0].skills[2]
    assert treat.params["force"].value == 8.0 and treat.params["vel"].value == pytest.approx(0.015)
    assert "no process setting applies" in treat.provenance.note
    assert not any(f["values"][0] == NRP + "DoneFlag" for f in session.facts)     # never asked: one-shot


def test_answers_need_a_question(assistant):
    session, reply = assistant.start()
    session.pending = None
    with pytest.raises(InputError, match="no question to answer"):
        assistant.answer(session, "sanding")


def test_a_metatask_of_knowledge_alone_is_grounded_planned_and_executed(assistant, kb):
    """Wiping (tests/data/assist/wiping.ttl, a namespace no Python knows): its own tool,
    parameters, subtasks and workflows; the workpiece and tool follow from its TBox, the overlap
    is used by the planner through the nrp:LaneOverlap role, the force from its process setting."""
    wip = "http://example.org/nrp-test/wiping#"
    kb.load(DATA / "assist" / "wiping.ttl", graph="test/wiping")
    try:
        session, reply = assistant.start()
        assert wip + "Wiping" in {iri for iri, _ in reply.question.options}
        log, reply = converse(assistant, session, reply, ["Wipe the panel down, please", "20 %", "a damp one"])
        assert [slot for slot, _ in log] == ["type", f"parameter:{wip}StrokeOverlap", f"parameter:{wip}Wetness"]
        assert all(understood for _, understood in log)
        assert reply.state == "done" and reply.question is None, reply
        facts = {(f["fact"], f["values"][0]) for f in session.facts}
        assert ("workpiece", BLADE + "TestPanel_0") in facts and ("tool", wip + "Sponge") in facts
        assert len(session.runs) == 1 and session.runs[0]["success"]
        assert session.runs[0]["force_error_mean"] < 2.0
        program = Program.from_json(session.program["program"])
        assert from_text(session.program["text"]) == program and program.provenance.task_type == wip + "Wiping"
        treat = program.subprograms[0].skills[2]
        assert treat.params["force"].value == 4.0 and treat.params["vel"].value == pytest.approx(0.04)
        assert "DampAluminiumWiping" in treat.provenance.note and "the whole surface" in treat.provenance.note
        assert 'overlap 20 % (answer 2: "20 %")' in treat.provenance.note and "pad 70 mm" in treat.provenance.note
    finally:
        kb.unload("test/wiping")
