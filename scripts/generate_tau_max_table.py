#!/usr/bin/env python3
"""Regenerate models/tau_max_lmi.npz and its card tau_max_lmi.json (docs/design.md 1.5, ``lmi`` provider).

For every node of a grid of transmitted reference velocities w_hat over the Domain box, find by
bisection the largest T for which one P (I <= P <= t I, t minimised) satisfies

    Phi_p(tau)' P Phi_p(tau) <= (1 - decay_rate * tau) P

for the node's 27 parameter points p (``taumax.cell_parameter_samples``: dual cell x true-speed
interval of the e_w box) and every tau of the grid tau_min + k tau_step <= T (1 + margin).
Each feasibility test is a cutting-plane loop: solve the LMI (cvxpy) on an active subset of
(p, tau) pairs; if it is infeasible, T is infeasible (a relaxation failed); otherwise check all
pairs with numpy (generalised eigenvalues) and add the worst violators until none is left.
The bisection starts from [tau_min, constant-interval limit], since Phi must be Schur at every
certified tau. cvxpy is only needed here; the runtime reads the table with numpy.

Since every node's P is robust over the node's whole dual cell, the runtime reads the bound of
the node whose dual cell holds w_hat (``taumax.NODE_LOOKUP``); tests/test_taumax.py re-verifies P
at random w_hat inside the cells. The run time grows with the number of nodes (12 x 12: about
510 s on one core of the 2-core development machine, so 24 x 24 about 4 times that); try finer
grids into a scratch directory (``--models-dir /tmp/tau24 --grid 24 24``), not into models/.

Usage: .venv/bin/python scripts/generate_tau_max_table.py [--models-dir models] [--grid 12 12]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cvxpy as cp
import numpy as np
import yaml
from tqdm import tqdm

from selftrig_ros.core.stability import taumax
from selftrig_ros.core.config import ProblemConfig, from_mapping
from selftrig_ros.core.paths import default_models_dir

MAX_CUTTING_ROUNDS = 30
CUTS_PER_ROUND = 6


def contraction_excess(phi: np.ndarray, p_matrix: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """max generalised eigenvalue of (Phi' P Phi, P) minus the required factor, per (S, M) pair.

    Negative everywhere <=> Phi' P Phi < factor P for all pairs.
    """
    inverse_root = np.linalg.inv(np.linalg.cholesky(p_matrix))
    mapped = inverse_root @ np.swapaxes(phi, -1, -2) @ p_matrix @ phi @ inverse_root.T
    return np.linalg.eigvalsh(mapped)[..., -1] - factors


def solve_lmi(phi_pairs: np.ndarray, factors: np.ndarray, solver: str) -> np.ndarray | None:
    """P with I <= P <= t I (t minimal) and Phi_j' P Phi_j <= factor_j P for all pairs j, or None."""
    p_matrix = cp.Variable((3, 3), symmetric=True)
    bound = cp.Variable()
    constraints = [p_matrix >> np.eye(3), p_matrix << bound * np.eye(3)]
    for phi, factor in zip(phi_pairs, factors):
        lhs = factor * p_matrix - phi.T @ p_matrix @ phi
        constraints.append(0.5 * (lhs + lhs.T) >> 0)
    problem = cp.Problem(cp.Minimize(bound), constraints)
    try:
        problem.solve(solver=solver)
    except cp.error.SolverError:
        return None
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or p_matrix.value is None:
        return None
    value = 0.5 * (p_matrix.value + p_matrix.value.T)
    return value if np.linalg.eigvalsh(value)[0] > 0.5 else None


def certify(phi: np.ndarray, taus: np.ndarray, count: int, decay_rate: float, solver: str) -> np.ndarray | None:
    """Cutting-plane LMI feasibility for the first ``count`` taus; the verified P or None.

    The LMI asks for the full decay factor (1 - decay_rate tau); the numpy check accepts
    (1 - decay_rate tau / 2), leaving half the margin for solver tolerance.
    """
    phi = phi[:, :count]
    required = 1.0 - decay_rate * taus[:count]
    accepted = 1.0 - 0.5 * decay_rate * taus[:count]
    samples = phi.shape[0]
    active = {(s, k) for s in range(samples) for k in (count - 1, count // 2)}
    for _ in range(MAX_CUTTING_ROUNDS):
        pairs = sorted(active)
        p_matrix = solve_lmi(np.array([phi[s, k] for s, k in pairs]), np.array([required[k] for _, k in pairs]), solver)
        if p_matrix is None:
            return None
        excess = contraction_excess(phi, p_matrix, accepted[None, :])
        violated = np.argwhere(excess > 0.0)
        if violated.size == 0:
            return p_matrix
        worst = violated[np.argsort(excess[violated[:, 0], violated[:, 1]])[::-1][:CUTS_PER_ROUND]]
        active.update(map(tuple, worst.tolist()))
    return None


def certify_node(parameters, problem, settings, solver) -> tuple[float, np.ndarray, float]:
    """Bisection on T for one node: (tau_max, P, constant-interval limit)."""
    tau_min, step, margin = problem.tau_min, settings["tau_step"], settings["tau_margin"]
    limit = taumax.constant_interval_limit(parameters, problem.gains, tau_min, step, settings["tau_stop"])
    count_all = int(np.floor((limit * (1 + margin) - tau_min) / step)) + 2
    taus = tau_min + step * np.arange(count_all)
    phi = taumax.uniform_transitions(parameters, problem.gains, tau_min, step, count_all)

    def grid_count(t_candidate: float) -> int:
        return int(np.searchsorted(taus, t_candidate * (1 + margin), side="right")) + 1

    best = certify(phi, taus, grid_count(tau_min), settings["decay_rate"], solver)
    if best is None:
        raise RuntimeError(f"no certificate even at tau_min = {tau_min} for parameters {parameters.tolist()}")
    low, high = tau_min, limit
    while high - low > settings["bisection_tolerance"]:
        middle = 0.5 * (low + high)
        p_matrix = certify(phi, taus, grid_count(middle), settings["decay_rate"], solver)
        if p_matrix is None:
            high = middle
        else:
            low, best = middle, p_matrix
    return low, best, limit


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models-dir", type=Path, default=None, help="output directory (default: repo models/)")
    parser.add_argument("--config", type=Path, default=None, help="YAML ProblemConfig mapping (default: defaults)")
    parser.add_argument("--grid", type=int, nargs=2, default=list(taumax.DEFAULT_GRID_SHAPE), metavar=("N_V", "N_W"))
    parser.add_argument("--decay-rate", type=float, default=0.05, help="certified decay of x'Px per second")
    parser.add_argument("--tau-step", type=float, default=0.005, help="tau grid step of the LMI [s]")
    parser.add_argument("--tau-margin", type=float, default=0.02, help="relative margin of the tau grid beyond T")
    parser.add_argument("--solver", default="CLARABEL", choices=["CLARABEL", "SCS"])
    args = parser.parse_args(argv)

    problem = from_mapping(ProblemConfig, yaml.safe_load(args.config.read_text()) if args.config else None)
    models_dir = args.models_dir or default_models_dir()
    settings = {"decay_rate": args.decay_rate, "tau_step": args.tau_step, "tau_margin": args.tau_margin,
                "tau_stop": 5.0, "bisection_tolerance": args.tau_step}
    v_axis, w_axis = taumax.reference_grid(problem.domain, tuple(args.grid))
    samples = taumax.grid_parameter_samples(v_axis, w_axis, problem)
    shape = (v_axis.size, w_axis.size)
    tau_max, limits, certificates = np.zeros(shape), np.zeros(shape), np.zeros(shape + (3, 3))
    started = time.monotonic()
    for i_v, i_w in tqdm(np.ndindex(shape), total=v_axis.size * w_axis.size, desc="tau_max LMI nodes"):
        tau_max[i_v, i_w], certificates[i_v, i_w], limits[i_v, i_w] = certify_node(
            samples[i_v, i_w], problem, settings, args.solver)

    models_dir.mkdir(parents=True, exist_ok=True)
    table_path = models_dir / taumax.LMI_TABLE_FILE
    arrays = {key: np.asarray(value, dtype=np.float64) for key, value in settings.items()}
    arrays.update(taumax.table_settings(problem))
    np.savez_compressed(table_path, v_axis=v_axis, w_axis=w_axis, tau_max=tau_max, P=certificates,
                        constant_limit=limits, tau_min=np.float64(problem.tau_min),
                        samples_per_axis=np.float64(taumax.SAMPLES_PER_AXIS), **arrays)
    card = {
        "file": taumax.LMI_TABLE_FILE,
        "sha256": taumax.file_sha256(table_path),
        "generated_by": "scripts/generate_tau_max_table.py",
        "solver": args.solver,
        "cvxpy_version": cp.__version__,
        "generation_seconds": round(time.monotonic() - started, 1),
        "grid_shape": list(shape),
        "settings": settings,
        "problem": {"gains": problem.to_dict()["gains"], "e_w_half_width": list(problem.noise.e_w_half_width),
                    "v_r_range": list(problem.domain.v_r_range), "w_r_range": list(problem.domain.w_r_range),
                    "tau_min": problem.tau_min},
        "tau_max_range": [float(tau_max.min()), float(tau_max.max())],
        "description": "Certified arbitrary-interval tau_max of the linearised ZOH loop per w_hat node; "
                       "see selftrig_ros.core.stability.taumax.",
    }
    (models_dir / taumax.LMI_CARD_FILE).write_text(json.dumps(card, indent=2) + "\n")
    print(f"wrote {table_path} ({table_path.stat().st_size} bytes), tau_max in "
          f"[{tau_max.min():.3f}, {tau_max.max():.3f}] s, limits in [{limits.min():.3f}, {limits.max():.3f}] s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
