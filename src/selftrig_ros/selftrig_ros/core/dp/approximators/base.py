"""The approximator protocol, feature normalisation, settings and parameter plumbing shared by every architecture."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Protocol, dataclass_transform, runtime_checkable

import numpy as np
import torch

from selftrig_ros.core.config import Domain
from selftrig_ros.core.errors import ConfigError, ConfigTypeError, InvalidInputError, ModelFileError, ShapeError
from selftrig_ros.core.validation import as_batch, finite_number

FEATURES = ("x1", "x2", "x3", "v_r", "w_r")
"""Column order of every feature array, shape (N, 5), float64 (metres, radians, m/s, rad/s)."""

_WIDTH = len(FEATURES)
_PREDICT_CHUNK = 2048  # rows per block: keeps the (rows, hidden) temporaries in cache


def tanh_layer(z: np.ndarray, weight_t: np.ndarray, bias: np.ndarray, output_weight: np.ndarray) -> np.ndarray:
    """tanh(z @ weight_t + bias) @ output_weight: (N, D) rows, (D, H), (H,), (H,) -> (N,) float64.

    Evaluated as sum(output_weight) - (2 / (exp(2 a) + 1)) @ output_weight, because
    tanh(a) = 1 - 2 / (exp(2 a) + 1) and numpy vectorises float64 ``exp`` on AVX2 but not float64
    ``tanh``: the hidden layer of a decision (144 x 100) takes half the time. It agrees with
    ``np.tanh`` to a few ulp of sum|output_weight|. Where exp overflows (a > 354), tanh(a) is 1
    in float64, which is what 2 / inf = 0 gives; where it underflows, 2 / 1 gives -1.
    """
    hidden = z @ weight_t
    hidden += bias
    hidden *= 2.0
    with np.errstate(over="ignore", under="ignore"):
        np.exp(hidden, out=hidden)
    hidden += 1.0
    np.divide(2.0, hidden, out=hidden)
    return output_weight.sum() - hidden @ output_weight


@runtime_checkable
class ValueApproximator(Protocol):
    """What value iteration, the policies and the checkpoint code need from an approximator."""

    kind: str

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Values V(features), (N, 5) -> (N,) float64."""

    def fit_step(self, features: np.ndarray, targets: np.ndarray) -> float:
        """One online update toward ``targets`` (N,); returns the batch MSE before the update."""

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Independent copies of the learned parameters."""

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        """Replace the learned parameters; mismatching keys or shapes raise ModelFileError."""

    def config(self) -> dict:
        """JSON-able constructor configuration, including ``kind`` and ``domain``."""

    def set_step_scale(self, scale: float) -> None:
        """Scale the fitting step size (lr) by ``scale`` in (0, 1]: value iteration decays it
        (a Robbins-Monro schedule) so that online fitting noise dies out."""
        ...

    def clone(self) -> "ValueApproximator":
        """An independent copy (parameters and optimiser state)."""


# --------------------------------------------------------------------------------------------
# Normalisation
# --------------------------------------------------------------------------------------------

def _domain_box(domain: Domain) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half width of the feature box of ``domain``, each (5,)."""
    low = np.array([-domain.x_half_width, -domain.x_half_width, -math.pi,
                    domain.v_r_range[0], domain.w_r_range[0]])
    high = np.array([domain.x_half_width, domain.x_half_width, math.pi,
                     domain.v_r_range[1], domain.w_r_range[1]])
    return 0.5 * (low + high), 0.5 * (high - low)


def clip_features(features: np.ndarray, domain: Domain) -> tuple[np.ndarray, int]:
    """Clip feature rows to the domain box.

    Parameters
    ----------
    features : (N, 5) or (5,) array
        Rows (x1 [m], x2 [m], x3 [rad], v_r [m/s], w_r [rad/s]).
    domain : Domain
        x1, x2 in [-x_half_width, x_half_width], x3 in [-pi, pi], v_r and w_r in their ranges.

    Returns
    -------
    clipped : (N, 5) float64
        A new array; rows inside the box are unchanged.
    n_clipped : int
        Number of rows that had at least one entry outside the box.
    """
    array = as_batch(features, _WIDTH, "features")
    centre, half = _domain_box(domain)
    clipped = np.clip(array, centre - half, centre + half)
    return clipped, int(np.count_nonzero((clipped != array).any(axis=1)))


