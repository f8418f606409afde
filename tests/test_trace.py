"""Tests of the nrp-trace/1 reader (spec/demonstration-trace.md)."""

from __future__ import annotations

import copy
import gzip
import json
import math
import pickle
from pathlib import Path

import numpy as np
import pytest
from jsonschema.validators import validator_for

from nrp.formats.json_text import MAX_DEPTH
from nrp.formats.trace import SCHEMA, STANDARD_PREFIXES, Trace, TraceError
from nrp.formats.trace_reader import load_trace
from nrp.formats.trace_reader import parse_trace_json as parse_json
from nrp.formats.trace_reader import read_trace, read_traces

TRACES = Path(__file__).parent / "data" / "traces"
VALID = TRACES / "valid_hang.json"
ONTOLOGIES = Path(__file__).parents[1] / "kb" / "ontologies"
SHOP = STANDARD_PREFIXES["shop"]


@pytest.fixture
def data() -> dict:
    """A fresh copy of the valid trace, to mutate."""
    return json.loads(VALID.read_text())


def reject(data, known_class=None) -> TraceError:
    with pytest.raises(TraceError) as caught:
        load_trace(data, source="t.json", known_class=known_class)
    return caught.value


def reject_text(tmp_path: Path, text: str) -> TraceError:
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(TraceError) as caught:
        read_trace(path)
    return caught.value


# --------------------------------------------------------------------------- valid traces


def test_valid_trace_is_read_with_expanded_types_and_frames():
    trace = read_trace(VALID)
    assert isinstance(trace, Trace)
    assert trace.id == "hang_demo_001"
    assert trace.environment == "vr-supermarket"
    assert trace.recorded_at.year == 2024 and trace.recorded_at.utcoffset().total_seconds() == 0
    assert trace.task == "http://w3id.org/nrp/robot#HangingTask"
    assert trace.prefixes == {**STANDARD_PREFIXES, "ex": "http://example.org/vr#"}
    (agent,) = trace.agents
    assert agent.type_iri == STANDARD_PREFIXES["dul"] + "Person"
    assert agent.parts[0].type_iri == STANDARD_PREFIXES["soma"] + "Hand"
    assert [o.type_iri for o in trace.objects] == [SHOP + "HangingDummy", SHOP + "ShoppingBasket", SHOP + "ShelfMountingBar"]
    assert trace.objects[0].size == (0.06, 0.02, 0.10)
    assert trace.objects[2].size is None
    assert trace.objects[0].features[0].pose == (0.0, 0.0, 0.045, 0.0, 0.0, 0.0, 1.0)
    assert trace.frame_of("Avatar_0_RightHand") == "right_hand"
    assert trace.frame_of("ShoppingBasket_0") == "ShoppingBasket_0"  # default: the id
    assert trace.frame_of("ShelfMountingBar_0") == "shelf_bar"
    assert set(trace.tf) == {"right_hand", "HangingDummy_0", "ShoppingBasket_0", "shelf_bar"}
    assert trace.duration == 3.0


def test_states_roles_and_actions(data):
    trace = load_trace(data)
    by_id = {state.id: state for state in trace.states}
    assert by_id["st2"].roles == {"objects": ("Avatar_0_RightHand", "HangingDummy_0")}
    assert by_id["st3"].roles == {"object": "HangingDummy_0", "gripper": "Avatar_0_RightHand"}
    assert by_id["st0"].roles == {"contained": "HangingDummy_0", "container": "ShoppingBasket_0"}
    assert [a.type_iri for a in trace.actions] == [STANDARD_PREFIXES["soma"] + "PickingUp", STANDARD_PREFIXES["soma"] + "Transporting", None]
    assert trace.actions[2].objects == ("HangingDummy_0", "ShelfMountingBar_0")


def test_end_null_and_absent_mean_until_the_end(data):
    trace = load_trace(data)
    assert trace.states[5].end is None
    assert trace.actions[2].end is None  # "end" absent
    assert trace.duration == 3.0


def test_interrupted_and_resumed_support_is_kept_as_two_states(data):
    trace = load_trace(data)
    on_bar = [s for s in trace.states if s.roles.get("supporter") == "ShelfMountingBar_0"]
    assert [(s.id, s.start, s.end) for s in on_bar] == [("st4", 2.5, 2.6), ("st5", 2.7, None)]


def test_tf_and_wrench_arrays(data):
    trace = load_trace(data)
    track = trace.tf["HangingDummy_0"]
    assert track.t.dtype == np.float64 and track.t.shape == (4,)
    assert track.pose.dtype == np.float64 and track.pose.shape == (4, 7)
    np.testing.assert_allclose(np.linalg.norm(trace.tf["right_hand"].pose[:, 3:], axis=1), 1.0, atol=1e-15)
    assert trace.wrench["right_hand"].wrench.shape == (3, 6)
    with pytest.raises(ValueError):
        track.pose[0, 0] = 1.0  # read-only


