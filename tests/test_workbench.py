"""The workbench (``nrp serve`` at ``/``): its JSON endpoints over HTTP, then the page itself in a
real headless Chromium (Debian's ``chromium``, driven by Playwright) through the five steps on a
bundled demonstration, against a real ``nrp serve`` on loopback with an API token. Screenshots go
to ``out/workbench/`` (or ``$NRP_WORKBENCH_SHOTS``)."""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import time
from pathlib import Path

import httpx
import pytest

from nrp.api.server import ServerProcess

ROOT = Path(__file__).resolve().parents[1]
DEMOS = ROOT / "examples" / "demos"
HANG = DEMOS / "hang_healingsalve_00.json"
TOKEN = "workbench-token-5c1e"
CHROMIUM = os.environ.get("NRP_CHROMIUM", "/usr/bin/chromium")
SHOTS = Path(os.environ.get("NRP_WORKBENCH_SHOTS") or ROOT / "out" / "workbench")
#: The first candidate task sequence of the hang demonstration (most specific first).
HANG_TASKS = ["soma:Grasping", "soma:PickingUp", "nrp:TakingOutOf", "nrp:MakingContact", "nrp:InsertHoleOntoPeg",
              "soma:Retracting"]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    env_before = {k: os.environ.get(k) for k in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    os.environ.setdefault("MUJOCO_GL", "osmesa")            # the workers render the run's frames
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    try:
        with ServerProcess(tmp_path_factory.mktemp("workbench"), workers=1, token=TOKEN) as srv:
            yield srv
    finally:
        for k, v in env_before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture
def api(server):
    with httpx.Client(base_url=server.url, timeout=300, headers={"Authorization": f"Bearer {TOKEN}"}) as client:
        yield client


def wait_job(api, job_id: str, timeout: float = 300) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = api.get(f"/v1/jobs/{job_id}").json()
        if job["state"] in ("done", "failed", "cancelled", "interrupted"):
            return job
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} did not finish: {job}")


def stored_hang(api) -> str:
    response = api.post("/v1/examples/hang_healingsalve_00")
    assert response.status_code in (200, 201), response.text
    return response.json()["id"]


# ------------------------------------------------------------------ the JSON endpoints
def test_page_assets_and_docs_are_open_and_local(server):
    page = httpx.get(server.url + "/")
    assert page.status_code == 200 and "nrp workbench" in page.text
    docs = httpx.get(server.url + "/docs")
    assert docs.status_code == 200
    sources = re.findall(r'(?:src|href)="([^"]+)"', page.text + docs.text)
    assert sources and all(s.startswith(("/", "#")) for s in sources), sources     # no CDN, nothing external
    for path in ("/static/vendor/swagger-ui/swagger-ui-bundle.js", "/static/vendor/plotly/plotly.min.js",
                 "/static/js/main.js", "/static/workbench.css"):
        assert httpx.get(server.url + path).status_code == 200, path
    assert httpx.get(server.url + "/redoc").status_code in (401, 404)   # redoc loads from a CDN: not served
    # data stays behind the token
    for path in ("/v1/examples", "/v1/traces/t-" + "0" * 32 + "/timeline"):
        refused = httpx.get(server.url + path)
        assert refused.status_code == 401 and refused.json()["error"]["place"] == "header.authorization"


