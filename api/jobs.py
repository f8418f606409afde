"""Background jobs that outlive their request: a row in the :class:`~nrp.api.store.Store`, a task
in the :class:`~nrp.api.workers.WorkerPool`.

Usage::

    from nrp.api.jobs import JobRunner
    from nrp.api import tasks

    runner = JobRunner(store, pool)              # marks jobs of a previous server 'interrupted'
    job = runner.start("synthesize", {"trace": tid, "scene": "lab"},
                       tasks.synthesize_trace, dict(trace=data, scene="lab"),
                       finish=lambda output: ({"programs": [...]}, None))
    store.job(job)["progress"]                   # 0..1, with a message, while it runs
    runner.cancel(job)
    runner.close()                               # server shutdown: unfinished -> 'interrupted'

A job moves ``queued`` -> ``running`` -> ``done`` | ``failed`` | ``cancelled`` (see
:mod:`nrp.api.store`). Progress reports from the worker are written when ``progress_interval``
seconds have passed or the fraction done grew by 5 % since the last one written, and
always at the end. ``finish(output)`` turns the
task's output into the job's stored ``(result, error)``; an ``error`` (a dict with ``type``
and ``message``) makes the job ``failed`` while keeping ``result``. A task that was asked
to stop and returned a partial output is ``cancelled`` with that output as result. A
failing task stores ``{"type", "message"}`` of its exception.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable

from nrp.api.store import Store
from nrp.api.workers import Task, TaskCancelled, TaskFailed, WorkerCrashed, WorkerPool

__all__ = ["JobRunner"]

Finish = Callable[[Any], tuple[Any, dict[str, Any] | None]]


class JobRunner:
    """Start, follow and cancel persistent jobs (see the module doc)."""

    def __init__(self, store: Store, pool: WorkerPool, *, progress_interval: float = 0.2):
        self.store = store
        self.pool = pool
        self.progress_interval = progress_interval
        self._tasks: dict[str, Task] = {}
        self._lock = threading.Lock()
        self.interrupted = store.interrupt_unfinished()

    def start(self, kind: str, params: dict[str, Any], func: Callable[..., Any], kwargs: dict[str, Any],
              finish: Finish, *, finish_with_key: bool = False) -> str:
        """Record a ``queued`` job of ``kind`` (``params`` are shown to clients) and queue
        ``func(ctx, **kwargs)``; the job's id. With ``finish_with_key``, ``finish`` is called as
        ``finish(output, job_id)`` (to store more of the output under the job's id)."""
        key = self.store.add_job(kind, params)
        last = [0.0, -1.0]        # time and fraction last written

        def on_start() -> None:
            self.store.update_job(key, state="running", message="started")

        def on_progress(done: float, total: float, message: str) -> None:
            now = time.monotonic()
            fraction = min(max(done / total if total else 0.0, 0.0), 1.0)
            if fraction < 1.0 and now - last[0] < self.progress_interval and fraction - last[1] < 0.05:
                return
            last[:] = now, fraction
            self.store.update_job(key, progress=fraction, message=message)

        task = self.pool.submit(func, on_progress=on_progress, on_start=on_start, **kwargs)
        with self._lock:
            self._tasks[key] = task
        done = (lambda output: finish(output, key)) if finish_with_key else finish
        task.future.add_done_callback(lambda future: self._done(key, task, done))
        return key

    def cancel(self, key: str) -> bool:
        """Ask job ``key`` to stop; whether it was still unfinished. A queued job is
        ``cancelled`` at once, a running one when its worker stops or is killed."""
        with self._lock:
            task = self._tasks.get(key)
        if task is None or task.future.done():
            return False
        self.pool.cancel(task)
        if task.state == "queued":
            self.store.update_job(key, state="cancelled", message="cancelled before it started")
        else:
            self.store.update_job(key, message="cancelling")
        return True

    def running(self) -> int:
        """How many jobs are queued or running in this server."""
        with self._lock:
            return sum(1 for t in self._tasks.values() if not t.future.done())

    def close(self) -> None:
        """Server shutdown: unfinished jobs become ``interrupted``; the pool is closed."""
        self.store.interrupt_unfinished("the server shut down before the job finished")
        self.pool.close()

    def _done(self, key: str, task: Task, finish: Finish) -> None:
        with self._lock:
            self._tasks.pop(key, None)
        try:
            output = task.future.result()
        except TaskCancelled as exc:
            self.store.update_job(key, state="cancelled", message=str(exc))
            return
        except TaskFailed as exc:
            self.store.update_job(key, state="failed", message=exc.message,
                                  error={"type": exc.type, "message": exc.message})
            return
        except WorkerCrashed as exc:
            self.store.update_job(key, state="failed", message=str(exc),
                                  error={"type": "worker_crashed", "message": str(exc)})
            return
        try:
            result, error = finish(output)
        except Exception as exc:  # storing the result went wrong: say so rather than hang
            self.store.update_job(key, state="failed", message=str(exc),
                                  error={"type": type(exc).__name__, "message": str(exc)})
            return
        if task.cancel_requested:
            self.store.update_job(key, state="cancelled", progress=None, message="stopped early on request",
                                  result=result)
        elif error is not None:
            self.store.update_job(key, state="failed", message=error["message"], result=result, error=error)
        else:
            self.store.update_job(key, state="done", progress=1.0, message="done", result=result)