def test_minimal_trace_without_optional_keys(data):
    for key in ("description", "recorded_at", "environment", "task", "prefixes", "actions", "wrench"):
        del data[key]
    data["states"] = []
    trace = load_trace(data)
    assert trace.task is None and trace.recorded_at is None and trace.actions == [] and trace.wrench == {}
    assert trace.prefixes == dict(STANDARD_PREFIXES)


def test_json_gz_is_read(tmp_path):
    path = tmp_path / "demo.json.gz"
    path.write_bytes(gzip.compress(VALID.read_bytes()))
    assert read_trace(path).id == "hang_demo_001"


def test_frame_of_unknown_id_raises_key_error():
    with pytest.raises(KeyError, match="'st1' is not an agent part or object"):
        read_trace(VALID).frame_of("st1")


def test_full_iris_are_accepted(data):
    data["objects"][0]["type"] = f"<{SHOP}HangingDummy>"
    data["objects"][1]["type"] = f"{SHOP}ShoppingBasket"
    data["agents"][0]["type"] = "ex:Avatar"  # declared prefix
    trace = load_trace(data)
    assert trace.objects[0].type_iri == SHOP + "HangingDummy"
    assert trace.objects[1].type_iri == SHOP + "ShoppingBasket"
    assert trace.agents[0].type_iri == "http://example.org/vr#Avatar"


def test_known_class_gets_every_full_type_iri_once(data):
    seen = []
    load_trace(data, known_class=lambda iri: seen.append(iri) or True)
    assert len(seen) == len(set(seen))
    assert set(seen) == {
        "http://w3id.org/nrp/robot#HangingTask",
        STANDARD_PREFIXES["dul"] + "Person",
        STANDARD_PREFIXES["soma"] + "Hand",
        SHOP + "HangingDummy", SHOP + "ShoppingBasket", SHOP + "ShelfMountingBar",
        "http://w3id.org/nrp/robot#Hole", "http://w3id.org/nrp/robot#Tip",
        STANDARD_PREFIXES["soma"] + "PickingUp", STANDARD_PREFIXES["soma"] + "Transporting",
    }


def test_valid_trace_uses_only_classes_of_the_knowledge_base():
    rdflib = pytest.importorskip("rdflib")
    graph = rdflib.Graph()
    for path in ONTOLOGIES.glob("*.ttl"):
        graph.parse(path)
    classes = {str(c) for c in graph.subjects(rdflib.RDF.type, rdflib.OWL.Class)}
    read_trace(VALID, known_class=classes.__contains__)


def test_published_schema_accepts_the_valid_trace_and_checks_samples(data):
    validator_for(SCHEMA).check_schema(SCHEMA)
    full = validator_for(SCHEMA)(SCHEMA)
    assert full.is_valid(data)
    data["tf"]["shelf_bar"]["pose"][1][6] = "1"
    assert not full.is_valid(data)


# --------------------------------------------------------------------------- file and JSON errors


def test_malformed_json_names_line_and_column(tmp_path):
    error = reject_text(tmp_path, '{\n  "format": "nrp-trace/1",\n  "id": "x"\n  "agents": []\n}')
    assert error.place == "line 4 column 3"
    assert error.message == "malformed JSON: Expecting ',' delimiter"
    assert str(error) == f"{tmp_path / 'bad.json'}: line 4 column 3: malformed JSON: Expecting ',' delimiter"


