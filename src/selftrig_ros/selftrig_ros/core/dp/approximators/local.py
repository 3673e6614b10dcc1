"""Local tensor-product approximators: the normalised RBF network and the multilinear grid."""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np
import torch

from selftrig_ros.core.config import Domain
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.dp.approximators.base import FEATURES, _Normaliser, _PREDICT_CHUNK, _WIDTH, _as_targets, _axis_counts, _check_state, _config_dict, _settings, _step_scale
from selftrig_ros.core.validation import finite_number

@_settings
class RBFSettings:
    """Constructor configuration of :class:`RBFApproximator`.

    ``centres_per_axis`` centres per feature, evenly spaced over [-1, 1] (ends included).
    Kernel width sigma = ``width`` * spacing per axis; kernels are truncated at
    ``support_sigmas`` * sigma (shifted so they reach 0 continuously), so an update changes the
    function only within that radius of the centres it touches. ``lr`` is the NLMS step
    (1 fits each sample exactly; stable for 0 < lr < 2). ``initial_value`` is V^0.
    """

    centres_per_axis: tuple[int, ...] = (11, 11, 9, 5, 5)
    width: float = 0.5
    support_sigmas: float = 3.0
    lr: float = 1.0
    initial_value: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "centres_per_axis", _axis_counts("centres_per_axis", self.centres_per_axis, 2))
        finite_number("width", self.width, above=0)
        finite_number("support_sigmas", self.support_sigmas, above=0)
        if self.width * self.support_sigmas <= 0.5:
            raise ConfigError(f"width * support_sigmas must exceed 0.5 (half a spacing) or points between "
                              f"centres have no active kernel, got {self.width} * {self.support_sigmas}")
        reach = self.window
        for axis, count in enumerate(self.centres_per_axis):
            if count < reach:
                raise ConfigError(f"centres_per_axis[{FEATURES[axis]}]={count} is smaller than the "
                                  f"{reach} centres one kernel support spans; add centres or narrow the support")
        if not (0.0 < self.lr < 2.0):
            raise ConfigError(f"lr (NLMS step) must lie in (0, 2), got {self.lr!r}")
        finite_number("initial_value", self.initial_value)

    @property
    def window(self) -> int:
        """Most centres per axis inside one open support interval of length 2 * radius."""
        return math.ceil(2.0 * self.width * self.support_sigmas - 1e-12)


@_settings
class GridSettings:
    """Constructor configuration of :class:`GridApproximator`.

    ``points_per_axis`` grid nodes per feature over [-1, 1] (ends included). ``update`` selects
    the fitting rule of :meth:`GridApproximator.fit_step`: ``"average"`` (a local averager, the
    contraction approximator) or ``"nlms"`` (normalised LMS by the interpolation weights, as
    the RBF network: fits random samples without the averaging bias, but is not a max-norm
    non-expansion). ``lr`` in (0, 1] is the fraction of the move taken (1 fits a single point
    exactly). ``initial_value`` is V^0.
    """

    points_per_axis: tuple[int, ...] = (21, 21, 13, 5, 5)
    update: str = "average"
    lr: float = 1.0
    initial_value: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "points_per_axis", _axis_counts("points_per_axis", self.points_per_axis, 2))
        if self.update not in ("average", "nlms"):
            raise ConfigError(f"update must be 'average' or 'nlms', got {self.update!r}")
        if not (0.0 < self.lr <= 1.0):
            raise ConfigError(f"lr (averaging step) must lie in (0, 1], got {self.lr!r}")
        finite_number("initial_value", self.initial_value)



# --------------------------------------------------------------------------------------------
# Local tensor-product approximators: normalised RBF and multilinear grid
# --------------------------------------------------------------------------------------------

