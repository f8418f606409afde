"""nrp on a real Ray cluster on loopback (the optional extra nrp[ray]): the same programs as the
local pool, tasks retried when their worker dies, bad traces reported with their place, and a
cluster joined by its address."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="Ray is the optional extra nrp[ray] (scripts/install.sh installs it)")

from nrp.api import tasks  # noqa: E402
from nrp.api.batch import run_batch  # noqa: E402
from nrp.api.cluster import RayPool  # noqa: E402
from nrp.api.workers import WorkerCrashed  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEMOS = ROOT / "examples" / "demos"
PICKED = ["hang_healingsalve_00.json", "place_batterypack_00.json", "unhang_hangingdummy_00.json"]


@pytest.fixture(scope="module")
def cluster():
    """One local Ray instance (2 CPUs) for the module; pools made inside join it."""
    here = str(Path(__file__).parent)            # the workers unpickle this module's task functions
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             runtime_env={"env_vars": {"PYTHONPATH": here}})
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def traces(tmp_path_factory):
    folder = tmp_path_factory.mktemp("traces")
    for name in PICKED:
        shutil.copy(DEMOS / name, folder / name)
    bad = json.loads((DEMOS / PICKED[0]).read_text())
    bad["states"][1]["supporter"] = "Shelf_9"
    (folder / "bad_supporter.json").write_text(json.dumps(bad))
    return folder


def nrp(*argv: str) -> subprocess.CompletedProcess:
    """``nrp ARGV`` in a process of its own, as a user runs it (its --ray starts a Ray instance of its own)."""
    return subprocess.run([sys.executable, "-m", "nrp.api.cli", *argv], capture_output=True, text=True, cwd=ROOT,
                          timeout=1800)


def programs(out: Path) -> dict[str, str]:
    return {p.parent.name: p.read_text() for p in sorted(out.glob("*/program.json"))}


def test_ray_converts_to_the_same_programs_as_the_local_pool(cluster, traces, tmp_path):
    local = run_batch(traces, "lab", tmp_path / "local", workers=2, progress=False)
    remote = run_batch(traces, "lab", tmp_path / "ray", workers=2, progress=False, ray="local")
    assert remote.programs == local.programs == 3
    assert programs(tmp_path / "ray") == programs(tmp_path / "local")
    (error,) = remote.errors
    assert error["trace"] == "bad_supporter.json"
    assert error["error"].startswith(str(traces / "bad_supporter.json") + ": states[1].supporter: unknown id 'Shelf_9'")
    again = run_batch(traces, "lab", tmp_path / "ray", workers=2, progress=False, ray="local")
    assert (again.converted, again.skipped) == (0, 4)          # resumed: nothing converted twice


def _die_once(ctx, marker: str) -> int:
    """Kill this worker process the first time (a real crash), answer the second time."""
    if not os.path.exists(marker):
        Path(marker).write_text("died")
        os.kill(os.getpid(), signal.SIGKILL)
    return os.getpid()


def _always_die(ctx) -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def test_a_task_whose_worker_dies_runs_again_on_a_fresh_one(cluster, tmp_path):
    with RayPool(1, retries=1) as pool:
        first_pid, = pool.worker_pids()
        pid = pool.submit(_die_once, marker=str(tmp_path / "marker")).future.result(timeout=300)
        assert pid != first_pid and pool.status()["restarts"] == 1
        with pytest.raises(WorkerCrashed, match="died 2 times"):
            pool.submit(_always_die).future.result(timeout=300)


def test_killing_a_worker_mid_batch_loses_no_trace(cluster, traces, tmp_path):
    out = tmp_path / "out"
    with RayPool(2) as pool:
        victim = pool.worker_pids()[0]
        futures = [pool.submit(tasks.convert_trace, name=name, data=(traces / name).read_bytes(), scene="lab")
                   .future for name in PICKED]
        os.kill(victim, signal.SIGKILL)                          # while the first tasks run
        results = [f.result(timeout=600)["result"] for f in futures]
    assert [r["status"] for r in results] == ["ok", "ok", "ok"]
    summary = run_batch(traces, "lab", out, workers=2, progress=False, ray="local")
    assert summary.programs == 3


def test_a_cluster_is_joined_by_its_address(tmp_path):
    """`ray start --head` on loopback, then a pool that connects to it by address."""
    if ray.is_initialized():
        ray.shutdown()
    port = 6390 + os.getpid() % 500
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "1"}
    ray_bin = str(Path(sys.executable).with_name("ray"))
    subprocess.run([ray_bin, "start", "--head", f"--port={port}", "--num-cpus=1", "--include-dashboard=false",
                    "--node-ip-address=127.0.0.1", "--disable-usage-stats"], check=True, capture_output=True,
                   env=env, timeout=300)
    try:
        pool = RayPool(address=f"127.0.0.1:{port}")
        try:
            assert pool.size == 1
            graphs = pool.submit(tasks.synthesize_trace, trace=json.loads((DEMOS / PICKED[0]).read_text()),
                                 scene="lab").future.result(timeout=600)
            assert graphs["programs"]
        finally:
            pool.close()
            ray.shutdown()
    finally:
        subprocess.run([ray_bin, "stop", "--force"], capture_output=True, env=env, timeout=300)


def test_eval_on_ray_rows_equal_the_local_ones_and_a_bad_demo_stops_nothing(traces, tmp_path, clean_kb):
    """`nrp eval --ray`: one task per demonstration; a bad one is named after the others ran, the
    others are kept, and the rerun without it resumes from them; rows equal the in-process ones."""
    from dataclasses import asdict

    from nrp.sim.scene import load_scene
    from nrp.synth.evaluate import Checkpoint, evaluate_demo

    folder = tmp_path / "demos"
    folder.mkdir()
    for name in PICKED[:2] + ["bad_supporter.json"]:
        shutil.copy(traces / name, folder / name)
    out = tmp_path / "eval"
    failed = nrp("eval", str(folder), "--scene", "lab", "-o", str(out), "--ray")
    assert failed.returncode == 2, failed.stderr
    err = failed.stderr
    assert "1 of 3 demonstrations failed" in err and "bad_supporter.json" in err and "Shelf_9" in err
    (folder / "bad_supporter.json").unlink()
    kept = Checkpoint(out / "eval.partial.json", folder, {}).path.read_text()
    assert all(name in kept for name in PICKED[:2])
    again = nrp("eval", str(folder), "--scene", "lab", "-o", str(out), "--ray")
    assert again.returncode == 0, again.stderr
    assert "resuming: 2 of 2 demos done" in again.stdout
    remote = {row["demo"]: row for row in csv.DictReader((out / "eval.csv").open())}
    local = asdict(evaluate_demo(clean_kb, folder / PICKED[0], load_scene(clean_kb, "lab")))
    counts = ["demo", "variant", "scenario", "candidates", "considered", "grounded", "executions", "task_successes",
              "skill_successes"]
    assert [remote[PICKED[0]][k] for k in counts] == [str(local[k]) for k in counts]
    assert remote[PICKED[0]]["failures"] == " | ".join(local["failures"])


def test_shadow_collect_on_ray_gives_the_executions_of_one_process(tmp_path):
    """`nrp shadow collect --scene lab --ray`: one Ray task per execution, the same executions
    (seeds, sampled values, outcomes, trajectories) as in this process."""
    import numpy as np

    from nrp.shadow.scene_runs import load_scene_executions

    program = str(ROOT / "tests" / "data" / "sim" / "lab_hang.json")
    argv = ["shadow", "collect", program, "--scene", "lab", "-n", "3", "--vary", "hang/thread"]
    for run in (nrp(*argv, "-o", str(tmp_path / "local.npz")),
                nrp(*argv, "-o", str(tmp_path / "ray.npz"), "--ray", "--workers", "2")):
        assert run.returncode == 0, run.stderr
    local, remote = (load_scene_executions(tmp_path / f"{n}.npz") for n in ("local", "ray"))
    assert [(r.seed, r.values, r.task_success) for r in remote] == [(r.seed, r.values, r.task_success) for r in local]
    for a, b in zip(local, remote):
        assert [s.success for s in a.results] == [s.success for s in b.results]
        for x, y in zip(a.results, b.results):
            np.testing.assert_allclose(x.trajectory, y.trajectory, atol=1e-9)
