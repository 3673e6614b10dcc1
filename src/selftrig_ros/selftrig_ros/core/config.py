"""Frozen configuration of the control problem (docs/design.md section 1).

Every block is a frozen dataclass with keyword-only construction, validated in
``__post_init__``; :func:`from_mapping` builds one from a plain mapping (YAML, JSON, ROS
parameters) and rejects unknown keys by name. The tau_max provider is part of the problem
(:class:`TauMaxSpec`, text form ``lmi | mati | constant:VALUE``, parsed by
:func:`parse_tau_max_spec` only). Problem YAML files and presets: core.problem.load_problem.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Mapping, TypeVar

from selftrig_ros.core.errors import ConfigError, ConfigTypeError
from selftrig_ros.core.validation import finite_number

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")


def _interval(name: str, value: tuple[float, float]) -> None:
    if len(value) != 2 or not all(math.isfinite(v) for v in value) or value[0] >= value[1]:
        raise ConfigError(f"{name} must be a finite (low, high) pair with low < high, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class Gains:
    """Gains of the tracking law (18): v = v_r cos x3 + k1 x1, w = w_r + k2 v_r sinc(x3) x2 + k3 x3."""

    k1: float = 1.5
    k2: float = 1.2
    k3: float = 1.1

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "k3"):
            finite_number(name, getattr(self, name), above=0)


@dataclass(frozen=True, kw_only=True)
class CostParams:
    """Stage cost weights and discounting (docs/design.md 1.1).

    ``q`` and ``r`` are the diagonals of Q (3) and R (2). ``gamma`` is the discount per second
    in the default ``discounting="smdp"``; with ``discounting="per_transmission"`` it is the
    paper's literal per-transmission factor of eq. (5).
    """

    q: tuple[float, float, float] = (0.1, 0.1, 0.1)
    r: tuple[float, float] = (0.1, 0.1)
    sampling_cost: float = 15.0
    gamma: float = 0.96
    discounting: str = "smdp"

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", tuple(float(v) for v in self.q))
        object.__setattr__(self, "r", tuple(float(v) for v in self.r))
        if len(self.q) != 3 or len(self.r) != 2:
            raise ConfigError(f"q needs 3 and r needs 2 entries, got q={self.q!r}, r={self.r!r}")
        for index, value in enumerate(self.q + self.r):
            finite_number(f"q/r[{index}]", value, at_least=0)
        finite_number("sampling_cost", self.sampling_cost, at_least=0)
        finite_number("gamma", self.gamma, above=0, below=1)
        if self.discounting not in ("smdp", "per_transmission"):
            raise ConfigError(f"discounting must be 'smdp' or 'per_transmission', got {self.discounting!r}")

    @property
    def log_gamma(self) -> float:
        return math.log(self.gamma)


@dataclass(frozen=True, kw_only=True)
class NoiseModel:
    """Uniform noise boxes of the case study: e_w ~ U([-a, a]^2), nu ~ U([-b, b]^3)."""

    e_w_half_width: tuple[float, float] = (0.3, 0.3)
    nu_half_width: tuple[float, float, float] = (0.15, 0.15, 0.15)

    def __post_init__(self) -> None:
        object.__setattr__(self, "e_w_half_width", tuple(float(v) for v in self.e_w_half_width))
        object.__setattr__(self, "nu_half_width", tuple(float(v) for v in self.nu_half_width))
        if len(self.e_w_half_width) != 2 or len(self.nu_half_width) != 3:
            raise ConfigError("e_w_half_width needs 2 and nu_half_width needs 3 entries")
        for value in self.e_w_half_width + self.nu_half_width:
            finite_number("noise half width", value, at_least=0)


@dataclass(frozen=True, kw_only=True)
class Domain:
    """Training and evaluation domain C_x x reference box (docs/design.md 1.2).

    x1, x2 in [-x_half_width, x_half_width]; x3 in (-pi, pi] (always wrapped). The reference
    box holds the *transmitted* reference velocities w_hat_p = (v_r, w_r); it contains the
    case-study segments (1, 1), (0.6, 0.15), (2, 2) with a margin of the e_w half width.
    """

    x_half_width: float = 100.0
    v_r_range: tuple[float, float] = (0.2, 2.4)
    w_r_range: tuple[float, float] = (-0.2, 2.4)

    def __post_init__(self) -> None:
        finite_number("x_half_width", self.x_half_width, above=0)
        object.__setattr__(self, "v_r_range", tuple(float(v) for v in self.v_r_range))
        object.__setattr__(self, "w_r_range", tuple(float(v) for v in self.w_r_range))
        _interval("v_r_range", self.v_r_range)
        _interval("w_r_range", self.w_r_range)


TAU_MAX_NAMES = ("lmi", "mati", "constant")


@dataclass(frozen=True, kw_only=True)
class TauMaxSpec:
    """Which stabilising bound tau_max(w_hat) the problem uses (core.stability.taumax).

    ``name`` is ``lmi`` (the default), ``mati`` or ``constant``; only ``constant`` takes a
    ``value`` [s] (finite, > 0; ProblemConfig also requires >= tau_min). Text form:
    ``lmi | mati | constant:VALUE`` (:func:`parse_tau_max_spec`, :meth:`text`).
    """

    name: str = "lmi"
    value: float | None = None

    def __post_init__(self) -> None:
        if self.name not in TAU_MAX_NAMES:
            raise ConfigError(f"tau_max must be one of lmi, mati, constant:VALUE, got {self.name!r}")
        if self.name == "constant":
            object.__setattr__(self, "value", finite_number("tau_max constant value [s] (constant:VALUE)", self.value,
                                                            above=0))
        elif self.value is not None:
            raise ConfigError(f"tau_max {self.name!r} takes no value (only constant:VALUE does), got {self.value!r}")

    def text(self) -> str:
        """The text form, e.g. ``lmi`` or ``constant:0.5``."""
        return self.name if self.value is None else f"{self.name}:{self.value:g}"

    def provider_spec(self) -> str | dict:
        """What core.stability.taumax.make_tau_max takes: the name, or ``{"name": "constant", "value": v}``."""
        return self.name if self.value is None else {"name": self.name, "value": self.value}

    @classmethod
    def coerce(cls, value: Any) -> "TauMaxSpec":
        """A spec from its text form, a mapping ``{name, value}`` or a TauMaxSpec."""
        if isinstance(value, TauMaxSpec):
            return value
        if isinstance(value, str):
            return parse_tau_max_spec(value)
        if isinstance(value, Mapping):
            unknown = sorted(set(value) - {"name", "value"}, key=str)
            if unknown:
                raise ConfigError(f"unknown tau_max keys: {', '.join(map(str, unknown))} (known: name, value)")
            return cls(name=value.get("name", "lmi"), value=value.get("value"))
        raise ConfigTypeError(f"tau_max must be 'lmi', 'mati', 'constant:VALUE' or a mapping, got {value!r}")


def parse_tau_max_spec(text: str) -> TauMaxSpec:
    """The one parser of the text form ``lmi | mati | constant:VALUE``.

    Raises
    ------
    ConfigError
        Naming the text, for an unknown name, a missing or non-numeric constant value, or a
        value after lmi/mati.
    """
    if not isinstance(text, str):
        raise ConfigTypeError(f"tau_max must be a string lmi | mati | constant:VALUE, got {text!r}")
    name, colon, value = text.strip().partition(":")
    name, value = name.strip(), value.strip()
    if name not in TAU_MAX_NAMES:
        raise ConfigError(f"tau_max must be lmi, mati or constant:VALUE, got {text!r}")
    if name != "constant":
        if colon:
            raise ConfigError(f"tau_max {text!r}: only constant takes a value (constant:VALUE)")
        return TauMaxSpec(name=name)
    if not value:
        raise ConfigError(f"tau_max {text!r}: constant needs a value, e.g. constant:0.5")
    try:
        number = float(value)
    except ValueError:
        raise ConfigError(f"tau_max {text!r}: the constant value {value!r} is not a number") from None
    if not math.isfinite(number) or number <= 0:
        raise ConfigError(f"tau_max {text!r}: the constant value must be finite and > 0, got {value!r}")
    return TauMaxSpec(name="constant", value=number)


@dataclass(frozen=True, kw_only=True)
class ProblemConfig:
    """Everything that defines the optimal self-triggering problem.

    ``ProblemConfig()`` is the paper's case study (= the ``paper`` preset,
    src/selftrig_ros/config/problems/paper.yaml).
    """

    gains: Gains = field(default_factory=Gains)
    cost: CostParams = field(default_factory=CostParams)
    noise: NoiseModel = field(default_factory=NoiseModel)
    domain: Domain = field(default_factory=Domain)
    tau_min: float = 0.01
    tau_max: TauMaxSpec = field(default_factory=TauMaxSpec)

    def __post_init__(self) -> None:
        finite_number("tau_min", self.tau_min, above=0)
        object.__setattr__(self, "tau_max", TauMaxSpec.coerce(self.tau_max))
        if self.tau_max.value is not None and self.tau_max.value < self.tau_min:
            raise ConfigError(f"tau_max {self.tau_max.text()} is below tau_min {self.tau_min!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def field_default(f: dataclasses.Field) -> Any:
    """The default of a dataclass field, from its default_factory when it has one."""
    return f.default_factory() if callable(f.default_factory) else f.default


def from_mapping(cls: type[T], mapping: Mapping[str, Any] | None) -> T:
    """Build the dataclass ``cls`` from ``mapping``, recursing into nested dataclass fields.

    Raises
    ------
    ConfigError
        On unknown keys (named in the message) or invalid values.
    ConfigTypeError
        When ``mapping`` (or a nested block) is not a mapping, or a value has the wrong type.
    """
    if mapping is None:
        return cls()
    if not isinstance(mapping, Mapping):
        raise ConfigTypeError(f"{cls.__name__} configuration must be a mapping, got {type(mapping).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} keys: {', '.join(map(str, unknown))} "
                          f"(known: {', '.join(fields)})")
    kwargs: dict[str, Any] = {}
    for key, value in mapping.items():
        default = field_default(fields[key])
        if dataclasses.is_dataclass(default) and not isinstance(default, type):
            coerce = getattr(type(default), "coerce", None)
            kwargs[key] = coerce(value) if coerce is not None else from_mapping(type(default), value)
        elif isinstance(default, tuple):
            if not isinstance(value, (list, tuple)):
                raise ConfigTypeError(f"{cls.__name__}.{key} must be a list, got {value!r}")
            kwargs[key] = tuple(_number(f"{cls.__name__}.{key}", v) for v in value)
        elif isinstance(default, str):
            if not isinstance(value, str):
                raise ConfigTypeError(f"{cls.__name__}.{key} must be a string, got {value!r}")
            kwargs[key] = value
        elif isinstance(default, int) and not isinstance(default, bool):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigTypeError(f"{cls.__name__}.{key} must be an integer, got {value!r}")
            kwargs[key] = value
        else:
            kwargs[key] = _number(f"{cls.__name__}.{key}", value)
    return cls(**kwargs)


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigTypeError(f"{name} must be a number, got {value!r}")
    return float(value)