class _TensorProductApproximator:
    """V(z) = sum_j c_j phi_j(z) with phi_j = prod_d b_{d, j_d}(z_d) >= 0 and sum_j phi_j = 1.

    Subclasses define the per-axis basis (:meth:`_axis_terms`: the few axis nodes whose basis
    function can be non-zero at z_d, and their values) and the fitting rule. Coefficients are in
    cost units (partition of unity), stored as one float64 array of shape ``counts``.
    """

    kind: str

    def __init__(self, settings, counts: tuple[int, ...], domain: Domain) -> None:
        self.settings = settings
        self._normaliser = _Normaliser(domain)
        self._counts = counts
        self._coefficients = np.full(counts, float(settings.initial_value))
        self._strides = np.array([int(np.prod(counts[d + 1:])) for d in range(_WIDTH)], dtype=np.int64)
        self._step_scale = 1.0

    def set_step_scale(self, scale: float) -> None:
        self._step_scale = _step_scale(scale)

    @property
    def _lr(self) -> float:
        return self.settings.lr * self._step_scale

    def _axis_terms(self, axis: int, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Node indices (N, m) int64 and basis values (N, m) summing to 1 per row along ``axis``."""
        raise NotImplementedError

    def _basis(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat coefficient indices (N, M) (distinct per row) and weights (N, M) at z (N, 5)."""
        index, weight = self._axis_terms(0, z[:, 0])
        index = index * self._strides[0]
        rows = z.shape[0]
        for axis in range(1, _WIDTH):
            axis_index, axis_weight = self._axis_terms(axis, z[:, axis])
            index = (index[:, :, None] + axis_index[:, None, :] * self._strides[axis]).reshape(rows, -1)
            weight = (weight[:, :, None] * axis_weight[:, None, :]).reshape(rows, -1)
        return index, weight

    def _predict_normalised(self, z: np.ndarray) -> np.ndarray:
        flat = self._coefficients.reshape(-1)
        blocks = []
        for start in range(0, z.shape[0], _PREDICT_CHUNK):
            index, weight = self._basis(z[start:start + _PREDICT_CHUNK])
            blocks.append(np.einsum("nm,nm->n", flat[index], weight))
        return blocks[0] if len(blocks) == 1 else np.concatenate(blocks)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Values at ``features`` (N, 5) -> (N,) float64, cost units."""
        return self._predict_normalised(self._normaliser.normalise(features))

    def _batch(self, features: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(node indices, basis weights, validated targets, MSE before the update) of a batch."""
        z = self._normaliser.normalise(features)
        targets = _as_targets(targets, z.shape[0])
        index, weight = self._basis(z)
        values = np.einsum("nm,nm->n", self._coefficients.reshape(-1)[index], weight)
        return index, weight, targets, float(np.mean((values - targets) ** 2))

    def _nlms_sweep(self, index: np.ndarray, weight: np.ndarray, targets: np.ndarray) -> None:
        """Normalised LMS, sample by sample in row order (a Kaczmarz sweep).

        For sample n with basis weights phi (its row of ``weight``, at coefficients
        ``index[n]``): c += lr * (t_n - V(x_n)) * phi / |phi|^2, so with lr = 1 the function
        passes through (x_n, t_n) afterwards and only the coefficients active at x_n change.
        """
        flat = self._coefficients.reshape(-1)
        gain = self._lr * weight / np.einsum("nm,nm->n", weight, weight)[:, None]
        for row in range(index.shape[0]):
            active = index[row]  # distinct indices, so the buffered += is exact
            flat[active] += (targets[row] - flat[active] @ weight[row]) * gain[row]

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"coefficients": torch.from_numpy(self._coefficients.copy())}

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        _check_state(self.kind, state, {"coefficients": self._counts})
        self._coefficients[...] = state["coefficients"].detach().to(torch.float64).numpy()

    def config(self) -> dict:
        return _config_dict(self.kind, self.settings, self._normaliser.domain)

    def clone(self):
        copy = type(self)(self.settings, self._normaliser.domain)  # type: ignore[call-arg]  # subclasses: (settings, domain)
        copy._coefficients[...] = self._coefficients
        copy._step_scale = self._step_scale
        return copy


