"""Hostile input to a real `nrp serve` (uvicorn in a subprocess, SQLite in a temporary folder, one
worker): what the trace reader refuses is a 422 with the place named, never a 500, and what the
spec allows (control characters and injection attempts in names and frames) is stored and
synthesizes."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import httpx
import pytest

from nrp.api.server import ServerProcess
from nrp.formats.program import Program
from nrp.formats.program_text import from_text

ROOT = Path(__file__).resolve().parents[1]
HANG = ROOT / "examples" / "demos" / "hang_healingsalve_00.json"
CORPUS = {e["label"]: e["text"] for e in json.loads((ROOT / "tests/data/hostile_names.json").read_text())["allowed"]}
MAX_BODY = 4 * 1024 * 1024


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with ServerProcess(tmp_path_factory.mktemp("server"), workers=1, max_body=MAX_BODY) as srv:
        yield srv


@pytest.fixture(scope="module")
def api(server):
    with httpx.Client(base_url=server.url, timeout=300) as client:
        yield client


def post_trace(api, body: bytes) -> httpx.Response:
    return api.post("/v1/traces", content=body, headers={"content-type": "application/json"})


def refused(api, body: bytes) -> dict:
    """POST ``body`` as a trace; it must be a 422 naming the place. Returns the error."""
    response = post_trace(api, body)
    assert response.status_code == 422, response.text
    error = response.json()["error"]
    assert error["type"] == "invalid_trace" and error["place"].startswith("trace")
    return error


def with_frame(data: dict, old: str, new: str) -> dict:
    """``data`` with the tf frame ``old`` renamed ``new`` where it is defined and used."""
    data = copy.deepcopy(data)
    data["tf"][new] = data["tf"].pop(old)
    for thing in [p for a in data["agents"] for p in a.get("parts", [])] + data["objects"]:
        if thing.get("frame", thing["id"]) == old:
            thing["frame"] = new
    if old in data.get("wrench", {}):
        data["wrench"][new] = data["wrench"].pop(old)
    return data


def test_json_nested_100000_deep_is_a_422_with_the_place(api):
    for body in (b"[" * 100_000 + b"]" * 100_000, b'{"a": ' * 100_000 + b"1" + b"}" * 100_000):
        error = refused(api, body)
        assert error["place"].startswith("trace: line 1 column ")
        assert "nested deeper than 100 levels" in error["message"]


def test_integer_of_5000_digits_is_a_422_with_the_place(api):
    text = json.dumps(json.loads(HANG.read_text()), indent=1)
    start = text.index('"start": 0.0')  # the first state's start
    body = text[:start] + '"start": ' + "1" * 5000 + text[start + len('"start": 0.0'):]
    error = refused(api, body.encode())
    line, column = text.count("\n", 0, start) + 1, start - text.rfind("\n", 0, start) + len('"start": ')
    assert error["place"] == f"trace: line {line} column {column}"
    assert error["message"].endswith("number out of range: an integer of 5000 digits")


def test_raw_control_character_lone_surrogate_and_many_keys_are_422s_with_the_place(api):
    stored_before = api.get("/v1/traces").json()["traces"]
    data = json.loads(HANG.read_text())
    raw_nul = json.dumps(data).replace('"Avatar_0"', '"Ava\x00tar_0"', 1).encode()
    assert refused(api, raw_nul)["place"].startswith("trace: line 1 column ")
    surrogate = copy.deepcopy(data)
    surrogate["agents"][0]["parts"][0]["id"] = "hand \ud800"
    assert refused(api, json.dumps(surrogate).encode())["place"] == "trace: agents[0].parts[0].id"
    many = dict(data, **{f"x{i}": i for i in range(100_000)})
    error = refused(api, json.dumps(many).encode())
    assert (error["place"], error["message"]) == ("trace: x0", "trace: x0: unknown key 'x0'")
    keys = ", ".join(f'"k{i}": {i}' for i in range(100_000))
    error = refused(api, ('{"format": "nrp-trace/1", "tf": {' + keys + ', "k7": 0}}').encode())
    assert error["place"] == "trace: tf.k7"
    assert api.get("/v1/traces").json()["traces"] == stored_before  # nothing refused was stored


@pytest.mark.parametrize("frame", ["right\r_hand", "right_hand" + CORPUS["prolog-injection"],
                                   "right_hand" + CORPUS["ttl-injection"], CORPUS["all-c0"]])
def test_trace_with_control_characters_in_a_frame_is_accepted_and_synthesizes(api, frame):
    data = with_frame(json.loads(HANG.read_text()), "right_hand", frame)
    stored = post_trace(api, json.dumps(data).encode())
    assert stored.status_code in (200, 201), stored.text
    made = api.post("/v1/programs", json={"trace": stored.json()["id"], "scene": "lab"})
    assert made.status_code in (200, 201), made.text
    body = made.json()
    program = Program.from_json(body["program"])
    assert program.scene == "lab" and from_text(body["text"]) == program
    assert body["report"]["grounded_candidates"] == 1


def test_hostile_object_ids_are_accepted_and_synthesize(api):
    """The product and the hand renamed with quotes, an injection attempt and a NUL."""
    data = json.loads(HANG.read_text())
    hostile = {"HealingSalve_0": "SM_HealingSalve (7) " + CORPUS["nt-injection"],
               "Avatar_0_RightHand": "hand\x00'" + CORPUS["prolog-string"]}
    text = json.dumps(data)
    for old, new in hostile.items():
        text = text.replace(json.dumps(old), json.dumps(new))
    stored = post_trace(api, text.encode())
    assert stored.status_code == 201, stored.text
    made = api.post("/v1/programs", json={"trace": stored.json()["id"], "scene": "lab"})
    assert made.status_code == 201, made.text
    assignment = next(a for a in made.json()["report"]["attempts"] if a["ok"])["assignment"]
    assert set(hostile.values()) <= set(assignment)  # the report names the demonstrated objects unchanged


@pytest.mark.parametrize("path", ["/v1/programs", "/v1/syntheses", "/v1/query", "/v1/optimizations",
                                  "/v1/shadow-models", "/v1/runs"])
def test_request_bodies_are_read_as_strictly_as_traces(api, path):
    """Every JSON body, not only uploaded traces: deep nesting, over-long integers and repeated
    keys are 422 with the place, never a 400 without one or a silent last-key-wins."""
    deep = b'{"trace": ' + b"[" * 100_000 + b"]" * 100_000 + b', "scene": "lab"}'
    digits = b'{"goal": "true", "max_answers": ' + b"7" * 5000 + b"}"
    twice = b'{"goal": "true", "goal": "halt", "scene": "lab", "trace": "t-0", "program": "p-0"}'
    for body in (deep, digits, twice, b"{not json"):
        response = api.post(path, content=body, headers={"content-type": "application/json"})
        assert response.status_code == 422, (body[:40], response.text)
        error = response.json()["error"]
        assert error["type"] == "invalid_request" and error["place"].startswith("body"), error


def test_an_inline_trace_is_checked_like_an_uploaded_one(api):
    data = json.loads(HANG.read_text())
    data["objects"][0]["size"] = [0.1, float("nan"), 0.1]
    text = json.dumps({"trace": data, "scene": "lab"}).encode()      # Python writes NaN
    response = api.post("/v1/programs", content=text, headers={"content-type": "application/json"})
    assert response.status_code == 422 and response.json()["error"]["place"].startswith("body"), response.text
    data = json.loads(HANG.read_text())
    data["states"][0]["supporter"] = "Nowhere_1"
    response = api.post("/v1/programs", json={"trace": data, "scene": "lab"})
    assert response.status_code == 422, response.text
    assert response.json()["error"]["place"].startswith("trace: states[0]"), response.text
