"""Wall time of the lane plan (association + routes) and of `predict`, glk-cv and glk-cv-mm.

    PYTHONPATH=. python benchmarks/plan_speed.py

Scenes of `bench_predictors` (20 concentric circles, N agents, horizon 6 s at 0.1 s); the
model keeps its `MapIndex` (the use in the wrapper, the bench and the replay env), so the
routes come from its route store. Best and median of repeated calls, in ms. Not a test.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_predictors import curved_map, curved_scene

from glk_env.predictors import make


def _best_median(f: Callable[[], object], reps: int) -> tuple[float, float]:
    f()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return min(ts) * 1e3, float(np.median(ts)) * 1e3


def main() -> None:
    lm = curved_map()
    for name in ("glk-cv", "glk-cv-mm"):
        for n in (10, 100, 1000):
            scene = curved_scene(n, lm)
            model = make(name)
            plan = _best_median(lambda m=model, s=scene: m.plan(s, 6.0), 300 if n < 1000 else 50)
            pred = _best_median(lambda m=model, s=scene: m.predict(s, 6.0, 0.1),
                                50 if n < 1000 else 10)
            print(f"{name:10s} N={n:5d} plan min {plan[0]:.3f} median {plan[1]:.3f} ms | "
                  f"predict min {pred[0]:.3f} median {pred[1]:.3f} ms")


if __name__ == "__main__":
    main()
