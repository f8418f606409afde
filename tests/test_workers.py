"""The worker pool reports how a worker process ended when it dies under a task."""

from __future__ import annotations

import multiprocessing
import os
import signal

import pytest

from nrp.api.workers import WorkerCrashed, WorkerPool, exit_description


def _exit_with(code: int) -> None:
    os._exit(code)


def _die(ctx) -> None:          # a task that kills its own worker process
    os.kill(os.getpid(), signal.SIGKILL)


def test_exit_description_names_the_code_or_the_signal():
    ctx = multiprocessing.get_context("spawn")
    proc = ctx.Process(target=_exit_with, args=(3,))
    proc.start()
    assert exit_description(proc, wait=30) == "exit code 3"
    proc = ctx.Process(target=signal.pause)
    proc.start()
    proc.kill()
    assert exit_description(proc, wait=30) == "killed by SIGKILL"


def test_a_worker_killed_under_its_task_is_reported_with_its_signal():
    with WorkerPool(size=1, warm=False) as pool:
        task = pool.submit(_die)
        with pytest.raises(WorkerCrashed, match="killed by SIGKILL"):
            task.future.result(timeout=120)


def _warm_up_that_fails(ctx) -> None:
    raise RuntimeError("no warm-up today")


def _graphs(ctx) -> list[str]:
    return sorted(ctx.kb.graphs())


def test_a_warmed_up_worker_has_synthesized_once_and_kept_nothing_of_it():
    """nrp serve's warm-up (nrp.api.tasks.warm_up): a recorded demonstration synthesized for
    every scene before the first task; the scenes stay loaded, the demonstration does not."""
    from nrp.api import tasks

    with WorkerPool(size=1, warmup=tasks.warm_up) as pool:
        graphs = pool.submit(_graphs).future.result(timeout=600)
    assert "scene/lab" in graphs and "scene/supermarket" in graphs
    assert not [g for g in graphs if g.startswith("neem/")]


def test_a_failing_warm_up_leaves_a_working_worker():
    with WorkerPool(size=1, warmup=_warm_up_that_fails) as pool:
        assert "ontology/nrp" in pool.submit(_graphs).future.result(timeout=300)


def _torch_threads(ctx) -> tuple[str, int]:
    import torch

    return os.environ["OMP_NUM_THREADS"], torch.get_num_threads()


def test_workers_share_the_free_cores_as_torch_threads(monkeypatch):
    """Each worker's torch uses its share of the free cores, or what NRP_THREADS says."""
    from nrp.api.machine import free_cores, torch_threads

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.delenv("NRP_THREADS", raising=False)
    assert 1 <= free_cores() <= os.cpu_count()
    assert torch_threads(2) == max(1, free_cores() // 2) and torch_threads(1000) == 1
    monkeypatch.setenv("NRP_THREADS", "3")
    assert torch_threads(2) == 3
    with WorkerPool(1, threads=1) as pool:
        assert pool.submit(_torch_threads).future.result(timeout=120) == ("1", 1)