@pytest.mark.parametrize("constant", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_json_constants_are_malformed_json(tmp_path, constant):
    error = reject_text(tmp_path, '{"description": "NaN Infinity",\n "start": ' + constant + "}")
    assert error.place == "line 2 column 11"
    assert error.message == f"malformed JSON: non-finite number {constant} is not allowed"


def test_duplicate_json_key_is_rejected(tmp_path):
    text = VALID.read_text().replace('"start": 2.7, "end": null', '"start": 2.7, "end": null, "end": 3.0')
    error = reject_text(tmp_path, text)
    assert (error.place, error.message) == ("states[5].end", "duplicate key 'end'")


def test_duplicate_tf_frame_is_rejected(tmp_path):
    text = VALID.read_text().replace('"shelf_bar": {"t"', '"right_hand": {"t"')
    error = reject_text(tmp_path, text)
    assert (error.place, error.message) == ("tf.right_hand", "duplicate key 'right_hand'")


def test_json_nested_too_deep_names_the_place():
    for text in ("[" * 100_000 + "]" * 100_000, '{"a": ' * 100_000 + "1" + "}" * 100_000,
                 '{"format": "nrp-trace/1",\n "id": ' + "[" * (MAX_DEPTH + 5) + "]" * (MAX_DEPTH + 5) + "}"):
        with pytest.raises(TraceError) as caught:
            parse_json(text, "deep.json")
        assert caught.value.message == f"JSON arrays and objects nested deeper than {MAX_DEPTH} levels"
    assert caught.value.place == f"line 2 column {8 + MAX_DEPTH - 1}"  # the bracket that opens level 101


def test_json_at_the_depth_limit_is_parsed_and_brackets_in_strings_do_not_count():
    assert parse_json("[" * MAX_DEPTH + "]" * MAX_DEPTH, "ok.json") is not None
    assert parse_json('{"a": "' + "[{" * 10_000 + '"}', "ok.json") == {"a": "[{" * 10_000}


def test_integer_beyond_pythons_digit_limit_names_the_place():
    text = '{"format": "nrp-trace/1",\n "start": 1.5, "end": ' + "9" * 5000 + "}"
    with pytest.raises(TraceError) as caught:
        parse_json(text, "big.json")
    assert (caught.value.place, caught.value.message) == ("line 2 column 23",
                                                         "number out of range: an integer of 5000 digits")
    # the same digits as a float, or inside a string, are no integer: no error while parsing
    assert parse_json('[' + "9" * 5000 + ".5]", "f.json")[0] == math.inf
    assert parse_json('["' + "9" * 5000 + '"]', "s.json") == ["9" * 5000]


def test_integer_beyond_the_float_range_is_a_non_finite_number(data):
    data["tf"]["shelf_bar"]["t"][1] = 10**400
    error = reject(data)
    assert (error.place, error.message) == ("tf.shelf_bar.t[1]", "non-finite number 1" + "0" * 36 + "...")


@pytest.mark.parametrize("code", [*range(0x20)])
def test_raw_control_character_in_a_json_string_names_the_place(tmp_path, code):
    error = reject_text(tmp_path, '{"format": "nrp-trace/1",\n "id": "ab' + chr(code) + '"}')
    assert error.place == "line 2 column 11"
    assert error.message == f"malformed JSON: control character U+{code:04X} in a string (JSON needs it escaped: \\u{code:04x})"


def test_escaped_control_characters_in_names_and_frames_are_kept(data):
    """The spec says nothing about control characters in names or frames: they are accepted."""
    frame = "right\x00\r\n\t\x1f\x7f_hand"
    data["tf"][frame] = data["tf"].pop("right_hand")
    data["agents"][0]["parts"][0]["frame"] = frame
    data["description"] = "\x00\x01 all\r\nkinds"
    trace = load_trace(parse_json(json.dumps(data), "ok.json"))
    assert trace.agents[0].parts[0].frame == frame and frame in trace.tf
    assert trace.description == "\x00\x01 all\r\nkinds"


@pytest.mark.parametrize(("edit", "place", "what"), [
    (lambda d: d.__setitem__("description", "ok \ud800"), "description", "string"),
    (lambda d: d["objects"][1].__setitem__("frame", "\udfff"), "objects[1].frame", "string"),
    (lambda d: d["tf"].__setitem__("x\ud83d", d["tf"]["shelf_bar"]), 'tf["x\\ud83d"]', "key"),
    (lambda d: d["states"][1].__setitem__("id", "st\udc00"), "states[1].id", "string"),
])
def test_lone_surrogate_names_the_place(data, edit, place, what):
    edit(data)
    for parsed in (data, parse_json(json.dumps(data), "t.json")):  # as data and as JSON text
        error = reject(parsed)
        assert error.place == place
        assert error.message.startswith(f"not valid Unicode: the {what} holds a lone surrogate U+")


def test_surrogate_pair_escapes_are_one_character(data):
    data["states"][1]["id"] = "st \U0001F9FA"
    text = json.dumps(data)  # ASCII: the basket is written as the pair \\ud83e\\uddfa
    assert "\\ud83e\\uddfa" in text
    assert load_trace(parse_json(text, "t.json")).states[1].id == "st \U0001F9FA"


def test_duplicate_key_among_many_is_found_in_linear_time():
    """10^5 keys, the repeat last: a quadratic search would take minutes here."""
    keys = [f'"k{i}": {i}' for i in range(100_000)]
    with pytest.raises(TraceError) as caught:
        parse_json('{"format": "nrp-trace/1", "tf": {' + ", ".join(keys) + ', "k99999": 0}}', "dup.json")
    assert (caught.value.place, caught.value.message) == ("tf.k99999", "duplicate key 'k99999'")


def test_many_unknown_keys_and_many_errors_name_the_first(data):
    """2 x 10^5 unknown keys; 5 x 10^4 bad prefixes (one schema error each, ordered in linear time)."""
    many = dict(data, **{f"x{i}": i for i in range(200_000)})
    error = reject(parse_json(json.dumps(many), "t.json"))
    assert (error.place, error.message) == ("x0", "unknown key 'x0'")
    data["prefixes"] = {f"p{i}": "no IRI" for i in range(50_000)}
    error = reject(parse_json(json.dumps(data), "t.json"))
    assert error.place == "prefixes.p0" and error.message.startswith("invalid prefix IRI 'no IRI'")


def test_invalid_utf8_is_rejected(tmp_path):
    path = tmp_path / "bad.json"
    path.write_bytes(b'{"description": "caf\xe9"}')
    with pytest.raises(TraceError) as caught:
        read_trace(path)
    assert (caught.value.place, caught.value.message) == ("byte 20", "not valid UTF-8")


def test_missing_file_and_wrong_suffix_are_trace_errors(tmp_path):
    with pytest.raises(TraceError, match="cannot read: No such file or directory"):
        read_trace(tmp_path / "absent.json")
    (tmp_path / "demo.txt").write_text("{}")
    with pytest.raises(TraceError, match=r"expected a \.json or \.json\.gz file"):
        read_trace(tmp_path / "demo.txt")


def test_corrupt_gzip_is_a_trace_error(tmp_path):
    path = tmp_path / "demo.json.gz"
    path.write_bytes(b"not gzip at all")
    with pytest.raises(TraceError, match="cannot read"):
        read_trace(path)


def test_trace_error_str_attributes_and_pickling():
    error = TraceError("states[3].supporter", "unknown id 'Basket_9'", "demo.json")
    assert str(error) == "demo.json: states[3].supporter: unknown id 'Basket_9'"
    assert str(TraceError("", "cannot read: gone", "demo.json")) == "demo.json: cannot read: gone"
    assert str(pickle.loads(pickle.dumps(error))) == str(error)


# --------------------------------------------------------------------------- schema errors


@pytest.mark.parametrize(
    ("path", "place", "key"),
    [
        ((), "", "format"),
        ((), "", "id"),
        ((), "", "agents"),
        ((), "", "objects"),
        ((), "", "states"),
        ((), "", "tf"),
        (("agents", 0), "agents[0]", "type"),
        (("objects", 1), "objects[1]", "id"),
        (("objects", 0, "features", 0), "objects[0].features[0]", "pose"),
        (("states", 2), "states[2]", "start"),
        (("actions", 0), "actions[0]", "agent"),
        (("actions", 0), "actions[0]", "objects"),
        (("tf", "shelf_bar"), "tf.shelf_bar", "pose"),
        (("wrench", "right_hand"), "wrench.right_hand", "t"),
    ],
)
def test_missing_required_key(data, path, place, key):
    node = data
    for step in path:
        node = node[step]
    del node[key]
    error = reject(data)
    assert (error.place, error.message) == (place, f"missing required key {key!r}")


def test_unknown_format_is_reported_first(data):
    data["format"] = "nrp-trace/2"
    del data["agents"]  # a later version may have changed the rest, so format comes first
    error = reject(data)
    assert (error.place, error.message) == ("format", "unknown format 'nrp-trace/2' (expected 'nrp-trace/1')")


def test_unknown_key_is_rejected(data):
    data["objects"][2]["frmae"] = "bar"
    error = reject(data)
    assert (error.place, error.message) == ("objects[2].frmae", "unknown key 'frmae'")


def test_schema_errors_are_reported_in_document_order(data):
    data["tf"]["shelf_bar"]["t"] = "soon"
    data["states"][4]["start"] = "late"
    data["agents"][0]["parts"][0]["frame"] = 3
    error = reject(data)
    assert (error.place, error.message) == ("agents[0].parts[0].frame", "expected a string, got 3")


def test_schema_errors_follow_the_document_not_the_schema(data):
    data = {"tf": data.pop("tf"), **data}  # tf first in the document, last in the schema
    data["tf"]["shelf_bar"]["t"] = "soon"
    data["agents"][0]["parts"][0]["frame"] = 3
    error = reject(data)
    assert (error.place, error.message) == ("tf.shelf_bar.t", "expected an array, got 'soon'")


def test_top_level_must_be_an_object():
    error = reject([1, 2])
    assert (error.place, error.message) == ("", "expected an object, got [1, 2]")
    assert str(error) == "t.json: expected an object, got [1, 2]"


@pytest.mark.parametrize("bad_id", ["", "has space", "x" * 129, "ends_in_newline\n", "ümlaut"])
def test_bad_trace_id_pattern(data, bad_id):
    data["id"] = bad_id
    error = reject(data)
    assert error.place == "id"
    shown = repr(bad_id) if len(bad_id) < 38 else repr(bad_id)[:37] + "..."
    assert error.message == f"invalid id {shown}: expected 1 to 128 of A-Z a-z 0-9 _ . -"


# The spec constrains only the trace id; every other id is any string.
SPEC_ALLOWED_IDS = ["SM_HealingSalve (7)", "", "has space", "x" * 1000, "ends_in_newline\n", "ümlaut",
                    "nul\x00 cr\r tab\t", "'\"\\<>#%", "\U0001F9EA", "\u2028"]


@pytest.mark.parametrize("other_id", SPEC_ALLOWED_IDS, ids=lambda t: repr(t)[:20])
def test_other_ids_may_be_any_string(data, other_id):
    data["states"][1]["id"] = other_id
    old = data["objects"][1]["id"]
    data["objects"][1]["id"] = other_id + "+"  # the basket, renamed in every reference
    for state in data["states"]:
        for key, value in state.items():
            if value == old:
                state[key] = other_id + "+"
            elif isinstance(value, list):
                state[key] = [other_id + "+" if v == old else v for v in value]
    data["objects"][1]["frame"] = old
    trace = load_trace(data)
    assert trace.states[1].id == other_id
    assert trace.objects[1].id == other_id + "+"
    assert trace.states[1].roles["supporter"] == other_id + "+"


def test_id_of_128_characters_is_accepted(data):
    data["id"] = "x" * 128
    assert load_trace(data).id == "x" * 128


def test_unknown_reference_with_a_space(data):
    data["states"][1]["supporter"] = "Basket 0"
    error = reject(data)
    assert (error.place, error.message) == ("states[1].supporter", "unknown id 'Basket 0'")


def test_unknown_state_type(data):
    data["states"][1]["type"] = "touch"
    error = reject(data)
    assert error.place == "states[1].type"
    assert error.message == "unknown state type 'touch' (expected one of contact, support, grasp, containment)"


@pytest.mark.parametrize(
    ("index", "kind", "key"),
    [(2, "contact", "objects"), (1, "support", "supporter"), (3, "grasp", "gripper"), (0, "containment", "contained")],
)
def test_missing_role_key(data, index, kind, key):
    del data["states"][index][key]
    error = reject(data)
    assert (error.place, error.message) == (f"states[{index}]", f"missing required key {key!r} for a {kind} state")


def test_role_key_of_another_state_type(data):
    data["states"][1]["gripper"] = "Avatar_0_RightHand"
    error = reject(data)
    assert (error.place, error.message) == ("states[1].gripper", "'gripper' is a role key of another state type")


def test_contact_needs_two_distinct_ids(data):
    data["states"][2]["objects"] = ["HangingDummy_0"]
    assert reject(data).message == "expected at least 2 entries, got 1"
    data["states"][2]["objects"] = ["HangingDummy_0", "HangingDummy_0"]
    error = reject(data)
    assert (error.place, error.message) == ("states[2].objects", 'entries must be distinct, got ["HangingDummy_0", "HangingDummy_0"]')


@pytest.mark.parametrize(
    ("where", "place"),
    [(("states", 1, "start"), "states[1].start"), (("actions", 0, "end"), "actions[0].end")],
)
def test_negative_time(data, where, place):
    data[where[0]][where[1]][where[2]] = -0.5
    error = reject(data)
    assert (error.place, error.message) == (place, "negative time -0.5")


def test_negative_tf_time(data):
    data["tf"]["shelf_bar"]["t"][0] = -1.0
    error = reject(data)
    assert (error.place, error.message) == ("tf.shelf_bar.t[0]", "negative time -1.0")


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan, 10**400])
def test_non_finite_time(data, value):
    data["states"][3]["start"] = value
    error = reject(data)
    assert error.place == "states[3].start"
    assert error.message.startswith("non-finite time ")


