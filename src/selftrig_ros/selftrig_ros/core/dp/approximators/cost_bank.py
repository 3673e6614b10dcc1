"""A bank of single-sampling-cost value networks, interpolated in log S: one artifact for every S."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
import torch

from selftrig_ros.core.config import Domain
from selftrig_ros.core.dp.approximators.far_field import near_region_pair
from selftrig_ros.core.dp.bellman import inside_region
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

    ``far_members`` (optional, one ``grid_value`` configuration per knot) and ``near_regions``
    (one (position half width [m], heading half width [rad]) per knot) give the bank a far
    field: a decision at a state outside member k's near region, |x1|, |x2| <= a_k and
    |x3| <= h_k, is made on the grid value of knot k instead (between two knots on the blend of
    the two grids, inside the smaller of the two regions). Both empty = no far field.
    """

    knots: tuple = ()
    members: tuple = ()
    far_members: tuple = ()
    near_regions: tuple = ()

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
        self._check_far_field(len(knots))

    def _check_far_field(self, count: int) -> None:
        far, regions = self.far_members, self.near_regions
        if not isinstance(far, (list, tuple)) or not isinstance(regions, (list, tuple)):
            raise ConfigError(f"far_members and near_regions must be lists, got {far!r} and {regions!r}")
        if not far and not regions:
            return
        if len(far) != count or len(regions) != count:
            raise ConfigError(f"a far field needs one far member and one near region per knot ({count}), got "
                              f"{len(far)} and {len(regions)}")
        for member in far:
            if not isinstance(member, Mapping) or member.get("kind") != "grid_value":
                raise ConfigError(f"each far member must be a grid_value configuration, got {member!r}")
        object.__setattr__(self, "far_members", tuple(dict(member) for member in far))
        object.__setattr__(self, "near_regions", tuple(near_region_pair(region) for region in regions))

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

    With a far field (``far_members``, ``selftrig bank --far-field-grid``) :meth:`predict` is
    the members' blend at rows inside their near region and the far members' blend outside it;
    a decision, though, evaluates every successor on the piece its *decision state* lies in
    (core.dp.bellman.RegionalValue over :meth:`near_field` and :meth:`far_field`), so that one Q
    curve never mixes two fits whose slopes differ by more than the decision margin S.
    """

    kind = "cost_bank"
    width = _WIDTH + 1

    def __init__(self, settings: CostBankSettings, domain: Domain, members: Sequence[ValueApproximator],
                 far_members: Sequence[ValueApproximator] = ()) -> None:
        if len(members) != len(settings.knots):
            raise ConfigError(f"a cost bank needs {len(settings.knots)} members, got {len(members)}")
        if len(far_members) != len(settings.far_members):
            raise ConfigError(f"a cost bank needs {len(settings.far_members)} far members, got {len(far_members)}")
        self.settings = settings
        self.domain = domain
        self.members = list(members)
        self.far_members = list(far_members)
        self._regions = np.asarray(settings.near_regions, dtype=np.float64).reshape(-1, 2)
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
        if not self.far_members:
            return self._blend(self.members, weights, rows)
        out = np.empty(rows.shape[0])
        inside = inside_region(rows[:, :3], self._region_of(weights))
        for members, chosen in ((self.members, inside), (self.far_members, ~inside)):
            if chosen.any():
                out[chosen] = self._blend(members, weights[chosen], rows[chosen])
        return out

    @staticmethod
    def _blend(members: Sequence[ValueApproximator], weights: np.ndarray, rows: np.ndarray) -> np.ndarray:
        out = np.zeros(rows.shape[0])
        for index, member in enumerate(members):
            used = np.flatnonzero(weights[:, index] > 0)
            if used.size:
                out[used] += weights[used, index] * member.predict(rows[used, :_WIDTH])
        return out

    def _region_of(self, weights: np.ndarray) -> np.ndarray:
        """Near regions (N, 2) of hat-weight rows (N, K): the smallest of the knots in use."""
        return np.where((weights > 0)[:, :, None], self._regions[None, :, :], np.inf).min(axis=1)

    @property
    def has_far_field(self) -> bool:
        return bool(self.far_members)

    def near_region(self, sampling_cost: float) -> np.ndarray:
        """(position half width [m], heading half width [rad]) (2,) where the members decide at S."""
        if not self.far_members:
            return np.array([np.inf, np.inf])
        return self._region_of(self.weights(np.array([float(sampling_cost)])))[0]

    def near_field(self) -> "CostBankApproximator":
        """The members alone as a bank (sharing their parameters): the value near the loop."""
        return CostBankApproximator(self._without_far_field(self.settings.members), self.domain, self.members)

    def far_field(self) -> "CostBankApproximator":
        """The far members alone as a bank (sharing their parameters); ConfigError without a far field."""
        if not self.far_members:
            raise ConfigError("this cost bank has no far field (assemble one with `selftrig bank --far-field-grid`)")
        return CostBankApproximator(self._without_far_field(self.settings.far_members), self.domain, self.far_members)

    def _without_far_field(self, members: tuple) -> CostBankSettings:
        return CostBankSettings(knots=self.settings.knots, members=members)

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
        rounding), or None when a member it needs has no kernel or the bank has a far field
        (whose value switches with the state; :meth:`near_field` and :meth:`far_field` have kernels).
        """
        from selftrig_ros.core.dp import kernels  # numba: only deciding processes load it

        if self.far_members:  # the value switches with the state (near_field / far_field have kernels)
            return None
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

    def _groups(self) -> dict[str, list[ValueApproximator]]:
        return {"member": self.members, "far": self.far_members}

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {f"{prefix}{index}.{key}": tensor for prefix, members in self._groups().items()
                for index, member in enumerate(members) for key, tensor in member.state_dict().items()}

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        if not isinstance(state, Mapping):
            raise ModelFileError(f"cost_bank state_dict must be a mapping of tensors, got {type(state).__name__}")
        groups = self._groups()
        parts: dict[str, list[dict[str, Any]]] = {prefix: [{} for _ in members] for prefix, members in groups.items()}
        for key, tensor in state.items():
            head, _, rest = str(key).partition(".")
            prefix = "member" if head.startswith("member") else "far" if head.startswith("far") else ""
            index = head[len(prefix):]
            if not (prefix and index.isdigit() and int(index) < len(groups[prefix]) and rest):
                raise ModelFileError(f"cost_bank state_dict key {key!r} names no member "
                                     f"(member0 ... member{len(self.members) - 1}"
                                     + (f", far0 ... far{len(self.far_members) - 1})" if self.far_members else ")"))
            parts[prefix][int(index)][rest] = tensor
        for prefix, members in groups.items():
            for member, part in zip(members, parts[prefix]):
                member.load_state_dict(part)

    def config(self) -> dict:
        return _config_dict(self.kind, self.settings, self.domain)

    def set_step_scale(self, scale: float) -> None:
        _step_scale(scale)
        for member in self.members:
            member.set_step_scale(scale)

    def clone(self) -> "CostBankApproximator":
        return CostBankApproximator(self.settings, self.domain, [member.clone() for member in self.members],
                                    [member.clone() for member in self.far_members])

