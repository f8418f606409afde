"""Tests of the source-program model, its JSON form (nrp-program/1) and its text form."""

from __future__ import annotations

import copy
import dataclasses
import json
import random
from dataclasses import replace
from pathlib import Path

import pytest
from jsonschema.validators import validator_for
from rdflib import Graph, Namespace

from nrp.formats.namespaces import NRP, SOMA
from nrp.formats.program import SCHEMA, Program, Provenance, Skill, Subprogram, diff
from nrp.formats.program_text import from_text, to_text
from nrp.formats.skill_types import SKILL_TYPES
from nrp.formats.values import KINDS, UNITS, Param, ProgramError

PROGRAMS = Path(__file__).parent / "data" / "programs"
EXAMPLES = sorted(PROGRAMS.glob("*.json"))
HANG_JSON = PROGRAMS / "hang.json"
HANG_TEXT = (PROGRAMS / "hang.txt").read_text("utf-8")
ONTOLOGY = Path(__file__).parents[1] / "kb" / "ontologies" / "nrp.ttl"


@pytest.fixture
def hang() -> Program:
    return Program.load(HANG_JSON)


def edited(old: str, new: str) -> str:
    """The hanging program's text with the one occurrence of ``old`` replaced by ``new``."""
    assert HANG_TEXT.count(old) == 1, old
    return HANG_TEXT.replace(old, new)


def error_of(call, *args) -> str:
    with pytest.raises(ProgramError) as caught:
        call(*args)
    return str(caught.value)


# --------------------------------------------------------------------------- examples and JSON


def test_there_are_three_examples():
    assert [path.name for path in EXAMPLES] == ["hang.json", "pick_place.json", "unhang.json"]


def test_hanging_example_has_the_contact_sequence(hang):
    assert [(sub.name, skill.type) for sub, skill in hang.skills()][5:] == [
        ("hang", "move_to_point"), ("hang", "move_linear_relative_contact"), ("hang", "spiral_search_relative"),
        ("hang", "insert"), ("let_go", "release"), ("let_go", "move_linear")]
    assert hang.subprograms[1].task_type == NRP + "InsertHoleOntoPeg"
    assert hang.subprograms[1].skills[2].params["extents_x"] == Param(0.006, "m")


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda path: path.stem)
def test_json_round_trip(path):
    program = Program.load(path)
    assert Program.from_json(program.to_json()) == program
    assert Program.from_json(json.loads(json.dumps(program.to_json()))) == program


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda path: path.stem)
def test_save_writes_the_example_file_back_byte_for_byte(path, tmp_path):
    Program.load(path).save(tmp_path / "out.json")
    assert (tmp_path / "out.json").read_text("utf-8") == path.read_text("utf-8")


def test_to_json_is_the_documented_format(hang):
    data = hang.to_json()
    assert data["format"] == "nrp-program/1"
    assert data["subprograms"][0]["skills"][1]["params"]["goal"] == {
        "kind": "pose", "value": [0.45, -0.25, 0.98, 1.0, 0.0, 0.0, 0.0], "unit": "m"}
    assert data["subprograms"][2]["task"] is None


def test_optional_json_keys_may_be_omitted():
    data = {"format": "nrp-program/1", "name": "p", "subprograms": [
        {"name": "s", "task_type": SOMA + "Grasping", "skills": [
            {"type": "grasp", "name": "g", "params": {"width": {"kind": "scalar", "value": 0.02, "unit": "m"}}}]}]}
    program = Program.from_json(data)
    assert program == Program("p", subprograms=[Subprogram("s", SOMA + "Grasping", skills=[
        Skill("grasp", "g", {"width": 0.02, "force": 20.0})])])


def test_schema_is_valid_and_agrees_with_the_module():
    validator_for(SCHEMA).check_schema(SCHEMA)
    param = SCHEMA["$defs"]["param"]["properties"]
    assert tuple(param["kind"]["enum"]) == KINDS
    assert tuple(param["unit"]["enum"]) == UNITS


