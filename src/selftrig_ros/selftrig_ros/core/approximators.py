"""Value-function approximation architectures behind one small protocol (paper Sec. III-D).

The paper advocates no architecture; the user picks one by configuration:

``"mlp"``
    The paper's multilayer perceptron: 5 -> ``hidden`` (tanh) -> 1, trained online by a few Adam
    steps per batch (Remark 3). An *expansion* approximator: an update changes it everywhere.
``"rbf"``
    Normalised Gaussian radial-basis network: centres on a regular grid in the normalised box,
    widths tied to the spacing, kernels truncated so every update is local; weights fitted by
    normalised LMS (Kaczmarz sweeps over the batch).
``"grid"``
    Multilinear interpolation on a regular grid: a local averager in Gordon's sense (a
    *contraction* approximator); an update moves node values toward the interpolation-weighted
    average of the targets.
``"quadratic_residual"``
    A quadratic form in (x1, x2, sin x3, 1 - cos x3) plus a small tanh MLP multiplied by a
    compactly supported window around the origin: outside the window the value is exactly the
    quadratic (the far field cannot drift by extrapolation), inside it the network resolves the
    bowl where the closed loop lives (docs/vi_tradeoff.md, item 8).

Features are rows ``(x1, x2, x3, v_r, w_r)`` (see :data:`FEATURES`). Every approximator maps
them into the normalised box [-1, 1]^5 of a :class:`~selftrig_ros.core.config.Domain` (x1, x2 by
``x_half_width``, x3 by pi, v_r and w_r affinely over their ranges) and clips outside states to
the box; callers that must count such states use :func:`clip_features`.

:func:`desired_properties` measures the paper's Desired Properties (i)-(iii) for one update.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Protocol, runtime_checkable

import numpy as np
import torch

from selftrig_ros.core.config import Domain, from_mapping
from selftrig_ros.core.errors import ConfigError, ConfigTypeError, InvalidInputError, ModelFileError, ShapeError
from selftrig_ros.core.validation import as_batch

FEATURES = ("x1", "x2", "x3", "v_r", "w_r")
"""Column order of every feature array, shape (N, 5), float64 (metres, radians, m/s, rad/s)."""

_WIDTH = len(FEATURES)
_PREDICT_CHUNK = 2048  # rows per block: keeps the (rows, hidden) temporaries in cache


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
    low = _finite_float("sampling_cost_range[0]", value[0], positive=True)
    high = _finite_float("sampling_cost_range[1]", value[1], positive=True)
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


def _positive_int(name: str, value: Any, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigTypeError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise ConfigError(f"{name} must be >= {minimum}, got {value!r}")
    return int(value)


def _finite_float(name: str, value: Any, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigTypeError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value) or (positive and value <= 0):
        raise ConfigError(f"{name} must be a finite number{' > 0' if positive else ''}, got {value!r}")
    return float(value)


def _axis_counts(name: str, value: Any, minimum: int) -> tuple[int, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != _WIDTH:
        raise ConfigTypeError(f"{name} must be a list of {_WIDTH} integers (one per feature "
                              f"{', '.join(FEATURES)}), got {value!r}")
    return tuple(_positive_int(f"{name}[{FEATURES[i]}]", v, minimum) for i, v in enumerate(value))


def _domain_dict(domain: Domain) -> dict[str, Any]:
    return {key: list(value) if isinstance(value, tuple) else value
            for key, value in dataclasses.asdict(domain).items()}


_settings = dataclasses.dataclass(frozen=True, kw_only=True)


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
        _finite_float("lr", self.lr, positive=True)
        _positive_int("steps_per_fit", self.steps_per_fit)
        _finite_float("output_offset", self.output_offset)
        _finite_float("output_scale", self.output_scale, positive=True)
        _finite_float("position_scale", self.position_scale)
        if self.position_scale < 0:
            raise ConfigError(f"position_scale must be >= 0 (0 = linear inputs), got {self.position_scale!r}")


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
        _finite_float("width", self.width, positive=True)
        _finite_float("support_sigmas", self.support_sigmas, positive=True)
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
        _finite_float("initial_value", self.initial_value)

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
        _finite_float("initial_value", self.initial_value)


@_settings
class QuadraticResidualSettings:
    """Constructor configuration of :class:`QuadraticResidualApproximator`.

    ``window_radius`` [m] and ``window_heading`` [rad] are the semi-axes of the window in which
    the residual network acts (it is exactly zero beyond them). ``residual_scale`` [cost units]
    multiplies the network's raw output. ``initial_value`` [cost units] is the constant of the
    quadratic at construction (the initial function is ``initial_value + |phi|^2`` with the
    residual zero). ``lr`` is Adam's step size and ``steps_per_fit`` the full-batch Adam steps per
    :meth:`QuadraticResidualApproximator.fit_step`. ``relative_scale`` [cost units] > 0 weights
    each row's squared error by 1 / max(|target| / relative_scale, 1)^2 (errors count relative to
    the target beyond it, so the far field does not dominate the fit); 0 = plain mean squared error.
    ``segments`` () = one quadratic for every reference; otherwise (v_r [m/s], w_r [rad/s])
    points, one quadratic each, and every row uses the one of the point nearest its (v_r, w_r)
    (distance normalised by the domain's reference box). Within a Bellman backup w_hat does not
    change, so the values at two references far apart are two separate problems: the far field of
    each segment the robot is sent is its own bowl, while the residual network (which sees v_r,
    w_r) is shared. ``reference_slopes`` makes each quadratic's coefficients affine in the
    reference's offset from its segment point, d = (v_r - v_k, w_r - w_k) [m/s, rad/s]:
    c + c_d'd, b + B_d d, L + d_v L_v + d_w L_w. The transmitted reference is the segment's
    nominal value plus disturbance and sensor noise (+-0.3 in the case study), and tau_max, the
    floor and the bowl's curvature all move with it; a quadratic fixed per segment fits the
    average far field and leaves the window's edge to a residual that vanishes there.
    """

    hidden: int = 64
    window_radius: float = 1.2
    window_heading: float = 1.2
    residual_scale: float = 1.0
    initial_value: float = 0.0
    lr: float = 3e-3
    steps_per_fit: int = 100
    relative_scale: float = 0.0
    segments: tuple = ()
    reference_slopes: bool = False
    sampling_cost_range: tuple = ()
    """() = a value for one sampling cost (features (N, 5)); (S_lo, S_hi) = conditioned on S:
    features (N, 6), the sixth column S. The residual network gets log S mapped onto [-1, 1] as a
    sixth input, and each segment's quadratic is interpolated linearly in log S between
    ``cost_knots`` log-uniform knots (one quadratic per knot; a convex combination of positive
    semi-definite bowls is one)."""
    cost_knots: int = 5

    def __post_init__(self) -> None:
        _positive_int("hidden", self.hidden)
        object.__setattr__(self, "sampling_cost_range", _cost_range(self.sampling_cost_range))
        _positive_int("cost_knots", self.cost_knots, 2 if self.sampling_cost_range else 1)
        if isinstance(self.segments, (str, bytes)) or not isinstance(self.segments, (list, tuple)):
            raise ConfigError(f"segments must be a list of (v_r, w_r) pairs, got {self.segments!r}")
        points = []
        for point in self.segments:
            if isinstance(point, (str, bytes)) or not isinstance(point, (list, tuple)) or len(point) != 2:
                raise ConfigError(f"segments must be (v_r, w_r) pairs, got {point!r}")
            points.append(tuple(_finite_float("segments entry", value) for value in point))
        if len(set(points)) != len(points):
            raise ConfigError(f"segments must be distinct, got {self.segments!r}")
        object.__setattr__(self, "segments", tuple(points))
        if not isinstance(self.reference_slopes, bool):
            raise ConfigError(f"reference_slopes must be true or false, got {self.reference_slopes!r}")
        _finite_float("window_radius", self.window_radius, positive=True)
        _finite_float("window_heading", self.window_heading, positive=True)
        if self.window_heading > math.pi:
            raise ConfigError(f"window_heading must lie in (0, pi], got {self.window_heading!r}")
        _finite_float("residual_scale", self.residual_scale, positive=True)
        _finite_float("initial_value", self.initial_value)
        _finite_float("lr", self.lr, positive=True)
        _positive_int("steps_per_fit", self.steps_per_fit)
        _finite_float("relative_scale", self.relative_scale)
        if self.relative_scale < 0:
            raise ConfigError(f"relative_scale must be >= 0 (0 = plain squared error), got {self.relative_scale!r}")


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


# --------------------------------------------------------------------------------------------
# MLP
# --------------------------------------------------------------------------------------------

class _TorchParameters:
    """Protocol plumbing of the approximators whose parameters are named torch tensors
    (``self._params``) trained by one optimizer (``self._optimizer``, learning rate
    ``self.settings.lr``)."""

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
        return np.tanh(z @ self._w1_t + self._b1) @ self._w2 + self._b2[0]

    def _inputs(self, features: np.ndarray) -> np.ndarray:
        """Normalised net inputs (N, width) of feature rows (N, 5), or (N, 6) when conditioned."""
        if self.width == _WIDTH:
            return self._normaliser.normalise(features)
        array = as_batch(features, self.width, "features (x1, x2, x3, v_r, w_r, sampling cost)")
        z_cost = _log_cost_inputs(array[:, _WIDTH], self.settings.sampling_cost_range)
        return np.column_stack([self._normaliser.normalise(array[:, :_WIDTH]), z_cost])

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
        copy = type(self)(self.settings, self._normaliser.domain)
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
        z = self._normaliser.normalise(features)
        targets = _as_targets(targets, z.shape[0])
        flat = self._coefficients.reshape(-1)
        index, weight = self._basis(z)
        loss_before = float(np.mean((np.einsum("nm,nm->n", flat[index], weight) - targets) ** 2))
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
        z = self._normaliser.normalise(features)
        targets = _as_targets(targets, z.shape[0])
        flat = self._coefficients.reshape(-1)
        index, weight = self._basis(z)
        loss_before = float(np.mean((np.einsum("nm,nm->n", flat[index], weight) - targets) ** 2))
        if self.settings.update == "nlms":
            self._nlms_sweep(index, weight, targets)
            return loss_before
        total = np.bincount(index.ravel(), weight.ravel(), minlength=flat.size)
        weighted = np.bincount(index.ravel(), (weight * targets[:, None]).ravel(), minlength=flat.size)
        touched = np.flatnonzero(total > 0.0)
        flat[touched] += self._lr * (weighted[touched] / total[touched] - flat[touched])
        return loss_before


# --------------------------------------------------------------------------------------------
# Quadratic far field plus a windowed residual network
# --------------------------------------------------------------------------------------------

_QUADRATIC_WIDTH = 4
_TRIANGLE = np.triu_indices(_QUADRATIC_WIDTH)


def quadratic_features(features: np.ndarray) -> np.ndarray:
    """phi(x) = (x1, x2, sin x3, 1 - cos x3), (N, 5) feature rows -> (N, 4): smooth and 2 pi-periodic in x3."""
    x3 = features[:, 2]
    return np.stack([features[:, 0], features[:, 1], np.sin(x3), 1.0 - np.cos(x3)], axis=1)


class QuadraticResidualApproximator(_TorchParameters):
    """V(f) = c + b'phi + phi' L L' phi + g(x) * scale * (w2 tanh(W1 z + b1) + b2).

    phi = :func:`quadratic_features` (4,), L lower triangular (so L L' is positive
    semi-definite and the far field is a bowl), g(x) = max(0, 1 - d^2)^3 with
    d^2 = (x1^2 + x2^2) / rho^2 + 2 (1 - cos x3) / rho3^2 (rho = ``window_radius`` [m],
    rho3 = ``window_heading`` [rad]): a C^2 window that is exactly zero for d >= 1, so there the
    value *is* the quadratic. The residual's inputs are z = (x1 / rho, x2 / rho,
    sin x3 / sin(min(rho3, pi / 2)), v_r, w_r normalised onto [-1, 1] by the domain, and with
    ``sampling_cost_range`` log S normalised onto [-1, 1]).

    (c, b, L) are per segment (``segments``: the quadratic of the nearest one; without segments
    one quadratic serves every reference) and, conditioned on S, per cost knot: the quadratic at
    S is the hat-function interpolation in log S of the two neighbouring knots' quadratics.
    Feature rows are clipped to the domain box first, like every approximator here.

    Training: :meth:`fit_step` takes ``steps_per_fit`` full-batch Adam steps on all parameters
    (moments persist across calls and are copied by :meth:`clone`, not saved by
    :meth:`state_dict`); :meth:`fit_quadratic` solves for the quadratics alone by weighted
    least squares (a warm start, e.g. from a policy evaluation), leaving the residual unchanged.
    float64 throughout; ``predict`` runs in numpy on views of the torch parameters.
    """

    kind = "quadratic_residual"

    def __init__(self, settings: QuadraticResidualSettings, domain: Domain, generator: torch.Generator) -> None:
        self.settings = settings
        self.domain = domain
        self._centre, self._half = _domain_box(domain)
        self.width = _WIDTH + (1 if settings.sampling_cost_range else 0)
        hidden = settings.hidden
        self._heading_input = 1.0 / math.sin(min(settings.window_heading, 0.5 * math.pi))

        def uniform(shape: tuple[int, ...], fan_in: int) -> torch.Tensor:
            bound = 1.0 / math.sqrt(fan_in)
            return torch.empty(shape, dtype=torch.float64).uniform_(-bound, bound, generator=generator)

        segments = max(1, len(settings.segments))
        knots = settings.cost_knots if settings.sampling_cost_range else 1
        points = np.asarray(settings.segments, dtype=np.float64).reshape(-1, 2)
        self._segments = (points - self._centre[3:]) / self._half[3:]
        # Where each quadratic's reference offset d is measured from (the domain's centre without segments).
        self._origins = points if points.shape[0] else self._centre[None, 3:].copy()
        self._knots = np.linspace(-1.0, 1.0, knots)
        width = _QUADRATIC_WIDTH
        self._params = {
            "quadratic.constant": torch.full((segments, knots), float(settings.initial_value), dtype=torch.float64),
            "quadratic.linear": torch.zeros((segments, knots, width), dtype=torch.float64),
            "quadratic.cholesky": torch.eye(width, dtype=torch.float64).repeat(segments, knots, 1, 1),
            **({"quadratic.constant_slope": torch.zeros((segments, knots, 2), dtype=torch.float64),
                "quadratic.linear_slope": torch.zeros((segments, knots, 2, width), dtype=torch.float64),
                "quadratic.cholesky_slope": torch.zeros((segments, knots, 2, width, width), dtype=torch.float64)}
               if settings.reference_slopes else {}),
            "residual.hidden.weight": uniform((hidden, self.width), self.width),
            "residual.hidden.bias": uniform((hidden,), self.width),
            # Zero output weights: the initial function is the quadratic, the window adds nothing.
            "residual.output.weight": torch.zeros((1, hidden), dtype=torch.float64),
            "residual.output.bias": torch.zeros((1,), dtype=torch.float64),
        }
        for tensor in self._params.values():
            tensor.requires_grad_(True)
        self._optimizer = torch.optim.Adam(list(self._params.values()), lr=settings.lr)
        self._step_scale = 1.0
        self._views = {key: tensor.detach().numpy() for key, tensor in self._params.items()}

    # -- shared pieces ---------------------------------------------------------------------
    def _clipped(self, features: np.ndarray) -> np.ndarray:
        """Rows (N, width) with (x, w_hat) clipped to the domain box; the cost column is checked by _terms."""
        name = "features" if self.width == _WIDTH else "features (x1, x2, x3, v_r, w_r, sampling cost)"
        array = as_batch(features, self.width, name).copy()
        array[:, :_WIDTH] = np.minimum(np.maximum(array[:, :_WIDTH], self._centre - self._half), self._centre + self._half)
        return array

    def _terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Of clipped rows: window g (N,), residual inputs z (N, width), phi (N, 4), segment (N,),
        knot weights h (N, knots) (rows summing to 1)."""
        rho, rho3 = self.settings.window_radius, self.settings.window_heading
        d2 = (x[:, 0] ** 2 + x[:, 1] ** 2) / rho ** 2 + 2.0 * (1.0 - np.cos(x[:, 2])) / rho3 ** 2
        window = np.maximum(1.0 - d2, 0.0) ** 3
        z = np.empty_like(x)
        z[:, :2] = x[:, :2] / rho
        z[:, 2] = np.sin(x[:, 2]) * self._heading_input
        z[:, 3:_WIDTH] = (x[:, 3:_WIDTH] - self._centre[3:]) / self._half[3:]
        if self.width == _WIDTH:
            weights = np.ones((x.shape[0], 1))
        else:
            z[:, _WIDTH] = _log_cost_inputs(x[:, _WIDTH], self.settings.sampling_cost_range)
            spacing = self._knots[1] - self._knots[0]
            weights = np.maximum(1.0 - np.abs(z[:, _WIDTH, None] - self._knots[None]) / spacing, 0.0)
        return window, z, quadratic_features(x), self.segment_of(x), weights

    def _offsets(self, x: np.ndarray, segment: np.ndarray) -> np.ndarray:
        """Reference offsets d (N, 2) of clipped rows from their quadratic's segment point."""
        return x[:, 3:_WIDTH] - self._origins[segment]

    def segment_of(self, features: np.ndarray) -> np.ndarray:
        """Index (N,) of the quadratic each clipped row uses: its nearest segment (all 0 without segments)."""
        if self._segments.shape[0] == 0:
            return np.zeros(features.shape[0], dtype=np.int64)
        z = (features[:, 3:_WIDTH] - self._centre[3:]) / self._half[3:]
        return np.argmin(((z[:, None, :] - self._segments[None]) ** 2).sum(axis=2), axis=1)

    def quadratic(self, features: np.ndarray) -> np.ndarray:
        """The quadratic part alone at ``features`` (N, width) -> (N,), cost units (the value beyond the window)."""
        x = self._clipped(features)
        _window, _z, phi, segment, weights = self._terms(x)
        return self._quadratic(phi, segment, weights, self._offsets(x, segment))

    def _segment_rows(self, segment: np.ndarray):
        """(segment index, row selector) pairs: a slice for a single quadratic, masks otherwise."""
        if self._params["quadratic.constant"].shape[0] == 1:
            return [(0, slice(None))]
        return [(index, segment == index) for index in np.unique(segment)]

    def _quadratic(self, phi, segment, weights, offsets, *, p=None):
        """The quadratic part (N,) of rows with features phi (N, 4), their segment (N,), knot
        weights (N, knots) and reference offsets (N, 2): numpy on the parameter views, or torch
        (differentiable) when ``p`` holds the parameter tensors and the arrays are tensors."""
        # One matrix product per (segment, knot) instead of gathering a factor per row: predict
        # runs on every successor of a Bellman backup (hundreds of thousands of rows).
        numpy = p is None
        p = self._views if numpy else p
        tril = np.tril if numpy else torch.tril
        slopes = self.settings.reference_slopes
        out = np.zeros(phi.shape[0]) if numpy else torch.zeros(phi.shape[0], dtype=torch.float64)
        for index, rows in (self._segment_rows(segment) if numpy else segment):
            block = phi[rows]
            d = offsets[rows] if slopes else None
            for knot in range(self._knots.shape[0]):
                constant = p["quadratic.constant"][index, knot]
                linear = block @ p["quadratic.linear"][index, knot]
                image = block @ tril(p["quadratic.cholesky"][index, knot])
                if slopes:
                    constant = constant + d @ p["quadratic.constant_slope"][index, knot]
                    linear = linear + ((block @ p["quadratic.linear_slope"][index, knot].T) * d).sum(1)
                    for axis in range(2):
                        image = image + d[:, axis:axis + 1] * (block @ tril(p["quadratic.cholesky_slope"][index, knot, axis]))
                value = weights[rows, knot] * (constant + linear + (image ** 2).sum(1))
                if numpy:
                    out[rows] += value
                else:
                    out = out.index_add(0, rows, value)
        return out

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Values at ``features`` (N, width) -> (N,) float64, cost units."""
        x = self._clipped(features)
        out = np.empty(x.shape[0])
        v = self._views
        for start in range(0, x.shape[0], _PREDICT_CHUNK):
            rows = x[start:start + _PREDICT_CHUNK]
            window, z, phi, segment, weights = self._terms(rows)
            block = self._quadratic(phi, segment, weights, self._offsets(rows, segment))
            inside = np.flatnonzero(window > 0)  # beyond the window the value is the quadratic exactly
            raw = np.tanh(z[inside] @ v["residual.hidden.weight"].T + v["residual.hidden.bias"]) @ v["residual.output.weight"][0]
            block[inside] += window[inside] * self.settings.residual_scale * (raw + v["residual.output.bias"][0])
            out[start:start + _PREDICT_CHUNK] = block
        return out

    def _weights(self, targets: np.ndarray) -> np.ndarray:
        if self.settings.relative_scale == 0:
            return np.ones_like(targets)
        return 1.0 / np.maximum(np.abs(targets) / self.settings.relative_scale, 1.0) ** 2

    def fit_step(self, features: np.ndarray, targets: np.ndarray) -> float:
        """``steps_per_fit`` full-batch Adam steps on the (weighted) squared error.

        Returns
        -------
        float
            Mean (weighted, with ``relative_scale`` > 0) squared error on the batch before the
            first step, cost units squared.
        """
        x = self._clipped(features)
        target_array = _as_targets(targets, x.shape[0])
        window, z, phi, segment, knot_weights = self._terms(x)
        groups = [(index, torch.from_numpy(np.arange(x.shape[0])[rows]))
                  for index, rows in self._segment_rows(segment)]
        offsets = torch.from_numpy(self._offsets(x, segment))
        window, z, phi, knot_weights = (torch.from_numpy(a) for a in (window, z, phi, knot_weights))
        target = torch.from_numpy(target_array)
        weights = torch.from_numpy(self._weights(target_array))
        p = self._params
        scale = self.settings.residual_scale
        loss_before = math.nan
        for step in range(self.settings.steps_per_fit):
            self._optimizer.zero_grad(set_to_none=True)
            quadratic = self._quadratic(phi, groups, knot_weights, offsets, p=p)
            hidden = torch.tanh(torch.addmm(p["residual.hidden.bias"], z, p["residual.hidden.weight"].T))
            raw = torch.addmm(p["residual.output.bias"], hidden, p["residual.output.weight"].T)[:, 0]
            loss = torch.mean(weights * (quadratic + window * scale * raw - target) ** 2)
            if step == 0:
                loss_before = float(loss.detach())
            loss.backward()
            self._optimizer.step()
        return loss_before

    def fit_quadratic(self, features: np.ndarray, targets: np.ndarray) -> float:
        """Set (c, b, L) to the weighted least-squares quadratics of ``targets`` minus the residual.

        Each segment's quadratics are fitted to its own rows (one linear solve over all its cost
        knots: the knot weights multiply the design); a segment without rows, and a knot no row
        weights, keep theirs. Each fitted symmetric matrix is projected onto the positive
        semi-definite cone (eigenvalues floored at 1e-9) before its Cholesky factor is stored. With ``reference_slopes`` the unknowns are affine in the
        reference offset d; c and b take their fitted slopes exactly, L the first-order change of
        the Cholesky factor under the fitted matrix slope (exact to first order in d).

        Parameters
        ----------
        features : (N, width) rows; targets : (N,) cost units. Every segment with rows needs at
            least 15 per cost knot (the unknowns; the solve needs 45 per knot with slopes).

        Returns
        -------
        float
            Smallest eigenvalue of the fitted matrices before the projection (< 0: it was active).
        """
        x = self._clipped(features)
        target_array = _as_targets(targets, x.shape[0])
        _window, _z, phi, segment, knot_weights = self._terms(x)
        knots = self._knots.shape[0]
        counts = np.bincount(segment, minlength=self._params["quadratic.constant"].shape[0])
        if (counts[counts > 0] < 15 * knots).any():
            raise ShapeError(f"fit_quadratic needs at least {15 * knots} rows (the unknowns) per segment, "
                             f"got {counts.tolist()}")
        with torch.no_grad():
            saved = {key: tensor.clone() for key, tensor in self._params.items() if key.startswith("quadratic")}
            for key in saved:
                self._params[key].zero_()
            residual = self.predict(x)  # the quadratic is zero now
            for key, tensor in saved.items():
                self._params[key].copy_(tensor)
        first, second = _TRIANGLE
        products = phi[:, first] * phi[:, second] * np.where(first == second, 1.0, 2.0)
        base = np.column_stack([np.ones(x.shape[0]), phi, products])  # (N, 15)
        if self.settings.reference_slopes:  # coefficients affine in the offset d: base, base d_v, base d_w
            offsets = self._offsets(x, segment)
            base = np.column_stack([base, base * offsets[:, :1], base * offsets[:, 1:]])
        design = (knot_weights[:, :, None] * base[:, None, :]).reshape(x.shape[0], -1)
        root = np.sqrt(self._weights(target_array))
        smallest = math.inf
        parts = 3 if self.settings.reference_slopes else 1
        for index in np.flatnonzero(counts):
            rows = segment == index
            solution = np.linalg.lstsq(design[rows] * root[rows, None], (target_array[rows] - residual[rows]) * root[rows],
                                       rcond=None)[0].reshape(knots, parts, -1)
            for knot in np.flatnonzero(knot_weights[rows].sum(axis=0) > 0):
                coefficients = [self._coefficients(part) for part in solution[knot]]
                (constant, linear, matrix), slopes = coefficients[0], coefficients[1:]
                eigenvalues, vectors = np.linalg.eigh(matrix)
                factor = np.linalg.cholesky((vectors * np.maximum(eigenvalues, 1e-9)) @ vectors.T)
                smallest = min(smallest, float(eigenvalues.min()))
                with torch.no_grad():
                    self._params["quadratic.constant"][index, knot] = constant
                    self._params["quadratic.linear"][index, knot] = torch.from_numpy(linear)
                    self._params["quadratic.cholesky"][index, knot] = torch.from_numpy(factor)
                    for axis, (slope_constant, slope_linear, _slope_matrix) in enumerate(slopes):
                        self._params["quadratic.constant_slope"][index, knot, axis] = slope_constant
                        self._params["quadratic.linear_slope"][index, knot, axis] = torch.from_numpy(slope_linear)
                        # The factor's own slope is left to fit_step: the first-order change of a
                        # Cholesky factor, L Phi(L^-1 dM L^-T), blows up where the fitted bowl is
                        # nearly flat in a direction (measured: values of 1e15 within 30 solves).
                        self._params["quadratic.cholesky_slope"][index, knot, axis] = 0.0
        return smallest

    @staticmethod
    def _coefficients(part: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(c, b (4,), symmetric M (4, 4)) of 15 least-squares unknowns (1, phi, upper triangle of M)."""
        matrix = np.zeros((_QUADRATIC_WIDTH, _QUADRATIC_WIDTH))
        matrix[_TRIANGLE] = part[1 + _QUADRATIC_WIDTH:]
        return float(part[0]), part[1:1 + _QUADRATIC_WIDTH].copy(), matrix + np.triu(matrix, 1).T

    # -- protocol plumbing -----------------------------------------------------------------
    def config(self) -> dict:
        return _config_dict(self.kind, self.settings, self.domain)

    def clone(self) -> "QuadraticResidualApproximator":
        copy = QuadraticResidualApproximator(self.settings, self.domain, torch.Generator().manual_seed(0))
        self._copy_training_state(copy)
        return copy