class RBFApproximator(_TensorProductApproximator):
    """Normalised Gaussian RBF network on a regular grid of centres (Moody-Darken normalisation).

    Kernel per axis: g(u) = max(exp(-u^2/2) - exp(-s^2/2), 0), u = (z_d - c_d) / sigma_d,
    s = ``support_sigmas`` (shifted so it reaches 0 continuously at the truncation radius).
    The product kernel is separable, so normalising by the sum over all centres equals
    normalising each axis separately; each row touches ``window**5`` centres.

    ``fit_step`` is one normalised-LMS sweep over the batch (:meth:`_nlms_sweep`). With lr = 1
    the fitted value at the last sample equals its target (Desired Property (i)); only the
    centres active at a sample change, so the change is confined to their supports (ii).
    """

    kind = "rbf"

    def __init__(self, settings: RBFSettings, domain: Domain) -> None:
        super().__init__(settings, settings.centres_per_axis, domain)
        self._window = settings.window
        self._spacing = [2.0 / (count - 1) for count in settings.centres_per_axis]
        self._floor = math.exp(-0.5 * settings.support_sigmas ** 2)

    def _axis_terms(self, axis: int, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        count, spacing = self._counts[axis], self._spacing[axis]
        sigma = self.settings.width * spacing
        radius = self.settings.support_sigmas * sigma
        # First centre at or beyond z - radius, shifted inside so the window never leaves the
        # grid: the window then still covers every centre within the support (count >= window).
        first = np.clip(np.ceil((z + 1.0 - radius) / spacing), 0, count - self._window).astype(np.int64)
        index = first[:, None] + np.arange(self._window)
        u = (z[:, None] - (index * spacing - 1.0)) / sigma
        kernel = np.maximum(np.exp(-0.5 * u * u) - self._floor, 0.0)
        return index, kernel / kernel.sum(axis=1, keepdims=True)

    def fit_step(self, features: np.ndarray, targets: np.ndarray) -> float:
        """One NLMS sweep over the batch in row order.

        Returns
        -------
        float
            Mean squared error on the batch before the sweep, in cost units squared.
        """
        index, weight, targets, loss_before = self._batch(features, targets)
        self._nlms_sweep(index, weight, targets)
        return loss_before


class GridApproximator(_TensorProductApproximator):
    """Multilinear interpolation of node values on a regular grid over the normalised box.

    With interpolation weights l_nj of sample n at node j, ``fit_step`` changes only the nodes
    the batch touches (2^5 per sample: property (ii)), by one of two rules:

    ``update="average"`` (default), a local averager (Gordon 1995):
        c_j += lr * (sum_n l_nj t_n / sum_n l_nj - c_j). New node values are convex
        combinations of old values and targets, so the target-to-value map is a max-norm
        non-expansion and value iteration with it converges. A single sample with lr = 1 sets
        its cell's nodes to the target (property (i) exact, the cell becomes flat). Targets at
        the nodes are fitted exactly; random samples are smoothed on the scale of one cell.
    ``update="nlms"``:
        the normalised-LMS sweep of the RBF network with the interpolation weights as basis. A
        single sample shifts its cell's nodes in proportion to their weights (property (i)
        exact, shape kept), and random samples of a smooth function converge without the
        averaging bias; the map is no longer a max-norm non-expansion.
    """

    kind = "grid"

    def __init__(self, settings: GridSettings, domain: Domain) -> None:
        super().__init__(settings, settings.points_per_axis, domain)
        self._inverse_spacing = [(count - 1) / 2.0 for count in settings.points_per_axis]

    def _axis_terms(self, axis: int, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        position = (z + 1.0) * self._inverse_spacing[axis]
        cell = np.clip(np.floor(position), 0, self._counts[axis] - 2).astype(np.int64)
        fraction = position - cell
        return np.stack([cell, cell + 1], axis=1), np.stack([1.0 - fraction, fraction], axis=1)

    def fit_step(self, features: np.ndarray, targets: np.ndarray) -> float:
        """Move touched nodes toward the batch targets by the configured ``update`` rule.

        Returns
        -------
        float
            Mean squared error on the batch before the update, in cost units squared.
        """
        index, weight, targets, loss_before = self._batch(features, targets)
        flat = self._coefficients.reshape(-1)
        if self.settings.update == "nlms":
            self._nlms_sweep(index, weight, targets)
            return loss_before
        total = np.bincount(index.ravel(), weight.ravel(), minlength=flat.size)
        weighted = np.bincount(index.ravel(), (weight * targets[:, None]).ravel(), minlength=flat.size)
        touched = np.flatnonzero(total > 0.0)
        flat[touched] += self._lr * (weighted[touched] / total[touched] - flat[touched])
        return loss_before