def test_timeline_poses_and_abstraction_of_a_stored_trace(api):
    names = [e["name"] for e in api.get("/v1/examples").json()["examples"]]
    assert "hang_healingsalve_00" in names and "hang_glitch_healingsalve_00" in names
    assert api.post("/v1/examples/..%2F..%2Fetc%2Fpasswd").status_code == 404
    tid = stored_hang(api)
    document = json.loads(HANG.read_text())
    timeline = api.get(f"/v1/traces/{tid}/timeline").json()
    assert [s["id"] for s in timeline["states"]] == [s["id"] for s in document["states"]]
    grasp = next(s for s in timeline["states"] if s["type"] == "grasp")
    assert grasp["roles"] == {"object": "HealingSalve_0", "gripper": "Avatar_0_RightHand"}
    assert {"id": "HealingSalve_0", "type": "shop:HealingSalve"}.items() <= timeline["objects"][0].items()
    actions = timeline["actions"]
    assert actions[0]["start"] == 0.0 and actions[-1]["end"] == pytest.approx(timeline["duration"])
    assert all(a["end"] == pytest.approx(b["start"]) for a, b in zip(actions, actions[1:]))   # they tile the recording
    assert "st4" in actions[1]["initial"]                                # the grasp holds when Action_1 starts
    poses = api.get(f"/v1/traces/{tid}/poses", params={"max_samples": 50}).json()
    hand = next(t for t in poses["tracks"] if t["of"] == "Avatar_0_RightHand")
    assert hand["moved"] and len(hand["t"]) == 50 and hand["t"][0] == 0.0
    assert hand["x"][0] == pytest.approx(document["tf"]["right_hand"]["pose"][0][0], abs=1e-5)
    assert not next(t for t in poses["tracks"] if t["of"] == "Table_0")["moved"]

    result = api.get(f"/v1/traces/{tid}/abstraction", params={"max_candidates": 3}).json()
    assert [t["type"] for t in result["candidates"][0]] == HANG_TASKS and result["truncated"]
    grasping = result["candidates"][0][0]
    held = [p for p in grasping["proof"] if p["kind"] == "held"]
    assert held and held[0]["trace_states"] == ["st4"] and held[0]["scope"] == "terminal"
    assert result["descriptions"]["soma:Grasping"].startswith("Close the hand")

    glitch = api.post("/v1/traces", content=(DEMOS / "special" / "hang_glitch_healingsalve_00.json").read_bytes())
    failure = api.get(f"/v1/traces/{glitch.json()['id']}/abstraction").json()["failure"]
    assert failure["action"] == "Action_3" and not result["failure"]
    assert {r["task_type"] for r in failure["reasons"]} >= {"soma:Transporting", "soma:Placing"}
    assert api.get("/v1/traces/t-" + "0" * 32 + "/abstraction").status_code == 404


def test_program_text_validation_names_line_and_column_and_edits_are_stored(api):
    tid = stored_hang(api)
    program = api.post("/v1/programs", json={"trace": tid, "scene": "lab"}).json()
    shown = api.get(f"/v1/programs/{program['id']}").json()
    lines = shown["text"].split("\n")
    for part in shown["outline"]:          # the outline points at the statements of the text
        head = lines[part["head"] - 1].strip()
        name = part["path"].rsplit("/", 1)[-1]
        assert head.startswith({"program": "program ", "subprogram": f"subprogram {name}("}.get(part["kind"],
                                                                                                 f"{name} = ")), head
    approach = next(p for p in shown["outline"] if p["path"] == "grasping/approach")
    assert approach["provenance"]["note"] == "pre-grasp pose above the grasp point"

    row = next(i for i, line in enumerate(lines) if "vel=0.25 m/s" in line)
    bad = shown["text"].replace("vel=0.25 m/s", "vel=0.25 N", 1)
    answer = api.post("/v1/programs/validate", json={"text": bad, "base": program["id"]})
    error = answer.json()["error"]
    assert answer.status_code == 422 and error["type"] == "invalid_program"
    assert (error["line"], error["column"]) == (row + 1, lines[row].index("0.25") + 1)
    assert error["place"] == f"body.text: line {row + 1} column {error['column']}"
    assert error["where"] == "grasping/approach.vel" and "expected unit 'm/s'" in error["message"]

    edited = shown["text"].replace("vel=0.25 m/s", "vel=0.3 m/s", 1)
    ok = api.post("/v1/programs/validate", json={"text": edited, "base": program["id"]}).json()
    assert ok["valid"] and ok["diff"] == ["grasping/approach.vel: 0.25 m/s -> 0.3 m/s"]
    stored = api.post(f"/v1/programs/{program['id']}/edits", json={"text": edited})
    assert stored.status_code == 201
    new = api.get(f"/v1/programs/{stored.json()['id']}").json()
    assert new["source"] == "edit" and new["parent"] == program["id"] and new["scene"] == "lab"
    assert new["program"]["subprograms"][0]["skills"][1]["params"]["vel"]["value"] == 0.3
    assert api.post(f"/v1/programs/{program['id']}/edits", json={"text": "program p:\n  nonsense("}).status_code == 422


