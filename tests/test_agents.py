"""Tests of `agents`: config parsing, features extractor, callback, train/evaluate round trip."""

from __future__ import annotations

import csv
import json
import math
import re
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:  # `agents` is not part of an older editable install
    sys.path.insert(0, str(_ROOT))

from agents.callbacks import (  # noqa: E402
    EpisodeMetricsCallback,
    ProgressCallback,
    episode_prediction_metrics,
)
from agents.config import (  # noqa: E402
    DEFAULTS,
    apply_overrides,
    load_config,
    merge,
    parse_override,
    resolve_config_path,
    save_config,
    shipped_configs,
)
from agents.ego_split import EgoSplitWrapper, held_out  # noqa: E402
from agents.envs import VARIANTS, make_env, make_vec, obs_layout, prediction_kwargs  # noqa: E402
from agents.evaluate import evaluate_run, mean_ci, run_episodes  # noqa: E402
from agents.features import ObsLayout, VehicleSetExtractor, masked_pool  # noqa: E402
from agents.train import ALGORITHMS, build_model, load_model, train  # noqa: E402
from agents.train import main as train_main  # noqa: E402

CONFIGS = sorted((_ROOT / "agents" / "configs").glob("*.yaml"))


# ---------------------------------------------------------------------------------- config
def test_parse_override_nested_and_typed() -> None:
    assert parse_override("algo.kwargs.n_steps=32") == {"algo": {"kwargs": {"n_steps": 32}}}
    assert parse_override("observation.horizons_s=[1.0, 2.5]") == {
        "observation": {"horizons_s": [1.0, 2.5]}
    }
    assert parse_override("observation.variant=+glk-cv") == {
        "observation": {"variant": "+glk-cv"}
    }
    assert parse_override("train.run_dir=") == {"train": {"run_dir": None}}
    assert parse_override("observation.dict_obs=true") == {"observation": {"dict_obs": True}}


@pytest.mark.parametrize("bad", ["novalue", "=3", "a..b=1", ".a=1"])
def test_parse_override_rejects_malformed(bad: str) -> None:
    with pytest.raises(ValueError, match=r"key\.sub=value"):
        parse_override(bad)


def test_overrides_apply_in_order_and_leave_defaults() -> None:
    cfg = apply_overrides(DEFAULTS, ["seed=3", "algo.total_timesteps=10", "seed=4"])
    assert cfg["seed"] == 4
    assert cfg["algo"]["total_timesteps"] == 10
    assert cfg["algo"]["name"] == DEFAULTS["algo"]["name"]
    assert DEFAULTS["seed"] == 0  # defaults are not mutated


@pytest.mark.parametrize(
    "override, key",
    [("sed=1", "'sed'"), ("algo.totl_timesteps=5", "'algo.totl_timesteps'"),
     ("observation.variant.x=1", "observation.variant")],
)
def test_unknown_config_key_is_an_error(override: str, key: str) -> None:
    with pytest.raises(ValueError, match=key):
        apply_overrides(DEFAULTS, [override])


def test_section_cannot_be_replaced_by_a_scalar() -> None:
    with pytest.raises(ValueError, match="is a section"):
        merge(DEFAULTS, {"algo": 3})


def test_open_sections_take_any_key() -> None:
    cfg = apply_overrides(DEFAULTS, ["env.config.lanes_count=4", "algo.kwargs.gamma=0.5"])
    assert cfg["env"]["config"] == {"lanes_count": 4}
    assert cfg["algo"]["kwargs"] == {"gamma": 0.5}


def test_unknown_key_in_file_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("algo:\n  nmae: ppo\n")
    with pytest.raises(ValueError, match=r"bad\.yaml.*algo\.nmae"):
        load_config(path)


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_shipped_configs_load(path: Path) -> None:
    cfg = load_config(path)
    assert cfg["algo"]["name"] in ALGORITHMS
    assert cfg["observation"]["variant"] in VARIANTS


def test_shipped_configs_by_name_and_in_the_wheel(tmp_path: Path, monkeypatch) -> None:
    import fnmatch

    import tomllib

    assert shipped_configs() == [p.stem for p in CONFIGS]
    monkeypatch.chdir(tmp_path)  # no agents/ here: the name alone must find the shipped file
    for name in ("highway_fast_ppo", "highway_fast_ppo.yaml"):
        assert resolve_config_path(name).samefile(_ROOT / "agents/configs/highway_fast_ppo.yaml")
    assert load_config("highway_fast_dqn")["algo"]["name"] == "dqn"
    with pytest.raises(FileNotFoundError, match=r"'nope'.*shipped: .*highway_fast_ppo"):
        load_config("nope")
    (tmp_path / "highway_fast_ppo.yaml").write_text("name: mine\n")  # a file wins over a name
    assert load_config("highway_fast_ppo.yaml")["name"] == "mine"
    # a non-editable install has them only if package data lists them
    pyproject = tomllib.loads((_ROOT / "pyproject.toml").read_text())
    patterns = pyproject["tool"]["setuptools"]["package-data"]["agents"]
    for path in CONFIGS:
        rel = path.relative_to(_ROOT / "agents").as_posix()
        assert any(fnmatch.fnmatch(rel, pat) for pat in patterns), rel


