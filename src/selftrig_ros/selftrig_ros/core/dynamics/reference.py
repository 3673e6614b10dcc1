"""The virtual robot R2: piecewise-constant reference schedule, seeded disturbance, exact pose.

The nominal reference input w_p(t) is a piecewise-constant schedule (the paper's case study by
default). The true input is perturbed by a seeded disturbance, piecewise constant over
``disturbance_period`` seconds, uniform in a box of ``disturbance_half_width`` (docs/design.md 3.1: sized
so that e_w = w_hat_p - w_p stays in the e_w box between transmissions when the sensor adds its
own measurement noise of the same half width).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from selftrig_ros.core.errors import ConfigError, InvalidInputError
from selftrig_ros.core.dynamics.model import advance_pose


@dataclass(frozen=True, kw_only=True)
class ReferenceSchedule:
    """Piecewise-constant nominal reference: ``velocities[k]`` holds on [starts[k], starts[k+1]).

    starts : (K,) strictly increasing switch times [s], starts[0] == 0.
    velocities : (K, 2) nominal (v_r [m/s], w_r [rad/s]).
    """

    starts: tuple[float, ...]
    velocities: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        starts = np.asarray(self.starts, dtype=np.float64)
        vel = np.asarray(self.velocities, dtype=np.float64)
        if starts.ndim != 1 or starts.size == 0 or vel.shape != (starts.size, 2):
            raise ConfigError(f"schedule needs K start times and K (v_r, w_r) pairs, got {self.starts!r}, {self.velocities!r}")
        if not (np.isfinite(starts).all() and np.isfinite(vel).all()):
            raise ConfigError(f"schedule values must be finite, got {self.starts!r}, {self.velocities!r}")
        if starts[0] != 0.0 or (np.diff(starts) <= 0).any():
            raise ConfigError(f"schedule start times must begin at 0 and increase strictly, got {self.starts!r}")

    @classmethod
    def case_study(cls) -> "ReferenceSchedule":
        """The paper's Fig. 4 schedule: (1, 1) on [0, 1.83), (0.6, 0.15) on [1.83, 8.8), (2, 2) after."""
        return cls(starts=(0.0, 1.83, 8.8), velocities=((1.0, 1.0), (0.6, 0.15), (2.0, 2.0)))

    @classmethod
    def constant(cls, v_r: float, w_r: float) -> "ReferenceSchedule":
        return cls(starts=(0.0,), velocities=((v_r, w_r),))

    def segment_index(self, t: np.ndarray) -> np.ndarray:
        return np.searchsorted(np.asarray(self.starts), np.asarray(t, dtype=np.float64), side="right") - 1

    def nominal(self, t: np.ndarray) -> np.ndarray:
        """(len(t), 2) nominal reference velocities at times t >= 0."""
        return np.asarray(self.velocities)[np.maximum(self.segment_index(np.atleast_1d(t)), 0)]


class ReferenceTrajectory:
    """R2's true input and exact pose over [0, horizon] for one seeded realisation.

    The true input is constant between consecutive *knots*: the schedule switches and the
    disturbance redraw instants; the pose is propagated exactly (closed-form arcs) knot to knot.
    """

    def __init__(
        self,
        *,
        schedule: ReferenceSchedule,
        horizon: float,
        rng: np.random.Generator,
        disturbance_half_width: tuple[float, float] = (0.15, 0.15),
        disturbance_period: float = 0.5,
        initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        if not (np.isfinite(horizon) and horizon > 0):
            raise ConfigError(f"horizon must be > 0, got {horizon!r}")
        if not (np.isfinite(disturbance_period) and disturbance_period > 0):
            raise ConfigError(f"disturbance_period must be > 0, got {disturbance_period!r}")
        half = np.asarray(disturbance_half_width, dtype=np.float64)
        if half.shape != (2,) or not np.isfinite(half).all() or (half < 0).any():
            raise ConfigError(f"disturbance_half_width must be two finite values >= 0, got {disturbance_half_width!r}")
        self.schedule = schedule
        self.horizon = float(horizon)
        redraws = np.arange(0.0, horizon, disturbance_period)
        knots = np.union1d(redraws, np.asarray(schedule.starts)[np.asarray(schedule.starts) < horizon])
        disturbance_draws = rng.uniform(-half, half, size=(redraws.size, 2))
        draw_index = np.searchsorted(redraws, knots, side="right") - 1
        self.knots = knots
        self.velocities = schedule.nominal(knots) + disturbance_draws[draw_index]
        poses = [np.asarray(initial_pose, dtype=np.float64)]
        for k in range(knots.size - 1):
            poses.append(advance_pose(poses[-1][None, :], self.velocities[k][None, :], np.array([knots[k + 1] - knots[k]]))[0])
        self.knot_poses = np.asarray(poses)

    def _locate(self, t) -> tuple[np.ndarray, np.ndarray]:
        times = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if not np.isfinite(times).all() or (times < 0).any():
            raise InvalidInputError(f"reference times must be finite and >= 0, got {t!r}")
        return times, np.searchsorted(self.knots, times, side="right") - 1

    def velocity(self, t) -> np.ndarray:
        """(N, 2) true (v_r, w_r) at times t."""
        _, index = self._locate(t)
        return self.velocities[index]

    def pose(self, t) -> np.ndarray:
        """(N, 3) exact world pose of R2 at times t."""
        times, index = self._locate(t)
        return advance_pose(self.knot_poses[index], self.velocities[index], times - self.knots[index])
