"""What the pinned-numbers test compares: every model on the shipped data, offline and online.

`compute_pins()` returns flat `{name: array}`; `python tests/pinned/pins.py [OUT.npz]` writes
them, by default to `tests/pinned/numbers.npz` (only when the numbers change on purpose, in a
commit of its own that says why). `tests/test_pinned_numbers.py` recomputes them in a fresh
process (other tests change highway-env's process-wide state, which changes its episodes)
and compares to 1e-9.

- glk-bench (`evaluate_recording`, the paper's protocol) on the embedded default recording and
  on the Argoverse 2 scenario: per-prediction errors, minADE and NLL of every model.
- `PredictionWrapper` online on highway-fast-v0 (seed 0, fixed actions) and on the replay env:
  the prediction features of every step and the online scores at the end of the episode.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
PINS = HERE / "numbers.npz"
REPO = HERE.parents[1]
AV2_SCENARIO = REPO / "data" / "av2" / "scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet"

BENCH_MODELS = ("cv", "cv-turn", "ls-cv", "glk-cv", "ls-cv-mm", "glk-cv-mm", "ls-idm",
                "glk-idm", "glk-idm-mm")
ONLINE_SCORED = ("cv", "cv-turn", "ls-cv", "glk-cv", "glk-cv-mm", "ls-idm", "glk-idm")
ONLINE_STEPS = 30
SCORE_FIELDS = ("ade", "fde", "complete")


def _bench_pins(name: str, path: Path, lanes: Path | None, duration_s: float) -> dict:
    from glk_env.bench.protocol import Protocol, evaluate_recording
    from glk_env.data.io import load_recording

    recording = load_recording(path, lanes=lanes)
    result = evaluate_recording(recording, BENCH_MODELS, Protocol(duration_s=duration_s))
    out = {f"bench/{name}/agent": result.agent, f"bench/{name}/t0": result.t0}
    for model, m in result.models.items():
        for field in ("errors", "min_ade", "min_fde", "nll"):
            out[f"bench/{name}/{model}/{field}"] = getattr(m, field)
    return out


def _episode(env, predictor: str, actions: int) -> dict:
    from glk_env.wrappers import PredictionWrapper

    wrapper = PredictionWrapper(env, predictor=predictor, horizons_s=(1.0, 2.0, 3.0),
                                score=ONLINE_SCORED)
    obs, info = wrapper.reset(seed=0)
    observations = [np.asarray(obs, dtype=np.float64)]
    for _ in range(ONLINE_STEPS):
        obs, _, terminated, truncated, info = wrapper.step(actions)
        observations.append(np.asarray(obs, dtype=np.float64))
        if terminated or truncated:
            break
    report = info["prediction"]  # the running scores after the last step
    wrapper.close()
    out = {"observations": np.stack(observations)}
    for model in ONLINE_SCORED:
        scores = report[model]
        out[f"{model}/scores"] = np.array(
            [np.nan if scores.get(f) is None else float(scores[f]) for f in SCORE_FIELDS]
        )
    return out


def _online_pins() -> dict:
    import gymnasium as gym
    import highway_env  # noqa: F401

    import glk_env  # noqa: F401
    from glk_env.envs import REPLAY_ENV_ID

    out = {}
    runs = {
        "highway-fast": (gym.make("highway-fast-v0"), "glk-idm", 1),
        "replay": (gym.make(REPLAY_ENV_ID, config={"action": {"type": "DiscreteMetaAction"},
                                                   "reactive": "idm"}), "glk-cv", 1),
    }
    for name, (env, predictor, action) in runs.items():
        for key, value in _episode(env, predictor, action).items():
            out[f"online/{name}/{key}"] = value
    return out


def compute_pins() -> dict[str, np.ndarray]:
    from glk_env.data.synthetic import default_recording_paths

    csv, lanes = default_recording_paths()
    pins = {}
    pins.update(_bench_pins("default", csv, lanes, 100.0))
    pins.update(_bench_pins("av2", AV2_SCENARIO, None, 100.0))
    pins.update(_online_pins())
    return {k: np.asarray(v) for k, v in pins.items()}


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else PINS
    pins = compute_pins()
    np.savez_compressed(out, **pins)
    print(f"wrote {len(pins)} arrays to {out}")
