"""Value-function approximation architectures behind one small protocol (paper Sec. III-D).

The paper advocates no architecture; the user picks one by configuration:

``"mlp"``
    The paper's multilayer perceptron: 5 -> ``hidden`` (tanh) -> 1, trained online by a few Adam
    steps per batch (Remark 3). An *expansion* approximator: an update changes it everywhere.
``"rbf"``
    Normalised Gaussian radial-basis network: centres on a regular grid in the normalised box,
    widths tied to the spacing, kernels truncated so every update is local; weights fitted by
    normalised LMS (Kaczmarz sweeps over the batch).
``"grid"``
    Multilinear interpolation on a regular grid: a local averager in Gordon's sense (a
    *contraction* approximator); an update moves node values toward the interpolation-weighted
    average of the targets.
``"quadratic_residual"``
    A quadratic form in (x1, x2, sin x3, 1 - cos x3) plus a small tanh MLP multiplied by a
    compactly supported window around the origin: outside the window the value is exactly the
    quadratic (the far field cannot drift by extrapolation), inside it the network resolves the
    bowl where the closed loop lives (docs/vi_tradeoff.md, item 8).
``"polynomial"``
    Linear in its coefficients: a quadratic form in (x1, x2, sin x3, 1 - cos x3) everywhere plus
    every monomial of those four up to ``degree`` inside the same window; a policy's value on it
    is one linear solve (LSTD), which least-squares policy iteration (``method: lspi``) uses.
``"grid_value"``
    A solved grid value of one segment model (core.dp.reference_optimum.solve), multilinear on
    a warped grid; not fitted: it is a cost bank's far field.
``"far_field"``
    A single-S network (``near``) with the solved grid of each training reference beside it,
    deciding outside its near region (assembled by ``selftrig far-field``).
``"cost_bank"``
    One network per sampling cost S_k (``members``, any of the kinds above), blended linearly in
    log S between neighbouring knots: a value for every S in [S_1, S_K] from networks trained at
    one S each (features (N, 6), the last column S; assembled by ``selftrig bank``), optionally
    with a grid_value far field per knot that decides outside each member's near region.

Features are rows ``(x1, x2, x3, v_r, w_r)`` (see :data:`FEATURES`). Every approximator maps
them into the normalised box [-1, 1]^5 of a :class:`~selftrig_ros.core.config.Domain` (x1, x2 by
``x_half_width``, x3 by pi, v_r and w_r affinely over their ranges) and clips outside states to
the box; callers that must count such states use :func:`clip_features`.

:func:`desired_properties` measures the paper's Desired Properties (i)-(iii) for one update.

The package: :mod:`.base` (the protocol, normalisation, settings and parameter plumbing),
:mod:`.mlp`, :mod:`.local` (rbf, grid), :mod:`.quadratic_residual`, :mod:`.polynomial`, :mod:`.grid_value`, :mod:`.far_field`, :mod:`.cost_bank`, :mod:`.properties`; the
factory :func:`make_approximator` is here.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from selftrig_ros.core.dp.approximators.base import (FEATURES, ValueApproximator, _settings_from_config, _torch_generator,
                                                  clip_features)
from selftrig_ros.core.dp.approximators.cost_bank import CostBankApproximator, CostBankSettings
from selftrig_ros.core.dp.approximators.far_field import FarFieldApproximator, FarFieldSettings
from selftrig_ros.core.dp.approximators.grid_value import GridValueApproximator, GridValueSettings
from selftrig_ros.core.dp.approximators.local import GridApproximator, GridSettings, RBFApproximator, RBFSettings
from selftrig_ros.core.dp.approximators.mlp import MLPApproximator, MLPSettings
from selftrig_ros.core.dp.approximators.polynomial import PolynomialApproximator, PolynomialSettings
from selftrig_ros.core.dp.approximators.properties import desired_properties
from selftrig_ros.core.dp.approximators.quadratic_residual import (QuadraticResidualApproximator,
                                                                QuadraticResidualSettings, quadratic_features)
from selftrig_ros.core.config import Domain, from_mapping
from selftrig_ros.core.errors import ConfigError, ConfigTypeError

__all__ = ["FEATURES", "ValueApproximator", "clip_features", "desired_properties", "make_approximator",
           "quadratic_features", "MLPSettings", "MLPApproximator", "RBFSettings", "RBFApproximator", "GridSettings",
           "GridApproximator", "QuadraticResidualSettings", "QuadraticResidualApproximator", "PolynomialSettings",
           "PolynomialApproximator", "GridValueSettings", "GridValueApproximator", "FarFieldSettings",
           "FarFieldApproximator", "CostBankSettings", "CostBankApproximator"]


# --------------------------------------------------------------------------------------------
# Factory
# --------------------------------------------------------------------------------------------

_KINDS = {"mlp": MLPSettings, "rbf": RBFSettings, "grid": GridSettings,
          "quadratic_residual": QuadraticResidualSettings, "polynomial": PolynomialSettings,
          "grid_value": GridValueSettings, "far_field": FarFieldSettings, "cost_bank": CostBankSettings}


def make_approximator(config: Mapping, *, domain: Domain, rng: np.random.Generator) -> ValueApproximator:
    """Build an approximator from ``{"kind": "mlp" | "rbf" | "grid" | "quadratic_residual" | "polynomial" | "grid_value" | "far_field" | "cost_bank", ...}``.

    Parameters
    ----------
    config : mapping
        ``kind`` plus the keys of :class:`MLPSettings`, :class:`RBFSettings`,
        :class:`GridSettings`, :class:`QuadraticResidualSettings`, :class:`PolynomialSettings`,
        :class:`GridValueSettings`, :class:`FarFieldSettings` or :class:`CostBankSettings`
        (missing keys take their defaults; a bank's members are built in order, each drawing from
        ``rng`` as it would alone, then its far-field members). A ``domain`` entry, as written
        by ``config()``, is accepted when it equals ``domain``.
    domain : Domain
        Normalisation box of the features.
    rng : numpy.random.Generator
        Seeds the MLP's (and the quadratic-residual network's hidden layer's) initialisation
        (one draw); the local architectures start at
        ``initial_value`` and draw nothing.

    Raises
    ------
    ConfigError
        Unknown kind, unknown keys (named), invalid values, or a ``domain`` entry that differs.
    ConfigTypeError
        ``config`` is not a mapping or a value has the wrong type.
    """
    if not isinstance(config, Mapping):
        raise ConfigTypeError(f"approximator configuration must be a mapping, got {type(config).__name__}")
    if not isinstance(domain, Domain):
        raise ConfigTypeError(f"domain must be a Domain, got {type(domain).__name__}")
    options = dict(config)
    kind = options.pop("kind", None)
    if kind not in _KINDS:
        raise ConfigError(f"approximator kind must be one of {', '.join(_KINDS)}, got {kind!r}")
    if "domain" in options:
        stated = from_mapping(Domain, options.pop("domain"))
        if stated != domain:
            raise ConfigError(f"approximator config domain {stated} differs from the given domain {domain}")
    settings = _settings_from_config(_KINDS[kind], kind, options)
    if kind == "mlp":
        return MLPApproximator(settings, domain, _torch_generator(rng))
    if kind == "quadratic_residual":
        return QuadraticResidualApproximator(settings, domain, _torch_generator(rng))
    if kind == "polynomial":
        return PolynomialApproximator(settings, domain)
    if kind == "grid_value":
        return GridValueApproximator(settings, domain)
    if kind == "far_field":
        return FarFieldApproximator(settings, domain, make_approximator(settings.near, domain=domain, rng=rng),
                                    [make_approximator(grid, domain=domain, rng=rng) for grid in settings.grids])
    if kind == "cost_bank":
        return CostBankApproximator(settings, domain,
                                    [make_approximator(member, domain=domain, rng=rng) for member in settings.members],
                                    [make_approximator(member, domain=domain, rng=rng) for member in settings.far_members])
    return (RBFApproximator if kind == "rbf" else GridApproximator)(settings, domain)


