"""Particle filter of the tracking error under intermittent feedback (paper III-E, eq. 15).

Model
-----
State x = (x1 [m], x2 [m], x3 [rad]), x3 wrapped to (-pi, pi]. Between transmissions the input
u = (v, w) is held and the reference velocity is w_true = w_hat - e_w with e_w ~ U(e_w box),
constant over one interval (docs/design.md 1.3); the transition is the exact flow of core.dynamics.model. At a
transmission the controller receives y_hat = x + nu, nu ~ U([-b, b]^3), the x3 residual wrapped.

Choices (each documented where it is made)
------------------------------------------
* Prediction draws one e_w per particle and interval: that is the process noise of eq. (15).
* The update uses a *soft* box likelihood: flat on [-b, b] per axis, Gaussian shoulders of
  width ``soft_edge`` outside. A hard box gives weight 0 to every particle outside the box; with
  a finite cloud, a schedule switch inside an interval or a lost transmission, the whole cloud
  can fall outside and every weight would vanish. The shoulders keep the weights finite and
  ordered by the distance to the box, in log space, so normalisation never divides by zero.
* Resampling happens lazily at the start of :meth:`ParticleFilter.predict` when the effective
  sample size fell below ``resample_threshold * n``; so the cloud right after an update is the
  weighted posterior and :meth:`ParticleFilter.estimate` equals what the update returned.
  Systematic / stratified resampling is filterpy's algorithm (``filterpy.monte_carlo``) in a
  vectorised form that draws from the injected Generator and tolerates weights that do not sum
  to 1 (filterpy's loop indexes past the end then, docs/design.md 4). Tests check index equality with
  filterpy on the same uniforms.
* Roughening after each resampling (Gordon, Salmond & Smith 1993, "Novel approach to
  nonlinear/non-Gaussian Bayesian state estimation", Sec. 4): add N(0, sigma_j^2) per axis with
  sigma_j = K * E_j * n^(-1/d), E_j the spread (max - min) of the resampled cloud along axis j,
  d = 3. It keeps duplicated particles apart when the process noise over short intervals is
  small.
* Re-initialisation: when even the best particle's log-likelihood is below
  ``reinit_log_likelihood`` the cloud has lost the state (the true x lies inside the nu box
  around y_hat, so a particle near x would be inside the box too); the cloud is then redrawn
  uniformly in the nu box around the measurement.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ConfigError, ConfigTypeError, InvalidInputError, NotInitialisedError, ShapeError
from selftrig_ros.core.dynamics.model import flow, wrap_angle
from selftrig_ros.core.validation import as_batch, as_intervals, finite_number

RESAMPLERS = ("systematic", "stratified")
STATE_DIM = 3


# --------------------------------------------------------------------------------------------
# Resampling (filterpy's algorithms, vectorised, injected RNG, guarded)
# --------------------------------------------------------------------------------------------


def _check_weights(weights) -> np.ndarray:
    array = np.asarray(weights, dtype=np.float64)
    if array.ndim != 1 or array.size == 0:
        raise ShapeError(f"weights must have shape (N,) with N >= 1, got {array.shape}")
    if not np.isfinite(array).all() or (array < 0).any():
        raise InvalidInputError(f"weights must be finite and >= 0, got min {array.min()!r}, max {array.max()!r}")
    total = array.sum()
    if not total > 0:
        raise InvalidInputError(f"weights must have a positive sum, got {total!r}")
    return array


def _indices_at(weights: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Index of the first cumulative weight strictly above each position in [0, 1].

    filterpy's ``while`` loop (``positions[i] < cumulative_sum[j]`` -> take j) is
    ``searchsorted(..., side="right")``. The guard: the cumulative sum is normalised by its
    last entry, which is then set to exactly 1, and indices are clipped to N - 1, so a weight
    vector summing to 1 - 1e-9 (or a position rounding to 1.0) cannot index past the end.
    """
    cumulative = np.cumsum(weights)
    cumulative /= cumulative[-1]
    cumulative[-1] = 1.0
    indexes = np.searchsorted(cumulative, positions, side="right")
    return np.minimum(indexes, weights.size - 1)


