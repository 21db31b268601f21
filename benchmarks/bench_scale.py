"""glk-bench scaled out: serial against a 2-process pool and a local Ray instance (2 CPUs).

The same tasks (one per synthetic recording, `glk-synth --count 8` style: seeds 0..7 at
10 fps, the paper's five models) run three times in this process: serially, on
`ProcessBackend(2)` (spawned workers; their start-up and imports are inside the wall time, as a
user pays them), and on `RayBackend(num_cpus=2)` (the instance's start-up reported apart, as
`startup_s`). The speedups are serial wall time over each. Peak RSS of every worker is compared
with that of a fresh process that runs one task (a single-recording run).

Run: `python benchmarks/run.py --json OUT.json --only bench_scale [--quick]`, or this file.
On a machine shared with other jobs the speedups come out low: the 2 workers compete for the
cores (`load_avg_1min` is recorded beside the figures).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from typing import Any

__all__ = ["run"]

RECORDINGS = 8
FPS = 10.0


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


def _timed(tasks: list[Any], backend: Any) -> Any:
    from glk_env.bench.runner import run_bench

    return run_bench(tasks, backend)


def run(quick: bool = False) -> dict[str, Any]:
    """Measure; returns `{"bench_scale": {...}}` (see the module docstring)."""
    from glk_env.bench.protocol import Protocol
    from glk_env.bench.runner import ProcessBackend, RayBackend, SerialBackend
    from glk_env.bench.tasks import plan_tasks
    from glk_env.data.synthetic import generate_default

    duration = 30.0 if quick else 60.0
    with tempfile.TemporaryDirectory(prefix="glk-bench-scale-") as tmp:
        paths = [generate_default(tmp, seed=s, duration_s=duration, fps=FPS,
                                  name=f"intersection_s{s:03d}")[0] for s in range(RECORDINGS)]
        tasks = plan_tasks([(p, None) for p in paths], None, Protocol(), fps=FPS)
        serial = _timed(tasks, SerialBackend())
        pool = _timed(tasks, ProcessBackend(2))
        ray_run = _timed(tasks, RayBackend(num_cpus=2))
        single = _single_task_rss(tasks[0])
    same = _records(serial.results) == _records(pool.results) == _records(ray_run.results)
    worker_rss = sorted(pool.peak_rss_bytes.values())
    ray_rss = sorted(ray_run.peak_rss_bytes.values())
    mb = 2.0**20
    return {"bench_scale": {
        "recordings": RECORDINGS,
        "recording_s": duration,
        "fps": FPS,
        "models": sorted(serial.results[0].record["models"]),
        "load_avg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "identical_results": same,
        "serial_s": serial.wall_s,
        "single_recording_peak_rss_mb": single / mb,
        "workers_2": {
            "wall_s": pool.wall_s,
            "speedup": serial.wall_s / pool.wall_s,
            "target_speedup": 1.7,
            "peak_rss_mb_per_worker": [v / mb for v in worker_rss],
            "peak_rss_ratio": max(worker_rss) / single,
            "target_peak_rss_ratio": 1.2,
        },
        "ray_local": {
            "num_cpus": 2,
            "startup_s": ray_run.startup_s,
            "wall_s": ray_run.wall_s,
            "speedup": serial.wall_s / ray_run.wall_s,
            "target_speedup": 1.5,
            "peak_rss_mb_per_worker": [v / mb for v in ray_rss],
            "peak_rss_ratio": max(ray_rss) / single,
        },
    }}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    tic = time.perf_counter()
    print(json.dumps(run(quick=args.quick), indent=2))
    print(f"{time.perf_counter() - tic:.0f} s", file=sys.stderr)