def test_overflowing_number_literal_is_non_finite(tmp_path):
    error = reject_text(tmp_path, VALID.read_text().replace('"start": 0.9', '"start": 1e999'))
    assert (error.place, error.message) == ("states[3].start", "non-finite time Infinity")


@pytest.mark.parametrize(
    ("mutate", "place"),
    [
        (lambda d: d["objects"][0]["size"].__setitem__(1, math.inf), "objects[0].size[1]"),
        (lambda d: d["objects"][0]["features"][0]["pose"].__setitem__(2, math.nan), "objects[0].features[0].pose[2]"),
        (lambda d: d["tf"]["right_hand"]["pose"][2].__setitem__(0, math.nan), "tf.right_hand.pose[2][0]"),
        (lambda d: d["tf"]["right_hand"]["t"].__setitem__(3, math.inf), "tf.right_hand.t[3]"),
        (lambda d: d["wrench"]["right_hand"]["wrench"][1].__setitem__(5, -math.inf), "wrench.right_hand.wrench[1][5]"),
        (lambda d: d["tf"]["shelf_bar"]["pose"][1].__setitem__(0, 10**400), "tf.shelf_bar.pose[1][0]"),
    ],
)
def test_non_finite_numbers(data, mutate, place):
    mutate(data)
    error = reject(data)
    assert error.place == place
    assert error.message.startswith("non-finite ")


