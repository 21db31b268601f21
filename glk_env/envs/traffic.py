"""The replay env's world at one step: the ego and the other vehicles as a `Scene`.

The other vehicles are replayed from the log (`reactive=False`: each sits on its logged row)
or reactive (`glk_env.envs.reactive.ReactiveTraffic`: IDM speeds along the logged paths). The
ego's own logged rows are never another vehicle. `replay_history` adds the short past a
predictor reads: logged rows for replayed vehicles, the simulation's own states (a
`HistoryBuffer`) for simulated ones since the reset; it is one compiled gather
(`glk_env.envs.replay_window`) with the numpy code kept as the spec (`backend="numpy"`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from glk_env.data.recording import Recording
from glk_env.envs.ego import EgoState
from glk_env.envs.reactive import ReactiveTraffic
from glk_env.envs.replay_window import history_window
from glk_env.geometry.lane_map import LaneMap
from glk_env.history import HistoryBuffer, pack_states
from glk_env.scene import AgentHistory, Scene

__all__ = ["Traffic", "replay_history"]


class Traffic:
    """The vehicles around the ego, frame after frame.

    Args:
        recording: the log.
        sizes: `[R, 2]` (length, width) m per recording row, filled where unknown.
        reactive: the reactive agents' simulation, or None to replay the log.
    """

    def __init__(self, recording: Recording, sizes: np.ndarray,
                 reactive: ReactiveTraffic | None) -> None:
        self.recording = recording
        self.sizes = sizes
        self.reactive = reactive
        self.rows = np.zeros(0, dtype=np.int64)  # recording rows of the reactive vehicles
        # `[N]` dense agent index (`recording.agent_ids`) of each row of the last `scene`
        self.agents = np.zeros(0, dtype=np.int64)

    def reset(self) -> None:
        self.rows = np.zeros(0, dtype=np.int64)
        self.agents = np.zeros(0, dtype=np.int64)
        if self.reactive is not None:
            self.reactive.reset()

    def scene(self, frame: int, ego_id: int, ego: EgoState, lanes: LaneMap | None) -> Scene:
        """All vehicles at `frame` (the ego first, then the others by agent id) without
        history; reactive agents are first matched to the vehicles the log shows now."""
        rec = self.recording
        rows = rec.rows_in_frame(frame)
        rows = rows[rec.agent[rows] != ego_id]
        ids = rec.agent[rows]
        if self.reactive is not None:
            self.reactive.sync(rows)
            keep = ~self.reactive.finished[self.reactive.paths.agent_index(ids)]
            rows, ids = rows[keep], ids[keep]
            self.rows = rows
        n = rows.size + 1
        pos, vel, head = np.empty((n, 2)), np.empty((n, 2)), np.empty(n)
        if self.reactive is not None:
            _, pos[1:], head[1:], speed = self.reactive.state()
            vel[1:, 0] = speed * np.cos(head[1:])
            vel[1:, 1] = speed * np.sin(head[1:])
        else:
            pos[1:, 0], pos[1:, 1] = rec.x[rows], rec.y[rows]
            vel[1:, 0], vel[1:, 1] = rec.vx[rows], rec.vy[rows]
            head[1:] = rec.heading[rows]
        pos[0], vel[0], head[0] = ego.position, ego.velocity, ego.heading
        size = np.empty((n, 2))
        size[0] = ego.size
        size[1:] = self.sizes[rows]
        self.agents = np.empty(n, dtype=np.int64)
        self.agents[0] = rec.agent_index(ego_id)
        self.agents[1:] = rec.row_agent[rows]
        return Scene(
            ids=np.concatenate([[ego_id], ids]).astype(np.int64),
            position=pos, velocity=vel, heading=head, size=size,
            valid=np.ones(n, dtype=bool), time=frame / rec.fps, lanes=lanes,
        )

    def step(self, dt: float, ego: EgoState) -> None:
        """Move the reactive agents by `dt` s (the ego leads those behind it); no-op when
        replaying. Agents at the end of their path leave."""
        if self.reactive is None:
            return
        lens = self.sizes[self.rows, 0] if self.rows.size else np.zeros(0)
        keep = self.reactive.step(dt, lens, ego.position, ego.heading, ego.speed, ego.length)
        self.rows = self.rows[keep]

    def simulated(self, scene: Scene, ego_simulated: bool) -> np.ndarray:
        """`[N]` bool over `scene`'s rows: the states that come from the simulation."""
        sim = np.zeros(scene.num_agents, dtype=bool)
        sim[0] = ego_simulated
        if self.reactive is not None:
            sim[1:] = True
        return sim

    def reactive_ids(self) -> np.ndarray | None:
        """`[M]` agent ids of the reactive vehicles, None when replaying."""
        if self.reactive is None:
            return None
        return self.recording.agent_ids[self.reactive.k]

    def record(self, ring: HistoryBuffer, step: int, scene: Scene, simulated: np.ndarray) -> None:
        """Push the simulated vehicles' states (rows: the recording's agent indices)."""
        if not simulated.any():  # LogReplay among replayed traffic: nothing is simulated
            ring.open_step(step)
            return
        k = np.searchsorted(self.recording.agent_ids, scene.ids[simulated])
        ring.push(step, k, pack_states(scene.position[simulated], scene.velocity[simulated],
                                       scene.heading[simulated]))


