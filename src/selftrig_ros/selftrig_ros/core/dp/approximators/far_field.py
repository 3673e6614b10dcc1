"""A single-S value network with a grid far field per reference (README, "Far from the loop")."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
import torch

from selftrig_ros.core.config import Domain
from selftrig_ros.core.dp.approximators.base import (_WIDTH, ValueApproximator, _config_dict, _settings,
                                                  _step_scale)
from selftrig_ros.core.dp.bellman import inside_region
from selftrig_ros.core.errors import ConfigError, ModelFileError
from selftrig_ros.core.validation import as_batch, finite_number

if TYPE_CHECKING:  # the module loads numba; at_reference imports it when called
    from selftrig_ros.core.dp.kernels import ReferenceValue


@_settings
class FarFieldSettings:
    """Constructor configuration of :class:`FarFieldApproximator`.

    ``near`` is the network's approximator configuration (any single-S kind: not ``cost_bank``,
    which has a far field of its own, nor ``far_field``); ``grids`` one ``grid_value``
    configuration per entry of ``references`` ((v_r, w_r) each: the segment the grid was solved
    for); ``near_region`` (position half width [m], heading half width [rad]) where the network
    decides. A decision outside it is made on the grid of the reference nearest to the
    transmitted one.
    """

    near: Any = None
    grids: tuple = ()
    references: tuple = ()
    near_region: tuple = (0.5, 1.6)

    def __post_init__(self) -> None:
        if not isinstance(self.near, Mapping) or self.near.get("kind") in (None, "cost_bank", FarFieldApproximator.kind):
            raise ConfigError(f"near must be the configuration of a single-S approximator, got {self.near!r}")
        if not isinstance(self.grids, (list, tuple)) or not self.grids:
            raise ConfigError(f"grids must list one grid_value configuration per reference, got {self.grids!r}")
        if any(not isinstance(grid, Mapping) or grid.get("kind") != "grid_value" for grid in self.grids):
            raise ConfigError(f"each grid must be a grid_value configuration, got {self.grids!r}")
        references = []
        for reference in self.references if isinstance(self.references, (list, tuple)) else [self.references]:
            if isinstance(reference, (str, bytes)) or not isinstance(reference, (list, tuple)) or len(reference) != 2:
                raise ConfigError(f"each reference must be (v_r, w_r), got {reference!r}")
            references.append(tuple(finite_number("reference entry", value) for value in reference))
        if len(references) != len(self.grids):
            raise ConfigError(f"need one reference per grid ({len(self.grids)}), got {len(references)}")
        object.__setattr__(self, "near", dict(self.near))
        object.__setattr__(self, "grids", tuple(dict(grid) for grid in self.grids))
        object.__setattr__(self, "references", tuple(references))
        object.__setattr__(self, "near_region", near_region_pair(self.near_region))


def near_region_pair(region: Any) -> tuple[float, float]:
    """A near region as (position half width [m], heading half width [rad]), both finite and > 0
    (ConfigError naming the value otherwise)."""
    if isinstance(region, (str, bytes)) or not isinstance(region, (list, tuple)) or len(region) != 2:
        raise ConfigError(f"a near region must be (position half width [m], heading half width [rad]), got {region!r}")
    return (finite_number("near region position half width", region[0], above=0),
            finite_number("near region heading half width", region[1], above=0))


class ReferenceGrids:
    """The far piece: at each row the grid of the reference nearest to its (v_r, w_r)."""

    def __init__(self, references: np.ndarray, grids: Sequence[ValueApproximator]) -> None:
        self.references = references
        self.grids = list(grids)

    def nearest(self, w_hat: np.ndarray) -> np.ndarray:
        """Index (N,) of the nearest reference to each (v_r, w_r) row (N, 2) (ties: the first)."""
        return np.argmin(((w_hat[:, None, :] - self.references[None, :, :]) ** 2).sum(axis=-1), axis=1)

    def predict(self, features: np.ndarray) -> np.ndarray:
        rows = as_batch(features, _WIDTH, "features")
        nearest = self.nearest(rows[:, 3:5])
        out = np.empty(rows.shape[0])
        for index, grid in enumerate(self.grids):
            chosen = nearest == index
            if chosen.any():
                out[chosen] = grid.predict(rows[chosen])
        return out

    def at_reference(self, w_hat: np.ndarray, sampling_cost: float | None = None) -> ReferenceValue:
        """The nearest grid's kernel: every successor of a decision has the decision's w_hat."""
        index = int(self.nearest(np.asarray(w_hat, dtype=np.float64).reshape(1, 2))[0])
        return self.grids[index].at_reference(w_hat, sampling_cost)  # type: ignore[attr-defined]


class FarFieldApproximator:
    """V(f) = near(f) where the state of f lies in the near region, else the nearest reference's grid.

    Assembled (``selftrig far-field``), not trained: :meth:`fit_step` refuses. A decision
    evaluates its Q curve on one piece, chosen by the decision state
    (core.dp.bellman.RegionalValue over :meth:`near_field` and :meth:`far_field`, which
    core.dp.value_iteration.with_baseline builds), so the pointwise :meth:`predict` is what
    plots and value gaps see.
    """

    kind = "far_field"
    has_far_field = True

    def __init__(self, settings: FarFieldSettings, domain: Domain, near: ValueApproximator,
                 grids: Sequence[ValueApproximator]) -> None:
        if len(grids) != len(settings.grids):
            raise ConfigError(f"a far field needs {len(settings.grids)} grids, got {len(grids)}")
        self.settings = settings
        self.domain = domain
        self.near = near
        self._far = ReferenceGrids(np.asarray(settings.references, dtype=np.float64), grids)

    def near_field(self) -> ValueApproximator:
        return self.near

    def far_field(self) -> ReferenceGrids:
        return self._far

    def near_region(self, sampling_cost: float | None = None) -> np.ndarray:
        """(position half width [m], heading half width [rad]) (2,) where the network decides."""
        return np.asarray(self.settings.near_region, dtype=np.float64)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Values (N,) at rows (N, 5), cost units: the piece of each row's own state."""
        rows = as_batch(features, _WIDTH, "features")
        inside = inside_region(rows[:, :3], self.near_region())
        out = np.empty(rows.shape[0])
        for piece, chosen in ((self.near.predict, inside), (self._far.predict, ~inside)):
            if chosen.any():
                out[chosen] = piece(rows[chosen])
        return out

    def at_reference(self, w_hat: np.ndarray, sampling_cost: float | None = None) -> ReferenceValue | None:
        return None  # the value switches with the state; near_field and far_field have kernels

    def fit_step(self, features: np.ndarray, targets: np.ndarray) -> float:
        raise ConfigError("a far_field network is assembled from a trained one and solved grids "
                          "(`selftrig far-field`); it is not trained itself")

    def _groups(self) -> dict[str, ValueApproximator]:
        return {"near": self.near, **{f"grid{index}": grid for index, grid in enumerate(self._far.grids)}}

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {f"{name}.{key}": tensor for name, part in self._groups().items()
                for key, tensor in part.state_dict().items()}

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        if not isinstance(state, Mapping):
            raise ModelFileError(f"far_field state_dict must be a mapping of tensors, got {type(state).__name__}")
        groups = self._groups()
        parts: dict[str, dict[str, torch.Tensor]] = {name: {} for name in groups}
        for key, tensor in state.items():
            head, _, rest = str(key).partition(".")
            if head not in groups or not rest:
                raise ModelFileError(f"far_field state_dict key {key!r} names no part (near, grid0 ... "
                                     f"grid{len(self._far.grids) - 1})")
            parts[head][rest] = tensor
        for name, part in groups.items():
            part.load_state_dict(parts[name])

    def config(self) -> dict:
        return _config_dict(self.kind, self.settings, self.domain)

    def set_step_scale(self, scale: float) -> None:
        _step_scale(scale)

    def clone(self) -> "FarFieldApproximator":
        return FarFieldApproximator(self.settings, self.domain, self.near.clone(),
                                    [grid.clone() for grid in self._far.grids])