@pytest.mark.parametrize(
    ("mutate", "place", "message"),
    [
        (lambda d: d["objects"][0]["size"].__setitem__(0, True), "objects[0].size[0]", "expected a number, got true"),
        (lambda d: d["states"][0].__setitem__("end", False), "states[0].end", "expected a number or null, got false"),
        (lambda d: d["tf"]["shelf_bar"]["pose"][1].__setitem__(6, True), "tf.shelf_bar.pose[1][6]", "expected a number, got true"),
        (lambda d: d["tf"]["shelf_bar"]["t"].__setitem__(0, False), "tf.shelf_bar.t[0]", "expected a number, got false"),
        (lambda d: d["tf"]["shelf_bar"]["pose"][0].__setitem__(0, "0.6"), "tf.shelf_bar.pose[0][0]", "expected a number, got '0.6'"),
        (lambda d: d["tf"]["shelf_bar"]["pose"][0].__setitem__(0, None), "tf.shelf_bar.pose[0][0]", "expected a number, got null"),
        (lambda d: d["tf"]["shelf_bar"]["pose"][1].pop(), "tf.shelf_bar.pose[1]", "expected 7 numbers, got [0.62, 0.45, 1.3, 0, 0, 0]"),
        (lambda d: d["wrench"]["right_hand"]["wrench"].__setitem__(2, 0.0), "wrench.right_hand.wrench[2]", "expected 6 numbers, got 0.0"),
    ],
)
def test_wrong_number_types_and_row_widths(data, mutate, place, message):
    mutate(data)
    error = reject(data)
    assert (error.place, error.message) == (place, message)


