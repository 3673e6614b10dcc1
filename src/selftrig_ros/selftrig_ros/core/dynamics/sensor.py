"""The sensor of the case study: y_hat = x + nu and w_hat_p = w_p + n_w, sent only when asked.

nu ~ U([-b, b]^3) (NoiseModel.nu_half_width). The reference measurement noise n_w is uniform
with half width ``reference_noise_half_width`` (default 0.15 per axis): together with the
reference disturbance of the same size (core.dynamics.reference) e_w = w_hat_p - w_p stays in the
paper's e_w box U([-0.3, 0.3]^2). Each transmission is lost with ``drop_probability``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from selftrig_ros.core.config import NoiseModel
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.dynamics.model import tracking_error, wrap_angle


@dataclass(frozen=True)
class Transmission:
    """What one transmission carries: y_hat (3,) [m, m, rad] and w_hat (2,) [m/s, rad/s]."""

    measurement: np.ndarray
    reference_measurement: np.ndarray


class Sensor:
    def __init__(
        self,
        *,
        noise: NoiseModel,
        rng: np.random.Generator,
        reference_noise_half_width: tuple[float, float] = (0.15, 0.15),
        drop_probability: float = 0.0,
    ) -> None:
        if not (0.0 <= drop_probability < 1.0):
            raise ConfigError(f"drop_probability must lie in [0, 1), got {drop_probability!r}")
        self._nu = np.asarray(noise.nu_half_width, dtype=np.float64)
        self._n_w = np.asarray(reference_noise_half_width, dtype=np.float64)
        if self._n_w.shape != (2,) or (self._n_w < 0).any():
            raise ConfigError(f"reference_noise_half_width must be two values >= 0, got {reference_noise_half_width!r}")
        self._drop_probability = float(drop_probability)
        self._rng = rng

    def sample(self, pose_r1: np.ndarray, pose_r2: np.ndarray, w_true: np.ndarray) -> Transmission | None:
        """Sample the sensor at one instant; None when the transmission is lost.

        Noise is drawn before the loss decision so that a lossy and a loss-free run with the
        same seed see the same noise on the transmissions they share.
        """
        x = tracking_error(pose_r1, pose_r2)[0]
        y_hat = x + self._rng.uniform(-self._nu, self._nu)
        y_hat[2] = wrap_angle(y_hat[2])
        w_hat = np.asarray(w_true, dtype=np.float64).reshape(2) + self._rng.uniform(-self._n_w, self._n_w)
        lost = self._rng.random() < self._drop_probability
        return None if lost else Transmission(measurement=y_hat, reference_measurement=w_hat)
