"""``selftrig pareto``: the performance-vs-energy picture (core.pareto.pareto_sweep, plots.plot_pareto).

Trains one quick value network per ``--s-values`` entry (``--steps`` value-iteration steps each;
the default budget is a few minutes in total and does not converge), evaluates ADP per S,
periodic per ``--periods`` and event-triggered per ``--sigmas`` on ``--episodes`` case-study
episodes with common random numbers, prints the points, writes DIR/pareto.png and the points with
95% confidence intervals as JSON (``--json``, default DIR/pareto.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from selftrig_ros.cli.options import add_problem_arguments, problem_from_args
from selftrig_ros.core.errors import ConfigError


def _list(option: str, text: str) -> list[float]:
    try:
        return [float(item) for item in text.split(",") if item.strip()]
    except ValueError:
        raise ConfigError(f"{option} must be comma-separated numbers, got {text!r}") from None


def register(subparsers: argparse._SubParsersAction) -> None:
    from selftrig_ros.core.pareto import QUICK_TRAINING

    parser = subparsers.add_parser("pareto", help="sweep S: transmissions per second vs tracking cost (PNG + JSON)")
    parser.add_argument("--s-values", default="2,5,15,40", metavar="LIST", help="sampling costs S (default 2,5,15,40)")
    parser.add_argument("--periods", default="0.1,0.2,0.3,0.5", metavar="LIST", help="periodic baselines [s]")
    parser.add_argument("--sigmas", default="0.2,0.5,1.0", metavar="LIST", help="event-trigger thresholds sigma")
    parser.add_argument("--episodes", type=int, default=20, metavar="N", help="episodes per policy (default 20)")
    parser.add_argument("--steps", type=int, default=QUICK_TRAINING.max_steps, metavar="N",
                        help=f"value-iteration steps per S (default {QUICK_TRAINING.max_steps}; quick, not converged)")
    parser.add_argument("--batch-size", type=int, default=QUICK_TRAINING.batch_size, metavar="N",
                        help=f"states per value-iteration step (default {QUICK_TRAINING.batch_size})")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="evaluation and training seed (default 0)")
    parser.add_argument("--out", type=Path, default=Path("."), metavar="DIR", help="directory of pareto.png (default .)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="points JSON (default DIR/pareto.json)")
    add_problem_arguments(parser)  # the sweep replaces cost.sampling_cost by each --s-values entry
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from selftrig_ros import plots
    from selftrig_ros.core.models import limit_torch_threads
    from selftrig_ros.core.pareto import QUICK_TRAINING, ParetoConfig, pareto_sweep
    from selftrig_ros.core.problem import build_tau_max

    if args.seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {args.seed}")
    training = dataclasses.replace(QUICK_TRAINING, max_steps=args.steps, batch_size=args.batch_size, seed=args.seed)
    config = ParetoConfig(s_values=_list("--s-values", args.s_values), periods=_list("--periods", args.periods),
                          event_sigmas=_list("--sigmas", args.sigmas), episodes=args.episodes, seed=args.seed,
                          training=training)
    problem = problem_from_args(args)
    limit_torch_threads()
    tau_max = build_tau_max(problem)
    bar = tqdm(total=len(config.s_values) * training.max_steps, desc="training", unit="step")

    def progress(s_value: float, step: int, change: float, loss: float) -> None:
        # Called once per value-iteration step; a run that stops early leaves the bar short.
        bar.set_description(f"training S={s_value:g}")
        bar.update(1)

    try:
        result = pareto_sweep(problem=problem, tau_max=tau_max, config=config, training_progress=progress,
                              evaluation_progress=sys.stderr.isatty())
    finally:
        bar.close()
    print(f"{'policy':<18} {'tx/s (95% CI)':>18} {'tracking cost (95% CI)':>24}")
    for point in result.points:
        rate, cost = point.transmission_rate, point.tracking_cost
        print(f"{point.policy:<18} {rate.mean:>8.3f} ± {rate.half_width:<7.3f} {cost.mean:>11.3f} ± {cost.half_width:<8.3f}")
    png = plots.plot_pareto(result.points, path=args.out / "pareto.png",
                            title=f"Tracking cost vs transmission rate, case study\n({config.episodes} episodes, "
                                  f"{training.max_steps} training steps per S; mean ± 95% CI; lower left is better)")
    json_path = args.json if args.json is not None else args.out / "pareto.json"
    json_path.parent.mkdir(parents=True, exist_ok=True)
    document = result.to_dict() | {"tau_max": tau_max.describe()}
    json_path.write_text(json.dumps(document, indent=2, allow_nan=False, default=str) + "\n")
    print(f"wrote {png}")
    print(f"wrote {json_path}")
    return 0