# --------------------------------------------------------------------------- semantic errors


@pytest.mark.parametrize(
    ("where", "value", "place", "first"),
    [
        (("agents", 0, "parts", 0), "Avatar_0", "agents[0].parts[0].id", "an agent"),
        (("objects", 0, "features", 0), "ShoppingBasket_0", "objects[1].id", "a feature"),
        (("states", 4), "st1", "states[4].id", "a state"),
        (("actions", 1), "st2", "actions[1].id", "a state"),
        (("actions", 2), "a1", "actions[2].id", "an action"),
    ],
)
def test_duplicate_id(data, where, value, place, first):
    node = data
    for step in where:
        node = node[step]
    node["id"] = value
    if value == "Avatar_0":
        data["agents"][0]["parts"][0]["frame"] = "right_hand"
    error = reject(data)
    assert (error.place, error.message) == (place, f"duplicate id {value!r} (already the id of {first})")


@pytest.mark.parametrize(
    ("where", "place"),
    [
        (("states", 1, "supporter"), "states[1].supporter"),
        (("states", 2, "objects", 1), "states[2].objects[1]"),
        (("actions", 0, "agent"), "actions[0].agent"),
        (("actions", 2, "objects", 1), "actions[2].objects[1]"),
    ],
)
def test_dangling_id(data, where, place):
    node = data
    for step in where[:-1]:
        node = node[step]
    node[where[-1]] = "Basket_9"
    error = reject(data)
    assert (error.place, error.message) == (place, "unknown id 'Basket_9'")
    assert str(error) == f"t.json: {place}: unknown id 'Basket_9'"


@pytest.mark.parametrize(
    ("where", "value", "message"),
    [
        (("states", 3, "gripper"), "HangingDummy_0", "'HangingDummy_0' is an object, expected an agent part"),
        (("states", 3, "object"), "Avatar_0_RightHand", "'Avatar_0_RightHand' is an agent part, expected an object"),
        (("states", 1, "supporter"), "st0", "'st0' is a state, expected an agent, agent part, object or feature"),
        (("actions", 0, "agent"), "Avatar_0_RightHand", "'Avatar_0_RightHand' is an agent part, expected an agent"),
        (("actions", 0, "objects", 0), "a2", "'a2' is an action, expected an object or feature"),
    ],
)
def test_reference_to_the_wrong_kind_of_thing(data, where, value, message):
    node = data
    for step in where[:-1]:
        node = node[step]
    node[where[-1]] = value
    assert reject(data).message == message


