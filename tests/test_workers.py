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
