"""A solved grid value carried in a model file: a cost bank's far field (README, "Far from the loop")."""

from __future__ import annotations

from typing import TYPE_CHECKING, Mapping

import numpy as np
import torch

from selftrig_ros.core.config import Domain
from selftrig_ros.core.dp.approximators.base import (_WIDTH, _check_reference_cost, _check_state, _config_dict,
                                                  _settings, _step_scale)
from selftrig_ros.core.dp.grid import GridSpec, GridValueFunction
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.validation import as_batch

if TYPE_CHECKING:  # the module loads numba; at_reference imports it when called
    from selftrig_ros.core.dp.kernels import ReferenceValue


@_settings
class GridValueSettings:
    """Constructor configuration of :class:`GridValueApproximator`: the grid's
    :class:`~selftrig_ros.core.dp.grid.GridSpec` fields (nodes along x1, x2, x3; half width of
    the (x1, x2) box [m]; the asinh position scale [m] and the heading warp, 0 = uniform)."""

    shape: tuple = (25, 25, 24)
    half_width: float = 4.0
    position_scale: float = 0.3
    heading_scale: float = 2.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "shape", self.spec.shape)  # validated, as a tuple of ints

    @property
    def spec(self) -> GridSpec:
        return GridSpec(shape=tuple(self.shape), half_width=self.half_width, position_scale=self.position_scale,
                        heading_scale=self.heading_scale)


class GridValueApproximator:
    """V(f) = the multilinear interpolation of node values at the state of f (the reference
    columns are not inputs: the grid belongs to one segment model, like a polynomial member).

    The node values come from a solve (core.dp.reference_optimum.solve: the exact fixed point of
    the grid-discretised Bellman operator); :meth:`fit_step` refuses, because a gradient or
    least-squares step on a few states would break that fixed point. States beyond the box are
    clipped to it. Zero node values at construction.
    """

    kind = "grid_value"

    def __init__(self, settings: GridValueSettings, domain: Domain) -> None:
        self.settings = settings
        self.domain = domain
        self.spec = settings.spec
        self._params = {"values": torch.zeros(self.spec.size, dtype=torch.float64)}
        self._grid = GridValueFunction(self.spec, self._params["values"].numpy())
        self._packed: ReferenceValue | None = None  # at_reference's, until the values change

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Values at ``features`` (N, 5) -> (N,) float64, cost units."""
        return self._grid(as_batch(features, _WIDTH, "features"))

    def fit_step(self, features: np.ndarray, targets: np.ndarray) -> float:
        raise ConfigError("a grid_value holds a solved grid (core.dp.reference_optimum.solve); it is not fitted")

    def at_reference(self, w_hat: np.ndarray, sampling_cost: float | None = None) -> ReferenceValue:
        """:meth:`predict` for the compiled decision (core.dp.kernels): the axes and the node
        values, packed once per set of values. ``w_hat`` is not an input; no sampling cost is."""
        from selftrig_ros.core.dp import kernels  # numba: only deciding processes load it

        _check_reference_cost(_WIDTH, sampling_cost)
        packed = self._packed
        if packed is None:
            packed = self._packed = kernels.grid_member(self.spec.axes(), self.spec.half_width, self._grid.values)
        return packed

    def set_values(self, values: np.ndarray) -> None:
        """Replace the node values, (size,) finite floats in GridSpec.nodes order."""
        self.load_state_dict({"values": torch.as_tensor(np.asarray(values, dtype=np.float64).reshape(-1))})

    # -- protocol plumbing -----------------------------------------------------------------
    def state_dict(self) -> dict[str, torch.Tensor]:
        return {key: tensor.clone() for key, tensor in self._params.items()}

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        _check_state(self.kind, state, {key: tuple(tensor.shape) for key, tensor in self._params.items()})
        self._params["values"].copy_(state["values"])  # in place: the grid's numpy view stays valid
        self._packed = None

    def config(self) -> dict:
        return _config_dict(self.kind, self.settings, self.domain)

    def set_step_scale(self, scale: float) -> None:
        _step_scale(scale)

    def clone(self) -> "GridValueApproximator":
        copy = GridValueApproximator(self.settings, self.domain)
        copy.load_state_dict(self.state_dict())
        return copy