class _Normaliser:
    """Maps feature rows to the normalised box [-1, 1]^5 and back (clipping outside rows).

    With ``position_scale`` s > 0 the positions are warped, z = asinh(x / s) / asinh(X / s):
    resolution is spent where the closed loop lives (|x| of a few s) instead of uniformly over
    C_x, while the whole of C_x still maps onto [-1, 1]. s = 0 keeps the linear map.
    """

    def __init__(self, domain: Domain, position_scale: float = 0.0) -> None:
        self.domain = domain
        self.centre, self.half = _domain_box(domain)
        self.inverse_half = 1.0 / self.half
        self.position_scale = float(position_scale)
        if self.position_scale > 0:
            self._warp = math.asinh(domain.x_half_width / self.position_scale)

    def normalise(self, features: np.ndarray) -> np.ndarray:
        """(N, 5) features -> (N, 5) float64 in [-1, 1]; validates shape and finiteness."""
        array = as_batch(features, _WIDTH, "features")
        z = (array - self.centre) * self.inverse_half
        if self.position_scale > 0:
            z[:, :2] = np.arcsinh(array[:, :2] / self.position_scale) / self._warp
        # np.clip costs several microseconds on one row; the ufunc pair does not.
        return np.minimum(np.maximum(z, -1.0, out=z), 1.0, out=z)

    def reference_inputs(self, w_hat: np.ndarray) -> np.ndarray:
        """The last two columns of :meth:`normalise` for one reference (v_r, w_r) (2,) -> (2,) in [-1, 1]."""
        z = (w_hat - self.centre[3:]) * self.inverse_half[3:]
        return np.minimum(np.maximum(z, -1.0, out=z), 1.0, out=z)

    def denormalise(self, z: np.ndarray) -> np.ndarray:
        """(N, 5) normalised coordinates -> feature rows."""
        features = self.centre + z * self.half
        if self.position_scale > 0:
            features[:, :2] = self.position_scale * np.sinh(z[:, :2] * self._warp)
        return features


def _as_targets(targets: np.ndarray, count: int) -> np.ndarray:
    """``targets`` as a finite float64 vector of length ``count`` (values, cost units)."""
    try:
        array = np.asarray(targets, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"targets must be numeric, got {targets!r}") from exc
    if array.shape != (count,):
        raise ShapeError(f"targets must have shape ({count},) to match the features, got {array.shape}")
    finite = np.isfinite(array)
    if not finite.all():
        index = int(np.flatnonzero(~finite)[0])
        raise InvalidInputError(f"targets has a non-finite entry at index {index}: {array[index]!r}")
    return array


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------

def _cost_range(value: Any) -> tuple[float, ...]:
    """``sampling_cost_range`` as () or (S_lo, S_hi) with 0 < S_lo < S_hi finite, else ConfigError."""
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)) or len(value) not in (0, 2):
        raise ConfigError(f"sampling_cost_range must be () or (S_lo, S_hi), got {value!r}")
    if not value:
        return ()
    low = finite_number("sampling_cost_range[0]", value[0], above=0)
    high = finite_number("sampling_cost_range[1]", value[1], above=0)
    if not low < high:
        raise ConfigError(f"sampling_cost_range needs S_lo < S_hi, got {value!r}")
    return (low, high)


def _log_cost_inputs(cost: np.ndarray, cost_range: tuple[float, ...]) -> np.ndarray:
    """log S of a sampling-cost column (N,) mapped affinely onto [-1, 1] over ``cost_range`` (clipped);
    InvalidInputError naming the row of a cost that is not > 0."""
    if not (cost > 0).all():
        row = int(np.flatnonzero(~(cost > 0))[0])
        raise InvalidInputError(f"sampling cost must be > 0, got {cost[row]!r} at row {row}")
    log_low, log_high = (math.log(v) for v in cost_range)
    return np.clip((2.0 * np.log(cost) - log_low - log_high) / (log_high - log_low), -1.0, 1.0)


def _check_reference_cost(width: int, sampling_cost: float | None) -> None:
    """ConfigError unless ``sampling_cost`` is given exactly when the features (width) hold S:
    the argument check of every ``at_reference``."""
    if (sampling_cost is not None) != (width > _WIDTH):
        raise ConfigError(f"a value on {width} features needs {'a' if width > _WIDTH else 'no'} sampling cost, "
                          f"got {sampling_cost!r}")


