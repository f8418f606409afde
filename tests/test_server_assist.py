"""The assistant over HTTP: a dialogue session resource under /v1 of a real `nrp serve`, its
answers worked on in a worker process, the session kept in SQLite across a restart."""

from __future__ import annotations

import time

import httpx
import pytest

from nrp.api.server import ServerProcess
from nrp.formats.program import Program


def wait_session(api, key: str, timeout: float = 240) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        view = api.get(f"/v1/assist/sessions/{key}").json()
        if view["state"] != "working":
            return view
        time.sleep(0.2)
    raise AssertionError(f"session {key} is still working: {view}")


def answer(api, key: str, text: str) -> dict:
    response = api.post(f"/v1/assist/sessions/{key}/answers", json={"text": text, "wait": 60})
    assert response.status_code in (200, 202), response.text
    return wait_session(api, key) if response.status_code == 202 else response.json()


def test_a_dialogue_session_over_http_survives_a_restart(tmp_path):
    with ServerProcess(tmp_path, workers=1) as server, httpx.Client(base_url=server.url, timeout=120) as api:
        created = api.post("/v1/assist/sessions", json={"seed": 0, "defects": 1})
        assert created.status_code == 201, created.text
        session = created.json()
        key = session["id"]
        assert session["state"] == "asking" and session["question"]["slot"] == "type"
        assert {o["label"] for o in session["question"]["options"]} == {"sanding", "polishing"}
        view = answer(api, key, "Polish it, please.")
        assert view["state"] == "asking" and view["messages"] == ["Let's do polishing."]
        view = answer(api, key, "thirty percent")
        assert view["messages"] == ["I've set the overlap to 30 percent."]
        assert api.post(f"/v1/assist/sessions/{key}/answers", json={"text": 5}).status_code == 422
        assert api.get("/v1/assist/sessions/s-" + "0" * 32).status_code == 404
        assert api.get("/v1/assist/sessions/nope").status_code == 400
    with ServerProcess(tmp_path, workers=1) as server, httpx.Client(base_url=server.url, timeout=120) as api:
        view = api.get(f"/v1/assist/sessions/{key}").json()
        assert view["state"] == "asking" and view["question"]["slot"] == "workpiece"
        view = answer(api, key, "banana")
        assert view["understood"] is False and view["question"]["slot"] == "workpiece"
        assert view["messages"][0].startswith("Sorry, I did not understand 'banana'")
        for text in ("the test panel", "high gloss"):
            view = answer(api, key, text)
        assert view["state"] == "asking", view
        assert view["question"]["slot"].endswith("#DoneFlag") and len(view["runs"]) == 1 and view["runs"][0]["success"]
        assert view["program"] is not None
        stored = api.get(f"/v1/programs/{view['program']}").json()
        program = Program.from_json(stored["program"])
        assert program.scene == "blade" and program.subprograms[0].skills[2].type == "follow_path_force"
        view = answer(api, key, "no, that's it")
        assert view["state"] == "done" and view["question"] is None
        refused = api.post(f"/v1/assist/sessions/{key}/answers", json={"text": "yes"})
        assert refused.status_code == 409 and refused.json()["error"]["type"] == "session_over"
        listed = api.get("/v1/assist/sessions").json()["sessions"]
        assert [s["id"] for s in listed] == [key] and listed[0]["state"] == "done"
