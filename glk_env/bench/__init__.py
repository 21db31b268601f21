"""`glk-bench`: the paper's evaluation protocol over recordings, and its reports."""

from glk_env.bench.protocol import (
    DEFAULT_AGENT_TYPES,
    PAPER_MODELS,
    BenchResult,
    ModelErrors,
    Protocol,
    drop_first_seconds,
    evaluate_path,
    evaluate_recording,
    is_stateful,
    resolve_models,
)

__all__ = [
    "DEFAULT_AGENT_TYPES",
    "PAPER_MODELS",
    "BenchResult",
    "ModelErrors",
    "Protocol",
    "drop_first_seconds",
    "evaluate_path",
    "evaluate_recording",
    "is_stateful",
    "resolve_models",
]
