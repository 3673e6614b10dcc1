"""Belief-space fine-tuning of the value network (paper III-E, "about 50 simulations").

The full-state network V(x) is trained with perfect state information; the controller sees only
the particle filter's estimate x_hat. Starting from V(x), each closed-loop simulation (filter in
the loop, the ADP policy on the current network) records, at every decision, the estimate and
the particle cloud; the network is then fitted at the estimates to Bellman targets averaged over
the cloud,

    target(x_hat) = mean over particles p of (M V)(p, w_hat),

i.e. the Bellman operator of the belief MDP under the filter's posterior (the cloud is resampled
by weight before averaging). The stopping rule is the paper's: the sup-norm change of V over a
fixed probe set below epsilon on ``patience`` consecutive simulations.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from selftrig_ros.core.dp.bellman import BellmanOperator, BellmanSettings
from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.estimation.particle_filter import ParticleFilter
from selftrig_ros.core.policies import AdpPolicy
from selftrig_ros.core.evaluation.simulation import EpisodeConfig, simulate_episode


@dataclass(frozen=True, kw_only=True)
class BeliefTuningConfig:
    """Arguments of a fine-tuning run."""

    seed: int = 0
    """Seeds the episodes, the particle subsampling and the probe set."""
    max_episodes: int = 150
    """Give up (and report non-convergence) after this many simulations."""
    epsilon: float = 1.0
    """Stopping threshold on the sup-norm change over the probe set (paper: 1)."""
    patience: int = 10
    """Consecutive simulations below epsilon needed to stop (paper: N = 10)."""
    particles_per_target: int = 32
    """Particles drawn (by weight) from the cloud to average the Bellman target."""
    probe_states: int = 500
    """Size of the fixed probe set (estimates near the origin, case-study references)."""
    step_scale: float = 0.3
    """Initial step-size scale of the fits (fine-tuning moves a trained network gently)."""
    step_decay: float = 10.0
    """Scale of simulation k: step_scale / (1 + k / step_decay) (Robbins-Monro, as in training)."""
    episode: EpisodeConfig = field(default_factory=lambda: EpisodeConfig(initial_error_box=(2.0, 2.0, 1.5)))
    """Closed-loop simulation settings (random initial errors for coverage)."""
    bellman: BellmanSettings = field(default_factory=lambda: BellmanSettings(tau_grid=10, refine_starts=1, golden_iterations=8))

    def __post_init__(self) -> None:
        for name in ("max_episodes", "patience", "particles_per_target", "probe_states"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        if not self.step_decay > 0:
            raise ConfigError(f"step_decay must be > 0, got {self.step_decay!r}")
        if not (self.epsilon > 0 and 0 < self.step_scale <= 1):
            raise ConfigError(f"need epsilon > 0 and step_scale in (0, 1], got {self.epsilon!r}, {self.step_scale!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class BeliefTuningResult:
    approximator: Any
    converged: bool
    episodes: int
    decisions: int
    wall_time: float
    history: dict


def _probe_set(rng: np.random.Generator, count: int, episode: EpisodeConfig) -> np.ndarray:
    velocities = np.asarray(episode.schedule.velocities)
    x = np.column_stack([rng.uniform(-2.0, 2.0, (count, 2)), rng.uniform(-1.5, 1.5, count)])
    return np.concatenate([x, velocities[rng.integers(0, velocities.shape[0], count)]], axis=1)


def fine_tune_belief(
    *,
    problem: ProblemConfig,
    tau_max,
    value,
    config: BeliefTuningConfig,
    progress: Callable[[int, float, float], None] | None = None,
) -> BeliefTuningResult:
    """Fine-tune ``value`` (an approximator, modified in place) in belief space.

    ``progress(episode, change, loss)`` is called after every simulation.
    """
    rng = np.random.default_rng(config.seed)
    operator = BellmanOperator(problem=problem, tau_max=tau_max, settings=config.bellman)
    probe = _probe_set(rng, config.probe_states, config.episode)
    previous = value.predict(probe)
    history: dict[str, list] = {"change": [], "loss": [], "decisions": []}
    below, episode, decisions = 0, 0, 0
    started = time.perf_counter()
    while episode < config.max_episodes and below < config.patience:
        estimates: list[np.ndarray] = []
        clouds: list[np.ndarray] = []
        references: list[np.ndarray] = []

        def observe(particle_filter: ParticleFilter, w_hat: np.ndarray) -> None:
            weights = particle_filter.weights
            picks = rng.choice(weights.size, size=config.particles_per_target, p=weights / weights.sum())
            clouds.append(particle_filter.particles[picks].copy())
            estimates.append(particle_filter.estimate().mean.copy())
            references.append(np.asarray(w_hat, dtype=np.float64).copy())

        value.set_step_scale(config.step_scale / (1.0 + episode / config.step_decay))
        policy = AdpPolicy(problem=problem, tau_max=tau_max, value_fn=value.predict)
        simulate_episode(problem=problem, policy=policy, config=config.episode, seed=[config.seed, episode],
                         observer=observe)
        cloud = np.concatenate(clouds)
        w_rep = np.repeat(np.asarray(references), config.particles_per_target, axis=0)
        particle_values = operator(cloud, w_rep, value.predict).value
        targets = particle_values.reshape(len(clouds), config.particles_per_target).mean(axis=1)
        features = np.concatenate([np.asarray(estimates), np.asarray(references)], axis=1)
        loss = value.fit_step(features, targets)
        current = value.predict(probe)
        change = float(np.max(np.abs(current - previous)))
        previous = current
        below = below + 1 if change < config.epsilon else 0
        episode += 1
        decisions += len(clouds)
        history["change"].append(change)
        history["loss"].append(float(loss))
        history["decisions"].append(len(clouds))
        if progress is not None:
            progress(episode, change, float(loss))
    return BeliefTuningResult(approximator=value, converged=below >= config.patience, episodes=episode,
                              decisions=decisions, wall_time=time.perf_counter() - started, history=history)
