"""`HistoryBuffer.history` in one compiled pass (numba); the numpy path of
`glk_env.history.HistoryBuffer.history(..., backend="numpy")` is the spec.

For row i (ring row r = rows[i]) and window column k of H (oldest first, step
s = step - back[k], ring slot s mod H):

    valid[k, i] = slot_step[slot] == s and ring_valid[slot, r]
    state       = ring_states[slot, r]            where valid
                  (position[i], velocity[i], heading[i])   elsewhere (the current state)

written into step-major `[H, n, ...]` arrays, as the numpy path's `np.where` writes them (the
caller returns the same `[n, H, ...]` transposed views), so every value and every stride is
the same; one call instead of ~12 numpy calls a scene.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["history_columns"]


@njit(cache=True, nogil=True)
def history_columns(
    ring_states: np.ndarray, ring_valid: np.ndarray, slot_step: np.ndarray, step: int,
    back: np.ndarray, rows: np.ndarray, position: np.ndarray, velocity: np.ndarray,
    heading: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`(position [H, n, 2] m, velocity [H, n, 2] m/s, heading [H, n] rad, valid [H, n])`,
    or empty `[0, ...]` arrays when a row lies outside the ring (`[H, capacity, 5]`; the
    caller then takes the numpy path, which raises its IndexError).

    Args:
        ring_states, ring_valid, slot_step: the ring's `[H, cap, 5]`, `[H, cap]`, `[H]`.
        step: the step now; back: `[H]` steps back of each column (H-1, ..., 0).
        rows: `[n]` ring rows; position, velocity, heading: `[n, 2]`, `[n, 2]`, `[n]`, the
            current state (held where a step is not valid).
    """
    h_steps, n = back.shape[0], rows.shape[0]
    cap = ring_states.shape[1]
    for i in range(n):
        if rows[i] < -cap or rows[i] >= cap:
            return (np.empty((0, n, 2)), np.empty((0, n, 2)), np.empty((0, n)),
                    np.empty((0, n), np.bool_))
    pos = np.empty((h_steps, n, 2))
    vel = np.empty((h_steps, n, 2))
    head = np.empty((h_steps, n))
    valid = np.empty((h_steps, n), np.bool_)
    for k in range(h_steps):
        s = step - back[k]
        slot = s % h_steps  # Python's modulo, as numpy's: in [0, H) for s < 0 too
        held = slot_step[slot] == s
        for i in range(n):
            r = rows[i]
            if r < 0:  # numpy's negative index: from the end
                r += cap
            ok = held and ring_valid[slot, r]
            valid[k, i] = ok
            if ok:
                src = ring_states[slot, r]
                pos[k, i, 0], pos[k, i, 1] = src[0], src[1]
                vel[k, i, 0], vel[k, i, 1] = src[2], src[3]
                head[k, i] = src[4]
            else:
                pos[k, i, 0], pos[k, i, 1] = position[i, 0], position[i, 1]
                vel[k, i, 0], vel[k, i, 1] = velocity[i, 0], velocity[i, 1]
                head[k, i] = heading[i]
    return pos, vel, head, valid