def test_train_cli_lists_configs_and_refuses_a_missing_one(capsys) -> None:
    assert train_main(["--list-configs"]) == 0
    assert capsys.readouterr().out.split() == shipped_configs()
    for argv in (["--config", "nope"], []):
        with pytest.raises(SystemExit) as exc:
            train_main(argv)
        assert exc.value.code == 2 and "highway_fast_ppo" in capsys.readouterr().err


def test_variants_map_to_wrapper_arguments() -> None:
    obs = dict(DEFAULTS["observation"], variant="+glk-cv", score=["cv"], vehicles=4)
    kw = prediction_kwargs(obs)
    # the feature model is scored too, after the configured ones
    assert kw == {"predictor": "glk-cv", "horizons_s": (1.0, 2.0, 3.0), "vehicles": 4,
                  "score": ("cv", "glk-cv"), "dict_obs": False, "predictor_params": {}}
    assert prediction_kwargs(dict(obs, score=["glk-cv", "cv"]))["score"] == ("glk-cv", "cv")
    assert prediction_kwargs(dict(obs, variant="base")) is None
    with pytest.raises(ValueError, match="unknown variant"):
        prediction_kwargs(dict(obs, variant="+magic"))


def test_training_envs_do_not_score_but_see_the_same_observations() -> None:
    # online scoring cost about half of a wrapped replay step; training never reads it, so
    # training envs skip it, and evaluation alone reports the online ADE
    from glk_env.envs import REPLAY_ENV_ID
    from glk_env.wrappers.prediction import EPISODE_INFO_KEY, INFO_KEY

    obs_cfg = dict(DEFAULTS["observation"], variant="+glk-cv", score=["cv"])
    assert prediction_kwargs(obs_cfg, score_online=False)["score"] == ()
    env_config = {"action": {"type": "DiscreteMetaAction"}, "reactive": "idm", "duration": 4,
                  "policy_frequency": 2}
    envs = {flag: make_env(REPLAY_ENV_ID, env_config, obs_cfg, score_online=flag)
            for flag in (True, False)}
    infos: dict[bool, list[dict[str, Any]]] = {True: [], False: []}
    obs = {flag: [e.reset(seed=4)[0]] for flag, e in envs.items()}
    for _ in range(8):
        for flag, e in envs.items():
            o, *_, info = e.step(1)
            obs[flag].append(o)
            infos[flag].append(info)
    for a, b in zip(obs[True], obs[False], strict=True):
        np.testing.assert_array_equal(a, b)
    assert any(i.get(INFO_KEY) for i in infos[True])  # running scores once a horizon passed
    assert not any(i.get(INFO_KEY) or EPISODE_INFO_KEY in i for i in infos[False])
    for e in envs.values():
        e.close()


def test_scalar_observation_values_are_one_item_and_bad_ones_are_named() -> None:
    obs = dict(DEFAULTS["observation"], variant="+cv")
    kw = prediction_kwargs(dict(obs, score="glk-cv", horizons_s=2))
    assert kw is not None and kw["score"] == ("glk-cv", "cv") and kw["horizons_s"] == (2.0,)
    with pytest.raises(ValueError, match=r"observation\.horizons_s must be a number or a list"):
        prediction_kwargs(dict(obs, horizons_s="soon"))
    with pytest.raises(ValueError, match=r"observation\.dict_obs must be true or false"):
        prediction_kwargs(dict(obs, dict_obs="maybe"))
    with pytest.raises(ValueError, match=r"observation\.score must be a model name"):
        prediction_kwargs(dict(obs, score=[1]))


def test_training_seeds_share_no_env_seed() -> None:
    from agents.envs import env_seed_base

    n_envs = 8
    used = [set(range(env_seed_base(s), env_seed_base(s) + n_envs)) for s in range(20)]
    assert all(not (a & b) for i, a in enumerate(used) for b in used[i + 1 :])
    assert env_seed_base(3) == env_seed_base(3)  # deterministic
    assert all(0 <= env_seed_base(s) < 2**31 for s in range(20))


