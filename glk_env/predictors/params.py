"""Checks of the predictors' scalar parameters at construction, each naming the parameter.

Python coerces too much to be trusted here: `int(2.7)` is 2, `bool("no")` is True and
`float("x")` fails without saying which parameter it was.
"""

from __future__ import annotations

import numbers

import numpy as np

__all__ = ["BACKENDS", "check_choice", "check_flag", "check_integer", "check_number"]

BACKENDS = ("numba", "numpy")  # compiled rollouts (default) or the numpy references (debugging)


def check_number(
    name: str, value: object, lo: float = 0.0, hi: float = np.inf, *, closed_lo: bool = False
) -> float:
    """`value` as a float in `(lo, hi]` (`[lo, hi]` when `closed_lo`); ValueError naming it."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    v = float(value) if ok else np.nan  # type: ignore[arg-type]
    inside = (lo <= v if closed_lo else lo < v) and v <= hi
    if not (ok and np.isfinite(v) and inside):
        bounds = f"{'[' if closed_lo else '('}{lo}, {hi}]"
        raise ValueError(f"{name} must be a number in {bounds}, got {value!r}")
    return v


def check_integer(name: str, value: object, lo: int = 0) -> int:
    """`value` as an int >= `lo` (integral floats such as 3.0 pass); ValueError naming it."""
    integral = isinstance(value, numbers.Integral) or (
        isinstance(value, numbers.Real) and float(value).is_integer()  # type: ignore[arg-type]
    )
    if isinstance(value, bool) or not integral or int(value) < lo:  # type: ignore[call-overload]
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
    return int(value)  # type: ignore[call-overload]


def check_flag(name: str, value: object) -> bool:
    """`value` as a bool (True/False, numpy bools); ValueError naming it for anything else."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def check_choice(name: str, value: object, choices: tuple[str, ...]) -> str:
    """`value` if it is one of the strings `choices`; ValueError naming it otherwise."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")
    return value
