"""AdpPolicy's decision for one state on compiled kernels (core.dp.kernels.decide_interval).

``AdpPolicy.intervals`` on :meth:`BellmanOperator.q_values
<selftrig_ros.core.dp.bellman.BellmanOperator.q_values>` stays the reference and serves every
batch. For one state it spends most of a decision on numpy's per-call overhead (arrays of a few
hundred values, some ninety calls); :class:`CompiledDecision` makes the same decision in one
compiled call, equal to the reference up to rounding (tests/test_decision_kernel.py).

numba (about a second to import) is loaded when :meth:`CompiledDecision.of` finds a value
function it can compile: a process deciding with anything else never imports it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

import numpy as np

from selftrig_ros.core.dp.bellman import BellmanOperator, FlooredValue, ValueFunction
from selftrig_ros.core.dynamics.model import _time_points

if TYPE_CHECKING:
    from selftrig_ros.core.dp.kernels import ReferenceValue

ValueAt = Callable[[np.ndarray], "tuple[float, ReferenceValue | None]"]
"""w_hat (2,) -> (offset, packed value): the value function at that reference is offset + packed."""


class CompiledDecision:
    """Decisions of single states for one operator, value function and grid (see :meth:`of`)."""

    def __init__(self, operator: BellmanOperator, value_at: ValueAt, floored: bool, coarse_fractions: np.ndarray,
                 fine_fractions: np.ndarray) -> None:
        from selftrig_ros.core.dp.kernels import decide_interval  # numba

        self._decide_interval = decide_interval
        self._value_at = value_at
        self._fractions = (np.ascontiguousarray(coarse_fractions), np.ascontiguousarray(fine_fractions))
        cost = operator.problem.cost
        e_w, e_w_weights = operator.expectation_rule
        time_points, unit_weights = _time_points(operator.settings.time_order)
        smdp = cost.discounting == "smdp"
        self._model = (e_w, e_w_weights, np.array(time_points), np.array(unit_weights),
                       np.asarray(cost.q, dtype=np.float64), np.asarray(cost.r, dtype=np.float64),
                       cost.log_gamma if smdp else 0.0, float(operator.problem.domain.x_half_width))
        # BellmanOperator.discount: gamma^tau = exp(rate tau) (smdp) or gamma = gamma exp(0 tau).
        self._projection_tail = (floored, float(cost.sampling_cost), 1.0 if smdp else float(cost.gamma))

    @classmethod
    def of(cls, operator: BellmanOperator, value_fn: ValueFunction, coarse_fractions: np.ndarray,
           fine_fractions: np.ndarray) -> "CompiledDecision | None":
        """The compiled decision on ``value_fn`` under ``operator``, or None when a piece has no kernel.

        Recognised: a value function that has ``at_reference`` (for a bound ``predict``: its
        approximator), and a :class:`~selftrig_ros.core.dp.bellman.FlooredValue` of such an
        excess (evaluated as ``q_values`` does: the excess alone when the operator knows the
        floor, floor + excess otherwise). Anything else, an arbitrary callable for one, gets
        None: the caller keeps ``q_values``. The fractions are AdpPolicy's grids on [0, 1].
        """
        floored = isinstance(value_fn, FlooredValue) and operator.knows_floor_of(value_fn)
        value_at = _value_at(value_fn.excess if isinstance(value_fn, FlooredValue) and floored else value_fn)
        if value_at is None:
            return None
        domain = operator.problem.domain
        # Whether a kernel exists depends on the kinds involved, not on the reference: one probe decides.
        if value_at(np.array([np.mean(domain.v_r_range), np.mean(domain.w_r_range)]))[1] is None:
            return None
        return cls(operator, value_at, floored, coarse_fractions, fine_fractions)

    def interval(self, x: np.ndarray, w_hat: np.ndarray, u: np.ndarray, tau_min: float, tau_max: float,
                 value_floor: float) -> tuple[float, float, int]:
        """AdpPolicy's decision at one state.

        Parameters
        ----------
        x : (3,) state estimate; w_hat : (2,) transmitted reference; u : (2,) the held input
            control_law(x, w_hat); tau_min, tau_max : the bounds at w_hat [s]; value_floor :
            V_lb(w_hat) (``value_lower_bound``).

        Returns
        -------
        tau [s], Q(tau), successors clipped to C_x.
        """
        offset, value = self._value_at(w_hat)
        if value is None:  # ``of`` probed the kinds; only a value function changed since gets here
            raise RuntimeError("the value function no longer has a compiled kernel")
        return self._decide_interval(x, u, w_hat, tau_min, tau_max, *self._fractions, self._model, tuple(value),
                                     (offset, value_floor, *self._projection_tail))


def _value_at(value_fn) -> ValueAt | None:
    """``value_fn`` at a reference as (offset, packed value), or None when it is not made of
    pieces with kernels."""
    if isinstance(value_fn, FlooredValue):
        excess_at = _value_at(value_fn.excess)
        if excess_at is None:
            return None

        def floored_at(w_hat: np.ndarray) -> tuple[float, ReferenceValue | None]:
            offset, excess = excess_at(w_hat)
            return offset + float(value_fn.lower_bound(w_hat[None, :])[0]), excess

        return floored_at
    owner = getattr(value_fn, "__self__", None)
    # A bound predict stands for its approximator, which knows its kernel.
    target = owner if owner is not None and value_fn == getattr(owner, "predict", None) else value_fn
    at_reference = getattr(target, "at_reference", None)
    if at_reference is None:
        return None
    return lambda w_hat: (0.0, at_reference(w_hat))