def test_glk_idm_features_differ_from_glk_cv_with_shipped_params() -> None:
    # at 1 Hz the default filter warm-up (20 updates) would make +glk-idm equal +glk-cv
    cfg = load_config(_ROOT / "agents" / "configs" / "highway_fast_ppo.yaml",
                      ["observation.dict_obs=true", "observation.score=[]"])
    _need_models("+glk-idm")
    preds = {}
    for variant in ("+glk-cv", "+glk-idm"):
        env = make_env(cfg["env"]["id"], {"duration": 10, "vehicles_density": 2},
                       dict(cfg["observation"], variant=variant))
        env.reset(seed=3)
        preds[variant] = np.stack([env.step(1)[0]["predictions"] for _ in range(6)])
        env.close()
    assert np.abs(preds["+glk-cv"] - preds["+glk-idm"]).max() > 1e-3


def test_env_config_typo_is_an_error() -> None:
    with pytest.raises(ValueError, match="duraton"):
        make_env("highway-fast-v0", {"duraton": 5})


# ---------------------------------------------------------------------------------- features
V, F0, K, H, F = 5, 5, 4, 3, 3


def _box_space(k: int = K) -> gym.spaces.Box:
    return gym.spaces.Box(-np.inf, np.inf, shape=(V * F0 + k * H * F,), dtype=np.float32)


def _dict_space() -> gym.spaces.Dict:
    return gym.spaces.Dict({
        "observation": gym.spaces.Box(-np.inf, np.inf, shape=(V, F0), dtype=np.float32),
        "predictions": gym.spaces.Box(-np.inf, np.inf, shape=(K, H, F), dtype=np.float32),
    })


def _rows(b: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    base = torch.as_tensor(rng.normal(size=(b, V, F0)), dtype=torch.float32)
    base[..., 0] = 1.0
    pred = torch.as_tensor(rng.normal(size=(b, K, H, F)), dtype=torch.float32)
    pred[..., 0] = 1.0
    return base, pred


CASES = [
    ("pooling", "mean", True),
    ("pooling", "max", True),
    ("attention", "mean", True),
    ("pooling", "mean", False),
    ("attention", "mean", False),
]


@pytest.mark.parametrize("mode, pool, aligned", CASES)
@pytest.mark.parametrize("dict_obs", [False, True], ids=["box", "dict"])
def test_extractor_shapes(mode: str, pool: str, aligned: bool, dict_obs: bool) -> None:
    torch.manual_seed(0)
    space = _dict_space() if dict_obs else _box_space()
    layout = ObsLayout(V, F0, K, H * F, aligned=aligned, dict_obs=dict_obs)
    ex = VehicleSetExtractor(space, layout, mode=mode, pool=pool, hidden=16, features_dim=24)
    base, pred = _rows(7, np.random.default_rng(0))
    if dict_obs:
        obs: Any = {"observation": base, "predictions": pred}
    else:
        obs = torch.cat([base.reshape(7, -1), pred.reshape(7, -1)], dim=1)
    out = ex(obs)
    assert out.shape == (7, 24) == (7, ex.features_dim)
    assert torch.isfinite(out).all()
    got_base, got_pred = ex.split(obs)
    assert torch.equal(got_base, base)
    assert torch.equal(got_pred, pred.reshape(7, K, H * F))


def test_extractor_box_base_only_2d() -> None:
    space = gym.spaces.Box(-np.inf, np.inf, shape=(V, F0), dtype=np.float32)
    ex = VehicleSetExtractor(space, ObsLayout(V, F0), hidden=8, features_dim=12)
    base, _ = _rows(3, np.random.default_rng(1))
    assert ex(base).shape == (3, 12)


@pytest.mark.parametrize("mode, pool, aligned", CASES)
def test_extractor_ignores_order_and_absent_vehicles(mode: str, pool: str, aligned: bool) -> None:
    torch.manual_seed(0)
    layout = ObsLayout(V, F0, K, H * F, aligned=aligned, dict_obs=True)
    ex = VehicleSetExtractor(_dict_space(), layout, mode=mode, pool=pool, hidden=16)
    base, pred = _rows(2, np.random.default_rng(2))
    ref = ex({"observation": base, "predictions": pred})
    # swap neighbours 1 and 2 (their base and prediction rows together)
    perm = [0, 2, 1, 3, 4]
    swapped = ex({"observation": base[:, perm], "predictions": pred[:, perm[:K]]})
    torch.testing.assert_close(swapped, ref, rtol=1e-5, atol=1e-5)
    # an absent vehicle's other features do not matter
    base2, pred2 = base.clone(), pred.clone()
    base2[:, 3, 0] = 0.0
    pred2[:, 3, :, 0] = 0.0
    a = ex({"observation": base2, "predictions": pred2})
    base2[:, 3, 1:] += 5.0
    pred2[:, 3, :, 1:] -= 3.0
    b = ex({"observation": base2, "predictions": pred2})
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(a, ref)  # but its presence does


def test_extractor_layout_mismatch_is_an_error() -> None:
    with pytest.raises(ValueError, match="V \\* F0 \\+ K \\* P"):
        VehicleSetExtractor(_box_space(k=2), ObsLayout(V, F0, K, H * F))
    with pytest.raises(ValueError, match="Dict"):
        VehicleSetExtractor(_box_space(), ObsLayout(V, F0, K, H * F, dict_obs=True))


def test_masked_pool_closed_form() -> None:
    h = torch.tensor([[[1.0], [3.0], [100.0]], [[2.0], [4.0], [6.0]]])
    mask = torch.tensor([[True, True, False], [False, False, False]])
    torch.testing.assert_close(masked_pool(h, mask, "mean"), torch.tensor([[2.0], [0.0]]))
    torch.testing.assert_close(masked_pool(h, mask, "max"), torch.tensor([[3.0], [0.0]]))


def test_obs_layout_of_real_envs() -> None:
    env = make_env("highway-fast-v0", {"duration": 3})
    assert obs_layout(env) == ObsLayout(5, 5, 0, 0, base_presence=0)
    obs_cfg = dict(DEFAULTS["observation"], variant="+cv", vehicles=4, score=[])
    env = make_env("highway-fast-v0", {"duration": 3}, obs_cfg)
    layout = obs_layout(env)
    assert (layout.vehicles, layout.pred_vehicles, layout.aligned) == (5, 4, True)
    layout.check(env.observation_space)
    obs, _ = env.reset(seed=0)
    ex = VehicleSetExtractor(env.observation_space, layout, hidden=8, features_dim=8)
    base, pred = ex.split(torch.as_tensor(obs)[None])
    assert torch.all(pred[0, :, 0] == base[0, :K, 0])  # same presence: the slots are aligned


# ---------------------------------------------------------------------------------- callback
class _FakeDrivingEnv(gym.Env):
    """3-step episodes with highway-env-like infos and a scored prediction at the end."""

    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(V, F0), dtype=np.float32)
    action_space = gym.spaces.Discrete(3)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros((V, F0), dtype=np.float32), {}

    def step(self, action: Any):
        self.t += 1
        done = self.t >= 3
        info: dict[str, Any] = {
            "speed": 20.0,
            "crashed": done,
            "prediction": {"cv": {"ade": 0.5, "fde": 1.0}},
        }
        if done:
            info["prediction_episode"] = {
                "cv": {"ade": 1.5, "fde": 3.0, "miss_rate": 0.25, "nll": float("nan")},
            }
        return np.zeros((V, F0), dtype=np.float32), 1.0, done, False, info


