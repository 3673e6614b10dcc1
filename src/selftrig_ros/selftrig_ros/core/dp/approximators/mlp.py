"""The paper's multilayer perceptron."""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import numpy as np
import torch

from selftrig_ros.core.config import Domain
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.validation import as_batch, finite_number
from selftrig_ros.core.dp.approximators.base import _Normaliser, _PREDICT_CHUNK, _TorchParameters, _WIDTH, _as_targets, _config_dict, _cost_range, _log_cost_inputs, _check_reference_cost, _positive_int, _settings, tanh_layer

if TYPE_CHECKING:  # the module loads numba; at_reference imports it when called
    from selftrig_ros.core.dp.kernels import ReferenceValue

@_settings
class MLPSettings:
    """Constructor configuration of :class:`MLPApproximator`.

    ``output_offset`` and ``output_scale`` map the net's raw output r to V = offset + scale * r,
    so that for values O(100-1000) the raw output is O(1); pick them from the expected value
    range (for instance the mean and spread of V^0's targets). ``lr`` is Adam's step size on the
    raw (scaled) output; ``steps_per_fit`` Adam steps are taken per :meth:`fit_step` batch.
    """

    hidden: int = 100
    lr: float = 1e-3
    steps_per_fit: int = 5
    output_offset: float = 0.0
    output_scale: float = 100.0
    position_scale: float = 0.0
    relative_loss: bool = False
    """Weight each row's squared error by 1 / max(|target - offset| / scale, 1)^2: errors count
    relative to the target beyond ``output_scale``. Values grow ~|x|^2 away from the origin (and
    the clipped far field of a slow policy reaches hundreds), so a plain squared error spends
    the net on the far field and leaves the shape near the origin, where tau is decided, to
    chance."""
    sampling_cost_range: tuple[float, ...] = ()
    """() = a network for one sampling cost (features (N, 5)); (S_lo, S_hi) = conditioned on the
    sampling cost: features (N, 6), the sixth column S in [S_lo, S_hi], fed to the net as
    log S mapped affinely onto [-1, 1]."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "sampling_cost_range", _cost_range(self.sampling_cost_range))
        _positive_int("hidden", self.hidden)
        finite_number("lr", self.lr, above=0)
        _positive_int("steps_per_fit", self.steps_per_fit)
        finite_number("output_offset", self.output_offset)
        finite_number("output_scale", self.output_scale, above=0)
        finite_number("position_scale", self.position_scale)
        if self.position_scale < 0:
            raise ConfigError(f"position_scale must be >= 0 (0 = linear inputs), got {self.position_scale!r}")



class MLPApproximator(_TorchParameters):
    """The paper's multilayer perceptron V = offset + scale * (w2 tanh(W1 z + b1) + b2).

    float64 throughout: the Bellman targets, the rest of the core and the Desired-Properties
    tolerances are float64, so no conversion happens on the per-decision ``predict`` path, and
    for a 5-100-1 net the doubled arithmetic cost is immaterial (the call overhead dominates).

    ``predict`` runs in numpy on zero-copy views of the torch parameters: one row costs about a
    quarter of the equivalent torch forward (per-op dispatch overhead), and the views follow the
    in-place Adam updates automatically. Training uses torch autograd and Adam; the Adam moments
    persist across :meth:`fit_step` calls (online learning) and are copied by :meth:`clone`,
    but are not part of :meth:`state_dict` (a loaded checkpoint restarts them).
    """

    kind = "mlp"

    def __init__(self, settings: MLPSettings, domain: Domain, generator: torch.Generator) -> None:
        self.settings = settings
        self._normaliser = _Normaliser(domain, settings.position_scale)
        hidden = settings.hidden
        self.width = _WIDTH + (1 if settings.sampling_cost_range else 0)

        def uniform(shape: tuple[int, ...], fan_in: int) -> torch.Tensor:
            # torch.nn.Linear's default initialisation, drawn from the injected generator.
            bound = 1.0 / math.sqrt(fan_in)
            return torch.empty(shape, dtype=torch.float64).uniform_(-bound, bound, generator=generator)

        self._params = {
            "hidden.weight": uniform((hidden, self.width), self.width),
            "hidden.bias": uniform((hidden,), self.width),
            "output.weight": uniform((1, hidden), hidden),
            "output.bias": uniform((1,), hidden),
        }
        for tensor in self._params.values():
            tensor.requires_grad_(True)
        self._optimizer = torch.optim.Adam(list(self._params.values()), lr=settings.lr)
        self._step_scale = 1.0
        views = {key: tensor.detach().numpy() for key, tensor in self._params.items()}
        self._w1_t = views["hidden.weight"].T  # (5, hidden) view, follows in-place updates
        self._b1 = views["hidden.bias"]
        self._w2 = views["output.weight"][0]
        self._b2 = views["output.bias"]

    def _raw_numpy(self, z: np.ndarray) -> np.ndarray:
        return tanh_layer(z, self._w1_t, self._b1, self._w2) + self._b2[0]

    def _inputs(self, features: np.ndarray) -> np.ndarray:
        """Normalised net inputs (N, width) of feature rows (N, 5), or (N, 6) when conditioned."""
        if self.width == _WIDTH:
            return self._normaliser.normalise(features)
        array = as_batch(features, self.width, "features (x1, x2, x3, v_r, w_r, sampling cost)")
        z_cost = _log_cost_inputs(array[:, _WIDTH], self.settings.sampling_cost_range)
        return np.column_stack([self._normaliser.normalise(array[:, :_WIDTH]), z_cost])

    def at_reference(self, w_hat: np.ndarray, sampling_cost: float | None = None) -> ReferenceValue:
        """:meth:`predict` restricted to one reference (and S), compiled: what a decision evaluates.

        Parameters
        ----------
        w_hat : (2,) reference (v_r [m/s], w_r [rad/s]) of every row.
        sampling_cost : S of every row; needed exactly when the net is conditioned on S.

        Returns
        -------
        The packed kernel input (core.dp.kernels.ReferenceValue; calling it on
        states (R, 3) gives values (R,), cost units, equal to ``predict`` on the rows
        (states, w_hat[, S]) up to rounding). Use it at once: it holds the current parameters,
        copied, and a training step leaves it stale.
        """
        from selftrig_ros.core.dp import kernels  # numba: only deciding processes load it

        _check_reference_cost(self.width, sampling_cost)
        reference = self._normaliser.reference_inputs(w_hat)
        if sampling_cost is not None:
            reference = np.append(reference, _log_cost_inputs(np.array([sampling_cost]), self.settings.sampling_cost_range))
        return kernels.member(kernels.MLP, self._kernel_reals, self._w1_t.T, self._b1, self._w2, self._b2, reference)

    @functools.cached_property
    def _kernel_reals(self) -> np.ndarray:
        """What the settings fix of this net's row of ``reals`` in a ReferenceValue (core.dp.kernels)."""
        from selftrig_ros.core.dp import kernels

        normaliser, settings = self._normaliser, self.settings
        reals = np.zeros(kernels.REALS)
        reals[kernels.BOX_LOW:kernels.BOX_LOW + 3] = normaliser.centre[:3]
        reals[kernels.BOX_HIGH:kernels.BOX_HIGH + 3] = normaliser.inverse_half[:3]
        reals[kernels.POSITION_SCALE] = normaliser.position_scale
        reals[kernels.WARP] = normaliser._warp if normaliser.position_scale > 0 else 1.0
        reals[kernels.OUTPUT_OFFSET], reals[kernels.OUTPUT_SCALE] = settings.output_offset, settings.output_scale
        return reals

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Values at ``features`` (N, 5) (or (N, 6) when conditioned on S) -> (N,) float64, cost units."""
        z = self._inputs(features)
        if z.shape[0] <= _PREDICT_CHUNK:
            raw = self._raw_numpy(z)
        else:
            raw = np.concatenate([self._raw_numpy(z[i:i + _PREDICT_CHUNK])
                                  for i in range(0, z.shape[0], _PREDICT_CHUNK)])
        return self.settings.output_offset + self.settings.output_scale * raw

    def fit_step(self, features: np.ndarray, targets: np.ndarray) -> float:
        """``steps_per_fit`` full-batch Adam steps on the scaled squared error.

        Returns
        -------
        float
            Mean (weighted, with ``relative_loss``) squared error on the batch before the first
            step, in cost units squared.
        """
        z = torch.from_numpy(self._inputs(features))
        scaled = torch.from_numpy((_as_targets(targets, z.shape[0]) - self.settings.output_offset)
                                  / self.settings.output_scale)
        p = self._params
        weights = 1.0 / torch.clamp(scaled.abs(), min=1.0) ** 2 if self.settings.relative_loss else None
        loss_before = math.nan
        for step in range(self.settings.steps_per_fit):
            self._optimizer.zero_grad(set_to_none=True)
            hidden = torch.tanh(torch.addmm(p["hidden.bias"], z, p["hidden.weight"].T))
            raw = torch.addmm(p["output.bias"], hidden, p["output.weight"].T)[:, 0]
            squared = (raw - scaled) ** 2
            loss = torch.mean(squared if weights is None else squared * weights)
            if step == 0:
                loss_before = float(loss.detach()) * self.settings.output_scale ** 2
            loss.backward()
            self._optimizer.step()
        return loss_before

    def config(self) -> dict:
        return _config_dict(self.kind, self.settings, self._normaliser.domain)

    def clone(self) -> "MLPApproximator":
        copy = MLPApproximator(self.settings, self._normaliser.domain, torch.Generator().manual_seed(0))
        self._copy_training_state(copy)
        return copy


