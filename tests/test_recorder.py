"""The MuJoCo demonstration recorder (sim/): the physics does the task, the recorder
detects the force-dynamic states a person would name, and writes valid nrp-trace/1."""

from __future__ import annotations

import gzip
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from nrp.sim.demo import env as E
from nrp.sim.demo.record import SCENARIOS, main_record, record, save_trace
from nrp.sim.demo.recorder import MIN_GAP, MIN_RUN, debounce

ROOT = Path(__file__).resolve().parents[1]
DEMOS = ROOT / "examples" / "demos"
STANDARD_PREFIXES = {"soma", "dul", "nrp", "shop"}
ROLE_KEYS = {"contact": ("objects",), "support": ("supported", "supporter"),
             "grasp": ("object", "gripper"), "containment": ("contained", "container")}
DT = 1.0 / 30


# ------------------------------------------------------------------ recordings
@pytest.fixture(scope="module")
def hang():
    return record("hang", 3)


@pytest.fixture(scope="module")
def unhang():
    return record("unhang", 1)


@pytest.fixture(scope="module")
def place():
    return record("place", 2)


@pytest.fixture(scope="module")
def interrupted():
    return record("hang", 1, interrupt=True, variant="hangingdummy")


@pytest.fixture(scope="module")
def glitch():
    return record("hang", 0, glitch=True, variant="healingsalve")


ALL = ["hang", "unhang", "place", "interrupted", "glitch"]


@pytest.fixture(params=ALL)
def trace(request):
    return request.getfixturevalue(request.param)


# ------------------------------------------------------------------ helpers
def product(tr: dict) -> str:
    return next(o["id"] for o in tr["objects"] if "size" in o)


def states(tr: dict, type_: str, **roles) -> list[dict]:
    return [s for s in tr["states"] if s["type"] == type_
            and all(s.get(k) == v for k, v in roles.items())]


def end(s: dict, tr: dict) -> float:
    return math.inf if s["end"] is None else s["end"]


def validate(tr: dict) -> None:
    """The structural rules of spec/demonstration-trace.md, checked independently of the
    project's reader."""
    for key in ("format", "id", "agents", "objects", "states", "tf"):
        assert key in tr, key
    assert tr["format"] == "nrp-trace/1"
    assert re.fullmatch(r"[A-Za-z0-9_.-]{1,128}", tr["id"])
    ids = []
    frames = []
    types = []
    for a in tr["agents"]:
        ids.append(a["id"])
        types.append(a["type"])
        for p in a.get("parts", []):
            ids.append(p["id"])
            types.append(p["type"])
            frames.append(p.get("frame", p["id"]))
    assert tr["objects"]
    for o in tr["objects"]:
        ids.append(o["id"])
        types.append(o["type"])
        frames.append(o.get("frame", o["id"]))
        if "size" in o:
            assert len(o["size"]) == 3 and all(x > 0 for x in o["size"])
        for f in o.get("features", []):
            ids.append(f["id"])
            types.append(f["type"])
            assert len(f["pose"]) == 7
            assert abs(np.linalg.norm(f["pose"][3:]) - 1) < 1e-3
    for s in tr["states"]:
        ids.append(s["id"])
    for a in tr.get("actions", []):
        ids.append(a["id"])
    assert len(ids) == len(set(ids)), "duplicate ids"
    for t in types:
        prefix = t.split(":", 1)[0]
        assert prefix in STANDARD_PREFIXES or prefix in tr.get("prefixes", {}), t
    known = set(ids)
    part_ids = {p["id"] for a in tr["agents"] for p in a.get("parts", [])}
    obj_ids = {o["id"] for o in tr["objects"]}
    t_last = max(tr["tf"][f]["t"][-1] for f in tr["tf"])
    for s in tr["states"]:
        assert s["type"] in ROLE_KEYS, s
        for k in ROLE_KEYS[s["type"]]:
            assert k in s, (s, k)
        if s["type"] == "contact":
            assert len(s["objects"]) == 2 and s["objects"][0] != s["objects"][1]
            assert all(x in known for x in s["objects"])
        else:
            for k in ROLE_KEYS[s["type"]]:
                assert s[k] in known, (s, k)
        if s["type"] == "grasp":
            assert s["object"] in obj_ids and s["gripper"] in part_ids
        assert math.isfinite(s["start"]) and s["start"] >= 0
        if s["end"] is not None:
            assert math.isfinite(s["end"]) and s["start"] <= s["end"] <= t_last + 1e-9
    for f in frames:
        assert f in tr["tf"], f"frame {f} has no tf"
    for name, track in tr["tf"].items():
        t = np.array(track["t"], float)
        P = np.array(track["pose"], float)
        assert len(t) == len(P) >= 1
        assert np.all(np.isfinite(t)) and np.all(np.isfinite(P)) and np.all(t >= 0)
        assert np.all(np.diff(t) > 0), name
        assert P.shape[1] == 7
        assert np.all(np.abs(np.linalg.norm(P[:, 3:], axis=1) - 1) <= 1e-4), name
    for name, track in tr.get("wrench", {}).items():
        t = np.array(track["t"], float)
        W = np.array(track["wrench"], float)
        assert len(t) == len(W) and W.shape[1] == 6
        assert np.all(np.diff(t) > 0) and np.all(np.isfinite(W))
    json.dumps(tr, allow_nan=False)


