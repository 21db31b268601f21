"""Pending predictions of the online scorer, kept in preallocated arrays so that one step
evaluates all of them with a fixed number of numpy calls.

A `PendingRing` holds the predictions issued by the G models that share one time grid, one
*slot* per issue step (capacities grow on demand, never shrink):

    grid_mean  [K, N, G, M, T + 1, 2]   m, the mean positions; index 0 is the agent's position
                                          at issue (offset 0), 1.. the models' grid
    grid_cov   [K, N, G, M, T + 1, 2, 2] m^2, position covariance; 0 at offset 0
    prob, mode_valid [K, N, G, M]        padded modes are invalid (probability 0)
    ids        [K, N] int64, alive [K, N] bool (observed at every evaluation so far)
    pts_*      [K, ..., P, ...]           what arrived: the predicted mean and covariance
                                          interpolated to each evaluation instant, the true
                                          position there and the offset tau (s)

K slots, N agents, M modes (the most of any model), T grid points, P evaluation points.
Interpolation at offset tau (s) is linear in time between the grid points around it:
x(tau) = (1 - w) x(t_{k-1}) + w x(t_k), w = (tau - t_{k-1}) / (t_k - t_{k-1}).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["EPS_T", "PendingRing"]

EPS_T = 1e-6  # s, tolerance when comparing instants

# array name -> axes ("K", "N", "G", "M", "T", "P" grow-able or fixed; ints are literal)
_AXES: dict[str, tuple[str | int, ...]] = {
    "grid_mean": ("K", "N", "G", "M", "T", 2),
    "grid_cov": ("K", "N", "G", "M", "T", 2, 2),
    "prob": ("K", "N", "G", "M"),
    "mode_valid": ("K", "N", "G", "M"),
    "ids": ("K", "N"),
    "alive": ("K", "N"),
    "pts_mean": ("K", "N", "G", "M", "P", 2),
    "pts_cov": ("K", "N", "G", "M", "P", 2, 2),
    "pts_truth": ("K", "N", "P", 2),
    "pts_tau": ("K", "P"),
}
_DTYPES = {"mode_valid": bool, "ids": np.int64, "alive": bool}


@dataclass(eq=False)
class PendingRing:
    """The slots of the models `names` [G] on the time grid `times` [T] s (see the module
    docstring). `seq[k]` is the issue number of slot k (-1: free)."""

    times: np.ndarray  # [T + 1] s, 0 then the grid
    names: tuple[str, ...]
    dims: dict[str, int] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    seq: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    t_issue: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    points: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        self.dims = {"K": 0, "N": 1, "G": len(self.names), "M": 1, "T": self.times.size,
                     "P": max(self.times.size - 1, 1)}
        self.arrays = {name: self._empty(name, self.dims) for name in _AXES}

    @property
    def horizon(self) -> float:
        """s, the last instant of the time grid."""
        return float(self.times[-1])

    def _empty(self, name: str, dims: dict[str, int]) -> np.ndarray:
        shape = tuple(dims[a] if isinstance(a, str) else a for a in _AXES[name])
        return np.zeros(shape, dtype=_DTYPES.get(name, np.float64))

    def ensure(self, **need: int) -> None:
        """Grow the axes named in `need` (e.g. `N=60`) to at least that size, keeping the
        contents (new entries are 0 / False)."""
        grow = {a: max(n, 2 * self.dims[a]) for a, n in need.items() if n > self.dims[a]}
        if not grow:
            return
        dims = {**self.dims, **grow}
        for name, old in self.arrays.items():
            if not any(a in grow for a in _AXES[name]):
                continue
            new = self._empty(name, dims)
            new[tuple(slice(0, s) for s in old.shape)] = old
            self.arrays[name] = new
        if "K" in grow:
            extra = dims["K"] - self.dims["K"]
            self.seq = np.concatenate([self.seq, np.full(extra, -1, dtype=np.int64)])
            self.t_issue = np.concatenate([self.t_issue, np.zeros(extra)])
            self.rows = np.concatenate([self.rows, np.zeros(extra, dtype=np.int64)])
            self.points = np.concatenate([self.points, np.zeros(extra, dtype=np.int64)])
        self.dims = dims

    def store(self, seq: int, t_issue: float, ids: np.ndarray, start: np.ndarray,
              tracks: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]) -> None:
        """Store one issue in a free slot: agents `ids [N]` at `start [N, 2]` m, per model
        `(mean [N, M_g, T, 2], cov [N, M_g, T, 2, 2], prob [N, M_g], valid [N, M_g])`."""
        free = np.flatnonzero(self.seq < 0)
        if free.size == 0:
            self.ensure(K=self.dims["K"] + 1)
            free = np.flatnonzero(self.seq < 0)
        k, n = int(free[0]), ids.shape[0]
        self.ensure(N=n, M=max(t[2].shape[1] for t in tracks))
        a = self.arrays
        for name in ("grid_mean", "grid_cov", "prob", "mode_valid", "alive"):
            a[name][k] = 0  # padded agents and modes: invalid, probability 0
        a["ids"][k, :n] = ids
        a["alive"][k, :n] = True
        a["grid_mean"][k, :n, :, :, 0] = start[:, None, None, :]
        for g, (mean, cov, prob, valid) in enumerate(tracks):
            m = prob.shape[1]
            a["grid_mean"][k, :n, g, :m, 1:] = mean
            a["grid_cov"][k, :n, g, :m, 1:] = cov
            a["prob"][k, :n, g, :m] = np.where(valid, prob, 0.0)
            a["mode_valid"][k, :n, g, :m] = valid
        self.seq[k], self.t_issue[k], self.rows[k], self.points[k] = seq, t_issue, n, 0

    def interpolate(self, slots: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean `[B, N, G, M, 2]` m and covariance `[B, N, G, M, 2, 2]` m^2 of the slots
        `slots [B]` at the offsets `tau [B]` s (> 0, clipped to the horizon)."""
        t = np.minimum(tau, self.times[-1])
        k = np.searchsorted(self.times, t - EPS_T)  # first grid point >= t (>= 1: t > 0)
        t0, t1 = self.times[k - 1], self.times[k]
        # on a grid point the value there (w = 1), else linear between its neighbours
        w = np.where(np.abs(t1 - t) <= EPS_T, 1.0, (t - t0) / (t1 - t0))
        wm = w[:, None, None, None, None]
        gm, gc = self.arrays["grid_mean"], self.arrays["grid_cov"]
        mean = (1.0 - wm) * gm[slots, :, :, :, k - 1] + wm * gm[slots, :, :, :, k]
        wc = wm[..., None]
        cov = (1.0 - wc) * gc[slots, :, :, :, k - 1] + wc * gc[slots, :, :, :, k]
        return mean, cov

    def record(self, slots: np.ndarray, tau: np.ndarray, mean: np.ndarray, cov: np.ndarray,
               truth: np.ndarray, found: np.ndarray) -> None:
        """Append one evaluation point to each of `slots [B]`: offset `tau [B]` s, the
        interpolated `mean`, `cov` (as `interpolate` gives them), the true positions
        `truth [B, N, 2]` m and `found [B, N]` (agent observed now)."""
        self.ensure(P=int(self.points[slots].max()) + 1)
        a, p = self.arrays, self.points[slots]
        a["pts_mean"][slots, :, :, :, p] = mean
        a["pts_cov"][slots, :, :, :, p] = cov
        a["pts_truth"][slots, :, p] = truth
        a["pts_tau"][slots, p] = tau
        a["alive"][slots] &= found
        self.points[slots] = p + 1

    def free(self, slot: int) -> None:
        self.seq[slot] = -1
