"""Worker processes for CPU-heavy work (synthesis, simulation, optimisation), each with its
own knowledge base, with progress reports and cancelling.

SWI-Prolog is embedded once per process and grounding holds the GIL for seconds, so the
server (and ``nrp batch``) hands such work to a small pool of *spawned* processes. Each
worker opens its own :class:`~nrp.kb.bridge.KnowledgeBase` when it starts, runs one task at a
time, and lowers its CPU priority (``nice``) so that the process that answers health checks
and queries stays responsive on a busy machine.

Usage::

    from nrp.api.workers import WorkerPool, TaskContext
    from nrp.kb import queries

    def classes(ctx: TaskContext) -> int:      # a module-level function
        ctx.progress(0, 1, "asking")
        return queries.count_classes(ctx.kb)

    with WorkerPool(size=2) as pool:
        task = pool.submit(classes, on_progress=print)
        task.future.result()          # or: await asyncio.wrap_future(task.future)
        pool.cancel(task)             # a no-op once it is done

A task function takes a :class:`TaskContext` and keyword arguments (picklable), and
returns something picklable. It reports progress with ``ctx.progress(done, total,
message)`` and may poll ``ctx.should_stop()``.

**Cancelling** (:meth:`WorkerPool.cancel`): a queued task is dropped; a running one is
asked to stop (``ctx.should_stop()`` turns true) and, if it has not returned within
``cancel_grace`` seconds, its worker process is killed and replaced by a fresh one. The
task's future then raises :class:`TaskCancelled`; a task that stopped by itself returns
its (partial) result, and ``task.cancel_requested`` tells the caller it was cancelled.

**Failures**: an exception in the task function gives :class:`TaskFailed` (its type name,
message and traceback); a worker that dies (crash, out of memory, killed) gives
:class:`WorkerCrashed`, and a fresh worker takes its place. A worker exits by itself when
the process that started it is gone.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import queue
import signal
import threading
import time
import traceback
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Callable

from nrp.api.machine import retain_freed_memory, torch_threads
from nrp.formats.errors import NrpError, Unavailable

__all__ = ["Task", "TaskCancelled", "TaskContext", "TaskFailed", "WorkerCrashed", "WorkerPool"]

ProgressCallback = Callable[[float, float, str], None]


class TaskCancelled(NrpError):
    """The task was cancelled before it finished."""

    def __init__(self, message: str):
        super().__init__("", message)


class TaskFailed(NrpError):
    """The task function raised: ``type`` is the exception's class name, ``cause`` the exception
    itself when it could be sent from the worker (every :class:`~nrp.formats.errors.NrpError`
    can), so that callers tell failures apart by class: ``isinstance(exc.cause, InputError)``."""

    def __init__(self, type: str, message: str, details: str = "", cause: BaseException | None = None):
        super().__init__("", message)
        self.type = type
        self.details = details
        self.cause = cause


class WorkerCrashed(Unavailable):
    """The worker process running the task died."""

    def __init__(self, message: str):
        super().__init__("", message)


class TaskContext:
    """What a task function gets, inside the worker process: the worker's knowledge base,
    a progress reporter, the stop request, and a per-worker cache (``ctx.cache``) that lives
    as long as the worker (loaded scenes, say)."""

    def __init__(self, kb: Any, conn: Any, stop: Any, cache: dict[str, Any]):
        self.kb = kb
        self.cache = cache
        self._conn = conn
        self._stop = stop

    def progress(self, done: float, total: float, message: str = "") -> None:
        """Report that ``done`` of ``total`` units of work are done."""
        self._conn.send(("progress", float(done), float(total), str(message)))

    def should_stop(self) -> bool:
        """Whether the task was asked to stop (then return soon, with what you have)."""
        return self._stop.is_set()


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(1.0)
        if os.getppid() != parent:
            os._exit(0)


def _worker_main(conn: Any, stop: Any, nice: int, parent: int, warmup: Callable[..., Any] | None,
                 threads: int = 1) -> None:
    """The body of a worker process: open a KB, warm up, then run tasks until told to stop;
    torch (imported later, by the tasks that need it) uses ``threads`` threads."""
    os.environ["OMP_NUM_THREADS"] = str(threads)
    retain_freed_memory()              # the tasks' tensors reuse freed memory (see nrp.api.machine)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="parent-watch").start()
    if nice:
        os.nice(nice)
    from nrp.kb.bridge import KnowledgeBase

    kb = KnowledgeBase()
    cache: dict[str, Any] = {}
    if warmup is not None:             # before "ready": the first task finds the worker as warm as later ones
        try:
            warmup(TaskContext(kb, conn, stop, cache))
        except Exception:              # a failed warm-up only costs the first task its speed
            traceback.print_exc()
    conn.send(("ready", os.getpid()))
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        func, kwargs = message
        ctx = TaskContext(kb, conn, stop, cache)
        try:
            result = func(ctx, **kwargs)
        except Exception as exc:  # reported to the caller, the worker lives on
            conn.send(("error", type(exc).__name__, str(exc), traceback.format_exc(), _picklable(exc)))
        else:
            conn.send(("done", result))


@dataclass(eq=False)
class Task:
    """A submitted task: ``future`` gives its result; ``state`` is ``queued``, ``running``,
    ``done``, ``failed`` or ``cancelled``."""

    func: Callable[..., Any]
    kwargs: dict[str, Any]
    on_progress: ProgressCallback | None = None
    on_start: Callable[[], None] | None = None
    future: Future = field(default_factory=Future)
    state: str = "queued"
    cancel_requested: bool = False


def _picklable(exc: BaseException) -> BaseException | None:
    """``exc`` if it survives pickling (to send it to the parent), else ``None``."""
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:
        return None
    return exc


def exit_description(process: Any, wait: float = 2.0) -> str:
    """How a (just) finished process ended: ``exit code 3`` or ``killed by SIGKILL``.

    Its pipe closes a moment before the process is reaped, so this waits up to ``wait``
    seconds for the exit status.
    """
    process.join(wait)
    code = process.exitcode
    if code is None:
        return "it closed its pipe but has not exited"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class _Worker:
    """One worker process and the parent's end of its pipe."""

    def __init__(self, ctx: Any, nice: int, start_timeout: float, warmup: Callable[..., Any] | None = None,
                 threads: int = 1):
        self.conn, child = ctx.Pipe()
        self.stop = ctx.Event()
        self.process = ctx.Process(target=_worker_main, args=(child, self.stop, nice, os.getpid(), warmup, threads),
                                   name="nrp-worker", daemon=True)
        self.process.start()
        child.close()
        if not self.conn.poll(start_timeout):
            self.kill()
            raise WorkerCrashed(f"a worker process did not start within {start_timeout:.0f} s")
        try:
            kind, self.pid = self.conn.recv()
        except EOFError:
            self.kill()
            raise WorkerCrashed(f"a worker process died while starting ({exit_description(self.process)})") from None

    def alive(self) -> bool:
        return self.process.is_alive()

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(5)
        self.conn.close()

    def close(self) -> None:
        try:
            self.conn.send(None)
        except (OSError, ValueError):
            pass
        self.process.join(2)
        self.kill()


