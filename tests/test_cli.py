"""The `nrp` command line, run as a user runs it (a subprocess of the installed entry point)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nrp.formats.program import Program
from nrp.formats.program_text import from_text

NRP = [sys.executable, "-m", "nrp.api.cli"]
ROOT = Path(__file__).resolve().parents[1]


def run(*args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([*NRP, *args], capture_output=True, text=True, cwd=ROOT, timeout=timeout,
                          env={**os.environ, **(env or {})})


def test_query_table():
    proc = run("query", "subclass_of(shop:'ShelfMountingBar', C)")
    assert proc.returncode == 0, proc.stderr
    assert "nrp:Hook" in proc.stdout and "8 answers" in proc.stdout
    assert "WARNING" not in proc.stderr


def test_query_json_and_failure_exit_code():
    proc = run("query", "--json", "subclass_of(X, nrp:'Hook')")
    assert json.loads(proc.stdout) == {"answers": [{"X": "http://w3id.org/nrp/robot#Hook"},
                                                   {"X": "http://w3id.org/nrp/shop#ShelfMountingBar"}],
                                       "truncated": False}
    assert run("query", "subclass_of(shop:'Table', nrp:'Hook')").returncode == 1


def test_query_error_is_one_clear_line():
    proc = run("query", "instance_of(X, foo:'Bar')")
    assert proc.returncode == 1
    assert proc.stderr.strip() == "error: rdf_prefix `foo' does not exist"


def test_import_soma_rejects_a_folder_without_the_files(tmp_path):
    proc = run("kb", "import-soma", str(tmp_path), env={"XDG_CONFIG_HOME": str(tmp_path)})
    assert proc.returncode == 2
    assert "missing SOMA.owl, DUL.owl" in proc.stderr


def test_query_with_every_argument_open():
    proc = run("query", "--json", "--max", "5", "subclass_of(X, Y)")
    assert proc.returncode == 0, proc.stderr
    answers = json.loads(proc.stdout)
    assert len(answers["answers"]) == 5 and answers["truncated"] is True
    assert all(set(a) == {"X", "Y"} and a["X"].startswith("http") for a in answers["answers"])
    proc = run("query", "aggregate_all(count, is_class(_), N)")
    assert proc.returncode == 0 and "1 answer" in proc.stdout, proc.stderr


def test_import_soma_loads_the_real_soma_and_dul(tmp_path):
    from conftest import SOMA_DIR, require_shared

    require_shared(SOMA_DIR / "SOMA.owl")
    env = {"XDG_CONFIG_HOME": str(tmp_path), "NRP_SOMA_DIR": ""}   # not the user's settings
    proc = run("kb", "import-soma", str(SOMA_DIR), env=env)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "SOMA and" in proc.stdout and "classes; nrp now uses them" in proc.stdout
    assert json.loads((tmp_path / "nrp" / "config.json").read_text())["soma_dir"] == str(SOMA_DIR.resolve())
    proc = run("query", "subclass_of(soma:'PreferenceOrder', C)", env=env)     # a class only the real SOMA has
    assert proc.returncode == 0, proc.stderr
    proc = run("query", "--max", "3", "subclass_of(X, Y)", env=env)
    assert proc.returncode == 0 and "3 answers" in proc.stdout, proc.stderr


LAB, SUPERMARKET = "http://w3id.org/nrp/scene/lab#", "http://w3id.org/nrp/scene/supermarket#"


def test_query_answers_over_the_scene_maps():
    proc = run("query", "--json", "instance_of(X, shop:'Product')")              # README's example
    assert proc.returncode == 0, proc.stderr
    products = {a["X"] for a in json.loads(proc.stdout)["answers"]}
    assert LAB + "HealingSalve_0" in products and SUPERMARKET + "BatteryPack_0" in products
    proc = run("query", "--json", "--scene", "lab", "instance_of(X, shop:'Product')")
    assert {a["X"] for a in json.loads(proc.stdout)["answers"]} == {LAB + "HealingSalve_0"}
    proc = run("query", "--json", "--scene", "lab", "--scene", "supermarket", "instance_of(X, shop:'Product')")
    assert {a["X"] for a in json.loads(proc.stdout)["answers"]} == products
    proc = run("query", "--json", "--no-scenes", "instance_of(X, shop:'Product')")
    assert proc.returncode == 1 and json.loads(proc.stdout)["answers"] == []
    proc = run("query", "--scene", "lab", "--no-scenes", "true")
    assert proc.returncode == 2 and proc.stderr == "nrp: --scene and --no-scenes: give one or the other\n"
    proc = run("query", "--scene", "nowhere", "true")
    assert proc.returncode == 2 and "nowhere.xml: no such file" in proc.stderr


def console(*args: str, goal: str) -> subprocess.CompletedProcess:
    return subprocess.run([*NRP, "console", *args], input=goal + "\n", capture_output=True, text=True, cwd=ROOT,
                          timeout=120)


def test_console_loads_the_scene_maps():
    proc = console(goal=f"instance_of('{SUPERMARKET}BatteryPack_0', shop:'Product').")
    assert "scene/lab-" in proc.stdout and "scene/supermarket-" in proc.stdout
    assert "true." in proc.stdout, proc.stdout + proc.stderr
    proc = console("--scene", "lab", goal=f"instance_of('{LAB}HealingSalve_0', shop:'Product').")
    assert "scene/lab-" in proc.stdout and "scene/supermarket" not in proc.stdout and "true." in proc.stdout
    proc = console("--no-scenes", goal="kb_loaded(G, _), sub_atom(G, 0, _, _, 'scene/').")
    assert "scene/" not in proc.stdout.split("\n", 1)[0] and "false." in proc.stdout


def test_console_answers_a_goal_on_stdin():
    proc = subprocess.run(["swipl", "-q", str(ROOT / "kb/prolog/console.pl")], input="subclass_of(shop:'ShelfMountingBar', nrp:'Peg').\n",
                          capture_output=True, text=True, timeout=60)
    assert "nrp knowledge base" in proc.stdout
    assert "true." in proc.stdout


def test_optimize_trajectories_runs_spi_dp_over_the_planned_motions(tmp_path):
    out = tmp_path / "synth"
    assert run("synth", "examples/demos/place_healingsalve_00.json", "--scene", "lab", "-o", str(out)).returncode == 0
    optimised = tmp_path / "opt.json"
    wrong = run("optimize", str(out / "program.json"), "--trajectories", "--scene", "supermarket", "-o", str(optimised))
    assert wrong.returncode == 2 and "a program for scene 'lab'" in wrong.stderr
    proc = run("optimize", str(out / "program.json"), "--trajectories", "--scene", "lab", "--dp-iterations", "1",
               "--verify", "1", "-o", str(optimised), env={"MUJOCO_GL": "osmesa"}, timeout=600)
    # executed in the scene next to its input before it is written, and refused if it does worse
    assert "executed in the scene on the same 1 seeded worlds" in proc.stdout, proc.stdout + proc.stderr
    if proc.returncode == 1:
        assert "refused:" in proc.stderr and "nothing written" in proc.stderr and not optimised.exists()
        return
    assert proc.returncode == 0, proc.stderr
    assert "SPI-DP over" in proc.stdout and "NOT planned" not in proc.stdout
    from nrp.formats.program import Program
    before, after = Program.load(out / "program.json"), Program.load(optimised)
    moves = [(sub.name, skill) for sub, skill in after.skills() if skill.type == "move_to_point"]
    assert moves and all("path" in skill.params for _, skill in moves)
    old = {f"{s.name}/{k.name}": k for s, k in before.skills()}
    for sub, skill in moves:
        shift = np.subtract(skill.params["goal"].value[:3], old[f"{sub}/{skill.name}"].params["goal"].value[:3])
        assert np.abs(shift).max() <= 0.03 + 1e-9          # inside the +-3 cm box SPI-DP optimises in


def test_optimize_names_a_missing_program(tmp_path):
    proc = run("optimize", "no/such/program.json", "-o", str(tmp_path / "o.json"))
    assert proc.returncode == 2 and "no/such/program.json" in proc.stderr


# --------------------------------------------------------------------------- output paths


def test_record_refuses_a_missing_output_folder(tmp_path):
    target = tmp_path / "no" / "such" / "demo.json"
    proc = run("record", "--scenario", "hang", "-o", str(target))
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"nrp: -o {target}: the folder {target.parent} does not exist"
    assert not (tmp_path / "no").exists()


FILE_OUTPUTS = [
    ("record", "--scenario", "hang", "-o", "{out}"),
    ("neem", "export", "examples/demos/hang_healingsalve_00.json", "-o", "{out}"),
    ("neem", "ingest", "examples/demos/hang_healingsalve_00.json", "--save", "{out}"),
    ("run", "tests/data/sim/lab_hang.json", "--scene", "lab", "--render", "{out}"),
    ("shadow", "collect", "-n", "2", "-o", "{out}"),
    ("shadow", "eval", "models", "data.npz", "--plot", "{out}"),
    ("optimize", "program.json", "-o", "{out}"),
    ("optimize", "program.json", "-o", "{ok}", "--plot", "{out}"),
]


@pytest.mark.parametrize("argv", FILE_OUTPUTS, ids=lambda a: " ".join(a[:2]) + " " + a[-2])
def test_output_files_need_an_existing_folder(argv, tmp_path, capsys):
    from nrp.api.cli import main

    missing = tmp_path / "missing" / "out.file"
    args = [a.format(out=missing, ok=tmp_path / "ok.json") for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err == f"nrp: {argv[-2]} {missing}: the folder {missing.parent} does not exist\n"
    assert not missing.parent.exists()


@pytest.mark.parametrize("command", [["synth", "examples/demos/hang_healingsalve_00.json", "--scene", "lab"],
                                     ["eval", "examples/demos", "--scene", "lab"],
                                     ["batch", "examples/demos", "--scene", "lab"],
                                     ["shadow", "train", "data.npz"]], ids=lambda c: c[0])
def test_output_folders_are_made_but_not_over_a_file(command, tmp_path, capsys):
    from nrp.api.cli import main

    a_file = tmp_path / "taken"
    a_file.write_text("")
    assert main([*command, "-o", str(a_file)]) == 2
    assert capsys.readouterr().err == f"nrp: -o {a_file}: is a file, expected a folder\n"


def test_an_output_file_may_not_be_a_folder(tmp_path, capsys):
    from nrp.api.cli import main

    assert main(["neem", "export", "examples/demos/hang_healingsalve_00.json", "-o", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"nrp: -o {tmp_path}: is a folder, expected a file name\n"


# --------------------------------------------------------------------------- console on a terminal


def _read_until(fd: int, done, limit: float = 120.0) -> bytes:
    """Read the pseudo-terminal until ``done(text)`` (or EOF, or ``limit`` s as a safety net)."""
    import select
    import time

    text, end = b"", time.monotonic() + limit
    while not done(text) and time.monotonic() < end:
        ready, _, _ = select.select([fd], [], [], 0.5)
        if ready:
            try:
                chunk = os.read(fd, 4096)
            except OSError:            # the child closed the terminal
                break
            if not chunk:
                break
            text += chunk
    return text


def _wait_for_raw_mode(fd: int, limit: float = 120.0) -> bool:
    """Wait until the terminal leaves canonical (cooked) mode: a line editor reads keys itself."""
    import termios
    import time

    end = time.monotonic() + limit
    while time.monotonic() < end:
        if not termios.tcgetattr(fd)[3] & termios.ICANON:
            return True
        time.sleep(0.05)
    return False


def test_console_on_a_terminal_has_line_editing_and_history(tmp_path):
    """The Up arrow recalls the previous goal (editline), instead of reaching Prolog as ``^[[A``."""
    import pty
    import shutil

    probe = subprocess.run(["swipl", "-g", "exists_source(library(editline)) -> halt(0) ; halt(1)"],
                           capture_output=True, timeout=60)
    if shutil.which("swipl") is None or probe.returncode != 0:
        pytest.skip("SWI-Prolog's library(editline) is missing (Debian package swi-prolog-nox): run scripts/install.sh")
    env = {**os.environ, "TERM": "xterm", "XDG_CONFIG_HOME": str(tmp_path), "HOME": str(tmp_path)}
    pid, fd = pty.fork()
    if pid == 0:                                                   # the child: nrp console on the terminal
        os.chdir(ROOT)
        os.execve(sys.executable, [*NRP, "console", "--no-scenes"], env)
    try:
        banner = _read_until(fd, lambda t: b"?- " in t)
        assert b"nrp knowledge base" in banner and b"no line editing" not in banner, banner
        assert _wait_for_raw_mode(fd), "the console reads lines in the terminal's cooked mode: no line editing"
        os.write(fd, b'format("v~w~n", [42]).\r')
        prompt_after_answer = lambda t: b"true." in t and t.split(b"true.")[-1].rstrip().endswith(b"?-")  # noqa: E731
        first = _read_until(fd, prompt_after_answer)              # editline reads the next line now
        assert first.count(b"v42") == 1, first
        assert _wait_for_raw_mode(fd)
        os.write(fd, b"\x1b[A\r")                                   # Up arrow, Enter: the same goal again
        again = _read_until(fd, lambda t: b"true." in t or b"rror" in t)
        assert again.count(b"v42") == 1 and b"true." in again, again
        assert b"^[[A" not in again and b"rror" not in again
        os.write(fd, b"halt.\r")
        _read_until(fd, lambda t: False, limit=30)                 # until the console exits
    finally:
        try:
            os.kill(pid, 9)
        except ProcessLookupError:
            pass
        os.waitpid(pid, 0)
        os.close(fd)


def test_assist_from_a_script_saves_resumes_and_writes_the_program(tmp_path):
    first = tmp_path / "first.txt"
    first.write_text("# the first answers\nPolish it, please.\nthirty percent\n")
    state = tmp_path / "state.json"
    proc = subprocess.run([*NRP, "assist", "--defects", "1", "--script", str(first), "--save", str(state)],
                          capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 1 and "the answers ended before the task was done" in proc.stderr
    assert "assistant: I've set the overlap to 30 percent." in proc.stdout
    assert "assistant: Which workpiece should I work on? (rotor blade section, test panel)" in proc.stdout
    rest = tmp_path / "rest.txt"
    rest.write_text("the test panel\nsatin\nno\n")
    out = tmp_path / "out"
    proc = subprocess.run([*NRP, "assist", "--resume", str(state), "--script", str(rest), "-o", str(out)],
                          capture_output=True, text=True, cwd=ROOT, timeout=600,
                          env={**os.environ, "MUJOCO_GL": "osmesa"})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "assistant: The task is complete." in proc.stdout
    program = Program.load(out / "program.json")
    assert program.scene == "blade" and from_text((out / "program.txt").read_text()) == program
    proc = subprocess.run([*NRP, "run", str(out / "program.json"), "--scene", "blade"], capture_output=True,
                          text=True, cwd=ROOT, timeout=600, env={**os.environ, "MUJOCO_GL": "osmesa"})
    assert proc.returncode == 0 and json.loads(proc.stdout)["success"] is True, proc.stdout + proc.stderr
