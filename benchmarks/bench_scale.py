"""glk-bench scaled out: serial against a 2-process pool and a local Ray instance (2 CPUs).

The same tasks (one per synthetic recording, `glk-synth --count 16` style: seeds 0..15,
100 s each at 10 fps, the paper's five models; serial ~45 s on a quiet 2-core machine, a
workload where the workers' start-up is small beside the work) run serially, on
`ProcessBackend(2)`, on `ProcessBackend(2, in_parent=False)` and on `RayBackend(num_cpus=2)`,
back to back, `REPEATS` times; each figure is the median over the repeats of the ratio
measured within one repeat.

- serial: in this process, after a warm-up evaluation of a short recording (imports done,
  numba kernels loaded, or compiled into the cache on a fresh clone), so it is the work alone.
- workers_2: what `glk-bench --workers 2` runs: this process and one spawned worker take
  tasks from one queue. The spawned worker's start-up (process, imports, numba cache loads)
  is inside the time, as a user pays it: speedup = serial / (startup_s + wall_s).
- workers_2_spawned: two spawned workers while this process only collects (the pool before
  this process took tasks; `in_parent=False`), measured beside it, same definition.
- ray_local: a fresh local instance per repeat; its start-up (ray.init and its worker
  processes, `startup_s`) and shutdown (`close_s`) are reported apart, as the target asks;
  glk-env's imports in the Ray workers stay inside wall_s. speedup = serial / wall_s, and
  `speedup_incl_startup` beside it.
- workers_2.fresh_process: `ProcessBackend(2)` once more from a fresh interpreter (as the
  glk-bench command is: its own imports done before the clock starts, its first task
  loading numba's cache), against the median serial time: the pool does not owe its speed
  to a parent the serial runs warmed.

`timeline` says where the parallel time went (from the tasks' own clocks): `first_start_s`,
s until the last worker started its first task (start-up and imports); `utilisation`, busy
worker time over workers x wall; `tail_s`, s a worker idled at the end (load imbalance).
Peak RSS of every worker is compared with that of a fresh process that runs one task (a
single-recording run). This process's own peak (ru_maxrss: the lifetime peak, which the
synthesis and the serial runs set) says nothing about its pool share, so the parent's peak
comes from the fresh-process run.

Run: `python benchmarks/run.py --json OUT.json --only bench_scale [--quick]`, or this file
(`--quick`: 8 recordings of 30 s, one repeat). On a machine shared with other jobs the
speedups come out low, since the 2 workers compete for the cores: `load_avg_1min` is recorded
before and after every repeat.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any

__all__ = ["run"]

FPS = 10.0
FULL = {"recordings": 16, "recording_s": 100.0, "repeats": 3}
QUICK = {"recordings": 8, "recording_s": 30.0, "repeats": 1}


def _records(results: list[Any]) -> list[Any]:
    def strip(doc: Any) -> Any:
        if isinstance(doc, dict):
            return {k: strip(v) for k, v in doc.items() if k not in ("predict_s", "observe_s")}
        return [strip(v) for v in doc] if isinstance(doc, list) else doc

    return [json.loads(json.dumps(strip(r.record), default=str)) for r in results]


def _single_task_rss(task: Any) -> int:
    """Peak RSS (bytes) of a fresh process that runs one task: a single-recording run."""
    code = (
        "import pickle, sys\n"
        "from glk_env.bench.tasks import run_task\n"
        "out = run_task(pickle.loads(sys.stdin.buffer.read()))\n"
        "assert out.ok, out.error\n"
        "print(out.peak_rss_bytes)\n"
    )
    import pickle

    done = subprocess.run([sys.executable, "-c", code], input=pickle.dumps(task),
                          capture_output=True, check=True)
    return int(done.stdout.decode().split()[-1])


def _fresh_pool_run(tasks: list[Any]) -> dict[str, Any]:
    """`ProcessBackend(2)` over `tasks` in a fresh interpreter: its wall s (start-up
    included), the parent's pid and every process's peak RSS (bytes)."""
    code = (
        "import json, os, pickle, sys\n"
        "from glk_env.bench.processes import ProcessBackend\n"
        "from glk_env.bench.runner import run_bench\n"
        "from glk_env.bench.tasks import peak_rss_bytes\n"
        "if __name__ == '__main__':\n"
        "    run = run_bench(pickle.loads(sys.stdin.buffer.read()), ProcessBackend(2))\n"
        "    assert not run.failures, run.failures\n"
        "    rss = {**run.peak_rss_bytes, os.getpid(): peak_rss_bytes()}\n"
        "    print(json.dumps({'wall_s': run.startup_s + run.wall_s, 'parent': os.getpid(),\n"
        "                      'rss': {str(k): v for k, v in rss.items()}}))\n"
    )
    import pickle

    done = subprocess.run([sys.executable, "-c", code], input=pickle.dumps(tasks),
                          capture_output=True, check=True)
    return dict(json.loads(done.stdout.decode().strip().splitlines()[-1]))


def _load() -> float | None:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def _timeline(run: Any) -> dict[str, Any]:
    t = run.timeline()
    return {k: t[k] for k in ("first_start_s", "utilisation", "tail_s")}


def _pool_figures(serial: Any, pool: Any) -> dict[str, Any]:
    """The spawned workers' RSS only: this process's is its lifetime peak (module docstring)."""
    rss = {k: v for k, v in pool.peak_rss_bytes.items() if k != os.getpid()}
    return {"startup_s": pool.startup_s, "wall_s": pool.wall_s, "close_s": pool.close_s,
            "speedup": serial.wall_s / (pool.startup_s + pool.wall_s),
            "timeline": _timeline(pool), "rss": rss}


def _repeat(tasks: list[Any]) -> dict[str, Any]:
    """One serial / pool / Ray round, back to back."""
    from glk_env.bench.runner import ProcessBackend, RayBackend, SerialBackend, run_bench

    load_before = _load()
    serial = run_bench(tasks, SerialBackend())
    pool = run_bench(tasks, ProcessBackend(2))
    spawned = run_bench(tasks, ProcessBackend(2, in_parent=False))
    try:
        ray_run = run_bench(tasks, RayBackend(num_cpus=2))
    except RuntimeError as exc:  # e.g. the raylet did not come up in time on a loaded machine
        ray_run = None
        ray_error = str(exc)
    same = _records(serial.results) == _records(pool.results) == _records(spawned.results)
    pools = {"workers_2": _pool_figures(serial, pool),
             "workers_2_spawned": _pool_figures(serial, spawned)}
    if ray_run is None:
        return {"load_avg_1min": [load_before, _load()], "identical_results": same,
                "models": sorted(serial.results[0].record["models"]),
                "serial_s": serial.wall_s, **pools, "ray_local": {"error": ray_error}}
    same = same and _records(serial.results) == _records(ray_run.results)
    return {
        "load_avg_1min": [load_before, _load()],
        "identical_results": same,
        "models": sorted(serial.results[0].record["models"]),
        "serial_s": serial.wall_s,
        **pools,
        "ray_local": {"startup_s": ray_run.startup_s, "wall_s": ray_run.wall_s,
                      "close_s": ray_run.close_s, "speedup": serial.wall_s / ray_run.wall_s,
                      "speedup_incl_startup": serial.wall_s / (
                          ray_run.startup_s + ray_run.wall_s + ray_run.close_s),
                      "timeline": _timeline(ray_run), "rss": ray_run.peak_rss_bytes},
    }


def _summary(rounds: list[dict[str, Any]], backend: str, single: int) -> dict[str, Any]:
    """Medians over the rounds of one backend's figures, with the per-round values."""
    mb = 2.0**20
    parts = [r[backend] for r in rounds if "error" not in r[backend]]
    if not parts:
        return {"errors": [r[backend]["error"] for r in rounds]}
    keys = [k for k in parts[0] if k not in ("timeline", "rss")]
    out: dict[str, Any] = {k: statistics.median(p[k] for p in parts) for k in keys}
    out["per_repeat"] = {k: [p[k] for p in parts] for k in keys}
    out["timeline_per_repeat"] = [p["timeline"] for p in parts]
    rss = sorted(v for p in parts for v in p["rss"].values())
    out["peak_rss_mb_per_worker"] = [v / mb for v in rss]
    out["peak_rss_ratio"] = max(rss) / single if rss else None  # None: the parent ran all
    return out


