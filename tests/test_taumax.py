"""tau_max providers (docs/design.md 1.5): linearisation, MATI formula, shipped LMI certificates, lookup.

The shipped certificates are re-verified with numpy/scipy only (no cvxpy).
"""

import dataclasses
import hashlib
import json
import shutil

import numpy as np
import pytest

from selftrig_ros.core.stability import taumax
from selftrig_ros.core.config import Gains, ProblemConfig
from selftrig_ros.core.errors import ConfigError, InvalidInputError, ModelFileError
from selftrig_ros.core.dynamics.model import control_law, error_derivative, flow
from selftrig_ros.core.paths import default_models_dir

PROBLEM = ProblemConfig()
CASE_STUDY = np.array([[1.0, 1.0], [0.6, 0.15], [2.0, 2.0]])


@pytest.fixture(scope="module")
def lmi():
    return taumax.LmiTauMax(problem=PROBLEM)


@pytest.fixture(scope="module")
def mati():
    return taumax.MatiTauMax(problem=PROBLEM)


@pytest.fixture(scope="module")
def node_limits():
    """Constant-interval stability limit of every node (robust over its parameter points)."""
    v_axis, w_axis = taumax.reference_grid(PROBLEM.domain)
    return taumax.constant_interval_limit(taumax.grid_parameter_samples(v_axis, w_axis, PROBLEM), PROBLEM.gains, PROBLEM.tau_min)


def true_speed_parameters(w_hat: np.ndarray) -> np.ndarray:
    """(N, 3, 3): for each row of (N, 2) w_hat, the points (v_hat, w_hat_r, v_p) with v_p at the
    low end, middle and high end of its true-speed interval (e_w box clipped to the true-reference
    box).

    The angular component of e_w does not enter the linear part (module docstring; the Jacobian
    test checks it), so v_p is the only uncertain parameter at a given w_hat.
    """
    w_hat = np.atleast_2d(np.asarray(w_hat, dtype=np.float64))
    a_v = PROBLEM.noise.e_w_half_width[0]
    v_lo, v_hi = PROBLEM.domain.v_r_range
    low, high = (np.clip(w_hat[:, 0] + e_v, v_lo + a_v, v_hi - a_v) for e_v in (-a_v, a_v))
    v_true = low[:, None] + (high - low)[:, None] * np.array([0.0, 0.5, 1.0])
    return np.stack(np.broadcast_arrays(w_hat[:, :1], w_hat[:, 1:], v_true), axis=-1)


def e_w_vertex_parameters(w_hat: np.ndarray) -> np.ndarray:
    """(2, 3) (v_hat, w_hat_r, v_p) at the e_w box vertices (the 4 vertices give 2 distinct rows)."""
    return true_speed_parameters(w_hat)[0, [0, 2]]


def contraction_excess(phi: np.ndarray, p_matrices: np.ndarray, taus: np.ndarray, rate: float) -> np.ndarray:
    """Largest eigenvalue of Phi' P Phi - (1 - rate tau) P over the parameter points.

    phi : (sets, S, M, 3, 3) transitions at the taus, (M,) or (sets, M); p_matrices : (sets, 3, 3).
    Returns (sets, M); < 0 where P certifies the decay factor (1 - rate tau) at all S points.
    """
    p_b = p_matrices[:, None, None]
    factor = (1.0 - rate * np.asarray(taus))[..., None, :, None, None]
    excess = np.swapaxes(phi, -1, -2) @ p_b @ phi - factor * p_b
    return np.linalg.eigvalsh(excess)[..., -1].max(axis=1)