# ------------------------------------------------------------------ every trace
def test_trace_is_valid_nrp_trace(trace):
    validate(trace)
    assert trace["actions"] == []
    assert trace["environment"] == "vr-supermarket"
    agent = trace["agents"][0]
    assert agent["id"] == "Avatar_0" and agent["type"] == "dul:Person"
    assert agent["parts"] == [{"id": "Avatar_0_RightHand", "type": "soma:Hand", "frame": "right_hand"}]


def test_tf_of_moving_frames_at_the_sample_rate(trace):
    pid = product(trace)
    for frame in ("right_hand", pid):
        t = np.array(trace["tf"][frame]["t"])
        assert t[0] == 0.0
        assert np.allclose(np.diff(t), DT, atol=2e-5)
        assert 8.0 < t[-1] < 20.0
    # static frames span the same time range
    t_end = trace["tf"][pid]["t"][-1]
    for o in trace["objects"]:
        tt = trace["tf"][o["frame"]]["t"]
        assert tt[0] == 0.0 and tt[-1] == t_end


def test_products_and_features(trace):
    pid = product(trace)
    o = next(o for o in trace["objects"] if o["id"] == pid)
    assert o["type"] in {"shop:HealingSalve", "shop:HangingDummy", "shop:BatteryPack"}
    feats = {f["type"]: f for f in o["features"]}
    assert feats["nrp:Hole"]["id"] == f"{pid}_hole"
    assert feats["nrp:GraspPoint"]["id"] == f"{pid}_grasp"
    # the hole is in the tab, at the top of the bounding box
    assert 0 < feats["nrp:Hole"]["pose"][2] < o["size"][2] / 2
    bars = [o for o in trace["objects"] if o["type"] == "shop:ShelfMountingBar"]
    assert [b["id"] for b in bars] == [f"ShelfMountingBar_{i}" for i in range(5)]
    for b in bars:
        assert b["features"][0]["type"] == "nrp:Tip" and b["features"][0]["id"] == f"{b['id']}_tip"
    heights = {trace["tf"][b["frame"]]["pose"][0][2] for b in bars}
    assert len(heights) == 5
    types = {o["type"] for o in trace["objects"]}
    assert {"shop:ShoppingBasket", "shop:Shelf", "shop:ShelfBoard", "shop:Table", "shop:Floor"} <= types


def test_hand_wrench_sees_the_held_product(trace):
    w = np.array(trace["wrench"]["right_hand"]["wrench"])
    t = np.array(trace["wrench"]["right_hand"]["t"])
    g = states(trace, "grasp")[0]
    mid = (g["start"] + end(g, trace)) / 2
    k = int(np.argmin(np.abs(t - mid)))
    assert w[k, 2] < -0.3            # the product's weight pulls the hand down


# ------------------------------------------------------------------ what a person would name
def test_hang_states(hang):
    pid = product(hang)
    basket = states(hang, "support", supported=pid, supporter="ShoppingBasket_0")
    assert len(basket) == 1 and basket[0]["start"] == 0.0
    cont = states(hang, "containment", contained=pid, container="ShoppingBasket_0")
    assert len(cont) == 1 and cont[0]["start"] == 0.0 and cont[0]["end"] is not None
    grasps = states(hang, "grasp", object=pid, gripper="Avatar_0_RightHand")
    assert len(grasps) == 1
    g = grasps[0]
    assert basket[0]["end"] <= g["start"] + 1e-9
    assert cont[0]["end"] < g["end"]                      # lifted out while held
    on_bar = [s for s in states(hang, "support", supported=pid)
              if s["supporter"].startswith("ShelfMountingBar_")]
    assert len(on_bar) == 1 and on_bar[0]["end"] is None
    assert on_bar[0]["start"] >= g["end"] - 1e-9
    bar = on_bar[0]["supporter"]
    assert any(set(s["objects"]) == {pid, bar} and s["end"] is None for s in states(hang, "contact"))
    # the only supports are the basket and then the bar
    assert {s["supporter"] for s in states(hang, "support", supported=pid)} == {"ShoppingBasket_0", bar}
    # the hand only touched the product
    for s in states(hang, "contact"):
        if "Avatar_0_RightHand" in s["objects"]:
            assert pid in s["objects"]
    # the product really hangs below the bar at the end, near the bar's axis
    P = hang["tf"][pid]["pose"][-1]
    B = hang["tf"][bar]["pose"][0]
    assert P[2] < B[2] and abs(P[0] - B[0]) < 0.01
    assert hang["task"] == "nrp:HangingTask"


