"""Q(x, w_hat, tau) of one state on compiled kernels: the Q curves of one trigger decision.

:meth:`BellmanOperator.q_values <selftrig_ros.core.dp.bellman.BellmanOperator.q_values>` stays
the reference and serves every batch. For one state it spends most of a decision on numpy's
per-call overhead (small arrays, some forty calls per curve); :class:`CompiledQ` computes the
same curve with the model side in one kernel (core.dynamics.kernels) and the value at the
decision's reference in another (``at_reference`` of the approximators, core.dp.approximators.kernels),
equal to the reference up to rounding (tests/test_decision_kernel.py).

numba (about a second to import) is loaded by the kernels, when :meth:`CompiledQ.of` finds a
value function it can compile: a process deciding with anything else never imports it.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from selftrig_ros.core.dp.approximators.base import StateValue
from selftrig_ros.core.dp.bellman import BellmanOperator, FlooredValue, ValueFunction
from selftrig_ros.core.dynamics.model import _time_points

QCurve = Callable[[np.ndarray], tuple[np.ndarray, int]]
"""Intervals (K,) [s] -> (Q (K,), successors clipped to C_x) at one state and reference."""


class CompiledQ:
    """Q curves of single states for one operator and value function (see :meth:`of`)."""

    def __init__(self, operator: BellmanOperator, excess_at: Callable[[np.ndarray], StateValue | None],
                 floored: bool) -> None:
        from selftrig_ros.core.dynamics.kernels import interval_outcomes  # numba

        self._interval_outcomes = interval_outcomes
        self._operator = operator
        self._excess_at = excess_at
        self._floored = floored
        self._e_w, self._e_w_weights = operator.expectation_rule
        self._time_points, self._unit_weights = _time_points(operator.settings.time_order)
        cost = operator.problem.cost
        self._state_weights = np.asarray(cost.q, dtype=np.float64)
        self._input_weights = np.asarray(cost.r, dtype=np.float64)
        self._discount_rate = cost.log_gamma if cost.discounting == "smdp" else 0.0

    @classmethod
    def of(cls, operator: BellmanOperator, value_fn: ValueFunction) -> "CompiledQ | None":
        """The compiled Q of ``value_fn`` under ``operator``, or None when a piece of it has no kernel.

        Recognised: a value function that has ``at_reference`` (for a bound ``predict``: its
        approximator), and a :class:`~selftrig_ros.core.dp.bellman.FlooredValue` of such an
        excess (evaluated as ``q_values`` does: the excess alone when the operator knows the
        floor, floor + excess otherwise). Anything else, an arbitrary callable for one, gets
        None: the caller keeps ``q_values``.
        """
        floored = isinstance(value_fn, FlooredValue) and operator.knows_floor_of(value_fn)
        excess_at = _kernel_at_reference(value_fn.excess if isinstance(value_fn, FlooredValue) and floored else value_fn)
        if excess_at is None:
            return None
        domain = operator.problem.domain
        # Whether a kernel exists depends on the kinds involved, not on the reference: one probe decides.
        if excess_at(np.array([np.mean(domain.v_r_range), np.mean(domain.w_r_range)])) is None:
            return None
        return cls(operator, excess_at, floored)

    def curve(self, x: np.ndarray, w_hat: np.ndarray, u: np.ndarray, value_floor: float) -> QCurve:
        """The Q curve at one state, as ``q_values`` computes it for that row.

        Parameters
        ----------
        x : (3,) state estimate; w_hat : (2,) transmitted reference; u : (2,) the held input
            control_law(x, w_hat); value_floor : V_lb(w_hat) (``value_lower_bound``).

        Returns
        -------
        A function of intervals (K,) [s] -> (Q (K,), successors clipped to C_x); the value at
        w_hat is resolved once here, for every interval asked for later.
        """
        excess = self._excess_at(w_hat)
        if excess is None:  # ``of`` probed the kinds; only a value function changed since can get here
            raise RuntimeError("the value function lost its compiled kernel")
        operator = self._operator
        sampling_cost = operator.problem.cost.sampling_cost
        x_half_width = operator.problem.domain.x_half_width

        def q_curve(taus: np.ndarray) -> tuple[np.ndarray, int]:
            running, successors, clipped = self._interval_outcomes(
                x, u, w_hat, self._e_w, taus, self._time_points, self._unit_weights, self._state_weights,
                self._input_weights, self._discount_rate, x_half_width)
            values = excess(successors)
            v_next = value_floor + np.maximum(values, 0.0) if self._floored else np.maximum(values, value_floor)
            outcome = running + sampling_cost + operator.discount(taus)[:, None] * v_next.reshape(running.shape)
            return outcome @ self._e_w_weights, clipped

        return q_curve


def _kernel_at_reference(value_fn) -> Callable[[np.ndarray], StateValue | None] | None:
    """w_hat (2,) -> ``value_fn`` at that reference as a compiled function of states, or None
    when ``value_fn`` is not made of pieces with kernels."""
    if isinstance(value_fn, FlooredValue):
        excess_at = _kernel_at_reference(value_fn.excess)
        if excess_at is None:
            return None

        def floored_at(w_hat: np.ndarray) -> StateValue | None:
            excess = excess_at(w_hat)
            if excess is None:
                return None
            floor = float(value_fn.lower_bound(w_hat[None, :])[0])
            return lambda states: floor + excess(states)

        return floored_at
    owner = getattr(value_fn, "__self__", None)
    # A bound predict stands for its approximator, which knows its kernel.
    target = owner if owner is not None and value_fn == getattr(owner, "predict", None) else value_fn
    return getattr(target, "at_reference", None)
