"""`LearnedPredictor`: the trained network as a `Predictor` (registry name "learned").

The network predicts, per agent and mode k, Gaussian positions at its own knots
tau_j = j pred_dt (j = 1..P) in the agent frame. `predict` maps them to the requested
`time_grid(horizon_s, dt)` by linear interpolation between the knots, with tau_0 = 0 holding
the current position and zero variance:

    mu(t) = (1 - w) mu_j + w mu_{j+1},   s2(t) = (1 - w) s2_j + w s2_{j+1},
    w = (t - tau_j) / pred_dt,           tau_j <= t <= tau_{j+1}

Velocities are the slope of that interpolant, u(t) = (mu_{j+1} - mu_j) / pred_dt, with
variance (s2_j + s2_{j+1}) / pred_dt^2 (knot errors taken as independent). Back in the world
frame (`features.to_world_frame`) the 4x4 covariance is block-diagonal:

    Sigma = [[R^T diag(s2) R, 0], [0, R^T diag(s2_u) R]]

so it is symmetric positive semi-definite by construction. Horizons beyond P pred_dt are
refused (ValueError naming the checkpoint). torch is imported when the predictor is built.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from glk_env.predictors.base import Prediction, Predictor, register, time_grid
from glk_env.predictors.learned.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
from glk_env.predictors.learned.config import LearnedConfig
from glk_env.predictors.learned.features import POS_SCALE, agent_frames, history_features
from glk_env.scene import Scene

__all__ = ["LearnedPredictor", "interpolate_knots", "resolve_device"]


def resolve_device(device: str) -> str:
    """"cpu", "cuda" or "auto" (cuda when one exists) -> a torch device string.

    Raises ValueError naming the parameter for another value, or for "cuda" without one.
    """
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cpu" or device.startswith("cuda"):
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise ValueError(f"device={device!r}: torch sees no CUDA device here; use 'cpu'")
        return device
    raise ValueError(f"device must be 'cpu', 'cuda[:k]' or 'auto', got {device!r}")


def interpolate_knots(
    mu: np.ndarray, var: np.ndarray, pred_dt: float, times: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Knot means/variances `[N, K, P, 2]` at tau_j = j pred_dt -> values at `times [T]`.

    Returns (position `[N, K, T, 2]`, its variance, velocity `[N, K, T, 2]`, its variance);
    see the module docstring. `times` must lie in (0, P pred_dt].
    """
    n, k, p, _ = mu.shape
    zeros = np.zeros((n, k, 1, 2))
    mu0 = np.concatenate([zeros, mu], axis=2)  # [N, K, P + 1, 2], tau_0 = 0
    var0 = np.concatenate([zeros, var], axis=2)
    j = np.clip(np.ceil(times / pred_dt - 1e-9).astype(np.int64) - 1, 0, p - 1)
    w = ((times - j * pred_dt) / pred_dt)[None, None, :, None]
    pos = (1.0 - w) * mu0[:, :, j] + w * mu0[:, :, j + 1]
    pos_var = (1.0 - w) * var0[:, :, j] + w * var0[:, :, j + 1]
    vel = (mu0[:, :, j + 1] - mu0[:, :, j]) / pred_dt
    vel_var = (var0[:, :, j] + var0[:, :, j + 1]) / pred_dt**2
    return pos, pos_var, vel, vel_var