class WorkerPool:
    """``size`` spawned worker processes, each running one :class:`Task` at a time.

    Workers start when the pool is made (``warm=True``, each takes a few seconds to open
    its knowledge base) or with the first task. ``warmup`` (a module-level function of a
    :class:`TaskContext`) runs in each new worker before it takes tasks, e.g.
    :func:`nrp.api.tasks.warm_up`, so that a fresh worker's first task is as fast as its
    later ones. ``nice`` is added to the workers' CPU niceness; ``cancel_grace`` is how long
    a running task may take to stop when cancelled before its worker is killed. ``threads``:
    each worker's torch threads (default :func:`nrp.api.machine.torch_threads` of ``size``:
    the free cores shared among the workers).
    """

    def __init__(self, size: int = 2, *, nice: int = 10, cancel_grace: float = 1.0, warm: bool = True,
                 start_timeout: float = 120.0, warmup: Callable[..., Any] | None = None,
                 threads: int | None = None):
        if size < 1:
            raise ValueError(f"size: a pool needs at least one worker, not {size}")
        self.size = size
        self.threads = threads or torch_threads(size)
        self.nice = nice
        self.cancel_grace = cancel_grace
        self.start_timeout = start_timeout
        self.warmup = warmup
        self._ctx = multiprocessing.get_context("spawn")
        self._queue: queue.Queue[Task | None] = queue.Queue()
        self._workers: list[_Worker | None] = [None] * size
        self._busy = [False] * size
        self._locks = [threading.Lock() for _ in range(size)]
        self._closed = False
        self._threads = [threading.Thread(target=self._slot, args=(i, warm), name=f"worker-slot-{i}", daemon=True)
                         for i in range(size)]
        for thread in self._threads:
            thread.start()

    # ------------------------------------------------------------------ public
    def submit(self, func: Callable[..., Any], /, *, on_progress: ProgressCallback | None = None,
               on_start: Callable[[], None] | None = None, **kwargs: Any) -> Task:
        """Queue ``func(ctx, **kwargs)``; ``on_progress(done, total, message)`` and ``on_start()``
        are called on a pool thread."""
        if self._closed:
            raise RuntimeError("the worker pool is closed")
        task = Task(func, kwargs, on_progress, on_start)
        self._queue.put(task)
        return task

    def cancel(self, task: Task) -> None:
        """Cancel ``task`` (see the module doc); returns at once."""
        task.cancel_requested = True

    def status(self) -> dict[str, int]:
        """``{"size", "ready", "busy", "queued"}``: workers started, workers running a task, tasks waiting."""
        ready = sum(1 for w in self._workers if w is not None and w.alive())
        return {"size": self.size, "ready": ready, "busy": sum(self._busy), "queued": self._queue.qsize()}

    def wait_ready(self, timeout: float = 120.0) -> bool:
        """Wait until every worker has started; whether they all did in time."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.status()["ready"] == self.size:
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        """Stop the workers; tasks still queued are cancelled, running ones killed."""
        self._closed = True
        while True:
            try:
                task = self._queue.get_nowait()
            except queue.Empty:
                break
            if task is not None:
                self._finish(task, "cancelled", exc=TaskCancelled("the worker pool was closed"))
        for _ in self._threads:
            self._queue.put(None)
        for thread in self._threads:
            thread.join(self.cancel_grace + 10)
        for worker in self._workers:
            if worker is not None:
                worker.kill()

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --------------------------------------------------------------- internals
    def _worker(self, i: int) -> _Worker:
        """Slot ``i``'s worker, started if there is none (or it died)."""
        with self._locks[i]:
            worker = self._workers[i]
            if worker is None or not worker.alive():
                if worker is not None:
                    worker.kill()
                self._workers[i] = None
                worker = self._workers[i] = _Worker(self._ctx, self.nice, self.start_timeout, self.warmup,
                                                             self.threads)
            return worker

    def _slot(self, i: int, warm: bool) -> None:
        if warm:
            try:
                self._worker(i)
            except WorkerCrashed:
                pass  # retried with the first task
        while True:
            task = self._queue.get()
            if task is None or self._closed:
                if task is not None:
                    self._finish(task, "cancelled", exc=TaskCancelled("the worker pool was closed"))
                worker = self._workers[i]
                if worker is not None:
                    worker.close()
                    self._workers[i] = None
                return
            if task.cancel_requested:
                self._finish(task, "cancelled", exc=TaskCancelled("cancelled before it started"))
                continue
            self._busy[i] = True
            try:
                self._run(i, task)
            finally:
                self._busy[i] = False

    def _run(self, i: int, task: Task) -> None:
        try:
            worker = self._worker(i)
        except WorkerCrashed as exc:
            self._finish(task, "failed", exc=exc)
            return
        worker.stop.clear()
        try:
            worker.conn.send((task.func, task.kwargs))
        except Exception as exc:  # not picklable
            self._finish(task, "failed", exc=TaskFailed(type(exc).__name__, f"cannot send the task: {exc}"))
            return
        task.state = "running"
        if task.on_start:
            task.on_start()
        deadline: float | None = None
        while True:
            if self._closed:
                worker.kill()
                self._workers[i] = None
                self._finish(task, "cancelled", exc=TaskCancelled("the worker pool was closed"))
                return
            if task.cancel_requested and deadline is None:
                worker.stop.set()
                deadline = time.monotonic() + self.cancel_grace
            if deadline is not None and time.monotonic() > deadline:
                worker.kill()
                self._workers[i] = None
                self._finish(task, "cancelled", exc=TaskCancelled("cancelled while running (worker restarted)"))
                self._respawn(i)
                return
            try:
                if not worker.conn.poll(0.05):
                    if worker.alive():
                        continue
                    raise EOFError
                message = worker.conn.recv()
            except (EOFError, OSError):
                how = exit_description(worker.process)
                worker.kill()
                self._workers[i] = None
                self._finish(task, "failed", exc=WorkerCrashed(f"the worker process died ({how})"))
                self._respawn(i)
                return
            kind = message[0]
            if kind == "progress":
                if task.on_progress:
                    try:
                        task.on_progress(*message[1:])
                    except Exception:  # a reporting problem must not lose the task
                        traceback.print_exc()
            elif kind == "done":
                self._finish(task, "cancelled" if task.cancel_requested else "done", result=message[1])
                return
            elif kind == "error":
                self._finish(task, "failed", exc=TaskFailed(*message[1:]))
                return

    def _respawn(self, i: int) -> None:
        """Start a replacement worker in the background, so the next task need not wait."""
        if self._closed:
            return

        def start() -> None:
            try:
                self._worker(i)
            except WorkerCrashed:
                pass

        threading.Thread(target=start, daemon=True, name=f"worker-respawn-{i}").start()

    @staticmethod
    def _finish(task: Task, state: str, *, result: Any = None, exc: BaseException | None = None) -> None:
        task.state = state
        if task.future.done():
            return
        if exc is not None:
            task.future.set_exception(exc)
        else:
            task.future.set_result(result)