def nearest_node(axis: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Index of the node nearest to each value (its dual cell), ties to the lower index.

    A tie is a distance within 1e-12 of the smallest: on a cell boundary the two distances differ
    by rounding only.
    """
    distance = np.abs(values[:, None] - axis[None, :])
    return np.argmax(distance <= distance.min(axis=1, keepdims=True) + 1e-12, axis=1)


def dual_cell_edges(axis: np.ndarray) -> np.ndarray:
    """Inner dual-cell boundaries: the midpoints between neighbouring nodes."""
    return 0.5 * (axis[1:] + axis[:-1])


# ------------------------------------------------------------------------------------------
# Linearisation and the transition matrix


def test_closed_loop_matrix_matches_finite_difference_jacobian():
    rng = np.random.default_rng(3)
    for _ in range(5):
        w_hat = np.array([rng.uniform(0.2, 2.4), rng.uniform(-0.2, 2.4)])
        w_true = w_hat - rng.uniform(-0.3, 0.3, 2)
        a_matrix, b_matrix, k_matrix = taumax.linearised_error_loop(w_hat, Gains(), w_true=w_true)

        def closed_loop_rhs(x):
            return error_derivative(x, control_law(x, np.tile(w_hat, (len(x), 1)), Gains()), np.tile(w_true, (len(x), 1)))

        step = 1e-6
        jacobian = np.column_stack([
            (closed_loop_rhs(step * np.eye(3)[[j]]) - closed_loop_rhs(-step * np.eye(3)[[j]]))[0] / (2 * step)
            for j in range(3)
        ])
        np.testing.assert_allclose(a_matrix + b_matrix @ k_matrix, jacobian, atol=1e-7)
        # and B is the input Jacobian at the held input, A the state Jacobian with u frozen
        u0 = control_law(np.zeros((1, 3)), w_hat[None], Gains())
        input_jacobian = np.column_stack([
            (error_derivative(np.zeros(3), u0[0] + step * np.eye(2)[j], w_true)
             - error_derivative(np.zeros(3), u0[0] - step * np.eye(2)[j], w_true)) / (2 * step) for j in range(2)
        ])
        np.testing.assert_allclose(b_matrix, input_jacobian, atol=1e-7)


def test_linearisation_is_batched_and_nominal_by_default():
    w_ref = np.array([[1.0, 0.5], [2.0, -0.1]])
    a_batch, b_batch, k_batch = taumax.linearised_error_loop(w_ref, Gains())
    assert a_batch.shape == (2, 3, 3) and b_batch.shape == (2, 3, 2) and k_batch.shape == (2, 2, 3)
    a_single, _, k_single = taumax.linearised_error_loop(w_ref[1], Gains())
    np.testing.assert_array_equal(a_single, a_batch[1])
    np.testing.assert_array_equal(k_single, k_batch[1])
    with pytest.raises(InvalidInputError, match=r"\(3,\)"):
        taumax.linearised_error_loop(np.ones(3), Gains())


def test_zoh_transition_matches_small_signal_exact_flow():
    """Phi(tau) x0 = exact nonlinear ZOH flow to first order in x0 (e_w = 0, x = 0 equilibrium)."""
    w_hat = np.array([1.3, 0.7])
    a_matrix, b_matrix, k_matrix = taumax.linearised_error_loop(w_hat, Gains())
    x0 = 1e-6 * np.array([[0.6, -0.8, 0.5]])
    for tau in (0.01, 0.4, 1.5):
        phi = taumax.zoh_transition(a_matrix, b_matrix, k_matrix, tau)
        exact = flow(x0, control_law(x0, w_hat[None], Gains()), w_hat[None], np.array([tau]))
        np.testing.assert_allclose(exact[0], phi @ x0[0], atol=1e-11)
    np.testing.assert_allclose(taumax.zoh_transition(a_matrix, b_matrix, k_matrix, 0.0), np.eye(3), atol=1e-15)


def test_uniform_transitions_equal_expm_per_tau():
    parameters = taumax.cell_parameter_samples(1.0, 1.0, (0.1, 0.1), PROBLEM)
    taus = 0.01 + 0.025 * np.arange(60)
    np.testing.assert_allclose(
        taumax.uniform_transitions(parameters, PROBLEM.gains, 0.01, 0.025, 60),
        taumax.transitions(parameters, PROBLEM.gains, taus), atol=1e-12)


def test_parameter_samples_cover_dual_cell_and_true_speed_interval():
    samples = taumax.cell_parameter_samples(1.0, 1.0, (0.1, 0.12), PROBLEM)
    assert samples.shape == (27, 3)
    np.testing.assert_allclose(np.unique(samples[:, 0]), [0.9, 1.0, 1.1])
    np.testing.assert_allclose(np.unique(samples[:, 1]), [0.88, 1.0, 1.12])
    # v_p spans v_hat +- 0.3 inside the box of true references [0.5, 2.1]
    at_node = samples[samples[:, 0] == 1.0][:, 2]
    np.testing.assert_allclose(np.unique(at_node), [0.7, 1.0, 1.3])
    edge = taumax.cell_parameter_samples(0.2, -0.2, (0.1, 0.12), PROBLEM)
    assert edge[:, 2].min() == pytest.approx(0.5) and edge[:, 0].min() == pytest.approx(0.2)


# ------------------------------------------------------------------------------------------
# MATI


def test_mati_formula_branches_and_continuity():
    lipschitz = 2.0
    gamma_above = 5.0
    r = np.sqrt((gamma_above / lipschitz) ** 2 - 1)
    assert taumax.mati_bound(gamma_above, lipschitz) == pytest.approx(np.arctan(r) / (lipschitz * r))
    assert taumax.mati_bound(lipschitz, lipschitz) == pytest.approx(1.0 / lipschitz)
    gamma_below = 1.0
    r = np.sqrt(1 - (gamma_below / lipschitz) ** 2)
    assert taumax.mati_bound(gamma_below, lipschitz) == pytest.approx(np.arctanh(r) / (lipschitz * r))
    for side in (1 - 1e-7, 1 + 1e-7):
        assert taumax.mati_bound(side * lipschitz, lipschitz) == pytest.approx(1 / lipschitz, rel=1e-6)
    gammas = np.linspace(0.2, 20.0, 500)
    assert np.all(np.diff(taumax.mati_bound(gammas, lipschitz)) < 0)
    with pytest.raises(InvalidInputError):
        taumax.mati_bound(0.0, 1.0)


def test_hinf_norm_bounds_a_dense_frequency_sweep():
    parameters = np.array([[1.0, 1.0, 0.7], [2.0, 2.0, 2.1], [0.6, 0.15, 0.5]])
    lipschitz, gamma_e = taumax.mati_constants(parameters, PROBLEM.gains)
    k1, k2, k3 = 1.5, 1.2, 1.1
    np.testing.assert_allclose(lipschitz, np.maximum(k1, np.hypot(k2 * parameters[:, 0], k3)))
    a_matrix, b_matrix, k_matrix = taumax.linearised_error_loop(
        parameters[:, :2], PROBLEM.gains, w_true=parameters[:, [2, 1]])
    closed_loop, feedback = a_matrix + b_matrix @ k_matrix, b_matrix @ k_matrix
    frequencies = np.linspace(0.0, 50.0, 50001)
    response = closed_loop[:, None] @ np.linalg.solve(
        1j * frequencies[None, :, None, None] * np.eye(3) - closed_loop[:, None], feedback[:, None])
    sweep = np.linalg.svd(response, compute_uv=False).max(axis=(1, 2))
    assert np.all(gamma_e >= sweep * (1 - 1e-9))
    np.testing.assert_allclose(gamma_e, sweep, rtol=1e-4)


def test_mati_node_values_are_the_minimum_over_their_parameter_points(mati):
    v_axis, w_axis = taumax.reference_grid(PROBLEM.domain)
    samples = taumax.grid_parameter_samples(v_axis, w_axis, PROBLEM)[5][7]
    lipschitz, gamma_e = taumax.mati_constants(samples, PROBLEM.gains)
    assert mati.node_values[5, 7] == pytest.approx(taumax.mati_bound(gamma_e, lipschitz).min())


# ------------------------------------------------------------------------------------------
# Every bound lies below the constant-interval stability limit


def test_every_provider_is_below_the_constant_interval_limit_at_every_node(lmi, mati, node_limits):
    assert np.all(lmi.node_values < node_limits)
    assert np.all(mati.node_values < node_limits)
    assert taumax.ConstantTauMax(problem=PROBLEM).value < node_limits.min()
    # the stored limits agree with this recomputation
    np.testing.assert_allclose(lmi.settings["constant_limit"], node_limits, atol=1e-12)
    # MATI is the conservative one
    assert np.all(mati.node_values <= lmi.node_values)


def test_case_study_bounds_are_below_the_local_constant_interval_limit(lmi, mati):
    for w_hat in CASE_STUDY:
        limit = taumax.constant_interval_limit(e_w_vertex_parameters(w_hat), PROBLEM.gains, PROBLEM.tau_min)
        for provider in (lmi, mati, taumax.ConstantTauMax(problem=PROBLEM)):
            assert PROBLEM.tau_min < provider(w_hat)[0] < limit, (provider.name, w_hat)


# ------------------------------------------------------------------------------------------
# LMI certificates, re-verified with numpy


def test_shipped_certificates_hold_up_to_each_node_bound(lmi):
    """P > 0 and Phi' P Phi - P < 0 on a tau grid incommensurate with the generation grid, up to
    and at tau_max, at the node and its dual-cell corners, each at the e_w vertices."""
    v_axis, w_axis = lmi.settings["v_axis"], lmi.settings["w_axis"]
    half = 0.5 * np.array([v_axis[1] - v_axis[0], w_axis[1] - w_axis[0]])
    box_low, box_high = np.array([v_axis[0], w_axis[0]]), np.array([v_axis[-1], w_axis[-1]])
    corners = np.array([[0, 0], [-1, -1], [-1, 1], [1, -1], [1, 1]])
    shape = lmi.node_values.shape
    parameters = np.array([
        np.concatenate([e_w_vertex_parameters(point) for point in
                        np.clip(np.array([v_axis[i_v], w_axis[i_w]]) + corners * half, box_low, box_high)])
        for i_v, i_w in np.ndindex(shape)])  # (nodes, 10, 3)
    p_matrices = lmi.certificates.reshape(-1, 3, 3)
    tau_max = lmi.node_values.reshape(-1)
    np.testing.assert_allclose(p_matrices, np.swapaxes(p_matrices, 1, 2), atol=1e-12)
    assert np.linalg.eigvalsh(p_matrices)[:, 0].min() > 0

    step = 0.0037
    count = int((tau_max.max() - PROBLEM.tau_min) / step) + 1
    taus = PROBLEM.tau_min + step * np.arange(count)
    phi = taumax.uniform_transitions(parameters.reshape(-1, 3), PROBLEM.gains, PROBLEM.tau_min, step, count)
    phi = phi.reshape(parameters.shape[:2] + (count, 3, 3))
    certified = taus[None, :] <= tau_max[:, None]
    assert np.all(contraction_excess(phi, p_matrices, taus, 0.0)[certified] < 0)
    # the certified decay (1 - rate tau / 2) holds as well
    decay_rate = float(lmi.settings["decay_rate"])
    assert np.all(contraction_excess(phi, p_matrices, taus, 0.5 * decay_rate)[certified] < 0)
    # exactly at tau_max
    phi_end = np.array([taumax.transitions(parameters[j], PROBLEM.gains, tau_max[j:j + 1])[:, 0]
                        for j in range(tau_max.size)])
    decrease_end = np.swapaxes(phi_end, -1, -2) @ p_matrices[:, None] @ phi_end - p_matrices[:, None]
    assert np.linalg.eigvalsh(decrease_end).max() < 0


def test_certificate_fails_clearly_beyond_the_constant_interval_limit(lmi, node_limits):
    """The check above can fail: at the node's limit + a margin Phi is not Schur, so no P works."""
    v_axis, w_axis = taumax.reference_grid(PROBLEM.domain)
    parameters = taumax.grid_parameter_samples(v_axis, w_axis, PROBLEM)[6][6]
    phi = taumax.transitions(parameters, PROBLEM.gains, np.array([node_limits[6, 6] + 0.05]))
    p_matrix = lmi.certificates[6, 6]
    decrease = np.swapaxes(phi, -1, -2) @ p_matrix @ phi - p_matrix
    assert np.linalg.eigvalsh(decrease).max() > 0


# ------------------------------------------------------------------------------------------
# Lookup


def random_w_hat(count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(*PROBLEM.domain.v_r_range, count), rng.uniform(*PROBLEM.domain.w_r_range, count)])


