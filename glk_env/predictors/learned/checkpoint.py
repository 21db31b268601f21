"""Checkpoint files of the learned predictor: one `torch.save` dict, read back without pickle.

Layout (`FORMAT`, `VERSION`):

    {"format": "glk-learned", "version": 1, "config": LearnedConfig.to_dict(),
     "state_dict": {name: tensor}, "record": {JSON-ready: data, horizon, settings}}

`load_checkpoint` uses `torch.load(weights_only=True)` (no arbitrary code runs) and raises
ValueError naming the file for anything else: another format or version, missing keys, a
state dict that does not fit the config. The shipped default is `DEFAULT_CHECKPOINT`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from glk_env.predictors.learned.config import LearnedConfig

__all__ = ["DEFAULT_CHECKPOINT", "FORMAT", "VERSION", "Checkpoint", "load_checkpoint",
           "record_path", "save_checkpoint"]

FORMAT = "glk-learned"
VERSION = 1
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "default.pt"
"""The shipped checkpoint (trained on glk-synth recordings; see docs/learned.md)."""


@dataclass(frozen=True)
class Checkpoint:
    """What a checkpoint file holds: the config, the weights (`{name: torch.Tensor}`), the
    JSON-ready training record, and the path it was read from."""

    config: LearnedConfig
    state_dict: dict[str, Any]
    record: dict[str, Any]
    path: Path


def record_path(path: str | Path) -> Path:
    """The JSON record written beside a checkpoint: `x.pt` -> `x.json`."""
    return Path(path).with_suffix(".json")


def save_checkpoint(
    path: str | Path,
    config: LearnedConfig,
    state_dict: dict[str, Any],
    record: dict[str, Any],
    json_extra: dict[str, Any] | None = None,
) -> Path:
    """Write the checkpoint (tensors copied to CPU) and its JSON record beside it.

    `json_extra` (e.g. wall times) goes into the JSON record only, so that the checkpoint's
    bytes depend on the data, the settings and the seed alone.
    """
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "config": config.to_dict(),
        "state_dict": {k: v.detach().cpu().contiguous() for k, v in state_dict.items()},
        "record": record,
    }
    torch.save(doc, path)
    doc_json = {**record, **(json_extra or {})}
    record_path(path).write_text(json.dumps(doc_json, indent=2, allow_nan=False) + "\n")
    return path


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read a checkpoint; ValueError naming the file on a missing file or a wrong format."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: learned-predictor checkpoint not found")
    try:
        doc = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types (pickle, zip, runtime) for a bad file
        raise ValueError(f"{path}: not a readable torch checkpoint ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0] if str(exc) else ''})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"{path}: not a {FORMAT!r} checkpoint (format {got!r})")
    if doc.get("version") != VERSION:
        raise ValueError(f"{path}: checkpoint version {doc.get('version')!r} is not supported "
                         f"(this glk-env reads version {VERSION}); retrain with glk-train")
    missing = [k for k in ("config", "state_dict", "record") if k not in doc]
    if missing:
        raise ValueError(f"{path}: checkpoint lacks {missing}")
    if not isinstance(doc["config"], dict) or not isinstance(doc["state_dict"], dict):
        raise ValueError(f"{path}: checkpoint config and state_dict must be dicts")
    config = LearnedConfig.from_dict(doc["config"], where=str(path))
    return Checkpoint(config=config, state_dict=doc["state_dict"],
                      record=dict(doc["record"]), path=path)
