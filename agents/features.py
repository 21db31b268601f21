"""A permutation-aware features extractor for per-vehicle observations (SB3).

The observation holds two sets of per-vehicle rows:

- the base observation `[V, F0]` (highway-env `Kinematics`; row 0 is the ego vehicle),
- optionally the predictions `[K, P]` of K observed slots (P = H * F: per horizon
  `[presence, x, y]` (+ `[std_x, std_y]`); see `glk_env.wrappers.PredictionWrapper`, whose
  slots are the Kinematics rows in the same order, ego first).

They arrive either concatenated in one flat Box (`[V * F0 + K * P]`, base first) or as a Dict
`{"observation": [V, F0], "predictions": [K, H, F]}`. `ObsLayout` tells the extractor which.

When the prediction slots are the base rows (`aligned`, the wrapper's layout), each vehicle's
token is its base row concatenated with its prediction row (zeros past K); otherwise the two
sets are encoded apart. The ego token goes through its own MLP; the other vehicles through one
shared encoder (per set), so the network does not depend on the order of the rows. The
sets are then summarised by masked mean or max pooling (`"pooling"`), or by attention with the
ego embedding as the query (`"attention"`). Absent vehicles (presence feature 0) are masked out.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

__all__ = ["ObsLayout", "VehicleSetExtractor", "masked_pool", "numel"]


def numel(space: gym.Space) -> int:
    """Number of values in one sample of a Box-like space; ValueError if it has no shape."""
    if space.shape is None:
        raise ValueError(f"space {space} has no shape")
    return int(np.prod(space.shape))


@dataclass(frozen=True)
class ObsLayout:
    """Where the per-vehicle rows sit in an observation.

    Attributes:
        vehicles: V, rows of the base observation (ego first).
        base_features: F0, features per base row.
        pred_vehicles: K, predicted neighbours (0: no predictions).
        pred_features: P, features per prediction row (H * F).
        base_presence: column of the presence flag in a base row, or None (all present).
        pred_presence: column of the presence flag in a prediction row, or None.
        aligned: prediction row k describes base row k (k < K); needs K <= V.
        dict_obs: True for Dict observations, False for one flat (or `[V, F0]`) Box.
        base_key, pred_key: the Dict keys.
    """

    vehicles: int
    base_features: int
    pred_vehicles: int = 0
    pred_features: int = 0
    base_presence: int | None = 0
    pred_presence: int | None = 0
    aligned: bool = True
    dict_obs: bool = False
    base_key: str = "observation"
    pred_key: str = "predictions"

    @property
    def flat_size(self) -> int:
        """Length of the flat Box observation, `V * F0 + K * P`."""
        return self.vehicles * self.base_features + self.pred_vehicles * self.pred_features

    def check(self, space: gym.Space) -> None:
        """Raise ValueError when `space` does not hold this layout."""
        if self.aligned and self.pred_vehicles > self.vehicles:
            raise ValueError(
                f"aligned layout needs pred_vehicles <= vehicles, got {self.pred_vehicles} > "
                f"{self.vehicles}"
            )
        if self.dict_obs:
            if not isinstance(space, gym.spaces.Dict):
                raise ValueError(f"layout expects a Dict observation space, got {space}")
            base = numel(space[self.base_key])
            if base != self.vehicles * self.base_features:
                raise ValueError(
                    f"Dict[{self.base_key!r}] has {base} values, layout expects "
                    f"V * F0 = {self.vehicles} * {self.base_features}"
                )
            if self.pred_vehicles:
                pred = numel(space[self.pred_key])
                if pred != self.pred_vehicles * self.pred_features:
                    raise ValueError(
                        f"Dict[{self.pred_key!r}] has {pred} values, layout expects "
                        f"K * P = {self.pred_vehicles} * {self.pred_features}"
                    )
            return
        if not isinstance(space, gym.spaces.Box):
            raise ValueError(f"layout expects a Box observation space, got {space}")
        size = numel(space)
        if size != self.flat_size:
            raise ValueError(
                f"Box observation has {size} values, layout expects V * F0 + K * P = "
                f"{self.vehicles} * {self.base_features} + "
                f"{self.pred_vehicles} * {self.pred_features} = {self.flat_size}"
            )


def _mlp(n_in: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, n_out), nn.ReLU(), nn.Linear(n_out, n_out), nn.ReLU())


def masked_pool(h: torch.Tensor, mask: torch.Tensor, mode: str) -> torch.Tensor:
    """Pool `h [B, N, D]` over N where `mask [B, N]` is True; `[B, D]`, zeros if none is."""
    m = mask.unsqueeze(-1).to(h.dtype)
    if mode == "mean":
        return (h * m).sum(dim=1) / m.sum(dim=1).clamp(min=1.0)
    if mode == "max":
        filled = h.masked_fill(~mask.unsqueeze(-1), float("-inf"))
        pooled = filled.max(dim=1).values
        return torch.where(torch.isfinite(pooled), pooled, torch.zeros_like(pooled))
    raise ValueError(f"pool must be 'mean' or 'max', got {mode!r}")


def _presence(rows: torch.Tensor, column: int | None) -> torch.Tensor:
    if column is None:
        return torch.ones(rows.shape[:2], dtype=torch.bool, device=rows.device)
    return rows[..., column] > 0.5


class VehicleSetExtractor(BaseFeaturesExtractor):
    """Ego MLP + shared per-vehicle encoders + masked pooling or ego-query attention.

    Output: `[B, features_dim]`.

    Args:
        observation_space: Box `[V * F0 + K * P]` (or `[V, F0]`) or Dict, matching `layout`.
        layout: the row layout (`ObsLayout`).
        mode: "pooling" or "attention".
        pool: "mean" or "max" (pooling only).
        hidden: width of the per-vehicle embeddings.
        features_dim: output width.
        heads: attention heads (attention only; must divide `hidden`).
    """

    def __init__(
        self,
        observation_space: gym.Space,
        layout: ObsLayout,
        mode: str = "pooling",
        pool: str = "mean",
        hidden: int = 64,
        features_dim: int = 128,
        heads: int = 2,
    ) -> None:
        super().__init__(observation_space, features_dim)
        layout.check(observation_space)
        if mode not in ("pooling", "attention"):
            raise ValueError(f"mode must be 'pooling' or 'attention', got {mode!r}")
        if mode == "pooling" and pool not in ("mean", "max"):
            raise ValueError(f"pool must be 'mean' or 'max', got {pool!r}")
        if mode == "attention" and hidden % heads:
            raise ValueError(f"hidden={hidden} must be a multiple of heads={heads}")
        self.layout = layout
        self.mode = mode
        self.pool = pool
        self._joint = bool(layout.aligned and layout.pred_vehicles)
        n_row = layout.base_features + (layout.pred_features if self._joint else 0)
        self.ego_encoder = _mlp(n_row, hidden)
        self.vehicle_encoder = _mlp(n_row, hidden)
        separate = bool(layout.pred_vehicles and not self._joint)
        self.prediction_encoder = _mlp(layout.pred_features, hidden) if separate else None
        if mode == "attention":
            self.attention = nn.MultiheadAttention(hidden, heads, batch_first=True)
            n_cat = 2 * hidden
        else:
            n_cat = hidden * (3 if separate else 2)
        self.head = nn.Sequential(nn.Linear(n_cat, features_dim), nn.ReLU())

    def split(
        self, observations: torch.Tensor | dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Observation -> (base rows `[B, V, F0]`, prediction rows `[B, K, P]` or None)."""
        lay = self.layout
        if isinstance(observations, dict):
            base = observations[lay.base_key]
            b = base.shape[0]
            base = base.reshape(b, lay.vehicles, lay.base_features)
            pred = (
                observations[lay.pred_key].reshape(b, lay.pred_vehicles, lay.pred_features)
                if lay.pred_vehicles
                else None
            )
            return base, pred
        b = observations.shape[0]
        flat = observations.reshape(b, -1)
        n_base = lay.vehicles * lay.base_features
        base = flat[:, :n_base].reshape(b, lay.vehicles, lay.base_features)
        pred = (
            flat[:, n_base:].reshape(b, lay.pred_vehicles, lay.pred_features)
            if lay.pred_vehicles
            else None
        )
        return base, pred

    def forward(self, observations: torch.Tensor | dict[str, torch.Tensor]) -> torch.Tensor:
        base, pred = self.split(observations)
        rows = base
        if self._joint and pred is not None:
            pad = self.layout.vehicles - self.layout.pred_vehicles
            if pad:
                pred = torch.nn.functional.pad(pred, (0, 0, 0, pad))
            rows = torch.cat([base, pred], dim=-1)  # [B, V, F0 + P]
        ego = self.ego_encoder(rows[:, 0])  # [B, D]
        others = rows[:, 1:]
        tokens = [self.vehicle_encoder(others)]  # [B, V-1, D]
        masks = [_presence(others, self.layout.base_presence)]
        if pred is not None and self.prediction_encoder is not None:
            tokens.append(self.prediction_encoder(pred))  # [B, K, D]
            masks.append(_presence(pred, self.layout.pred_presence))
        if self.mode == "pooling":
            pooled = [masked_pool(h, m, self.pool) for h, m in zip(tokens, masks, strict=True)]
            return self.head(torch.cat([ego, *pooled], dim=1))
        # The ego is a key too, so every query has at least one unmasked key.
        keys = torch.cat([ego.unsqueeze(1), *tokens], dim=1)
        valid = torch.cat([torch.ones_like(masks[0][:, :1]), *masks], dim=1)
        attended, _ = self.attention(ego.unsqueeze(1), keys, keys, key_padding_mask=~valid)
        return self.head(torch.cat([ego, attended.squeeze(1)], dim=1))
