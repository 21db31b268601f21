"""Speed of the batched predictors against a per-agent loop, highway-env and a write bound.

`run(quick)` returns a JSON-ready dict; `benchmarks/run.py` merges it into the report.

Set-up: 20 concentric circular lanes (radius 30..106 m, 72 vertices each, every lane its own
successor) and N agents near them (lateral noise 0.5 m, heading noise 0.1 rad, 5..30 m/s);
horizon 6 s at dt = 0.1 s (60 steps). Figures per predictor and N:

- `seconds`: best wall time of `predict` on a fresh copy of the scene each repeat, so the
  per-scene plan memo never serves it (association, routes and rollout).
- `rollout_seconds`: the compiled rollout alone (the blend kernel on the prepared plan for the
  lane models; the whole `predict` for cv / cv-turn), `plan_seconds` = `seconds` - that.
- `agent_steps_per_s`: N x 60 / `seconds`.
- `vs_reference_loop`: our rate / the rate of a plain per-agent Python loop of Algorithm 1
  written from the paper (numpy on the scalars of one agent, projection over one route).
- `vs_highway_env`: our rate / the rate of `Vehicle.predict_trajectory_constant_speed` on the
  same number of vehicles and time points (a Road holding the N vehicles on the same circles;
  note that its `deepcopy` copies the road and every vehicle on it, so its cost per vehicle
  grows with N).
- `vs_write_bound`: our time / the time to allocate and fill arrays the size of the output
  (mean [N,M,T,4] + cov [N,M,T,4,4], float64), the memory-write bound.

`jit`: `cold_s` is the wall time of a fresh subprocess (`NUMBA_CACHE_DIR` an empty temporary
directory) that imports glk_env and predicts one scene with each of the five paper models,
`warm_s` the same script again on the now-filled cache, `cold_compile_s` = cold - warm (the
compile cost a fresh clone pays once; numba caches the machine code with `cache=True`),
`cold_compile_cpu_s` the same in process CPU time (less disturbed by other jobs).
`threads`: numba's thread count (the blend splits rows over them from
`blend.PARALLEL_MIN_ROW_STEPS` row-steps on, `parallel` per figure).
`predictors.glk-idm.50`: `observe` + `predict` of 50 agents after 25 observed scenes
(the filter converged; IDM active behind leaders).

The two slow baselines are timed on a subset of agents within a time budget and reported per
agent-step (their cost is linear in the number of agents they predict).
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numba
import numpy as np

from glk_env.geometry import LaneMap, associate, build_routes
from glk_env.predictors import make
from glk_env.predictors.blend import PARALLEL_MIN_ROW_STEPS, blend_rollout
from glk_env.predictors.cv import output_rows
from glk_env.predictors.glk import GLK_CV_SIGMA_CV2, GLK_CV_SIGMA_LS2, LaneFollowingPredictor
from glk_env.scene import Scene
from glk_env.sim import highway_env as hw

__all__ = ["curved_map", "curved_scene", "reference_glk_loop", "run"]

PREDICTORS = ["cv", "cv-turn", "ls-cv", "glk-cv", "ls-cv-mm", "glk-cv-mm"]
HORIZON_S = 6.0
DT = 0.1
STEPS = 60
RADII = 30.0 + 4.0 * np.arange(20)
VERTICES = 72


def curved_map() -> LaneMap:
    """20 concentric counter-clockwise circles, each its own successor."""
    th = np.linspace(0.0, 2 * np.pi, VERTICES + 1)
    lines = [np.c_[r * np.cos(th), r * np.sin(th)] for r in RADII]
    return LaneMap.from_polylines(lines, successors=[[k] for k in range(len(RADII))])


def curved_scene(n: int, lane_map: LaneMap, seed: int = 0) -> Scene:
    """N agents near the circles of `curved_map`, driving along them."""
    rng = np.random.default_rng(seed)
    r = RADII[rng.integers(0, len(RADII), n)] + rng.normal(0.0, 0.5, n)
    a = rng.uniform(0.0, 2 * np.pi, n)
    speed = rng.uniform(5.0, 30.0, n)
    psi = a + np.pi / 2 + rng.normal(0.0, 0.1, n)
    return Scene.create(
        np.c_[r * np.cos(a), r * np.sin(a)],
        speed[:, None] * np.c_[np.cos(psi), np.sin(psi)],
        heading=psi,
        lanes=lane_map,
    )


def reference_glk_loop(
    position: np.ndarray,
    velocity: np.ndarray,
    lane: np.ndarray,
    dt: float,
    steps: int,
    sigma_cv2: float = GLK_CV_SIGMA_CV2,
    sigma_ls2: float = GLK_CV_SIGMA_LS2,
) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 1 for ONE agent, as printed: position `[2]`, velocity `[2]`, lane `[K, 2]`
    (default variances: `glk-cv`'s).

    Returns the means `[T, 4]` and covariances `[T, 4, 4]`.
    """
    a = np.array([[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    eye = np.eye(4)
    k = sigma_cv2 / (sigma_cv2 + sigma_ls2) * eye
    sig_noise = sigma_cv2 * sigma_ls2 / (sigma_cv2 + sigma_ls2) * eye
    seg = np.diff(lane, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    seg_u = seg / seg_len[:, None]
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    mu = np.array([position[0], position[1], velocity[0], velocity[1]], dtype=float)
    sigma = np.zeros((4, 4))
    means, covs = [], []
    for _ in range(steps):
        mu_cv = a @ mu
        px, py, vx, vy = mu
        # PROJECT(p, l): nearest segment by clamped distance
        rel = np.array([px, py]) - lane[:-1]
        t = np.clip(np.sum(rel * seg_u, axis=1), 0.0, seg_len)
        foot = lane[:-1] + t[:, None] * seg_u
        dist2 = (px - foot[:, 0]) ** 2 + (py - foot[:, 1]) ** 2
        j = int(np.argmin(dist2))
        if j + 1 < len(seg_len) and dist2[j + 1] <= dist2[j] + 1e-9:
            j += 1  # a tie at the vertex between j and j + 1 goes to the later segment
        s = cum[j] + t[j]
        theta_l = np.arctan2(seg_u[j, 1], seg_u[j, 0])
        speed = np.hypot(vx, vy)
        s_t = s + speed * dt
        i = int(np.clip(np.searchsorted(cum, s_t, side="right") - 1, 0, len(seg_len) - 1))
        xy = lane[i] + (s_t - cum[i]) * seg_u[i]
        mu_ls = np.array([xy[0], xy[1], speed * seg_u[i, 0], speed * seg_u[i, 1]])
        mu_new = (eye - k) @ mu_cv + k @ mu_ls
        c, sn = np.cos(theta_l), np.sin(theta_l)
        ex, ey = (vx / speed, vy / speed) if speed > 1e-6 else (c, sn)
        jac = np.array(
            [
                [c * c, sn * c, ex * dt * c, ey * dt * c],
                [sn * c, sn * sn, ex * dt * sn, ey * dt * sn],
                [0, 0, ex * c, ey * c],
                [0, 0, ex * sn, ey * sn],
            ]
        )
        m = (eye - k) @ a + k @ jac
        sigma = m @ sigma @ m.T + sig_noise
        mu = mu_new
        means.append(mu)
        covs.append(sigma)
    return np.array(means), np.array(covs)


def _time_predict(name: str, scene: Scene, repeats: int) -> tuple[float, float, int]:
    """`(seconds, rollout_seconds, modes)`, best of `repeats` each."""
    model = make(name)
    best, best_roll = np.inf, np.inf
    modes = 1
    for _ in range(repeats):
        fresh = dataclasses.replace(scene)  # another Scene object: no plan memo hit
        t0 = time.perf_counter()
        pred = model.predict(fresh, HORIZON_S, DT)
        best = min(best, time.perf_counter() - t0)
        modes = pred.num_modes
        if isinstance(model, LaneFollowingPredictor):
            best_roll = min(best_roll, _time_rollout(model, fresh, pred))
        del pred
    return best, (best if best_roll == np.inf else best_roll), modes


def _time_rollout(model: LaneFollowingPredictor, scene: Scene, pred: Any) -> float:
    """Wall time of the blend kernel alone on the (memoised) plan of `scene`."""
    plan = model.plan(scene, HORIZON_S)
    gain, noise = model._row_gains(plan)
    state = np.c_[scene.position, scene.velocity][plan.agent]
    mean, cov = output_rows(pred)
    t0 = time.perf_counter()
    blend_rollout(state, plan.route_batch(), DT, STEPS, gain, noise, plan.hint, model.window,
                  out_mean=mean, out_cov=cov, route_index=plan.route_index,
                  out_rows=plan.agent * plan.num_modes + plan.mode)
    return time.perf_counter() - t0


_COLD_SCRIPT = """
import time
t0, c0 = time.perf_counter(), time.process_time()
import sys
sys.path.insert(0, {bench!r})
from bench_predictors import curved_map, curved_scene
from glk_env.predictors import make
scene = curved_scene(20, curved_map())
for name in ("cv", "ls-cv", "glk-cv", "ls-idm", "glk-idm"):
    model = make(name, **({{"min_observations": 0}} if "idm" in name else {{}}))
    model.observe(scene)
    model.predict(scene, 6.0, 0.1)
print(time.perf_counter() - t0, time.process_time() - c0)
"""


def _jit_cost() -> dict[str, Any]:
    """Cold (empty numba cache) and warm start of a fresh process predicting once per model."""
    script = _COLD_SCRIPT.format(bench=str(Path(__file__).resolve().parent))
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        runs = []
        for _ in range(2):  # cold, then warm on the filled cache
            done = subprocess.run([sys.executable, "-c", script], env=env, check=True,
                                  capture_output=True, text=True)
            runs.append([float(x) for x in done.stdout.strip().splitlines()[-1].split()])
    (cold, cold_cpu), (warm, warm_cpu) = runs
    return {"cold_s": cold, "warm_s": warm, "cold_compile_s": cold - warm,
            "cold_compile_cpu_s": cold_cpu - warm_cpu, "threads": int(numba.get_num_threads())}


def _idm_row(repeats: int) -> dict[str, Any]:
    """glk-idm `observe` + `predict` at N = 50 after 25 observed scenes."""
    lm = curved_map()
    base = curved_scene(50, lm, seed=50)
    model = make("glk-idm")
    scenes = [
        dataclasses.replace(base, position=base.position + k * 0.1 * base.velocity,
                            time=0.1 * k)
        for k in range(25 + repeats)
    ]
    for s in scenes[:25]:
        model.observe(s)
    best_obs, best_pred = np.inf, np.inf
    for s in scenes[25:]:
        t0 = time.perf_counter()
        model.observe(s)
        t1 = time.perf_counter()
        model.predict(s, HORIZON_S, DT)
        t2 = time.perf_counter()
        best_obs, best_pred = min(best_obs, t1 - t0), min(best_pred, t2 - t1)
    return {"seconds": best_obs + best_pred, "observe_seconds": best_obs,
            "predict_seconds": best_pred}


def _write_bound(n: int, modes: int, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        mean = np.empty((n, modes, STEPS, 4))
        mean.fill(0.0)
        cov = np.empty((n, modes, STEPS, 4, 4))
        cov.fill(0.0)
        best = min(best, time.perf_counter() - t0)
        del mean, cov
    return best


def _reference_rate(scene: Scene, budget_s: float) -> tuple[float, int]:
    lm = scene.lanes
    assert lm is not None
    assoc = associate(lm, scene.position, scene.heading, max_candidates=1)
    lanes = np.where(assoc.valid[:, 0], assoc.lane[:, 0], 0)
    need = np.maximum(assoc.s[:, 0], 0) + scene.speed * HORIZON_S + 20.0
    routes, _, _ = build_routes(lm, lanes, need, 1)
    done, t0 = 0, time.perf_counter()
    while done < scene.num_agents and (done == 0 or time.perf_counter() - t0 < budget_s):
        line = routes.vertices[done, : routes.num_vertices[done]]
        reference_glk_loop(scene.position[done], scene.velocity[done], line, DT, STEPS)
        done += 1
    return done * STEPS / (time.perf_counter() - t0), done


def _highway_env_rate(scene: Scene, budget_s: float) -> tuple[float, int] | None:
    try:
        vehicles = hw.circle_road_vehicles(RADII, scene.position, scene.heading, scene.speed)
    except ImportError:  # pragma: no cover - highway-env is a dependency
        return None
    times = DT * np.arange(1, STEPS + 1)
    done, t0 = 0, time.perf_counter()
    while done < len(vehicles) and (done == 0 or time.perf_counter() - t0 < budget_s):
        hw.predict_constant_speed(vehicles[done], times)
        done += 1
    return done * STEPS / (time.perf_counter() - t0), done


def run(quick: bool = False) -> dict[str, Any]:
    """Measure every predictor at N in {10, 100, 1000, 10000} ({10, 1000} when quick)."""
    sizes = [10, 1000] if quick else [10, 100, 1000, 10000]
    repeats = 2 if quick else 3
    budget = 0.5 if quick else 2.0
    lm = curved_map()
    out: dict[str, Any] = {
        "config": {
            "horizon_s": HORIZON_S,
            "dt": DT,
            "steps": STEPS,
            "lanes": len(RADII),
            "vertices_per_lane": VERTICES,
            "sizes": sizes,
            "repeats": repeats,
            "numba_threads": int(numba.get_num_threads()),
            "parallel_min_row_steps": PARALLEL_MIN_ROW_STEPS,
        },
        "jit": _jit_cost(),
        "reference_loop": {},
        "highway_env": {},
        "write_bound_s": {},
        "predictors": {name: {} for name in PREDICTORS},
    }
    for n in sizes:
        scene = curved_scene(n, lm, seed=n)
        ref_rate, ref_n = _reference_rate(scene, budget)
        out["reference_loop"][str(n)] = {"agent_steps_per_s": ref_rate, "agents_timed": ref_n}
        hw = _highway_env_rate(scene, budget)
        hw_rate = hw[0] if hw else float("nan")
        out["highway_env"][str(n)] = {
            "agent_steps_per_s": hw_rate,
            "agents_timed": hw[1] if hw else 0,
        }
        bounds: dict[int, float] = {}
        for name in PREDICTORS:
            seconds, rollout, modes = _time_predict(name, scene, repeats)
            if modes not in bounds:
                bounds[modes] = _write_bound(n, modes, repeats)
            rate = n * STEPS / seconds
            out["predictors"][name][str(n)] = {
                "seconds": seconds,
                "rollout_seconds": rollout,
                "plan_seconds": seconds - rollout,
                "parallel": n * STEPS >= PARALLEL_MIN_ROW_STEPS,
                "modes": modes,
                "agent_steps_per_s": rate,
                "vs_reference_loop": rate / ref_rate,
                "vs_highway_env": rate / hw_rate,
                "vs_write_bound": seconds / bounds[modes],
            }
        out["write_bound_s"][str(n)] = bounds.get(1, float("nan"))
    out["predictors"]["glk-idm"] = {"50": _idm_row(repeats)}
    return out


if __name__ == "__main__":  # pragma: no cover
    import json
    import sys

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
