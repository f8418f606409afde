"""The HTTP service end to end: a real `nrp serve` (uvicorn) in a subprocess on loopback, with
its SQLite store in a temporary folder, a worker process, and an API token."""

from __future__ import annotations

import copy
import json
import time
from pathlib import Path

import httpx
import pytest

from nrp.api.server import ServerProcess
from nrp.formats.program import Program
from nrp.formats.program_text import from_text

ROOT = Path(__file__).resolve().parents[1]
DEMOS = ROOT / "examples" / "demos"
HANG = DEMOS / "hang_healingsalve_00.json"
GLITCH = DEMOS / "special" / "hang_glitch_healingsalve_00.json"
TOKEN = "test-token-7f3a"
MAX_BODY = 2 * 1024 * 1024


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with ServerProcess(tmp_path_factory.mktemp("server"), workers=1, token=TOKEN, max_body=MAX_BODY) as srv:
        yield srv


@pytest.fixture
def api(server):
    with httpx.Client(base_url=server.url, timeout=180, headers={"Authorization": f"Bearer {TOKEN}"}) as client:
        yield client


def post_trace(api, path: Path = HANG) -> dict:
    response = api.post("/v1/traces", content=path.read_bytes(), headers={"content-type": "application/json"})
    assert response.status_code in (200, 201), response.text
    return response.json()


def wait_job(api, job_id: str, states: set[str], timeout: float = 120) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = api.get(f"/v1/jobs/{job_id}").json()
        if job["state"] in states:
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not reach {states}: {job}")


def test_health_is_open_and_everything_else_needs_the_token(server):
    health = httpx.get(server.url + "/v1/health")
    assert health.status_code == 200 and health.json()["status"] == "ok"
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN}):
        refused = httpx.get(server.url + "/v1/scenes", headers=headers)
        assert refused.status_code == 401
        assert refused.json()["error"]["place"] == "header.authorization"
    ok = httpx.get(server.url + "/v1/scenes", headers={"Authorization": f"Bearer {TOKEN}"})
    assert ok.json() == {"scenes": [{"name": "lab"}, {"name": "supermarket"}]}
    assert httpx.get(server.url + "/docs").status_code == 200
    assert "/v1/query" in httpx.get(server.url + "/openapi.json").json()["paths"]


def test_the_token_is_checked_first_and_its_scheme_in_any_case(server):
    """RFC 7235: the scheme is case-insensitive; without the token nothing of the body is parsed."""
    for scheme in ("Bearer", "bearer", "BEARER"):
        ok = httpx.get(server.url + "/v1/scenes", headers={"Authorization": f"{scheme} {TOKEN}"})
        assert ok.status_code == 200, (scheme, ok.text)
    for path in ("/v1/query", "/v1/traces"):
        refused = httpx.post(server.url + path, content=b"{not json", headers={"content-type": "application/json"})
        assert refused.status_code == 401 and refused.headers["www-authenticate"].startswith("Bearer")
    refused = httpx.post(server.url + "/v1/query", json={"goal": "true"}, headers={"Authorization": f"Basic {TOKEN}"})
    assert refused.status_code == 401


def test_a_connection_that_is_slow_to_send_its_request_head_is_closed(tmp_path):
    """Slowloris: partial headers are cut off after --header-timeout, also on a kept-alive connection."""
    import socket

    with ServerProcess(tmp_path, workers=1, options=("--header-timeout", "1")) as srv:
        def closed_by_server(sock: socket.socket) -> bool:
            sock.settimeout(10)
            data = b""
            try:
                while chunk := sock.recv(65536):
                    data += chunk
            except TimeoutError:
                return False
            return True

        with socket.create_connection(("127.0.0.1", srv.port)) as sock:
            sock.sendall(b"GET /v1/health HTTP/1.1\r\nHost: x\r\n")          # never finished
            assert closed_by_server(sock)
        with socket.create_connection(("127.0.0.1", srv.port)) as sock:
            sock.sendall(b"GET /v1/health HTTP/1.1\r\nHost: x\r\n\r\n")   # one full request, kept alive
            sock.settimeout(10)
            assert b"200 OK" in sock.recv(65536)
            sock.sendall(b"GET /v1/health HTTP/1.1\r\nHo")                   # then a partial one
            assert closed_by_server(sock)
        assert httpx.get(srv.url + "/v1/health").status_code == 200