def test_episode_prediction_metrics_skips_nan() -> None:
    info = {"prediction_episode": {"cv": {"ade": 1.0, "fde": float("nan")},
                                   "glk-cv": {"ade": 0.5, "nll": 2.0}}}
    assert episode_prediction_metrics(info) == {"cv/ade": 1.0, "glk-cv/ade": 0.5,
                                                "glk-cv/nll": 2.0}
    assert episode_prediction_metrics({}) == {}


def test_callback_logs_episode_and_prediction_metrics(tmp_path: Path) -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv([_FakeDrivingEnv, _FakeDrivingEnv])
    model = PPO("MlpPolicy", env, n_steps=6, batch_size=12, n_epochs=1, seed=0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    cb = EpisodeMetricsCallback()
    model.learn(total_timesteps=12, callback=cb)
    assert cb.episodes == 4  # 12 steps = 6 per env = 2 episodes of 3 steps in each of 2 envs
    with (tmp_path / "progress.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    last = rows[-1]
    assert float(last["episode/return"]) == pytest.approx(3.0)
    assert float(last["episode/length"]) == pytest.approx(3.0)
    assert float(last["episode/crashed"]) == pytest.approx(1.0)
    assert float(last["episode/mean_speed"]) == pytest.approx(20.0)
    assert float(last["prediction/cv/ade"]) == pytest.approx(1.5)
    assert float(last["prediction/cv/fde"]) == pytest.approx(3.0)
    assert float(last["prediction/cv/miss_rate"]) == pytest.approx(0.25)
    assert float(last["prediction/cv/running_ade"]) == pytest.approx(0.5)
    assert "prediction/cv/nll" not in last  # NaN values are not logged


def test_progress_prints_one_plain_line_per_share_of_the_budget() -> None:
    import io

    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv([_FakeDrivingEnv, _FakeDrivingEnv])
    model = PPO("MlpPolicy", env, n_steps=6, batch_size=12, n_epochs=1, seed=0)
    out = io.StringIO()
    model.learn(total_timesteps=24, callback=ProgressCallback(24, lines=4, stream=out))
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()  # nothing rewritten: log files stay readable
    # a line at 6, 12, 18 and 24 steps; each env ends an episode every 3 of its steps
    assert [ln.split(" | ")[0] for ln in lines] == [
        "steps 6/24 (25%)", "steps 12/24 (50%)", "steps 18/24 (75%)", "steps 24/24 (100%)"]
    assert [ln.split(" | ")[4] for ln in lines] == [f"episodes {k}" for k in (2, 4, 6, 8)]
    assert all(ln.endswith("return 3.00 | crashed 1.00") for ln in lines)
    with pytest.raises(ValueError, match="lines"):
        ProgressCallback(10, lines=0)


# ---------------------------------------------------------------------------------- evaluate
def test_mean_ci_closed_form() -> None:
    ci = mean_ci([1.0, 2.0, 3.0])
    # t_{0.975, 2} = 4.302653; s = 1
    assert ci["mean"] == pytest.approx(2.0)
    assert ci["half_width"] == pytest.approx(4.302653 / math.sqrt(3.0), rel=1e-5)
    assert ci["n"] == 3
    assert math.isnan(mean_ci([5.0])["half_width"])
    assert mean_ci([float("nan"), 1.0])["n"] == 1


# ---------------------------------------------------------------------------------- training
def _tiny(variant: str, tmp_path: Path, *extra: str) -> dict[str, Any]:
    return load_config(_ROOT / "agents" / "configs" / "highway_fast_ppo.yaml",
                       _tiny_overrides(variant, tmp_path, *extra))


def _tiny_overrides(variant: str, tmp_path: Path, *extra: str) -> list[str]:
    return [
        f"observation.variant={variant}",
        "observation.score=[cv]",
        "env.config={duration: 4, vehicles_count: 8}",
        "env.n_envs=1",
        "env.vec_env=dummy",
        "algo.total_timesteps=32",
        "algo.kwargs={n_steps: 16, batch_size: 16, n_epochs: 1}",
        "features.hidden=8",
        "features.features_dim=16",
        "algo.net_arch=[16]",
        "train.checkpoint_freq=16",
        f"train.run_dir={tmp_path / variant.replace('+', 'plus-')}",
        "eval.episodes=1",
        "eval.seeds=[123]",
        *extra,
    ]


def test_train_cli_quiet_prints_the_run_directory_only(tmp_path: Path, capsys) -> None:
    # the README's command, by the shipped config's name, with a tiny budget
    argv = ["--config", "highway_fast_ppo", "--quiet", *_tiny_overrides("+cv", tmp_path)]
    assert train_main(argv) == 0
    run_dir = tmp_path / "plus-cv"
    assert capsys.readouterr().out == f"{run_dir}\n"
    assert (run_dir / "model.zip").is_file()


def _need_models(variant: str) -> None:
    from glk_env.predictors import available

    needed = {VARIANTS[variant], "cv"} - {None}
    missing = needed - set(available())
    if missing:
        pytest.skip(f"predictor(s) {sorted(missing)} not registered yet")


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_train_and_evaluate_each_variant(variant: str, tmp_path: Path, capsys) -> None:
    _need_models(variant)
    run_dir = train(_tiny(variant, tmp_path))
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"training ppo on highway-fast-v0 (1 env(s)), observation {variant}")
    assert out[-1].startswith(f"  saved {run_dir / 'model.zip'}")
    assert sum(line.startswith("steps ") for line in out) >= 1
    assert out[-2].startswith("steps 32/32 (100%)")
    for name in ("config.yaml", "model.zip", "logs/progress.csv"):
        assert (run_dir / name).is_file(), name
    assert list((run_dir / "checkpoints").glob("model_*_steps.zip"))
    assert load_config(run_dir / "config.yaml")["observation"]["variant"] == variant
    summary = evaluate_run(run_dir)
    assert (run_dir / "eval.json").is_file()
    assert summary["seeds"] == [123]
    assert 1.0 <= summary["metrics"]["length"]["mean"] <= 4.0
    assert 0.0 <= summary["metrics"]["crashed"]["mean"] <= 1.0
    if variant != "base":
        assert any(k.startswith("prediction/cv/") for k in summary["metrics"])
    share = summary["metrics"]["top_action_share"]["mean"]
    assert 1.0 / 5.0 <= share <= 1.0  # five meta-actions
    if variant == "base":  # sampled actions: reproducible per evaluation seed
        a, b = (evaluate_run(run_dir, 2, [123, 124], False, tmp_path / f"s{i}.json")
                for i in range(2))
        assert a["per_seed"] == b["per_seed"] and a["deterministic"] is False


@pytest.mark.parametrize("dict_obs", [False, True], ids=["box", "dict"])
def test_saved_model_reloads_with_same_actions(dict_obs: bool, tmp_path: Path) -> None:
    variant = "+cv"
    _need_models(variant)
    cfg = _tiny(variant, tmp_path, f"observation.dict_obs={str(dict_obs).lower()}",
                "features.extractor=attention")
    probe = make_env(cfg["env"]["id"], cfg["env"]["config"], cfg["observation"])
    env = make_vec(cfg)
    model = build_model(cfg, env, probe)
    model.learn(total_timesteps=16)
    run_dir = tmp_path / "saved"
    run_dir.mkdir()
    from agents.config import save_config

    save_config(cfg, run_dir / "config.yaml")
    model.save(run_dir / "model.zip")
    loaded = load_model(run_dir)
    obs = env.reset()
    for _ in range(6):
        a, _ = model.predict(obs, deterministic=True)
        b, _ = loaded.predict(obs, deterministic=True)
        np.testing.assert_array_equal(a, b)
        obs, *_ = env.step(a)
    env.close()
    # the same evaluation seed gives the same episodes
    first = run_episodes(loaded, probe, seed=7, episodes=2)
    again = run_episodes(loaded, probe, seed=7, episodes=2)
    assert first == again


def test_dqn_trains(tmp_path: Path, capsys) -> None:
    cfg = load_config(
        _ROOT / "agents" / "configs" / "highway_fast_dqn.yaml",
        ["env.config={duration: 4}", "env.n_envs=1", "env.vec_env=dummy",
         "algo.total_timesteps=24", "algo.kwargs.learning_starts=8",
         "train.checkpoint_freq=0", f"train.run_dir={tmp_path / 'dqn'}"],
    )
    run_dir = train(cfg, progress=False)
    assert type(load_model(run_dir)).__name__ == "DQN"
    assert capsys.readouterr().out == ""  # quiet


# ---------------------------------------------------------------------------------- ego split
def test_held_out_is_a_fixed_fraction() -> None:
    ids = np.arange(10_000)
    mask = held_out(ids, 0.2)
    assert 0.18 < mask.mean() < 0.22
    np.testing.assert_array_equal(held_out(ids[::-1], 0.2), mask[::-1])  # order-free
    assert not held_out(ids, 0.0).any()
    with pytest.raises(ValueError, match="ego_holdout"):
        held_out(ids, 1.0)


class _FakeRecording:
    agent_ids = np.arange(50)
    name = "fake"

    def first_time(self, ids: np.ndarray) -> np.ndarray:
        return np.zeros(len(ids))

    def last_time(self, ids: np.ndarray) -> np.ndarray:
        return np.where(np.asarray(ids) % 2 == 0, 10.0, 1.0)  # odd ids are too short


class _FakeReplayEnv(_FakeDrivingEnv):
    def __init__(self) -> None:
        self.config = {"ego": "random", "min_ego_track_s": 5.0}
        self.recording = _FakeRecording()


@pytest.mark.parametrize("role", ["train", "eval"])
def test_ego_split_draws_from_its_side_only(role: str) -> None:
    env = EgoSplitWrapper(_FakeReplayEnv(), 0.3, role)
    eligible = np.arange(0, 50, 2)
    side = held_out(eligible, 0.3) if role == "eval" else ~held_out(eligible, 0.3)
    np.testing.assert_array_equal(env.egos, eligible[side])
    seen = set()
    for seed in range(40):
        env.reset(seed=seed)
        seen.add(env.unwrapped.config["ego"])
    assert seen <= set(eligible[side].tolist()) and len(seen) > 1
    env.reset(seed=3)
    first = env.unwrapped.config["ego"]
    env.reset(seed=3)
    assert env.unwrapped.config["ego"] == first


def test_replay_env_evaluates_on_held_out_egos_only() -> None:
    cfg = load_config(_ROOT / "agents" / "configs" / "citysim_replay_ppo.yaml")
    frac = cfg["env"]["ego_holdout"]
    seen = {}
    for role in ("train", "eval"):
        env = make_env(cfg["env"]["id"], cfg["env"]["config"], cfg["observation"],
                       ego_holdout=frac, role=role)
        seen[role] = np.array([env.reset(seed=s)[1]["ego_id"] for s in range(6)])
        env.close()
    assert held_out(seen["eval"], frac).all()
    assert not held_out(seen["train"], frac).any()


def test_ego_split_needs_a_replay_env() -> None:
    with pytest.raises(ValueError, match="replay env"):
        EgoSplitWrapper(_FakeDrivingEnv(), 0.2)


# ---------------------------------------------------------------------------------- compare
def test_compare_statistics_state_the_result() -> None:
    from experiments.rl_compare import summarise, welch

    rng = np.random.default_rng(0)
    rows = []
    for variant, shift in (("base", 0.0), ("+cv", 0.0), ("+glk-cv", 5.0)):
        for seed in range(5):
            rows.append({"env": "highway", "variant": variant, "seed": seed,
                         "return": 10.0 + shift + rng.normal(0.0, 0.1), "crashed": 0.1,
                         "mean_speed": 20.0, "length": 20.0})
    summary = {s["variant"]: s for s in summarise(rows)}
    assert summary["base"]["verdict"] == "reference"
    assert summary["+cv"]["verdict"].startswith("no significant difference")
    assert summary["+glk-cv"]["verdict"].startswith("significantly higher")
    assert summary["+glk-cv"]["return"] == pytest.approx(15.0, abs=0.2)
    t, p = welch([1.0], [2.0, 3.0])
    assert math.isnan(t) and math.isnan(p)


def test_compare_writes_table_and_plots(tmp_path: Path) -> None:
    import argparse

    from experiments.rl_compare import plot, summarise, write_csv, write_markdown

    rows = []
    for variant, ret in (("base", 1.0), ("+glk-cv", 2.0)):
        for seed in range(2):
            run_dir = tmp_path / variant / str(seed)
            (run_dir / "logs").mkdir(parents=True)
            (run_dir / "logs" / "progress.csv").write_text(
                "time/total_timesteps,episode/return\n10,0.5\n20,1.5\n"
            )
            row = {"env": "highway", "variant": variant, "seed": seed, "return": ret + seed,
                   "crashed": 0.5 * seed, "mean_speed": 20.0, "length": 20.0,
                   "top_action_share": 1.0, "budget": 20, "run_dir": str(run_dir),
                   "sampled_return": ret + seed, "sampled_crashed": 0.0}
            if variant != "base":
                row["prediction/cv/ade"] = 0.75
            rows.append(row)
    summary = summarise(rows)
    args = argparse.Namespace(envs=["highway"], variants=["base", "+glk-cv"], budget=20,
                              env_budget=[], seeds=[0, 1], episodes=1, eval_seeds=[5],
                              runs_dir=str(tmp_path), out=str(tmp_path), set=[])
    write_csv(rows, tmp_path / "rl_compare.csv")
    write_markdown(summary, rows, ["a note"], args, tmp_path / "rl_compare.md")
    plot(rows, summary, tmp_path, 20)
    text = (tmp_path / "rl_compare.md").read_text()
    assert "| highway | +glk-cv | 2 |" in text
    assert "no significant difference" in text  # Welch p = 0.29 with two seeds each
    assert "| highway | +glk-cv | 0.75 |" in text
    # Welch 95 % CIs by hand: each group's SD is 1/sqrt(2) (return) and 1/sqrt(8) (crash),
    # SE = sqrt(s^2/2 + s^2/2) = s, df = 2, t_0.975,2 = 4.303: return 1 +- 3.04, crash 0 +- 1.52
    assert "| 1.00 [-2.04, 4.04] |" in text and "| 0.00 [-1.52, 1.52] |" in text
    assert "| 20.0 | 1.00 |" in text  # the top-action share after the episode length
    sampled = text.split("with sampled actions")[1]
    assert ("| highway | +glk-cv | 2 | 2.500 +- 6.353 | 1.00 [-2.04, 4.04] | 0.00 +- 0.00 |"
            in sampled)
    assert "highway: 20 env steps per run, training seeds [0, 1]" in text
    assert f"--budget 20 --episodes 1 --eval-seeds 5 --runs-dir {tmp_path}" in text
    assert "a note" in text
    for name in ("rl_compare.csv", "rl_compare_curves.png", "rl_compare_final.png"):
        assert (tmp_path / name).stat().st_size > 0


def test_rl_compare_refuses_bad_arguments_before_training(capsys) -> None:
    from experiments.rl_compare import parse_args

    for argv, message in ((["--episodes", "0"], "--episodes must be >= 1"),
                          (["--set", "foo.bar=1"], "--set: ")):
        with pytest.raises(SystemExit) as exc:
            parse_args(argv)
        assert exc.value.code == 2 and message in capsys.readouterr().err


def test_rl_compare_reuses_a_run_only_with_the_same_resolved_config(tmp_path: Path) -> None:
    from experiments.rl_compare import EVAL_KEYS, _reusable, _trained

    cfg = load_config(_ROOT / "agents" / "configs" / "highway_fast_ppo.yaml",
                      ["env.config.duration=5"])
    run = tmp_path / "run"
    run.mkdir()
    save_config(cfg, run / "config.yaml")
    metrics = {k: {"mean": 0.0} for k in EVAL_KEYS}
    (run / "eval.json").write_text(json.dumps({"episodes_per_seed": 1, "seeds": [7],
                                               "metrics": metrics}))
    assert _reusable(run, cfg, 1, [7]) is not None
    moved = load_config(_ROOT / "agents" / "configs" / "highway_fast_ppo.yaml",
                        ["env.config.duration=5", f"train.run_dir={run.resolve()}"])
    assert _reusable(run, moved, 1, [7]) is not None  # the same run named absolute
    changed = load_config(_ROOT / "agents" / "configs" / "highway_fast_ppo.yaml",
                          ["env.config.duration=8"])
    assert _reusable(run, changed, 1, [7]) is None  # a --set override differs: train again
    assert _reusable(run, cfg, 2, [7]) is None
    # an evaluation without a metric the report needs is redone; the model is kept
    del metrics["top_action_share"]
    (run / "eval.json").write_text(json.dumps({"episodes_per_seed": 1, "seeds": [7],
                                               "metrics": metrics}))
    assert _reusable(run, cfg, 1, [7]) is None
    assert not _trained(run, cfg)  # no model.zip yet
    (run / "model.zip").write_bytes(b"")
    assert _trained(run, cfg) and not _trained(run, changed)


@pytest.mark.parametrize(
    ("override", "message"),
    [("seed=abc", "seed must be an integer >= 0, got 'abc'"),
     ("algo.total_timesteps=0", "algo.total_timesteps must be an integer >= 1"),
     ("env.n_envs=1.5", "env.n_envs must be an integer >= 1, got 1.5")],
)
def test_train_names_a_bad_count_before_building_anything(override: str, message: str,
                                                          tmp_path: Path) -> None:
    from agents.train import train

    cfg = load_config(_ROOT / "agents" / "configs" / "highway_fast_ppo.yaml",
                      [override, f"train.run_dir={tmp_path / 'run'}"])
    with pytest.raises(ValueError, match=re.escape(message)):
        train(cfg)
    assert not (tmp_path / "run").exists()


def test_training_seeds_do_not_replay_each_others_episodes() -> None:
    # SB3's `seed=` re-seeds the vec env with seed + i; `build_model` restores the run's
    # own env seeds, so env 1 of seed 0 and env 0 of seed 1 see different traffic
    from agents.train import build_model

    first = {}
    for seed in (0, 1):
        cfg = load_config(_ROOT / "agents" / "configs" / "highway_fast_ppo.yaml",
                          [f"seed={seed}", "env.n_envs=2", "env.vec_env=dummy",
                           "env.config.duration=2"])
        env = make_vec(cfg)
        probe = make_env(cfg["env"]["id"], cfg["env"]["config"], cfg["observation"])
        build_model(cfg, env, probe)
        first[seed] = env.reset()
        env.close()
        probe.close()
    assert not np.array_equal(first[0][1], first[1][0])
    assert not np.array_equal(first[0][0], first[1][0])


def test_rl_compare_quick_runs_every_variant(tmp_path: Path) -> None:
    # the README's smoke run: every variant, two seeds, the per-seed table and the power table
    from experiments.rl_compare import main

    assert main(["--quick", "--out", str(tmp_path), "--runs-dir", ""]) == 0
    text = (tmp_path / "rl_compare.md").read_text()
    for variant in VARIANTS:
        assert f"| replay-reactive | {variant} | 2 |" in text, variant
    assert "## Power" in text and "| replay-reactive |" in text.split("## Power")[1]
    assert "## Reproduce" in text and "--budget 128" in text
    saved = load_config(tmp_path / "rl_compare_configs" / "replay-reactive" / "plus-oracle"
                        / "seed1.yaml")
    assert saved["observation"]["variant"] == "+oracle" and saved["seed"] == 1
    with (tmp_path / "rl_compare.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * len(VARIANTS)
    assert all(math.isfinite(float(r["return"])) for r in rows)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=40), st.integers(1, 12))