def test_unhang_states(unhang):
    pid = product(unhang)
    sup = states(unhang, "support", supported=pid)
    assert sup[0]["supporter"].startswith("ShelfMountingBar_") and sup[0]["start"] == 0.0
    g = states(unhang, "grasp", object=pid)
    assert len(g) == 1 and sup[0]["end"] <= g[0]["start"] + 1e-9
    last = sup[-1]
    assert last["supporter"] == "ShoppingBasket_0" and last["end"] is None
    assert last["start"] >= g[0]["end"] - 1e-9
    cont = states(unhang, "containment", contained=pid)
    assert len(cont) == 1 and cont[0]["end"] is None and cont[0]["start"] < g[0]["end"]
    assert len(sup) == 2
    assert unhang["task"] == "nrp:UnhangingTask"


def test_place_states(place):
    pid = product(place)
    sup = states(place, "support", supported=pid)
    assert [s["supporter"] for s in sup] == ["Table_0", "ShelfBoard_0"]
    g = states(place, "grasp", object=pid)
    assert len(g) == 1
    assert sup[0]["start"] == 0.0 and sup[0]["end"] <= g[0]["start"] + 1e-9
    assert sup[1]["start"] >= g[0]["end"] - 1e-9 and sup[1]["end"] is None
    assert not states(place, "containment")
    assert place["task"] == "nrp:PickAndPlaceTask"


def test_interrupted_support_is_two_states(interrupted):
    pid = product(interrupted)
    basket = states(interrupted, "support", supported=pid, supporter="ShoppingBasket_0")
    assert len(basket) == 2
    a, b = basket
    assert a["start"] == 0.0 and a["end"] is not None
    assert b["start"] - a["end"] >= MIN_GAP * DT - 1e-6      # a real gap, not a flicker
    g = states(interrupted, "grasp", object=pid)
    assert len(g) == 1 and b["end"] <= g[0]["start"] + 1e-9
    # the hand touched the product during the gap (the bump) ...
    bump = [s for s in states(interrupted, "contact")
            if set(s["objects"]) == {pid, "Avatar_0_RightHand"} and s["start"] < b["start"]]
    assert bump
    # ... and the product moved, but stayed in the basket
    assert len(states(interrupted, "containment", contained=pid)) == 1
    t = np.array(interrupted["tf"][pid]["t"])
    P = np.array(interrupted["tf"][pid]["pose"])
    i, j = np.searchsorted(t, a["end"]), np.searchsorted(t, b["start"])
    assert np.linalg.norm(P[j, :3] - P[i - 1, :3]) > 0.01
    # and in the end it hangs, as in a clean demonstration
    assert states(interrupted, "support", supported=pid)[-1]["supporter"].startswith("ShelfMountingBar_")


def test_glitch_touches_the_floor_between_two_grasps(glitch):
    pid = product(glitch)
    g = states(glitch, "grasp", object=pid)
    assert len(g) == 2
    floor = [s for s in states(glitch, "contact") if set(s["objects"]) == {pid, "Floor_0"}]
    assert floor
    assert any(g[0]["end"] - 1e-9 <= s["start"] < g[1]["start"] for s in floor)
    sup_floor = states(glitch, "support", supported=pid, supporter="Floor_0")
    assert len(sup_floor) == 1
    assert g[0]["end"] <= sup_floor[0]["start"] and sup_floor[0]["end"] <= g[1]["start"] + 1e-9
    last = states(glitch, "support", supported=pid)[-1]
    assert last["supporter"].startswith("ShelfMountingBar_") and last["end"] is None