def test_lookup_reads_the_node_whose_dual_cell_holds_w_hat(lmi, mati, node_limits):
    w_hat = random_w_hat(2000, 7)
    v_axis, w_axis = taumax.reference_grid(PROBLEM.domain)
    i_v, i_w = nearest_node(v_axis, w_hat[:, 0]), nearest_node(w_axis, w_hat[:, 1])
    # the nearest node's dual cell holds w_hat
    assert np.all(np.abs(w_hat[:, 0] - v_axis[i_v]) <= 0.5 * (v_axis[1] - v_axis[0]) + 1e-12)
    assert np.all(np.abs(w_hat[:, 1] - w_axis[i_w]) <= 0.5 * (w_axis[1] - w_axis[0]) + 1e-12)
    for provider in (lmi, mati):
        values = provider(w_hat)
        assert values.shape == (2000,)
        np.testing.assert_array_equal(values, provider.node_values[i_v, i_w])
        assert np.all(values >= PROBLEM.tau_min)
        assert np.all(values < node_limits[i_v, i_w])  # below the cell's constant-interval limit
        # exactly at a node: the node's own bound
        assert provider(np.array([v_axis[4], w_axis[9]]))[0] == provider.node_values[4, 9]


def test_lookup_on_a_dual_cell_boundary_uses_the_lower_index_node(lmi, mati):
    v_axis, w_axis = taumax.reference_grid(PROBLEM.domain)
    v_edges, w_edges = dual_cell_edges(v_axis), dual_cell_edges(w_axis)
    rows = [(v_edges[3], w_axis[6], 3, 6),  # between nodes (3, 6) and (4, 6)
            (v_axis[2], w_edges[8], 2, 8),  # between (2, 8) and (2, 9)
            (v_edges[7], w_edges[0], 7, 0),  # where the cells of (7..8, 0..1) meet
            (v_axis[-1], w_axis[0], 11, 0)]  # a box corner: the corner node
    w_hat = np.array([row[:2] for row in rows])
    expected = tuple(np.array([row[2:] for row in rows]).T)
    for provider in (lmi, mati):
        np.testing.assert_array_equal(provider(w_hat), provider.node_values[expected])
        # just past an edge: the upper node
        np.testing.assert_array_equal(provider(np.array([[v_edges[3] + 1e-9, w_axis[6]]])), provider.node_values[4, 6])
    # and the test means something: the two nodes sharing each edge differ
    assert lmi.node_values[3, 6] != lmi.node_values[4, 6] and lmi.node_values[2, 8] != lmi.node_values[2, 9]


