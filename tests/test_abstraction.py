"""Task semantics and abstraction through the real knowledge base.

Each task type gets a positive and a negative case on a small hand-built trace: one
recorded action ``a1`` from 1.0 s to 2.0 s; states that begin or end at 1.5 s change
during it. Then the recorder's demonstrations: the sequence a person would name is
among the candidates, an interrupted support does not matter, a slip is explained.
"""

from __future__ import annotations

import glob
import json
import subprocess
import sys
from pathlib import Path

import pytest

from nrp.formats.namespaces import neem_namespace
from nrp.formats.trace_reader import load_trace
from nrp.synth import neem
from nrp.synth.abstraction import abstract

ROOT = Path(__file__).resolve().parents[1]
DEMOS = ROOT / "examples" / "demos"
END = None  # a state that holds until the end of the recording (3.0 s)

OBJECTS = {
    "Prod": ("shop:HangingDummy", [("Prod_hole", "nrp:Hole")]),
    "Table": ("shop:Table", []),
    "Basket": ("shop:ShoppingBasket", []),
    "Bar": ("shop:ShelfMountingBar", [("Bar_tip", "nrp:Tip")]),
    "Box": ("shop:CerealBox", []),
    "Peg": ("nrp:Peg", []),
    "Block": ("shop:TeaBox", [("Block_hole", "nrp:Hole")]),
}


def mini_trace(states: list[tuple], move=(0.0, 0.0, 0.0), objects=OBJECTS) -> dict:
    """A valid nrp-trace/1 dict: a hand, the objects, the given states and action a1 [1, 2].

    ``states`` are ``(type, a, b, start, end)``; ``move`` is how far ``Prod`` and ``Peg``
    move between 1.0 and 2.0 s.
    """
    def track(moving: bool) -> dict:
        d = move if moving else (0.0, 0.0, 0.0)
        p0, p1 = [0.5, 0.0, 0.8, 0, 0, 0, 1], [0.5 + d[0], d[1], 0.8 + d[2], 0, 0, 0, 1]
        return {"t": [0.0, 1.0, 2.0, 3.0], "pose": [p0, p0, p1, p1]}

    roles = {"contact": ("objects",), "support": ("supported", "supporter"),
             "grasp": ("object", "gripper"), "containment": ("contained", "container")}
    out_states = []
    for i, (kind, a, b, start, end) in enumerate(states):
        entry = {"id": f"s{i}", "type": kind, "start": start, "end": end}
        keys = roles[kind]
        if kind == "contact":
            entry["objects"] = [a, b]
        else:
            entry[keys[0]], entry[keys[1]] = a, b
        out_states.append(entry)
    return {
        "format": "nrp-trace/1", "id": "mini",
        "agents": [{"id": "Agent", "type": "dul:Person",
                    "parts": [{"id": "Hand", "type": "soma:Hand", "frame": "hand"}]}],
        "objects": [{"id": oid, "type": t, "features": [{"id": fid, "type": ft, "pose": [0, 0, 0, 0, 0, 0, 1]}
                                                      for fid, ft in feats]}
                    for oid, (t, feats) in objects.items()],
        "states": out_states,
        "actions": [{"id": "a1", "agent": "Agent", "objects": [], "start": 1.0, "end": 2.0}],
        "tf": {"hand": track(True), **{oid: track(oid in ("Prod", "Peg")) for oid in objects}},
    }


def grasp(o="Prod", s=0.0, e=END): return ("grasp", o, "Hand", s, e)
def support(o, by, s=0.0, e=END): return ("support", o, by, s, e)
def contact(a, b, s=0.0, e=END): return ("contact", a, b, s, e)
def contain(o, c, s=0.0, e=END): return ("containment", o, c, s, e)


MOVED, UP, STILL = (0.1, 0.0, 0.0), (0.0, 0.0, 0.1), (0.0, 0.0, 0.0)

