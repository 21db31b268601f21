"""Pending predictions of the online scorer: what a step records goes into preallocated
arrays, so that one step serves all pending predictions with a fixed number of numpy calls.

A `PendingRing` holds the predictions issued by the G models that share one time grid
`times [T]` s, one *slot* per issue step (capacities grow on demand, never shrink):

    ids        [K, N] int64   the agents predicted (the scene's valid ones at issue)
    alive      [K, N] bool    observed (present and valid) at every evaluation so far
    pts_truth  [K, P, N, 2] m what arrived: the true positions at each evaluation instant
    pts_tau    [K, P] s       and its offset tau after issue

K slots, N agents, P evaluation points. A slot also keeps its models' `Prediction` arrays
(references, not copies: predictions are never mutated). A step only looks up and records
the truth; the prediction is interpolated to its evaluation instants once, when the slot is
scored (`tracks_at`), linearly in time between the grid points around each offset, with the
agent's position at issue (and a zero covariance) as the value at offset 0:

    x(tau) = (1 - w) x(t_{k-1}) + w x(t_k),   w = (tau - t_{k-1}) / (t_k - t_{k-1})
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["EPS_T", "PendingRing", "Track"]

EPS_T = 1e-6  # s, tolerance when comparing instants

# (mean [N0, M, T0, 4], cov [N0, M, T0, 4, 4], prob [N0, M], valid [N0, M]) of one model
Track = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@dataclass(eq=False)
class _Slot:
    """What one issue keeps besides the ring's arrays."""

    tracks: list[Track]  # [G], rows `sel` of each are the slot's agents
    sel: np.ndarray | slice
    start: np.ndarray  # [N, 2] m, the agents' positions at issue


