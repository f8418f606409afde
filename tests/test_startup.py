"""Nothing heavy in the synthesis path that it does not need (issue 18).

``nrp synth`` with its physics verification runs on numpy, MuJoCo and the knowledge base: torch,
pytorch-kinematics and matplotlib (about 2.5 s of imports and 0.5 s at exit) belong to the
shadow skills and the planner (``shadow/``) only. ``bench/startup.py`` measures what this saves.
"""
from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "pytorch_kinematics", "matplotlib")
#: The floors below shadow/: what a synthesis (and its verification in the physics) runs.
SYNTHESIS_FLOORS = ("formats", "kb", "sim", "synth")

RUN = """
import json, sys
from nrp.api.cli import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "heavy": sorted(m for m in sys.modules if m.split(".")[0] in %r)}))
""" % (HEAVY,)


def test_no_module_below_shadow_imports_torch_or_pytorch_kinematics_or_matplotlib_at_its_top():
    """torch and pytorch-kinematics nowhere below shadow/; matplotlib only inside the function that
    draws a plot (``nrp eval --plot``)."""
    found = []
    for floor in SYNTHESIS_FLOORS:
        for path in sorted((ROOT / floor).rglob("*.py")):
            tree = ast.parse(path.read_text())
            local = {id(sub) for node in ast.walk(tree) if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
                     for sub in ast.walk(node)}
            for node in ast.walk(tree):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                         else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
                for name in names:
                    top = name.split(".")[0]
                    if top in ("torch", "pytorch_kinematics") or (top == "matplotlib" and id(node) not in local):
                        found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {name}")
    assert found == []


def test_nrp_synth_with_physics_verification_imports_no_torch(tmp_path):
    env = dict(os.environ, MUJOCO_GL="osmesa", PYOPENGL_PLATFORM="osmesa")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-c", RUN, "synth", "examples/demos/hang_healingsalve_00.json",
                           "--scene", "lab", "-o", str(out)], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.splitlines()[-1])
    assert result["rc"] == 0, proc.stdout + proc.stderr[-3000:]
    assert (out / "program.json").is_file()
    assert result["heavy"] == [], "the synthesis imported " + ", ".join(result["heavy"])


def test_the_check_sees_torch_where_it_is_imported():
    """The same check after importing the shadow kinematics (the torch one) finds torch: it can fail."""
    code = ("import sys, json; import nrp.shadow.kinematics; "
            f"print(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert set(json.loads(proc.stdout)) >= {"torch", "pytorch_kinematics"}