def test_feature_may_be_a_state_participant(data):
    data["states"][2]["objects"] = ["HangingDummy_0_hole", "ShelfMountingBar_0_tip"]
    assert load_trace(data).states[2].roles["objects"] == ("HangingDummy_0_hole", "ShelfMountingBar_0_tip")


@pytest.mark.parametrize(("key", "index"), [("states", 4), ("actions", 1)])
def test_start_after_end(data, key, index):
    data[key][index]["end"] = 1.0
    error = reject(data)
    start = data[key][index]["start"]
    assert (error.place, error.message) == (f"{key}[{index}].end", f"end 1.0 is before start {start}")


def test_start_equal_to_end_is_accepted(data):
    data["states"][4]["end"] = data["states"][4]["start"]
    load_trace(data)


@pytest.mark.parametrize(("t", "index", "message"), [
    ([0.0, 1.0, 1.0, 3.0], 2, "t is not strictly increasing: 1.0 after 1.0"),
    ([0.0, 2.0, 1.0, 3.0], 2, "t is not strictly increasing: 1.0 after 2.0"),
])
def test_non_increasing_t(data, t, index, message):
    data["tf"]["HangingDummy_0"]["t"] = t
    error = reject(data)
    assert (error.place, error.message) == (f"tf.HangingDummy_0.t[{index}]", message)


def test_non_increasing_wrench_t(data):
    data["wrench"]["right_hand"]["t"] = [0.0, 1.5, 1.5]
    assert reject(data).place == "wrench.right_hand.t[2]"


def test_t_and_pose_of_different_lengths(data):
    data["tf"]["HangingDummy_0"]["t"].append(4.0)
    error = reject(data)
    assert (error.place, error.message) == ("tf.HangingDummy_0", "t has 5 samples but pose has 4")


def test_t_and_wrench_of_different_lengths(data):
    data["wrench"]["right_hand"]["wrench"].pop()
    error = reject(data)
    assert (error.place, error.message) == ("wrench.right_hand", "t has 3 samples but wrench has 2")


def test_empty_track_is_rejected(data):
    data["tf"]["shelf_bar"] = {"t": [], "pose": []}
    error = reject(data)
    assert (error.place, error.message) == ("tf.shelf_bar.t", "expected at least 1 entries, got 0")


def test_quaternion_norm_off(data):
    data["tf"]["HangingDummy_0"]["pose"][2][3:] = [0, 0, 0, 1.2]
    error = reject(data)
    assert error.place == "tf.HangingDummy_0.pose[2]"
    assert error.message == "quaternion norm 1.2 is off 1 by more than 0.001"


def test_zero_quaternion_is_rejected(data):
    data["tf"]["HangingDummy_0"]["pose"][0][3:] = [0, 0, 0, 0]
    assert reject(data).message == "quaternion norm 0 is off 1 by more than 0.001"


def test_feature_quaternion_norm_off(data):
    data["objects"][2]["features"][0]["pose"][3:] = [0, 0, 0, 0.99]
    error = reject(data)
    assert (error.place, error.message) == ("objects[2].features[0].pose", "quaternion norm 0.99 is off 1 by more than 0.001")


def test_quaternion_within_tolerance_is_normalised(data):
    data["tf"]["HangingDummy_0"]["pose"][1][3:] = [0, 0, 0, 1.0009]
    data["objects"][0]["features"][0]["pose"][3:] = [0, 0.6, 0, 0.7995]
    trace = load_trace(data)
    assert trace.tf["HangingDummy_0"].pose[1, 6] == 1.0
    np.testing.assert_allclose(np.linalg.norm(trace.objects[0].features[0].pose[3:]), 1.0, rtol=0, atol=1e-15)
    assert trace.tf["HangingDummy_0"].pose[1, 2] == 0.88  # positions untouched


def test_undeclared_curie_prefix(data):
    data["objects"][0]["type"] = "foo:Bar"
    error = reject(data)
    assert (error.place, error.message) == ("objects[0].type", "undeclared prefix 'foo' in 'foo:Bar'")


def test_undeclared_prefix_of_the_task(data):
    data["task"] = "task:Hang"
    assert reject(data).place == "task"


def test_not_a_curie(data):
    data["actions"][1]["type"] = "Transporting"
    error = reject(data)
    assert error.place == "actions[1].type"
    assert error.message.startswith("'Transporting' is neither a CURIE (prefix:name) nor an IRI")


def test_standard_prefix_cannot_be_redefined(data):
    data["prefixes"]["soma"] = "http://example.org/soma#"
    error = reject(data)
    assert error.place == "prefixes.soma"
    assert error.message == f"standard prefix 'soma' cannot be redefined (it is <{STANDARD_PREFIXES['soma']}>)"
    data["prefixes"]["soma"] = STANDARD_PREFIXES["soma"]
    load_trace(data)


