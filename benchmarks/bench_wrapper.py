"""Cost of `PredictionWrapper` on top of a highway-env step.

`run(quick)` steps a bare env and a wrapped env in lockstep (same seed, same actions, so the
two simulate the same traffic) and reports `overhead_ratio = wrapped step time / bare step
time - 1`, with the feature model "glk-cv" predicting every vehicle of the road and three
models ("cv", "ls-cv", "glk-cv") scored online. Steps are interleaved (bare, wrapped, bare,
...) so that load from other processes hits both alike; the per-env total over all steps is
compared. Times are process CPU times (`time.process_time`), robust to other processes' load.
`wrapper_parts_ms` splits the wrapper's own update per step (scene building, model predictions,
Kinematics slot selection, scoring) and `wrapper_only_ratio` = update time / bare step time.

Measured on this machine (2 shared cores, highway-fast-v0, ~1.6 ms of update a step against a
~25-30 ms bare step): the models' rollouts (`predict_ms` ~0.55) and their shared lane plan
(~0.25, inside `update_ms` only) dominate; the scene ~0.25, scoring ~0.35, slots ~0.09. The
parts run just after a highway-env step, with cold caches: a numpy or numba call costs several
times its warm cost there, so fewer calls count for more than fewer operations. The BLAS
thread setting of the run is recorded under `"blas_threads"` (`OPENBLAS_NUM_THREADS`).

Run: `.venv/bin/python benchmarks/bench_wrapper.py [--quick]`.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401
import numpy as np

from glk_env.wrappers.prediction import PredictionWrapper

__all__ = ["run"]

ENVS = ("highway-v0", "intersection-v0", "highway-fast-v0")  # the last: the env RL trains on
# steps per env in a full run: about 15 s of bare stepping each (highway-v0 steps take ~0.37 s,
# intersection-v0 ~0.1 s, highway-fast-v0 ~0.035 s), since the step time of one traffic
# situation varies by several % and a 40-step ratio of highway-fast-v0 moved by +-0.03
FULL_STEPS = {"highway-v0": 40, "intersection-v0": 120, "highway-fast-v0": 400}

# CPU time of this process: other engineers' jobs share the 2 cores, and wall time would
# charge their load to whichever env happened to be stepping
_clock = time.process_time


def _measure(env_id: str, steps: int, seed: int = 0) -> dict[str, Any]:
    bare = gym.make(env_id)
    wrapped = PredictionWrapper(
        gym.make(env_id), predictor="glk-cv", score=("cv", "ls-cv", "glk-cv"),
        horizons_s=(1.0, 2.0, 3.0),
    )
    spent: dict[str, float] = {"update": 0.0, "scene": 0.0, "predict": 0.0, "score": 0.0,
                               "slots": 0.0}

    def timed(key: str, fn: Any) -> Any:
        def inner(*args: Any, **kwargs: Any) -> Any:
            t0 = _clock()
            out = fn(*args, **kwargs)
            spent[key] += _clock() - t0
            return out

        return inner

    # instance-level instrumentation: each part of the wrapper's update, timed separately
    wrapped._update = timed("update", wrapped._update)  # type: ignore[method-assign]
    wrapped._scene_now = timed("scene", wrapped._scene_now)  # type: ignore[method-assign]
    wrapped._observed_slots = timed("slots", wrapped._observed_slots)  # type: ignore
    for model in wrapped._models.values():
        model.predict = timed("predict", model.predict)  # type: ignore[method-assign]
    if wrapped._scorer is not None:
        wrapped._scorer.step = timed("score", wrapped._scorer.step)  # type: ignore
    rng = np.random.default_rng(seed)
    t_bare = t_wrapped = 0.0
    done_steps = 0
    agents = []
    episode = 0
    while done_steps < steps:
        bare.reset(seed=seed + episode)
        wrapped.reset(seed=seed + episode)
        for key in spent:
            spent[key] = 0.0
        episode_steps = 0
        episode += 1
        for _ in range(steps - done_steps):
            action = int(rng.integers(bare.action_space.n))
            t0 = _clock()
            _, _, term_b, trunc_b, _ = bare.step(action)
            t1 = _clock()
            _, _, term_w, trunc_w, info = wrapped.step(action)
            t2 = _clock()
            t_bare += t1 - t0
            t_wrapped += t2 - t1
            done_steps += 1
            episode_steps += 1
            agents.append(wrapped.last_scene.num_agents)
            if term_b or trunc_b or term_w or trunc_w:
                break
    parts = {f"{k}_ms": 1e3 * v / max(episode_steps, 1) for k, v in spent.items()}
    bare.close()
    wrapped.close()
    return {
        "overhead_ratio": t_wrapped / t_bare - 1.0,
        "bare_step_ms": 1e3 * t_bare / done_steps,
        "wrapped_step_ms": 1e3 * t_wrapped / done_steps,
        "steps": done_steps,
        "mean_agents": float(np.mean(agents)),
        # per step of the last episode; "score" excludes the predictions it is handed
        "wrapper_parts_ms": parts,
        "wrapper_only_ratio": parts["update_ms"] / (1e3 * t_bare / done_steps),
        "info_models": sorted(info["prediction"]),
    }


def run(quick: bool = False) -> dict[str, Any]:
    """`{"wrapper": {env_id: {"overhead_ratio": ..., ...}}}` for highway-v0, intersection-v0
    and highway-fast-v0."""
    out: dict[str, Any] = {env_id: _measure(env_id, 8 if quick else FULL_STEPS[env_id])
                           for env_id in ENVS}
    for entry in out.values():
        entry["blas_threads"] = os.environ.get("OPENBLAS_NUM_THREADS", "default")
    return {"wrapper": out}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    print(json.dumps(run(parser.parse_args().quick), indent=2))
