"""The Intelligent Driver Model (IDM) of the paper's Section "Intelligent Driver Model".

    a  = a_max [1 - (v / v0)^4 - (s* / s)^2]                                  (eq. IDM_a)
    s* = s0 + s1 sqrt(v / v0) + v T + v (v - v_lead) / (2 sqrt(a_max b))     (eq. IDM_s)

with `s` the bumper-to-bumper gap to the leader (m), `v`, `v_lead` speeds (m/s) and the driver
parameters `(v0, s0, s1, T, a_max, b)` (`IDMParams`). Everything broadcasts, so one call serves
one vehicle, N vehicles `[N]` or N vehicles x P particles `[N, P]`.

Degenerate legal input stays finite, by these documented conventions:

- speeds below 0 count as 0 (a recorded speed is a magnitude; noise can make it negative);
- the gap is floored at `MIN_GAP` (0.1 m): touching or overlapping boxes brake hard, not NaN;
- the acceleration is floored at `-max_decel` (`MAX_DECEL` = 9 m/s^2, about 0.9 g, what tyres
  can do), because `(s*/s)^2` is unbounded as the gap closes;
- `v0` is floored at `V0_FLOOR` (0.1 m/s) and `a_max b` at `1e-6`, so divisions never blow up.

Desired gap: the paper prints `s*` without a floor, and that is the default. Behind a leader
pulling away fast, `v (v - v_lead) / (2 sqrt(a_max b))` makes `s*` negative and its square
then brakes the follower as if the leader were close. `clip_desired_gap=True` uses
`max(0, s*)` instead (Treiber's later IDM form); `docs/models.md` measures both.

Free road: the paper keeps the speed constant when nobody is ahead (a stopped car with no
leader usually stays stopped), so `idm_acceleration(..., has_leader=mask)` returns 0 where
`mask` is False instead of the free-road term `a_max [1 - (v/v0)^4]`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "MAX_DECEL",
    "MIN_GAP",
    "PARAM_NAMES",
    "V0_FLOOR",
    "IDMParams",
    "desired_gap",
    "equilibrium_gap",
    "idm_acceleration",
    "idm_speed_step",
]

MIN_GAP = 0.1  # m, floor of the bumper-to-bumper gap
MAX_DECEL = 9.0  # m/s^2, floor of the acceleration is -MAX_DECEL
V0_FLOOR = 0.1  # m/s, floor of the desired speed
PARAM_NAMES = ("v0", "s0", "s1", "T", "a_max", "b")


@dataclass(frozen=True)
class IDMParams:
    """IDM driver parameters; each a float or an array (all broadcastable together).

    Attributes:
        v0: desired speed, m/s.
        s0: minimal (jam) gap, m.
        s1: the paper's "quantitative agreement" gap term, m (multiplies sqrt(v / v0)).
        T: desired time headway, s.
        a_max: maximum comfortable acceleration, m/s^2.
        b: comfortable deceleration, m/s^2 (positive).
    """

    v0: float | np.ndarray = 15.0
    s0: float | np.ndarray = 2.0
    s1: float | np.ndarray = 0.0
    T: float | np.ndarray = 1.5
    a_max: float | np.ndarray = 1.5
    b: float | np.ndarray = 2.0

    def validate(self) -> None:
        """Raise ValueError naming the parameter when one is not finite or out of range."""
        for name in PARAM_NAMES:
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if not np.all(np.isfinite(value)):
                raise ValueError(f"IDMParams.{name} must be finite, got {value!r}")
            positive = name in ("v0", "a_max", "b")
            if positive and np.any(value <= 0):
                raise ValueError(f"IDMParams.{name} must be > 0, got {value!r}")
            if not positive and np.any(value < 0):
                raise ValueError(f"IDMParams.{name} must be >= 0, got {value!r}")

    def as_array(self) -> np.ndarray:
        """`[..., 6]` the parameters stacked in `PARAM_NAMES` order."""
        return np.stack(
            np.broadcast_arrays(*(np.asarray(getattr(self, n), np.float64) for n in PARAM_NAMES)),
            axis=-1,
        )

    @staticmethod
    def from_array(theta: np.ndarray) -> IDMParams:
        """Parameters from `[..., 6]` in `PARAM_NAMES` order (fields become `[...]` views)."""
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape[-1:] != (6,):
            raise ValueError(f"theta must have shape [..., 6], got {theta.shape}")
        return IDMParams(*(theta[..., k] for k in range(6)))


def desired_gap(
    v: np.ndarray | float,
    v_lead: np.ndarray | float,
    params: IDMParams,
    *,
    clip: bool = False,
) -> np.ndarray:
    """`s*` (m), the desired gap of eq. IDM_s, broadcast over `v`, `v_lead` and `params`.

    `clip=True` returns `max(0, s*)` (see the module docstring); the default is the paper's.
    """
    v = np.maximum(np.asarray(v, dtype=np.float64), 0.0)
    v_lead = np.maximum(np.asarray(v_lead, dtype=np.float64), 0.0)
    v0 = np.maximum(params.v0, V0_FLOOR)
    # s* = s0 + s1 sqrt(v/v0) + v T + v (v - v_lead) / (2 sqrt(a_max b))
    s_star = (
        params.s0
        + params.s1 * np.sqrt(v / v0)
        + v * (params.T + (v - v_lead) / (2.0 * np.sqrt(np.maximum(params.a_max * params.b, 1e-6))))
    )
    return np.maximum(s_star, 0.0) if clip else s_star


def idm_acceleration(
    v: np.ndarray | float,
    gap: np.ndarray | float,
    v_lead: np.ndarray | float,
    params: IDMParams,
    has_leader: np.ndarray | bool | None = None,
    *,
    min_gap: float = MIN_GAP,
    max_decel: float = MAX_DECEL,
    clip_desired_gap: bool = False,
) -> np.ndarray:
    """IDM acceleration (m/s^2), eq. IDM_a, broadcast over all arguments.

    Args:
        v: follower speed, m/s (negative counts as 0).
        gap: bumper-to-bumper gap to the leader, m (floored at `min_gap`).
        v_lead: leader speed, m/s (negative counts as 0).
        params: driver parameters (floats or arrays broadcastable with `v`).
        has_leader: bool mask; where False the result is 0 (the paper's constant speed on a
            free road). None means every vehicle has a leader.
        min_gap: gap floor, m (> 0).
        max_decel: the acceleration is floored at `-max_decel`, m/s^2 (> 0).
        clip_desired_gap: use `max(0, s*)` (default False: `s*` as the paper prints it).

    Returns:
        The broadcast shape of the inputs, finite everywhere.
    """
    if not (min_gap > 0):
        raise ValueError(f"min_gap must be > 0, got {min_gap!r}")
    if not (max_decel > 0):
        raise ValueError(f"max_decel must be > 0, got {max_decel!r}")
    v = np.maximum(np.asarray(v, dtype=np.float64), 0.0)
    s = np.maximum(np.asarray(gap, dtype=np.float64), min_gap)
    v0 = np.maximum(params.v0, V0_FLOOR)
    s_star = desired_gap(v, v_lead, params, clip=clip_desired_gap)
    ratio = v / v0
    ratio2 = ratio * ratio
    # a = a_max [1 - (v/v0)^4 - (s*/s)^2]
    a = params.a_max * (1.0 - ratio2 * ratio2 - (s_star / s) ** 2)
    a = np.maximum(a, -max_decel)
    if has_leader is not None:
        a = np.where(has_leader, a, 0.0)
    return np.asarray(a)


def idm_speed_step(v: np.ndarray | float, a: np.ndarray | float, dt: float) -> np.ndarray:
    """`v_{t+1} = max(v_t + a dt, 0)` (m/s): the paper's speed update; cars do not reverse."""
    return np.maximum(np.asarray(v, dtype=np.float64) + np.asarray(a) * dt, 0.0)


def equilibrium_gap(v: np.ndarray | float, params: IDMParams) -> np.ndarray:
    """Gap (m) at which `a = 0` when following a leader at the same speed `v` (m/s).

    From eq. IDM_a with `v = v_lead`: `s_e = s* / sqrt(1 - (v/v0)^4)` with
    `s* = s0 + s1 sqrt(v/v0) + v T`; infinite for `v >= v0` (no gap makes a car at its
    desired speed hold it behind an equally fast leader).
    """
    v = np.maximum(np.asarray(v, dtype=np.float64), 0.0)
    v0 = np.maximum(params.v0, V0_FLOOR)
    free = 1.0 - (v / v0) ** 4
    s_star = desired_gap(v, v, params)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(free > 0, s_star / np.sqrt(np.maximum(free, 1e-300)), np.inf)
