"""Run bench tasks serially, on a local process pool or on Ray, and merge their results.

    backend = make_backend(workers=2)                  # or make_backend(ray_address="auto")
    run = run_bench(tasks, backend, TaskCache(out / "tasks"), progress=True)
    run.results   # one BenchResult per recording that finished, in input order
    run.failures  # [{"recording", "path", "task", "stage", "error"}]

Every backend calls the same `glk_env.bench.tasks.run_task` on the same `BenchTask` records
and yields `TaskOutcome`s as they finish; results are put back in task order and time shards
merged by `merge_shards`, so the numbers do not depend on the backend or the number of
workers. Each finished task is written to the cache as soon as it arrives: an interrupted or
partly failed run keeps everything computed, and a rerun only computes what is missing.
The local pool (`glk_env.bench.processes.ProcessBackend`) runs tasks in this process and in
`workers - 1` spawned ones, from one queue ordered longest first.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from tqdm.auto import tqdm

from glk_env.bench.cache import TaskCache
from glk_env.bench.merge import merge_shards
from glk_env.bench.processes import ProcessBackend, died
from glk_env.bench.protocol import BenchResult
from glk_env.bench.tasks import BenchTask, TaskOutcome, peak_rss_bytes, run_task

__all__ = [
    "BenchRun",
    "ProcessBackend",
    "RayBackend",
    "SerialBackend",
    "make_backend",
    "run_bench",
]


class SerialBackend:
    """Tasks one after another in this process."""

    name = "serial"

    def __init__(self) -> None:
        self.workers = 1

    def start(self) -> None:
        return None

    def imap(self, tasks: Sequence[BenchTask]) -> Iterator[TaskOutcome]:
        for task in tasks:
            yield run_task(task)

    def close(self) -> None:
        return None


class RayBackend:
    """Ray tasks (one CPU each): on the cluster at `address`, or a local instance.

    Args:
        address: a Ray address ("auto", "HOST:6379", "ray://HOST:10001"); None starts a
            local instance with `num_cpus` CPUs (default: all). An instance already started
            in this process (`ray.init`) is used as it is and left running.
    """

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        self.address = address
        self.num_cpus = num_cpus
        self.workers = num_cpus or 0
        self._owned = False

    def start(self) -> None:
        try:
            import ray
        except ImportError:
            raise RuntimeError("--ray needs Ray: pip install 'glk-env[ray]'") from None
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if self.address is None:
                kwargs["num_cpus"] = self.num_cpus
            ray.init(address=self.address, **kwargs)
            self._owned = True
        self.workers = int(ray.cluster_resources().get("CPU", 1))
        # ray.init returns before its worker processes are up; one short task per CPU waits
        # for them, so start-up is Ray's own. The task is a local function: Ray ships it by
        # value, so the workers do not import glk-env for it (those imports stay in the
        # tasks' time, as in a process pool)
        def pause(seconds: float) -> int:
            import os
            import time

            time.sleep(seconds)
            return os.getpid()

        remote = ray.remote(num_cpus=1, max_retries=0)(pause)
        ray.get([remote.remote(0.2) for _ in range(self.workers)])

    def imap(self, tasks: Sequence[BenchTask]) -> Iterator[TaskOutcome]:
        import ray

        remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
        refs = {remote.remote(t): t for t in tasks}
        pending = list(refs)
        while pending:  # in batches: one ray.wait per result is quadratic in the task count
            done, pending = ray.wait(pending, num_returns=min(len(pending), 64), timeout=0.5)
            for ref in done:
                try:
                    yield ray.get(ref)
                except Exception as exc:  # the worker process died
                    yield died(refs[ref], exc)

    def close(self) -> None:
        if self._owned:
            import ray

            ray.shutdown()
            self._owned = False


Backend = SerialBackend | ProcessBackend | RayBackend


def make_backend(workers: int = 1, ray_address: str | None = None, ray: bool = False) -> Backend:
    """Ray when `ray` (at `ray_address`, else local with `workers` CPUs when > 1), a process
    pool of `workers` processes (this one among them) when `workers` > 1, else serial."""
    if ray:
        return RayBackend(ray_address, workers if workers > 1 and ray_address is None else None)
    return ProcessBackend(workers) if workers > 1 else SerialBackend()


@dataclass
class BenchRun:
    """What a run did.

    Attributes:
        results: one `BenchResult` per recording whose every task finished, input order.
        failures: `{"recording", "path", "task", "stage", "error"}` per failed task.
        tasks, ran, cached: numbers of tasks planned, computed now, read from the cache.
        backend, workers: where they ran.
        startup_s: s to start the backend (pool or Ray instance), apart from wall_s.
        wall_s: s from the first task submitted to the last result.
        peak_rss_bytes: process id -> its peak RSS, bytes, for every process that ran a task.
        close_s: s to shut the backend down after the last result (apart from wall_s).
        spans: `(pid, start, end)` per task computed now, s after the first submission
            (each worker's clock): where the parallel time went (`timeline`).
    """

    results: list[BenchResult]
    failures: list[dict[str, Any]]
    tasks: int
    ran: int
    cached: int
    backend: str
    workers: int
    startup_s: float
    wall_s: float
    peak_rss_bytes: dict[int, int] = field(default_factory=dict)
    close_s: float = 0.0
    spans: list[tuple[int, float, float]] = field(default_factory=list)

    def timeline(self) -> dict[str, Any]:
        """Where the wall time went, from `spans`.

        `{"per_worker": {pid: {"tasks", "first_start_s", "busy_s", "last_end_s"}},
        "utilisation": sum(busy) / (workers wall), "first_start_s": the latest first start
        (worker start-up and imports: a task starts after them), "tail_s": wall minus the
        earliest last end (the time a worker idled at the end: load imbalance)}`.
        """
        per: dict[int, dict[str, Any]] = {}
        for pid, a, b in self.spans:
            w = per.setdefault(pid, {"tasks": 0, "first_start_s": a, "busy_s": 0.0,
                                     "last_end_s": b})
            w["tasks"] += 1
            w["busy_s"] += b - a
            w["first_start_s"] = min(w["first_start_s"], a)
            w["last_end_s"] = max(w["last_end_s"], b)
        if not per:
            return {"per_worker": {}, "utilisation": None, "first_start_s": None, "tail_s": None}
        busy = sum(w["busy_s"] for w in per.values())
        slots = max(self.workers, len(per))
        return {
            "per_worker": {str(k): v for k, v in sorted(per.items())},
            "utilisation": busy / (slots * self.wall_s) if self.wall_s > 0 else None,
            "first_start_s": max(w["first_start_s"] for w in per.values()),
            "tail_s": self.wall_s - min(w["last_end_s"] for w in per.values()),
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, without the results."""
        return {
            "backend": self.backend, "workers": self.workers, "tasks": self.tasks,
            "ran": self.ran, "cached": self.cached, "failed": self.failures,
            "startup_s": self.startup_s, "wall_s": self.wall_s, "close_s": self.close_s,
            "peak_rss_mb": {str(k): v / 2**20 for k, v in sorted(self.peak_rss_bytes.items())},
            "timeline": self.timeline(),
        }


def _failure(outcome: TaskOutcome) -> dict[str, Any]:
    t = outcome.task
    return {"recording": os.path.basename(t.path), "path": t.path, "task": t.label,
            "stage": outcome.stage, "error": outcome.error}


def _merge_in_order(tasks: Sequence[BenchTask], done: dict[int, BenchResult]) -> list[BenchResult]:
    """Per recording (input order), its shards merged in time order; incomplete ones left out."""
    groups: dict[int, list[int]] = {}
    for i, t in enumerate(tasks):
        groups.setdefault(t.input_index, []).append(i)
    out = []
    for _, idx in sorted(groups.items()):
        idx.sort(key=lambda i: tasks[i].shard_index)
        if all(i in done for i in idx):
            out.append(merge_shards([done[i] for i in idx]))
    return out


def _cached(tasks: Sequence[BenchTask], cache: TaskCache | None) -> dict[int, BenchResult]:
    """Task position -> its cached result, for the tasks the cache has."""
    done: dict[int, BenchResult] = {}
    for i, t in enumerate(tasks):
        hit = cache.load(t) if cache is not None else None
        if hit is not None:
            done[i] = hit
    return done


def _longest_first(tasks: Sequence[BenchTask], skip: Iterable[int]) -> list[BenchTask]:
    """The tasks not in `skip`, biggest input first (longest processing time first: the last
    tasks to finish are short ones, so workers idle less at the end; the merge restores the
    task order)."""
    position = {t: i for i, t in enumerate(tasks)}
    skipped = set(skip)
    return sorted((t for i, t in enumerate(tasks) if i not in skipped),
                  key=lambda t: (-t.size_bytes, position[t]))


@dataclass
class _Collected:
    """What the parent gathered from the outcomes as they arrived."""

    done: dict[int, BenchResult]
    failed: list[tuple[int, dict[str, Any]]] = field(default_factory=list)
    rss: dict[int, int] = field(default_factory=dict)
    spans: list[tuple[int, float, float]] = field(default_factory=list)

    def add(self, outcome: TaskOutcome, index: int, cache: TaskCache | None, t0: float,
            on_failure: Callable[[dict[str, Any]], None] | None) -> None:
        if outcome.pid:
            self.rss[outcome.pid] = max(self.rss.get(outcome.pid, 0), outcome.peak_rss_bytes)
            if outcome.finished:
                self.spans.append((outcome.pid, outcome.started - t0, outcome.finished - t0))
        if outcome.result is not None:
            if cache is not None:
                cache.save(outcome.task, outcome.result)
            self.done[index] = outcome.result
            return
        self.failed.append((index, _failure(outcome)))
        if on_failure is not None:
            on_failure(_failure(outcome))


def _start(backend: Backend) -> float:
    """Start the backend; s it took."""
    tic = time.perf_counter()
    try:
        backend.start()
    except Exception as exc:  # no pool or cluster: nothing can run
        raise RuntimeError(f"cannot start the {backend.name} backend "
                           f"({type(exc).__name__}: {exc})") from exc
    return time.perf_counter() - tic


def run_bench(
    tasks: Sequence[BenchTask],
    backend: Backend,
    cache: TaskCache | None = None,
    *,
    progress: bool = False,
    on_failure: Callable[[dict[str, Any]], None] | None = None,
) -> BenchRun:
    """Run the tasks not in `cache` on `backend` (one progress bar over all tasks).

    Args:
        tasks: from `plan_tasks` (each task once).
        backend: `make_backend(...)`; started and closed here.
        cache: where finished tasks are read from and written to; None: no cache.
        progress: draw the bar (on stderr).
        on_failure: called with each failure as it arrives (e.g. to print it).

    Raises:
        RuntimeError: when the backend cannot start (e.g. no Ray cluster at the address).
    """
    position = {t: i for i, t in enumerate(tasks)}
    if len(position) != len(tasks):
        raise ValueError("run_bench got the same task twice")
    got = _Collected(_cached(tasks, cache))
    cached = len(got.done)
    todo = _longest_first(tasks, got.done)
    from glk_env.bench.protocol import show_progress  # a bar only on a terminal (issue 18)

    bar = tqdm(total=len(tasks), initial=cached, desc="glk-bench", unit="task",
               disable=not show_progress(progress, sys.stderr), file=sys.stderr)
    startup = wall = close = 0.0
    try:
        startup = _start(backend) if todo else 0.0
        t0, tic = time.time(), time.perf_counter()
        for outcome in backend.imap(todo) if todo else ():
            got.add(outcome, position[outcome.task], cache, t0, on_failure)
            if not outcome.ok:
                bar.set_postfix(failed=len(got.failed))
            bar.update(1)
        wall = time.perf_counter() - tic  # to the last result: the shutdown is close_s
    finally:
        tic = time.perf_counter()
        backend.close()
        close = time.perf_counter() - tic
        bar.close()
    if isinstance(backend, SerialBackend) and todo:
        got.rss[os.getpid()] = peak_rss_bytes()
    failures = [f for _, f in sorted(got.failed, key=lambda pair: pair[0])]
    return BenchRun(_merge_in_order(tasks, got.done), failures, len(tasks), len(todo), cached,
                    backend.name, backend.workers, startup, wall, got.rss, close, got.spans)
