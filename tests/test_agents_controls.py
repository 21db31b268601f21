"""The RL comparison's controls: the oracle's future is the future, the shuffle only permutes,
and the observation variants really differ where they should."""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import numpy as np
import pytest

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

import glk_env  # noqa: E402, F401  (registers the replay env)
from agents.config import DEFAULTS  # noqa: E402
from agents.controls import FutureOracle, ShuffledPredictions, hold_action  # noqa: E402
from agents.envs import make_env  # noqa: E402
from glk_env.envs import REPLAY_ENV_ID  # noqa: E402
from glk_env.wrappers.highway import HighwaySceneAdapter  # noqa: E402

REPLAY_LOG = {"action": {"type": "DiscreteMetaAction"}, "duration": 10}
REPLAY_IDM = {**REPLAY_LOG, "reactive": "idm"}


def _scene(env: gym.Env):
    base = env.unwrapped
    if callable(getattr(base, "glk_scene", None)):
        return base.glk_scene()
    return HighwaySceneAdapter(env).scene(include_ego=True)


@pytest.mark.parametrize(("env_id", "config"), [
    ("highway-fast-v0", {"duration": 10}),
    (REPLAY_ENV_ID, REPLAY_LOG),
    (REPLAY_ENV_ID, REPLAY_IDM),
], ids=["highway-fast", "replay-log", "replay-reactive"])
def test_the_oracle_future_is_what_follows_under_the_held_action(env_id, config):
    env = gym.make(env_id, config=config)
    env.reset(seed=1)
    for _ in range(2):
        env.step(hold_action(env))
    oracle = FutureOracle(env)
    scene = _scene(env)
    frequency = env.unwrapped.config["policy_frequency"]
    pred = oracle.predict(scene, horizon_s=2.0, dt=1.0 / frequency)
    # the env itself, stepped with the same action, arrives exactly where the oracle said
    for k in range(pred.times.size):
        env.step(oracle.action)
        now = _scene(env)
        index = {int(a): i for i, a in enumerate(now.ids)}
        rows = [(i, index[int(a)]) for i, a in enumerate(scene.ids) if int(a) in index]
        assert len(rows) >= 2
        mine, theirs = np.array(rows).T
        np.testing.assert_allclose(pred.mean[mine, 0, k, :2], now.position[theirs],
                                   rtol=0, atol=1e-9)
    assert np.all(pred.cov == 0.0) and np.all(pred.valid[:, 0] == scene.valid)
    env.close()


def test_the_oracle_leaves_the_env_it_reads_untouched():
    env = gym.make(REPLAY_ENV_ID, config=REPLAY_IDM)
    env.reset(seed=0)
    before = _scene(env)
    FutureOracle(env).predict(before, horizon_s=3.0, dt=0.1)
    after = _scene(env)
    np.testing.assert_array_equal(before.position, after.position)
    assert after.time == before.time
    env.close()


def _variant_env(variant: str, env_id: str = REPLAY_ENV_ID, **obs):
    observation = dict(DEFAULTS["observation"], variant=variant, **obs)
    config = REPLAY_IDM if env_id == REPLAY_ENV_ID else {"duration": 10}
    return make_env(env_id, config, observation)


def test_shuffled_rows_are_a_permutation_of_the_present_other_slots():
    # highway traffic: four neighbours in view at every step
    env = _variant_env("+shuffled", "highway-fast-v0", dict_obs=True)
    plain = _variant_env("+glk-cv", "highway-fast-v0", dict_obs=True)
    obs, _ = env.reset(seed=4)
    ref, _ = plain.reset(seed=4)
    moved = 0
    for _ in range(8):
        a, b = obs["predictions"], ref["predictions"]
        np.testing.assert_array_equal(obs["observation"], ref["observation"])
        np.testing.assert_array_equal(a[0], b[0])  # the ego keeps its row
        present = b[:, 0, 0] > 0
        np.testing.assert_array_equal(a[~present], b[~present])  # empty slots stay empty
        others = np.flatnonzero(present[1:]) + 1
        # the same rows, in another order
        key = lambda rows: sorted(map(bytes, rows.reshape(rows.shape[0], -1)))  # noqa: E731
        assert key(a[others]) == key(b[others])
        moved += int(not np.array_equal(a[others], b[others]))
        obs = env.step(1)[0]
        ref = plain.step(1)[0]
    assert moved >= 4  # with several neighbours a random permutation rarely is the identity
    env.close()
    plain.close()