# task type: (positive case, negative case), each (states, move)
CASES = {
    "soma:Reaching": (([contact("Hand", "Prod", 1.5)], STILL),
                      ([contact("Hand", "Prod", 1.5), grasp("Box")], STILL)),
    "soma:Retracting": (([contact("Hand", "Prod", 0.0, 1.5)], STILL),
                        ([contact("Hand", "Prod")], STILL)),
    "soma:Pushing": (([contact("Hand", "Prod"), support("Prod", "Table"), contact("Prod", "Table")], MOVED),
                     ([contact("Hand", "Prod"), support("Prod", "Table"), contact("Prod", "Table")], STILL)),
    "soma:Grasping": (([grasp(s=1.5)], STILL), ([grasp()], STILL)),
    "soma:Releasing": (([grasp(e=1.5), contact("Prod", "Table", 1.2)], STILL),
                       ([grasp(e=1.5)], STILL)),
    "soma:Holding": (([grasp()], STILL), ([grasp()], MOVED)),
    "soma:PickingUp": (([grasp(), contact("Prod", "Table", 0.0, 1.5)], MOVED),
                       ([grasp(), contact("Prod", "Table")], MOVED)),
    "soma:Lifting": (([grasp(), contact("Prod", "Table", 0.0, 1.5)], UP),
                     ([grasp(), contact("Prod", "Table", 0.0, 1.5)], MOVED)),
    "soma:PuttingDown": (([grasp(), contact("Prod", "Table", 1.5)], MOVED),
                         ([grasp(e=1.5), contact("Prod", "Table", 1.5)], MOVED)),
    "soma:Placing": (([grasp(e=1.5), contact("Prod", "Table", 1.4)], MOVED),
                     ([grasp(), contact("Prod", "Table", 1.4)], MOVED)),
    "nrp:Stacking": (([grasp(e=1.5), contact("Prod", "Box", 1.4), support("Box", "Table")], MOVED),
                     ([grasp(e=1.5), contact("Prod", "Table", 1.4)], MOVED)),
    "soma:Transporting": (([grasp()], MOVED), ([grasp()], (0.01, 0.0, 0.0))),
    "nrp:MakingContact": (([grasp(), contact("Prod", "Bar", 1.5)], MOVED),
                          ([grasp(), contact("Prod", "Bar")], MOVED)),
    "nrp:Sliding": (([grasp(), contact("Prod", "Table")], MOVED), ([grasp(), contact("Prod", "Table")], STILL)),
    "nrp:InsertHoleOntoPeg": (([grasp(e=1.5), contact("Prod", "Bar", 1.2), support("Prod", "Bar", 1.5)], STILL),
                              ([grasp(e=1.5), contact("Prod", "Table", 1.2), support("Prod", "Table", 1.5)], STILL)),
    "nrp:ExtractHoleFromPeg": (([grasp(), contact("Prod", "Bar", 0.0, 1.5)], MOVED),
                               ([grasp("Box"), contact("Box", "Bar", 0.0, 1.5)], MOVED)),
    "nrp:PuttingInto": (([grasp(), contain("Prod", "Basket", 1.5)], MOVED),
                        ([grasp(), contain("Prod", "Basket")], MOVED)),
    "nrp:TakingOutOf": (([grasp(), contain("Prod", "Basket", 0.0, 1.5)], MOVED),
                        ([grasp(), contain("Prod", "Basket")], MOVED)),
    "nrp:PegInHoleInsertion": (([grasp("Peg"), contain("Peg", "Block", 1.5)], MOVED),
                               ([grasp("Peg"), contain("Peg", "Basket", 1.5)], MOVED)),
    "nrp:ExtractPegFromHole": (([grasp("Peg"), contain("Peg", "Block", 0.0, 1.5)], MOVED),
                               ([grasp("Peg"), contain("Peg", "Block")], MOVED)),
}


def interpretations(kb, data: dict) -> set[str]:
    from nrp.formats.namespaces import curie

    trace = load_trace(data, source="mini", known_class=neem.known_class_checker(kb))
    neem.ingest(kb, trace)
    action = neem_namespace("mini") + "a1"
    return {curie(a["T"]) for a in kb.query(f"interpretation('{action}', T, _, _)")}


def test_there_are_at_least_twenty_task_types_each_documented(kb):
    types = kb.query("task_types(Ts)")[0]["Ts"]
    assert len(types) >= 20
    from nrp.formats.namespaces import curie
    assert {curie(t) for t in types} == set(CASES)
    for t in types:
        info = kb.query_one(f"holds('{t}', nrp:taskDescription, D), holds('{t}', nrp:taskParameters, L), rdf_list(L, Roles)")
        assert info and info["D"] and len(info["Roles"]) >= 2, t


@pytest.mark.parametrize("task_type", sorted(CASES))
def test_task_type_positive_and_negative(clean_kb, task_type):
    (pos_states, pos_move), (neg_states, neg_move) = CASES[task_type]
    assert task_type in interpretations(clean_kb, mini_trace(pos_states, pos_move))
    neem.unload(clean_kb, "mini")
    assert task_type not in interpretations(clean_kb, mini_trace(neg_states, neg_move))


