"""Speed of the IDM particle filter and of the interactive predictors (ls-idm, glk-idm).

`run(quick)` returns

    {"particle_filter": {"update_ms", "update_ms_median", "update_ms_numpy",
                         "vs_numpy_reference", "resample_fraction",
                         "vehicles": 100, "particles": 500},
     "predictors": {"glk-idm": {"50": {"agent_steps_per_s", "predict_ms", "observe_ms",
                                       "observe_leaders_ms", "observe_filter_ms",
                                       "leaders_ms", "leaders_ms_numpy",
                                       "predict_plus_observe_ms", "vs_cv_counterpart"},
                                "100": {...}, "1000": {...}},
                    "ls-idm": {...}}}

Traffic: platoons of 10 vehicles on parallel straight lanes 4 m apart, simulated with our own
IDM (a leader with oscillating speed, followers with per-vehicle parameters), observed at
10 Hz; so every follower has a leader and, after 2.5 s of `observe`, a converged filter (IDM
active in the prediction). `update_ms` is the mean process CPU time of one filter update of 100
vehicles x 500 particles over a stream (resampling included whenever the effective sample size
drops below P/2), `update_ms_numpy` the same stream through the numpy reference
(`backend="numpy"`) in the same process, `vs_numpy_reference` their ratio;
The predictors are timed as they are used: each step (a new scene every 0.1 s, after
2.5 s of observing) calls `observe(scene)` and then `predict(scene, 6.0, 0.1)` on that
scene (so the plan reuses the association `observe` made, `kept_association`); the
figures are medians over the steps. `agent_steps_per_s` = agents x 60 steps / CPU time of
one `predict`; `vs_cv_counterpart` = that time / the time of ls-cv or glk-cv on the same
scene. `observe_ms` is the median `observe`; of it, `observe_leaders_ms` is the
leader search of observe (`_agent_leaders`: association, routes, `find_leaders`, on a
scene not associated before) and `observe_filter_ms` the rest (the filter update).
`leaders_ms` / `leaders_ms_numpy` time `find_leaders` alone on the same rows, compiled and
numpy reference.
`predict_plus_observe_ms` = predict_ms + observe_ms (issue 13's target at N = 50: <= 1.5 ms).
Times are `time.process_time` (other engineers' jobs share the cores). Target: update < 1 ms.

Run: `.venv/bin/python benchmarks/bench_idm.py [--quick]`.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from glk_env.geometry import LaneMap
from glk_env.geometry.route_store import build_routes
from glk_env.geometry.routes import project_on_routes
from glk_env.predictors import interactive as _interactive  # noqa: F401  (registers models)
from glk_env.predictors import make
from glk_env.predictors.cv import scene_state
from glk_env.predictors.idm import IDMParams, idm_acceleration
from glk_env.predictors.interactive import InteractivePredictor
from glk_env.predictors.leaders import find_leaders, vehicle_lengths
from glk_env.predictors.particle_filter import IDMParticleFilter
from glk_env.scene import Scene

__all__ = ["run"]

_clock = time.process_time
PLATOON = 10
LENGTH = 4.5
DT = 0.1


class _Traffic:
    """`n` vehicles in platoons of 10 on parallel lanes, stepped with the IDM at DT."""

    def __init__(self, n: int, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.n = n
        lanes = -(-n // PLATOON)
        self.lane = np.arange(n) // PLATOON
        self.rank = np.arange(n) % PLATOON
        self.x = 400.0 - 25.0 * self.rank + rng.uniform(-1, 1, n)
        self.v = np.full(n, 10.0)
        self.params = IDMParams(
            v0=rng.uniform(14, 20, n), s0=rng.uniform(1.5, 3, n), s1=rng.uniform(0, 2, n),
            T=rng.uniform(0.8, 1.6, n), a_max=rng.uniform(1, 2, n), b=rng.uniform(1.5, 3, n),
        )
        self.phase = rng.uniform(0, 2 * np.pi, lanes)
        self.time = 0.0
        self.map = LaneMap.from_polylines(
            [[[0.0, 4.0 * k], [3000.0, 4.0 * k]] for k in range(lanes)]
        )

    def leader_gap(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        has = self.rank > 0
        lead = np.where(has, np.arange(self.n) - 1, 0)
        gap = np.where(has, self.x[lead] - self.x - LENGTH, np.inf)
        return has, gap, np.where(has, self.v[lead], np.nan)

    def step(self) -> None:
        has, gap, v_lead = self.leader_gap()
        a = idm_acceleration(self.v, np.where(has, gap, 1e3), np.nan_to_num(v_lead), self.params)
        head_a = 1.5 * np.sin(2 * np.pi * self.time / 8.0 + self.phase[self.lane])
        a = np.where(has, a, head_a)
        self.v = np.maximum(self.v + a * DT, 0.0)
        self.x = self.x + self.v * DT
        self.time += DT

    def scene(self) -> Scene:
        pos = np.stack([self.x, 4.0 * self.lane], axis=1)
        vel = np.stack([self.v, np.zeros(self.n)], axis=1)
        return Scene.create(
            pos, vel, ids=np.arange(self.n), heading=np.zeros(self.n),
            size=np.tile([LENGTH, 1.8], (self.n, 1)), time=self.time, lanes=self.map,
        )


def _filter_stream(quick: bool) -> tuple[list[tuple[Any, ...]], int, int]:
    """The observations the filter benchmark feeds (warm-up first)."""
    vehicles = 100
    traffic = _Traffic(vehicles)
    rng = np.random.default_rng(1)
    warm, timed = (10, 30) if quick else (20, 150)
    stream = []
    for _ in range(warm + timed):
        has, gap, v_lead = traffic.leader_gap()
        speed = traffic.v + rng.normal(0.0, 0.05, vehicles)  # a little measurement noise
        stream.append((np.arange(vehicles), traffic.time, speed, gap, v_lead, has))
        traffic.step()
    return stream, warm, timed


def _feed(pf: IDMParticleFilter, stream: list[tuple[Any, ...]], warm: int) -> tuple[list, int]:
    times, resampled = [], 0
    p = pf.num_particles
    for k, obs in enumerate(stream):
        w_before = pf._w[: pf.num_vehicles].copy() if k >= warm else None
        t0 = _clock()
        pf.update(*obs)
        spent = _clock() - t0
        if w_before is not None:
            times.append(spent)
            # rows whose weights were reset to uniform this update were resampled
            w_after = pf._w[: pf.num_vehicles]
            uniform = np.all(w_after == np.float32(1.0 / p), axis=1)
            changed = np.any(w_after != w_before, axis=1)
            resampled += int(np.sum(uniform & changed))
    return times, resampled


def _filter_figures(quick: bool) -> dict[str, Any]:
    vehicles, particles = 100, 500
    stream, warm, timed = _filter_stream(quick)
    _feed(IDMParticleFilter(particles, seed=0), stream[:3], 3)  # compile / load the kernels
    times, resampled = _feed(IDMParticleFilter(particles, seed=0), stream, warm)
    ref_times, _ = _feed(IDMParticleFilter(particles, seed=0, backend="numpy"), stream, warm)
    ms = 1e3 * np.asarray(times)
    ms_ref = 1e3 * np.asarray(ref_times)
    followers = vehicles - vehicles // PLATOON
    return {
        "update_ms": round(float(ms.mean()), 3),
        "update_ms_median": round(float(np.median(ms)), 3),
        "update_ms_numpy": round(float(ms_ref.mean()), 3),
        "vs_numpy_reference": round(float(ms.mean() / max(ms_ref.mean(), 1e-9)), 3),
        "resample_fraction": round(resampled / (timed * followers), 3),
        "vehicles": vehicles,
        "particles": particles,
        "target_update_ms": 1.0,
    }


def _leader_figures(
    model: InteractivePredictor, scene: Scene, lane: np.ndarray, repeats: int
) -> dict[str, Any]:
    """Time the observe leader search and `find_leaders` alone (compiled and numpy)."""
    state = scene_state(scene)
    spent = 0.0
    for _ in range(repeats):
        model.observed = None  # associate afresh, as observe does on a new scene
        t0 = _clock()
        model._agent_leaders(scene, state)
        spent += _clock() - t0
    observe_leaders = spent / repeats
    assert scene.lanes is not None
    routes, rq, _ = build_routes(scene.lanes, lane, np.full(scene.num_agents, 80.0), 1)
    row_s = project_on_routes(routes, state[rq, 0:2]).s
    args = (routes, rq, row_s, state[:, 0:2], scene.heading, vehicle_lengths(scene.size))
    out = {"observe_leaders_ms": round(1e3 * observe_leaders, 3)}
    for key, backend in (("leaders_ms", "numba"), ("leaders_ms_numpy", "numpy")):
        find_leaders(*args, backend=backend)
        t0 = _clock()
        for _ in range(repeats):
            find_leaders(*args, backend=backend)
        out[key] = round(1e3 * (_clock() - t0) / repeats, 3)
    return out


def _predictor_figures(name: str, n: int, quick: bool) -> dict[str, Any]:
    traffic = _Traffic(n)
    model = make(name, num_particles=500, seed=0)
    reference = make("ls-cv" if name.startswith("ls") else "glk-cv")
    for _ in range(26):  # 2.5 s at 10 Hz: 25 informative updates, a converged filter
        model.observe(traffic.scene())
        traffic.step()
    reference.predict(traffic.scene(), 6.0, DT)  # warm-up (compiled code, imports)
    # the use: every step observes a new scene and predicts that scene
    steps_timed = 5 if quick or n >= 1000 else 15
    observe_cpu, predict_cpu, ref_cpu = [], [], []
    for _ in range(steps_timed + 1):
        scene = traffic.scene()
        t0 = _clock()
        model.observe(scene)
        t1 = _clock()
        model.predict(scene, 6.0, DT)
        t2 = _clock()
        reference.predict(scene, 6.0, DT)
        t3 = _clock()
        observe_cpu.append(t1 - t0)
        predict_cpu.append(t2 - t1)
        ref_cpu.append(t3 - t2)
        traffic.step()
    # the first step warms the prediction path up (route store, compiled code)
    observe = float(np.median(observe_cpu[1:]))
    spent = float(np.median(predict_cpu[1:]))
    ref = float(np.median(ref_cpu[1:]))
    steps = 60
    out = {
        "agent_steps_per_s": round(n * steps / max(spent, 1e-9)),
        "predict_ms": round(1e3 * spent, 3),
        "observe_ms": round(1e3 * observe, 3),
        "predict_plus_observe_ms": round(1e3 * (spent + observe), 3),
        "vs_cv_counterpart": round(spent / max(ref, 1e-9), 2),
    }
    if n <= 100:
        assert isinstance(model, InteractivePredictor)
        out.update(_leader_figures(model, scene, traffic.lane, 20 if not quick else 5))
        out["observe_filter_ms"] = round(out["observe_ms"] - out["observe_leaders_ms"], 3)
    return out


def run(quick: bool = False) -> dict[str, Any]:
    """The figures described in the module docstring."""
    sizes = (50, 100, 1000)
    out: dict[str, Any] = {"particle_filter": _filter_figures(quick), "predictors": {}}
    for name in ("glk-idm", "ls-idm"):
        out["predictors"][name] = {str(n): _predictor_figures(name, n, quick) for n in sizes}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true")
    print(json.dumps(run(parser.parse_args().quick), indent=2))


if __name__ == "__main__":
    main()