def test_a_run_job_films_the_program_and_reports_each_skill(api):
    tid = stored_hang(api)
    program = api.post("/v1/programs", json={"trace": tid, "scene": "lab"}).json()
    assert api.post("/v1/runs", json={"program": program["id"], "fps": 0}).status_code == 422
    started = api.post("/v1/runs", json={"program": program["id"], "fps": 1})
    assert started.status_code == 202 and started.json()["kind"] == "run"
    job = wait_job(api, started.json()["id"])
    assert job["state"] == "done", job
    result = job["result"]
    paths = [f"{sub['name']}/{skill['name']}" for sub in program["program"]["subprograms"] for skill in sub["skills"]]
    assert [s["path"] for s in result["skills"]] == paths and all(s["success"] for s in result["skills"])
    assert result["task_success"] is True and result["goal"]["object"] == "HealingSalve_0"
    trace = result["trace"]
    assert len(trace["t"]) == len(trace["fz"]) == len(trace["skill"]) > 100
    assert trace["t"] == sorted(trace["t"]) and trace["t"][-1] <= result["sim_time"]
    touch = paths.index("making_contact/touch")
    assert max(abs(f) for f, k in zip(trace["fz"], trace["skill"]) if k == touch) > 2.0   # the contact stop, in N
    frames = result["frames"]
    assert len(frames) == int(result["sim_time"]) + 1 or len(frames) == int(result["sim_time"]) + 2
    first = api.get(f"/v1/jobs/{job['id']}/frames/0")
    assert first.status_code == 200 and first.headers["content-type"] == "image/jpeg"
    assert first.content[:3] == b"\xff\xd8\xff"
    from PIL import Image
    import io
    assert Image.open(io.BytesIO(first.content)).size == (960, 360)         # workcell | close-up
    assert api.get(f"/v1/jobs/{job['id']}/frames/{len(frames)}").status_code == 404


def test_a_training_job_learns_a_shadow_skill_that_the_optimisation_uses(api):
    tid = stored_hang(api)
    program = api.post("/v1/programs", json={"trace": tid, "scene": "lab"}).json()
    bad = api.post("/v1/shadow-models", json={"program": program["id"], "skill": "peg/nowhere"})
    assert bad.status_code == 422 and bad.json()["error"]["place"] == "body.skill"
    started = api.post("/v1/shadow-models", json={"program": program["id"], "skill": "insert_hole_onto_peg/search",
                                                  "executions": 4, "held_out": 0.25, "epochs": 3, "hidden": 8,
                                                  "layers": 1, "seed": 5})
    assert started.status_code == 202 and started.json()["kind"] == "train"
    job = wait_job(api, started.json()["id"])
    assert job["state"] == "done", job
    r = job["result"]
    assert r["skill_type"] == "spiral_search_relative" and len(r["losses"]) == 3
    assert [e["perturb_seed"] for e in r["executions"]] == [5, 6, 7, 8]
    assert all(v.startswith("insert_hole_onto_peg/search.") for v in r["vary"])
    varied = [e["values"]["insert_hole_onto_peg/search.extents_x"] for e in r["executions"]]
    assert len(set(varied)) == 4                                           # drawn, not the program's value
    assert len(r["held_out"]) == 1 and sorted(r["train"] + r["held_out"]) == [e["index"] for e in r["executions"]
                                                                              if e["reached"]]
    assert r["metrics"]["position_rmse_mm"] >= 0 and 0 <= r["metrics"]["success_accuracy"] <= 1
    sample = r["samples"][0]
    assert sample["index"] in r["held_out"]
    assert sample["executed"]["t"] == sample["predicted"]["t"]
    assert len(sample["predicted"]["z"]) == len(sample["predicted"]["t"])
    assert abs(sample["executed"]["z"][0] - sample["predicted"]["z"][0]) < 0.05    # both start where the skill did (m)

    unknown = api.post("/v1/optimizations", json={"program": program["id"], "models": "j-" + "0" * 32})
    assert unknown.status_code == 404 and unknown.json()["error"]["place"] == "body.models"
    skills = [f"{sub['name']}/{skill['name']}" for sub in program["program"]["subprograms"] for skill in sub["skills"]]
    started = api.post("/v1/optimizations", json={
        "program": program["id"], "models": job["id"], "iterations": 5, "starts": 2,
        "freeze": [p for p in skills if p != "insert_hole_onto_peg/search"]})
    assert started.status_code == 202, started.text
    optimised = wait_job(api, started.json()["id"])
    # SPI ran on the trained model; its result was executed next to the input and is written
    # only if no worse (a 4-execution model may well be refused, with the measured reason)
    if optimised["state"] == "done":
        assert len(optimised["result"]["spi"]["history"]) >= 1
    else:
        assert optimised["error"]["type"] == "refused", optimised["error"]
        assert re.match(r"refused: .* on the same \d+ worlds|refused: .*unperturbed", optimised["error"]["message"])