def test_more_specific_task_types_come_first(clean_kb):
    found = [a["T"] for a in clean_kb.query("task_types(Ts), member(T, Ts)")]
    index = {t.rsplit("#", 1)[1]: i for i, t in enumerate(found)}
    assert index["InsertHoleOntoPeg"] < index["Placing"]
    assert index["TakingOutOf"] < index["PickingUp"]


def test_negated_conditions_quantify_over_all_situations(clean_kb):
    # grasped at the start in one situation, and another situation where it is not:
    # "not grasped at the start" must fail, so Grasping does not apply
    kb = clean_kb
    data = mini_trace([grasp(s=0.0, e=END), grasp(s=1.5), contact("Prod", "Table")], STILL)
    assert "soma:Grasping" not in interpretations(kb, data)


def test_interprets_to_yields_a_parameterised_task_individual(clean_kb):
    kb = clean_kb
    interpretations(kb, mini_trace([grasp(e=1.5), contact("Prod", "Bar", 1.2), support("Prod", "Bar", 1.5)]))
    action = neem_namespace("mini") + "a1"
    tasks = [a["T"] for a in kb.query(f"interprets_to('{action}', T)")]
    hang = next(t for t in tasks if "InsertHoleOntoPeg" in t)
    assert kb.ask(f"instance_of('{hang}', nrp:'InsertHoleOntoPeg'), holds('{hang}', dul:isExecutedIn, '{action}')")
    params = kb.query(f"holds('{hang}', dul:hasParameter, P), holds(P, dul:hasRole, R), instance_of(R, RC), "
                      f"holds(P, nrp:demonstratedBy, F)")
    roles = {(a["RC"].rsplit("#")[1], a["F"].rsplit("#")[1]) for a in params}
    assert {("GraspedObject", "Prod"), ("GripperRole", "Hand"), ("Supporter", "Bar")} <= roles
    anonymous = kb.query(f"holds('{hang}', dul:hasParameter, P), holds(P, nrp:demonstratedBy, F), "
                         f"instance_of(F, shop:'HangingDummy'), instance_of(P, shop:'HangingDummy')")
    assert len(anonymous) == 1 and anonymous[0]["P"] != anonymous[0]["F"]
    again = [a["T"] for a in kb.query(f"interprets_to('{action}', T)")]
    assert again == tasks  # the same individuals, no duplicates


def ingest_demo(kb, path):
    return neem.ingest(kb, path).split("/", 1)[1]


PERSON = {
    "hang": ["soma:Grasping", "soma:PickingUp", "nrp:TakingOutOf", "soma:Transporting", "nrp:InsertHoleOntoPeg"],
    "unhang": ["soma:Grasping", "nrp:ExtractHoleFromPeg", "nrp:PuttingInto", "soma:Releasing"],
    "place": ["soma:Grasping", "soma:PickingUp", "soma:Placing"],
}


def person_sequence_found(scenario: str, sequences: list[list[str]]) -> bool:
    core = PERSON[scenario]
    return core in sequences or core + ["soma:Retracting"] in sequences


@pytest.mark.parametrize("path", sorted(glob.glob(str(DEMOS / "*.json"))), ids=lambda p: Path(p).stem)
def test_demo_yields_the_sequence_a_person_would_name(clean_kb, path):
    trace_id = ingest_demo(clean_kb, path)
    result = abstract(clean_kb, trace_id, max_candidates=500)
    assert result.failure is None
    assert person_sequence_found(Path(path).name.split("_")[0], result.type_sequences())
    first = result.candidates[0]
    assert all(step for task in first for step in task.proof)


def test_interrupted_support_still_yields_it(clean_kb):
    (path,) = glob.glob(str(DEMOS / "special" / "hang_interrupted_*.json"))
    data = json.loads(Path(path).read_text())
    supports = [s for s in data["states"] if s["type"] == "support" and s["supporter"] == "ShoppingBasket_0"]
    assert len(supports) == 2  # interrupted and resumed
    result = abstract(clean_kb, ingest_demo(clean_kb, path), max_candidates=1000)
    assert result.failure is None and person_sequence_found("hang", result.type_sequences())