# ------------------------------------------------------------------ mechanics
def test_debounce_bridges_short_gaps_and_drops_short_runs():
    assert MIN_RUN == 2 and MIN_GAP == 2
    x = np.array([1, 1, 0, 1, 1, 0, 0, 1, 1, 0, 0, 1, 0, 0], bool)
    y = debounce(x)
    # one-sample gap bridged, two-sample gap kept, one-sample run dropped
    assert y.astype(int).tolist() == [1, 1, 1, 1, 1, 0, 0, 1, 1, 0, 0, 0, 0, 0]
    assert debounce(np.array([0, 1, 0, 1, 0], bool)).astype(int).tolist() == [0, 1, 1, 1, 0]


def test_quaternions_are_scalar_last(hang):
    # the hand starts upright: identity, which is [0, 0, 0, 1] with the scalar last
    q = hang["tf"]["right_hand"]["pose"][0][3:]
    assert np.allclose(q, [0, 0, 0, 1], atol=1e-3)
    # a product lying in the basket is turned -90 deg about x (plus a yaw)
    pid = product(hang)
    qp = np.array(hang["tf"][pid]["pose"][0][3:])
    assert abs(abs(qp[3]) - math.cos(math.pi / 4)) < 0.05 and abs(abs(qp[0]) - math.sin(math.pi / 4)) < 0.05


def test_recording_is_deterministic(hang):
    again = record("hang", 3)
    assert again["states"] == hang["states"]
    assert again["tf"] == hang["tf"]


def test_save_and_main_record(tmp_path, place):
    p = save_trace(place, tmp_path / "a.json")
    assert json.loads(p.read_text()) == place
    pz = save_trace(place, tmp_path / "a.json.gz")
    with gzip.open(pz, "rt") as f:
        assert json.load(f) == place
    tr = main_record("place", 2, tmp_path / "cli.json")
    assert json.loads((tmp_path / "cli.json").read_text())["id"] == tr["id"] == place["id"]


def test_unknown_scenario_is_an_error():
    with pytest.raises(ValueError, match="scenario"):
        record("juggle", 0)
    assert SCENARIOS == ("hang", "unhang", "place")


def test_environment_geometry():
    env = E.build_env("batterypack")
    pitches = [p for _, _, p in E.BAR_LAYOUT]
    assert len(set(pitches)) == 5 and all(0 <= p <= 10 for p in pitches)
    assert len({z for _, z, _ in E.BAR_LAYOUT}) == 5
    # the hole is wider and taller than the bar
    assert E.HOLE_W > 2 * E.BAR_RADIUS + 0.008 and E.HOLE_H > 2 * E.BAR_RADIUS + 0.006
    # no weld between hand and product: the only equality is the mocap weld
    assert env.model.neq == 1
    for v in E.VARIANTS.values():
        assert 0.04 <= v.box[0] <= 0.11 and 0.05 <= v.mass <= 0.25


# ------------------------------------------------------------------ the project's reader
def _known_classes() -> set[str]:
    rdflib = pytest.importorskip("rdflib")
    from rdflib.namespace import OWL, RDF
    g = rdflib.Graph()
    for ttl in sorted((ROOT / "kb" / "ontologies").glob("*.ttl")):
        g.parse(ttl, format="turtle")
    return {str(s) for s in g.subjects(RDF.type, OWL.Class)}


def _reader():
    try:
        from nrp.formats.trace_reader import load_trace, read_trace
    except ImportError:                                  # pragma: no cover
        pytest.skip("synth.trace is not available")
    return load_trace, read_trace


def test_traces_load_with_the_project_reader(trace):
    load_trace, _ = _reader()
    known = _known_classes()
    t = load_trace(json.loads(json.dumps(trace)), source=trace["id"], known_class=known.__contains__)
    assert t.id == trace["id"]
    assert len(t.states) == len(trace["states"])


def test_shipped_demos():
    files = sorted(DEMOS.glob("*.json"))
    if not files:
        pytest.skip("examples/demos/ not generated (scripts/make_demos.py)")
    special = sorted((DEMOS / "special").glob("*.json"))
    assert len(files) >= 30
    names = [f.name for f in files]
    for sc, n in (("hang", 12), ("unhang", 9), ("place", 9)):
        assert sum(x.startswith(sc + "_") for x in names) >= n
    for v in E.VARIANTS:
        assert sum(v in x for x in names) >= 9
    assert any(f.name.startswith("hang_interrupted_") for f in special)
    assert any(f.name.startswith("hang_glitch_") for f in special)
    _, read_trace = _reader()
    known = _known_classes()
    ids = set()
    for f in files + special:
        tr = json.loads(f.read_text())
        validate(tr)
        t = read_trace(f, known_class=known.__contains__)
        assert t.id not in ids
        ids.add(t.id)
        assert f.stat().st_size < 200_000
