"""Agent-centred inputs of the learned predictor, from a `Scene` alone (numpy, no torch).

Each agent gets its own frame: origin at its current position p0, x axis along its current
heading psi. A world point p maps to the agent frame as

    l = R (p - p0),   R = [[cos psi, sin psi], [-sin psi, cos psi]],

and back as p = p0 + R^T l; a covariance maps back as Sigma_world = R^T Sigma_local R.

The observed track is resampled from `Scene.history` at lags k obs_dt, k = obs_steps-1..0
(oldest first, the last being the scene's own state): a lag is taken from the history step
whose lag is nearest, when it is within half a history step; otherwise that point is marked
unobserved. Nothing after the scene's instant is read. Per observed point the features are

    (l_x / POS_SCALE, l_y / POS_SCALE, u_x / VEL_SCALE, u_y / VEL_SCALE, observed)

with u = R v the velocity in the agent frame; unobserved points are all zeros.
"""

from __future__ import annotations

import numpy as np

from glk_env.predictors.learned.config import LearnedConfig
from glk_env.scene import Scene

__all__ = ["NUM_FEATURES", "POS_SCALE", "VEL_SCALE", "agent_frames", "history_features",
           "to_agent_frame", "to_world_frame"]

POS_SCALE = 10.0  # m, positions are fed and predicted in units of 10 m
VEL_SCALE = 10.0  # m/s
NUM_FEATURES = 5


def agent_frames(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """(origin `[N, 2]` m, rotation R `[N, 2, 2]`) of each agent's frame (see module doc)."""
    origin = np.where(scene.valid[:, None], np.nan_to_num(scene.position), 0.0)
    psi = np.where(scene.valid, np.nan_to_num(scene.heading), 0.0)
    c, s = np.cos(psi), np.sin(psi)
    rot = np.stack([np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)], axis=-2)
    return origin, rot


def to_agent_frame(points: np.ndarray, origin: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """World points `[N, ..., 2]` -> agent frame, l = R (p - p0)."""
    shape = (points.shape[0],) + (1,) * (points.ndim - 2) + (2,)
    d = points - origin.reshape(shape)
    r = rot.reshape((*shape[:-1], 2, 2))
    return np.einsum("...ij,...j->...i", r, d)


def to_world_frame(local: np.ndarray, origin: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Agent-frame points `[N, ..., 2]` -> world, p = p0 + R^T l."""
    shape = (local.shape[0],) + (1,) * (local.ndim - 2) + (2,)
    r = rot.reshape((*shape[:-1], 2, 2))
    return origin.reshape(shape) + np.einsum("...ji,...j->...i", r, local)


def _resample_history(scene: Scene, cfg: LearnedConfig) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
    """(position `[N, H, 2]`, velocity `[N, H, 2]`, observed `[N, H]`) at the model's lags."""
    n, h = scene.num_agents, cfg.obs_steps
    pos = np.zeros((n, h, 2))
    vel = np.zeros((n, h, 2))
    seen = np.zeros((n, h), dtype=bool)
    lags = cfg.obs_dt * np.arange(h - 1, -1, -1, dtype=np.float64)  # oldest first, ends at 0
    hist = scene.history
    if hist is not None and hist.num_steps > 0 and n:
        back = np.rint(lags / hist.dt).astype(np.int64)  # history steps back from the last
        ok = (back < hist.num_steps) & (np.abs(back * hist.dt - lags) <= 0.5 * hist.dt + 1e-9)
        for j in np.flatnonzero(ok[:-1]):  # the current point comes from the scene itself
            src = hist.num_steps - 1 - int(back[j])
            valid = hist.valid[:, src]
            pos[:, j] = np.where(valid[:, None], hist.position[:, src], 0.0)
            vel[:, j] = np.where(valid[:, None], hist.velocity[:, src], 0.0)
            seen[:, j] = valid
    state = np.where(scene.valid[:, None], np.nan_to_num(scene.state), 0.0)
    pos[:, -1], vel[:, -1], seen[:, -1] = state[:, :2], state[:, 2:], scene.valid
    return pos, vel, seen


def history_features(scene: Scene, cfg: LearnedConfig) -> np.ndarray:
    """`[N, obs_steps, NUM_FEATURES]` float32 inputs of every agent (see module doc)."""
    pos, vel, seen = _resample_history(scene, cfg)
    origin, rot = agent_frames(scene)
    local = to_agent_frame(pos, origin, rot) / POS_SCALE
    u = np.einsum("nij,nhj->nhi", rot, vel) / VEL_SCALE
    feats = np.concatenate([local, u, seen[..., None].astype(np.float64)], axis=-1)
    return np.where(seen[..., None], feats, 0.0).astype(np.float32)
