"""`LearnedConfig`: the time grids and the size of the learned predictor (no torch here).

The model reads `obs_steps` past points spaced `obs_dt` (the last one is the scene's own
instant) and predicts `pred_steps` points spaced `pred_dt` after it, for `modes` modes.
`GATRAJ` is the paper's GATraj comparison: 8 observed and 12 predicted steps at 0.5 s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

__all__ = ["DEFAULT", "GATRAJ", "LearnedConfig"]


@dataclass(frozen=True)
class LearnedConfig:
    """Architecture and time grids of one learned model.

    Attributes:
        obs_steps: observed points, the current one included (11).
        obs_dt: s between observed points (0.1: the 1 s of history glk-bench scenes carry).
        pred_steps: predicted points (12).
        pred_dt: s between predicted points (0.5; 12 x 0.5 = the paper's 6 s horizon).
        modes: K, the number of predicted modes (3).
        hidden: width of the LSTM encoder (64).
        head_hidden: width of the hidden layer of the output head (128).
        min_std_m: floor of the predicted standard deviation per axis, m (0.1).
    """

    obs_steps: int = 11
    obs_dt: float = 0.1
    pred_steps: int = 12
    pred_dt: float = 0.5
    modes: int = 3
    hidden: int = 64
    head_hidden: int = 128
    min_std_m: float = 0.1

    def validate(self) -> None:
        """Raise ValueError naming the field when a value is out of range."""
        for name in ("obs_steps", "pred_steps", "modes", "hidden", "head_hidden"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"LearnedConfig.{name} must be an integer >= 1, got {value!r}")
        for name in ("obs_dt", "pred_dt", "min_std_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"LearnedConfig.{name} must be a finite number > 0, got "
                                 f"{value!r}")

    @property
    def horizon_s(self) -> float:
        """s, the last predicted instant: pred_steps x pred_dt."""
        return self.pred_steps * self.pred_dt

    @property
    def history_s(self) -> float:
        """s of history the model reads: (obs_steps - 1) x obs_dt."""
        return (self.obs_steps - 1) * self.obs_dt

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(values: dict[str, Any], where: str = "config") -> LearnedConfig:
        """The config from `to_dict` output; ValueError naming `where` on unknown keys."""
        known = {f.name for f in dataclasses.fields(LearnedConfig)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{where}: unknown config keys {unknown}")
        cfg = LearnedConfig(**values)
        try:
            cfg.validate()
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        return cfg


DEFAULT = LearnedConfig()
GATRAJ = LearnedConfig(obs_steps=8, obs_dt=0.5, pred_steps=12, pred_dt=0.5)
"""The paper's GATraj protocol: 8 observed and 12 predicted steps at 0.5 s (3.5 s of history)."""
