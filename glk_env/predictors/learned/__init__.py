"""A learned trajectory predictor trained inside the package (the paper's deep-learning row).

`glk_env.make("learned", checkpoint=None, device="cpu")` builds it from a checkpoint
written by `glk-train` (default: the shipped one, trained on glk-synth recordings; the command
is in docs/learned.md). Importing this package does not import torch: the network
(`model.py`) and the trainer (`train.py`) are imported when a predictor is built or trained.
"""

from glk_env.predictors.learned.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
from glk_env.predictors.learned.config import DEFAULT, GATRAJ, LearnedConfig
from glk_env.predictors.learned.predictor import LearnedPredictor

__all__ = ["DEFAULT", "DEFAULT_CHECKPOINT", "GATRAJ", "LearnedConfig", "LearnedPredictor",
           "load_checkpoint"]
