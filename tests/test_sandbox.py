"""The query endpoint under attack: hostile goals against a real server (no token: the token
is optional) are refused or cut off with structured errors, and the server keeps answering."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from api.server import MAX_GOAL_LENGTH, ServerProcess

GOOD = {"goal": "subclass_of(shop:'ShelfMountingBar', nrp:'Hook')"}

#: (goal, extra request fields, expected HTTP status, expected Prolog stage, expected error type)
HOSTILE = [
    ("shell('touch /tmp/nrp-pwned')", {}, 403, "check", "permission_error"),
    ("system:shell(ls, _)", {}, 403, "check", "permission_error"),
    ("open('/etc/passwd', read, S), read(S, T)", {}, 403, "check", "permission_error"),
    ("consult('/tmp/evil.pl')", {}, 403, "check", "permission_error"),
    ("assertz(evil(1))", {}, 403, "check", "permission_error"),
    ("retract(query:projectable(_, _))", {}, 403, "check", "permission_error"),
    ("kb_project(holds(nrp:a, nrp:b, nrp:c))", {}, 403, "check", "permission_error"),
    ("kb_unload('ontology/shop')", {}, 403, "check", "permission_error"),
    ("halt", {}, 403, "check", "permission_error"),
    ("tcp_connect(localhost:80, S, [])", {}, 403, "check", "permission_error"),
    ("G = shell(ls), call(G)", {}, 403, "check", "instantiation_error"),
    ("atom_to_term('halt', G, _), G", {}, 403, "check", "instantiation_error"),
    ("setenv('LD_PRELOAD', '/tmp/x.so')", {}, 403, "check", "permission_error"),
    ("length(L, 30), foldl([_, A0, A]>>atom_concat(A0, A0, A), L, x, _)", {}, 403, "check", "permission_error"),
    ("repeat, fail", {}, 422, "run", "inference_limit_exceeded"),
    ("between(1, inf, N), atom_number(_, N), fail", {"time_limit": 1, "inference_limit": 200_000_000}, 422, "run",
     "time_limit_exceeded"),
    ("length(L, 1000000000)", {}, 422, "run", "resource_error"),
    ("numlist(1, 300000, L)", {}, 422, "run", "answer_too_large"),
    ("X = f(X)", {}, 400, "run", "type_error"),
    ("true. halt", {}, 400, "parse", "syntax_error"),
    ("foo(", {}, 400, "parse", "syntax_error"),
]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with ServerProcess(tmp_path_factory.mktemp("sandbox"), workers=1) as srv:
        yield srv


@pytest.fixture
def api(server):
    with httpx.Client(base_url=server.url, timeout=60) as client:   # no token configured: open
        yield client


def answers_normally(api) -> None:
    assert api.get("/v1/health").json()["status"] == "ok"
    response = api.post("/v1/query", json=GOOD)
    assert response.status_code == 200 and response.json()["answers"] == [{}]


@pytest.mark.parametrize("goal, extra, status, stage, kind", HOSTILE, ids=[h[0][:40] for h in HOSTILE])
def test_hostile_goal_is_refused_or_cut_off(api, goal, extra, status, stage, kind):
    response = api.post("/v1/query", json={"goal": goal, **extra})
    assert response.status_code == status, response.text
    error = response.json()["error"]
    assert (error["stage"], error["type"]) == (stage, kind), error
    assert error["message"] and error["place"] == "body.goal"
    answers_normally(api)


def test_nothing_was_asserted_or_run(api):
    assert not Path("/tmp/nrp-pwned").exists()
    response = api.post("/v1/query", json={"goal": "evil(X)"})
    assert response.json()["error"]["type"] == "existence_error"       # assertz(evil(1)) did not happen
    response = api.post("/v1/query", json={"goal": "kb_loaded('ontology/shop', N), N > 0"})
    assert response.status_code == 200 and len(response.json()["answers"]) == 1


def test_limits_of_the_request_itself(api):
    response = api.post("/v1/query", json={"goal": "X = " + "a" * MAX_GOAL_LENGTH})
    assert response.status_code == 422 and response.json()["error"]["place"] == "body.goal"
    response = api.post("/v1/query", json={"goal": "true", "time_limit": 3600})
    assert response.status_code == 422 and response.json()["error"]["place"] == "body.time_limit"
    response = api.post("/v1/query", content=b"{not json", headers={"content-type": "application/json"})
    assert response.status_code == 422 and response.json()["error"]["type"] == "invalid_request"
    answers_normally(api)


def test_read_only_kb_predicates_work_in_the_sandbox(api):
    response = api.post("/v1/query", json={"goal": "kb_call([instance_of(B, nrp:'Hook'), holds(B, nrp:hasFrameName, F)])",
                                           "max_answers": 1})
    assert response.status_code == 200, response.text
    (answer,) = response.json()["answers"]
    assert answer["B"].startswith("http://w3id.org/nrp/scene/") and isinstance(answer["F"], str)
    response = api.post("/v1/query", json={"goal": "aggregate_all(count, subclass_of(_, soma:'PhysicalTask'), N)"})
    assert response.json()["answers"][0]["N"] > 5
