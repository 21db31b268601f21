"""Inference speed of the learned predictor beside glk-cv, at the same N and horizon.

`run(quick)` returns a JSON-ready dict; `benchmarks/run.py` merges it into the report.

Set-up: the scene of `bench_predictors.curved_scene` (N agents on 20 concentric circular
lanes), given 3.5 s of constant-velocity history at 0.1 s so the network reads a full
track; horizon 6 s at dt = 0.1 s (60 steps), the shipped checkpoint on the CPU with the
predictor's default of one torch thread (recorded). Figures per N:

- `seconds`: best wall time of `predict` (features, network, interpolation, covariances).
- `agent_steps_per_s`: N x 60 / seconds.
- `vs_glk_cv`: learned seconds / glk-cv seconds on the same scene (> 1: slower than GLK-CV).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
from bench_predictors import DT, HORIZON_S, STEPS, curved_map, curved_scene

from glk_env.predictors import make
from glk_env.scene import AgentHistory, Scene

__all__ = ["run", "with_history"]


def with_history(scene: Scene, seconds: float = 3.5, dt: float = 0.1) -> Scene:
    """The scene with a constant-velocity past of `seconds` at `dt` (oldest first)."""
    lags = dt * np.arange(round(seconds / dt), -1, -1)
    pos = scene.position[:, None] - lags[None, :, None] * scene.velocity[:, None]
    vel = np.repeat(scene.velocity[:, None], lags.size, axis=1)
    head = np.repeat(scene.heading[:, None], lags.size, axis=1)
    hist = AgentHistory(pos, vel, head, np.ones(head.shape, bool), dt)
    return dataclasses.replace(scene, history=hist)


def _best(model: Any, scene: Scene, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        tic = time.perf_counter()
        model.predict(scene, HORIZON_S, DT)
        best = min(best, time.perf_counter() - tic)
    return float(best)


def run(quick: bool = False) -> dict[str, Any]:
    """Time "learned" and "glk-cv" at N in {10, 100, 1000, 10000} ({10, 1000} when quick)."""
    import torch

    sizes = [10, 1000] if quick else [10, 100, 1000, 10000]
    repeats = 2 if quick else 3
    lm = curved_map()
    learned, glk_cv = make("learned"), make("glk-cv")
    out: dict[str, Any] = {"config": {"horizon_s": HORIZON_S, "dt": DT, "steps": STEPS,
                                      "sizes": sizes, "repeats": repeats, "device": "cpu",
                                      "torch_threads": learned.threads or torch.get_num_threads(),
                                      "checkpoint": str(learned.checkpoint_path.name)},
                           "glk_cv": {}, "learned": {}}
    for n in sizes:
        scene = with_history(curved_scene(n, lm, seed=n))
        learned.predict(scene, HORIZON_S, DT)  # warm-up: torch's first call allocates
        s_learned, s_glk = _best(learned, scene, repeats), _best(glk_cv, scene, repeats)
        out["glk_cv"][str(n)] = {"seconds": s_glk, "agent_steps_per_s": n * STEPS / s_glk}
        out["learned"][str(n)] = {"seconds": s_learned,
                                  "agent_steps_per_s": n * STEPS / s_learned,
                                  "vs_glk_cv": s_learned / s_glk}
    return {"learned_inference": out}


if __name__ == "__main__":  # pragma: no cover
    import json
    import sys

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