def test_lmi_lookup_is_certified_at_w_hat_itself(lmi):
    """The safety property of the lookup: the certificate P of the node it reads satisfies
    Phi_p(tau)' P Phi_p(tau) < (1 - rate tau / 2) P (the acceptance of the certificate tests) at
    p = (v_hat, w_hat_r, v_p) of w_hat itself, v_p at both ends and the middle of its true-speed
    interval, for every tau up to the returned bound: random w_hat inside the dual cells and w_hat
    on the cell boundaries (read from the lower node), not only the 27 points P was built on."""
    v_axis, w_axis = lmi.settings["v_axis"], lmi.settings["w_axis"]
    v_edges, w_edges = dual_cell_edges(v_axis), dual_cell_edges(w_axis)
    rng = np.random.default_rng(19)
    on_v_edge = np.column_stack([rng.choice(v_edges, 40), rng.uniform(*PROBLEM.domain.w_r_range, 40)])
    on_w_edge = np.column_stack([rng.uniform(*PROBLEM.domain.v_r_range, 40), rng.choice(w_edges, 40)])
    meeting = np.column_stack([rng.choice(v_edges, 20), rng.choice(w_edges, 20)])
    w_hat = np.vstack([random_w_hat(250, 11), on_v_edge, on_w_edge, meeting])
    bounds = lmi(w_hat)
    i_v, i_w = nearest_node(v_axis, w_hat[:, 0]), nearest_node(w_axis, w_hat[:, 1])
    np.testing.assert_array_equal(bounds, lmi.node_values[i_v, i_w])  # the lookup read that node
    p_matrices = lmi.certificates[i_v, i_w]
    parameters = true_speed_parameters(w_hat)  # (N, 3, 3)

    step = 0.0037  # incommensurate with the generation grid, as in the node test above
    count = int((bounds.max() - PROBLEM.tau_min) / step) + 1
    taus = PROBLEM.tau_min + step * np.arange(count)
    phi = taumax.uniform_transitions(parameters.reshape(-1, 3), PROBLEM.gains, PROBLEM.tau_min, step, count)
    phi = phi.reshape(parameters.shape[:2] + (count, 3, 3))
    rate = 0.5 * float(lmi.settings["decay_rate"])
    excess = contraction_excess(phi, p_matrices, taus, rate)
    assert np.all(excess[taus[None, :] <= bounds[:, None]] < 0)
    # exactly at the returned bound
    phi_end = taumax.zoh_transition(*taumax._loop_matrices(parameters.reshape(-1, 3), PROBLEM.gains), np.repeat(bounds, 3))
    phi_end = phi_end.reshape(parameters.shape[:2] + (1, 3, 3))
    assert np.all(contraction_excess(phi_end, p_matrices, bounds[:, None], rate) < 0)


