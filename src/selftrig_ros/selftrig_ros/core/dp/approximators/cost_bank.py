"""A bank of single-sampling-cost value networks, interpolated in log S: one artifact for every S."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
import torch

from selftrig_ros.core.config import Domain
from selftrig_ros.core.errors import ConfigError, ModelFileError
from selftrig_ros.core.validation import as_batch, finite_number
from selftrig_ros.core.dp.approximators.base import (_WIDTH, ValueApproximator, _config_dict, _settings,
                                                  _step_scale)

if TYPE_CHECKING:  # the module loads numba; at_reference imports it when called
    from selftrig_ros.core.dp.kernels import ReferenceValue


@_settings
class CostBankSettings:
    """Constructor configuration of :class:`CostBankApproximator`.

    ``knots`` are the sampling costs S_1 < ... < S_K (K >= 2, each > 0) and ``members`` one
    approximator configuration per knot (any kind but ``cost_bank``): member k is a value network
    for the single sampling cost S_k, on features (N, 5), predicting the value's excess over the
    lower bound S_k V_lb1(w_hat), which is what a network trained for S_k with the
    ``sampling_lower_bound`` baseline learns (core.dp.value_iteration.LowerBoundedValue).
    """

    knots: tuple = ()
    members: tuple = ()

    def __post_init__(self) -> None:
        if isinstance(self.knots, (str, bytes)) or not isinstance(self.knots, (list, tuple)) or len(self.knots) < 2:
            raise ConfigError(f"knots must list at least two sampling costs, got {self.knots!r}")
        knots = tuple(finite_number("knots entry", value, above=0) for value in self.knots)
        if any(high <= low for low, high in zip(knots, knots[1:])):
            raise ConfigError(f"knots must increase strictly, got {self.knots!r}")
        if not isinstance(self.members, (list, tuple)) or len(self.members) != len(knots):
            raise ConfigError(f"members must hold one approximator configuration per knot ({len(knots)}), "
                              f"got {len(self.members) if isinstance(self.members, (list, tuple)) else self.members!r}")
        for member in self.members:
            if not isinstance(member, Mapping) or member.get("kind") in (None, CostBankApproximator.kind):
                raise ConfigError(f"each member must be an approximator configuration of another kind, got {member!r}")
            if member.get("sampling_cost_range"):
                raise ConfigError("each member must be a network for one sampling cost (no sampling_cost_range)")
        object.__setattr__(self, "knots", knots)
        object.__setattr__(self, "members", tuple(dict(member) for member in self.members))

    @property
    def sampling_cost_range(self) -> tuple[float, float]:
        """(S_1, S_K): the costs the bank answers for (core.dp.value_iteration.SamplingCostConditionedValue)."""
        return (self.knots[0], self.knots[-1])


class CostBankApproximator:
    """excess(x, w_hat, S) = sum_k h_k(log S) member_k(x, w_hat): hat functions in log S on the knots.

    At a knot the bank *is* that knot's network; between two knots it blends their excesses
    linearly in log S (the value, the lower bound S V_lb1 added back by the caller, stays exact
    in S). Features are rows (x1, x2, x3, v_r, w_r, S), S within the knots' range (clipped to it;
    the conditioned wrapper refuses costs outside it first). Each network is trained on its own
    (``selftrig train ... --set cost.sampling_cost=S_k``) and the bank is assembled from them
    (``selftrig bank``): training one network across six decades of S failed at the cheap end,
    where the greedy rule needs the value right to within S, and the bank keeps the recipe that
    works at a single S (README, the tradeoff section).
    """

    kind = "cost_bank"
    width = _WIDTH + 1

    def __init__(self, settings: CostBankSettings, domain: Domain, members: Sequence[ValueApproximator]) -> None:
        if len(members) != len(settings.knots):
            raise ConfigError(f"a cost bank needs {len(settings.knots)} members, got {len(members)}")
        self.settings = settings
        self.domain = domain
        self.members = list(members)
        self._log_knots = np.log(np.asarray(settings.knots))
        self._shares: tuple[float | None, np.ndarray] = (None, np.empty(0))  # (S, weights) of the last at_reference

    def weights(self, sampling_cost: np.ndarray) -> np.ndarray:
        """Hat weights (N, K) in log S of a cost column (N,), rows summing to 1 (costs clipped to the knots)."""
        log_cost = np.clip(np.log(sampling_cost), self._log_knots[0], self._log_knots[-1])
        upper = np.clip(np.searchsorted(self._log_knots, log_cost, side="right"), 1, self._log_knots.size - 1)
        low, high = self._log_knots[upper - 1], self._log_knots[upper]
        share = (log_cost - low) / (high - low)
        weights = np.zeros((log_cost.size, self._log_knots.size))
        rows = np.arange(log_cost.size)
        weights[rows, upper - 1] = 1.0 - share
        weights[rows, upper] += share
        return weights

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Excess values (N,) at rows (N, 6) = (x1, x2, x3, v_r, w_r, S), cost units."""
        rows = as_batch(features, self.width, "features (x1, x2, x3, v_r, w_r, sampling cost)")
        cost = rows[:, _WIDTH]
        if not (cost > 0).all():
            bad = int(np.flatnonzero(~(cost > 0))[0])
            raise ConfigError(f"sampling cost must be > 0, got {cost[bad]!r} at row {bad}")
        weights = self.weights(cost)
        out = np.zeros(rows.shape[0])
        for index, member in enumerate(self.members):
            used = np.flatnonzero(weights[:, index] > 0)
            if used.size:
                out[used] += weights[used, index] * member.predict(rows[used, :_WIDTH])
        return out

    def at_reference(self, w_hat: np.ndarray, sampling_cost: float | None = None) -> ReferenceValue | None:
        """:meth:`predict` at one reference and S, packed for the kernels: the blend of the members
        of nonzero weight, each restricted by its own ``at_reference``.

        Parameters
        ----------
        w_hat : (2,) reference (v_r [m/s], w_r [rad/s]); sampling_cost : S (> 0, clipped to the knots).

        Returns
        -------
        The packed kernel input (core.dp.kernels.ReferenceValue: states (R, 3) ->
        excess values (R,), cost units, equal to ``predict`` on the rows (states, w_hat, S) up to
        rounding), or None when a member it needs has no kernel.
        """
        from selftrig_ros.core.dp import kernels  # numba: only deciding processes load it

        if sampling_cost is None or not sampling_cost > 0:
            raise ConfigError(f"a cost bank answers for a sampling cost > 0, got {sampling_cost!r}")
        cached = self._shares  # one read: another thread may replace it meanwhile
        if cached[0] != sampling_cost:  # a policy asks at one S, decision after decision
            cached = self._shares = (sampling_cost, self.weights(np.array([sampling_cost]))[0])
        shares = cached[1]
        parts = []
        for index in np.flatnonzero(shares > 0):
            at_reference = getattr(self.members[index], "at_reference", None)
            if at_reference is None:
                return None
            parts.append((float(shares[index]), at_reference(w_hat)))
        return kernels.blend(parts)

    def fit_step(self, features: np.ndarray, targets: np.ndarray) -> float:
        raise ConfigError("a cost_bank is assembled from networks trained one sampling cost each "
                          "(`selftrig bank`); it is not trained itself")

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {f"member{index}.{key}": tensor for index, member in enumerate(self.members)
                for key, tensor in member.state_dict().items()}

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        if not isinstance(state, Mapping):
            raise ModelFileError(f"cost_bank state_dict must be a mapping of tensors, got {type(state).__name__}")
        parts: list[dict[str, Any]] = [{} for _ in self.members]
        for key, tensor in state.items():
            head, _, rest = str(key).partition(".")
            index = head[len("member"):] if head.startswith("member") else ""
            if not (index.isdigit() and int(index) < len(self.members) and rest):
                raise ModelFileError(f"cost_bank state_dict key {key!r} names no member "
                                     f"(member0 ... member{len(self.members) - 1})")
            parts[int(index)][rest] = tensor
        for member, part in zip(self.members, parts):
            member.load_state_dict(part)

    def config(self) -> dict:
        return _config_dict(self.kind, self.settings, self.domain)

    def set_step_scale(self, scale: float) -> None:
        _step_scale(scale)
        for member in self.members:
            member.set_step_scale(scale)

    def clone(self) -> "CostBankApproximator":
        return CostBankApproximator(self.settings, self.domain, [member.clone() for member in self.members])

