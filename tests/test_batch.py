"""`nrp batch` as a user runs it: a folder of traces, some malformed, converted by two worker
processes; then a resumed rerun that repeats nothing, and one that redoes only a changed file."""

from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from nrp.formats.program import Program

ROOT = Path(__file__).resolve().parents[1]
DEMOS = ROOT / "examples" / "demos"
VALID = ["hang_healingsalve_00", "hang_batterypack_01", "place_hangingdummy_00", "place_healingsalve_01",
         "unhang_healingsalve_00", "hang_hangingdummy_02"]


def nrp(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nrp.api.cli", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=600, env={**os.environ, "COLUMNS": "200"})


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    """8 traces (6 valid, 2 malformed) converted once into OUT."""
    folder, out = tmp_path_factory.mktemp("traces"), tmp_path_factory.mktemp("out")
    for name in VALID:
        shutil.copy(DEMOS / f"{name}.json", folder / f"{name}.json")
    data = json.loads((DEMOS / "hang_healingsalve_01.json").read_text())
    broken = copy.deepcopy(data)
    support = next(i for i, state in enumerate(broken["states"]) if "supporter" in state)
    broken["states"][support]["supporter"] = "Shelf_9"
    (folder / "bad_supporter.json").write_text(json.dumps(broken))
    (folder / "bad_truncated.json").write_text(json.dumps(data)[:5000])
    proc = nrp("batch", str(folder), "--scene", "lab", "-o", str(out), "--workers", "2")
    return folder, out, proc


def test_every_valid_trace_gets_a_program_folder(batch):
    folder, out, proc = batch
    assert proc.returncode == 1, proc.stderr          # some traces failed
    for name in VALID:
        result = json.loads((out / name / "result.json").read_text())
        assert result["status"] == "ok", result
        program = Program.load(out / name / "program.json")
        assert program.scene == "lab"
        assert (out / name / "program.txt").read_text().startswith("# nrp-program/1")
        assert (out / name / "report.txt").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]   # no half-written folders left


def test_malformed_traces_are_clear_error_entries(batch):
    folder, out, proc = batch
    errors = {e["trace"]: e for e in json.loads((out / "errors.json").read_text())}
    assert set(errors) == {"bad_supporter.json", "bad_truncated.json"}
    assert ".supporter: unknown id 'Shelf_9'" in errors["bad_supporter.json"]["error"]
    assert errors["bad_supporter.json"]["error"].startswith(str(folder / "bad_supporter.json") + ": states[")
    assert "malformed JSON" in errors["bad_truncated.json"]["error"]
    assert "line 1 column" in errors["bad_truncated.json"]["error"]
    assert all(e["status"] == "error" for e in errors.values())
    assert "unknown id 'Shelf_9'" in proc.stderr
    assert "8 traces: 6 programs, 2 without" in proc.stdout and "8 converted now, 0 already done" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert [r["trace"] for r in summary] == sorted(p.name for p in folder.iterdir())


def test_a_rerun_repeats_nothing_and_redoes_a_changed_trace(batch):
    folder, out, _ = batch
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("*/result.json")}
    proc = nrp("batch", str(folder), "--scene", "lab", "-o", str(out), "--workers", "2")
    assert "0 converted now, 8 already done" in proc.stdout, proc.stdout
    assert {p: p.stat().st_mtime_ns for p in out.glob("*/result.json")} == stamps

    fixed = json.loads((DEMOS / "place_batterypack_00.json").read_text())
    (folder / "bad_supporter.json").write_text(json.dumps(fixed))
    proc = nrp("batch", str(folder), "--scene", "lab", "-o", str(out), "--workers", "2")
    assert "1 converted now, 7 already done" in proc.stdout, proc.stdout
    assert json.loads((out / "bad_supporter" / "result.json").read_text())["status"] == "ok"
    changed = [p for p in out.glob("*/result.json") if stamps.get(p) != p.stat().st_mtime_ns]
    assert [p.parent.name for p in changed] == ["bad_supporter"]
    assert [e["trace"] for e in json.loads((out / "errors.json").read_text())] == ["bad_truncated.json"]


def test_usage_errors_are_one_line(tmp_path):
    proc = nrp("batch", str(tmp_path), "--scene", "lab", "-o", str(tmp_path / "out"))
    assert proc.returncode == 2 and "no traces" in proc.stderr
    (tmp_path / "a.json").write_text("{}")
    proc = nrp("batch", str(tmp_path), "--scene", "moon", "-o", str(tmp_path / "out"))
    assert proc.returncode == 2 and "--scene moon: no such scene" in proc.stderr