def systematic_indices(weights, offset: float) -> np.ndarray:
    """Systematic resampling with a given offset: positions (offset + k) / N, k = 0..N-1.

    Same positions and selection rule as ``filterpy.monte_carlo.systematic_resample`` with
    ``random() == offset``.

    Parameters
    ----------
    weights : (N,) non-negative weights; need not sum to 1.
    offset : uniform draw in [0, 1).

    Returns
    -------
    (N,) int64 indices into ``weights``.
    """
    array = _check_weights(weights)
    return _indices_at(array, (offset + np.arange(array.size)) / array.size)


def stratified_indices(weights, uniforms) -> np.ndarray:
    """Stratified resampling with given draws: positions (uniforms[k] + k) / N.

    Same positions and selection rule as ``filterpy.monte_carlo.stratified_resample`` with
    ``random(N) == uniforms``.

    Parameters
    ----------
    weights : (N,) non-negative weights; need not sum to 1.
    uniforms : (N,) uniform draws in [0, 1).

    Returns
    -------
    (N,) int64 indices into ``weights``.
    """
    array = _check_weights(weights)
    uniforms = np.asarray(uniforms, dtype=np.float64)
    if uniforms.shape != array.shape:
        raise ShapeError(f"uniforms must have shape {array.shape}, got {uniforms.shape}")
    return _indices_at(array, (uniforms + np.arange(array.size)) / array.size)


def systematic_resample(weights, rng: np.random.Generator) -> np.ndarray:
    """filterpy's systematic resampling drawing its single offset from ``rng``; (N,) indices."""
    return systematic_indices(weights, rng.random())


def stratified_resample(weights, rng: np.random.Generator) -> np.ndarray:
    """filterpy's stratified resampling drawing its N offsets from ``rng``; (N,) indices."""
    return stratified_indices(weights, rng.random(np.asarray(weights).shape[0]))


_RESAMPLE = {"systematic": systematic_resample, "stratified": stratified_resample}


# --------------------------------------------------------------------------------------------
# Settings and estimate
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class FilterSettings:
    """Tuning of :class:`ParticleFilter`.

    Attributes
    ----------
    n_particles : number of particles (>= 2).
    resample_threshold : resample when ESS < resample_threshold * n_particles, in (0, 1].
    resampler : "systematic" or "stratified".
    soft_edge : width [m for x1, x2; rad for x3] of the Gaussian shoulders of the measurement
        likelihood outside the nu box. 0.02 is about an eighth of the paper's 0.15 half width:
        small enough that the likelihood stays close to the uniform model, large enough that a
        cloud pushed outside the box by a mid-interval reference switch keeps usable weights.
    roughening : Gordon's constant K; jitter sigma_j = K * E_j * n^(-1/3) after resampling
        (0.2 in Gordon et al. 1993; 0 disables roughening).
    reinit_log_likelihood : re-initialise from the measurement when the largest particle
        log-likelihood is below this (< 0). -18 = -0.5 * 6^2: the best particle lies 6
        soft-edge widths (0.12 with the defaults) outside the nu box along one axis.
    """

    n_particles: int = 1000
    resample_threshold: float = 0.5
    resampler: str = "systematic"
    soft_edge: float = 0.02
    roughening: float = 0.2
    reinit_log_likelihood: float = -18.0

    def __post_init__(self) -> None:
        count: object = self.n_particles
        if isinstance(count, float) and count.is_integer():
            count = int(count)
            object.__setattr__(self, "n_particles", count)
        if isinstance(count, bool) or not isinstance(count, int) or count < 2:
            raise ConfigError(f"n_particles must be an integer >= 2, got {self.n_particles!r}")
        finite_number("resample_threshold", self.resample_threshold, above=0, at_most=1)
        if self.resampler not in RESAMPLERS:
            raise ConfigError(f"resampler must be one of {RESAMPLERS}, got {self.resampler!r}")
        finite_number("soft_edge", self.soft_edge, above=0)
        finite_number("roughening", self.roughening, at_least=0)
        finite_number("reinit_log_likelihood", self.reinit_log_likelihood, below=0)


