"""scripts/lspi_polynomial.py: the polynomial basis and LSTD against Monte Carlo (docs/vi_tradeoff.md, "LSPI")."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from selftrig_ros.core.dp import reference_optimum as ro
from selftrig_ros.core.dp.bellman import BellmanOperator
from selftrig_ros.core.evaluation.simulation import CASE_STUDY_INITIAL_ERROR
from selftrig_ros.core.problem import build_tau_max, load_problem

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "lspi_polynomial.py"


@pytest.fixture(scope="module")
def lspi():
    spec = importlib.util.spec_from_file_location("lspi_polynomial", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_basis_holds_every_monomial_up_to_the_degree(lspi):
    assert lspi.PolynomialBasis(2).exponents.shape == (15, 4)  # C(6, 2)
    assert lspi.PolynomialBasis(4).exponents.shape == (70, 4)  # C(8, 4)
    state = np.array([[0.3, -0.2, 0.5]])
    phi = np.array([0.3, -0.2, np.sin(0.5), 1.0 - np.cos(0.5)])
    features = lspi.PolynomialBasis(2)(state)[0]
    expected = {tuple(e): np.prod(phi ** e) for e in lspi.PolynomialBasis(2).exponents}
    assert features == pytest.approx(list(expected.values()), rel=1e-12)


@pytest.mark.slow
def test_lstd_of_a_periodic_policy_matches_its_monte_carlo_cost(lspi):
    """The LSTD value at the case study's initial error is the closed-loop cost of the same policy
    (S = 0.001, periodic 0.15 s: 1.05 over 120 s); a wrong discount or successor order is off by far more."""
    problem = load_problem("tradeoff", ["domain.x_half_width=4.0", "cost.sampling_cost=0.001"])
    tau_max = build_tau_max(problem)
    operator = BellmanOperator(problem=problem, tau_max=tau_max)
    basis = lspi.PolynomialBasis(4)
    states = lspi.sample_states(np.random.default_rng(0), 4096, np.array([0.5, 0.5]), np.array([0.15, 0.6]))
    theta = lspi.lstd(operator, basis, states, np.full(states.shape[0], 0.15))
    value = float(basis(np.array([CASE_STUDY_INITIAL_ERROR]))[0] @ theta)
    run = ro.segment_closed_loop(problem, tau_max, lspi.SEGMENT, ro.constant_intervals(0.15), episodes=20, seed=0)
    assert value == pytest.approx(float(run.cost.mean()), rel=0.02)
