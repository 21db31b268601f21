"""Compiled (agent, frame) -> row lookups of a `Recording` (numba); `Recording.rows_at(...,
backend="numpy")` (binary search on the packed (agent, frame) key) is the spec.

Rows are sorted by (agent, frame), so agent k's track is the slice `offsets[k] : offsets[k+1]`
of increasing frames. A track without gaps (every frame from its first to its last) holds
frame f at row

    r = offsets[k] + (f - frame[offsets[k]])

which is checked (`frame[r] == f`, inside the track), so the lookup is O(1) on such a track
and needs no table; a track with gaps falls back to a binary search of its own frames. The
agent id -> k step is a binary search of the sorted unique ids (callers that know k, such as
the replay env, skip it with `track_row`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["rows_of_pairs", "track_row"]


@njit(cache=True, nogil=True)
def track_row(offsets: np.ndarray, frame: np.ndarray, k: int, f: int) -> int:
    """The row of frame `f` in agent `k`'s track, -1 when the agent has no row at `f`.

    Args:
        offsets: `[A + 1]` int64, track k is rows `offsets[k] : offsets[k + 1]`.
        frame: `[R]` int64 frame numbers, increasing within each track.
        k: dense agent index, 0 <= k < A.
        f: frame number.
    """
    lo, hi = offsets[k], offsets[k + 1]
    if hi <= lo or f < frame[lo] or f > frame[hi - 1]:
        return -1
    r = lo + (f - frame[lo])  # exact when the track has no gap before f
    if r < hi and frame[r] == f:
        return r
    a, b = lo, hi  # a gap: binary search for the first frame >= f
    while a < b:
        m = (a + b) // 2
        if frame[m] < f:
            a = m + 1
        else:
            b = m
    return a if a < hi and frame[a] == f else -1


@njit(cache=True, nogil=True)
def _agent_of(agent_ids: np.ndarray, agent_id: int) -> int:
    """Index of `agent_id` in the sorted unique `agent_ids [A]`, -1 when absent."""
    a, b = 0, agent_ids.shape[0]
    while a < b:
        m = (a + b) // 2
        if agent_ids[m] < agent_id:
            a = m + 1
        else:
            b = m
    return a if a < agent_ids.shape[0] and agent_ids[a] == agent_id else -1


@njit(cache=True, nogil=True)
def rows_of_pairs(agent_ids: np.ndarray, offsets: np.ndarray, frame: np.ndarray,
                  ids: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`(rows [P] int64, found [P] bool)` of the pairs `(ids[p], frames[p])` (`[P]` int64
    each); rows is 0 where the pair has no row."""
    rows = np.zeros(ids.shape[0], np.int64)
    found = np.zeros(ids.shape[0], np.bool_)
    for p in range(ids.shape[0]):
        k = _agent_of(agent_ids, ids[p])
        if k < 0:
            continue
        r = track_row(offsets, frame, k, frames[p])
        if r >= 0:
            rows[p] = r
            found[p] = True
    return rows, found
