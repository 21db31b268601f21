"""The replay env's ego: its state as one frozen dataclass, and how that state moves.

`EgoState` is what the env knows of its ego at one instant (position, velocity, heading,
speed, size). It is replaced, never mutated: `from_log` reads a logged row (LogReplay, and every
reset), `bicycle_step` integrates highway-env's kinematic bicycle model
(`glk_env.envs.actions.bicycle_step`) one sub-step, and `crash_controls` is highway-env's
control of a crashed vehicle.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from glk_env.data.recording import Recording
from glk_env.envs.actions import MAX_SPEED, MIN_SPEED, bicycle_step

__all__ = ["EgoState"]


@dataclass(frozen=True)
class EgoState:
    """The ego at one instant.

    Attributes:
        position: `[2]` m.
        velocity: `[2]` m/s (the logged velocity when read from the log; else
            `speed * (cos heading, sin heading)`).
        heading: rad, counter-clockwise from +x.
        speed: m/s, signed (a reversing bicycle has speed < 0).
        size: `[2]` (length, width) m.
    """

    position: np.ndarray
    velocity: np.ndarray
    heading: float
    speed: float
    size: np.ndarray

    @classmethod
    def from_log(cls, recording: Recording, row: int, size: np.ndarray) -> EgoState:
        """The state of `recording`'s row `row`, with `size [2]` m (sizes filled where the
        log has none, see `glk_env.envs.collision.fill_sizes`)."""
        rec = recording
        return cls(
            position=np.array([rec.x[row], rec.y[row]]),
            velocity=np.array([rec.vx[row], rec.vy[row]]),
            heading=float(rec.heading[row]),
            speed=float(np.hypot(rec.vx[row], rec.vy[row])),
            size=np.array([size[0], size[1]]),
        )

    @property
    def length(self) -> float:
        """m, the bicycle's length L (front to rear axle in highway-env's model)."""
        return float(self.size[0])

    def bicycle_step(
        self,
        acceleration: float,
        steering: float,
        dt: float,
        speed_range: tuple[float, float] = (MIN_SPEED, MAX_SPEED),
    ) -> EgoState:
        """One step of highway-env's kinematic bicycle model (`Vehicle.step`):

            beta = atan(tan(delta) / 2)
            p'   = p + v (cos(h + beta), sin(h + beta)) dt
            h'   = h + v sin(beta) / (L / 2) dt
            v'   = v + a dt            (a limited so v returns into `speed_range`)

        with acceleration a (m/s^2), steering delta (rad) and dt (s); the new velocity is
        `v' (cos h', sin h')`.
        """
        pos, heading, speed = bicycle_step(self.position, self.heading, self.speed, acceleration,
                                           steering, self.length, dt, speed_range)
        return dataclasses.replace(
            self, position=pos, heading=heading, speed=speed,
            velocity=speed * np.array([np.cos(heading), np.sin(heading)]),
        )

    def crash_controls(self) -> tuple[float, float]:
        """(acceleration m/s^2, steering rad) of a crashed vehicle: highway-env brakes it to
        a stop within about a second, `a = -v`, and does not steer."""
        return -1.0 * self.speed, 0.0
