"""One ring buffer of agent states: the short past a `Scene.history` is built from.

Every scene source that simulates its agents (the highway-env adapter, the replay env's ego
and reactive agents) records each agent's state once per step and reads back the last
`num_steps` steps as an `AgentHistory`. This module is that ring, written once.

Layout. `states[slot, row, :] = (x, y, vx, vy, heading)` (m, m/s, rad) with
`slot = step % num_steps` and `row` the caller's agent index (a stable id, a recording's agent
row). Slot-major: a step writes one contiguous slot and a window is one gather in its
`[H, n]` order. Each slot remembers the step it holds (`slot_step`), so a slot left over
from `num_steps` or more steps ago, or a step that was skipped, reads as not valid: a hole,
never a shift.
"""

from __future__ import annotations

import numpy as np

from glk_env.history_kernels import history_columns
from glk_env.scene import AgentHistory

__all__ = ["STATE_DIM", "HistoryBuffer", "pack_states"]

STATE_DIM = 5  # x, y (m), vx, vy (m/s), heading (rad)
_NO_STEP = np.iinfo(np.int64).min  # held by a slot that holds no step


def pack_states(position: np.ndarray, velocity: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """`[n, 5]` (x, y, vx, vy, heading) from position `[n, 2]` m, velocity `[n, 2]` m/s and
    heading `[n]` rad."""
    out = np.empty((heading.shape[0], STATE_DIM))
    out[:, 0:2] = position
    out[:, 2:4] = velocity
    out[:, 4] = heading
    return out


class HistoryBuffer:
    """The last `num_steps` steps (time `dt` apart) of up to `capacity` agents' states.

    Args:
        num_steps: H >= 1, steps kept, the current one included.
        capacity: rows to start with (>= 0); `reserve` grows it (doubling).
        dt: s between steps, the `AgentHistory.dt` of what `history` returns.
    """

    def __init__(self, num_steps: int, capacity: int, dt: float) -> None:
        if isinstance(num_steps, bool) or int(num_steps) != num_steps or num_steps < 1:
            raise ValueError(f"HistoryBuffer: num_steps must be an integer >= 1, got {num_steps!r}")
        if isinstance(capacity, bool) or int(capacity) != capacity or capacity < 0:
            raise ValueError(f"HistoryBuffer: capacity must be an integer >= 0, got {capacity!r}")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"HistoryBuffer: dt must be a finite number > 0 s, got {dt!r}")
        self.num_steps = int(num_steps)
        self.dt = float(dt)
        h = self.num_steps
        self.states = np.zeros((h, int(capacity), STATE_DIM))  # [H, capacity, 5]
        self.valid = np.zeros((h, int(capacity)), dtype=bool)  # [H, capacity]
        self.slot_step = np.full(h, _NO_STEP, dtype=np.int64)  # [H], the step each slot holds
        # steps back of each window column, oldest first: H-1, ..., 1, 0
        self._back = np.arange(h - 1, -1, -1)

    @property
    def capacity(self) -> int:
        return int(self.states.shape[1])

    def clear(self) -> None:
        """Forget every step (a new episode)."""
        self.valid[:] = False
        self.slot_step[:] = _NO_STEP

    def reserve(self, rows: int) -> None:
        """Make room for rows `0 .. rows - 1` (capacity doubles until it fits; kept states stay)."""
        cap = max(self.capacity, 1)
        if rows <= self.capacity:
            return
        while cap < rows:
            cap *= 2
        extra = cap - self.capacity
        h = self.num_steps
        self.states = np.concatenate([self.states, np.zeros((h, extra, STATE_DIM))], axis=1)
        self.valid = np.concatenate([self.valid, np.zeros((h, extra), dtype=bool)], axis=1)

    def push(self, step: int, rows: np.ndarray, states: np.ndarray) -> None:
        """Record `states [n, 5]` (see `pack_states`) of agents `rows [n]` at integer `step`.

        The first push of a step empties its slot (what it held is `num_steps` steps old);
        pushing the same step again adds or overwrites rows. `rows` may be empty.
        """
        slot = self.open_step(step)
        if len(rows):
            self.states[slot][rows] = states
            self.valid[slot][rows] = True

    def open_step(self, step: int) -> int:
        """Start recording integer `step` (emptying its slot unless it holds `step` already);
        returns the slot. A step in which nothing is pushed is recorded empty this way."""
        slot = step % self.num_steps
        if self.slot_step[slot] != step:
            self.slot_step[slot] = step
            self.valid[slot] = False
        return slot

    def window(self, step: int, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The last `num_steps` steps up to `step`, oldest first, step-major.

        Returns:
            `(states [H, n, 5], valid [H, n])`: column k is step `step - (H - 1 - k)`;
            valid only where that row was pushed at exactly that step (not where the slot
            holds another step: skipped, or before the last `clear`).
        """
        order = (step - self._back) % self.num_steps  # [H] ring slots, oldest first
        held = self.slot_step[order] == step - self._back  # [H]
        valid = self.valid[order[:, None], rows] & held[:, None]
        return self.states[order[:, None], rows], valid

    def history(
        self,
        step: int,
        rows: np.ndarray,
        position: np.ndarray,
        velocity: np.ndarray,
        heading: np.ndarray,
        backend: str = "numpy",
    ) -> AgentHistory:
        """`AgentHistory` `[n, H, ...]` of agents `rows [n]` up to `step`.

        Steps that are not valid hold the agent's current state (`position [n, 2]` m,
        `velocity [n, 2]` m/s, `heading [n]` rad), so a model that ignores `valid` sees a
        vehicle at rest, never garbage. The arrays are `[n, H, ...]` views of step-major
        `[H, n, ...]` memory. `backend`: "numpy" (the reference, below) or "numba" (one
        compiled call, `glk_env.history_kernels.history_columns`: the same arrays).
        """
        if backend == "numba":
            hp, hv, hh, ok = history_columns(
                self.states, self.valid, self.slot_step, int(step), self._back,
                np.asarray(rows, dtype=np.int64), np.asarray(position, dtype=np.float64),
                np.asarray(velocity, dtype=np.float64), np.asarray(heading, dtype=np.float64))
            if hp.shape[0] == self.num_steps:
                return AgentHistory(position=hp.transpose(1, 0, 2),
                                    velocity=hv.transpose(1, 0, 2), heading=hh.T, valid=ok.T,
                                    dt=self.dt)
        elif backend != "numpy":
            raise ValueError(f"HistoryBuffer.history: backend must be 'numpy' or 'numba', "
                             f"got {backend!r}")
        past, valid = self.window(step, rows)
        fill = ~valid
        hp = np.where(fill[..., None], position[None, :, :], past[..., 0:2])
        hv = np.where(fill[..., None], velocity[None, :, :], past[..., 2:4])
        hh = np.where(fill, heading[None, :], past[..., 4])
        return AgentHistory(
            position=hp.transpose(1, 0, 2),
            velocity=hv.transpose(1, 0, 2),
            heading=hh.T,
            valid=valid.T,
            dt=self.dt,
        )