def _skill(data, sub, index):
    return data["subprograms"][sub]["skills"][index]


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(format="nrp-program/2"), "format: expected 'nrp-program/1', got 'nrp-program/2'"),
    (lambda d: d.pop("name"), "missing required key 'name'"),
    (lambda d: d.update(extra=1), "extra: unknown key"),
    (lambda d: _skill(d, 0, 1).update(frmae=1), "subprograms[0].skills[1].frmae: unknown key"),
    (lambda d: _skill(d, 0, 1).update(name="two words"), "subprograms[0].skills[1].name: expected a name"),
    (lambda d: d["subprograms"][0].update(task="not an iri"),
     "subprograms[0].task: expected an absolute IRI (scheme:...) or null"),
    (lambda d: d["subprograms"][0].update(task_type=3), "subprograms[0].task_type: expected a string, got 3"),
    (lambda d: _skill(d, 1, 2)["params"]["vel"].update(unit="mm/s"),
     "subprograms[1].skills[2].params.vel.unit: expected one of '', 'm', 'm/s'"),
    (lambda d: _skill(d, 1, 2)["params"]["vel"].update(value="fast"),
     "subprograms[1].skills[2].params.vel.value: expected a number, got 'fast'"),
    (lambda d: _skill(d, 1, 2)["params"]["vel"].pop("unit"),
     "subprograms[1].skills[2].params.vel: missing required key 'unit'"),
    (lambda d: _skill(d, 0, 1)["params"]["goal"].update(value=[0, 0, 0, 0, 0, 1]),
     "subprograms[0].skills[1].params.goal.value: expected a pose: 7 numbers [x, y, z, qx, qy, qz, qw]"),
    (lambda d: _skill(d, 0, 1)["params"]["goal"].update(unit="N"),
     "subprograms[0].skills[1].params.goal.unit: expected 'm', got 'N'"),
    (lambda d: _skill(d, 0, 4)["params"]["attempts"].update(value=True),
     "subprograms[0].skills[4].params.attempts.value: expected an integer, got true"),
    (lambda d: _skill(d, 0, 1)["provenance"].update(actions="a1"),
     "subprograms[0].skills[1].provenance.actions: expected an array, got 'a1'"),
], ids=lambda value: value if isinstance(value, str) else "")
def test_schema_rejections(hang, mutate, message):
    data = copy.deepcopy(hang.to_json())
    mutate(data)
    assert error_of(Program.from_json, data, "hang.json").startswith("hang.json: " + message)


@pytest.mark.parametrize("mutate, message", [
    (lambda d: _skill(d, 1, 2)["params"]["vel"].update(value=0.9),
     "subprograms[1].skills[2].params.vel: 0.9 m/s is outside [0.005, 0.1]"),
    (lambda d: _skill(d, 1, 2)["params"]["vel"].update(unit="m"),
     "subprograms[1].skills[2].params.vel: expected unit 'm/s', got unit 'm'"),
    (lambda d: _skill(d, 1, 2)["params"]["vel"].update(kind="vector3", value=[0.01, 0, 0]),
     "subprograms[1].skills[2].params.vel: expected a scalar in m/s, got a vector3"),
    (lambda d: _skill(d, 1, 2)["params"]["min_force"].update(value=30),
     "subprograms[1].skills[2].params.min_force: 30 N exceeds max_force = 20 N"),
    (lambda d: _skill(d, 0, 1)["params"].pop("goal"),
     "subprograms[0].skills[1].params.goal: missing parameter of move_to_point (a pose, no default)"),
    (lambda d: _skill(d, 0, 1)["params"]["goal"].update(value=[0, 0, 0, 0, 0, 0, 3]),
     "subprograms[0].skills[1].params.goal: quaternion (0.0, 0.0, 0.0, 3.0) has norm 3, expected 1"),
    (lambda d: _skill(d, 0, 1)["params"].update(speed={"kind": "scalar", "value": 1, "unit": "m/s"}),
     "subprograms[0].skills[1].params.speed: unknown parameter of move_to_point (expected: goal, vel, acc, path)"),
    (lambda d: _skill(d, 0, 1).update(type="teleport"),
     "subprograms[0].skills[1].type: unknown skill type 'teleport' (known: move_to_point, "),
    (lambda d: _skill(d, 0, 1)["params"]["vel"].update(value=float("nan")),
     "subprograms[0].skills[1].params.vel: expected a finite number, got nan"),
    (lambda d: _skill(d, 0, 4)["params"]["attempts"].update(value=5.0),
     "subprograms[0].skills[4].params.attempts: expected an integer, got 5.0"),
    (lambda d: _skill(d, 0, 4)["params"]["extents"].update(value=[0.1, 0.1, 0.7]),
     "subprograms[0].skills[4].params.extents: vec(0.1, 0.1, 0.7) m is outside [0, 0.5] (each component)"),
    (lambda d: d["subprograms"][1].update(name="take_out"), "subprograms[1].name: duplicate subprogram name"),
    (lambda d: d["subprograms"][0]["skills"].append(_skill(d, 0, 0)),
     "subprograms[0].skills[5].name: duplicate skill name 'open'"),
], ids=lambda value: value if isinstance(value, str) else "")
def test_registry_rejections_name_the_place(hang, mutate, message):
    data = copy.deepcopy(hang.to_json())
    mutate(data)
    assert error_of(Program.from_json, data, "hang.json").startswith("hang.json: " + message)


