"""Figures of the paper and of the trade-off sweep (matplotlib, Agg backend; no rclpy, no display).

- :func:`plot_value_surface`: Fig. 3, the value function over (x1, x2) at x3 = 0 for a fixed w_p.
- :func:`plot_triggering`: Fig. 4, (a) ||(x, e)|| over time with the reference switches,
  (b) tau_i stems under the tau_max envelope, (c) a detail of (b). Takes a simulated
  :class:`~selftrig_ros.core.evaluation.simulation.EpisodeResult` or a :class:`TriggeringTrace` (what
  ``selftrig report`` builds from a bag).
- :func:`plot_filter`: particle-filter estimate against the true error, with the measurements.
- :func:`plot_pareto`: the trade-off sweep of :func:`selftrig_ros.core.evaluation.pareto.pareto_sweep`:
  (a) transmissions per second against tracking cost per policy family with the optimum's
  front, (b) total cost J against S, (c) each policy's excess over the optimum at S.
- :func:`plot_pareto_tau`: tau / tau_max against S for ADP and the optimum (p10-p90 bands).

The hold error (paper eq. 3, with the filter in the loop) is e(t) = x_hat(t_i) - x(t) for
t in [t_i, t_{i+1}): x_hat(t_i) is the filter estimate the controller computed its held input from
at the latest transmission attempt t_i, and x(t) the true tracking error (e_3 wrapped to
(-pi, pi]). e jumps to the estimation error x_hat(t_i) - x(t_i) at every transmission and grows
while the input is held; it is undefined (NaN, a gap in the plot) before the filter is initialised.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen before pyplot is imported)
import numpy as np  # noqa: E402

from selftrig_ros.core.errors import InvalidInputError  # noqa: E402
from selftrig_ros.core.dynamics.model import wrap_angle  # noqa: E402
from selftrig_ros.core.dynamics.reference import ReferenceSchedule  # noqa: E402
from selftrig_ros.core.evaluation.simulation import EpisodeResult  # noqa: E402

DPI = 120
SWITCH_COLOUR = "red"
ENVELOPE_COLOUR = "tab:orange"
STEM_COLOUR = "tab:blue"
#: Legends beside the axes, so they never hide data.
LEGEND_OUTSIDE = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 9, "borderaxespad": 0.0}
#: Marker and colour per policy family of the Pareto figures.
FAMILY_STYLE = {
    "optimum": {"marker": ".", "color": "black", "label": "grid optimum at each S (front)"},
    "adp": {"marker": "o", "color": "tab:blue", "label": "ADP: one S-conditioned network at each S"},
    "tau_max": {"marker": "D", "color": "tab:orange", "label": "τ_max self-triggering"},
    "periodic": {"marker": "s", "color": "tab:gray", "label": "periodic, period T"},
    "event": {"marker": "^", "color": "tab:green", "label": "event-triggered, threshold σ"},
}
#: Annotation prefix (and unit) of the swept parameter per family.
PARAMETER_LABEL = {"optimum": ("S", ""), "adp": ("S", ""), "tau_max": ("", ""), "periodic": ("T", " s"),
                   "event": ("σ", "")}


@dataclass(frozen=True)
class TriggeringTrace:
    """What Fig. 4 draws, independent of where it came from (simulation or bag).

    Attributes
    ----------
    times : (K,) sample times [s].
    errors : (K, 3) true tracking error x (x1 [m], x2 [m], x3 [rad]).
    hold_errors : (K, 3) hold error e (module docstring), or None when unknown (a bag without
        estimates): panel (a) then shows ||x|| alone.
    stem_times : (M,) transmission instants t_i [s].
    taus : (M,) interval tau_i chosen at t_i [s].
    envelope_times : (D,) decision instants [s] of the tau_max envelope (may be empty).
    tau_maxes : (D,) the stabilising bound at each decision [s].
    switches : (J,) reference schedule switch times [s] (red lines).
    lost : (M,) bool, transmissions lost by the link (drawn hollow), or None.
    """

    times: np.ndarray
    errors: np.ndarray
    hold_errors: np.ndarray | None
    stem_times: np.ndarray
    taus: np.ndarray
    envelope_times: np.ndarray
    tau_maxes: np.ndarray
    switches: np.ndarray
    lost: np.ndarray | None = None


def hold_errors(episode: EpisodeResult) -> np.ndarray:
    """(K, 3) hold error e(t) = x_hat(t_i) - x(t) on ``episode.times`` (module docstring)."""
    # The first attempt is at t = 0, so every sample has a latest attempt; NaN estimates (before
    # the filter is initialised) stay NaN.
    latest = np.searchsorted(episode.attempt_times, episode.times, side="right") - 1
    held = episode.estimates[latest]
    error = held - episode.errors
    error[:, 2] = wrap_angle(error[:, 2])
    return error


def trace_from_episode(episode: EpisodeResult, switches: Sequence[float] | None = None) -> TriggeringTrace:
    """Fig.-4 data of a simulated episode.

    ``switches`` defaults to the case-study schedule's switch times (1.83 s and 8.8 s): an
    EpisodeResult does not carry its schedule, so pass them for any other schedule.
    """
    if switches is None:
        switches = ReferenceSchedule.case_study().starts[1:]
    decided = np.isfinite(episode.tau_maxes)
    return TriggeringTrace(
        times=episode.times, errors=episode.errors, hold_errors=hold_errors(episode),
        stem_times=episode.attempt_times, taus=episode.taus,
        envelope_times=episode.attempt_times[decided], tau_maxes=episode.tau_maxes[decided],
        switches=np.asarray(switches, dtype=np.float64), lost=episode.lost,
    )


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_value_surface(value_fn: Callable[[np.ndarray], np.ndarray], *, w_hat: Sequence[float] = (1.0, 1.0),
                       extent: float = 70.0, path, resolution: int = 71) -> Path:
    """Fig. 3: V(x_hat1, x_hat2, 0; w_hat) over [-extent, extent]^2 as a 3-D surface and a filled contour.

    Parameters
    ----------
    value_fn : features (N, 5) = (x1 [m], x2 [m], x3 [rad], v_r [m/s], w_r [rad/s]) -> (N,) values.
    w_hat : (2,) reference velocity (v_r [m/s], w_r [rad/s]) held fixed (the paper: (1, 1)).
    extent : half width [m] of the square drawn (the paper: 70).
    path : PNG file to write (parent directories are created).
    resolution : grid points per axis.

    Returns
    -------
    Path of the written PNG.
    """
    reference = np.asarray(w_hat, dtype=np.float64)
    if reference.shape != (2,) or not np.isfinite(reference).all():
        raise InvalidInputError(f"w_hat must be 2 finite values (v_r, w_r), got {reference.tolist()!r}")
    if not (np.isfinite(extent) and extent > 0) or int(resolution) < 2:
        raise InvalidInputError(f"need extent > 0 and resolution >= 2, got {extent!r}, {resolution!r}")
    axis = np.linspace(-extent, extent, int(resolution))
    x1, x2 = np.meshgrid(axis, axis)
    features = np.column_stack([x1.ravel(), x2.ravel(), np.zeros(x1.size), np.tile(reference, (x1.size, 1))])
    values = np.asarray(value_fn(features), dtype=np.float64).reshape(x1.shape)
    if not np.isfinite(values).all():
        raise InvalidInputError("value_fn returned non-finite values on the plotted grid")

    fig = plt.figure(figsize=(13, 6.5))
    ax3d = fig.add_subplot(1, 2, 1, projection="3d")
    ax3d.plot_surface(x1, x2, values, cmap="viridis", linewidth=0, antialiased=True)
    ax3d.set_xlabel("estimate of x1 [m]")
    ax3d.set_ylabel("estimate of x2 [m]")
    ax3d.set_zlabel("V [cost units]", labelpad=10)
    ax3d.set_box_aspect(None, zoom=0.85)  # keep the axis labels inside the canvas
    # A 3-D axes' title collides with the figure title under tight_layout; place it inside instead.
    ax3d.text2D(0.5, 0.97, "(a) value surface", transform=ax3d.transAxes, ha="center", fontsize=12)
    ax3d.view_init(elev=28, azim=-135)
    ax_map = fig.add_subplot(1, 2, 2)
    filled = ax_map.contourf(x1, x2, values, levels=20, cmap="viridis")
    ax_map.contour(x1, x2, values, levels=10, colors="white", linewidths=0.5, alpha=0.6)
    ax_map.plot(0.0, 0.0, marker="+", color="red", markersize=12, label="x = 0 (perfect tracking)")
    ax_map.set_xlabel("estimate of x1 [m]")
    ax_map.set_ylabel("estimate of x2 [m]")
    ax_map.set_aspect("equal")
    ax_map.set_title("(b) level sets")
    ax_map.legend(loc="upper right", fontsize=9)
    fig.colorbar(filled, ax=ax_map, label="V [cost units] (both panels)")
    fig.suptitle(f"Fig. 3: approximate optimal value V(x̂1, x̂2, x̂3 = 0) for w_p = ({reference[0]:g} m/s, {reference[1]:g} rad/s)")
    return _save(fig, path)


def _tau_panel(ax, trace: TriggeringTrace, window: tuple[float, float] | None) -> None:
    stems, taus = trace.stem_times, trace.taus
    envelope_t, envelope = trace.envelope_times, trace.tau_maxes
    if window is not None:
        inside = (stems >= window[0]) & (stems <= window[1])
        stems, taus = stems[inside], taus[inside]
        lost = None if trace.lost is None else trace.lost[inside]
    else:
        lost = trace.lost
    received = np.ones(stems.size, dtype=bool) if lost is None else ~lost
    if received.any():
        markers, lines, base = ax.stem(stems[received], taus[received], linefmt=STEM_COLOUR, markerfmt="o",
                                       basefmt=" ", label="τ_i chosen at transmission t_i")
        markers.set_markersize(4 if window is None else 6)
        lines.set_linewidth(1.0)
    if (~received).any():
        ax.plot(stems[~received], taus[~received], "o", markerfacecolor="none", color="tab:purple",
                label="lost transmission (fallback τ_max)")
    if envelope_t.size:
        # The bound holds from one decision to the next; extend the last step to the end of the data.
        end = max(float(trace.times[-1]), float(envelope_t[-1]))
        ax.step(np.append(envelope_t, end), np.append(envelope, envelope[-1]), where="post",
                color=ENVELOPE_COLOUR, linewidth=1.5, label="τ_max(ŵ_p) envelope")
    for k, switch in enumerate(trace.switches):
        ax.axvline(switch, color=SWITCH_COLOUR, linewidth=1.2, label="reference change (w_p switch)" if k == 0 else None)
    ax.set_ylabel("τ [s]")
    ax.set_ylim(bottom=0.0)
    if window is not None:
        ax.set_xlim(*window)


def plot_triggering(episode: EpisodeResult | TriggeringTrace, *, path, detail: tuple[float, float] | None = (8.0, 11.0),
                    switches: Sequence[float] | None = None, title: str | None = None) -> Path:
    """Fig. 4: (a) ||(x, e)|| over time, (b) tau_i stems under tau_max, (c) detail of (b) in ``detail``.

    Parameters
    ----------
    episode : a simulated episode (converted with :func:`trace_from_episode`, ``switches`` passed
        on) or a ready :class:`TriggeringTrace` (``switches`` must then be None).
    path : PNG file to write.
    detail : (t0, t1) [s] window of panel (c), shaded in (b); None omits panel (c).
    title : figure title (default: the paper's caption in short).

    Returns
    -------
    Path of the written PNG.
    """
    if isinstance(episode, EpisodeResult):
        trace = trace_from_episode(episode, switches)
    elif isinstance(episode, TriggeringTrace):
        if switches is not None:
            raise InvalidInputError("switches are part of a TriggeringTrace; do not pass them separately")
        trace = episode
    else:
        raise InvalidInputError(f"episode must be an EpisodeResult or a TriggeringTrace, got {type(episode).__name__}")
    if detail is not None:
        t0, t1 = (float(v) for v in detail)
        if not (np.isfinite(t0) and np.isfinite(t1) and t0 < t1):
            raise InvalidInputError(f"detail must be a window (t0, t1) with t0 < t1, got {detail!r}")
        detail = (t0, t1)

    rows = 3 if detail is not None else 2
    fig, axes = plt.subplots(rows, 1, figsize=(13, 3.0 * rows), gridspec_kw={"height_ratios": [1.2, 1.0, 1.0][:rows]})
    ax_norm, ax_tau = axes[0], axes[1]
    x_norm = np.linalg.norm(trace.errors, axis=1)
    if trace.hold_errors is not None:
        e_norm = np.linalg.norm(trace.hold_errors, axis=1)
        ax_norm.plot(trace.times, np.sqrt(x_norm ** 2 + e_norm ** 2), color="black", linewidth=1.4, label="||(x, e)||")
        ax_norm.plot(trace.times, e_norm, color="tab:orange", linewidth=0.9, alpha=0.9,
                     label="||e||, hold error x̂(t_i) − x(t)")
        ax_norm.set_title("(a) norm of (x, e): tracking error and hold error")
    else:
        ax_norm.plot(trace.times, x_norm, color="black", linewidth=1.4, label="||x||")
        ax_norm.set_title("(a) norm of the tracking error x")
    for k, switch in enumerate(trace.switches):
        ax_norm.axvline(switch, color=SWITCH_COLOUR, linewidth=1.2, label="reference change (w_p switch)" if k == 0 else None)
    ax_norm.set_ylabel("norm [m, rad]")
    ax_norm.set_ylim(bottom=0.0)
    ax_norm.legend(**LEGEND_OUTSIDE)

    _tau_panel(ax_tau, trace, None)
    count = int(trace.stem_times.size if trace.lost is None else (~trace.lost).sum())
    ax_tau.set_title(f"(b) inter-transmission times τ_i ({count} intervals)")
    if detail is not None:
        ax_tau.axvspan(*detail, color="tab:gray", alpha=0.15, label="detail window (c)")
    ax_tau.legend(**LEGEND_OUTSIDE)
    span = (float(trace.times[0]), float(trace.times[-1]))
    ax_norm.set_xlim(*span)
    ax_tau.set_xlim(*span)
    if detail is not None:
        ax_detail = axes[2]
        _tau_panel(ax_detail, trace, detail)
        ax_detail.set_title(f"(c) detail of (b): {detail[0]:g} s to {detail[1]:g} s")
        ax_detail.legend(**LEGEND_OUTSIDE)
    for ax in axes:
        ax.set_xlabel("time t [s]")
    fig.suptitle(title or "Fig. 4: optimal self-triggering on the case study")
    return _save(fig, path)


def plot_filter(episode: EpisodeResult, *, path) -> Path:
    """Particle-filter estimate x_hat(t_i) against the true error x(t), per component, with the measurements y_hat.

    Parameters
    ----------
    episode : a simulated episode (estimates after each update, measurement noise per attempt).
    path : PNG file to write.

    Returns
    -------
    Path of the written PNG.
    """
    if not isinstance(episode, EpisodeResult):
        raise InvalidInputError(f"episode must be an EpisodeResult, got {type(episode).__name__}")
    received = ~episode.lost
    measured = episode.true_errors[received] + episode.measurement_noise[received]
    measured[:, 2] = wrap_angle(measured[:, 2])
    names = ("x1 [m]", "x2 [m]", "x3 [rad]")
    fig, axes = plt.subplots(3, 1, figsize=(13, 8), sharex=True)
    for k, (ax, name) in enumerate(zip(axes, names)):
        ax.plot(episode.times, episode.errors[:, k], color="black", linewidth=1.2, label="true x")
        ax.plot(episode.attempt_times[received], measured[:, k], ".", color="tab:gray", markersize=5,
                label="measurement ŷ = x + ν")
        ax.plot(episode.attempt_times, episode.estimates[:, k], "x", color="tab:blue", markersize=5,
                label="filter estimate x̂(t_i)")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    rmse = np.sqrt(np.nanmean((episode.estimates[received] - episode.true_errors[received]) ** 2, axis=0))
    raw = np.sqrt(np.mean(episode.measurement_noise[received] ** 2, axis=0))
    for ax, name, f, m in zip(axes, names, rmse, raw):
        ax.set_title(f"{name.split()[0]}: RMSE at the transmissions, filter {f:.3f} vs raw measurement {m:.3f} "
                     f"{name.split()[1]}", fontsize=10)
    axes[0].legend(**LEGEND_OUTSIDE)
    axes[-1].set_xlabel("time t [s]")
    fig.suptitle("Particle filter: tracking-error estimate against the true error")
    return _save(fig, path)


def _check_sweep(result) -> None:
    points = getattr(result, "points", None)
    if not points:
        raise InvalidInputError("the Pareto figures need a ParetoResult with at least one point")
    unknown = sorted({p.family for p in points} - set(FAMILY_STYLE))
    if unknown:
        raise InvalidInputError(f"unknown policy family {unknown[0]!r}; known: {', '.join(FAMILY_STYLE)}")
    if not result.family("optimum"):
        raise InvalidInputError("the Pareto figures need the optimum's points")


def _bars(summaries) -> np.ndarray:
    # A CI is NaN with a single episode; draw no bar then.
    return np.nan_to_num(np.array([s.half_width for s in summaries], dtype=np.float64))


def _best_per_s(members, s_values) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Lowest mean J of a baseline family at each S: (means, CI half widths, winning labels)."""
    best = [min(members, key=lambda p: p.cost_at(s).mean) for s in s_values]
    return (np.array([p.cost_at(s).mean for p, s in zip(best, s_values)]),
            _bars([p.cost_at(s) for p, s in zip(best, s_values)]), [p.label for p in best])


def plot_pareto(result, *, path, title: str | None = None) -> Path:
    """The trade-off sweep: (a) tracking cost against transmissions per second, (b) J against S,
    (c) relative excess of J over the optimum at S.

    Parameters
    ----------
    result : :class:`selftrig_ros.core.evaluation.pareto.ParetoResult`; error bars are 95 % confidence
        intervals over episodes (in (c) of the paired per-episode differences against the optimum).
    path : PNG file to write.

    In (a) the optimum's points are joined into its front (ascending S runs from many to few
    transmissions); every other family is one line through its parameter sweep. In (b) and (c)
    the S-independent baselines are drawn as their best member at each S (the T or sigma with
    the lowest mean J there), tau_max as itself.
    """
    _check_sweep(result)
    s_values = np.array([p.value for p in result.family("optimum")])
    optimum_runs = [result.runs[p.label] for p in result.family("optimum")]
    fig, axes = plt.subplots(1, 3, figsize=(19, 6.5), gridspec_kw={"width_ratios": [1.25, 1.0, 1.0]})
    ax_front, ax_cost, ax_excess = axes

    for family, style in FAMILY_STYLE.items():
        members = result.family(family)
        if not members:
            continue
        rate = np.array([p.transmission_rate.mean for p in members])
        cost = np.array([p.tracking_cost.mean for p in members])
        line = {"optimum": "-", "adp": "none", "tau_max": "none"}.get(family, "--")
        ax_front.errorbar(rate, cost, xerr=_bars([p.transmission_rate for p in members]),
                          yerr=_bars([p.tracking_cost for p in members]), marker=style["marker"], color=style["color"],
                          linestyle=line, label=style["label"], linewidth=1.6 if family == "optimum" else 1.0,
                          markersize=11 if family == "optimum" else 7, capsize=3,
                          markerfacecolor="none" if family == "adp" else style["color"], markeredgewidth=1.5,
                          zorder=3 if family in ("optimum", "adp") else 2)
        symbol, unit = PARAMETER_LABEL[family]
        if family in ("periodic", "event"):
            for p in (members[0], members[-1]):
                ax_front.annotate(f"{symbol} = {p.value:g}{unit}", (p.transmission_rate.mean, p.tracking_cost.mean),
                                  textcoords="offset points", xytext=(6, -12), fontsize=8, color=style["color"])
        elif family == "optimum":
            for p in (members[0], members[-1]):
                ax_front.annotate(f"S = {p.value:g}", (p.transmission_rate.mean, p.tracking_cost.mean),
                                  textcoords="offset points", xytext=(6, 6), fontsize=8, color=style["color"])
    ax_front.set_xscale("log")
    ax_front.set_xlabel("transmissions per second [1/s] (log scale)")
    ax_front.set_ylabel("discounted tracking cost ∫ γ^t (x'Qx + u'Ru) dt [cost units]")
    ax_front.set_title("(a) tracking cost vs. transmission rate (lower left is better)")
    ax_front.grid(alpha=0.3, which="both")
    ax_front.legend(loc="upper right", fontsize=8)

    opt_cost = np.array([p.total_cost[0].mean for p in result.family("optimum")])
    curves: list[tuple[str, dict, np.ndarray, np.ndarray, np.ndarray]] = []
    curves.append(("optimum", FAMILY_STYLE["optimum"], opt_cost, _bars([p.total_cost[0] for p in result.family("optimum")]),
                   np.zeros((2, s_values.size))))
    for family in ("adp", "tau_max", "periodic", "event"):
        members = result.family(family)
        if not members:
            continue
        style = dict(FAMILY_STYLE[family])
        if family == "adp":
            means = np.array([p.total_cost[0].mean for p in members])
            bars = _bars([p.total_cost[0] for p in members])
            labels = [p.label for p in members]
        elif family == "tau_max":
            means = np.array([members[0].cost_at(s).mean for s in s_values])
            bars = _bars([members[0].cost_at(s) for s in s_values])
            labels = [members[0].label] * s_values.size
        else:
            means, bars, labels = _best_per_s(members, s_values)
            style["label"] = f"best {family} at each S ({'T' if family == 'periodic' else 'σ'} tuned per S)"
        # Paired excess over the optimum: per-episode differences on common random numbers.
        excess = []
        for label, s, run in zip(labels, s_values, optimum_runs):
            difference = (result.runs[label].cost_at(s) - run.cost_at(s)) / np.mean(run.cost_at(s))
            mean = float(np.mean(difference))
            half = 1.96 * float(np.std(difference, ddof=1)) / np.sqrt(difference.size) if difference.size > 1 else 0.0
            excess.append((mean, half))
        curves.append((family, style, means, bars, np.array(excess).T))
    for family, style, means, bars, excess_ci in curves:
        marker_only = family == "adp"
        kwargs = {"marker": style["marker"], "color": style["color"], "label": style["label"], "capsize": 3,
                  "linestyle": "none" if marker_only else ("-" if family == "optimum" else "--"),
                  "markerfacecolor": "none" if marker_only else style["color"], "markeredgewidth": 1.5,
                  "markersize": 10 if family == "optimum" else 6}
        ax_cost.errorbar(s_values, means, yerr=bars, **kwargs)
        if family != "optimum":
            ax_excess.errorbar(s_values, 100 * excess_ci[0], yerr=100 * excess_ci[1], **kwargs)
    ax_excess.axhline(0.0, color="black", linewidth=1.6)
    ax_cost.set_xscale("log")
    ax_cost.set_yscale("log")
    ax_cost.set_xlabel("sampling cost S per transmission [cost units] (log scale)")
    ax_cost.set_ylabel("total cost J = tracking + S · discounted transmissions [cost units]")
    ax_cost.set_title("(b) total cost J at S")
    ax_cost.grid(alpha=0.3, which="both")
    ax_cost.legend(loc="upper left", fontsize=8)
    ax_excess.set_xscale("log")
    ax_excess.set_yscale("symlog", linthresh=1.0)
    ax_excess.set_xlabel("sampling cost S per transmission [cost units] (log scale)")
    ax_excess.set_ylabel("excess over the optimum (J − J*) / J* [%] (symlog)")
    ax_excess.set_title("(c) excess of J over the optimum at S\n(paired 95 % CI; markers as in (b))")
    ax_excess.grid(alpha=0.3, which="both")
    config = result.config
    fig.suptitle(title or f"Trade-off on the segment model w_hat = ({config.w_hat[0]:g} m/s, {config.w_hat[1]:g} rad/s), "
                 f"τ_max = {result.tau_max_value:.3f} s: {config.episodes} episodes of {config.horizon:g} s, common random "
                 f"numbers, mean ± 95 % CI")
    return _save(fig, path)


def plot_pareto_tau(result, *, path, title: str | None = None) -> Path:
    """tau / tau_max against S for the optimum and ADP: the median with a p10-p90 band over all decisions.

    Parameters
    ----------
    result : :class:`selftrig_ros.core.evaluation.pareto.ParetoResult`.
    path : PNG file to write.
    """
    _check_sweep(result)
    fig, ax = plt.subplots(figsize=(11, 5.5))
    names = {"optimum": "grid optimum", "adp": "ADP"}
    for family in ("optimum", "adp"):
        if not result.family(family):
            continue
        style = FAMILY_STYLE[family]
        data = result.tau_ratio_by_s(family)
        s = np.array(data["s"])
        ax.fill_between(s, data["p10"], data["p90"], color=style["color"], alpha=0.15 if family == "optimum" else 0.25,
                        label=f"{names[family]}: p10-p90 of τ/τ_max")
        ax.plot(s, data["p50"], marker="o", color=style["color"], linestyle="-" if family == "optimum" else "--",
                markerfacecolor="none" if family == "adp" else style["color"], label=f"{names[family]}: median τ/τ_max")
    ax.axhline(1.0, color=FAMILY_STYLE["tau_max"]["color"], linewidth=1.0, linestyle=":",
               label=f"τ = τ_max ({result.tau_max_value:.3f} s)")
    ax.set_xscale("log")
    ax.set_ylim(0.0, 1.05)
    ax.set_xlabel("sampling cost S per transmission [cost units] (log scale)")
    ax.set_ylabel("chosen interval τ / τ_max")
    ax.set_title(title or "Chosen intervals against the sampling cost (all decisions of all episodes)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(**LEGEND_OUTSIDE)
    return _save(fig, path)
