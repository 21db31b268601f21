"""Predictor parameter files (`glk-params/1`): what `glk-fit` writes and `glk-bench --params` reads.

Format (JSON object; unknown top-level keys are refused, so a typo cannot pass unnoticed):

    {
      "format": "glk-params/1",                  required, exactly this string
      "predict_dt": 0.1,                          optional, s: the step the per-step variances
                                                  were fitted at (GLK's variances and gain are
                                                  per prediction step, so they mean something
                                                  else at another step)
      "models": {                                 required: registry name -> keyword arguments
        "glk-cv": {"sigma_cv2": 0.05, "sigma_ls2": 0.6,
                   "sigma_fallback2": 0.04},      optional: the CV fallback's own variance
                                                  (absent: the blend's sigma_cv2, as in
                                                  files written before the option)
        "cv": {"sigma_cv2": [0.1, 0.1, 0.3, 0.3]}  a number, or a list (per-component [4])
      },
      "fit": {...}                                optional provenance (recording, protocol,
                                                  NLL before/after, gain); not read
    }

Every model entry is checked on load by constructing the model (`predictors.make`) with it, so a
wrong name, an unknown keyword or an out-of-range value is a ValueError naming the file and the
key (`models.glk-cv.sigma_ls2`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from glk_env.predictors.base import Predictor, available, make

__all__ = [
    "PARAMS_FORMAT",
    "ParamFile",
    "load_params",
    "make_with_params",
    "parse_params",
    "write_params",
]

PARAMS_FORMAT = "glk-params/1"
_KEYS = {"format", "predict_dt", "models", "fit"}


@dataclass(frozen=True)
class ParamFile:
    """A loaded parameter file.

    Attributes:
        models: registry name -> keyword arguments (lists already numpy arrays).
        predict_dt: s, the step the variances are per (None: not stated).
        fit: the provenance block, as written.
        path: where it was read from (None when built in memory).
    """

    models: dict[str, dict[str, Any]]
    predict_dt: float | None = None
    fit: dict[str, Any] = field(default_factory=dict)
    path: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The JSON document (arrays as lists)."""
        doc: dict[str, Any] = {"format": PARAMS_FORMAT}
        if self.predict_dt is not None:
            doc["predict_dt"] = self.predict_dt
        doc["models"] = {
            name: {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in kw.items()}
            for name, kw in self.models.items()
        }
        if self.fit:
            doc["fit"] = self.fit
        return doc


def _value(where: str, value: Any) -> Any:
    """A JSON parameter value as the model takes it; ValueError naming `where`."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value  # flags and names: the model's own check names a wrong one
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            raise ValueError(f"{where} must be finite, got {value!r}")
        return value
    if isinstance(value, list) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
    ):
        return np.asarray(value, dtype=np.float64)
    raise ValueError(f"{where} must be a number, a list of numbers, a bool or a string, "
                     f"got {value!r}")


def _models(where: str, block: Any) -> dict[str, dict[str, Any]]:
    if not isinstance(block, dict) or not block:
        raise ValueError(f"{where}: key 'models' must be a non-empty object of "
                         f"model name -> parameters, got {block!r}")
    known = available()
    out: dict[str, dict[str, Any]] = {}
    for name, kw in block.items():
        key = f"{where}: models.{name}"
        if name not in known:
            raise ValueError(f"{key}: not a registered predictor; available: {', '.join(known)}")
        if not isinstance(kw, dict):
            raise ValueError(f"{key} must be an object of parameter -> value, got {kw!r}")
        params = {p: _value(f"{key}.{p}", v) for p, v in kw.items()}
        try:
            make(name, **params)
        except (TypeError, ValueError) as exc:
            bad = next((p for p in params if p in str(exc)), None)
            at = f"{key}.{bad}" if bad else key
            raise ValueError(f"{at}: {exc}") from None
        out[name] = params
    return out


def parse_params(doc: Any, where: str = "<params>") -> ParamFile:
    """Validate a parameter document (see the module docstring); ValueError naming the key."""
    if not isinstance(doc, dict):
        raise ValueError(f"{where}: a parameter file is a JSON object, got {type(doc).__name__}")
    extra = sorted(set(doc) - _KEYS)
    if extra:
        raise ValueError(f"{where}: unknown key(s) {extra}; allowed: {sorted(_KEYS)}")
    if doc.get("format") != PARAMS_FORMAT:
        raise ValueError(f"{where}: key 'format' must be {PARAMS_FORMAT!r}, "
                         f"got {doc.get('format')!r}")
    dt = doc.get("predict_dt")
    if dt is not None and not (
        isinstance(dt, (int, float)) and not isinstance(dt, bool) and math.isfinite(dt) and dt > 0
    ):
        raise ValueError(f"{where}: key 'predict_dt' must be a number > 0 (s), got {dt!r}")
    fit = doc.get("fit", {})
    if not isinstance(fit, dict):
        raise ValueError(f"{where}: key 'fit' must be an object, got {fit!r}")
    return ParamFile(models=_models(where, doc.get("models")),
                     predict_dt=None if dt is None else float(dt), fit=fit, path=where)


def load_params(path: str | Path) -> ParamFile:
    """Read and validate a `glk-params/1` file; ValueError naming the file and the key."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    return parse_params(doc, str(path))


def write_params(path: str | Path, params: ParamFile) -> Path:
    """Write `params` as JSON (validated first, so what is written loads back)."""
    doc = params.to_json()
    parse_params(json.loads(json.dumps(doc)), str(path))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return path


def make_with_params(name: str, params: ParamFile | None) -> Predictor:
    """`make(name, **params.models[name])`, or the defaults when the file has no entry."""
    kw = {} if params is None else params.models.get(name, {})
    return make(name, **kw)