class LearnedPredictor(Predictor):
    """A `TrackEncoderModel` read from a checkpoint, batched over the scene's agents.

    Args:
        checkpoint: a file written by `glk-train` (default: the shipped `default.pt`).
        device: "cpu" (default), "cuda" or "auto".
        threads: torch CPU threads during `predict` (1; torch's own setting is restored after
            each call), None to leave torch's setting. On a shared or busy machine torch's
            default of one thread per core made a call on 8 agents 20x slower (0.3 s
            against 15 ms), the batches here being small.
    """

    def __init__(self, checkpoint: str | Path | None = None, device: str = "cpu",
                 threads: int | None = 1) -> None:
        try:
            import torch
        except ImportError as exc:
            raise ImportError("the 'learned' predictor needs torch: pip install "
                              "'glk-env[agents]'") from exc

        from glk_env.predictors.learned.model import TrackEncoderModel

        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int)
                                    or threads < 1):
            raise ValueError(f"threads must be None or an integer >= 1, got {threads!r}")
        self.threads = threads
        ckpt = load_checkpoint(DEFAULT_CHECKPOINT if checkpoint is None else checkpoint)
        self.device = resolve_device(device)
        self.config: LearnedConfig = ckpt.config
        self.record: dict[str, Any] = ckpt.record
        self.checkpoint_path: Path = ckpt.path
        model = TrackEncoderModel(ckpt.config)
        try:
            model.load_state_dict(ckpt.state_dict, strict=True)
        except RuntimeError as exc:
            raise ValueError(f"{ckpt.path}: the weights do not fit the config "
                             f"({str(exc).splitlines()[0]})") from None
        self._model = model.to(self.device).eval()
        self._torch = torch

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        times = time_grid(horizon_s, dt)
        cfg = self.config
        if times[-1] > cfg.horizon_s + 1e-9:
            raise ValueError(f"horizon_s={horizon_s} is beyond the {cfg.horizon_s:g} s the "
                             f"model in {self.checkpoint_path} was trained for")
        n, k, t = scene.num_agents, cfg.modes, times.shape[0]
        if n == 0:
            return Prediction(np.zeros(0, np.int64), times, np.zeros((0, k, t, 4)),
                              np.zeros((0, k, t, 4, 4)), np.zeros((0, k)),
                              np.zeros((0, k), bool), np.full((0, k), -1), self.name)
        torch = self._torch
        feats = torch.from_numpy(history_features(scene, cfg)).to(self.device)
        old_threads = torch.get_num_threads()
        if self.threads is not None:
            torch.set_num_threads(self.threads)
        try:
            with torch.no_grad():
                logits, mu, sigma = self._model(feats)
        finally:
            torch.set_num_threads(old_threads)
        prob = torch.softmax(logits.double(), dim=1).cpu().numpy()
        mu_m = mu.cpu().double().numpy() * POS_SCALE
        var_m = (sigma.cpu().double().numpy() * POS_SCALE) ** 2
        pos, pos_var, vel, vel_var = interpolate_knots(mu_m, var_m, cfg.pred_dt, times)
        origin, rot = agent_frames(scene)
        c = rot[:, 0, 0][:, None, None]  # cos psi, [N, 1, 1]
        sn = rot[:, 0, 1][:, None, None]  # sin psi
        mean = np.empty((n, k, t, 4))
        # p = p0 + R^T l, v = R^T u:  x = c l_x - s l_y,  y = s l_x + c l_y
        mean[..., 0] = origin[:, 0, None, None] + c * pos[..., 0] - sn * pos[..., 1]
        mean[..., 1] = origin[:, 1, None, None] + sn * pos[..., 0] + c * pos[..., 1]
        mean[..., 2] = c * vel[..., 0] - sn * vel[..., 1]
        mean[..., 3] = sn * vel[..., 0] + c * vel[..., 1]
        cov = np.zeros((n, k, t, 4, 4))
        for i, var in ((0, pos_var), (2, vel_var)):
            # R^T diag(a, b) R = [[a c^2 + b s^2, (a - b) c s], [(a - b) c s, a s^2 + b c^2]]
            a, b, j = var[..., 0], var[..., 1], i + 1
            cov[..., i, i] = a * c * c + b * sn * sn
            cov[..., j, j] = a * sn * sn + b * c * c
            cov[..., i, j] = cov[..., j, i] = (a - b) * c * sn
        valid = np.repeat(scene.valid[:, None], k, axis=1)
        gone = ~scene.valid
        mean[gone], cov[gone] = 0.0, 0.0
        return Prediction(
            ids=scene.ids.copy(), times=times, mean=mean, cov=cov,
            prob=np.where(valid, prob, 0.0), valid=valid,
            lane=np.full((n, k), -1, dtype=np.int64), model=self.name or "learned",
        )


@register("learned")
def _make_learned(checkpoint: str | Path | None = None, device: str = "cpu",
                  threads: int | None = 1) -> Predictor:
    return LearnedPredictor(checkpoint=checkpoint, device=device, threads=threads)