def test_submitted_traces_are_validated_and_stored_once(api):
    first = post_trace(api)
    again = api.post("/v1/traces", content=HANG.read_bytes(), headers={"content-type": "application/json"})
    assert again.status_code == 200 and again.json()["id"] == first["id"] and not again.json()["created"]
    assert first["trace_id"] == "hang_healingsalve_s0100" and first["states"] > 0

    data = json.loads(HANG.read_text())
    bad = copy.deepcopy(data)
    bad["states"][1]["supporter"] = "Basket_9"
    response = api.post("/v1/traces", json=bad)
    assert response.status_code == 422
    error = response.json()["error"]
    assert error["type"] == "invalid_trace" and error["place"] == "trace: states[1].supporter"
    assert "unknown id 'Basket_9'" in error["message"]

    response = api.post("/v1/traces", content=b'{"format": "nrp-trace/1",\n "id": }',
                        headers={"content-type": "application/json"})
    assert response.status_code == 422 and response.json()["error"]["place"] == "trace: line 2 column 8"
    ids = [t["id"] for t in api.get("/v1/traces").json()["traces"]]
    assert ids == [first["id"]]                      # nothing invalid was stored


def test_synthesize_fetch_and_query(api):
    trace = post_trace(api)
    made = api.post("/v1/programs", json={"trace": trace["id"], "scene": "lab"})
    assert made.status_code == 201, made.text
    body = made.json()
    assert body["cache"] == "miss" and body["programs"] == [body["id"]]
    program = Program.from_json(body["program"])
    assert program.scene == "lab" and [s.name for s in program.subprograms]
    assert from_text(body["text"]) == program
    assert body["report"]["trace_id"] == "hang_healingsalve_s0100" and body["report"]["grounded_candidates"] == 1

    fetched = api.get(f"/v1/programs/{body['id']}")
    assert fetched.status_code == 200 and fetched.json()["program"] == body["program"]
    assert api.get(f"/v1/programs/{body['id']}/text").text == body["text"]
    listed = api.get("/v1/programs", params={"trace": trace["id"], "scene": "lab"}).json()["programs"]
    assert [p["id"] for p in listed] == [body["id"]]

    cached = api.post("/v1/programs", json={"trace": trace["id"], "scene": "lab"})
    assert cached.status_code == 200 and cached.json()["cache"] == "hit" and cached.json()["id"] == body["id"]

    # the program's objects are individuals of the scene map that the server's KB answers about
    bar = next(f.split(" -> ")[1].split(" (")[0] for sub in program.subprograms for f in sub.provenance.kb_facts
               if " -> " in f and "Bar" in f)
    iri = f"http://w3id.org/nrp/scene/lab#{bar}"
    answer = api.post("/v1/query", json={"goal": f"X = '{iri}', instance_of(X, nrp:'Hook')"})
    assert answer.status_code == 200, answer.text
    assert answer.json()["answers"] == [{"X": iri}] and answer.json()["truncated"] is False
    hooks = api.post("/v1/query", json={"goal": "instance_of(X, nrp:'Hook')", "max_answers": 2}).json()
    assert len(hooks["answers"]) == 2 and hooks["truncated"] is True


def test_inline_trace_and_no_program(api):
    response = api.post("/v1/programs", json={"trace": json.loads(GLITCH.read_text()), "scene": "lab"})
    assert response.status_code == 422
    error = response.json()["error"]
    assert error["type"] == "no_program" and error["message"].startswith("no program:")
    assert error["report"]["trace_id"] and error["report"]["grounded_candidates"] == 0


def test_bad_ids_scenes_and_fields_are_named(api):
    trace = post_trace(api)
    cases = [
        (api.post("/v1/programs", json={"trace": "../../etc/passwd", "scene": "lab"}), 400, "body.trace"),
        (api.post("/v1/programs", json={"trace": "t-" + "0" * 32, "scene": "lab"}), 404, "body.trace"),
        (api.post("/v1/programs", json={"trace": trace["id"], "scene": "moon"}), 404, "body.scene"),
        (api.post("/v1/programs", json={"trace": trace["id"], "scene": "lab", "max_candidates": 0}), 422,
         "body.max_candidates"),
        (api.get("/v1/programs/p-1' OR '1'='1"), 400, "path.program_id"),
        (api.get("/v1/jobs/j-" + "f" * 32), 404, "path.job_id"),
        (api.post("/v1/optimizations", json={"program": "p-" + "1" * 32}), 404, "body.program"),
    ]
    for response, status, place in cases:
        assert response.status_code == status, response.text
        assert response.json()["error"]["place"] == place