# --------------------------------------------------------------------------------------------
# Factory
# --------------------------------------------------------------------------------------------

_KINDS = {"mlp": MLPSettings, "rbf": RBFSettings, "grid": GridSettings,
          "quadratic_residual": QuadraticResidualSettings}


def make_approximator(config: Mapping, *, domain: Domain, rng: np.random.Generator) -> ValueApproximator:
    """Build an approximator from ``{"kind": "mlp" | "rbf" | "grid" | "quadratic_residual", ...}``.

    Parameters
    ----------
    config : mapping
        ``kind`` plus the keys of :class:`MLPSettings`, :class:`RBFSettings`,
        :class:`GridSettings` or :class:`QuadraticResidualSettings` (missing keys take their
        defaults). A ``domain`` entry, as written
        by ``config()``, is accepted when it equals ``domain``.
    domain : Domain
        Normalisation box of the features.
    rng : numpy.random.Generator
        Seeds the MLP's (and the quadratic-residual network's hidden layer's) initialisation
        (one draw); the local architectures start at
        ``initial_value`` and draw nothing.

    Raises
    ------
    ConfigError
        Unknown kind, unknown keys (named), invalid values, or a ``domain`` entry that differs.
    ConfigTypeError
        ``config`` is not a mapping or a value has the wrong type.
    """
    if not isinstance(config, Mapping):
        raise ConfigTypeError(f"approximator configuration must be a mapping, got {type(config).__name__}")
    if not isinstance(domain, Domain):
        raise ConfigTypeError(f"domain must be a Domain, got {type(domain).__name__}")
    options = dict(config)
    kind = options.pop("kind", None)
    if kind not in _KINDS:
        raise ConfigError(f"approximator kind must be one of {', '.join(_KINDS)}, got {kind!r}")
    if "domain" in options:
        stated = from_mapping(Domain, options.pop("domain"))
        if stated != domain:
            raise ConfigError(f"approximator config domain {stated} differs from the given domain {domain}")
    settings = _settings_from_config(_KINDS[kind], kind, options)
    if kind == "mlp":
        return MLPApproximator(settings, domain, _torch_generator(rng))
    if kind == "quadratic_residual":
        return QuadraticResidualApproximator(settings, domain, _torch_generator(rng))
    return (RBFApproximator if kind == "rbf" else GridApproximator)(settings, domain)


