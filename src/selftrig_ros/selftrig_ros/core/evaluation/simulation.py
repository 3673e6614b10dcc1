"""Event-to-event simulation of one case-study episode, without ROS (the ROS graph's loop in-process).

One episode runs the loop the nodes run (plant_sim, reference_generator, particle_filter and the
trigger controller), in the same order and with the same core objects:

1. R2 follows a seeded :class:`~selftrig_ros.core.dynamics.reference.ReferenceTrajectory` (nominal
   schedule + piecewise-constant disturbance); R1 is integrated exactly with the held input
   (:func:`~selftrig_ros.core.dynamics.model.advance_pose`), event to event.
2. At a transmission instant t_i (the first at t = 0) the :class:`~selftrig_ros.core.dynamics.sensor.Sensor`
   samples y_hat = x + nu and w_hat = w_p + n_w, or loses the transmission.
3. The :class:`~selftrig_ros.core.estimation.particle_filter.ParticleFilter` predicts over t_i - t_{i-1} with
   the input held since t_{i-1} and the w_hat received before, then updates with y_hat
   (predict-only when the transmission was lost); the first received transmission initialises it.
4. The policy decides on the estimate mean and the latest w_hat: u is held from t_i, and the next
   transmission is at t_i + tau. After a *lost* transmission the controller still answers (on the
   predicted estimate) but schedules the fallback interval tau_max, the longest interval the
   stability bound allows without new information. Before the filter has been initialised (the
   first transmissions lost) there is nothing to decide on: R1 stands still (u = 0, what
   plant_sim does without a command) and the sensor retries after ``initial_retry`` seconds
   (plant_sim's ``fallback_interval``). With ``transmit_at_reference_changes`` every interval the
   controller schedules is cut at the next switch of the schedule.

The cost is :func:`~selftrig_ros.core.realized_cost.realized_cost` of the true error sampled every
``sample_period`` (the robot/pose rate of the ROS graph) with the held input, and of the received
transmission instants (the selftrig/measurement stamps of a bag): the quantity ``selftrig report``
computes from a bag.

Common random numbers: every random component draws from its own stream, spawned from
``np.random.SeedSequence(seed)`` in a fixed order (reference disturbance, sensor, filter, initial
error). At the same seed, two policies therefore see the same reference realisation and the same
sequence of sensor draws (noise and losses of the k-th transmission), whatever they decide.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ConfigError, ConfigTypeError
from selftrig_ros.core.dynamics.model import advance_pose, tracking_error, wrap_angle
from selftrig_ros.core.estimation.particle_filter import FilterSettings, ParticleFilter
from selftrig_ros.core.policies import Policy, until_reference_change
from selftrig_ros.core.evaluation.realized_cost import RealizedCost, realized_cost
from selftrig_ros.core.dynamics.reference import ReferenceSchedule, ReferenceTrajectory
from selftrig_ros.core.dynamics.sensor import Sensor
from selftrig_ros.core.validation import finite_number

#: R2's initial world pose (reference_generator's default) [m, m, rad].
REFERENCE_INITIAL_POSE = (0.0, 0.0, 0.0)
#: Case-study initial error: R1 starts 0.5 m to the right of R2 with the same heading, i.e. at
#: plant_sim's default initial pose (0, -0.5, 0) while R2 starts at the origin, so x = (0, 0.5, 0).
CASE_STUDY_INITIAL_ERROR = (0.0, 0.5, 0.0)
#: Order of the streams spawned from the episode seed (fixed: common random numbers rely on it).
STREAMS = ("reference", "sensor", "filter", "initial_error")


def _fixed_vector(name: str, value, nonnegative: bool = False, width: int = 3) -> tuple[float, ...]:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        array = np.full(1, np.nan)
    if array.shape != (width,) or not np.isfinite(array).all() or (nonnegative and (array < 0).any()):
        kind = "finite values >= 0" if nonnegative else "finite values"
        raise ConfigError(f"{name} must be {width} {kind}, got {value!r}")
    return tuple(float(v) for v in array)


@dataclass(frozen=True, kw_only=True)
class EpisodeConfig:
    """Everything about one episode that is not the control problem or the policy.

    Attributes
    ----------
    schedule : nominal reference schedule (the paper's Fig. 4 schedule by default).
    horizon : episode length T [s]; a multiple of ``sample_period``.
    initial_error : x(0) = (x1 [m], x2 [m], x3 [rad]); None means :data:`CASE_STUDY_INITIAL_ERROR`.
    initial_error_box : when set, x(0) is drawn per seed uniformly in [-b, b] (3,) from the
        ``initial_error`` stream instead (``initial_error`` must then be None).
    drop_probability : probability that a transmission is lost, in [0, 1).
    filter : particle filter tuning.
    disturbance_half_width : (2,) half width of R2's velocity disturbance [m/s, rad/s].
    disturbance_period : the disturbance is redrawn every this many seconds.
    reference_noise_half_width : (2,) half width of the sensor's w_hat noise [m/s, rad/s]
        (together with the disturbance it keeps e_w inside the paper's e_w box).
    sample_period : sampling step of the true error for the cost integral [s] (the robot/pose
        period of the ROS graph).
    initial_retry : retry interval [s] while no transmission has been received yet.
    transmit_at_reference_changes : the controller also transmits at each switch of ``schedule``
        (:func:`~selftrig_ros.core.policies.until_reference_change`): a planner that announces its
        reference changes. Not the paper's scheme; off by default.
    """

    schedule: ReferenceSchedule = field(default_factory=ReferenceSchedule.case_study)
    horizon: float = 12.0
    initial_error: tuple[float, float, float] | None = None
    initial_error_box: tuple[float, float, float] | None = None
    drop_probability: float = 0.0
    filter: FilterSettings = field(default_factory=FilterSettings)
    disturbance_half_width: tuple[float, float] = (0.15, 0.15)
    disturbance_period: float = 0.5
    reference_noise_half_width: tuple[float, float] = (0.15, 0.15)
    sample_period: float = 0.01
    initial_retry: float = 0.1
    transmit_at_reference_changes: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.schedule, ReferenceSchedule):
            raise ConfigTypeError(f"schedule must be a ReferenceSchedule, got {type(self.schedule).__name__}")
        if not isinstance(self.filter, FilterSettings):
            raise ConfigTypeError(f"filter must be a FilterSettings, got {type(self.filter).__name__}")
        horizon = finite_number("horizon", self.horizon, above=0)
        period = finite_number("sample_period", self.sample_period, above=0)
        steps = horizon / period
        if abs(steps - round(steps)) > 1e-9 * max(steps, 1.0) or round(steps) < 1:
            raise ConfigError(f"horizon {horizon!r} must be a positive multiple of sample_period {period!r}")
        object.__setattr__(self, "horizon", horizon)
        object.__setattr__(self, "sample_period", period)
        finite_number("disturbance_period", self.disturbance_period, above=0)
        finite_number("initial_retry", self.initial_retry, above=0)
        if not isinstance(self.transmit_at_reference_changes, bool):
            raise ConfigError(f"transmit_at_reference_changes must be true or false, got {self.transmit_at_reference_changes!r}")
        drop = self.drop_probability
        if isinstance(drop, bool) or not isinstance(drop, (int, float)) or not (0.0 <= drop < 1.0):
            raise ConfigError(f"drop_probability must lie in [0, 1), got {drop!r}")
        if self.initial_error is not None and self.initial_error_box is not None:
            raise ConfigError("give initial_error or initial_error_box, not both")
        if self.initial_error is not None:
            object.__setattr__(self, "initial_error", _fixed_vector("initial_error", self.initial_error))
        if self.initial_error_box is not None:
            object.__setattr__(self, "initial_error_box",
                               _fixed_vector("initial_error_box", self.initial_error_box, nonnegative=True))
        for name in ("disturbance_half_width", "reference_noise_half_width"):
            object.__setattr__(self, name, _fixed_vector(name, getattr(self, name), nonnegative=True, width=2))

    @property
    def sample_count(self) -> int:
        """Number of cost samples K = T / sample_period + 1 (both ends included)."""
        return int(round(self.horizon / self.sample_period)) + 1

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class EpisodeResult:
    """One simulated episode.

    Sampled trajectories (K = ``config.sample_count`` samples):
        times (K,) [s]; errors (K, 3) true x; inputs (K, 2) held u = (v [m/s], w [rad/s]).
    Per transmission attempt (M attempts, the first at t = 0):
        attempt_times (M,) [s]; lost (M,) bool; true_errors (M, 3) x(t_i);
        commands (M, 2) u held from t_i (the cmd_vel answering t_i; 0 before initialisation);
        estimates (M, 3) filter mean after the step (NaN before initialisation);
        taus (M,) interval to the next attempt [s] (tau_max after a loss);
        tau_maxes (M,) the stabilising bound of that decision [s] (NaN without a decision);
        measurement_noise (M, 3) y_hat - x (x3 wrapped) and reference_noise (M, 2) w_hat - w_p
        (NaN for lost transmissions).
    transmission_times : (R,) received transmission instants (the bag's measurement stamps).
    reference_knots (P,), reference_velocities (P, 2): R2's true input, constant from each knot.
    cost : realized cost of the episode (core.evaluation.realized_cost).
    """

    times: np.ndarray
    errors: np.ndarray
    inputs: np.ndarray
    attempt_times: np.ndarray
    lost: np.ndarray
    commands: np.ndarray
    true_errors: np.ndarray
    estimates: np.ndarray
    taus: np.ndarray
    tau_maxes: np.ndarray
    measurement_noise: np.ndarray
    reference_noise: np.ndarray
    transmission_times: np.ndarray
    reference_knots: np.ndarray
    reference_velocities: np.ndarray
    cost: RealizedCost

    @property
    def mean_tau_ratio(self) -> float:
        """Mean of tau / tau_max over the decisions (NaN when there were none)."""
        decided = np.isfinite(self.tau_maxes)
        return float(np.mean(self.taus[decided] / self.tau_maxes[decided])) if decided.any() else float("nan")


def episode_streams(seed: int | Sequence[int]) -> dict[str, np.random.Generator]:
    """Independent generators for :data:`STREAMS`, spawned from ``SeedSequence(seed)``.

    ``seed`` is a non-negative int or a sequence of them (e.g. ``(base_seed, episode)``).
    """
    invalid = ConfigError(f"seed must be an int >= 0 or a sequence of them, got {seed!r}")
    if isinstance(seed, bool):
        raise invalid
    values = [seed] if isinstance(seed, (int, np.integer)) else seed
    try:
        entropy = [int(v) for v in values]
    except (TypeError, ValueError) as exc:
        raise invalid from exc
    if not entropy or any(v < 0 for v in entropy) or any(isinstance(v, bool) for v in values):
        raise invalid
    children = np.random.SeedSequence(entropy).spawn(len(STREAMS))
    return {name: np.random.default_rng(child) for name, child in zip(STREAMS, children)}


def _initial_r1_pose(initial_error: np.ndarray) -> np.ndarray:
    """R1's world pose with tracking error ``initial_error`` to R2 at REFERENCE_INITIAL_POSE (inverse of eq. 17)."""
    r2 = np.asarray(REFERENCE_INITIAL_POSE)
    heading = float(wrap_angle(r2[2] - initial_error[2]))
    cos_t, sin_t = math.cos(heading), math.sin(heading)
    offset = np.array([cos_t * initial_error[0] - sin_t * initial_error[1], sin_t * initial_error[0] + cos_t * initial_error[1]])
    return np.array([r2[0] - offset[0], r2[1] - offset[1], heading])


def simulate_episode(*, problem: ProblemConfig, policy: Policy, config: EpisodeConfig, seed: int | Sequence[int],
                     observer: Callable[[ParticleFilter, np.ndarray], None] | None = None) -> EpisodeResult:
    """Simulate one episode event to event (see the module docstring for the loop).

    Parameters
    ----------
    problem : control problem (gains, cost, noise boxes, tau_min).
    policy : the triggering policy; ``decide(estimate (3,), w_hat (2,)) -> Decision``.
    config : episode settings.
    seed : int >= 0 or sequence of ints; the same seed gives the same episode, and the same
        random streams for every policy (common random numbers).
    observer : called as ``observer(particle_filter, w_hat)`` before every decision (belief-space
        fine-tuning reads the particle cloud there); it must not change the filter.

    Returns
    -------
    EpisodeResult
    """
    if not isinstance(problem, ProblemConfig):
        raise ConfigTypeError(f"problem must be a ProblemConfig, got {type(problem).__name__}")
    if not isinstance(config, EpisodeConfig):
        raise ConfigTypeError(f"config must be an EpisodeConfig, got {type(config).__name__}")
    streams = episode_streams(seed)
    reference = ReferenceTrajectory(
        schedule=config.schedule, horizon=config.horizon, rng=streams["reference"],
        disturbance_half_width=config.disturbance_half_width, disturbance_period=config.disturbance_period,
        initial_pose=REFERENCE_INITIAL_POSE,
    )
    sensor = Sensor(noise=problem.noise, rng=streams["sensor"], reference_noise_half_width=config.reference_noise_half_width,
                    drop_probability=config.drop_probability)
    particle_filter = ParticleFilter(problem=problem, settings=config.filter, rng=streams["filter"])
    if config.initial_error_box is not None:
        box = np.asarray(config.initial_error_box)
        initial_error = streams["initial_error"].uniform(-box, box)
    else:
        initial_error = np.asarray(config.initial_error if config.initial_error is not None else CASE_STUDY_INITIAL_ERROR)

    pose = _initial_r1_pose(initial_error)
    u = np.zeros(2)
    w_hat: np.ndarray | None = None
    previous_t = 0.0
    t = 0.0
    nan3, nan2 = np.full(3, np.nan), np.full(2, np.nan)
    rows: dict[str, list] = {key: [] for key in ("t", "pose", "u", "lost", "x", "estimate", "tau", "tau_max", "nu", "n_w")}
    while t < config.horizon:
        pose_r2 = reference.pose(t)
        w_true = reference.velocity(t)[0]
        x_true = tracking_error(pose[None, :], pose_r2)[0]
        transmission = sensor.sample(pose[None, :], pose_r2, w_true)
        lost = transmission is None
        measurement = None if transmission is None else transmission.measurement
        w_measured = None if transmission is None else transmission.reference_measurement
        if w_hat is None and w_measured is None:
            estimate, tau, tau_max = nan3, config.initial_retry, math.nan
        else:
            if w_hat is None:
                estimate = particle_filter.initialise(measurement).mean
            else:
                # Predict with what the controller held since the previous attempt, then update.
                estimate = particle_filter.step(u, w_hat, t - previous_t, measurement).mean
            if w_measured is not None:
                w_hat = w_measured
            assert w_hat is not None  # the branch above took the case of no reference yet
            if observer is not None:
                observer(particle_filter, w_hat)
            decision = policy.decide(estimate, w_hat)
            u = np.asarray(decision.u, dtype=np.float64)
            tau_max = float(decision.tau_max)
            tau = tau_max if lost else float(decision.tau)
            if config.transmit_at_reference_changes:
                tau = until_reference_change(t, tau, config.schedule.starts[1:], problem.tau_min)
        for key, value in (("t", t), ("pose", pose), ("u", u), ("lost", lost), ("x", x_true), ("estimate", estimate),
                           ("tau", tau), ("tau_max", tau_max),
                           ("nu", nan3 if measurement is None else _wrapped_difference(measurement, x_true)),
                           ("n_w", nan2 if w_measured is None else w_measured - w_true)):
            rows[key].append(value)
        pose = advance_pose(pose[None, :], u[None, :], np.array([tau]))[0]
        previous_t, t = t, t + tau

    attempt_times = np.asarray(rows["t"])
    start_poses, held = np.asarray(rows["pose"]), np.asarray(rows["u"])
    times = np.arange(config.sample_count) * config.sample_period
    interval = np.searchsorted(attempt_times, times, side="right") - 1
    r1 = advance_pose(start_poses[interval], held[interval], times - attempt_times[interval])
    errors = tracking_error(r1, reference.pose(times))
    inputs = held[interval]
    lost_mask = np.asarray(rows["lost"], dtype=bool)
    transmission_times = attempt_times[~lost_mask]
    return EpisodeResult(
        times=times, errors=errors, inputs=inputs, attempt_times=attempt_times, lost=lost_mask, commands=held,
        true_errors=np.asarray(rows["x"]), estimates=np.asarray(rows["estimate"]), taus=np.asarray(rows["tau"]),
        tau_maxes=np.asarray(rows["tau_max"]), measurement_noise=np.asarray(rows["nu"]),
        reference_noise=np.asarray(rows["n_w"]), transmission_times=transmission_times,
        reference_knots=reference.knots, reference_velocities=reference.velocities,
        cost=realized_cost(times, errors, inputs, transmission_times, problem.cost),
    )


def _wrapped_difference(measurement: np.ndarray, x_true: np.ndarray) -> np.ndarray:
    noise = measurement - x_true
    noise[2] = wrap_angle(noise[2])
    return noise