def test_request_bodies_over_the_limit_are_refused(api):
    big = b'{"x": "' + b"a" * (MAX_BODY + 10) + b'"}'
    response = api.post("/v1/traces", content=big, headers={"content-type": "application/json"})
    assert response.status_code == 413 and response.json()["error"]["type"] == "body_too_large"

    def chunks():                                    # no Content-Length: counted while streaming
        for _ in range(40):
            yield b"a" * (100 * 1024)

    response = api.post("/v1/query", content=chunks(), headers={"content-type": "application/json"})
    assert response.status_code == 413
    assert api.get("/v1/health").status_code == 200


def test_jobs_report_progress_and_can_be_cancelled(api):
    trace = post_trace(api)
    long = {"trace": trace["id"], "scene": "supermarket", "all_programs": True}   # about a minute
    running = api.post("/v1/syntheses", json=long)
    assert running.status_code == 202 and running.json()["state"] in ("queued", "running")  # a worker may take it at once
    queued = api.post("/v1/syntheses", json=long).json()          # one worker: this one waits
    job = wait_job(api, running.json()["id"], {"running"})
    deadline = time.monotonic() + 30
    while job["progress"] < 0.6 and time.monotonic() < deadline:  # "abstraction and grounding" = 2/3
        job = api.get(f"/v1/jobs/{job['id']}").json()
    assert job["progress"] == pytest.approx(2 / 3) and job["message"] == "abstraction and grounding"

    cancelled = api.post(f"/v1/jobs/{queued['id']}/cancel")
    assert cancelled.status_code == 202 and cancelled.json()["state"] == "cancelled"
    assert api.post(f"/v1/jobs/{job['id']}/cancel").status_code == 202
    job = wait_job(api, job["id"], {"cancelled", "done", "failed"}, timeout=30)
    assert job["state"] == "cancelled" and job["finished"] is not None
    assert api.post(f"/v1/jobs/{job['id']}/cancel").status_code == 409

    # the killed worker was replaced: the next job runs to the end
    quick = api.post("/v1/syntheses", json={"trace": trace["id"], "scene": "lab"}).json()
    done = wait_job(api, quick["id"], {"done", "failed"})
    assert done["state"] == "done" and done["progress"] == 1.0, done
    assert len(done["result"]["programs"]) == 1
    assert api.get(f"/v1/programs/{done['result']['programs'][0]}").status_code == 200
    assert [j["id"] for j in api.get("/v1/jobs", params={"state": "cancelled"}).json()["jobs"]] == \
        [queued["id"], job["id"]]


def test_optimization_jobs_run_spi_on_a_stored_program(api):
    trace = post_trace(api)
    program = api.post("/v1/programs", json={"trace": trace["id"], "scene": "lab"}).json()
    bad = api.post("/v1/optimizations", json={"program": program["id"], "objective": "fail+speed"})
    assert bad.status_code == 422 and bad.json()["error"]["place"] == "body.objective"
    started = api.post("/v1/optimizations", json={"program": program["id"], "iterations": 2, "starts": 1})
    assert started.status_code == 202 and started.json()["kind"] == "optimize"
    job = wait_job(api, started.json()["id"], {"done", "failed"})
    if job["state"] == "done":                       # trained shadow skills are installed
        optimized = api.get(f"/v1/programs/{job['result']['program']}").json()
        assert optimized["source"] == "optimization" and optimized["parent"] == program["id"]
        assert job["result"]["spi"]["iterations"] == 2
        assert job["result"]["accepted"] and len(job["result"]["verification"]["seeds"]) == 10
    elif job["error"]["type"] == "refused":          # executed in the lab, it did worse than its input
        assert job["error"]["message"].startswith("refused:") and job["result"]["verification"] is not None
    else:                                            # without them SPI says what is missing
        assert job["error"]["type"] == "ValueError" and "shadow skill" in job["error"]["message"], job