def test_lookup_outside_the_grid_raises_naming_the_row(lmi, mati):
    w_hat = np.array([[1.0, 1.0], [2.5, 1.0]])
    for provider in (lmi, mati):
        with pytest.raises(InvalidInputError, match=r"row 1 = \[2\.5, 1\.0\]"):
            provider(w_hat)
        with pytest.raises(InvalidInputError, match=r"row 2 .*outside the tau_max grid"):
            provider(np.array([[1.0, 1.0], [0.2, -0.2], [1.0, -0.2 - 1e-6]]))
    assert lmi(np.array([2.4, 2.4])).shape == (1,)  # the box edge is inside
    np.testing.assert_array_equal(lmi(np.array([2.4 + 1e-10, -0.2 - 1e-10])), lmi.node_values[-1, 0])  # tolerance


# ------------------------------------------------------------------------------------------
# Construction, validation, files, describe()


@pytest.mark.parametrize("value", [0.0, -0.2, float("nan"), float("inf"), 0.005, True, "0.3"])
def test_constant_provider_rejects_bad_values_naming_them(value):
    with pytest.raises(ConfigError, match=repr(value).replace("(", r"\(").replace(")", r"\)")):
        taumax.ConstantTauMax(problem=PROBLEM, value=value)


def test_constant_provider_and_factory():
    provider = taumax.make_tau_max({"name": "constant", "value": 0.5}, PROBLEM)
    np.testing.assert_array_equal(provider(np.ones((4, 2))), np.full(4, 0.5))
    assert provider.describe() == {"name": "constant", "parameters": {"value": 0.5, "tau_min": 0.01}}
    assert isinstance(provider, taumax.TauMaxProvider)
    with pytest.raises(dataclasses.FrozenInstanceError):
        provider.value = 1.0
    with pytest.raises(TypeError):
        taumax.ConstantTauMax(PROBLEM, 0.5)


