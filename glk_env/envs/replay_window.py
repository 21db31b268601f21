"""The replay env's history window in one compiled pass (numba); the numpy
`glk_env.envs.traffic.replay_history(..., backend="numpy")` is the spec.

For scene row n (dense recording agent index k = agents[n]) and history step h of H (oldest
first, env step s = step - (H - 1 - h), recording frame frames[h]):

    logged:     row r = track_row(k, frames[h])          (O(1) on a track without gaps)
    simulated:  ring slot = s mod H holds (x, y, vx, vy, heading) of k at s when
                slot_step[slot] == s and ring_valid[slot, k]
    valid       = in-ring            if simulated and s >= 0 (in-episode: the simulation only)
                  logged             otherwise (before the reset: the log)
    state       = ring state         if simulated and in-ring
                  logged state       otherwise
    not valid   -> (current position, zero velocity, current heading)
    h = H - 1   -> the current state, valid

so one call writes the `[N, H]` window that the reference builds with ~30 numpy calls.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from glk_env.data.lookup import track_row

__all__ = ["history_window"]


@njit(cache=True, nogil=True)
def history_window(
    offsets: np.ndarray, frame: np.ndarray, logged: tuple[np.ndarray, ...], agents: np.ndarray,
    frames: np.ndarray, position: np.ndarray, velocity: np.ndarray, heading: np.ndarray,
    simulated: np.ndarray, ring_states: np.ndarray, ring_valid: np.ndarray,
    slot_step: np.ndarray, step: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`(position [N, H, 2] m, velocity [N, H, 2] m/s, heading [N, H] rad, valid [N, H])`.

    Args:
        offsets, frame, logged: the recording's `agent_offsets [A + 1]`, `frame [R]` and
            its columns `(x, y, vx, vy, heading)`, `[R]` each.
        agents: `[N]` int64 dense agent index of each scene row, -1 when not in the log.
        frames: `[H]` int64 recording frames of the history steps, oldest first.
        position, velocity, heading: the scene now, `[N, 2]` m, `[N, 2]` m/s, `[N]` rad.
        simulated: `[N]` bool, rows whose in-episode history is the ring's.
        ring_states, ring_valid, slot_step: the `HistoryBuffer`'s `[H, cap, 5]`, `[H, cap]`
            and `[H]` (its `num_steps` equals H); step: the env's step now.
    """
    n_agents, h_steps = agents.shape[0], frames.shape[0]
    pos = np.empty((n_agents, h_steps, 2))
    vel = np.empty((n_agents, h_steps, 2))
    head = np.empty((n_agents, h_steps))
    valid = np.empty((n_agents, h_steps), np.bool_)
    for n in range(n_agents):
        k = agents[n]
        for h in range(h_steps - 1):
            r = track_row(offsets, frame, k, frames[h]) if k >= 0 else -1
            ok, slot = r >= 0, -1  # slot >= 0: the state comes from the ring
            if simulated[n] and k >= 0:
                s = step - (h_steps - 1 - h)
                at = s % h_steps  # Python's modulo: in [0, H) for s < 0 too
                in_ring = slot_step[at] == s and ring_valid[at, k]
                if s >= 0:
                    ok = in_ring
                if in_ring:
                    slot = at
            valid[n, h] = ok
            if not ok:
                pos[n, h, 0], pos[n, h, 1] = position[n, 0], position[n, 1]
                vel[n, h, 0], vel[n, h, 1] = 0.0, 0.0
                head[n, h] = heading[n]
                continue
            if slot >= 0:
                src = ring_states[slot, k]
                pos[n, h, 0], pos[n, h, 1] = src[0], src[1]
                vel[n, h, 0], vel[n, h, 1] = src[2], src[3]
                head[n, h] = src[4]
            else:
                pos[n, h, 0], pos[n, h, 1] = logged[0][r], logged[1][r]
                vel[n, h, 0], vel[n, h, 1] = logged[2][r], logged[3][r]
                head[n, h] = logged[4][r]
        last = h_steps - 1
        pos[n, last, 0], pos[n, last, 1] = position[n, 0], position[n, 1]
        vel[n, last, 0], vel[n, last, 1] = velocity[n, 0], velocity[n, 1]
        head[n, last] = heading[n]
        valid[n, last] = True
    return pos, vel, head, valid