def test_bad_prefix_declaration(data):
    data["prefixes"]["ex"] = "example.org/vr#"
    error = reject(data)
    expected = "expected an absolute IRI (scheme:...) without spaces, control characters or any of <>\"{}|\\^`"
    assert (error.place, error.message) == ("prefixes.ex", f"invalid prefix IRI 'example.org/vr#': {expected}")


@pytest.mark.parametrize("iri", ["http://example.org/a b#", "http://example.org/a>#", "http://example.org/\x00#",
                                 "http://example.org/\r#", "http://example.org/\u2028#", "http://example.org/a#\n",
                                 'http://example.org/"#'])
def test_prefix_iri_must_be_an_iri(data, iri):
    data["prefixes"]["ex"] = iri
    error = reject(data)
    assert error.place == "prefixes.ex" and error.message.startswith("invalid prefix IRI")


@pytest.mark.parametrize("name", ["ex\n", "e x", "1ex", "ex:", ""])
def test_prefix_name_must_be_a_name(data, name):
    data["prefixes"][name] = "http://example.org/ex#"
    error = reject(data)
    assert error.place.startswith("prefixes") and error.message.startswith("invalid prefix name")


@pytest.mark.parametrize("curie", ["shop:Heal\x00ingSalve", "shop:Heal\x7fingSalve", "<http://x.org/a\x1fb>",
                                   "http://x.org/a\x85b"])
def test_type_iri_holds_no_control_character(data, curie):
    data["objects"][0]["type"] = curie
    error = reject(data)
    assert error.place == "objects[0].type" and "neither a CURIE" in error.message


def test_unknown_type_via_known_class(data):
    error = reject(data, known_class=lambda iri: iri != SHOP + "ShoppingBasket")
    assert (error.place, error.message) == ("objects[1].type", f"unknown type 'shop:ShoppingBasket' (<{SHOP}ShoppingBasket>)")


def test_unknown_task_via_known_class(data):
    error = reject(data, known_class=lambda iri: not iri.endswith("#HangingTask"))
    assert error.place == "task"


@pytest.mark.parametrize(
    ("frame", "place", "message"),
    [
        ("right_hand", "agents[0].parts[0].frame", "no tf entry for frame 'right_hand'"),
        ("ShoppingBasket_0", "objects[1].id", "no tf entry for frame 'ShoppingBasket_0' (the frame defaults to the id)"),
        ("shelf_bar", "objects[2].frame", "no tf entry for frame 'shelf_bar'"),
    ],
)
def test_missing_tf_for_a_frame(data, frame, place, message):
    del data["tf"][frame]
    error = reject(data)
    assert (error.place, error.message) == (place, message)


def test_invalid_recorded_at(data):
    data["recorded_at"] = "yesterday"
    error = reject(data)
    assert (error.place, error.message) == ("recorded_at", "invalid ISO 8601 timestamp 'yesterday'")


def test_odd_frame_names_are_quoted_in_places(data):
    data["objects"][2]["frame"] = "shelf bar.1"
    data["tf"]["shelf bar.1"] = data["tf"].pop("shelf_bar")
    data["tf"]["shelf bar.1"]["t"][1] = 0.0
    assert reject(data).place == 'tf["shelf bar.1"].t[1]'


def test_load_trace_does_not_modify_its_input(data):
    data["tf"]["HangingDummy_0"]["pose"][1][3:] = [0, 0, 0, 1.0009]
    before = copy.deepcopy(data)
    load_trace(data)
    assert data == before


# --------------------------------------------------------------------------- batches


def test_read_traces_continues_after_bad_files_and_flags_duplicate_ids(tmp_path):
    good = json.loads(VALID.read_text())
    other = copy.deepcopy(good)
    other["id"] = "hang_demo_002"
    bad = copy.deepcopy(good)
    bad["states"][1]["supporter"] = "Basket_9"
    paths = [tmp_path / name for name in ("a.json", "b.json", "c.json", "d.json", "e.json")]
    for path, content in zip(paths, [good, bad, good, other], strict=False):
        path.write_text(json.dumps(content))
    traces, errors = read_traces(paths)
    assert [t.id for t in traces] == ["hang_demo_001", "hang_demo_002"]
    assert [(e.source, e.place) for e in errors] == [(str(paths[1]), "states[1].supporter"), (str(paths[2]), "id"), (str(paths[4]), "")]
    assert errors[1].message == f"duplicate trace id 'hang_demo_001' (already read from {paths[0]})"


def test_read_traces_passes_known_class(tmp_path):
    traces, errors = read_traces([VALID], known_class=lambda iri: False)
    assert traces == [] and errors[0].place == "task"
