"""`selftrig demo`: the paper's case study through the real node graph, end to end.

Runs the graph (plant_sim, reference_generator, particle_filter, trigger_controller and the
recorder) for the 12 s case study, reads the bag back with the independent MCAP reader
(`selftrig report`), writes the Fig.-4-style plot and the paper's figures, and a summary JSON.
Everything lands in a fresh directory under --out (existing runs are never overwritten).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
from pathlib import Path

from selftrig_ros.cli.options import DOMAIN_ID, REAL_TIME_FACTOR, SECONDS, add_problem_arguments, problem_argv


def register(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="the case study through the node graph: bag, report, figures",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs"), help="parent directory of the run (default: runs)")
    parser.add_argument("--policy", default="adp", choices=("adp", "tau_max", "periodic", "event"))
    parser.add_argument("--rate", type=REAL_TIME_FACTOR, default=4.0, help="real-time factor (default 4)")
    parser.add_argument("--duration", type=SECONDS, default=12.0, help="sim seconds (default 12: the case study)")
    parser.add_argument("--domain-id", type=DOMAIN_ID, default=int(os.environ.get("ROS_DOMAIN_ID", "17")))
    add_problem_arguments(parser)  # handed to `selftrig graph` (the nodes) and `selftrig figures`
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from selftrig_ros.cli import main
    from selftrig_ros.cli.options import problem_from_args
    from selftrig_ros.core.dynamics.reference import ReferenceSchedule

    problem_from_args(args)  # a bad --config/--set is refused before anything runs

    run_dir = args.out / f"demo-{datetime.datetime.now():%Y%m%d-%H%M%S}"
    if run_dir.exists():
        raise FileExistsError(f"{run_dir} exists; wait a second and run again")
    run_dir.mkdir(parents=True)
    bag = run_dir / "bag"
    steps = [
        ("graph", ["graph", "--duration", str(args.duration), "--rate", str(args.rate), "--policy", args.policy,
                   "--record", str(bag), "--domain-id", str(args.domain_id), "--log-dir", str(run_dir / "logs"),
                   *problem_argv(args)]),
        ("report", ["report", str(bag), "--json", str(run_dir / "report.json"), "--plot", str(run_dir / "triggering.png"),
                    "--segments", *[str(t) for t in ReferenceSchedule.case_study().starts[1:]],
                    *problem_argv(args, tau_max=False)]),
        ("figures", ["figures", "--out", str(run_dir / "figures"), *problem_argv(args)]),
    ]
    codes = {}
    for name, argv in steps:
        print(f"== selftrig {' '.join(argv)}", flush=True)
        codes[name] = main(argv)
        if codes[name] != 0:
            print(f"demo: step {name} failed with exit {codes[name]}; see {run_dir}")
            return codes[name]
    report = json.loads((run_dir / "report.json").read_text())
    summary = {
        "run": str(run_dir),
        "policy": args.policy,
        "real_time_factor": args.rate,
        "bag": str(bag),
        "plot": str(run_dir / "triggering.png"),
        "figures": sorted(str(p) for p in (run_dir / "figures").glob("*.png")),
        **{k: report[k] for k in ("discounted_cost", "tracking_cost", "sampling_cost", "transmissions",
                                  "transmission_rate", "tau_mean", "tau_min", "tau_max", "max_error_norm")},
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print("== summary")
    for key, value in summary.items():
        if not isinstance(value, list):
            print(f"  {key:<20} {value:.4g}" if isinstance(value, float) else f"  {key:<20} {value}")
    print(f"  summary written to {run_dir / 'summary.json'}")
    return 0