@dataclass(frozen=True)
class Estimate:
    """Weighted summary of the particle cloud (arrays are read-only).

    mean : (3,) weighted mean; x3 is the circular mean, wrapped to (-pi, pi].
    covariance : (3, 3) weighted covariance sum_i w_i r_i r_i' with r_i = x_i - mean, the x3
        residual wrapped (the weighted second moment; no small-sample correction).
    ess : effective sample size 1 / sum_i w_i^2, in [1, n].
    reinitialised : True when this update discarded a cloud inconsistent with the measurement
        and redrew it around the measurement.
    """

    mean: np.ndarray
    covariance: np.ndarray
    ess: float
    reinitialised: bool


# --------------------------------------------------------------------------------------------
# The filter
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _PreparedPrediction:
    """A cloud predicted over (u, w_hat, tau) ahead of time, with the random state after it."""

    u: np.ndarray
    w_hat: np.ndarray
    tau: float
    particles: np.ndarray
    log_weights: np.ndarray
    rng_state: Mapping[str, Any]

    def matches(self, u: np.ndarray, w_hat: np.ndarray, tau: float) -> bool:
        return bool(np.array_equal(self.u, u) and np.array_equal(self.w_hat, w_hat) and self.tau == float(tau))


class ParticleFilter:
    """Bootstrap particle filter over the tracking error fed by intermittent measurements.

    Parameters
    ----------
    problem : gains are not used; the noise boxes (e_w, nu) define the model.
    settings : tuning, see :class:`FilterSettings`.
    rng : the only source of randomness (e_w draws, resampling, roughening, initialisation).
    """

    def __init__(self, *, problem: ProblemConfig, settings: FilterSettings, rng: np.random.Generator) -> None:
        if not isinstance(problem, ProblemConfig):
            raise ConfigTypeError(f"problem must be a ProblemConfig, got {type(problem).__name__}")
        if not isinstance(settings, FilterSettings):
            raise ConfigTypeError(f"settings must be a FilterSettings, got {type(settings).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise ConfigTypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self._settings = settings
        self._rng = rng
        self._e_w_half = np.asarray(problem.noise.e_w_half_width, dtype=np.float64)
        self._nu_half = np.asarray(problem.noise.nu_half_width, dtype=np.float64)
        self._n = settings.n_particles
        self._resample = _RESAMPLE[settings.resampler]
        # Gordon's n^(-1/d) factor of the roughening spread.
        self._roughening_scale = settings.roughening * self._n ** (-1.0 / STATE_DIM)
        self._particles: np.ndarray | None = None
        self._log_weights = np.full(self._n, -math.log(self._n))
        self._prepared: _PreparedPrediction | None = None
        self.prepared_used = 0
        """Predictions taken from :meth:`prepare_predict` instead of being computed in :meth:`predict`."""
        self.prepared_discarded = 0
        """Prepared predictions dropped because the interval or the cloud changed."""

    # ---------------------------------------------------------------- public interface

    @property
    def settings(self) -> FilterSettings:
        return self._settings

    @property
    def particles(self) -> np.ndarray:
        """(n, 3) read-only view of the particles [m, m, rad]."""
        view = self._require_particles().view()
        view.flags.writeable = False
        return view

    @property
    def weights(self) -> np.ndarray:
        """(n,) normalised weights (a fresh array)."""
        return np.exp(self._log_weights)

    def initialise(self, measurement) -> Estimate:
        """Draw the cloud uniformly in the nu box around ``measurement`` (3,), equal weights."""
        self._reset_to(self._as_vector(measurement, 3, "measurement"))
        return self.estimate()

    def predict(self, u, w_hat, tau) -> None:
        """Propagate the cloud over one held interval.

        Resamples first (and roughens) when the ESS is below the threshold. Each particle draws
        its own e_w ~ U(e_w box) and moves with the exact flow under w_true = w_hat - e_w.

        Parameters
        ----------
        u : (2,) held input (v [m/s], w [rad/s]).
        w_hat : (2,) transmitted reference velocity (v_r [m/s], w_r [rad/s]).
        tau : interval length [s], finite and >= 0.
        """
        u_vec = self._as_vector(u, 2, "u")
        w_hat_vec = self._as_vector(w_hat, 2, "w_hat")
        tau_vec = as_intervals(tau, 1)
        self._require_particles()
        prepared, self._prepared = self._prepared, None
        if prepared is not None:
            if prepared.matches(u_vec, w_hat_vec, tau_vec[0]):
                self._particles, self._log_weights = prepared.particles, prepared.log_weights
                self._rng.bit_generator.state = prepared.rng_state
                self.prepared_used += 1
                return
            self.prepared_discarded += 1
        self._propagate(u_vec, w_hat_vec, tau_vec)

    def prepare_predict(self, u, w_hat, tau) -> None:
        """Compute :meth:`predict` for an interval known in advance, without applying it.

        The controller schedules the next transmission before it happens, so a node can move
        the prediction off the measurement -> estimate path: the next :meth:`predict` (or
        :meth:`step`) with the same u, w_hat and tau adopts the prepared cloud; any other
        interval, or any change of the cloud in between, discards it. Either way the cloud and
        the random stream end up exactly as without preparing.
        """
        u_vec = self._as_vector(u, 2, "u")
        w_hat_vec = self._as_vector(w_hat, 2, "w_hat")
        tau_vec = as_intervals(tau, 1)
        before = (self._require_particles(), self._log_weights, self._rng.bit_generator.state)
        self._propagate(u_vec, w_hat_vec, tau_vec)
        prepared = _PreparedPrediction(u=u_vec, w_hat=w_hat_vec, tau=float(tau_vec[0]), particles=self._require_particles(),
                                       log_weights=self._log_weights, rng_state=self._rng.bit_generator.state)
        self._particles, self._log_weights, self._rng.bit_generator.state = before
        if self._prepared is not None:
            self.prepared_discarded += 1
        self._prepared = prepared

    def _propagate(self, u_vec: np.ndarray, w_hat_vec: np.ndarray, tau_vec: np.ndarray) -> None:
        if self._ess() < self._settings.resample_threshold * self._n:
            self.resample()
        e_w = self._rng.uniform(-self._e_w_half, self._e_w_half, size=(self._n, 2))
        self._particles = flow(
            self._require_particles(),
            np.broadcast_to(u_vec, (self._n, 2)),
            w_hat_vec - e_w,
            np.broadcast_to(tau_vec, (self._n,)),
        )

    def update(self, measurement) -> Estimate:
        """Weight the cloud by the soft box likelihood of ``measurement`` (3,).

        Re-initialises from the measurement when the cloud is inconsistent with it (see
        ``FilterSettings.reinit_log_likelihood``); the returned estimate says so.
        """
        y_hat = self._as_vector(measurement, 3, "measurement")
        particles = self._require_particles()
        self._discard_prepared()
        log_likelihood = self._log_likelihood(particles, y_hat)
        if log_likelihood.max() < self._settings.reinit_log_likelihood:
            self._reset_to(y_hat)
            return self._summarise(reinitialised=True)
        log_weights = self._log_weights + log_likelihood
        log_weights -= log_weights.max()
        self._log_weights = log_weights - math.log(np.exp(log_weights).sum())
        return self._summarise(reinitialised=False)

    def step(self, u, w_hat, tau, measurement) -> Estimate:
        """Predict over the interval, then update when ``measurement`` is not None (None: lost).

        The measurement is validated before predicting, so a rejected one changes nothing.
        """
        y_hat = None if measurement is None else self._as_vector(measurement, 3, "measurement")
        self.predict(u, w_hat, tau)
        if y_hat is None:
            return self.estimate()
        return self.update(y_hat)

    def estimate(self) -> Estimate:
        """Summary of the current cloud (``reinitialised`` is False)."""
        self._require_particles()
        return self._summarise(reinitialised=False)

    def resample(self) -> None:
        """Resample to equal weights with the configured resampler, then roughen.

        :meth:`predict` calls this when the ESS is low; calling it directly forces a resample.
        """
        particles = self._require_particles()
        self._discard_prepared()
        indexes = self._resample(np.exp(self._log_weights), self._rng)
        resampled = particles[indexes]
        if self._roughening_scale > 0.0:
            # Offsets from one member measure the x3 spread correctly while the cloud spans
            # less than pi; the transposed copy makes the per-axis reductions contiguous.
            offsets = np.ascontiguousarray(self._residuals(resampled, resampled[0]).T)
            sigma = self._roughening_scale * (offsets.max(axis=1) - offsets.min(axis=1))
            resampled = resampled + self._rng.normal(size=(self._n, STATE_DIM)) * sigma
            resampled[:, 2] = wrap_angle(resampled[:, 2])
        self._particles = resampled
        self._log_weights = np.full(self._n, -math.log(self._n))

    def resize(self, n_particles: int) -> None:
        """Change the number of particles to ``n_particles`` (>= 2), keeping the distribution.

        An initialised cloud is resampled systematically to the new size (one uniform draw:
        positions (u + k) / n_particles over the current weights), without roughening, to equal
        weights; an uninitialised filter only takes the new size. A prepared prediction is dropped.

        Raises
        ------
        ConfigError
            When ``n_particles`` is not an integer >= 2.
        """
        settings = dataclasses.replace(self._settings, n_particles=n_particles)  # validates it
        n = settings.n_particles
        self._discard_prepared()
        if self._particles is not None:
            positions = (self._rng.uniform() + np.arange(n)) / n
            self._particles = self._particles[_indices_at(np.exp(self._log_weights), positions)]
        self._settings, self._n = settings, n
        self._roughening_scale = settings.roughening * self._n ** (-1.0 / STATE_DIM)
        self._log_weights = np.full(self._n, -math.log(self._n))

    # ---------------------------------------------------------------- internals

    def _require_particles(self) -> np.ndarray:
        if self._particles is None:
            raise NotInitialisedError("particle filter is not initialised: call initialise(measurement) first")
        return self._particles

    @staticmethod
    def _as_vector(values, width: int, name: str) -> np.ndarray:
        batch = as_batch(values, width, name)
        if batch.shape[0] != 1:
            raise ShapeError(f"{name} must have shape ({width},), got {np.shape(values)}")
        vector = batch[0].copy()
        if width == STATE_DIM:
            vector[2] = wrap_angle(vector[2])
        return vector

    def _discard_prepared(self) -> None:
        if self._prepared is not None:
            self._prepared = None
            self.prepared_discarded += 1

    def _reset_to(self, y_hat: np.ndarray) -> None:
        self._discard_prepared()
        offsets = self._rng.uniform(-self._nu_half, self._nu_half, size=(self._n, STATE_DIM))
        particles = y_hat + offsets
        particles[:, 2] = wrap_angle(particles[:, 2])
        self._particles = particles
        self._log_weights = np.full(self._n, -math.log(self._n))

    def _log_likelihood(self, particles: np.ndarray, y_hat: np.ndarray) -> np.ndarray:
        """(n,) log of the soft box likelihood: 0 inside the box, -0.5 (excess / soft_edge)^2 outside."""
        residual = y_hat - particles
        residual[:, 2] = wrap_angle(residual[:, 2])
        excess = np.maximum(np.abs(residual) - self._nu_half, 0.0) / self._settings.soft_edge
        return -0.5 * np.einsum("ij,ij->i", excess, excess)

    def _ess(self) -> float:
        weights = np.exp(self._log_weights)
        return float(1.0 / np.dot(weights, weights))

    @staticmethod
    def _circular_mean(particles: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """(3,) weighted mean with x3 the circular mean (atan2 of the mean unit vector)."""
        planar = weights @ particles[:, :2]
        heading = math.atan2(weights @ np.sin(particles[:, 2]), weights @ np.cos(particles[:, 2]))
        return np.array([planar[0], planar[1], wrap_angle(heading)])

    @staticmethod
    def _residuals(particles: np.ndarray, mean: np.ndarray) -> np.ndarray:
        residual = particles - mean
        residual[:, 2] = wrap_angle(residual[:, 2])
        return residual

    def _summarise(self, *, reinitialised: bool) -> Estimate:
        weights = np.exp(self._log_weights)
        particles = self._require_particles()
        mean = self._circular_mean(particles, weights)
        residual = self._residuals(particles, mean)
        second_moment = (residual * weights[:, None]).T @ residual
        covariance = 0.5 * (second_moment + second_moment.T)  # exact symmetry despite rounding
        mean.flags.writeable = False
        covariance.flags.writeable = False
        return Estimate(
            mean=mean,
            covariance=covariance,
            ess=float(1.0 / np.dot(weights, weights)),
            reinitialised=reinitialised,
        )
