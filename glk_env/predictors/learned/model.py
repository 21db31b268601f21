"""The torch network: an LSTM over each agent's observed track and a K-mode Gaussian head.

Imported only when a learned predictor is built or trained (it imports torch).

    h = LSTM(features [N, H, F])[last]                       (encoder, width `hidden`)
    o = W2 relu(W1 h + b1) + b2                               (head)
    o -> logits [N, K], mu [N, K, P, 2], s [N, K, P, 2]
    pi = softmax(logits),  sigma = min_std + softplus(s)      (agent frame, units of POS_SCALE)

The mixture NLL of the true future y `[N, P, 2]` (agent frame) is the training loss:

    -log sum_k pi_k prod_{t, a} N(y_ta | mu_kta, sigma_kta^2)
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from glk_env.predictors.learned.config import LearnedConfig
from glk_env.predictors.learned.features import NUM_FEATURES, POS_SCALE

__all__ = ["TrackEncoderModel", "mixture_nll"]


class TrackEncoderModel(nn.Module):
    """`forward(features [N, H, F]) -> (logits [N, K], mu [N, K, P, 2], sigma [N, K, P, 2])`.

    mu and sigma are in the agent frame in units of POS_SCALE m.
    """

    def __init__(self, cfg: LearnedConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = nn.LSTM(NUM_FEATURES, cfg.hidden, batch_first=True)
        k, p = cfg.modes, cfg.pred_steps
        self.head = nn.Sequential(
            nn.Linear(cfg.hidden, cfg.head_hidden), nn.ReLU(),
            nn.Linear(cfg.head_hidden, k + 4 * k * p),
        )

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        n = features.shape[0]
        k, p = self.cfg.modes, self.cfg.pred_steps
        _, (h, _) = self.encoder(features)
        out = self.head(h[-1])
        logits = out[:, :k]
        rest = out[:, k:].reshape(n, k, p, 4)
        mu = rest[..., :2]
        sigma = self.cfg.min_std_m / POS_SCALE + F.softplus(rest[..., 2:])
        return logits, mu, sigma


def mixture_nll(
    logits: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor, target: torch.Tensor
) -> torch.Tensor:
    """`[N]` nats, the NLL of `target [N, P, 2]` under the K-mode diagonal Gaussian mixture."""
    z = (target[:, None] - mu) / sigma
    log_n = -0.5 * z * z - torch.log(sigma) - 0.5 * math.log(2.0 * math.pi)
    log_mode = torch.log_softmax(logits, dim=1) + log_n.sum(dim=(2, 3))
    return -torch.logsumexp(log_mode, dim=1)
