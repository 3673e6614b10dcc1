"""``selftrig report BAG``: realized cost and transmission statistics of a recorded run.

Everything comes from the bag alone, read with the independent MCAP reader, and from header
stamps (sim time), not log times:

- x: ``core.dynamics.model.tracking_error`` of each ``robot/pose`` sample against ``reference/pose``; the
  reference pose is the latest sample at or before the robot stamp, advanced exactly along its
  arc with the latest ``reference/twist`` (the identity when the stamps coincide).
- u: the latest ``cmd_vel`` at or before each sample, held (0 before the first command).
- t_i: ``selftrig/measurement`` stamps inside the pose window [t_0, T].
- Segment changes (red lines in the plot): every change of ``reference/twist`` by more than
  ``--segment-jump`` (any change by default, so disturbance redraws show too), or ``--segments``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from selftrig_ros.bag_series import BagSeries, read_series, segment_switches, tracking_errors
from selftrig_ros.cli.options import Bounded, SECONDS, add_problem_arguments, problem_from_args
from selftrig_ros.core.errors import ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("report", help="realized cost and transmission statistics of a bag")
    parser.add_argument("bag", metavar="BAG", help="bag directory (or .mcap file)")
    parser.add_argument("--namespace", default=None, metavar="NS",
                        help="the robot of a fleet bag to report, e.g. /robot2 (default: the bag's only robot)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the numbers as JSON")
    parser.add_argument("--plot", type=Path, metavar="PNG", help="draw the Fig.-4-style figure")
    parser.add_argument("--cost-json", type=Path, metavar="FILE",
                        help="CostParams overrides as a JSON mapping (q, r, sampling_cost, gamma, discounting), "
                             "applied over the problem's cost")
    parser.add_argument("--segment-jump", type=Bounded(float, low=0.0), default=0.0, metavar="D",
                        help="mark reference/twist changes larger than D (m/s or rad/s, max over v, w)")
    parser.add_argument("--segments", type=SECONDS, nargs="*", metavar="T",
                        help="explicit segment switch times [s] instead of detecting them")
    add_problem_arguments(parser, tau_max=False)  # the realized cost uses the problem's cost block
    parser.set_defaults(func=run)


def load_cost(path: Path | None, base=None):
    """The cost weights: ``base`` (default: the paper's CostParams) with the --cost-json overrides of ``path``."""
    from selftrig_ros.core.config import CostParams, from_mapping

    base = CostParams() if base is None else base
    if path is None:
        return base
    try:
        mapping = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError(f"--cost-json {str(path)!r} is not valid JSON: {exc}") from None
    if not isinstance(mapping, dict):
        return from_mapping(CostParams, mapping)  # refused with the type named
    return from_mapping(CostParams, {**dataclasses.asdict(base), **mapping})


def run(args: argparse.Namespace) -> int:
    from selftrig_ros.core.evaluation.realized_cost import hold_last, realized_cost

    cost = load_cost(args.cost_json, problem_from_args(args).cost)
    series = read_series(args.bag, args.namespace)
    times, errors = tracking_errors(series)
    inputs = hold_last(series.cmd_t, series.cmd, times, [0.0, 0.0])
    inside = (series.measurement_t >= times[0]) & (series.measurement_t <= times[-1])
    result = realized_cost(times, errors, inputs, series.measurement_t[inside], cost)
    switches = np.asarray(args.segments, dtype=np.float64) if args.segments is not None \
        else segment_switches(series, args.segment_jump)

    summary = {
        "bag": str(args.bag),
        **dataclasses.asdict(result),
        "start_time": float(times[0]),
        "samples": int(times.size),
        "transmissions_outside_window": int((~inside).sum()),
        "segment_switches": switches.tolist(),
        "cost": dataclasses.asdict(cost),
    }
    for key in ("discounted_cost", "tracking_cost", "sampling_cost", "transmissions", "transmission_rate",
                "duration", "tau_min", "tau_median", "tau_mean", "tau_max", "max_error_norm"):
        value = summary[key]
        print(f"{key:<22} {value:.6g}" if isinstance(value, float) else f"{key:<22} {value}")
    if args.json is not None:
        # NaN (no tau with < 2 transmissions) is written as null: strict JSON has no NaN.
        clean = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in summary.items()}
        args.json.write_text(json.dumps(clean, indent=2) + "\n")
    if args.plot is not None:
        plot(series, times, errors, switches, args.plot)
    return 0


def plot(series: BagSeries, times: np.ndarray, errors: np.ndarray, switches: np.ndarray, path: Path) -> None:
    """Fig.-4-style PNG via plots.plot_triggering: (a) ||x|| with segment switches, (b) tau_i stems at t_i
    under the tau_max envelope (from ``selftrig/tau`` when recorded).

    Adapter: a bag holds no filter estimates, so the trace has no hold error (panel (a) shows
    ||x||); tau_i is t_{i+1} - t_i of the measurement stamps.
    """
    from selftrig_ros.plots import TriggeringTrace, plot_triggering

    trace = TriggeringTrace(
        times=times, errors=errors, hold_errors=None, stem_times=series.measurement_t[:-1],
        taus=np.diff(series.measurement_t), envelope_times=series.tau_t, tau_maxes=series.tau_max,
        switches=np.asarray(switches, dtype=np.float64),
    )
    plot_triggering(trace, path=path, detail=None, title="Fig.-4-style view of a recorded run")