def test_load_reports_json_syntax_errors_with_line_and_column(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text('{\n  "format": "nrp-program/1",\n  "name": oops\n}\n')
    assert error_of(Program.load, path) == f"{path}:3:11: invalid JSON: Expecting value"


# --------------------------------------------------------------------------- model and registry


def test_registry_matches_the_ontology_skill_names():
    graph = Graph().parse(ONTOLOGY)
    names = {str(cls): str(name) for cls, name in graph.subject_objects(Namespace(NRP)["skillName"])}
    assert {skill.iri: skill.name for skill in SKILL_TYPES.values()} == names


@pytest.mark.parametrize("skill_type", SKILL_TYPES.values(), ids=lambda skill_type: skill_type.name)
def test_defaults_fit_their_specs(skill_type):
    example = {"pose": (0.4, 0.1, 0.9, 0, 0, 0, 1), "poses": ((0.4, 0.1, 0.9, 0, 0, 0, 1), (0.5, 0.1, 0.9, 0, 0, 0, 1))}
    required = {name: example[spec.kind] for name, spec in skill_type.params.items()
                if spec.default is None and not spec.optional}
    assert all(skill_type.params[name].kind in example for name in required)
    skill = Skill(skill_type.name, "s", required)
    assert list(skill.params) == [name for name, spec in skill_type.params.items() if not spec.optional]
    for name, spec in skill_type.params.items():
        if spec.optional:                       # e.g. move_to_point's planned path: absent unless given
            assert spec.default is None and name not in skill.params
            continue
        assert spec.domain is not None or spec.kind in example, name
        assert skill.params[name].unit == spec.unit


def test_omitted_parameters_take_their_defaults_and_values_are_normalised():
    skill = Skill("spiral_search_relative", "search", {"extents_x": 0.01, "max_force": Param(30, "N")})
    assert skill.params["extents_x"] == Param(0.01, "m", "scalar")
    assert skill.params["max_force"].value == 30.0 and isinstance(skill.params["max_force"].value, float)
    assert skill.params["min_force"] == Param(3.0, "N")
    assert Param([0, 0, 1], "", "vector3").value == (0.0, 0.0, 1.0)


@pytest.mark.parametrize("make, message", [
    (lambda: Param(0.1, "mm"), "unknown unit 'mm'"),
    (lambda: Param(0.1, "m", "float"), "unknown kind 'float'"),
    (lambda: Param(True, "N"), "expected a finite number, got True"),
    (lambda: Param(3, "m", "int"), "a int has no unit, got 'm'"),
    (lambda: Param([0, 0, 0, 0, 0, 0, 1], "", "pose"), "a pose's position is in 'm', got unit ''"),
    (lambda: Param([0, 0, 0, 0.5, 0.5, 0.5, 0.4], "m", "pose"), "has norm 0.953939, expected 1"),
    (lambda: Param("0,0,1", "", "vector3"), "expected a vector3 [x, y, z]: 3 finite numbers, got '0,0,1'"),
    (lambda: Skill("grasp", "g", {"width": 0.02, "force": 300}), "params.force: 300 N is outside [20, 235]"),
    (lambda: Skill("grasp", "g", {"width": Param(0.02, "N")}), "params.width: expected unit 'm', got unit 'N'"),
    (lambda: Skill("grasp", "g", {"width": Param(2, "", "int")}), "params.width: expected a scalar in m, got a int"),
    (lambda: Skill("move_linear", "m", {}), "params.goal: missing parameter of move_linear"),
    (lambda: Skill("grasp", "2nd"), "name: invalid name '2nd'"),
    (lambda: Subprogram("s", "PickingUp"), "task_type: expected an absolute IRI (scheme:...), got 'PickingUp'"),
    (lambda: Subprogram("s", SOMA + "PickingUp", skills=[{"type": "grasp"}]), "skills[0]: expected a Skill, got dict"),
    (lambda: Provenance(actions="a1"), "actions: expected a list of strings, got 'a1'"),
])
def test_construction_errors(make, message):
    assert message in error_of(make)


def test_program_is_frozen_and_does_not_share_its_inputs():
    params = {"width": 0.02}
    skill = Skill("grasp", "g", params)
    params["width"] = 0.05
    assert skill.params["width"].value == 0.02
    with pytest.raises(dataclasses.FrozenInstanceError):
        skill.name = "h"  # type: ignore[misc]
    program = Program("p", subprograms=[Subprogram("s", SOMA + "Grasping", skills=[skill])])
    assert isinstance(program.subprograms, tuple) and isinstance(program.subprograms[0].skills, tuple)


def test_skills_and_parameters_in_execution_order(hang):
    pairs = [(sub.name, skill.name) for sub, skill in hang.skills()]
    assert pairs[:2] == [("take_out", "open"), ("take_out", "approach")] and pairs[-1] == ("let_go", "retract")
    parameters = hang.parameters()
    assert list(parameters)[:3] == ["take_out/open.width", "take_out/approach.goal", "take_out/approach.vel"]
    assert parameters["hang/search.path_increment"] == Param(0.0005, "m")
    assert len(parameters) == sum(len(skill.params) for _, skill in hang.skills())


# --------------------------------------------------------------------------- set_param, with_values, diff


def test_set_param_returns_a_new_program(hang):
    tuned = hang.set_param("hang/search.extents_x", 0.0072)
    assert tuned.parameters()["hang/search.extents_x"] == Param(0.0072, "m")
    assert hang.parameters()["hang/search.extents_x"] == Param(0.006, "m")
    assert tuned.set_param("hang/search.extents_x", Param(0.006, "m")) == hang
    assert tuned.subprograms[0] is hang.subprograms[0]


def test_with_values_sets_several_parameters(hang):
    tuned = hang.with_values({"hang/search.vel": 0.02, "hang/search.acc": 0.1, "take_out/lift.extents": (0.2, 0.2, 0.1)})
    assert diff(hang, tuned) == [
        "take_out/lift.extents: vec(0.1, 0.1, 0.05) m -> vec(0.2, 0.2, 0.1) m",
        "hang/search.vel: 0.008 m/s -> 0.02 m/s",
        "hang/search.acc: 0.05 m/s^2 -> 0.1 m/s^2",
    ]


@pytest.mark.parametrize("path, value, message", [
    ("hang/search.vel", 0.9, "hang/search.vel: 0.9 m/s is outside [0.005, 0.1]"),
    ("hang/search.vel", Param(0.01, "m"), "hang/search.vel: expected unit 'm/s', got unit 'm'"),
    ("hang/search.min_force", 25, "hang/search.min_force: 25 N exceeds max_force = 20 N"),
    ("hang/search", 0.01, "hang/search: expected a parameter path 'subprogram/skill.param'"),
    ("hang/wiggle.vel", 0.01, "hang/wiggle.vel: no skill hang/wiggle"),
    ("hang/search.speed", 0.01, "hang/search.speed: no parameter 'speed' in spiral_search_relative"),
])
def test_set_param_errors(hang, path, value, message):
    assert error_of(hang.set_param, path, value).startswith(message)


def test_diff(hang):
    assert diff(hang, hang) == []
    tuned = hang.set_param("hang/search.extents_x", 0.0072)
    assert diff(hang, tuned) == ["hang/search.extents_x: 0.006 m -> 0.0072 m"]
    let_go = hang.subprograms[2]
    changed = dataclasses.replace(hang, subprograms=[*hang.subprograms[:2], dataclasses.replace(let_go, skills=[
        Skill("release", "release", {"width": 0.07}),
        Skill("move_to_point", "retract", {"goal": let_go.skills[1].params["goal"]}),
        Skill("open_gripper", "open"),
    ])])
    assert diff(hang, changed) == [
        "let_go/release.width: 0.085 m -> 0.07 m",
        "let_go/retract: move_linear -> move_to_point",
        "let_go/open: added (open_gripper)",
    ]
    assert diff(changed, hang)[-1] == "let_go/open: removed (open_gripper)"


# --------------------------------------------------------------------------- text form


def test_text_of_the_hanging_example_is_the_golden_file(hang):
    assert to_text(hang) == HANG_TEXT


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda path: path.stem)
def test_text_round_trip(path):
    program = Program.load(path)
    text = to_text(program)
    assert from_text(text) == program
    assert to_text(from_text(text)) == text
    assert from_text(text.replace("\n", "\r\n")) == program


