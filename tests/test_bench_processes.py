"""The local process backend's scheduling: one queue, longest tasks first, this process taking
tasks too, a spawned worker fed only once ready, every task one outcome even when the pool
breaks."""

from __future__ import annotations

import os
import threading
from concurrent.futures import Future
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.bench import Protocol
from glk_env.bench import processes as processes_module
from glk_env.bench.processes import ProcessBackend, TaskQueue, _work_here
from glk_env.bench.runner import SerialBackend, _longest_first, run_bench
from glk_env.bench.tasks import BenchTask, TaskOutcome, plan_tasks


def _task(name: str, size: int, index: int = 0) -> BenchTask:
    return BenchTask(f"/nowhere/{name}.csv", None, ("cv",), Protocol(), input_index=index,
                     fingerprint=((f"{name}.csv", size, 0),))


def _fake_run(task: BenchTask) -> TaskOutcome:
    return TaskOutcome(task, None, f"ran {task.path}", pid=os.getpid())


@given(st.lists(st.integers(0, 10**6), min_size=0, max_size=20),
       st.sets(st.integers(0, 19)))
@settings(max_examples=50, deadline=None)
def test_longest_first_is_by_size_then_input_order_without_the_cached(sizes, cached):
    tasks = [_task(f"r{i}", s, i) for i, s in enumerate(sizes)]
    order = _longest_first(tasks, cached)
    kept = [t for i, t in enumerate(tasks) if i not in cached]
    assert sorted(order, key=tasks.index) == kept  # each task not cached, once
    keys = [(-t.size_bytes, tasks.index(t)) for t in order]
    assert keys == sorted(keys)


def test_the_queue_gives_every_task_once_in_order_across_threads():
    tasks = [_task(f"r{i}", i) for i in range(400)]
    queue = TaskQueue(tasks)
    taken: list[list[BenchTask]] = [[] for _ in range(4)]

    def drain(out: list[BenchTask]) -> None:
        while (t := queue.take()) is not None:
            out.append(t)

    threads = [threading.Thread(target=drain, args=(out,)) for out in taken]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert sorted((t for out in taken for t in out), key=tasks.index) == tasks
    for out in taken:  # each thread took its tasks in queue order
        assert [tasks.index(t) for t in out] == sorted(tasks.index(t) for t in out)
    queue = TaskQueue(tasks)
    queue.close()
    assert queue.take() is None


def test_this_process_works_with_one_numba_thread(monkeypatch):
    import numba

    monkeypatch.delenv("NUMBA_NUM_THREADS", raising=False)
    seen: list[int] = []
    monkeypatch.setattr(processes_module, "run_task",
                        lambda task: seen.append(numba.get_num_threads()) or _fake_run(task))
    queue = TaskQueue([_task("a", 2), _task("b", 1)])
    put: list[Any] = []
    before = numba.get_num_threads()
    th = threading.Thread(target=_work_here, args=(queue.take, put.append))
    th.start()
    th.join()
    assert seen == [1, 1] and [o.task.path for o in put] == ["/nowhere/a.csv", "/nowhere/b.csv"]
    assert numba.get_num_threads() == before  # the caller's own setting is untouched


class _InlinePool:
    """A pool that runs each call at once in this process and records what it was given."""

    def __init__(self, broken_after: int | None = None) -> None:
        self.calls: list[str] = []
        self.broken_after = broken_after

    def submit(self, fn: Any, *args: Any) -> Future[Any]:
        if self.broken_after is not None and len(self.calls) >= self.broken_after:
            raise BrokenProcessPool("a worker was killed")
        self.calls.append(fn.__name__ if not args else args[0].path)
        fut: Future[Any] = Future()
        fut.set_result(fn(*args) if not args else _fake_run(args[0]))
        return fut

    def shutdown(self, wait: bool, cancel_futures: bool) -> None:
        return None


def test_spawned_workers_report_ready_then_take_tasks_in_queue_order():
    backend = ProcessBackend(3, in_parent=False)
    backend._pool = pool = _InlinePool()
    tasks = [_task(f"r{i}", 10 - i) for i in range(5)]
    outcomes = list(backend.imap(tasks))
    backend.close()
    assert pool.calls == ["_ready"] * 3 + [t.path for t in tasks]
    assert sorted(o.task.path for o in outcomes) == sorted(t.path for t in tasks)


def test_a_broken_pool_still_gives_every_task_an_outcome():
    backend = ProcessBackend(2, in_parent=False)
    backend._pool = _InlinePool(broken_after=3)  # ready x2, one task, then broken
    tasks = [_task(f"r{i}", 1) for i in range(4)]
    outcomes = list(backend.imap(tasks))
    backend.close()
    assert sorted(o.task.path for o in outcomes) == sorted(t.path for t in tasks)
    died = [o for o in outcomes if "worker running it died" in (o.error or "")]
    assert len(died) == 3 and all("BrokenProcessPool" in o.error for o in died)


def test_one_worker_in_parent_runs_here_without_a_pool(monkeypatch):
    monkeypatch.setattr(processes_module, "run_task", _fake_run)
    backend = ProcessBackend(1)
    backend.start()
    assert backend.spawned == 0 and backend._pool is None
    outcomes = list(backend.imap([_task("a", 1), _task("b", 1)]))
    backend.close()
    assert {o.pid for o in outcomes} == {os.getpid()} and len(outcomes) == 2


def test_a_pool_with_this_process_gives_the_serial_results(tmp_path):
    from glk_env.cli.synth import main

    assert main(["--out", str(tmp_path), "--count", "3", "--duration", "10", "--fps", "10"]) == 0
    tasks = plan_tasks([(p, None) for p in sorted(tmp_path.glob("*.csv"))], ["cv", "ls-idm"],
                       Protocol(duration_s=3.0), fps=10.0, shard_s=1.0)
    serial = run_bench(tasks, SerialBackend())
    both = run_bench(tasks, ProcessBackend(2))
    assert both.ran == len(tasks) == 9 and not both.failures
    pids = {pid for pid, _, _ in both.spans}
    assert 1 <= len(pids) <= 2 and len(both.spans) == len(tasks)
    for a, b in zip(serial.results, both.results, strict=True):
        assert a.record["n_predictions"] == b.record["n_predictions"] > 0
        for name in a.models:
            for f in ("errors", "nll", "mode_level"):
                assert np.array_equal(getattr(a.models[name], f), getattr(b.models[name], f),
                                      equal_nan=True), (name, f)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        ProcessBackend(0)