# ------------------------------------------------------------------------- the page
def _browser():
    """Playwright's Chromium on Debian's chromium, or a skip saying what is missing."""
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no browser: {CHROMIUM} is not installed (scripts/install.sh installs Debian's chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("the playwright Python package is not installed (pip install -e '.[test]')")
    return sync_playwright


CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def test_the_workbench_page_walks_through_the_five_steps(server, api):
    sync_playwright = _browser()
    SHOTS.mkdir(parents=True, exist_ok=True)
    profile = tempfile.mkdtemp(prefix="nrp-chromium-")
    document = json.loads(HANG.read_text())
    problems: list[str] = []
    try:
        with sync_playwright() as p:
            context = p.chromium.launch_persistent_context(
                profile, executable_path=CHROMIUM, args=CHROMIUM_FLAGS, headless=True,
                viewport={"width": 1366, "height": 900})
            page = context.new_page()
            page.set_default_timeout(240_000)
            page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
            requests: list[str] = []
            page.on("request", lambda r: requests.append(r.url))

            # --- the token: the page asks for it, the keyboard gives it
            page.goto(server.url + "/")
            dialog = page.locator("#token-dialog")
            dialog.wait_for(state="visible")
            page.keyboard.type(TOKEN)
            page.keyboard.press("Enter")
            page.wait_for_load_state("load")

            # --- 1 demonstration: a bundled demo, the timeline shows the trace's states
            page.select_option("#example-select", "hang_healingsalve_00")
            page.click("#example-use")
            page.wait_for_selector("#timeline-plot .main-svg")
            labels = page.locator("#timeline-plot .ytick text").all_text_contents()
            for s in document["states"]:
                assert f"{s['id']} {s['type']}" in labels, (s["id"], labels)
            assert "Action_0" in labels
            objects = page.locator("#step-demo table.grid").nth(1).inner_text()
            assert "shop:HealingSalve" in objects and "50 × 20 × 104" in objects
            page.wait_for_selector("#poses-3d .main-svg")
            page.screenshot(path=str(SHOTS / "1-demonstration.png"), full_page=True)

            # --- 2 why these tasks: the candidates in order, with proofs
            page.click('#steps a[data-step="why"]')
            page.wait_for_selector("#candidate-list > li")
            first = page.locator("#candidate-list > li").first
            assert first.get_attribute("data-sequence") == ",".join(HANG_TASKS)
            proof = first.locator("table").first.inner_text()
            assert "grasped(HealingSalve_0, Avatar_0_RightHand)" in proof and "st4" in proof
            page.screenshot(path=str(SHOTS / "2-why-these-tasks.png"))

            # --- 3 grounding and program: report, provenance, validation of an edit
            page.click('#steps a[data-step="program"]')
            page.select_option("#scene-select", "lab")
            page.click("#synthesize")
            page.wait_for_selector("#program-text")
            report = page.locator("#grounding-view").inner_text()
            assert "ShelfMountingBar_2 → ShelfMountingBar_0" in report and "relaxed to soma:PrehensileEffector" in report
            text = page.input_value("#program-text")
            lines = text.split("\n")
            row = next(i for i, line in enumerate(lines) if "vel=0.25 m/s" in line)
            line_height = page.eval_on_selector("#program-text", "e => parseFloat(getComputedStyle(e).lineHeight)")
            page.hover("#program-text", position={"x": 120, "y": 8 + line_height * (row + 0.5)})
            panel = page.locator("#provenance-panel").inner_text()
            assert "grasping/approach" in panel and "pre-grasp pose above the grasp point" in panel
            assert page.locator("#tooltip").is_visible()
            page.screenshot(path=str(SHOTS / "3-program-provenance.png"))
            page.fill("#program-text", text.replace("vel=0.25 m/s", "vel=0.25 N", 1))
            page.click("#validate")
            error = page.locator("#validation .msg.error")
            error.wait_for()
            column = lines[row].index("0.25") + 1
            assert f"line {row + 1}, column {column}" in error.inner_text()
            assert "expected unit 'm/s'" in error.inner_text()
            page.get_by_role("button", name=f"Go to line {row + 1}, column {column}").click()
            caret = page.eval_on_selector("#program-text", "e => e.selectionStart")
            assert caret == sum(len(line) + 1 for line in lines[:row]) + column - 1
            page.screenshot(path=str(SHOTS / "3-program-invalid-edit.png"))
            page.fill("#program-text", text.replace("vel=0.25 m/s", "vel=0.3 m/s", 1))
            page.click("#save-edit")
            page.wait_for_selector("#validation .msg.ok >> text=Stored as program")
            edited = re.search(r"p-[0-9a-f]{32}", page.locator("#validation").inner_text()).group(0)
            assert api.get(f"/v1/programs/{edited}").json()["source"] == "edit"

            # --- 4 run: frames, the skill table, the traces
            page.click('#steps a[data-step="run"]')
            page.click("#run-start")
            page.wait_for_selector("#run-view table.grid")
            page.wait_for_function("document.querySelector('#run-frame') && document.querySelector('#run-frame').naturalWidth > 0")
            rows = page.locator("#run-view table.grid tbody tr").all_inner_texts()
            program = api.get(f"/v1/programs/{edited}").json()["program"]
            paths = [f"{sub['name']}/{skill['name']}" for sub in program["subprograms"] for skill in sub["skills"]]
            assert [r.split("\t")[1] for r in rows] == paths and all("\tok\t" in r for r in rows)
            assert "task achieved" in page.locator("#run-view .msg").first.inner_text()
            for plot_id in ("run-position", "run-force", "run-gripper"):
                titles = page.locator(f"#{plot_id} .g-xtitle, #{plot_id} .g-ytitle").all_text_contents()
                assert "time (s)" in titles and any("(" in t and ")" in t for t in titles if t != "time (s)"), titles
            page.focus("#frame-slider")
            page.keyboard.press("End")                        # the last frame, by keyboard
            page.wait_for_function("document.querySelector('#frame-time').textContent !== 't = 0.0 s'")
            page.screenshot(path=str(SHOTS / "4-run.png"), full_page=True)

            # --- 5 optimise: executions, SPI with progress, diff, before/after
            page.click('#steps a[data-step="optimise"]')
            page.click("#tab-dataset")
            page.fill("#dataset-count", "2")
            page.click("#dataset-start")
            page.wait_for_selector("#dataset-position .main-svg")
            assert page.locator("#dataset-view table.grid tbody tr").count() == 2
            page.check('input[name="spi-mode"][value="expert"]')      # every hyperparameter, editable
            page.click("#tab-training")
            for key, value in (("executions", "4"), ("held_out", "0.25"), ("epochs", "4"), ("hidden", "16"),
                               ("layers", "1")):
                page.fill(f"#train-{key}", value)
            page.click("#train-start")
            page.wait_for_selector("#training-loss .main-svg")
            titles = page.locator("#training-loss .g-xtitle, #training-loss .g-ytitle").all_text_contents()
            assert "epoch" in titles and any(t.startswith("loss") for t in titles), titles
            assert page.locator("#training-view table.grid tbody tr").count() == 4
            heads = page.locator("#training-view table.grid thead th").all_text_contents()
            assert "extents_x (m)" in heads and "vel (m/s)" in heads, heads
            page.screenshot(path=str(SHOTS / "5b-training.png"), full_page=True)
            page.click("#tab-evaluation")
            page.wait_for_selector("#eval-z .main-svg")
            assert "TCP position RMSE" in page.locator("#evaluation-view").inner_text()
            legend = page.locator("#eval-z .legendtext").all_text_contents()
            assert any(t.endswith("executed") for t in legend) and any(t.endswith("predicted") for t in legend), legend
            fits = ("(n => n.querySelector('.main-svg').getBoundingClientRect().width"
                    " <= n.getBoundingClientRect().width + 1)(document.querySelector('#eval-z'))")
            page.wait_for_function(fits, timeout=10_000)               # drawn while hidden, fitted when shown
            page.screenshot(path=str(SHOTS / "5c-evaluation.png"), full_page=True)
            page.click("#tab-optimisation")
            trained = page.input_value("#spi-models")
            assert trained.startswith("j-"), trained                   # SPI uses the skill just trained
            page.fill("#spi-iterations", "12")
            page.fill("#spi-starts", "2")
            page.focus("#spi-start")
            page.keyboard.press("Enter")
            page.wait_for_selector("#spi-history .main-svg")
            status = page.locator("#spi-status").inner_text()
            job = api.get("/v1/jobs", params={"limit": 1}).json()["jobs"][0]
            assert job["kind"] == "optimize" and job["params"]["models"] == trained
            changed = page.locator("#spi-view table.grid").nth(1).locator("tbody tr").all_inner_texts()
            assert changed and all(r.startswith("insert_hole_onto_peg/search.") for r in changed), changed
            stored = re.search(r"Optimised program (p-[0-9a-f]{32})", status)
            # verified by executing both in the scene: stored, or refused with the reason shown (never silently)
            assert stored or ("did worse than its input" in status and job["error"]["type"] == "refused"), status
            page.reload()                                     # the job and its result survive a reload
            page.wait_for_selector("#spi-history .main-svg")
            assert (stored.group(1) if stored else "did worse") in page.locator("#spi-status").inner_text()
            if stored:
                page.wait_for_timeout(500)
                page.focus("#reexecute")
                page.keyboard.press("Enter")
                page.wait_for_selector("#cmp-force .main-svg")
                compared = page.locator("#reexec-view").inner_text()
                left, right = (page.locator("#reexec-view table.grid").nth(i).bounding_box() for i in (0, 1))
                assert left["x"] + left["width"] <= right["x"], (left, right)     # before and after side by side
                assert "before" in compared and "after" in compared and "insert_hole_onto_peg/search" in compared
            page.screenshot(path=str(SHOTS / "5-optimise.png"), full_page=True)

            # --- an uploaded demonstration that no task sequence explains: the failing condition per task type
            page.click('#steps a[data-step="demo"]')
            page.set_input_files("#trace-file", str(DEMOS / "special" / "hang_glitch_healingsalve_00.json"))
            page.wait_for_selector("#demo-status .msg.ok >> text=hang_glitch")       # stored, not still checking
            page.click('#steps a[data-step="why"]')
            page.wait_for_selector("#abstraction-failure")
            failure = page.locator("#abstraction-failure").inner_text()
            assert "no task type fits action Action_3" in failure and "soma:Placing" in failure, failure
            page.screenshot(path=str(SHOTS / "2-why-no-interpretation.png"))
            external = [u for u in requests if not u.startswith(server.url) and not u.startswith(("data:", "blob:"))]
            assert not external, external
            context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    assert not problems, problems
