"""A value linear in its coefficients: a quadratic far field plus a windowed polynomial (docs/vi_tradeoff.md, "LSPI")."""

from __future__ import annotations

import functools
import itertools
import math
from typing import TYPE_CHECKING, Mapping

import numpy as np
import torch

from selftrig_ros.core.config import Domain
from selftrig_ros.core.dp.approximators.base import (_PREDICT_CHUNK, _WIDTH, _as_targets, _check_reference_cost,
                                                  _check_state, _config_dict, _domain_box, _positive_int, _settings,
                                                  _step_scale)
from selftrig_ros.core.dp.approximators.quadratic_residual import c2_window, quadratic_features
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.validation import as_batch, finite_number

if TYPE_CHECKING:  # the module loads numba; at_reference imports it when called
    from selftrig_ros.core.dp.kernels import ReferenceValue

#: The degree of the far field: phi's monomials of degree <= 2 (a free quadratic form, 14 terms).
FAR_DEGREE = 2
#: Highest near-field degree: the kernels raise phi to whole powers by repeated products.
MAX_DEGREE = 8


@_settings
class PolynomialSettings:
    """Constructor configuration of :class:`PolynomialApproximator`.

    ``degree`` is the near field's total degree (55 functions at 4, 140 at 6: :func:`monomial_exponents`);
    ``window_radius`` [m] and ``window_heading`` [rad] are the semi-axes of the C^2 window the
    near field is multiplied by (exactly zero beyond them: there the value is the quadratic far
    field). ``window_radius`` 0 (the default) = no window and no separate far field: the value is
    the one polynomial everywhere; with the window, LSPI ended 5% above periodic sampling at
    S = 0.001 where the plain polynomial is level with it (docs/vi_tradeoff.md, "LSPI").
    ``initial_value`` [cost units] is the constant at construction (every other coefficient 0).
    """

    degree: int = 4
    window_radius: float = 0.0
    window_heading: float = 1.2
    initial_value: float = 0.0

    def __post_init__(self) -> None:
        _positive_int("degree", self.degree)
        if self.degree > MAX_DEGREE:
            raise ConfigError(f"degree must be <= {MAX_DEGREE}, got {self.degree!r}")
        finite_number("window_radius", self.window_radius)
        if self.window_radius < 0:
            raise ConfigError(f"window_radius must be >= 0 [m] (0 = no window), got {self.window_radius!r}")
        finite_number("window_heading", self.window_heading, above=0)
        if self.window_heading > math.pi:
            raise ConfigError(f"window_heading must lie in (0, pi], got {self.window_heading!r}")
        finite_number("initial_value", self.initial_value)


def monomial_exponents(degree: int) -> np.ndarray:
    """Exponents (F, 4) of the monomials of phi = (x1, x2, sin x3, 1 - cos x3) of total degree <=
    ``degree`` that are linearly independent as functions of x, by degree then lexicographically
    (the constant first): sin^2 x3 = 2 (1 - cos x3) - (1 - cos x3)^2, so every monomial with
    sin x3 squared or higher is a combination of others, and sin x3 appears to the power 0 or 1
    (55 functions at degree 4, of the 70 monomials). A redundant basis makes LSTD's matrix
    singular."""
    exponents = [e for e in itertools.product(range(degree + 1), repeat=4) if sum(e) <= degree and e[2] <= 1]
    return np.array(sorted(exponents, key=lambda e: (sum(e), tuple(-v for v in e))), dtype=np.int64)