def test_learning_curve_smoothing_is_the_trailing_mean(values: list[float], window: int) -> None:
    from experiments.rl_compare import _smooth

    y = np.asarray(values)
    ref = [np.mean(y[max(0, k - window + 1): k + 1]) for k in range(y.size)]
    np.testing.assert_allclose(_smooth(y, window), ref, rtol=1e-9, atol=1e-9)


def test_rl_compare_result_lines_say_which_variant_differs() -> None:
    from experiments.rl_compare import _result_lines

    def rec(variant: str, p: float, effect: float) -> dict[str, Any]:
        out: dict[str, Any] = {"env": "replay-reactive", "variant": variant, "p": p,
                               "verdict": "v"}
        for key in ("return", "crashed"):
            out.update({f"{key}_effect": effect, f"{key}_effect_low": effect - 0.1,
                        f"{key}_effect_high": effect + 0.1})
        return out

    base = rec("base", float("nan"), float("nan"))
    none = "\n".join(_result_lines([base, rec("+cv", 0.40, 0.2), rec("+oracle", 0.07, 0.5)]))
    assert "no prediction variant changed" in none and "differed significantly" not in none
    some = "\n".join(_result_lines([base, rec("+cv", 0.40, 0.2), rec("+oracle", 0.01, 0.5)]))
    assert "no prediction variant changed" not in some
    assert "replay-reactive `+oracle` (0.50 [0.40, 0.60], p = 0.010)" in some
    assert "`+cv` (" not in some