def test_text_uses_curies_units_and_readable_values(hang):
    assert "subprogram hang(task_type=nrp:InsertHoleOntoPeg, task=<http://w3id.org/nrp/neem/hang_demo_001#task_a3>):" \
        in HANG_TEXT
    assert "        grasp = grasp(width=0.02 m, force=40 N)\n" in HANG_TEXT
    assert "extents=vec(0.1, 0.1, 0.05) m," in HANG_TEXT and "attempts=50," in HANG_TEXT
    assert '    "Take the hanging dummy out of the basket and hang it on the shelf mounting bar."\n' in HANG_TEXT


def test_edit_a_number(hang):
    program = from_text(edited("extents_x=0.006 m", "extents_x=0.0072 m"))
    assert program == hang.set_param("hang/search.extents_x", 0.0072)


def test_edit_delete_a_skill(hang):
    program = from_text(edited("        release = release(width=0.085 m)\n", ""))
    let_go = hang.subprograms[2]
    assert program == dataclasses.replace(hang, subprograms=[
        *hang.subprograms[:2], dataclasses.replace(let_go, skills=let_go.skills[1:])])


def test_edit_add_a_skill_with_a_comment_and_defaults(hang):
    program = from_text(edited(
        "        release = release(width=0.085 m)\n",
        "        release = release(width=0.085 m)\n"
        "        # wait: a short wiggle so that the tab settles on the bar\n"
        "        settle = insert(axis=vec(0, 0, 1), distance=0.005 m)   # gently\n"))
    let_go = hang.subprograms[2]
    settle = Skill("insert", "settle", {"axis": (0, 0, 1), "distance": 0.005})
    assert program == dataclasses.replace(hang, subprograms=[
        *hang.subprograms[:2], dataclasses.replace(let_go, skills=[let_go.skills[0], settle, let_go.skills[1]])])
    assert settle.params["max_force"] == Param(20.0, "N")


