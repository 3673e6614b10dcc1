"""``selftrig report BAG``: realized cost and transmission statistics of a recorded run.

Everything comes from the bag alone, read with the independent MCAP reader, and from header
stamps (sim time), not log times:

- x: ``core.model.tracking_error`` of each ``robot/pose`` sample against ``reference/pose``; the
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

from selftrig_ros.cli.options import Bounded, SECONDS, add_problem_arguments, problem_from_args
from selftrig_ros.core.errors import BagFileError, ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("report", help="realized cost and transmission statistics of a bag")
    parser.add_argument("bag", metavar="BAG", help="bag directory (or .mcap file)")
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


@dataclasses.dataclass(frozen=True)
class BagSeries:
    """Time series extracted from a bag (times in seconds of sim time from header stamps).

    robot_t (K,), robot_pose (K, 3); reference_t (L,), reference_pose (L, 3);
    reference_twist_t (P,), reference_twist (P, 2); cmd_t (C,), cmd (C, 2); measurement_t (M,);
    tau_t (D,), tau_max (D,) from ``selftrig/tau`` (empty when the topic is absent).
    """

    robot_t: np.ndarray
    robot_pose: np.ndarray
    reference_t: np.ndarray
    reference_pose: np.ndarray
    reference_twist_t: np.ndarray
    reference_twist: np.ndarray
    cmd_t: np.ndarray
    cmd: np.ndarray
    measurement_t: np.ndarray
    tau_t: np.ndarray
    tau_max: np.ndarray


def _stamp(header) -> float:
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def _pose_row(pose) -> tuple[float, float, float]:
    q = pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return pose.position.x, pose.position.y, yaw


def _find_topic(available: dict[str, str], name: str, required: bool) -> str | None:
    """Bag topic for contract name ``name``: '/name' or a unique '/<namespace>/name'."""
    exact = "/" + name.lstrip("/")
    if exact in available:
        return exact
    matches = [topic for topic in available if topic.endswith(exact)]
    if len(matches) > 1:
        raise BagFileError(f"bag holds several topics ending in {exact!r}: {matches}")
    if not matches and required:
        raise BagFileError(f"bag has no topic {exact!r} (it has: {', '.join(sorted(available)) or 'none'})")
    return matches[0] if matches else None


def read_series(bag: Path | str) -> BagSeries:
    """Extract the report's time series from ``bag``.

    Raises
    ------
    BagFileError
        When a required topic (robot/pose, reference/pose) is missing or holds fewer than 2 samples.
    """
    from selftrig_ros.bagio import bag_topics, read_bag

    available = bag_topics(bag)
    names = {name: _find_topic(available, name, required=name in ("robot/pose", "reference/pose"))
             for name in ("robot/pose", "reference/pose", "reference/twist", "cmd_vel",
                          "selftrig/measurement", "selftrig/tau")}
    rows: dict[str, list] = {name: [] for name in names}
    by_topic = {topic: name for name, topic in names.items() if topic is not None}
    for item in read_bag(bag, topics=list(by_topic)):
        name, msg = by_topic[item.topic], item.message
        if name in ("robot/pose", "reference/pose"):
            rows[name].append((_stamp(msg.header), *_pose_row(msg.pose)))
        elif name in ("reference/twist", "cmd_vel"):
            rows[name].append((_stamp(msg.header), msg.twist.linear.x, msg.twist.angular.z))
        elif name == "selftrig/measurement":
            rows[name].append((_stamp(msg.header),))
        else:
            rows[name].append((_stamp(msg.header), msg.vector.y))

    def table(name: str, width: int) -> np.ndarray:
        array = np.asarray(sorted(rows[name]), dtype=np.float64).reshape(-1, width)
        return array

    robot, reference = table("robot/pose", 4), table("reference/pose", 4)
    for name, array in (("robot/pose", robot), ("reference/pose", reference)):
        if array.shape[0] < 2:
            raise BagFileError(f"bag topic {names[name]!r} holds {array.shape[0]} samples; need at least 2")
    twist, cmd = table("reference/twist", 3), table("cmd_vel", 3)
    measurement, tau = table("selftrig/measurement", 1), table("selftrig/tau", 2)
    return BagSeries(
        robot_t=robot[:, 0], robot_pose=robot[:, 1:], reference_t=reference[:, 0],
        reference_pose=reference[:, 1:], reference_twist_t=twist[:, 0], reference_twist=twist[:, 1:],
        cmd_t=cmd[:, 0], cmd=cmd[:, 1:], measurement_t=measurement[:, 0],
        tau_t=tau[:, 0], tau_max=tau[:, 1],
    )


def tracking_errors(series: BagSeries) -> tuple[np.ndarray, np.ndarray]:
    """Sample times (K',) and tracking errors (K', 3) on the robot stamps covered by a reference pose."""
    from selftrig_ros.core.model import advance_pose, tracking_error
    from selftrig_ros.core.realized_cost import hold_last

    times = series.robot_t[series.robot_t >= series.reference_t[0]]
    if times.size < 2:
        raise BagFileError("robot/pose and reference/pose overlap in fewer than 2 samples")
    index = np.searchsorted(series.reference_t, times, side="right") - 1
    twist = hold_last(series.reference_twist_t, series.reference_twist, series.reference_t[index], [0.0, 0.0])
    reference = advance_pose(series.reference_pose[index], twist, times - series.reference_t[index])
    robot = series.robot_pose[series.robot_t >= series.reference_t[0]]
    return times, tracking_error(robot, reference)


def segment_switches(series: BagSeries, jump: float) -> np.ndarray:
    """Stamps at which reference/twist changes by more than ``jump`` (max over v, w)."""
    if series.reference_twist.shape[0] < 2:
        return np.zeros(0)
    change = np.abs(np.diff(series.reference_twist, axis=0)).max(axis=1)
    return series.reference_twist_t[1:][change > jump]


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
    from selftrig_ros.core.realized_cost import hold_last, realized_cost

    cost = load_cost(args.cost_json, problem_from_args(args).cost)
    series = read_series(args.bag)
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
