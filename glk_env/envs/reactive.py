"""Reactive traffic: recorded agents follow their logged paths with IDM speeds.

Path of an agent: the polyline of its logged positions, parametrised by arc length `s` (m).
All paths live in one packed array (the recording's rows, sorted by agent then frame), so
placing every agent at its `s` is one `searchsorted` on a global cumulative arc length.

Speed: the intelligent driver model, eq. IDM of the paper,

    a = a_max [1 - (v / v0)^4 - (s* / gap)^2],
    s* = s0 + v T + v (v - v_lead) / (2 sqrt(a_max b)),

with `v0` the agent's largest logged speed (floored at 1 m/s). Without a leader the last term
is dropped (free road). Leader of a follower: the nearest vehicle (reactive or the ego) whose
centre lies ahead along the follower's heading (longitudinal offset > 0) within a lateral
tolerance (`lateral_tolerance`, m); the gap is that offset minus the two half lengths. The
straight-line offset stands in for the along-path distance (accurate for the short gaps that
matter). An agent appears when the log first shows it (with its logged position and speed)
and leaves when its log ends or it reaches the end of its path (agents whose logged path is
shorter than 0.5 m, i.e. parked, stay in place).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from glk_env.data.recording import Recording

__all__ = ["IDM", "LoggedPaths", "ReactiveTraffic", "find_leaders", "idm_accel"]


@dataclass(frozen=True)
class IDM:
    """IDM parameters: time headway T (s), jam gap s0 (m), a_max (m/s^2), comfortable b (m/s^2)."""

    T: float = 1.5
    s0: float = 2.0
    a_max: float = 1.5
    b: float = 2.0
    delta: float = 4.0
    max_decel: float = 9.0  # m/s^2, floor of the returned acceleration


def idm_accel(v: np.ndarray, v0: np.ndarray, gap: np.ndarray, v_lead: np.ndarray,
              has_leader: np.ndarray, p: IDM) -> np.ndarray:
    """IDM acceleration `[N]` m/s^2 (see the module docstring); all inputs `[N]`."""
    v = np.maximum(v, 0.0)
    free = 1.0 - (v / np.maximum(v0, 1.0)) ** p.delta
    s_star = p.s0 + v * p.T + v * (v - np.maximum(v_lead, 0.0)) / (2.0 * np.sqrt(p.a_max * p.b))
    inter = np.where(has_leader, (np.maximum(s_star, 0.0) / np.maximum(gap, 0.1)) ** 2, 0.0)
    return np.maximum(p.a_max * (free - inter), -p.max_decel)


def find_leaders(
    position: np.ndarray, heading: np.ndarray, speed: np.ndarray, length: np.ndarray,
    followers: np.ndarray, lateral_tolerance: float = 1.8,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Leaders of `followers` among all N vehicles.

    Args:
        position: `[N, 2]` m. heading: `[N]` rad. speed: `[N]` m/s (along heading).
        length: `[N]` m. followers: `[F]` int row indices.
        lateral_tolerance: |lateral offset| (m) below which a vehicle ahead counts.

    Returns:
        (has_leader `[F]` bool, gap `[F]` m bumper to bumper, v_lead `[F]` m/s, the leader's
        speed component along the follower's heading).
    """
    f = np.asarray(followers, dtype=np.int64)
    c, s = np.cos(heading[f]), np.sin(heading[f])
    dx = position[None, :, 0] - position[f, None, 0]  # [F, N]
    dy = position[None, :, 1] - position[f, None, 1]
    lon = dx * c[:, None] + dy * s[:, None]
    lat = dy * c[:, None] - dx * s[:, None]
    key = np.where((lon > 0.0) & (np.abs(lat) < lateral_tolerance), lon, np.inf)
    key[np.arange(f.size), f] = np.inf
    if key.shape[1] == 0:
        z = np.zeros(f.size)
        return np.zeros(f.size, dtype=bool), np.full(f.size, np.inf), z
    j = np.argmin(key, axis=1)
    best = key[np.arange(f.size), j]
    has = np.isfinite(best)
    gap = np.where(has, best - 0.5 * (length[f] + length[j]), np.inf)
    v_lead = speed[j] * (np.cos(heading[j]) * c + np.sin(heading[j]) * s)
    return has, gap, np.where(has, v_lead, 0.0)


