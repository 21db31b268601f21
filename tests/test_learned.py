"""The learned predictor: features, interpolation, model output, training, checkpoints, CLI."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.data.recording import Recording
from glk_env.predictors import make
from glk_env.predictors.learned.checkpoint import (
    DEFAULT_CHECKPOINT,
    load_checkpoint,
    record_path,
    save_checkpoint,
)
from glk_env.predictors.learned.config import GATRAJ, LearnedConfig
from glk_env.predictors.learned.dataset import samples_from_recording, split_by_time
from glk_env.predictors.learned.features import (
    POS_SCALE,
    VEL_SCALE,
    agent_frames,
    history_features,
    to_agent_frame,
    to_world_frame,
)
from glk_env.predictors.learned.predictor import interpolate_knots
from glk_env.predictors.learned.train import TrainSettings, fit, truncate_histories
from glk_env.scene import AgentHistory, Scene

torch = pytest.importorskip("torch")  # the agents extra; installed in the dev set
torch.set_num_threads(1)

TINY = LearnedConfig(obs_steps=4, obs_dt=0.5, pred_steps=4, pred_dt=0.5, modes=2, hidden=16,
                     head_hidden=32)
FT = 0.3048


def straight_lane_recording(fps: float = 10.0, duration_s: float = 60.0) -> Recording:
    """Cars on three straight lanes along +x, entering every 2 s at 8..20 m/s, some
    accelerating gently; each stays in its lane."""
    rng = np.random.default_rng(7)
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("frame", "agent", "x", "y", "vx", "vy")}
    for agent, enter in enumerate(np.arange(0.0, duration_s - 8.0, 2.0)):
        v0, a = rng.uniform(8.0, 20.0), rng.uniform(-0.5, 0.5)
        frames = np.arange(round(enter * fps), round(min(enter + 15.0, duration_s) * fps) + 1)
        t = frames / fps - enter
        cols["frame"].append(frames)
        cols["agent"].append(np.full(frames.shape, agent))
        cols["x"].append(v0 * t + 0.5 * a * t * t)
        cols["y"].append(np.full(frames.shape, 3.5 * (agent % 3)))
        cols["vx"].append(v0 + a * t)
        cols["vy"].append(np.zeros(frames.shape))
    c = {k: np.concatenate(v) for k, v in cols.items()}
    return Recording.from_columns("straight", fps, c["frame"], c["agent"], c["x"], c["y"],
                                  c["vx"], c["vy"])


def write_citysim(rec: Recording, path: Path) -> Path:
    import pandas as pd

    pd.DataFrame({"frameNum": rec.frame, "carId": rec.agent, "carCenterXft": rec.x / FT,
                  "carCenterYft": rec.y / FT}).sort_values(["frameNum", "carId"]).to_csv(
        path, index=False)
    return path


@pytest.fixture(scope="module")
def toy() -> Recording:
    return straight_lane_recording()


@pytest.fixture(scope="module")
def toy_split(toy):
    samples = samples_from_recording(toy, TINY, interval_s=0.5)
    return split_by_time(samples, 45.0, TINY.horizon_s)


def quick_fit(train, val, seed: int = 0, epochs: int = 30):
    return fit(train, val, TINY, TrainSettings(seed=seed, epochs=epochs, batch_size=32,
                                               lr=1e-2), progress=False)


# ------------------------------------------------------------------ import and registry

def test_import_glk_env_does_not_import_torch():
    code = "import sys, glk_env; glk_env.available(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "False"


def test_registered_with_the_shipped_checkpoint():
    p = make("learned")
    assert p.checkpoint_path == DEFAULT_CHECKPOINT
    assert DEFAULT_CHECKPOINT.stat().st_size < 3_000_000
    assert record_path(DEFAULT_CHECKPOINT).is_file()
    assert p.config.horizon_s == pytest.approx(6.0)


# ------------------------------------------------------------------ features

@settings(max_examples=50, deadline=None)
@given(st.floats(-100, 100), st.floats(-100, 100), st.floats(-4, 4),
       st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=1, max_size=5))
def test_agent_frame_round_trip(x, y, psi, pts):
    scene = Scene.create(np.array([[x, y]]), np.array([[1.0, 0.0]]), heading=np.array([psi]))
    origin, rot = agent_frames(scene)
    p = np.array(pts, dtype=np.float64)[None]
    local = to_agent_frame(p, origin, rot)
    np.testing.assert_allclose(to_world_frame(local, origin, rot), p, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(local, axis=-1),
                               np.linalg.norm(p - [x, y], axis=-1), atol=1e-9)


def test_history_features_of_a_straight_track():
    """A car heading 30 deg at 10 m/s: past points lie behind it on its own x axis."""
    psi, v, dt = np.pi / 6, 10.0, 0.1
    d = np.array([np.cos(psi), np.sin(psi)])
    lags = dt * np.arange(35, -1, -1)  # 3.5 s of history at 0.1 s
    pos = (np.array([5.0, -2.0]) - lags[:, None] * v * d)[None]
    vel = np.broadcast_to(v * d, pos.shape).copy()
    hist = AgentHistory(pos, vel, np.full((1, 36), psi), np.ones((1, 36), bool), dt)
    scene = Scene.create(pos[:, -1], vel[:, -1], heading=np.array([psi]), history=hist)
    f = history_features(scene, GATRAJ)
    assert f.shape == (1, 8, 5)
    want_x = -v * 0.5 * np.arange(7, -1, -1) / POS_SCALE
    np.testing.assert_allclose(f[0, :, 0], want_x, atol=1e-5)
    np.testing.assert_allclose(f[0, :, 1], 0.0, atol=1e-5)
    np.testing.assert_allclose(f[0, :, 2], v / VEL_SCALE, atol=1e-5)
    assert np.all(f[0, :, 4] == 1.0)


def test_history_shorter_than_the_model_reads_is_marked_unobserved():
    """1 s of history at 0.1 s: lags 0, 0.5 and 1 s are observed, 1.5..3.5 s are not."""
    hist = AgentHistory(np.zeros((2, 11, 2)), np.zeros((2, 11, 2)), np.zeros((2, 11)),
                        np.ones((2, 11), bool), 0.1)
    scene = Scene.create(np.zeros((2, 2)), np.ones((2, 2)), history=hist)
    f = history_features(scene, GATRAJ)
    np.testing.assert_array_equal(f[:, :, 4], [[0, 0, 0, 0, 0, 1, 1, 1]] * 2)
    assert np.all(f[:, :5] == 0.0)
    no_hist = history_features(Scene.create(np.zeros((1, 2)), np.ones((1, 2))), GATRAJ)
    np.testing.assert_array_equal(no_hist[0, :, 4], [0, 0, 0, 0, 0, 0, 0, 1])


def test_samples_use_nothing_after_the_issue_instant(toy):
    """Changing the recording after t0 + horizon changes no sample issued by t0."""
    cut = toy.select_time(0.0, 30.0)
    full = samples_from_recording(toy, TINY)
    part = samples_from_recording(cut, TINY)
    keep = full.t0 <= 30.0 - TINY.horizon_s + 1e-9
    assert part.size == int(keep.sum()) > 0
    np.testing.assert_array_equal(part.features, full.features[keep])
    np.testing.assert_array_equal(part.target, full.target[keep])


def test_time_split_keeps_targets_out_of_the_validation_window(toy_split):
    train, val = toy_split
    assert train.size > 0 and val.size > 0
    assert np.all(train.t0 + TINY.horizon_s <= 45.0 + 1e-9)
    assert np.all(val.t0 >= 45.0 - 1e-9)


def test_truncate_histories():
    rng = np.random.default_rng(0)
    f = np.ones((500, 6, 5), np.float32)
    out = truncate_histories(f, 0.5, rng)
    kept = out[:, :, 4].sum(axis=1)
    assert np.all(out[:, -1, 4] == 1.0)  # the current point always stays
    assert 0.3 < np.mean(kept < 6) < 0.5  # p (1 - 1/6) of the samples lose points
    np.testing.assert_array_equal(truncate_histories(f, 0.0, rng), f)


# ------------------------------------------------------------------ interpolation

def test_interpolate_knots_closed_form():
    mu = np.array([1.0, 2.0, 4.0])[None, None, :, None] * np.ones((1, 1, 3, 2))
    var = np.array([1.0, 3.0, 5.0])[None, None, :, None] * np.ones((1, 1, 3, 2))
    times = np.array([0.25, 0.5, 0.75, 1.0, 1.5])
    pos, pvar, vel, vvar = interpolate_knots(mu, var, 0.5, times)
    np.testing.assert_allclose(pos[0, 0, :, 0], [0.5, 1.0, 1.5, 2.0, 4.0])
    np.testing.assert_allclose(pvar[0, 0, :, 0], [0.5, 1.0, 2.0, 3.0, 5.0])
    np.testing.assert_allclose(vel[0, 0, :, 0], [2.0, 2.0, 2.0, 2.0, 4.0])
    np.testing.assert_allclose(vvar[0, 0, :, 0], [4.0, 4.0, 16.0, 16.0, 32.0])


# ------------------------------------------------------------------ the predictor

def test_prediction_shapes_and_validity():
    from glk_env.data.io import load_recording
    from glk_env.data.synthetic import default_recording_paths

    rec = load_recording(default_recording_paths()[0])
    scene = rec.scene_at(rec.start_time + 30.0, history_s=3.5)
    scene = dataclasses.replace(scene, valid=np.arange(scene.num_agents) != 0)
    p = make("learned")
    pred = p.predict(scene, 6.0, 0.1)
    pred.validate()
    n, k = scene.num_agents, p.config.modes
    assert pred.mean.shape == (n, k, 60, 4) and pred.model == "learned"
    assert np.all(np.isfinite(pred.mean)) and np.all(np.isfinite(pred.cov))
    np.testing.assert_allclose(pred.cov, np.swapaxes(pred.cov, -1, -2))
    assert np.linalg.eigvalsh(pred.cov[1:]).min() > 0
    np.testing.assert_allclose(pred.prob[1:].sum(axis=1), 1.0, atol=1e-12)
    assert not pred.valid[0].any() and pred.valid[1:].all() and pred.prob[0].sum() == 0
    # the first knot (0.5 s) is near the current position: within 0.5 s at 25 m/s
    step = np.linalg.norm(pred.xy[1:, :, 4] - scene.position[1:, None], axis=-1)
    assert step.max() < 12.5
    empty = p.predict(scene.select(np.zeros(scene.num_agents, bool)), 6.0, 0.1)
    empty.validate()
    assert empty.num_agents == 0


def test_horizon_beyond_the_model_is_refused():
    p = make("learned")
    with pytest.raises(ValueError, match=r"beyond the 6 s .*default\.pt"):
        p.predict(Scene.create(np.zeros((1, 2)), np.ones((1, 2))), 8.0, 0.1)


def test_without_torch_the_error_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # makes `import torch` raise ImportError
    with pytest.raises(ImportError, match=r"glk-env\[agents\]"):
        make("learned")


def test_predict_runs_on_its_own_thread_count_and_restores_torchs():
    scene = Scene.create(np.zeros((2, 2)), np.ones((2, 2)))
    torch.set_num_threads(2)
    try:
        for threads in (1, None):
            make("learned", threads=threads).predict(scene, 6.0, 0.5).validate()
            assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)
    with pytest.raises(ValueError, match="threads"):
        make("learned", threads=0)


def test_device_must_exist():
    with pytest.raises(ValueError, match="device"):
        make("learned", device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA"):
            make("learned", device="cuda")


# ------------------------------------------------------------------ training

def _ade(pred_xy: np.ndarray, target: np.ndarray) -> float:
    return float(np.linalg.norm(pred_xy - target, axis=-1).mean()) * POS_SCALE


def test_a_short_training_beats_a_zero_velocity_guess(toy_split):
    train, val = toy_split
    state, logs, best = quick_fit(train, val)
    assert logs[-1].train_nll < logs[0].train_nll
    from glk_env.predictors.learned.model import TrackEncoderModel

    model = TrackEncoderModel(TINY)
    model.load_state_dict(state)
    with torch.no_grad():
        logits, mu, _ = model(torch.from_numpy(val.features))
    best_mode = logits.argmax(dim=1).numpy()
    xy = mu.numpy()[np.arange(val.size), best_mode]
    zero_velocity = _ade(np.zeros_like(val.target), val.target)  # stays where it is
    assert zero_velocity > 10.0  # the toy cars move 8..20 m/s
    assert _ade(xy, val.target) < 0.25 * zero_velocity
    assert logs[best].val_ade == pytest.approx(_ade(xy, val.target), rel=1e-4)


def test_training_is_deterministic_under_a_seed(toy_split):
    train, val = toy_split
    a, logs_a, _ = quick_fit(train, val, seed=3, epochs=2)
    b, logs_b, _ = quick_fit(train, val, seed=3, epochs=2)
    c, _, _ = quick_fit(train, val, seed=4, epochs=2)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert logs_a == logs_b
    assert not all(torch.equal(a[k], c[k]) for k in a)
    assert torch.get_num_threads() == 1  # the fit restored the caller's setting


def test_no_training_sample_is_a_clear_error(toy):
    empty = samples_from_recording(toy.select_time(0.0, 1.0), TINY)
    with pytest.raises(ValueError, match="no training sample"):
        quick_fit(empty, empty)


# ------------------------------------------------------------------ checkpoints

def test_checkpoint_round_trip(tmp_path, toy_split, toy):
    train, val = toy_split
    state, _, _ = quick_fit(train, val, epochs=1)
    path = save_checkpoint(tmp_path / "m.pt", TINY, state, {"note": "tiny"},
                           json_extra={"wall_s": 1.0})
    ckpt = load_checkpoint(path)
    assert ckpt.config == TINY and ckpt.record == {"note": "tiny"}
    assert all(torch.equal(ckpt.state_dict[k], state[k]) for k in state)
    assert json.loads(record_path(path).read_text()) == {"note": "tiny", "wall_s": 1.0}
    p = make("learned", checkpoint=path)
    scene = toy.scene_at(30.0, history_s=TINY.history_s)
    a, b = p.predict(scene, 2.0, 0.5), make("learned", checkpoint=path).predict(scene, 2.0, 0.5)
    np.testing.assert_array_equal(a.mean, b.mean)
    from glk_env.predictors.learned.model import TrackEncoderModel

    model = TrackEncoderModel(TINY)
    model.load_state_dict(state)
    with torch.no_grad():
        _, mu, sigma = model(torch.from_numpy(history_features(scene, TINY)))
    origin, rot = agent_frames(scene)
    want = to_world_frame(mu.double().numpy() * POS_SCALE, origin, rot)
    np.testing.assert_allclose(a.xy, want, atol=1e-9)
    # the closed-form rotation of the covariance against the matrix product R^T diag(s2) R
    s2 = (sigma.double().numpy() * POS_SCALE) ** 2
    want_cov = np.einsum("nia,nkti,nib->nktab", rot, s2, rot)
    np.testing.assert_allclose(a.position_cov, want_cov, rtol=1e-12, atol=1e-12)


def test_bad_checkpoints_name_the_file(tmp_path, toy_split):
    missing = tmp_path / "none.pt"
    with pytest.raises(ValueError, match=r"none\.pt: .*not found"):
        make("learned", checkpoint=missing)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"junk\.pt: not a readable torch checkpoint"):
        load_checkpoint(junk)
    other = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, other)
    with pytest.raises(ValueError, match=r"other\.pt: not a 'glk-learned' checkpoint"):
        load_checkpoint(other)
    state, _, _ = quick_fit(*toy_split, epochs=1)
    old = tmp_path / "old.pt"
    save_checkpoint(old, TINY, state, {})
    doc = torch.load(old, weights_only=True)
    torch.save({**doc, "version": 99}, old)
    with pytest.raises(ValueError, match=r"old\.pt: checkpoint version 99"):
        load_checkpoint(old)
    wrong = tmp_path / "wrong.pt"
    torch.save({**doc, "config": {**doc["config"], "hidden": 8}}, wrong)
    with pytest.raises(ValueError, match=r"wrong\.pt: the weights do not fit"):
        make("learned", checkpoint=wrong)
    torch.save({**doc, "config": {**doc["config"], "modes": 0}}, wrong)
    with pytest.raises(ValueError, match=r"wrong\.pt: LearnedConfig\.modes"):
        load_checkpoint(wrong)


# ------------------------------------------------------------------ glk-train

def test_glk_train_cli_is_repeatable(tmp_path, toy, capsys):
    from glk_env.cli.train import main

    csv = write_citysim(toy, tmp_path / "toy.csv")
    args = ["--recording", str(csv), "--fps", "10", "--obs-steps", "4", "--pred-steps", "4",
            "--obs-dt", "0.5", "--hidden", "16", "--epochs", "2", "--interval", "2",
            "--out", str(tmp_path / "m.pt"), "--tensorboard", str(tmp_path / "tb"), "--quiet"]
    assert main(args) == 0
    first = (tmp_path / "m.pt").read_bytes()
    record = json.loads((tmp_path / "m.json").read_text())
    assert record["data"]["by"] == "time"
    assert record["data"]["train_recordings"][0]["fps"] == 10.0
    assert record["horizon_s"] == 2.0 and record["config"]["hidden"] == 16
    assert record["command"].startswith("glk-train --recording")
    assert len(record["epochs"]) == 2 and record["data"]["n_val"] > 0
    assert any((tmp_path / "tb").iterdir())
    again = [a for a in args if a not in ("--quiet", "--tensorboard", str(tmp_path / "tb"))]
    assert main([*again, "--no-tensorboard"]) == 0
    assert (tmp_path / "m.pt").read_bytes() == first  # same data and settings, same bytes


def test_glk_train_cli_bad_input(tmp_path, capsys):
    from glk_env.cli.train import main

    with pytest.raises(SystemExit) as exc:
        main(["--recording", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "m.pt")])
    assert exc.value.code == 2
    assert "nope.csv: recording file not found" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--recording", str(tmp_path / "x.csv"), "--out", str(tmp_path / "m.bin")])
    assert "must end in .pt" in capsys.readouterr().err