def measure(paths: list[str], warm: str, repeats: int) -> dict[str, Any]:
    """The figures over the recordings `paths` (10 fps CSVs) after a warm-up run of `warm`:
    the `bench_scale` document without the sizes (see the module docstring)."""
    from glk_env.bench.protocol import Protocol
    from glk_env.bench.runner import SerialBackend, run_bench
    from glk_env.bench.tasks import plan_tasks

    tasks = plan_tasks([(p, None) for p in paths], None, Protocol(), fps=FPS)
    run_bench(plan_tasks([(warm, None)], None, Protocol(), fps=FPS), SerialBackend())
    rounds = [_repeat(tasks) for _ in range(repeats)]
    single = _single_task_rss(tasks[0])
    fresh = _fresh_pool_run(tasks)
    pool = _summary(rounds, "workers_2", single)
    serial_s = statistics.median(r["serial_s"] for r in rounds)
    fresh_rss = list(fresh["rss"].values())
    pool["fresh_process"] = {
        "wall_s": fresh["wall_s"], "speedup": serial_s / fresh["wall_s"],
        "parent_peak_rss_mb": fresh["rss"][str(fresh["parent"])] / 2.0**20,
        "peak_rss_ratio": max(fresh_rss) / single}
    pool["peak_rss_ratio"] = max(r for r in (pool["peak_rss_ratio"],
                                             pool["fresh_process"]["peak_rss_ratio"])
                                 if r is not None)
    spawned = _summary(rounds, "workers_2_spawned", single)
    ray_local = _summary(rounds, "ray_local", single)
    return {
        "models": rounds[0]["models"],
        "load_avg_1min": [r["load_avg_1min"] for r in rounds],
        "identical_results": all(r["identical_results"] for r in rounds),
        "serial_s": serial_s,
        "serial_s_per_repeat": [r["serial_s"] for r in rounds],
        "single_recording_peak_rss_mb": single / 2.0**20,
        "workers_2": {**pool, "target_speedup": 1.7, "target_peak_rss_ratio": 1.2},
        "workers_2_spawned": spawned,
        "ray_local": {**ray_local, "num_cpus": 2, "target_speedup": 1.5},
    }


def run(quick: bool = False) -> dict[str, Any]:
    """Measure; returns `{"bench_scale": {...}}` (see the module docstring)."""
    from glk_env.data.synthetic import generate_default

    size = QUICK if quick else FULL
    with tempfile.TemporaryDirectory(prefix="glk-bench-scale-") as tmp:
        paths = [str(generate_default(tmp, seed=s, duration_s=size["recording_s"], fps=FPS,
                                      name=f"intersection_s{s:03d}")[0])
                 for s in range(size["recordings"])]
        warm = str(generate_default(tmp, seed=999, duration_s=10.0, fps=FPS, name="warmup")[0])
        figures = measure(paths, warm, size["repeats"])
    return {"bench_scale": {"recordings": size["recordings"], "recording_s": size["recording_s"],
                            "fps": FPS, "repeats": size["repeats"], **figures}}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    tic = time.perf_counter()
    print(json.dumps(run(quick=args.quick), indent=2))
    print(f"{time.perf_counter() - tic:.0f} s", file=sys.stderr)
