"""The local process backend of glk-bench: this process and `workers - 1` spawned ones take
tasks from one queue.

Why this process works too (measured, `docs/benchmarks.md`): a spawned worker pays a start-up
before its first task that a serial run does not pay again, a new interpreter, glk-env's
imports (~1.5 s CPU) and numba's typing registry and on-disk cache loads on its first call
(~1 s CPU), while this process, which has imported glk-env already, would only wait for
results. On N cores, N - 1 spawned workers and this one keep N cores busy and pay N - 1
start-ups instead of N.

Scheduling: one queue in the order given (the runner gives the longest tasks first), from
which every worker takes its next task when it is free, so the last tasks to finish are short
ones and the workers finish close together. A spawned worker first reports ready (its imports
done) and only then gets a task, so a worker still starting never holds a task that a free
one could run.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future
from queue import SimpleQueue
from typing import Any

from glk_env.bench.tasks import BenchTask, TaskOutcome, run_task

__all__ = ["ProcessBackend", "TaskQueue"]

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "NUMBA_NUM_THREADS")


@contextlib.contextmanager
def _one_thread_per_worker() -> Iterator[None]:
    """Environment for spawning workers: one BLAS / OpenMP / numba thread each (as Ray does
    for its tasks), so N workers on N cores do not each start a pool of N threads. Variables
    the user set are kept."""
    unset = [v for v in _THREAD_VARS if v not in os.environ]
    os.environ.update(dict.fromkeys(unset, "1"))
    try:
        yield
    finally:
        for v in unset:
            os.environ.pop(v, None)


def died(task: BenchTask, exc: BaseException) -> TaskOutcome:
    """The outcome of a task whose worker died (or could not take it)."""
    return TaskOutcome(task, None, f"the worker running it died ({type(exc).__name__}: {exc})")


class TaskQueue:
    """The tasks still to run, taken in the given order by several threads; `close` empties it."""

    def __init__(self, tasks: Sequence[BenchTask]) -> None:
        self._todo = deque(tasks)
        self._lock = threading.Lock()

    def take(self) -> BenchTask | None:
        """The next task, or None when there is none left."""
        with self._lock:
            return self._todo.popleft() if self._todo else None

    def close(self) -> None:
        """Drop what is left (nobody takes it any more)."""
        with self._lock:
            self._todo.clear()


def _ready() -> int:
    """Run in a spawned worker before its first task: glk-env's imports (the ones `run_task`
    makes on its first call too); returns the worker's pid."""
    import glk_env.bench.protocol
    import glk_env.data.io  # noqa: F401

    return os.getpid()


def _work_here(take: Callable[[], BenchTask | None], put: Callable[[Any], None]) -> None:
    """This process's share: tasks from the queue until it is empty, with one numba thread
    (as a spawned worker has) unless the user set NUMBA_NUM_THREADS."""
    if "NUMBA_NUM_THREADS" not in os.environ:
        import numba

        numba.set_num_threads(1)  # thread-local: this thread's parallel kernels only
    while (task := take()) is not None:
        try:
            outcome = run_task(task)  # catches what a bad recording or model raises
        except BaseException as exc:
            put(died(task, exc))
            raise
        put(outcome)


class ProcessBackend:
    """`workers` local processes: this one and `workers - 1` spawned ones ("spawn": each
    loads only its own recordings), all taking tasks from one queue.

    Args:
        workers: processes that run tasks (>= 1).
        context: the multiprocessing start method of the spawned workers.
        in_parent: this process runs tasks too (default; it would otherwise idle). False:
            `workers` spawned workers and this process only collects (a task that crashes
            the interpreter, not just raises, then cannot take the run down).
    """

    name = "processes"

    def __init__(self, workers: int, context: str = "spawn", in_parent: bool = True) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers!r}")
        self.workers = workers
        self.context = context
        self.in_parent = in_parent
        self._pool: Any = None
        self._queue: TaskQueue | None = None
        self._local: threading.Thread | None = None

    @property
    def spawned(self) -> int:
        """Number of spawned worker processes."""
        return self.workers - 1 if self.in_parent else self.workers

    def start(self) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        if self.spawned:
            self._pool = ProcessPoolExecutor(
                self.spawned, mp_context=multiprocessing.get_context(self.context))

    def imap(self, tasks: Sequence[BenchTask]) -> Iterator[TaskOutcome]:
        """The outcomes of `tasks` as they finish (each task once)."""
        self._queue = queue = TaskQueue(tasks)
        arrived: SimpleQueue[Any] = SimpleQueue()  # outcomes here, futures of the pool
        running: dict[Future[Any], BenchTask | None] = {}
        with _one_thread_per_worker():  # the workers are spawned on submit, with this env
            for _ in range(self.spawned):
                if not self._submit(_ready, None, running, arrived):
                    self._feed(queue, running, arrived)
        if self.in_parent:
            self._local = threading.Thread(target=_work_here, args=(queue.take, arrived.put),
                                           name="glk-bench-parent-worker", daemon=True)
            self._local.start()
        left = len(tasks)
        while left:
            item = arrived.get()
            if isinstance(item, Future):
                task = running.pop(item)
                self._feed(queue, running, arrived)  # the worker that finished takes the next
                if task is None:
                    continue  # a worker reported ready (or died starting: its tasks will say)
                try:
                    item = item.result()
                except Exception as exc:  # BrokenProcessPool: a worker was killed (e.g. OOM)
                    item = died(task, exc)
            left -= 1
            yield item

    def _feed(self, queue: TaskQueue, running: dict[Future[Any], BenchTask | None],
              arrived: SimpleQueue[Any]) -> None:
        """Submit the next task; when the pool is broken, report it and (without this process
        taking tasks) the next ones, so that every task gets an outcome."""
        while (task := queue.take()) is not None:
            if self._submit(run_task, task, running, arrived) or self.in_parent:
                return

    def _submit(self, fn: Callable[..., Any], task: BenchTask | None,
                running: dict[Future[Any], BenchTask | None], arrived: SimpleQueue[Any]) -> bool:
        """Submit `fn` (with `task` unless None); False when the pool refused it."""
        try:
            fut = self._pool.submit(fn) if task is None else self._pool.submit(fn, task)
        except Exception as exc:  # the pool broke: the task is reported, the others go on
            if task is not None:
                arrived.put(died(task, exc))
            return False
        running[fut] = task
        fut.add_done_callback(arrived.put)
        return True

    def close(self) -> None:
        if self._queue is not None:
            self._queue.close()  # nothing new for this process's thread
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._local is not None:
            self._local.join()  # its current task (none after a whole run)
            self._local = None