def _positive_int(name: str, value: Any, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigTypeError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise ConfigError(f"{name} must be >= {minimum}, got {value!r}")
    return int(value)


def _axis_counts(name: str, value: Any, minimum: int) -> tuple[int, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != _WIDTH:
        raise ConfigTypeError(f"{name} must be a list of {_WIDTH} integers (one per feature "
                              f"{', '.join(FEATURES)}), got {value!r}")
    return tuple(_positive_int(f"{name}[{FEATURES[i]}]", v, minimum) for i, v in enumerate(value))


def _domain_dict(domain: Domain) -> dict[str, Any]:
    return {key: list(value) if isinstance(value, tuple) else value
            for key, value in dataclasses.asdict(domain).items()}


@dataclass_transform(frozen_default=True, kw_only_default=True)
def _settings(cls: type) -> type:
    """Settings classes: frozen, keyword-only dataclasses (the decorator type checkers see as one)."""
    return dataclasses.dataclass(frozen=True, kw_only=True)(cls)


def _settings_from_config(cls: type, kind: str, options: Mapping[str, Any]):
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ConfigError(f"unknown {kind!r} approximator keys: {', '.join(map(str, unknown))} "
                          f"(known: kind, domain, {', '.join(sorted(known))})")
    return cls(**options)


def _config_dict(kind: str, settings, domain: Domain) -> dict[str, Any]:
    def listed(value: Any) -> Any:  # tuples (nested ones too) as the lists a JSON card reads back
        return [listed(item) for item in value] if isinstance(value, tuple) else value

    body = {key: listed(value) for key, value in dataclasses.asdict(settings).items()}
    return {"kind": kind, **body, "domain": _domain_dict(domain)}


# --------------------------------------------------------------------------------------------
# Shared parameter handling
# --------------------------------------------------------------------------------------------

def _check_state(kind: str, state: Mapping[str, torch.Tensor], shapes: Mapping[str, tuple[int, ...]]) -> None:
    """Raise ModelFileError unless ``state`` has exactly the keys and shapes in ``shapes``."""
    if not isinstance(state, Mapping):
        raise ModelFileError(f"{kind} state_dict must be a mapping of tensors, got {type(state).__name__}")
    missing = sorted(set(shapes) - set(state))
    unexpected = sorted(set(state) - set(shapes))
    if missing or unexpected:
        raise ModelFileError(f"{kind} state_dict keys do not match: missing {missing}, unexpected {unexpected}")
    for key, shape in shapes.items():
        tensor = state[key]
        if not isinstance(tensor, torch.Tensor):
            raise ModelFileError(f"{kind} state_dict[{key!r}] must be a tensor, got {type(tensor).__name__}")
        if tuple(tensor.shape) != tuple(shape):
            raise ModelFileError(f"{kind} state_dict[{key!r}] has shape {tuple(tensor.shape)}, "
                                 f"the configuration needs {tuple(shape)}")
        if not tensor.is_floating_point() or not bool(torch.isfinite(tensor).all()):
            raise ModelFileError(f"{kind} state_dict[{key!r}] must hold finite floating-point values")


def _step_scale(scale: float) -> float:
    if not (isinstance(scale, (int, float)) and 0.0 < scale <= 1.0):
        raise InvalidInputError(f"step scale must lie in (0, 1], got {scale!r}")
    return float(scale)


def _torch_generator(rng: np.random.Generator) -> torch.Generator:
    """A torch generator seeded from ``rng`` (consumes one draw)."""
    if not isinstance(rng, np.random.Generator):
        raise ConfigTypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return torch.Generator().manual_seed(int(rng.integers(0, 2**63 - 1)))


class _TorchParameters:
    """Protocol plumbing of the approximators whose parameters are named torch tensors
    (``self._params``) trained by one optimizer (``self._optimizer``, learning rate
    ``self.settings.lr``)."""

    kind: str
    settings: Any  # the approximator's settings dataclass (it has ``lr``)
    _params: dict[str, torch.Tensor]
    _optimizer: torch.optim.Optimizer
    _step_scale: float

    def _shapes(self) -> dict[str, tuple[int, ...]]:
        return {key: tuple(tensor.shape) for key, tensor in self._params.items()}

    def set_step_scale(self, scale: float) -> None:
        self._step_scale = _step_scale(scale)
        for group in self._optimizer.param_groups:
            group["lr"] = self.settings.lr * self._step_scale

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {key: tensor.detach().clone() for key, tensor in self._params.items()}

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        _check_state(self.kind, state, self._shapes())
        with torch.no_grad():
            for key, tensor in self._params.items():
                tensor.copy_(state[key])  # in place: the numpy views stay valid

    def _copy_training_state(self, copy) -> None:
        """Parameters, optimizer moments and step scale of ``self`` into ``copy`` (for clone)."""
        copy.load_state_dict(self.state_dict())
        # Optimizer.load_state_dict keeps the given moment tensors when dtype and device already
        # match, and Adam updates them in place: clone them so the copies stay independent.
        moments = self._optimizer.state_dict()
        copy._optimizer.load_state_dict({
            "state": {index: {name: value.clone() if isinstance(value, torch.Tensor) else value
                              for name, value in entry.items()}
                      for index, entry in moments["state"].items()},
            "param_groups": moments["param_groups"],
        })
        copy._step_scale = self._step_scale


