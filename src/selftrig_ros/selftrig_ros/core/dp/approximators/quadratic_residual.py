"""A quadratic far field plus a windowed residual network (docs/vi_tradeoff.md items 8, 9)."""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from selftrig_ros.core.config import Domain
from selftrig_ros.core.errors import ConfigError, ShapeError
from selftrig_ros.core.validation import as_batch, finite_number
from selftrig_ros.core.dp.approximators.base import _PREDICT_CHUNK, _TorchParameters, _WIDTH, _as_targets, _config_dict, _cost_range, _domain_box, _log_cost_inputs, _check_reference_cost, _positive_int, _settings, tanh_layer

if TYPE_CHECKING:  # the module loads numba; at_reference imports it when called
    from selftrig_ros.core.dp.kernels import ReferenceValue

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
            points.append(tuple(finite_number("segments entry", value) for value in point))
        if len(set(points)) != len(points):
            raise ConfigError(f"segments must be distinct, got {self.segments!r}")
        object.__setattr__(self, "segments", tuple(points))
        if not isinstance(self.reference_slopes, bool):
            raise ConfigError(f"reference_slopes must be true or false, got {self.reference_slopes!r}")
        finite_number("window_radius", self.window_radius, above=0)
        finite_number("window_heading", self.window_heading, above=0)
        if self.window_heading > math.pi:
            raise ConfigError(f"window_heading must lie in (0, pi], got {self.window_heading!r}")
        finite_number("residual_scale", self.residual_scale, above=0)
        finite_number("initial_value", self.initial_value)
        finite_number("lr", self.lr, above=0)
        _positive_int("steps_per_fit", self.steps_per_fit)
        finite_number("relative_scale", self.relative_scale)
        if self.relative_scale < 0:
            raise ConfigError(f"relative_scale must be >= 0 (0 = plain squared error), got {self.relative_scale!r}")



# --------------------------------------------------------------------------------------------
# Quadratic far field plus a windowed residual network
# --------------------------------------------------------------------------------------------

_QUADRATIC_WIDTH = 4
_TRIANGLE = np.triu_indices(_QUADRATIC_WIDTH)