@dataclass(eq=False)
class PendingRing:
    """The slots of the models `names` [G] on the time grid `times` [T] s (see the module
    docstring). `seq[k]` is the issue number of slot k (-1: free)."""

    times: np.ndarray  # [T] s, > 0
    names: tuple[str, ...]
    ids: np.ndarray = field(default_factory=lambda: np.zeros((0, 1), dtype=np.int64))
    alive: np.ndarray = field(default_factory=lambda: np.zeros((0, 1), dtype=bool))
    pts_truth: np.ndarray = field(default_factory=lambda: np.zeros((0, 1, 1, 2)))
    pts_tau: np.ndarray = field(default_factory=lambda: np.zeros((0, 1)))
    seq: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    t_issue: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    points: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    slots: list[_Slot | None] = field(default_factory=list)

    @property
    def horizon(self) -> float:
        """s, the last instant of the time grid."""
        return float(self.times[-1])

    def _grow(self, k: int, n: int, p: int) -> None:
        """Capacity for at least k slots, n agents and p points (doubling), contents kept."""
        k0, n0 = self.ids.shape
        p0 = self.pts_tau.shape[1]
        if k <= k0 and n <= n0 and p <= p0:
            return
        k1 = k0 if k <= k0 else max(k, 2 * k0)
        n1 = n0 if n <= n0 else max(n, 2 * n0)
        p1 = p0 if p <= p0 else max(p, 2 * p0, self.times.size)

        def grown(old: np.ndarray, shape: tuple[int, ...], fill: float | int = 0) -> np.ndarray:
            new = np.full(shape, fill, dtype=old.dtype)
            new[tuple(slice(0, s) for s in old.shape)] = old
            return new

        self.ids = grown(self.ids, (k1, n1))
        self.alive = grown(self.alive, (k1, n1))
        self.pts_truth = grown(self.pts_truth, (k1, p1, n1, 2))
        self.pts_tau = grown(self.pts_tau, (k1, p1))
        self.seq = grown(self.seq, (k1,), -1)
        self.t_issue = grown(self.t_issue, (k1,))
        self.rows = grown(self.rows, (k1,))
        self.points = grown(self.points, (k1,))
        self.slots += [None] * (k1 - k0)

    def room_for_a_point(self) -> None:
        """Capacity for one more evaluation point in every live slot (`advance_ring`)."""
        live = self.points[self.seq >= 0]
        if live.size:
            self._grow(0, 0, int(live.max()) + 1)

    def store(self, seq: int, t_issue: float, ids: np.ndarray, start: np.ndarray,
              tracks: list[Track], sel: np.ndarray | slice) -> None:
        """Store one issue in a free slot: agents `ids [N]` at `start [N, 2]` m, the rows
        `sel` of each model's prediction `tracks` [G]."""
        free = np.flatnonzero(self.seq < 0)
        k = int(free[0]) if free.size else self.seq.size
        n = ids.shape[0]
        self._grow(k + 1, n, 1)
        self.ids[k, :n] = ids
        self.alive[k] = False
        self.alive[k, :n] = True
        self.seq[k], self.t_issue[k], self.rows[k], self.points[k] = seq, t_issue, n, 0
        self.slots[k] = _Slot(tracks, sel, start)

    def record(self, slots: np.ndarray, tau: np.ndarray, truth: np.ndarray,
               found: np.ndarray) -> None:
        """Append one evaluation point to each of `slots [B]`: offset `tau [B]` s, the true
        positions `truth [B, N, 2]` m and `found [B, N]` (agent observed now)."""
        p = self.points[slots]
        self._grow(0, 0, int(p.max()) + 1)
        self.pts_truth[slots, p] = truth
        self.pts_tau[slots, p] = tau
        self.alive[slots] &= found
        self.points[slots] = p + 1

    def tracks_at(self, k: int, rows: np.ndarray | slice
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Slot k's agents `rows` (of its N), all models, at its evaluation points:
        mean `[n, G, M, P, 2]` m, covariance `[n, G, M, P, 2, 2]` m^2, `prob` and
        `mode_valid` `[n, G, M]`, M = the most modes of any model (padded modes invalid)."""
        slot = self.slots[k]
        assert slot is not None
        p = int(self.points[k])
        t = np.minimum(self.pts_tau[k, :p], self.times[-1])
        j = np.searchsorted(self.times, t - EPS_T)  # first grid point >= t
        t1 = self.times[j]
        t0 = np.where(j > 0, self.times[j - 1], 0.0)
        # on a grid point the value there (w = 1), else linear between its neighbours
        w = np.where(np.abs(t1 - t) <= EPS_T, 1.0, (t - t0) / (t1 - t0))[:, None]  # [P, 1]
        from_start = (j == 0)[:, None]  # the left neighbour is the issue instant
        jl = np.maximum(j - 1, 0)
        start = slot.start[rows][:, None, None, :]  # [n, 1, 1, 2]
        g, m = len(slot.tracks), max(tr[2].shape[1] for tr in slot.tracks)
        n = start.shape[0]
        mean, cov = np.zeros((n, g, m, p, 2)), np.zeros((n, g, m, p, 2, 2))
        prob, valid = np.zeros((n, g, m)), np.zeros((n, g, m), dtype=bool)
        on_grid = bool(np.all(w == 1.0))  # every point on a grid point (the usual case)
        for i, (mu, sig, pr, ok) in enumerate(slot.tracks):
            mg = pr.shape[1]
            mu, sig = mu[slot.sel][rows], sig[slot.sel][rows]  # [n, M_g, T0, ...]
            # np.take: a gather along one axis is much cheaper than mixed fancy indexing
            m1 = np.take(mu[..., :2], j, axis=2)  # [n, M_g, P, 2]
            c1 = np.take(sig[..., :2, :2], j, axis=2)  # [n, M_g, P, 2, 2]
            if on_grid:  # (1 - 1) x0 + 1 x1 = x1
                mean[:, i, :mg], cov[:, i, :mg] = m1, c1
            else:
                m0 = np.where(from_start, start, np.take(mu[..., :2], jl, axis=2))
                c0 = np.where(from_start[..., None], 0.0, np.take(sig[..., :2, :2], jl, axis=2))
                mean[:, i, :mg] = (1.0 - w) * m0 + w * m1
                wc = w[..., None]
                cov[:, i, :mg] = (1.0 - wc) * c0 + wc * c1
            ok = ok[slot.sel][rows]
            prob[:, i, :mg] = np.where(ok, pr[slot.sel][rows], 0.0)
            valid[:, i, :mg] = ok
        return mean, cov, prob, valid

    def free(self, k: int) -> None:
        self.seq[k] = -1
        self.slots[k] = None

    def clear(self) -> None:
        """Free every slot (capacity kept)."""
        self.seq[:] = -1
        self.slots = [None] * len(self.slots)