def replay_history(
    recording: Recording, scene: Scene, ring: HistoryBuffer, simulated: np.ndarray,
    step: int, frames: np.ndarray, agents: np.ndarray | None = None, backend: str = "numba",
) -> Scene:
    """`scene` with `ring.num_steps` steps of history at the ring's dt, oldest first.

    Args:
        recording: the log; replayed vehicles' history is their logged rows at `frames`.
        scene: the current scene (its last history step is itself).
        ring: the simulated states since the reset, by recording agent index.
        simulated: `[N]` bool, the rows whose in-episode history is the ring's.
        step: the env's step now; `frames`: `[H]` the recording frames of the history steps
            (before the reset too: simulated vehicles' past before it is their log).
        agents: `[N]` int64 dense recording agent index of each scene row (`Traffic.agents`),
            -1 for ids not in the log; None looks the ids up.
        backend: "numba" (one compiled gather, `replay_window.history_window`) or "numpy"
            (the reference); both give the same arrays.

    Steps without a state hold the current position and heading and zero velocity.
    """
    if backend == "numpy":
        return _replay_history_numpy(recording, scene, ring, simulated, step, frames)
    if backend != "numba":
        raise ValueError(f"replay_history: backend must be 'numba' or 'numpy', got {backend!r}")
    frames = np.asarray(frames, dtype=np.int64)
    if frames.shape != (ring.num_steps,):
        raise ValueError(f"replay_history: frames has shape {frames.shape}, the ring holds "
                         f"{ring.num_steps} steps")
    if agents is None:
        agents = np.array([recording.agent_index(i) for i in scene.ids.tolist()], np.int64)
    pos, vel, head, valid = history_window(
        recording.agent_offsets, recording.frame,
        (recording.x, recording.y, recording.vx, recording.vy, recording.heading), agents, frames,
        scene.position, scene.velocity, scene.heading, simulated, ring.states, ring.valid,
        ring.slot_step, step)
    history = AgentHistory(position=pos, velocity=vel, heading=head, valid=valid, dt=ring.dt)
    return dataclasses.replace(scene, history=history)


def _replay_history_numpy(
    recording: Recording, scene: Scene, ring: HistoryBuffer, simulated: np.ndarray,
    step: int, frames: np.ndarray,
) -> Scene:
    """The reference of `replay_history` (see there), in numpy."""
    rec = recording
    rows, found = rec.rows_at(scene.ids[:, None], frames[None, :], backend="numpy")
    pos = np.stack([rec.x[rows], rec.y[rows]], axis=-1)
    vel = np.stack([rec.vx[rows], rec.vy[rows]], axis=-1)
    head = rec.heading[rows].copy()
    valid = found.copy()
    if simulated.any():
        past, in_ring = ring.window(step, np.searchsorted(rec.agent_ids, scene.ids[simulated]))
        hv = in_ring.T  # [M, H]
        in_episode = step - np.arange(ring.num_steps - 1, -1, -1) >= 0  # [H]
        # in-episode steps of simulated agents come from the simulation only
        sub_valid = np.where(in_episode[None, :], hv, valid[simulated])
        pos[simulated] = np.where(hv[..., None], np.transpose(past[..., 0:2], (1, 0, 2)),
                                  pos[simulated])
        vel[simulated] = np.where(hv[..., None], np.transpose(past[..., 2:4], (1, 0, 2)),
                                  vel[simulated])
        head[simulated] = np.where(hv, past[..., 4].T, head[simulated])
        valid[simulated] = sub_valid
    pos = np.where(valid[..., None], pos, scene.position[:, None, :])
    vel = np.where(valid[..., None], vel, 0.0)
    head = np.where(valid, head, scene.heading[:, None])
    pos[:, -1], vel[:, -1], head[:, -1] = scene.position, scene.velocity, scene.heading
    valid[:, -1] = True
    history = AgentHistory(position=pos, velocity=vel, heading=head, valid=valid, dt=ring.dt)
    return dataclasses.replace(scene, history=history)