def test_shuffle_is_seeded_by_reset():
    runs = []
    for _ in range(2):
        env = _variant_env("+shuffled", "highway-fast-v0")
        obs, _ = env.reset(seed=9)
        runs.append(np.stack([obs, *(env.step(1)[0] for _ in range(4))]))
        env.close()
    np.testing.assert_array_equal(runs[0], runs[1])


def test_shuffle_needs_a_prediction_wrapper():
    with pytest.raises(ValueError, match="must wrap a PredictionWrapper"):
        ShuffledPredictions(gym.make("highway-fast-v0"))


@pytest.mark.parametrize(("a", "b"), [("+cv", "+glk-cv"), ("+glk-cv", "+oracle"),
                                      ("+glk-cv", "+shuffled")])
def test_variants_see_different_predictions_on_the_same_seed(a, b):
    # the RL table once showed +cv and +glk-cv with identical returns: their inputs differ
    envs = {v: _variant_env(v, dict_obs=True, horizons_s=[1.0, 2.0, 3.0]) for v in (a, b)}
    obs = {v: [e.reset(seed=2)[0]] for v, e in envs.items()}
    for _ in range(5):
        for v, e in envs.items():
            obs[v].append(e.step(1)[0])
    for x, y in zip(obs[a], obs[b], strict=True):
        np.testing.assert_array_equal(x["observation"], y["observation"])  # same episode
    pa = np.stack([o["predictions"][..., 1:3] for o in obs[a]])
    pb = np.stack([o["predictions"][..., 1:3] for o in obs[b]])
    assert np.abs(pa - pb).max() > 1e-3
    for e in envs.values():
        e.close()


def test_cv_and_glk_cv_observations_differ_on_highway_fast():
    # issue 17: on highway-fast-v0 the RL table once gave +cv and +glk-cv the very same
    # returns. Their inputs differ on the same seed and actions: the predicted positions
    # wherever a vehicle is not centred and aligned in its lane (lane changes), and +glk-cv
    # carries std features that +cv has not, so identical returns mean identical action
    # sequences (collapsed policies: see the `top action` column), not identical inputs.
    envs = {v: _variant_env(v, "highway-fast-v0", dict_obs=True) for v in ("+cv", "+glk-cv")}
    flat = {v: _variant_env(v, "highway-fast-v0") for v in ("+cv", "+glk-cv")}
    assert flat["+glk-cv"].observation_space.shape != flat["+cv"].observation_space.shape
    actions = np.random.default_rng(0).integers(0, 5, size=12)  # lane changes among them
    obs = {v: [e.reset(seed=10000)[0]] for v, e in envs.items()}
    for a in actions:
        for v, e in envs.items():
            obs[v].append(e.step(int(a))[0])
    for x, y in zip(obs["+cv"], obs["+glk-cv"], strict=True):
        np.testing.assert_array_equal(x["observation"], y["observation"])  # same episode
    xy_cv = np.stack([o["predictions"][..., 1:3] for o in obs["+cv"]])
    xy_glk = np.stack([o["predictions"][..., 1:3] for o in obs["+glk-cv"]])
    assert np.abs(xy_cv - xy_glk).max() > 1e-2
    assert obs["+glk-cv"][0]["predictions"].shape[-1] == obs["+cv"][0]["predictions"].shape[-1] + 2
    for e in (*envs.values(), *flat.values()):
        e.close()
