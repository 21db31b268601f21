"""Training of the learned predictor (what `glk-train` runs), seeded and deterministic on CPU.

`fit(train, val, cfg, settings)` minimises the mixture NLL (`model.mixture_nll`) with Adam
over shuffled mini-batches and keeps the weights of the epoch with the lowest validation NLL
(the last epoch when there is no validation sample). Determinism on CPU: `torch.manual_seed`
before the weights are drawn, `torch.use_deterministic_algorithms(True)`, a fixed number of
threads, and the batch order and history truncation drawn from `numpy.random.default_rng(seed)`;
the process-wide torch flags are restored afterwards.

History truncation (`truncate_p`): each training sample, with that probability, keeps only its
last c observed points, c ~ U{1..H}, as an agent that has just appeared would; scenes with less
history than the model reads (glk-bench's default 1 s) then stay inside the training
distribution.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from glk_env.predictors.learned.config import LearnedConfig
from glk_env.predictors.learned.dataset import Samples
from glk_env.predictors.learned.features import POS_SCALE

__all__ = ["EpochLog", "TrainSettings", "deterministic_torch", "fit", "truncate_histories"]


@dataclass(frozen=True)
class TrainSettings:
    """Optimisation settings (all recorded in the checkpoint).

    Attributes:
        seed: seeds the weights, the batch order and the truncation (0).
        epochs: passes over the training samples (60).
        batch_size: samples per step (128).
        lr: Adam learning rate (3e-3).
        grad_clip: max gradient norm (5).
        truncate_p: probability of a truncated history per sample (0.25).
        threads: torch CPU threads during training (1; part of what makes runs repeatable).
        device: torch device for training ("cpu").
    """

    seed: int = 0
    epochs: int = 60
    batch_size: int = 128
    lr: float = 3e-3
    grad_clip: float = 5.0
    truncate_p: float = 0.25
    threads: int = 1
    device: str = "cpu"

    def validate(self) -> None:
        """Raise ValueError naming the field when a value is out of range."""
        for name in ("epochs", "batch_size", "threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"TrainSettings.{name} must be an integer >= 1, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"TrainSettings.seed must be an integer >= 0, got {self.seed!r}")
        for name in ("lr", "grad_clip"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"TrainSettings.{name} must be a finite number > 0, got {v!r}")
        if not (0.0 <= self.truncate_p <= 1.0):
            raise ValueError(f"TrainSettings.truncate_p must be in [0, 1], got "
                             f"{self.truncate_p!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class EpochLog:
    """One epoch: mean training NLL, validation NLL (nats per sample) and validation ADE of
    the most probable mode (m); NaN without validation samples."""

    epoch: int
    train_nll: float
    val_nll: float
    val_ade: float


@contextmanager
def deterministic_torch(threads: int) -> Iterator[None]:
    """Deterministic algorithms and `threads` CPU threads inside the block, restored after."""
    import torch

    old_threads = torch.get_num_threads()
    old_det = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(old_det)
        torch.set_num_threads(old_threads)


def truncate_histories(features: np.ndarray, p: float, rng: np.random.Generator) -> np.ndarray:
    """A copy of `features [B, H, F]` where, with probability p, a sample keeps only its last
    c ~ U{1..H} points (the others zeroed, i.e. unobserved)."""
    b, h = features.shape[:2]
    cut = rng.random(b) < p
    keep = rng.integers(1, h + 1, size=b)
    first = np.where(cut, h - keep, 0)  # first kept step
    mask = np.arange(h)[None, :] >= first[:, None]
    return features * mask[..., None].astype(features.dtype)


def _evaluate(model: Any, samples: Samples, batch: int, device: str) -> tuple[float, float]:
    """(mean NLL, ADE m of the most probable mode) of `samples`; NaN when empty."""
    import torch

    from glk_env.predictors.learned.model import mixture_nll

    if samples.size == 0:
        return math.nan, math.nan
    nll_sum, ade_sum = 0.0, 0.0
    model.eval()
    with torch.no_grad():
        for s in range(0, samples.size, batch):
            x = torch.from_numpy(samples.features[s:s + batch]).to(device)
            y = torch.from_numpy(samples.target[s:s + batch]).to(device)
            logits, mu, sigma = model(x)
            nll_sum += float(mixture_nll(logits, mu, sigma, y).sum())
            best = torch.argmax(logits, dim=1)
            pick = mu[torch.arange(mu.shape[0]), best]  # [B, P, 2]
            ade_sum += float(torch.linalg.vector_norm(pick - y, dim=-1).mean(dim=1).sum())
    model.train()
    return nll_sum / samples.size, ade_sum * POS_SCALE / samples.size


def fit(
    train: Samples,
    val: Samples,
    cfg: LearnedConfig,
    settings: TrainSettings,
    *,
    progress: bool = True,
    tensorboard_dir: str | Path | None = None,
) -> tuple[dict[str, Any], list[EpochLog], int]:
    """Train a `TrackEncoderModel`; returns (state_dict of the best epoch, logs, best epoch).

    Raises ValueError when there is no training sample.
    """
    import torch

    from glk_env.predictors.learned.model import TrackEncoderModel, mixture_nll

    cfg.validate()
    settings.validate()
    if train.size == 0:
        raise ValueError("no training sample: the recordings hold no agent with a complete "
                         f"{cfg.horizon_s:g} s future in the training part")
    writer = None
    if tensorboard_dir is not None:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(tensorboard_dir))
    logs: list[EpochLog] = []
    with deterministic_torch(settings.threads):
        torch.manual_seed(settings.seed)
        rng = np.random.default_rng(settings.seed)
        model = TrackEncoderModel(cfg).to(settings.device)
        opt = torch.optim.Adam(model.parameters(), lr=settings.lr)
        best: tuple[float, int, dict[str, Any]] = (math.inf, -1, {})
        bar = tqdm(range(settings.epochs), desc="glk-train", unit="epoch", disable=not progress)
        for epoch in bar:
            order = rng.permutation(train.size)
            total = 0.0
            for s in range(0, train.size, settings.batch_size):
                idx = order[s:s + settings.batch_size]
                x = truncate_histories(train.features[idx], settings.truncate_p, rng)
                xb = torch.from_numpy(x).to(settings.device)
                yb = torch.from_numpy(train.target[idx]).to(settings.device)
                logits, mu, sigma = model(xb)
                loss = mixture_nll(logits, mu, sigma, yb).mean()
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), settings.grad_clip)
                opt.step()
                total += float(loss.detach()) * idx.size
            val_nll, val_ade = _evaluate(model, val, 4096, settings.device)
            log = EpochLog(epoch, total / train.size, val_nll, val_ade)
            logs.append(log)
            bar.set_postfix(train_nll=f"{log.train_nll:.2f}", val_ade=f"{val_ade:.2f}")
            if writer is not None:
                for key in ("train_nll", "val_nll", "val_ade"):
                    writer.add_scalar(key.replace("_", "/", 1), getattr(log, key), epoch)
            score = val_nll if math.isfinite(val_nll) else -epoch  # no validation: the last
            if score < best[0]:
                best = (score, epoch, {k: v.detach().clone() for k, v in
                                       model.state_dict().items()})
        bar.close()
    if writer is not None:
        writer.close()
    return best[2], logs, best[1]