def test_glitch_has_an_explained_no_consistent_interpretation(clean_kb):
    (path,) = glob.glob(str(DEMOS / "special" / "hang_glitch_*.json"))
    result = abstract(clean_kb, ingest_demo(clean_kb, path))
    assert result.candidates == []
    failure = result.failure
    assert failure is not None
    data = json.loads(Path(path).read_text())
    first_grasp_end = next(s["end"] for s in data["states"] if s["type"] == "grasp")
    assert failure.end == pytest.approx(first_grasp_end)  # the action in which the product slips
    assert failure.reasons[0].task_type == "soma:Transporting"
    assert "grasped(HealingSalve_0, Avatar_0_RightHand)" in failure.reasons[0].condition
    assert "no consistent interpretation" in result.explain()


def test_explanations_name_situations_and_trace_states(clean_kb):
    path = DEMOS / "hang_healingsalve_00.json"
    result = abstract(clean_kb, ingest_demo(clean_kb, path), max_candidates=5)
    text = result.explain()
    grasping = result.candidates[0][0]
    assert grasping.type == "soma:Grasping"
    held = [s for s in grasping.proof if s.kind == "held"]
    assert held and held[0].scope == "terminal" and held[0].trace_states
    data = json.loads(path.read_text())
    grasp_ids = {s["id"] for s in data["states"] if s["type"] == "grasp"}
    assert set(held[0].trace_states) <= grasp_ids
    assert "terminal: grasped(HealingSalve_0, Avatar_0_RightHand)" in text


def test_abstract_command(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "nrp.api.cli", "abstract", str(DEMOS / "place_healingsalve_00.json"),
                           "--json", "--max", "3"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert 1 <= len(out["candidates"]) <= 3 and out["failure"] is None
    glitch = glob.glob(str(DEMOS / "special" / "hang_glitch_*.json"))[0]
    proc = subprocess.run([sys.executable, "-m", "nrp.api.cli", "abstract", glitch], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert proc.returncode == 1
    assert "no consistent interpretation" in proc.stdout


def nrp_abstract(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nrp.api.cli", "abstract", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)


def test_abstract_prints_negations_and_unbound_roles():
    """``none(R)`` conditions keep their ``none``, an unbound role is ``_`` (text) or null (JSON)."""
    demo = str(DEMOS / "hang_healingsalve_00.json")
    text = nrp_abstract(demo, "--max", "1").stdout
    assert "initial: none(grasped(HealingSalve_0, Avatar_0_RightHand)): in no situation" in text
    assert "terminal: none(supported(HealingSalve_0, _)): in no situation" in text
    assert "None" not in text
    out = json.loads(nrp_abstract(demo, "--max", "1", "--json").stdout)
    steps = [step for task in out["candidates"][0] for step in task["proof"]]
    absent = [s for s in steps if s["kind"] == "absent"]
    assert absent and all(s["negated"] is True and s["condition"].startswith("none(") for s in absent)
    assert {"kind": "absent", "condition": "none(supported(HealingSalve_0, _))", "scope": "terminal",
            "situation": None, "trace_states": [], "value": None, "negated": True, "relation": "supported",
            "args": ["HealingSalve_0", None]} in steps
    held = [s for s in steps if s["kind"] == "held"]
    assert held and all(s["negated"] is False and None not in s["args"] for s in held)
    assert all(p["filler"] is not None for task in out["candidates"][0] for p in task["parameters"])

    glitch = glob.glob(str(DEMOS / "special" / "hang_glitch_*.json"))[0]
    text = nrp_abstract(glitch).stdout
    assert "soon(touching_other(HealingSalve_0, Avatar_0_RightHand, _), 0.2) does not hold" in text
    assert "None" not in text
    reasons = json.loads(nrp_abstract(glitch, "--json").stdout)["failure"]["reasons"]
    grasping = next(r for r in reasons if r["task_type"] == "soma:Grasping")
    assert grasping["condition"] == "grasped(_, _)" and grasping["args"] == [None, None]
    assert grasping["negated"] is False and grasping["relation"] == "grasped"
    inserting = next(r for r in reasons if r["task_type"] == "nrp:InsertHoleOntoPeg")
    assert inserting["args"] == ["HealingSalve_0", None]
    retracting = next(r for r in reasons if r["task_type"] == "soma:Retracting")       # a none(...) that failed
    assert retracting == {"task_type": "soma:Retracting", "scope": "initial",
                          "condition": "none(grasped(_, Avatar_0_RightHand))", "negated": True,
                          "relation": "grasped", "args": [None, "Avatar_0_RightHand"]}