def test_optimization_jobs_close_the_loop_in_the_program_scene(api):
    """POST /v1/optimizations with a scene: collect -> train -> SPI -> verify in the lab's physics,
    with progress naming the stage; the result is measured by re-execution, not by the model."""
    trace = post_trace(api)
    program = api.post("/v1/programs", json={"trace": trace["id"], "scene": "lab"}).json()
    bad = api.post("/v1/optimizations", json={"program": program["id"], "scene": "kitchen"})
    assert bad.status_code == 422 and bad.json()["error"]["place"] == "body.scene"
    wrong = api.post("/v1/optimizations", json={"program": program["id"], "scene": "supermarket"})
    assert wrong.status_code == 422 and "for scene 'lab'" in wrong.json()["error"]["message"]
    broken = dict(program["program"], subprograms="none")
    invalid = api.post("/v1/optimizations", json={"program": broken, "scene": "lab"})
    assert invalid.status_code == 422 and invalid.json()["error"]["place"].startswith("body.program"), invalid.text
    search = "insert_hole_onto_peg/search"
    started = api.post("/v1/optimizations", json={
        "program": program["id"], "scene": "lab", "executions": 4, "rounds": 0, "verify": 1, "epochs": 1,
        "iterations": 2, "starts": 1, "vary": [f"{search}.extents_x", f"{search}.vel"],
        "perturb": {"bar_tip": 0.004, "product": 0.002}})
    assert started.status_code == 202 and started.json()["kind"] == "close_loop", started.text
    seen, deadline = set(), time.monotonic() + 600
    while time.monotonic() < deadline:
        job = api.get(f"/v1/jobs/{started.json()['id']}").json()
        seen.add((job.get("message") or "").split(":")[0])
        if job["state"] in ("done", "failed"):
            break
        time.sleep(0.2)
    assert "collecting executions in lab" in seen, seen
    result = job["result"] if job["state"] == "done" else job["error"]
    if job["state"] == "done":                       # accepted: stored with its measured before/after
        checked = result["verification"]
        assert result["accepted"] and len(checked["seeds"]) == 1
        assert checked["after"]["task_success"] >= checked["before"]["task_success"]
        stored = api.get(f"/v1/programs/{result['program']}").json()
        assert stored["source"] == "optimization" and stored["parent"] == program["id"]
    else:                                            # refused, with the measured reason
        assert job["error"]["type"] == "refused" and job["error"]["message"].startswith("refused:"), job


def test_a_restart_keeps_programs_and_marks_running_jobs_interrupted(server, api):
    trace = post_trace(api)
    program = api.post("/v1/programs", json={"trace": trace["id"], "scene": "lab"}).json()
    killed = api.post("/v1/syntheses", json={"trace": trace["id"], "scene": "supermarket", "all_programs": True})
    wait_job(api, killed.json()["id"], {"running"})
    server.kill()                                    # no clean-up at all
    server.start()
    assert api.get(f"/v1/programs/{program['id']}").json()["program"] == program["program"]
    job = api.get(f"/v1/jobs/{killed.json()['id']}").json()
    assert job["state"] == "interrupted" and job["finished"] is not None

    stopped = api.post("/v1/syntheses", json={"trace": trace["id"], "scene": "supermarket", "all_programs": True})
    wait_job(api, stopped.json()["id"], {"running"})
    server.stop()                                    # SIGTERM: a clean shutdown
    server.start()
    job = api.get(f"/v1/jobs/{stopped.json()['id']}").json()
    assert job["state"] == "interrupted" and "shut down" in job["message"]
    again = api.post("/v1/programs", json={"trace": trace["id"], "scene": "lab"})
    assert again.json()["cache"] == "hit" and again.json()["id"] == program["id"]


def test_the_service_plans_motions_as_the_command_line_does(api):
    """One pipeline (nrp.api.pipeline) for CLI, server and batch: plan=dgpmp2 writes the planned
    joint paths into every move_to_point, as nrp synth --plan dgpmp2 does."""
    trace = post_trace(api, DEMOS / "hang_healingsalve_01.json")
    made = api.post("/v1/programs", json={"trace": trace["id"], "scene": "lab", "plan": "dgpmp2"})
    assert made.status_code == 201, made.text
    program = Program.from_json(made.json()["program"])
    moves = [skill for _, skill in program.skills() if skill.type == "move_to_point"]
    assert moves and all("path" in skill.params for skill in moves)
    refused = api.post("/v1/programs", json={"trace": trace["id"], "scene": "lab", "plan": "rrt"})
    assert refused.status_code == 422 and refused.json()["error"]["place"] == "body.plan"
