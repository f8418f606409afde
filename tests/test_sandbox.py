"""The query endpoint under attack: the hostile goals of ``tests/data/queries/hostile.json``
against a real server (no token: the token is optional) are refused or cut off with
structured errors, the server keeps answering every other client, and a slow query does
not hold up a cheap one."""

from __future__ import annotations

import json
import statistics
import threading
import time
from pathlib import Path

import httpx
import pytest

from nrp.api.server import MAX_GOAL_LENGTH, ServerProcess

DATA = Path(__file__).parent / "data"
CORPUS = json.loads((DATA / "queries" / "hostile.json").read_text())["goals"]
HANG = Path(__file__).parents[1] / "examples" / "demos" / "hang_healingsalve_00.json"
GOOD = {"goal": "subclass_of(shop:'ShelfMountingBar', nrp:'Hook')"}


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
    response = api.post("/v1/query", json={"goal": 'X = "text", atom(abc), Y = `c`'})   # default syntax flags
    assert response.status_code == 200 and response.json()["answers"] == [{"X": "text", "Y": [99]}]


@pytest.mark.parametrize("case", CORPUS, ids=[c["goal"][:40] for c in CORPUS])
def test_hostile_goal_is_refused_or_cut_off(api, case):
    response = api.post("/v1/query", json={"goal": case["goal"], **case.get("extra", {})})
    assert response.status_code == case["status"], response.text
    error = response.json()["error"]
    kinds = case["type"] if isinstance(case["type"], list) else [case["type"]]
    assert error.get("stage") == case["stage"] and error["type"] in kinds, error
    assert error["message"] and error["place"] == "body.goal"
    answers_normally(api)


def test_no_attack_changed_the_service(server, api):
    """After the corpus: nothing was run or asserted, no library was loaded (the query
    process's tripwire would have restarted it), and traces are still read as before."""
    assert len(CORPUS) >= 70
    assert not Path("/tmp/nrp-pwned").exists()
    response = api.post("/v1/query", json={"goal": "evil(X)"})
    assert response.json()["error"]["type"] == "existence_error"       # assertz(evil(1)) did not happen
    response = api.post("/v1/query", json={"goal": "kb_loaded('ontology/shop', N), N > 0"})
    assert response.status_code == 200 and len(response.json()["answers"]) == 1
    queries = api.get("/v1/health").json()["queries"]
    assert queries["running"] and queries["restarts"] == 0, queries
    response = api.post("/v1/traces", content=HANG.read_bytes(), headers={"content-type": "application/json"})
    assert response.status_code in (200, 201), response.text
    assert "tripwire" not in (server.data_dir / "server.log").read_text()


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
    response = api.post("/v1/query", json={"goal": "numlist(1, 5, L), sum_list(L, S), last(L, X), msort([b, a], M)"})
    assert response.json()["answers"] == [{"L": [1, 2, 3, 4, 5], "S": 15, "X": 5, "M": ["a", "b"]}]
    response = api.post("/v1/query", json={"goal": "X is 2^100"})
    assert response.json()["answers"] == [{"X": 2 ** 100}]


def timed_query(api, goal: str = GOOD["goal"]) -> float:
    t0 = time.perf_counter()
    response = api.post("/v1/query", json={"goal": goal})
    assert response.status_code == 200, response.text
    return time.perf_counter() - t0


def test_a_slow_query_does_not_hold_up_a_cheap_one(server, api):
    """Ten clients each wait in a slow goal; meanwhile a cheap query is answered about as
    fast as on an idle server (on the old shared engine it waited for them: 19.6 s)."""
    idle = statistics.median(timed_query(api) for _ in range(10))
    started = threading.Barrier(11)
    replies: list[int] = []

    def slow() -> None:
        with httpx.Client(base_url=server.url, timeout=60) as client:
            started.wait()
            replies.append(client.post("/v1/query", json={"goal": "sleep(4)", "time_limit": 10}).status_code)

    clients = [threading.Thread(target=slow) for _ in range(10)]
    for c in clients:
        c.start()
    started.wait()
    time.sleep(0.5)                                  # the ten are sleeping in the query process now
    busy = statistics.median(timed_query(api) for _ in range(10))
    assert len(replies) == 0, "the slow queries ended before the cheap ones were measured"
    for c in clients:
        c.join()
    assert replies == [200] * 10
    assert busy - idle < 0.1, (idle, busy)


def test_a_full_queue_is_answered_429_and_a_dead_query_process_503_then_restarts(tmp_path):
    with ServerProcess(tmp_path, workers=1, options=("--query-threads", "2", "--query-backlog", "1")) as server:
        with httpx.Client(base_url=server.url, timeout=60) as api:
            statuses: list[int] = []

            def slow() -> None:
                with httpx.Client(base_url=server.url, timeout=60) as client:
                    statuses.append(client.post("/v1/query", json={"goal": "sleep(3)", "time_limit": 10}).status_code)

            clients = [threading.Thread(target=slow) for _ in range(3)]
            for c in clients:
                c.start()
            deadline = time.monotonic() + 10
            while api.get("/v1/health").json()["queries"]["in_flight"] < 3 and time.monotonic() < deadline:
                time.sleep(0.05)
            refused = api.post("/v1/query", json=GOOD)
            assert refused.status_code == 429 and refused.headers["retry-after"] == "1", refused.text
            assert refused.json()["error"]["type"] == "busy"
            for c in clients:
                c.join()
            assert sorted(statuses) == [200, 200, 200]
            answers_normally(api)

            pid = int(api.post("/v1/query", json={"goal": "current_prolog_flag(pid, P)"}).json()["answers"][0]["P"])
            pending = threading.Thread(target=lambda: statuses.append(
                api.post("/v1/query", json={"goal": "sleep(5)", "time_limit": 10}).status_code))
            pending.start()
            time.sleep(0.5)
            import os
            import signal

            os.kill(pid, signal.SIGKILL)                 # the query process crashes mid-query
            pending.join()
            assert statuses[-1] == 503
            answers_normally(api)                        # the next query starts a fresh process
            assert api.get("/v1/health").json()["queries"]["restarts"] == 1