def test_factory_rejects_unknown_names_and_keys():
    with pytest.raises(ConfigError, match="'bogus'"):
        taumax.make_tau_max("bogus", PROBLEM)
    with pytest.raises(ConfigError, match="valu"):
        taumax.make_tau_max({"name": "constant", "valu": 0.5}, PROBLEM)
    with pytest.raises(ConfigError, match="table"):
        taumax.make_tau_max({"name": "lmi", "table": "x.npz"}, PROBLEM)
    with pytest.raises(ConfigError, match="None"):
        taumax.make_tau_max({"value": 0.5}, PROBLEM)


def test_factory_builds_each_provider(lmi):
    for name in ("lmi", "mati", "constant"):
        provider = taumax.make_tau_max(name, PROBLEM)
        assert provider.name == name
        assert provider(CASE_STUDY).shape == (3,)
    assert taumax.make_tau_max({"name": "mati", "grid_shape": [6, 5]}, PROBLEM).node_values.shape == (6, 5)


def copy_table(tmp_path):
    for name in (taumax.LMI_TABLE_FILE, taumax.LMI_CARD_FILE):
        shutil.copy(default_models_dir() / name, tmp_path / name)
    return tmp_path


def test_checksum_mismatch_raises_model_file_error(tmp_path):
    copy_table(tmp_path)
    table = tmp_path / taumax.LMI_TABLE_FILE
    data = bytearray(table.read_bytes())
    data[len(data) // 2] ^= 0xFF
    table.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="checksum mismatch"):
        taumax.LmiTauMax(problem=PROBLEM, models_dir=tmp_path)


