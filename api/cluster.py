"""Work on a Ray cluster: the same tasks as the local :class:`~nrp.api.workers.WorkerPool`, on
warm workers spread over many machines (``pip install -e '.[ray]'``).

:class:`RayPool` has the pool's interface (``submit(func, **kwargs).future``), so ``nrp batch
--ray`` (and the other commands that take ``--ray``) run the very task functions of
:mod:`nrp.api.tasks`. Each worker is a Ray actor that opens its own knowledge base once and
keeps it, with the scenes it loaded, between tasks (one actor per CPU it is given), so a
task costs its own work, not a start-up::

    from nrp.api.cluster import RayPool
    from nrp.api import tasks

    with RayPool(workers=2) as pool:                    # a local Ray instance on this machine
        out = pool.submit(tasks.synthesize_trace, trace=data, scene="lab").future.result()
    with RayPool(address="10.0.0.5:6379") as pool:      # or a running cluster (its head)
        ...

A task whose worker dies (the process crashed, the node went away) is run again on a fresh
worker, ``retries`` times; after that its future raises
:class:`~nrp.api.workers.WorkerCrashed`, so no task is lost silently. An exception of the task
function itself is :class:`~nrp.api.workers.TaskFailed`, as in the local pool. Tasks cannot
report progress from a Ray worker or be cancelled once running; results come back as they
finish (``concurrent.futures.as_completed`` over the futures).
"""

from __future__ import annotations

import os
import queue
import threading
import traceback
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Callable

from nrp.api.workers import TaskCancelled, TaskFailed, WorkerCrashed, WorkerPool
from nrp.formats.errors import InputError

__all__ = ["RayPool", "open_pool", "ray_available"]