def test_layout_is_free_inside_brackets(hang):
    program = from_text(edited(
        "        grasp = grasp(width=0.02 m, force=40 N)\n",
        "  grasp=grasp(\n     width = 0.02m,\n\n     force=4e1 N   # firmly\n  )\n"))
    assert program == hang


def test_edit_provenance(hang):
    program = from_text(edited('note="back off along the bar"', 'note="back off", actions=["a4"]'))
    retract = hang.subprograms[2].skills[1]
    assert program.subprograms[2].skills[1].provenance == Provenance(SOMA + "Retracting", ["a4"], note="back off")
    assert program.subprograms[2].skills[1].params == retract.params


@pytest.mark.parametrize("old, new, message", [
    ("vel=0.008 m/s,", "vel=0.008 m/s", "hang.txt:64:13: expected ')', got 'acc'"),
    ("axis=vec(0, 0, 1), ", "axis=vec(0, 0, 1) ", "hang.txt:67:43: expected ')', got 'distance'"),
    ("vel=0.008 m/s", "vel=0.008 mm/s", "hang.txt:63:23: unknown unit 'mm/s' (known: m, m/s, m/s^2, N, Nm, s, rad)"),
    ("grasp = grasp(", "grasp = grab(", "hang.txt:25:17: unknown skill type 'grab'"),
    ("release = release", "release release", "hang.txt:71:17: expected '=' after the skill name, got 'release'"),
    ('note="back off along the bar"', 'note="back off', "hang.txt:72:53: unterminated string"),
    ('note="back off along the bar"', 'note="back off \\q"', "hang.txt:72:53: invalid string: Invalid \\escape"),
    ("task_type=soma:Releasing", "task_type=foo:Releasing", "hang.txt:70:33: unknown prefix 'foo'"),
    ("task_type=soma:Releasing", 'task_type="x"', "hang.txt:70:33: task_type: expected an IRI, got a string"),
    ("subprogram let_go(task_type=soma:Releasing)", "subprogram let_go()",
     "hang.txt:70:16: missing argument 'task_type' of subprogram"),
    ("subprogram let_go", "subprogram hang", "hang.txt:70:16: duplicate subprogram name 'hang'"),
    ("release = release", "retract = release", "hang.txt:73:9: duplicate skill name 'retract' in let_go"),
    ("program hang_dummy", "programme hang_dummy", "hang.txt:3:1: expected 'program', got 'programme'"),
    ("    subprogram take_out", "    oops = grasp()\n    subprogram take_out", "hang.txt:12:5: expected 'subprogram'"),
    ("@provenance(trace_states=[\"st4\"], note=\"find", "@provenance(states=[\"st4\"], note=\"find",
     "hang.txt:54:21: unknown argument 'states' of @provenance"),
    ("@provenance(trace_states=[\"st4\"], note=\"find", "@provenance(trace_states=[\"st4\", 3], note=\"find",
     "hang.txt:54:42: expected a string, got '3'"),
    ("task=<http://w3id.org/nrp/neem/hang_demo_001#task_a1>", "task=<not an iri>",
     "hang.txt:12:57: unterminated IRI or a space in it"),
    ("    release = release(width=0.085 m)\n", "    release = release(width=0.085 m)\n$\n",
     "hang.txt:72:1: unexpected character '$'"),
    ("# nrp-program/1", "# nrp-program/2", "hang.txt:1:1: unsupported format 'nrp-program/2'"),
])
def test_parse_errors_name_line_and_column(old, new, message):
    assert error_of(from_text, edited(old, new), "hang.txt").startswith(message)


