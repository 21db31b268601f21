"""The prediction features of the observed slots: a pure function of arrays, no env.

Feature layout `[K, H, F]`, per observed slot k and feature horizon h: `[presence, x, y]`
(+ `[std_x, std_y]` when `include_std`, so F = 3 or 5); an empty slot is all zeros.
- x, y: the most probable mode's predicted position at `h`, m, relative to the slot origin
  (the ego's *current* position; every row, the ego's too: its row is its own predicted
  displacement) when `Normalisation.relative`, else absolute. Horizons between grid times are
  interpolated linearly (from the current position before the first grid time). A static
  road object (highway-env obstacles) stays where it is, with zero std.
- frame (`Normalisation.frame`): "world" (the above, along the world axes) or "ego": the
  relative x, y rotated into the ego's *current* heading frame (`Slots.heading` h0; x along
  the heading, y to its left: `x' = c x + s y`, `y' = -s x + c y`, c, s = cos h0, sin h0),
  and the std that of the rotated covariance `R Sigma R^T` (`var_x' = c^2 Sxx + 2cs Sxy +
  s^2 Syy`, `var_y' = s^2 Sxx - 2cs Sxy + c^2 Syy`, with Sxy interpolated like Sxx).
- normalised per axis where `Normalisation.normalize`: `v' = -1 + 2 (v - lo) / (hi - lo)`
  (highway-env's `utils.lmap` to [-1, 1]), clipped to [-1, 1] when `clip`.
- std: `sqrt(diag Sigma)` of the predicted position covariance, scaled like x, y without the
  offset (`s' = 2 s / (hi - lo)`), clipped to [0, 1] when x, y are clipped.

`slots_of` turns a source's `ObservedRows` (agent ids) into scene rows; `prediction_features`
builds the array; `feature_bounds` gives the Box bounds the features always meet. Both
`slots_of` and `prediction_features` run one compiled kernel by default
(`glk_env.wrappers.feature_kernels`, equal to the float32 bit where a test can tell); the
numpy code here is the readable reference (`backend="numpy"`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from glk_env.predictors.base import Prediction
from glk_env.scene import Scene
from glk_env.wrappers.feature_kernels import features_kernel, slots_kernel
from glk_env.wrappers.scoring import interpolate_track
from glk_env.wrappers.source import ObservationLayout, ObservedRows

_BACKENDS = ("numba", "numpy")
FRAMES = ("world", "ego")

__all__ = ["DEFAULT_RANGE_M", "Normalisation", "Slots", "feature_bounds", "normalisation_of",
           "prediction_features", "rows_of_ids", "slots_of"]


@dataclass(frozen=True)
class Slots:
    """The observed slots of one step.

    Attributes:
        rows: `[K]` int64, the scene row behind each slot, -1 for empty slots and static objects.
        static: `[K]` bool, the slot holds a static road object.
        static_xy: `[K, 2]` m, the static objects' positions (0 elsewhere).
        origin: `[2]` m, the ego's current position (the origin of relative features).
        heading: rad, the ego's current heading (the x axis of the "ego" frame).
    """

    rows: np.ndarray
    static: np.ndarray
    static_xy: np.ndarray
    origin: np.ndarray
    heading: float = 0.0

    @classmethod
    def empty(cls, count: int) -> Slots:
        """`count` empty slots, origin 0."""
        return cls(np.full(count, -1, dtype=np.int64), np.zeros(count, dtype=bool),
                   np.zeros((count, 2)), np.zeros(2))


@dataclass(frozen=True)
class Normalisation:
    """How the base observation writes positions; the features follow it.

    Attributes:
        relative: positions relative to the slot origin (highway-env's `absolute=False`).
        normalize: `[2]` bool, x / y mapped from their range to [-1, 1].
        clip: clip the normalised x, y to [-1, 1] (std to [0, 1]).
        xy_range: `[2, 2]` m, `[[x_lo, x_hi], [y_lo, y_hi]]`, hi > lo.
        frame: "world" or "ego" (the relative positions in the ego's heading frame; needs
            `relative`; module docstring).
    """

    relative: bool = True
    normalize: np.ndarray = field(default_factory=lambda: np.array([True, True]))
    clip: bool = True
    xy_range: np.ndarray = field(default_factory=lambda: np.array([[-200.0, 200.0],
                                                                    [-200.0, 200.0]]))
    frame: str = "world"

    def __post_init__(self) -> None:
        if self.frame not in FRAMES:
            raise ValueError(f"Normalisation.frame must be one of {FRAMES}, got {self.frame!r}")
        if self.frame == "ego" and not self.relative:
            raise ValueError("Normalisation: frame 'ego' needs relative positions "
                             "(relative=True)")

    def positions(self, xy: np.ndarray) -> np.ndarray:
        """`[..., 2]` m -> normalised: `-1 + (v - lo) / ((hi - lo) / 2)` where normalised."""
        lo, half = self.xy_range[:, 0], 0.5 * (self.xy_range[:, 1] - self.xy_range[:, 0])
        out = np.where(self.normalize, -1.0 + (xy - lo) / half, xy)
        return np.where(self.normalize, np.clip(out, -1.0, 1.0), out) if self.clip else out

    def scales(self, std: np.ndarray) -> np.ndarray:
        """`[..., 2]` m -> normalised std: `s / ((hi - lo) / 2)` where normalised."""
        half = 0.5 * (self.xy_range[:, 1] - self.xy_range[:, 0])
        out = np.where(self.normalize, std / half, std)
        return np.where(self.normalize, np.clip(out, 0.0, 1.0), out) if self.clip else out

    def invert_positions(self, v: np.ndarray) -> np.ndarray:
        """Inverse of `positions` on unclipped values: `lo + (v + 1) (hi - lo) / 2`."""
        lo, half = self.xy_range[:, 0], 0.5 * (self.xy_range[:, 1] - self.xy_range[:, 0])
        return np.where(self.normalize, lo + (v + 1.0) * half, v)


DEFAULT_RANGE_M = 200.0  # m, highway-env's perception distance (5 * its MAX_SPEED)


def normalisation_of(built: ObservationLayout, now: ObservationLayout,
                     user_range: Mapping[str, Sequence[float]] | None = None) -> Normalisation:
    """The features' frame: the flags of the layout the wrapper was `built` on (they fix its
    observation space), the ranges of the layout `now` (highway-env fills its defaults at
    each reset); without ranges of its own, +-`DEFAULT_RANGE_M` or the `user_range` x / y."""
    xy: Any = now.xy_range
    if xy is None:
        d = DEFAULT_RANGE_M
        fr = {"x": [-d, d], "y": [-d, d], **(user_range or {})}
        xy = (fr["x"], fr["y"])
    return Normalisation(relative=built.relative, normalize=np.array(built.normalize),
                         clip=built.clip, xy_range=np.array(xy, dtype=float),
                         frame=built.frame)


def rows_of_ids(scene_ids: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """`[len(ids)]` int64, the row of each id in `scene_ids [N]`, -1 where absent (and for -1)."""
    out = np.full(ids.shape[0], -1, dtype=np.int64)
    n = scene_ids.shape[0]
    if n == 0 or ids.size == 0:
        return out
    order = np.argsort(scene_ids, kind="stable")
    k = np.clip(np.searchsorted(scene_ids[order], ids), 0, n - 1)
    hit = scene_ids[order][k] == ids
    out[hit] = order[k][hit]
    return out


def _check_backend(backend: str, where: str) -> None:
    if backend not in _BACKENDS:
        raise ValueError(f"{where}: backend must be one of {_BACKENDS}, got {backend!r}")


def slots_of(scene: Scene, observed: ObservedRows, count: int, backend: str = "numba") -> Slots:
    """The `count` slots of a source's observed rows: ids -> scene rows (-1 where the id is
    -1 or not in the scene), static objects where `static_xy` is finite and no agent is; the
    origin is `observed.origin`, else the first slot's agent position (0 when it has none).

    `backend`: "numba" (`feature_kernels.slots_kernel`) or "numpy" (the reference)."""
    _check_backend(backend, "slots_of")
    ids = np.asarray(observed.ids, dtype=np.int64).reshape(-1)[:count]
    if backend == "numba":
        given = np.zeros((0, 2)) if observed.static_xy is None else \
            np.asarray(observed.static_xy, dtype=np.float64).reshape(-1, 2)
        rows, static, static_xy = slots_kernel(scene.ids, ids, count, given)
    else:
        rows = np.full(count, -1, dtype=np.int64)
        rows[: ids.size] = rows_of_ids(scene.ids, ids)
        static = np.zeros(count, dtype=bool)
        static_xy = np.zeros((count, 2))
        if observed.static_xy is not None:
            given = np.asarray(observed.static_xy, dtype=np.float64)[:count]
            static[: given.shape[0]] = np.isfinite(given[:, 0]) & (rows[: given.shape[0]] < 0)
            static_xy[static] = given[static[: given.shape[0]]]
    if observed.origin is not None:
        origin = np.asarray(observed.origin, dtype=np.float64)
    elif rows[0] >= 0:
        origin = scene.position[rows[0]]
    else:
        origin = np.zeros(2)
    if observed.heading is not None:
        heading = float(observed.heading)
    else:
        heading = float(scene.heading[rows[0]]) if rows[0] >= 0 else 0.0
    return Slots(rows, static, static_xy, origin, heading)


def prediction_features(
    prediction: Prediction,
    slots: Slots,
    horizons_s: np.ndarray,
    start: np.ndarray,
    normalisation: Normalisation | None = None,
    include_std: bool = True,
    backend: str = "numba",
) -> np.ndarray:
    """`[K, H, F]` float32 features of the slots (see the module docstring).

    Args:
        prediction: N agents on the grid `prediction.times [T]` s: mean `[N, M, T, 4]`,
            cov `[N, M, T, 4, 4]`; the most probable mode is used.
        slots: K slots whose `rows` index the prediction's agents.
        horizons_s: `[H]` s, > 0.
        start: `[N, 2]` m, the agents' positions at issue (offset 0 of the tracks).
        normalisation: None: relative positions in m, unnormalised.
        include_std: F = 5 with the std features, else 3.
        backend: "numba" (one call of `feature_kernels.features_kernel`) or "numpy" (the
            reference, `_features_numpy`).
    """
    _check_backend(backend, "prediction_features")
    norm = normalisation or Normalisation(normalize=np.array([False, False]))
    if backend == "numpy":
        return _features_numpy(prediction, slots, horizons_s, start, norm, include_std)
    n = prediction.num_agents
    modes = prediction.best_mode() if prediction.num_modes > 1 else np.zeros(n, np.int64)
    c, s = _rotation(norm, slots)
    return features_kernel(
        np.asarray(prediction.times, dtype=np.float64), prediction.mean, prediction.cov,
        modes, np.asarray(start, dtype=np.float64), slots.rows, slots.static,
        np.asarray(slots.static_xy, dtype=np.float64), np.asarray(slots.origin, np.float64),
        np.asarray(horizons_s, dtype=np.float64).reshape(-1), bool(norm.relative),
        np.asarray(norm.normalize, dtype=np.bool_), bool(norm.clip),
        np.asarray(norm.xy_range, dtype=np.float64), bool(include_std),
        norm.frame == "ego", c, s)


def _rotation(norm: Normalisation, slots: Slots) -> tuple[float, float]:
    """`(cos h0, sin h0)` of the ego frame's heading (1, 0 in the world frame): computed once,
    here, for both backends, so that they rotate by the very same numbers."""
    if norm.frame != "ego":
        return 1.0, 0.0
    h0 = float(slots.heading)
    return float(np.cos(h0)), float(np.sin(h0))


def _features_numpy(prediction: Prediction, slots: Slots, horizons_s: np.ndarray,
                    start: np.ndarray, norm: Normalisation, include_std: bool) -> np.ndarray:
    """The reference of `prediction_features` (same arguments), in numpy."""
    k_slots, h = slots.rows.shape[0], np.asarray(horizons_s).size
    out = np.zeros((k_slots, h, 5 if include_std else 3), dtype=np.float64)
    veh = slots.rows >= 0
    best = prediction.most_likely() if prediction.num_modes > 1 else prediction
    if np.any(veh):
        r = slots.rows[veh]
        xy = best.mean[r, 0, :, :2]  # [n, T, 2]
        first = start[r]
        out[veh, :, 1:3] = np.stack([interpolate_track(prediction.times, first, xy, t)
                                     for t in horizons_s], axis=1)  # [n, H, 2]
        if include_std:
            out[veh, :, 3:5] = _std_numpy(prediction.times, best.cov[r, 0], horizons_s,
                                          norm, slots)
    if np.any(slots.static):
        out[slots.static, :, 1:3] = slots.static_xy[slots.static][:, None, :]
    present = veh | slots.static
    out[present, :, 0] = 1.0
    if norm.relative:
        out[present, :, 1:3] -= slots.origin
    if norm.frame == "ego":
        c, s = _rotation(norm, slots)
        x, y = out[present, :, 1].copy(), out[present, :, 2].copy()
        out[present, :, 1] = c * x + s * y
        out[present, :, 2] = -s * x + c * y
    out[present, :, 1:3] = norm.positions(out[present, :, 1:3])
    if include_std:
        out[present, :, 3:5] = norm.scales(out[present, :, 3:5])
    return out.astype(np.float32)


def _std_numpy(times: np.ndarray, cov: np.ndarray, horizons_s: np.ndarray,
               norm: Normalisation, slots: Slots) -> np.ndarray:
    """`[n, H, 2]` m, the position std at the horizons of `cov [n, T, 4, 4]` (interpolated
    variances; in the ego frame those of the rotated covariance)."""
    parts = [cov[:, :, 0, 0], cov[:, :, 1, 1]]
    if norm.frame == "ego":
        parts.append(cov[:, :, 0, 1])
    var = np.stack(parts, axis=-1)  # [n, T, 2 or 3]
    zero = np.zeros((var.shape[0], var.shape[2]))
    v = np.stack([interpolate_track(times, zero, var, t) for t in horizons_s], axis=1)
    if norm.frame == "ego":
        c, s = _rotation(norm, slots)
        sxx, syy, sxy = v[..., 0], v[..., 1], v[..., 2]
        v = np.stack([c * c * sxx + 2.0 * c * s * sxy + s * s * syy,
                      s * s * sxx - 2.0 * c * s * sxy + c * c * syy], axis=-1)
    return np.sqrt(np.maximum(v, 0.0))


def feature_bounds(count: int, horizons: int, include_std: bool, normalize: np.ndarray,
                   clip: bool) -> tuple[np.ndarray, np.ndarray]:
    """`(low, high)` `[K, H, F]` float32: presence in [0, 1], x / y in [-1, 1] where normalised
    and clipped (else unbounded), std in [0, 1] or [0, inf)."""
    shape = (count, horizons, 5 if include_std else 3)
    low = np.zeros(shape, dtype=np.float32)
    high = np.ones(shape, dtype=np.float32)
    xy_bound = np.where(np.asarray(normalize, dtype=bool) & clip, 1.0, np.inf).astype(np.float32)
    low[..., 1:3] = -xy_bound
    high[..., 1:3] = xy_bound
    if include_std:
        high[..., 3:5] = xy_bound
    return low, high
