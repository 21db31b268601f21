"""`Recording`: a whole recorded (or generated) traffic file as columnar arrays.

Rows are kept sorted by (agent, frame), so one agent's track is a contiguous slice. An
(agent, frame) lookup is O(1) on a track without gaps (`glk_env.data.lookup`; the readable
reference is a binary search on one packed int64 key, `rows_at(..., backend="numpy")`), and the
rows of a frame are one slice of a by-frame order built at load. Loaders (`citysim.py`,
`av2.py`, `synthetic.py`) build a `Recording` with `Recording.from_columns`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from glk_env.data.lookup import rows_of_pairs, track_row
from glk_env.geometry.lane_map import LaneMap
from glk_env.scene import AgentHistory, Scene

__all__ = ["Recording"]

_FRAME_SPAN = np.int64(1) << np.int64(32)


@dataclass(frozen=True, eq=False)
class Recording:
    """Tracks of many agents sampled on a common frame grid.

    Attributes (rows `[R]`, sorted by agent then frame):
        name: where it came from (file name), for messages and result tables.
        fps: frames per second.
        frame: `[R]` int64 frame number.
        agent: `[R]` int64 agent id.
        x, y: `[R]` m.
        vx, vy: `[R]` m/s.
        heading: `[R]` rad, counter-clockwise from +x.
        length, width: `[R]` m, NaN where unknown.
        agent_type: `[R]` str, e.g. "vehicle", "pedestrian".
        lane_id: `[R]` int64, the dataset's lane/zone id, -1 where unknown.
        lanes: the recording's lane map, or None.
        provenance: how the file was read, for the results (JSON-ready values), e.g.
            "fps_source", "estimator", "lanes_source"; empty for hand-made recordings.

    Built at load (read-only): `agent_ids` `[A]` sorted unique ids, `agent_offsets` `[A + 1]`
    (track k is rows `agent_offsets[k] : agent_offsets[k + 1]`), `row_agent` `[R]` the dense
    agent index of each row.
    """

    name: str
    fps: float
    frame: np.ndarray
    agent: np.ndarray
    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    heading: np.ndarray
    length: np.ndarray
    width: np.ndarray
    agent_type: np.ndarray
    lane_id: np.ndarray
    lanes: LaneMap | None = None
    provenance: Mapping[str, Any] = field(default_factory=dict)
    agent_ids: np.ndarray = field(init=False, repr=False)
    agent_offsets: np.ndarray = field(init=False, repr=False)
    row_agent: np.ndarray = field(init=False, repr=False)
    _agent_slot: dict[int, int] = field(init=False, repr=False)
    _frame_slot: dict[int, int] = field(init=False, repr=False)
    _key: np.ndarray = field(init=False, repr=False)
    _by_frame: np.ndarray = field(init=False, repr=False)
    _frame_values: np.ndarray = field(init=False, repr=False)
    _frame_offsets: np.ndarray = field(init=False, repr=False)
    _frame0: int = field(init=False, repr=False)

    @staticmethod
    def from_columns(
        name: str,
        fps: float,
        frame: np.ndarray,
        agent: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        vx: np.ndarray,
        vy: np.ndarray,
        heading: np.ndarray | None = None,
        length: np.ndarray | None = None,
        width: np.ndarray | None = None,
        agent_type: np.ndarray | None = None,
        lane_id: np.ndarray | None = None,
        lanes: LaneMap | None = None,
        provenance: Mapping[str, Any] | None = None,
    ) -> Recording:
        """Sort rows by (agent, frame) and check them.

        `heading` defaults to the velocity direction. Raises ValueError (prefixed with `name`)
        on mismatched lengths, non-finite positions or velocities, non-positive fps, or
        duplicated (agent, frame) rows.
        """
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"{name}: fps must be > 0, got {fps!r}")
        frame = np.asarray(frame, dtype=np.int64).ravel()
        r = frame.shape[0]

        def col(values: np.ndarray | None, fill: float | int | str, dtype: type) -> np.ndarray:
            if values is None:
                return np.full(r, fill).astype(dtype)  # dtype=np.str_ would truncate to "v"
            arr: np.ndarray = np.asarray(values, dtype=dtype).ravel()
            if arr.shape[0] != r:
                raise ValueError(f"{name}: a column has {arr.shape[0]} rows, frame has {r}")
            return arr

        agent = col(agent, 0, np.int64)
        x, y, vx, vy = (col(v, 0.0, np.float64) for v in (x, y, vx, vy))
        if heading is None:
            heading = np.arctan2(vy, vx)
        heading = col(heading, 0.0, np.float64)
        length = col(length, np.nan, np.float64)
        width = col(width, np.nan, np.float64)
        agent_type = col(agent_type, "vehicle", np.str_)
        lane_id = col(lane_id, -1, np.int64)
        for cname, values in (("x", x), ("y", y), ("vx", vx), ("vy", vy), ("heading", heading)):
            bad = ~np.isfinite(values)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise ValueError(
                    f"{name}: column {cname} is not finite at agent {agent[i]}, frame {frame[i]}"
                )
        order = np.lexsort((frame, agent))
        frame, agent, x, y, vx, vy, heading, length, width, agent_type, lane_id = (
            a[order] for a in (frame, agent, x, y, vx, vy, heading, length, width,
                               agent_type, lane_id)
        )
        rec = Recording(name, float(fps), frame, agent, x, y, vx, vy, heading, length, width,
                        agent_type, lane_id, lanes=lanes, provenance=dict(provenance or {}))
        rec._index()
        return rec

    def _index(self) -> None:
        set_ = object.__setattr__
        ids, starts = np.unique(self.agent, return_index=True)
        # (dense agent index, frame offset) as one int64: any int64 ids, frames spanning < 2^32
        # counted from the first frame (frame numbers may start anywhere)
        f0 = int(self.frame.min()) if self.frame.size else 0
        span = int(self.frame.max()) - f0 if self.frame.size else 0
        if span >= int(_FRAME_SPAN):
            raise ValueError(f"{self.name}: frames span {span} frames (from {f0}), more than "
                             "2^32")
        row_agent = np.searchsorted(ids, self.agent).astype(np.int64)
        key = row_agent * _FRAME_SPAN + (self.frame - f0)
        if key.shape[0] > 1 and np.any(np.diff(key) == 0):
            i = int(np.flatnonzero(np.diff(key) == 0)[0])
            raise ValueError(
                f"{self.name}: duplicated row for agent {self.agent[i]} at frame {self.frame[i]}"
            )
        set_(self, "_frame0", f0)
        set_(self, "agent_ids", ids)
        set_(self, "agent_offsets", np.append(starts, self.agent.shape[0]).astype(np.int64))
        set_(self, "_key", key)
        # stable: within a frame the rows keep their (agent-sorted) order
        by_frame = np.argsort(self.frame, kind="stable")
        values, fstarts = np.unique(self.frame[by_frame], return_index=True)
        for arr in (row_agent, by_frame):
            arr.flags.writeable = False  # handed out as views
        set_(self, "row_agent", row_agent)
        set_(self, "_agent_slot", {int(a): k for k, a in enumerate(ids.tolist())})
        set_(self, "_frame_slot", {int(f): k for k, f in enumerate(values.tolist())})
        set_(self, "_by_frame", by_frame)
        set_(self, "_frame_values", values)
        set_(self, "_frame_offsets", np.append(fstarts, by_frame.shape[0]).astype(np.int64))

    # ----------------------------------------------------------------- basic views
    @property
    def num_rows(self) -> int:
        return int(self.frame.shape[0])

    @property
    def time(self) -> np.ndarray:
        """`[R]` s, frame / fps."""
        return self.frame / self.fps

    @property
    def frames(self) -> np.ndarray:
        """Sorted unique frame numbers present."""
        return self._frame_values

    @property
    def start_time(self) -> float:
        return float(self._frame_values[0] / self.fps) if self.num_rows else 0.0

    @property
    def end_time(self) -> float:
        return float(self._frame_values[-1] / self.fps) if self.num_rows else 0.0

    @property
    def duration(self) -> float:
        return self.end_time - self.start_time

    def frame_at(self, t: float | np.ndarray) -> np.ndarray:
        """Nearest frame number of time(s) `t` (s)."""
        return np.rint(np.asarray(t, dtype=np.float64) * self.fps).astype(np.int64)

    def track_slice(self, agent_id: int) -> slice:
        """Row slice of one agent's track; KeyError naming the id when absent."""
        k = int(np.searchsorted(self.agent_ids, agent_id))
        if k >= self.agent_ids.shape[0] or self.agent_ids[k] != agent_id:
            raise KeyError(f"{self.name}: no agent {agent_id}")
        return slice(int(self.agent_offsets[k]), int(self.agent_offsets[k + 1]))

    def first_time(self, ids: np.ndarray) -> np.ndarray:
        """`[N]` s, the first time each agent appears (NaN for unknown ids)."""
        ids = np.asarray(ids, dtype=np.int64)
        k = np.clip(np.searchsorted(self.agent_ids, ids), 0, max(len(self.agent_ids) - 1, 0))
        known = (self.agent_ids.shape[0] > 0) & (self.agent_ids[k] == ids)
        out = np.full(ids.shape, np.nan)
        out[known] = self.frame[self.agent_offsets[k[known]]] / self.fps
        return out

    def last_time(self, ids: np.ndarray) -> np.ndarray:
        """`[N]` s, the last time each agent appears (NaN for unknown ids)."""
        ids = np.asarray(ids, dtype=np.int64)
        k = np.clip(np.searchsorted(self.agent_ids, ids), 0, max(len(self.agent_ids) - 1, 0))
        known = (self.agent_ids.shape[0] > 0) & (self.agent_ids[k] == ids)
        out = np.full(ids.shape, np.nan)
        out[known] = self.frame[self.agent_offsets[k[known] + 1] - 1] / self.fps
        return out

    def agent_index(self, agent_id: int) -> int:
        """The dense index of `agent_id` in `agent_ids`, -1 when absent (O(1))."""
        return self._agent_slot.get(int(agent_id), -1)

    def row_of(self, agent_id: int, frame: int) -> int:
        """The row of one (agent, frame) pair, -1 when absent (O(1) on a track without gaps)."""
        k = self._agent_slot.get(int(agent_id), -1)
        return -1 if k < 0 else int(track_row(self.agent_offsets, self.frame, k, int(frame)))

    def rows_at(self, ids: np.ndarray, frames: np.ndarray,
                backend: str = "numba") -> tuple[np.ndarray, np.ndarray]:
        """Row indices of (agent, frame) pairs, broadcast together.

        Returns (rows, found): rows is a valid row index where `found` is False (0 with
        `backend="numba"`, the compiled `glk_env.data.lookup.rows_of_pairs`; the insertion
        point, clipped, with `backend="numpy"`, the binary search on the packed key that is
        the spec). Where `found`, both backends return the same rows.
        """
        ids, frames = np.broadcast_arrays(
            np.asarray(ids, dtype=np.int64), np.asarray(frames, dtype=np.int64)
        )
        if self.num_rows == 0:
            return np.zeros(ids.shape, dtype=np.int64), np.zeros(ids.shape, dtype=bool)
        if backend == "numba":
            rows, found = rows_of_pairs(self.agent_ids, self.agent_offsets, self.frame,
                                        np.ascontiguousarray(ids).ravel(),
                                        np.ascontiguousarray(frames).ravel())
            return rows.reshape(ids.shape), found.reshape(ids.shape)
        if backend != "numpy":
            raise ValueError(f"rows_at: backend must be 'numba' or 'numpy', got {backend!r}")
        k = np.clip(np.searchsorted(self.agent_ids, ids), 0, self.agent_ids.shape[0] - 1)
        offset = frames - self._frame0
        known = (self.agent_ids[k] == ids) & (offset >= 0) & (offset < _FRAME_SPAN)
        key = k * _FRAME_SPAN + np.where(known, offset, 0)  # the keys of `_index`
        rows = np.clip(np.searchsorted(self._key, key), 0, self.num_rows - 1)
        return rows, known & (self._key[rows] == key)

    def rows_in_frame(self, frame: int) -> np.ndarray:
        """Row indices of all agents present at `frame` (sorted by agent id): a read-only view
        of the by-frame order built at load (O(1))."""
        k = self._frame_slot.get(int(frame), -1)
        if k < 0:
            return np.zeros(0, dtype=np.int64)
        return self._by_frame[self._frame_offsets[k] : self._frame_offsets[k + 1]]

    def positions_at(self, ids: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ground truth: positions of `ids [N]` at absolute `times [T]` (s).

        Returns (xy `[N, T, 2]` m, valid `[N, T]` bool); a time is matched to the nearest frame.
        """
        ids = np.asarray(ids, dtype=np.int64)[:, None]
        frames = self.frame_at(np.asarray(times, dtype=np.float64))[None, :]
        rows, found = self.rows_at(ids, frames)
        xy = np.stack([self.x[rows], self.y[rows]], axis=-1)
        xy[~found] = 0.0
        return xy, found

    def window(self, t0: float, t1: float) -> np.ndarray:
        """Row indices with t0 <= time <= t1 (s), sorted by (agent, frame)."""
        f = self.frame
        return np.flatnonzero((f >= self.frame_at(t0)) & (f <= self.frame_at(t1)))

    # ----------------------------------------------------------------- scenes
    def scene_at(
        self,
        t: float,
        history_s: float = 1.0,
        history_dt: float | None = None,
        agent_types: tuple[str, ...] | None = None,
    ) -> Scene:
        """The `Scene` at time `t` (s): every agent with a row at that frame.

        Args:
            t: time, matched to the nearest frame.
            history_s: length of the attached `AgentHistory`, s (0 for none).
            history_dt: spacing of the history, s; default one frame.
            agent_types: keep only these types (None keeps all).
        """
        frame = int(self.frame_at(t))
        rows = self.rows_in_frame(frame)
        if agent_types is not None and rows.size:
            rows = rows[np.isin(self.agent_type[rows], np.asarray(agent_types))]
        history = None
        if history_s > 0:
            step = max(1, round((history_dt or 1.0 / self.fps) * self.fps))
            h = max(2, round(history_s * self.fps / step) + 1)
            back = frame - step * np.arange(h - 1, -1, -1, dtype=np.int64)  # oldest first
            hrows, found = self.rows_at(self.agent[rows][:, None], back[None, :])
            history = AgentHistory(
                position=np.where(found[..., None], np.stack(
                    [self.x[hrows], self.y[hrows]], axis=-1), 0.0),
                velocity=np.where(found[..., None], np.stack(
                    [self.vx[hrows], self.vy[hrows]], axis=-1), 0.0),
                heading=np.where(found, self.heading[hrows], 0.0),
                valid=found,
                dt=step / self.fps,
            )
        return Scene(
            ids=self.agent[rows].copy(),
            position=np.stack([self.x[rows], self.y[rows]], axis=1),
            velocity=np.stack([self.vx[rows], self.vy[rows]], axis=1),
            heading=self.heading[rows].copy(),
            size=np.stack([self.length[rows], self.width[rows]], axis=1),
            valid=np.ones(rows.shape[0], dtype=bool),
            time=frame / self.fps,
            lanes=self.lanes,
            history=history,
        )

    def select_agents(self, ids: np.ndarray) -> Recording:
        """A recording holding only the given agents' rows."""
        keep = np.isin(self.agent, np.asarray(ids, dtype=np.int64))
        return self._subset(keep)

    def select_types(self, agent_types: tuple[str, ...]) -> Recording:
        return self._subset(np.isin(self.agent_type, np.asarray(agent_types)))

    def select_time(self, t0: float, t1: float) -> Recording:
        """A recording holding only rows with t0 <= time <= t1 (s)."""
        keep = np.zeros(self.num_rows, dtype=bool)
        keep[self.window(t0, t1)] = True
        return self._subset(keep)

    def _subset(self, keep: np.ndarray) -> Recording:
        return Recording.from_columns(
            self.name, self.fps, self.frame[keep], self.agent[keep], self.x[keep],
            self.y[keep], self.vx[keep], self.vy[keep], self.heading[keep],
            self.length[keep], self.width[keep], self.agent_type[keep], self.lane_id[keep],
            lanes=self.lanes, provenance=self.provenance,
        )