@pytest.mark.parametrize("old, new, message", [
    ("vel=0.008 m/s", "vel=0.9 m/s", "hang.txt:63:17: hang/search.vel: 0.9 m/s is outside [0.005, 0.1]"),
    ("vel=0.008 m/s", "vel=0.008 m", "hang.txt:63:17: hang/search.vel: expected unit 'm/s', got unit 'm'"),
    ("vel=0.008 m/s", "vel=0.008", "hang.txt:63:17: hang/search.vel: expected unit 'm/s', got no unit"),
    ("vel=0.008 m/s", "vel=pose(0, 0, 0, 0, 0, 0, 1)",
     "hang.txt:63:17: hang/search.vel: expected a scalar in m/s, got a pose"),
    ("min_force=3 N", "min_force=30 N", "hang.txt:56:23: hang/search.min_force: 30 N exceeds max_force = 20 N"),
    ("min_force=3 N", "min_forse=3 N", "hang.txt:56:13: hang/search.min_forse: unknown parameter of spiral_search"),
    ("descend = move_linear(goal=pose(0.45, -0.25, 0.885, 1, 0, 0, 0), ", "descend = move_linear(",
     "hang.txt:19:9: take_out/descend.goal: missing parameter of move_linear (a pose, no default)"),
    ("goal=pose(0.45, -0.25, 0.885, 1, 0, 0, 0)", "goal=pose(0.45, -0.25, 0.885, 1, 0, 0)",
     "hang.txt:19:36: take_out/descend.goal: expected a pose [x, y, z, qx, qy, qz, qw]: 7 finite numbers"),
    ("goal=pose(0.45, -0.25, 0.885, 1, 0, 0, 0)", "goal=pose(0.45, -0.25, 0.885, 1, 1, 0, 0)",
     "hang.txt:19:36: take_out/descend.goal: quaternion (1.0, 1.0, 0.0, 0.0) has norm 1.41421, expected 1"),
    ("attempts=50", "attempts=50.5", "hang.txt:32:22: take_out/lift.attempts: expected an integer, got 50.5"),
    ("extents=vec(0.1, 0.1, 0.05) m", "extents=vec(0.1, 0.1, 0.05)",
     "hang.txt:29:21: take_out/lift.extents: expected unit 'm', got no unit"),
    ("direction=vec(0, 0, 1)", "direction=vec(0, 0, 1) N",
     "hang.txt:48:23: hang/contact.direction: expected no unit, got unit 'N'"),
])
def test_validation_errors_name_the_skill_and_position(old, new, message):
    assert error_of(from_text, edited(old, new), "hang.txt").startswith(message)