class LoggedPaths:
    """Every agent's logged polyline by arc length, packed over the recording's rows.

    Attributes:
        row_s: `[R]` m, arc length of each row along its agent's path.
        length: `[A]` m, path length per agent (A = len(recording.agent_ids)).
        v0: `[A]` m/s, largest logged speed per agent (floored at 1).
    """

    def __init__(self, rec: Recording):
        self.rec = rec
        off = rec.agent_offsets
        r = rec.num_rows
        seg = np.hypot(np.diff(rec.x), np.diff(rec.y)) if r > 1 else np.zeros(0)
        if seg.size:
            seg[off[1:-1] - 1] = 0.0  # no segment across two agents
        gs = np.concatenate([[0.0], np.cumsum(seg)])
        self._gs = gs
        self._start = gs[off[:-1]]
        self.row_s = gs - np.repeat(self._start, np.diff(off))
        self.length = gs[off[1:] - 1] - self._start
        speed = np.hypot(rec.vx, rec.vy)
        self.v0 = (np.maximum(np.maximum.reduceat(speed, off[:-1]), 1.0)
                   if r else np.zeros(0))

    def agent_index(self, ids: np.ndarray) -> np.ndarray:
        """`[N]` indices into `recording.agent_ids` of known agent ids."""
        return np.searchsorted(self.rec.agent_ids, np.asarray(ids, dtype=np.int64))

    def place(self, k: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position `[N, 2]` m and heading `[N]` rad of agents `k [N]` at arc length `s [N]` m.

        `s` is clamped to `[0, length]`; heading is the path segment's direction (the logged
        heading where the agent stood still).
        """
        rec = self.rec
        off = rec.agent_offsets
        lo, hi = off[k], off[k + 1] - 1
        s = np.clip(s, 0.0, self.length[k])
        g = self._start[k] + s
        i = np.searchsorted(self._gs, g, side="right") - 1
        i = np.clip(i, lo, np.maximum(hi - 1, lo))
        j = np.minimum(i + 1, hi)
        seg = self._gs[j] - self._gs[i]
        t = np.where(seg > 1e-9, (g - self._gs[i]) / np.where(seg > 1e-9, seg, 1.0), 0.0)
        t = np.clip(t, 0.0, 1.0)
        dx, dy = rec.x[j] - rec.x[i], rec.y[j] - rec.y[i]
        pos = np.stack([rec.x[i] + t * dx, rec.y[i] + t * dy], axis=1)
        heading = np.where(seg > 1e-9, np.arctan2(dy, dx), rec.heading[i])
        return pos, heading


class ReactiveTraffic:
    """State (arc length, speed) of the reactive agents, kept sorted by agent id.

    Args:
        rec: the recording. idm: parameters. lateral_tolerance: see `find_leaders`.
    """

    def __init__(self, rec: Recording, idm: IDM | None = None, lateral_tolerance: float = 1.8):
        self.paths = LoggedPaths(rec)
        self.idm = idm or IDM()
        self.lateral_tolerance = float(lateral_tolerance)
        self.reset()

    def reset(self) -> None:
        self.k = np.zeros(0, dtype=np.int64)  # agent indices, sorted
        self.s = np.zeros(0)
        self.v = np.zeros(0)
        self.finished = np.zeros(self.paths.rec.agent_ids.shape[0], dtype=bool)
        self._placed: tuple[np.ndarray, np.ndarray] | None = None

    def sync(self, rows: np.ndarray) -> None:
        """Match the agent set to the log rows present now (`rows`, sorted by agent id).

        Agents already simulated keep their state; new ones start from their logged row;
        agents whose log ended or whose path is finished are dropped.
        """
        self._placed = None
        rec = self.paths.rec
        k_new = self.paths.agent_index(rec.agent[rows])
        keep = ~self.finished[k_new]
        k_new, rows = k_new[keep], rows[keep]
        pos = np.searchsorted(self.k, k_new)
        pos_c = np.minimum(pos, max(self.k.size - 1, 0))
        known = (self.k.size > 0) & (self.k[pos_c] == k_new) if self.k.size else np.zeros(
            k_new.size, dtype=bool)
        s = self.paths.row_s[rows].copy()
        v = np.hypot(rec.vx[rows], rec.vy[rows])
        if self.k.size:
            s[known] = self.s[pos_c[known]]
            v[known] = self.v[pos_c[known]]
        self.k, self.s, self.v = k_new, s, v

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(ids `[M]`, position `[M, 2]` m, heading `[M]` rad, speed `[M]` m/s)."""
        pos, heading = self.paths.place(self.k, self.s)
        self._placed = (pos, heading)  # valid until the next sync / step
        return self.paths.rec.agent_ids[self.k], pos, heading, self.v

    def step(self, dt: float, length: np.ndarray, ego_position: np.ndarray | None = None,
             ego_heading: float = 0.0, ego_speed: float = 0.0, ego_length: float = 5.0,
             ) -> np.ndarray:
        """Advance all agents by `dt` s with IDM; `length` `[M]` m of the agents.

        The ego (when given, `[2]` m) is a possible leader but is not moved. Returns `[M]`
        bool, False for agents that finished their path and were dropped.
        """
        m = self.k.size
        if m == 0:
            return np.ones(0, dtype=bool)
        placed, self._placed = self._placed, None
        pos, heading = placed if placed is not None else self.paths.place(self.k, self.s)
        speed = self.v
        lens = np.asarray(length, dtype=np.float64)
        if ego_position is not None:
            pos = np.vstack([pos, np.asarray(ego_position, float).reshape(1, 2)])
            heading = np.append(heading, ego_heading)
            speed = np.append(speed, ego_speed)
            lens = np.append(lens, ego_length)
        has, gap, v_lead = find_leaders(pos, heading, speed, lens, np.arange(m),
                                        self.lateral_tolerance)
        a = idm_accel(self.v, self.paths.v0[self.k], gap, v_lead, has, self.idm)
        v_next = np.maximum(self.v + a * dt, 0.0)
        # s += average of the two speeds over the step (exact for constant acceleration)
        self.s = self.s + 0.5 * (self.v + v_next) * dt
        self.v = v_next
        # agents with (almost) no path (parked in the log) stay put instead of finishing
        path_len = self.paths.length[self.k]
        done = (self.s >= path_len - 1e-6) & (path_len > 0.5)
        keep = ~done
        if done.any():
            self.finished[self.k[done]] = True
            self.k, self.s, self.v = self.k[keep], self.s[keep], self.v[keep]
        return keep