def ray_available() -> bool:
    """Whether Ray is installed (the optional extra ``nrp[ray]``)."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def open_pool(ray: str | None, workers: int, warmup: Callable[..., Any] | None = None) -> WorkerPool | RayPool:
    """The pool a command with ``--ray [ADDRESS]`` runs its tasks in: ``ray=None`` a local
    :class:`~nrp.api.workers.WorkerPool` of ``workers`` processes (at normal priority, unlike the
    service's); ``"local"`` a Ray instance
    started on this machine with ``workers`` CPUs; an address (``host:port``, ``"auto"``) the
    running cluster there, one warm worker per CPU. Both are context managers::

        with open_pool(args.ray, args.workers) as pool:
            future = pool.submit(tasks.convert_trace, name=..., data=..., scene="lab").future
    """
    if ray is None:                 # the command waits for its workers: they need not yield to others
        return WorkerPool(workers, warmup=warmup, nice=0)
    if not ray_available():
        raise InputError("--ray", "needs Ray, the optional extra: pip install -e '.[ray]'")
    return RayPool(workers if ray == "local" else None, address=None if ray == "local" else ray, warmup=warmup)


class _Context:
    """What a task function gets on a Ray worker: its knowledge base and cache (as
    :class:`~nrp.api.workers.TaskContext`); progress goes nowhere, nothing asks it to stop."""

    def __init__(self, kb: Any, cache: dict[str, Any]):
        self.kb = kb
        self.cache = cache

    def progress(self, done: float, total: float, message: str = "") -> None:
        pass

    def should_stop(self) -> bool:
        return False


class _Worker:
    """The body of a Ray actor: one knowledge base, kept between tasks."""

    def __init__(self, warmup: Callable[..., Any] | None = None) -> None:
        from nrp.kb.bridge import KnowledgeBase

        self.kb = KnowledgeBase()
        self.cache: dict[str, Any] = {}
        if warmup is not None:
            warmup(_Context(self.kb, self.cache))

    def pid(self) -> int:
        return os.getpid()

    def run(self, func: Callable[..., Any], kwargs: dict[str, Any]) -> tuple[str, Any]:
        """``("done", result)`` or ``("error", type name, message, traceback, exception)``."""
        try:
            return ("done", func(_Context(self.kb, self.cache), **kwargs))
        except Exception as exc:
            return ("error", type(exc).__name__, str(exc), traceback.format_exc(), exc)


@dataclass(eq=False)
class _Task:
    func: Callable[..., Any]
    kwargs: dict[str, Any]
    future: Future = field(default_factory=Future)
    attempts: int = 0


class RayPool:
    """``workers`` Ray actors (default: one per CPU of the cluster), each running one task at
    a time (see the module docstring).

    Args:
        workers: how many actors; ``None``: as many as the cluster has CPUs.
        address: a running cluster's head (``host:port``, ``"auto"``); ``None`` starts a local
            Ray instance with ``workers`` CPUs (or this machine's).
        retries: how often a task whose worker died is run again.
        warmup: a module-level function of a task context run by each actor when it starts.
    """

    def __init__(self, workers: int | None = None, *, address: str | None = None, retries: int = 2,
                 warmup: Callable[..., Any] | None = None):
        import ray

        self._ray = ray
        self._own = not ray.is_initialized()
        if self._own:
            ray.init(address=address, num_cpus=workers if address is None else None, include_dashboard=False,
                     log_to_driver=False, configure_logging=False)
        size = workers or max(int(ray.cluster_resources().get("CPU", 1)), 1)
        self.size = size
        self.retries = retries
        self._warmup = warmup
        self._actor_class = ray.remote(num_cpus=1, max_restarts=0)(_Worker)
        self._actors = [self._actor_class.remote(warmup) for _ in range(size)]
        self._idle: queue.Queue[int] = queue.Queue()
        for i in range(size):
            self._idle.put(i)
        self._queue: queue.Queue[_Task | None] = queue.Queue()
        self._running: dict[Any, tuple[_Task, int]] = {}
        self._lock = threading.Lock()
        self._closed = False
        self.restarts = 0
        self._dispatcher = threading.Thread(target=self._dispatch, name="ray-dispatch", daemon=True)
        self._dispatcher.start()

    # ------------------------------------------------------------------ public
    def submit(self, func: Callable[..., Any], /, **kwargs: Any) -> _Task:
        """Queue ``func(ctx, **kwargs)`` (a module-level function, pickled to the worker)."""
        if self._closed:
            raise RuntimeError("the Ray pool is closed")
        task = _Task(func, kwargs)
        self._queue.put(task)
        return task

    def worker_pids(self) -> list[int]:
        """The process ids of the actors (for tests that kill one)."""
        return self._ray.get([a.pid.remote() for a in self._actors])

    def status(self) -> dict[str, int]:
        return {"size": self.size, "busy": len(self._running), "queued": self._queue.qsize(),
                "restarts": self.restarts}

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._dispatcher.join(timeout=30)
        for task, _ in list(self._running.values()):
            if not task.future.done():
                task.future.set_exception(TaskCancelled("the Ray pool was closed"))
        for actor in self._actors:
            self._ray.kill(actor)
        if self._own:
            self._ray.shutdown()

    def __enter__(self) -> RayPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --------------------------------------------------------------- dispatch
    def _dispatch(self) -> None:
        ray = self._ray
        pending: list[_Task] = []
        stopping = False
        while not (stopping and not pending and not self._running):
            while True:                                   # take what was submitted (wait only when idle)
                try:
                    busy = bool(pending or self._running)
                    task = self._queue.get_nowait() if busy else self._queue.get(timeout=0.5)
                except queue.Empty:
                    break
                if task is None:
                    stopping = True
                    break
                pending.append(task)
            while pending and not self._idle.empty():     # start tasks on idle actors
                task, i = pending.pop(0), self._idle.get()
                task.attempts += 1
                self._running[self._actors[i].run.remote(task.func, task.kwargs)] = (task, i)
            if not self._running:
                continue
            ready, rest = ray.wait(list(self._running), num_returns=1, timeout=0.05)
            if ready and rest:                             # and every other one that is done
                ready += ray.wait(rest, num_returns=len(rest), timeout=0)[0]
            for ref in ready:
                task, i = self._running.pop(ref)
                try:
                    message = ray.get(ref)
                except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError,
                        ray.exceptions.NodeDiedError) as exc:
                    self._replace(i)
                    if task.attempts <= self.retries:
                        pending.insert(0, task)          # run again, first
                    else:
                        task.future.set_exception(WorkerCrashed(
                            f"the Ray worker running the task died {task.attempts} times: {exc}"))
                    continue
                except Exception as exc:                 # e.g. the result could not be unpickled
                    self._idle.put(i)
                    task.future.set_exception(TaskFailed(type(exc).__name__, str(exc)))
                    continue
                self._idle.put(i)
                if message[0] == "done":
                    task.future.set_result(message[1])
                else:
                    task.future.set_exception(TaskFailed(*message[1:]))

    def _replace(self, i: int) -> None:
        """A fresh actor in place of actor ``i``, which died."""
        with self._lock:
            self.restarts += 1
            self._actors[i] = self._actor_class.remote(self._warmup)
            self._idle.put(i)