# --------------------------------------------------------------------------------------------
# Desired Properties (paper Sec. III-D)
# --------------------------------------------------------------------------------------------

def _overshoot(values: np.ndarray) -> float:
    """How far values[0..-1] leave the interval spanned by their two ends (>= 0)."""
    low, high = min(values[0], values[-1]), max(values[0], values[-1])
    return float(max(0.0, values.max() - high, low - values.min()))


def desired_properties(
    before: ValueApproximator,
    after: ValueApproximator,
    point: np.ndarray,
    target: float,
    *,
    domain: Domain,
    rng: np.random.Generator,
    n_directions: int = 16,
    n_samples: int = 4096,
    n_segment_points: int = 65,
    tol: float | None = None,
) -> dict:
    """Measure Desired Properties (i)-(iii) of one update ``before`` -> ``after`` fitted at ``point``.

    All distances are Euclidean in the normalised box [-1, 1]^5 (diameter 2 sqrt(5) ~ 4.47).
    The change is D(x) = after(x) - before(x); a change counts where |D| > ``tol``
    (default: 1e-3 |D(x')|, floored at 1e-12 max(1, |target|), i.e. changes below 0.1 % of the
    update at x' count as none).

    Parameters
    ----------
    before, after : ValueApproximator
        V^i and V^{i+1} (same domain).
    point : (5,) array
        The updated state x' (features; clipped to the domain).
    target : float
        (M V^i)(x'), the value fitted at x'.
    rng : numpy.random.Generator
        Draws the Monte-Carlo sample and the segment directions.
    n_directions : int
        Random directions (uniform on the sphere) of segments from x' to the domain boundary.
    n_samples : int
        Uniform Monte-Carlo points in the domain for the support fraction.
    n_segment_points : int
        Evenly spaced points per segment, x' included.

    Returns
    -------
    dict
        ``accuracy`` (i): |after(x') - target|; ``accuracy_before``: |before(x') - target|;
        ``change_at_point``: D(x'); ``tol``;
        ``support_fraction`` (ii): fraction of the Monte-Carlo points with |D| > tol (an
        estimate of the changed share of the domain volume); ``support_radius_mc``: largest
        distance from x' of such a point (0 if none);
        ``support_radius``: largest, over directions, distance from x' to c, the first segment
        point after the last one with |D| > tol (the support boundary along that direction, or
        the domain boundary); ``support_reaches_boundary``: fraction of directions along which
        |D| > tol still holds at the domain boundary;
        ``overshoot`` (iii), literal eq. (14): max over directions of how far after() on the
        segment [x', c] leaves [min, max] of after(x') and after(c), cost units;
        ``change_overshoot``: the same for D (isolates the update from the shape of before());
        ``overshoot_relative``, ``change_overshoot_relative``: both divided by |D(x')|
        (inf when D(x') = 0 and there is overshoot, 0 when there is none).
    """
    normaliser = _Normaliser(domain)
    centre = normaliser.normalise(point)
    if centre.shape[0] != 1:
        raise ShapeError(f"point must be one feature row of shape (5,), got {np.shape(point)}")
    target = _finite_float("target", target)
    for name, count in (("n_directions", n_directions), ("n_samples", n_samples),
                        ("n_segment_points", n_segment_points)):
        _positive_int(name, count, 2 if name == "n_segment_points" else 1)
    at_point = normaliser.denormalise(centre)
    value_after, value_before = float(after.predict(at_point)[0]), float(before.predict(at_point)[0])
    change_at_point = value_after - value_before
    if tol is None:
        tol = max(1e-3 * abs(change_at_point), 1e-12 * max(1.0, abs(target)))
    tol = _finite_float("tol", tol, positive=True)

    samples = normaliser.denormalise(rng.uniform(-1.0, 1.0, (n_samples, _WIDTH)))
    changed = np.abs(after.predict(samples) - before.predict(samples)) > tol
    distances = np.linalg.norm(normaliser.normalise(samples) - centre, axis=1)

    directions = rng.normal(size=(n_directions, _WIDTH))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    with np.errstate(divide="ignore"):
        to_wall = np.where(directions > 0, (1.0 - centre) / directions,
                           np.where(directions < 0, (-1.0 - centre) / directions, np.inf))
    lengths = to_wall.min(axis=1)  # (n_directions,) distance from x' to the box boundary
    steps = np.linspace(0.0, 1.0, n_segment_points)
    offsets = lengths[:, None, None] * steps[None, :, None] * directions[:, None, :]
    segment_z = np.clip(centre[None] + offsets, -1.0, 1.0).reshape(-1, _WIDTH)
    segment_x = normaliser.denormalise(segment_z)
    after_seg = after.predict(segment_x).reshape(n_directions, n_segment_points)
    change_seg = after_seg - before.predict(segment_x).reshape(n_directions, n_segment_points)

    radius, overshoot, change_overshoot, reaches = 0.0, 0.0, 0.0, 0
    for direction in range(n_directions):
        active = np.flatnonzero(np.abs(change_seg[direction]) > tol)
        last = int(active[-1]) if active.size else 0
        boundary = min(last + 1, n_segment_points - 1)
        reaches += int(active.size > 0 and last == n_segment_points - 1)
        radius = max(radius, float(lengths[direction] * steps[boundary]))
        overshoot = max(overshoot, _overshoot(after_seg[direction, :boundary + 1]))
        change_overshoot = max(change_overshoot, _overshoot(change_seg[direction, :boundary + 1]))

    def relative(value: float) -> float:
        if value == 0.0:
            return 0.0
        return value / abs(change_at_point) if change_at_point != 0.0 else math.inf

    return {
        "accuracy": abs(value_after - target),
        "accuracy_before": abs(value_before - target),
        "change_at_point": change_at_point,
        "tol": tol,
        "support_fraction": float(np.mean(changed)),
        "support_radius_mc": float(distances[changed].max()) if changed.any() else 0.0,
        "support_radius": radius,
        "support_reaches_boundary": reaches / n_directions,
        "overshoot": overshoot,
        "change_overshoot": change_overshoot,
        "overshoot_relative": relative(overshoot),
        "change_overshoot_relative": relative(change_overshoot),
        "n_directions": n_directions,
        "n_samples": n_samples,
        "n_segment_points": n_segment_points,
    }
