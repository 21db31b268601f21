"""Speed of the replay env (`glk_env/CitySimReplay-v0`) against highway-env's `highway-fast-v0`.

Both are measured in the same run, through `gym.make` (the same wrappers), timing `env.step`
with random actions (resets are not timed). The replay recording is generated: 60 cars on a
straight 4-lane road, 10 fps, 60 s, all within the ego's perception distance, so every step
handles >= 50 replayed vehicles.

Run: `.venv/bin/python benchmarks/bench_replay.py [--quick]`.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import gymnasium as gym
import numpy as np

import glk_env.envs  # noqa: F401  (registers glk_env/CitySimReplay-v0)
from glk_env.data.recording import Recording
from glk_env.geometry.lane_map import LaneMap

__all__ = ["dense_recording", "run"]


def dense_recording(
    cars_per_lane: int = 15, lanes: int = 4, duration_s: float = 60.0, fps: float = 10.0,
    spacing_m: float = 20.0, lane_width_m: float = 3.5, seed: int = 0,
) -> Recording:
    """A straight multi-lane road with `cars_per_lane * lanes` cars present all the time."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(duration_s * fps)) / fps
    n = cars_per_lane * lanes
    lane = np.repeat(np.arange(lanes), cars_per_lane)
    x0 = np.tile(np.arange(cars_per_lane) * spacing_m, lanes) + rng.uniform(0, 5, n)
    v0 = 10.0 + lane + rng.uniform(-0.3, 0.3, n)
    # all cars of a lane share one slow speed wave, so gaps stay positive
    wave = 0.5 * np.sin(2 * np.pi * t / 20.0)
    speed = v0[:, None] + wave[None, :]  # [n, T]
    x = x0[:, None] + np.cumsum(speed, axis=1) / fps
    y = np.broadcast_to((lane * lane_width_m)[:, None], x.shape)
    frame = np.broadcast_to(np.arange(t.size), x.shape)
    agent = np.broadcast_to(np.arange(n)[:, None], x.shape)
    lm = LaneMap.from_polylines(
        [[[-50.0, k * lane_width_m], [float(x.max()) + 50.0, k * lane_width_m]]
         for k in range(lanes)],
        widths=[lane_width_m] * lanes,
    )
    return Recording.from_columns(
        "dense-straight", fps, frame.ravel(), agent.ravel(), x.ravel(), np.ravel(y),
        speed.ravel(), np.zeros(x.size), length=np.full(x.size, 4.5),
        width=np.full(x.size, 1.8), lanes=lm,
    )


def _steps_per_s(env: gym.Env, steps: int, seed: int = 0) -> float:
    env.reset(seed=seed)
    env.action_space.seed(seed)
    total = 0.0
    for _ in range(steps):
        action = env.action_space.sample()
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        total += time.perf_counter() - t0
        if terminated or truncated:
            env.reset()
    return steps / total


def _ms_per_call(fn: Any, calls: int, repeats: int = 5) -> float:
    """ms per call of `fn()`, the best of `repeats` runs of `calls` calls (after one warm-up)."""
    fn()
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - t0) / calls)
    return 1e3 * best


def _parts(rec: Recording, ego: int, quick: bool) -> dict[str, float]:
    """The wrapped step's env-side parts, compiled against their numpy references in the
    same process: the scene with its history (`glk_scene`, `replay_history`), the feature
    builder (`slots_of` + `prediction_features`, K = 5 slots, glk-cv) and the env's
    Kinematics observation (`KinematicsObservation.observe`), in ms per call."""
    from glk_env.envs.observation import KinematicsObservation
    from glk_env.envs.traffic import replay_history
    from glk_env.wrappers import PredictionWrapper
    from glk_env.wrappers.features import prediction_features, slots_of

    env = PredictionWrapper(gym.make("glk_env/CitySimReplay-v0", config={
        "recording": rec, "ego": ego, "start": "first", "duration": 1e6,
        "offroad_terminal": False, "collision_terminal": False, "action": "LogReplay"}),
        predictor="glk-cv", score=("glk-cv",))
    env.reset(seed=0)
    for _ in range(20):
        env.step(0)
    u, src = env.unwrapped, env.source
    scene = src.glk_scene()
    frames = u._f0 + (u.steps - np.arange(u._ring.num_steps - 1, -1, -1)) * u._frames_per_step
    pred = env.last_prediction
    assert pred is not None
    calls = 200 if quick else 2000
    out: dict[str, float] = {}
    for backend in ("numba", "numpy"):
        out[f"scene_{backend}_ms"] = _ms_per_call(lambda b=backend: replay_history(
            u.recording, u._current, u._ring, u._simulated(), u.steps, frames,
            agents=u._traffic.agents, backend=b), calls)

        def features(b: str = backend) -> np.ndarray:
            slots = slots_of(scene, src.glk_observed(env.vehicles, None), env.vehicles, b)
            return prediction_features(pred, slots, env.horizons_s, scene.position, env._norm,
                                       env.include_std, b)
        out[f"features_{backend}_ms"] = _ms_per_call(features, calls)
        obs = KinematicsObservation(u.config["observation"], lambda: u.np_random, backend)
        obs.reset(side_lanes=4)  # the normalisation ranges of the 4-lane road
        out[f"observation_{backend}_ms"] = _ms_per_call(
            lambda o=obs: o.observe(u._current, u.lanes), calls)
    env.close()
    for part in ("scene", "features", "observation"):
        out[f"{part}_vs_numpy"] = out[f"{part}_numpy_ms"] / out[f"{part}_numba_ms"]
    return out