def c2_window(features: np.ndarray, radius: float, heading: float) -> np.ndarray:
    """g(x) = max(0, 1 - d^2)^3 with d^2 = (x1^2 + x2^2) / radius^2 + 2 (1 - cos x3) / heading^2,
    (N, >= 3) rows -> (N,): a C^2 window around the origin, exactly 0 for d >= 1 (radius [m],
    heading [rad] its semi-axes)."""
    d2 = (features[:, 0] ** 2 + features[:, 1] ** 2) / radius ** 2 + 2.0 * (1.0 - np.cos(features[:, 2])) / heading ** 2
    return np.maximum(1.0 - d2, 0.0) ** 3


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
        self._low, self._high = self._centre - self._half, self._centre + self._half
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
        array[:, :_WIDTH] = np.minimum(np.maximum(array[:, :_WIDTH], self._low), self._high)
        return array

    def _terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Of clipped rows: window g (N,), residual inputs z (N, width), phi (N, 4), segment (N,),
        knot weights h (N, knots) (rows summing to 1)."""
        rho = self.settings.window_radius
        window = c2_window(x, rho, self.settings.window_heading)
        z = np.empty_like(x)
        z[:, :2] = x[:, :2] / rho
        z[:, 2] = np.sin(x[:, 2]) * self._heading_input
        z[:, 3:_WIDTH] = self._reference_inputs(x[:, 3:_WIDTH])
        if self.width == _WIDTH:
            weights = np.ones((x.shape[0], 1))
        else:
            z[:, _WIDTH] = _log_cost_inputs(x[:, _WIDTH], self.settings.sampling_cost_range)
            weights = self._knot_weights(z[:, _WIDTH])
        return window, z, quadratic_features(x), self.segment_of(x), weights

    def _reference_inputs(self, references: np.ndarray) -> np.ndarray:
        """Clipped references (v_r, w_r) (N, 2) normalised onto [-1, 1]: (N, 2)."""
        return (references - self._centre[3:]) / self._half[3:]

    def _knot_weights(self, z_cost: np.ndarray) -> np.ndarray:
        """Hat weights (N, knots) of normalised log S inputs (N,), rows summing to 1."""
        spacing = self._knots[1] - self._knots[0]
        return np.maximum(1.0 - np.abs(z_cost[:, None] - self._knots[None]) / spacing, 0.0)

    def _offsets(self, x: np.ndarray, segment: np.ndarray) -> np.ndarray:
        """Reference offsets d (N, 2) of clipped rows from their quadratic's segment point."""
        return x[:, 3:_WIDTH] - self._origins[segment]

    def segment_of(self, features: np.ndarray) -> np.ndarray:
        """Index (N,) of the quadratic each clipped row uses: its nearest segment (all 0 without segments)."""
        return self._nearest_segment(self._reference_inputs(features[:, 3:_WIDTH]))

    def _nearest_segment(self, z: np.ndarray) -> np.ndarray:
        """Index (N,) of the segment nearest each normalised reference (N, 2) (all 0 with at most one)."""
        if self._segments.shape[0] <= 1:
            return np.zeros(z.shape[0], dtype=np.int64)
        return np.argmin(((z[:, None, :] - self._segments[None]) ** 2).sum(axis=2), axis=1)

    def quadratic(self, features: np.ndarray) -> np.ndarray:
        """The quadratic part alone at ``features`` (N, width) -> (N,), cost units (the value beyond the window)."""
        x = self._clipped(features)
        _window, _z, phi, segment, weights = self._terms(x)
        return self._quadratic(phi, self._segment_rows(segment), weights, self._offsets(x, segment))

    def _segment_rows(self, segment: np.ndarray) -> list[tuple[int, Any]]:
        """(segment index, row selector) pairs: a slice for a single quadratic, masks otherwise."""
        if self._params["quadratic.constant"].shape[0] == 1:
            return [(0, slice(None))]
        return [(index, segment == index) for index in np.unique(segment)]

    def _quadratic(self, phi, groups, weights, offsets, *, p=None):
        """The quadratic part (N,) of rows with features phi (N, 4), knot weights (N, knots) and
        reference offsets (N, 2), each segment's rows given by ``groups`` ((segment, rows) pairs):
        numpy on the parameter views, or torch (differentiable) when ``p`` holds the parameter
        tensors, the arrays are tensors and the rows index tensors."""
        # One matrix product per (segment, knot) instead of gathering a factor per row: predict
        # runs on every successor of a Bellman backup (hundreds of thousands of rows).
        numpy = p is None
        p = self._views if numpy else p
        tril = np.tril if numpy else torch.tril
        slopes = self.settings.reference_slopes
        out: Any = np.zeros(phi.shape[0]) if numpy else torch.zeros(phi.shape[0], dtype=torch.float64)
        for index, rows in groups:
            block = phi[rows]
            d = offsets[rows] if slopes else None
            for knot in range(self._knots.shape[0]):
                constant = p["quadratic.constant"][index, knot]
                linear = block @ p["quadratic.linear"][index, knot]
                image = block @ tril(p["quadratic.cholesky"][index, knot])
                if d is not None:  # reference_slopes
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

    def at_reference(self, w_hat: np.ndarray, sampling_cost: float | None = None) -> ReferenceValue:
        """:meth:`predict` restricted to one reference (and S), compiled: what a decision evaluates.

        The reference picks the segment, its offset the sloped coefficients and S the knot
        weights, the same for every row: they are resolved here once, and the kernel evaluates
        the resulting quadratics (the knots of nonzero weight only) and the residual. Arguments
        and result as :meth:`MLPApproximator.at_reference
        <selftrig_ros.core.dp.approximators.mlp.MLPApproximator.at_reference>`.
        """
        from selftrig_ros.core.dp import kernels  # numba: only deciding processes load it

        _check_reference_cost(self.width, sampling_cost)
        reference = np.minimum(np.maximum(w_hat, self._low[3:]), self._high[3:])
        inputs = self._reference_inputs(reference[None, :])[0]
        active: Any = slice(None)  # without S there is one knot, of weight 1
        knot_weights = np.ones(1)
        if sampling_cost is not None:
            z_cost = _log_cost_inputs(np.array([sampling_cost]), self.settings.sampling_cost_range)
            inputs = np.append(inputs, z_cost)
            knot_weights = self._knot_weights(z_cost)[0]
            active = np.flatnonzero(knot_weights > 0)
            knot_weights = knot_weights[active]
        index = int(self._nearest_segment(inputs[None, :2])[0])
        v = self._views
        constant = v["quadratic.constant"][index, active]
        linear = v["quadratic.linear"][index, active]
        factor = v["quadratic.cholesky"][index, active]  # the kernel reads the lower triangle: tril is implied
        if self.settings.reference_slopes:  # the coefficients at this reference's offset from its segment point
            offset = reference - self._origins[index]
            constant = constant + v["quadratic.constant_slope"][index, active] @ offset
            linear = linear + offset @ v["quadratic.linear_slope"][index, active]
            factor = factor + np.einsum("akrc,k->arc", v["quadratic.cholesky_slope"][index, active], offset)
        return kernels.member(kernels.QUADRATIC_RESIDUAL, self._kernel_reals, v["residual.hidden.weight"],
                              v["residual.hidden.bias"], v["residual.output.weight"][0], v["residual.output.bias"],
                              inputs, (knot_weights, constant, linear, factor))

    @functools.cached_property
    def _kernel_reals(self) -> np.ndarray:
        """What the settings fix of this approximator's row of ``reals`` in a ReferenceValue
        (core.dp.kernels)."""
        from selftrig_ros.core.dp import kernels

        rho, rho3 = self.settings.window_radius, self.settings.window_heading
        reals = np.zeros(kernels.REALS)
        reals[kernels.BOX_LOW:kernels.BOX_LOW + 3], reals[kernels.BOX_HIGH:kernels.BOX_HIGH + 3] = self._low[:3], self._high[:3]
        reals[kernels.RADIUS_SQUARED], reals[kernels.HEADING_SQUARED], reals[kernels.RADIUS] = rho ** 2, rho3 ** 2, rho
        reals[kernels.HEADING_INPUT], reals[kernels.RESIDUAL_SCALE] = self._heading_input, self.settings.residual_scale
        return reals

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Values at ``features`` (N, width) -> (N,) float64, cost units."""
        x = self._clipped(features)
        out = np.empty(x.shape[0])
        v = self._views
        for start in range(0, x.shape[0], _PREDICT_CHUNK):
            rows = x[start:start + _PREDICT_CHUNK]
            window, z, phi, segment, weights = self._terms(rows)
            block = self._quadratic(phi, self._segment_rows(segment), weights, self._offsets(rows, segment))
            inside = np.flatnonzero(window > 0)  # beyond the window the value is the quadratic exactly
            raw = tanh_layer(z[inside], v["residual.hidden.weight"].T, v["residual.hidden.bias"], v["residual.output.weight"][0])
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
        window_np, z_np, phi_np, segment, knot_weights_np = self._terms(x)
        groups = [(index, torch.from_numpy(np.arange(x.shape[0])[rows]))
                  for index, rows in self._segment_rows(segment)]
        offsets = torch.from_numpy(self._offsets(x, segment))
        window, z, phi, knot_weights = (torch.from_numpy(a) for a in (window_np, z_np, phi_np, knot_weights_np))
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