class PolynomialApproximator:
    """V(f) = sum_j theta_j m_j(phi) + g(x) sum_k eta_k n_k(phi): linear in (theta, eta)
    (without a window, ``window_radius`` 0: V(f) = sum_k eta_k n_k(phi)).

    phi = (x1, x2, sin x3, 1 - cos x3) (:func:`quadratic_features`), m_j the independent monomials
    of phi of degree <= 2 (the far field: a quadratic form, constant and linear term included),
    n_k those of degree <= ``degree`` (the near field; :func:`monomial_exponents`), g the C^2
    window of quadratic_residual
    (:func:`c2_window`). Feature rows are clipped to the domain box first, like every
    approximator here; the reference columns (v_r, w_r) are not inputs: the value is that of the
    one reference it was fitted at (a segment model's, as a member of a cost bank).

    Being linear in its coefficients, a policy's value on this basis is one linear solve
    (LSTD: value_iteration's ``method: lspi``), and :meth:`fit_step` is the exact least-squares
    projection of the targets, not a gradient step. ``basis`` gives the design matrix.
    """

    kind = "polynomial"

    def __init__(self, settings: PolynomialSettings, domain: Domain) -> None:
        self.settings = settings
        self.domain = domain
        centre, half = _domain_box(domain)
        self._low, self._high = centre - half, centre + half
        far = monomial_exponents(FAR_DEGREE) if settings.window_radius > 0 else np.empty((0, 4), dtype=np.int64)
        self.exponents = np.concatenate([far, monomial_exponents(settings.degree)])
        """(F, 4) exponents of the terms: the ``global_terms`` far-field ones first, then the windowed."""
        self.global_terms = far.shape[0]
        coefficients = torch.zeros(self.exponents.shape[0], dtype=torch.float64)
        coefficients[0] = float(settings.initial_value)  # the constant, of the far field or the polynomial
        self._params = {"coefficients": coefficients}
        self._view = coefficients.numpy()
        self._step_scale = 1.0

    def basis(self, features: np.ndarray) -> np.ndarray:
        """The design matrix at ``features`` (N, 5) -> (N, F): each term at each (clipped) row."""
        x = self._clipped(features)
        phi = quadratic_features(x)
        # Powers 0..degree of each feature by repeated products, then one gather per feature:
        # a power per term and row (np.power) took most of a Bellman backup's time.
        powers = np.empty((4, self.settings.degree + 1, x.shape[0]))
        powers[:, 0] = 1.0
        for k in range(1, self.settings.degree + 1):
            powers[:, k] = powers[:, k - 1] * phi.T
        e = self.exponents
        monomials = (powers[0, e[:, 0]] * powers[1, e[:, 1]] * powers[2, e[:, 2]] * powers[3, e[:, 3]]).T
        if self.settings.window_radius > 0:
            monomials[:, self.global_terms:] *= c2_window(x, self.settings.window_radius,
                                                          self.settings.window_heading)[:, None]
        return monomials

    def _clipped(self, features: np.ndarray) -> np.ndarray:
        array = as_batch(features, _WIDTH, "features")
        return np.minimum(np.maximum(array, self._low), self._high)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Values at ``features`` (N, 5) -> (N,) float64, cost units."""
        array = as_batch(features, _WIDTH, "features")
        out = np.empty(array.shape[0])
        for start in range(0, array.shape[0], _PREDICT_CHUNK):
            out[start:start + _PREDICT_CHUNK] = self.basis(array[start:start + _PREDICT_CHUNK]) @ self._view
        return out

    def fit_step(self, features: np.ndarray, targets: np.ndarray) -> float:
        """Move the coefficients to the least-squares fit of ``targets`` (N,), by the step scale:
        theta + scale (theta_ls - theta) (1 = the projection itself).

        Returns
        -------
        float
            Mean squared error on the batch before the update, cost units squared.
        """
        design = self.basis(features)
        target_array = _as_targets(targets, design.shape[0])
        before = float(np.mean((design @ self._view - target_array) ** 2))
        solution = np.linalg.lstsq(design, target_array, rcond=None)[0]
        self.set_coefficients(self._view + self._step_scale * (solution - self._view))
        return before

    @property
    def coefficients(self) -> np.ndarray:
        """A copy of the coefficients (F,), in the order of :attr:`exponents`."""
        return self._view.copy()

    def set_coefficients(self, coefficients: np.ndarray) -> None:
        """Replace every coefficient, (F,) finite floats in the order of :attr:`exponents`."""
        self.load_state_dict({"coefficients": torch.as_tensor(np.asarray(coefficients, dtype=np.float64))})

    def at_reference(self, w_hat: np.ndarray, sampling_cost: float | None = None) -> ReferenceValue:
        """:meth:`predict` for the compiled decision (core.dp.kernels): the terms and the window.
        ``w_hat`` is not an input of this value; no sampling cost is."""
        from selftrig_ros.core.dp import kernels  # numba: only deciding processes load it

        _check_reference_cost(_WIDTH, sampling_cost)
        return kernels.polynomial_member(self._kernel_reals, self.exponents.astype(np.float64), self._view,
                                         self.global_terms)

    @functools.cached_property
    def _kernel_reals(self) -> np.ndarray:
        from selftrig_ros.core.dp import kernels

        reals = np.zeros(kernels.REALS)
        reals[kernels.BOX_LOW:kernels.BOX_LOW + 3], reals[kernels.BOX_HIGH:kernels.BOX_HIGH + 3] = self._low[:3], self._high[:3]
        windowed = self.settings.window_radius > 0  # without a window, d = 0 everywhere: the window is 1
        reals[kernels.RADIUS_SQUARED] = self.settings.window_radius ** 2 if windowed else math.inf
        reals[kernels.HEADING_SQUARED] = self.settings.window_heading ** 2 if windowed else math.inf
        return reals

    # -- protocol plumbing -----------------------------------------------------------------
    def state_dict(self) -> dict[str, torch.Tensor]:
        return {key: tensor.clone() for key, tensor in self._params.items()}

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        _check_state(self.kind, state, {key: tuple(tensor.shape) for key, tensor in self._params.items()})
        self._params["coefficients"].copy_(state["coefficients"])  # in place: the numpy view stays valid

    def config(self) -> dict:
        return _config_dict(self.kind, self.settings, self.domain)

    def set_step_scale(self, scale: float) -> None:
        self._step_scale = _step_scale(scale)

    def clone(self) -> "PolynomialApproximator":
        copy = PolynomialApproximator(self.settings, self.domain)
        copy.load_state_dict(self.state_dict())
        copy._step_scale = self._step_scale
        return copy