def run(quick: bool = False) -> dict[str, Any]:
    """Measure steps/s of the replay env and of highway-fast-v0 in this process.

    Returns `{"replay": {...}}`: `steps_per_s` (LogReplay ego among replayed traffic),
    `vehicles` (other vehicles present each step, all within the perception distance),
    `highway_fast_steps_per_s`, `vs_highway_fast` (ratio), `continuous_steps_per_s`
    (ContinuousAction ego, random actions), `idm_steps_per_s` (reactive IDM traffic),
    `target_steps_per_s`, and through `PredictionWrapper` in the same run:
    `wrapped_steps_per_s` (glk-cv features, glk-cv scored), `wrapped_idm_steps_per_s`
    (glk-idm features; cv, glk-cv and glk-idm scored), with their targets; `parts`: the
    scene-with-history, feature-builder and observation ms per call, compiled and numpy
    (`_parts`).
    """
    steps = 300 if quick else 3000
    rec = dense_recording()
    ego = 2 * 15 + 7  # a middle car of the third lane: every other car within 200 m
    measured: dict[str, float] = {}
    vehicles = 0
    for name, cfg in {
        # headline: the ego stays among the 59 others for the whole run
        "steps_per_s": {"action": "LogReplay"},
        # random acceleration / steering: the ego may drift away from the traffic
        "continuous_steps_per_s": {"action": "ContinuousAction"},
        "idm_steps_per_s": {"action": "LogReplay", "reactive": "idm"},
    }.items():
        env = gym.make("glk_env/CitySimReplay-v0", config={
            "recording": rec, "ego": ego, "start": "first", "duration": 1e6,
            "offroad_terminal": False, "collision_terminal": False, **cfg})
        env.reset(seed=0)
        vehicles = env.unwrapped.glk_scene().num_agents - 1
        measured[name] = _steps_per_s(env, steps)
        env.close()
    from glk_env.wrappers import PredictionWrapper

    for name, (feature, scored) in {
        "wrapped_steps_per_s": ("glk-cv", ("glk-cv",)),
        "wrapped_idm_steps_per_s": ("glk-idm", ("cv", "glk-cv", "glk-idm")),
    }.items():
        env = PredictionWrapper(gym.make("glk_env/CitySimReplay-v0", config={
            "recording": rec, "ego": ego, "start": "first", "duration": 1e6,
            "offroad_terminal": False, "collision_terminal": False, "action": "LogReplay"}),
            predictor=feature, score=scored)
        measured[name] = _steps_per_s(env, max(steps // 3, 100))
        env.close()
    import highway_env  # noqa: F401  (registers highway-fast-v0)

    hw = gym.make("highway-fast-v0")
    hw_sps = _steps_per_s(hw, max(steps // 10, 30))
    hw.close()
    parts = _parts(rec, ego, quick)
    return {"replay": {
        **measured,
        "parts": parts,
        "vehicles": int(vehicles),
        "highway_fast_steps_per_s": hw_sps,
        "vs_highway_fast": measured["steps_per_s"] / hw_sps,
        "target_steps_per_s": 1000.0,
        "target_wrapped_steps_per_s": 1000.0,
        "target_wrapped_idm_steps_per_s": 500.0,
    }}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    print(json.dumps(run(parser.parse_args().quick), indent=2))