@pytest.mark.parametrize("name", [taumax.LMI_TABLE_FILE, taumax.LMI_CARD_FILE])
def test_missing_table_or_card_raises_model_file_error(tmp_path, name):
    copy_table(tmp_path)
    (tmp_path / name).unlink()
    with pytest.raises(ModelFileError, match=f"{name}.*missing"):
        taumax.make_tau_max("lmi", PROBLEM, models_dir=tmp_path)


def test_table_for_other_gains_is_rejected(tmp_path):
    copy_table(tmp_path)
    other = ProblemConfig(gains=Gains(k1=2.0))
    with pytest.raises(ModelFileError, match="gains"):
        taumax.LmiTauMax(problem=other, models_dir=tmp_path)


def test_describe_is_json_and_names_the_table(lmi, mati):
    description = lmi.describe()
    json.dumps(description)
    table = default_models_dir() / taumax.LMI_TABLE_FILE
    assert description["name"] == "lmi"
    assert description["table_file"] == table.name  # location-independent: checkout and install agree
    assert description["sha256"] == hashlib.sha256(table.read_bytes()).hexdigest()
    assert description["parameters"]["grid_shape"] == [12, 12]
    assert description["parameters"]["decay_rate"] == pytest.approx(0.05)
    mati_description = mati.describe()
    json.dumps(mati_description)
    assert mati_description["name"] == "mati" and mati_description["parameters"]["grid_shape"] == [12, 12]


def test_shipped_table_is_small_and_plain():
    table = default_models_dir() / taumax.LMI_TABLE_FILE
    assert table.stat().st_size < 50_000
    with np.load(table, allow_pickle=False) as archive:
        assert archive["P"].shape == (12, 12, 3, 3)
        assert all(archive[key].dtype == np.float64 for key in archive.files)