def test_minimal_text():
    text = "program p:\n    subprogram s(task_type=soma:Grasping):\n        g = grasp(width=0.02 m)\n"
    assert from_text(text) == Program("p", subprograms=[Subprogram("s", SOMA + "Grasping", skills=[
        Skill("grasp", "g", {"width": 0.02})])])
    assert error_of(from_text, "") == "<text>:1:1: expected 'program', got end of text"


def _random_value(spec, rng: random.Random):
    if spec.kind == "pose":
        q = [rng.gauss(0, 1) for _ in range(4)]
        norm = sum(c * c for c in q) ** 0.5
        return (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0, 2), *(c / norm for c in q))
    if spec.kind == "poses":
        return tuple(_random_value(replace(spec, kind="pose"), rng) for _ in range(rng.randint(2, 5)))
    if spec.kind == "path":
        return tuple(tuple(rng.uniform(-6.28, 6.28) for _ in range(6)) for _ in range(rng.randint(2, 5)))
    lo, hi = spec.domain
    if spec.kind == "int":
        return rng.randint(int(lo), int(hi))
    if spec.kind == "vector3":
        return tuple(rng.uniform(lo, hi) for _ in range(3))
    return rng.choice([lo, hi, rng.uniform(lo, hi), lo + (hi - lo) * 1e-9])


def _random_params(skill_type, rng: random.Random) -> dict:
    params = {name: _random_value(spec, rng) for name, spec in skill_type.params.items()}
    for low, high in skill_type.ordered:
        params[low], params[high] = sorted((params[low], params[high]))
    return params


def test_random_programs_round_trip_exactly():
    rng = random.Random(7)
    skill_types = [skill_type for skill_type in SKILL_TYPES.values() for _ in range(5)]
    skills = [Skill(skill_type.name, f"s{index}", _random_params(skill_type, rng),
                    Provenance(note=f'odd "text" \\ {index}\t\u2028\n', kb_facts=["a, b", "(x)"]))
              for index, skill_type in enumerate(skill_types)]
    program = Program("fuzz", 'line one\nline "two"', subprograms=[
        Subprogram("all", "urn:x-nrp:task", "http://example.org/a%20b", skills)])
    assert from_text(to_text(program)) == program
    assert Program.from_json(json.loads(json.dumps(program.to_json()))) == program
