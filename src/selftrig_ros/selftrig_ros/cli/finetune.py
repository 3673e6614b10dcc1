"""`selftrig finetune`: belief-space fine-tuning of the value network (paper III-E)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from selftrig_ros.cli.options import COUNT, SEED, add_problem_arguments, problem_from_args
from selftrig_ros.cli.train import output_network
from selftrig_ros.core.paths import VALUE_NET_FILE


def register(subparsers) -> None:
    parser = subparsers.add_parser("finetune", help="fine-tune the value network with the particle filter in the loop",
                                   description=f"Writes models/value_net_belief.pt and its card from models/{VALUE_NET_FILE}.")
    parser.add_argument("--base", type=Path, default=None, help=f"full-state network (default: models/{VALUE_NET_FILE})")
    parser.add_argument("--out", type=Path, default=None, help="output directory (default: the models directory)")
    parser.add_argument("--name", default="value_net_belief")
    parser.add_argument("--seed", type=SEED, default=0)
    parser.add_argument("--max-episodes", type=COUNT, default=None)
    parser.add_argument("--quick", action="store_true", help="tiny budget for smoke tests (not converged)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing network")
    add_problem_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from tqdm import tqdm

    from selftrig_ros.core.artifacts import save_checkpoint
    from selftrig_ros.core.dp.belief_tuning import BeliefTuningConfig, fine_tune_belief
    from selftrig_ros.core.models import load_value_network
    from selftrig_ros.core.estimation.particle_filter import FilterSettings
    from selftrig_ros.core.paths import default_value_net_path
    from selftrig_ros.core.problem import build_tau_max
    from selftrig_ros.core.stability.taumax import file_sha256
    from selftrig_ros.core.dp.value_iteration import jsonable

    problem = problem_from_args(args)
    base = args.base or default_value_net_path()
    network = output_network(args.out, args.name, overwrite=args.force)
    tau_max = build_tau_max(problem)
    value, base_card = load_value_network(base, problem, tau_max)
    config = BeliefTuningConfig(seed=args.seed)
    if args.quick:
        episode = dataclasses.replace(config.episode, horizon=3.0, filter=FilterSettings(n_particles=200))
        config = dataclasses.replace(config, max_episodes=3, particles_per_target=8, probe_states=50, episode=episode)
    if args.max_episodes is not None:
        config = dataclasses.replace(config, max_episodes=args.max_episodes)
    bar = tqdm(total=config.max_episodes, desc="belief fine-tuning", unit="sim")

    def progress(episode: int, change: float, loss: float) -> None:
        bar.update(episode - bar.n)
        bar.set_postfix(change=f"{change:.2f}", loss=f"{loss:.1f}")

    try:
        result = fine_tune_belief(problem=problem, tau_max=tau_max, value=value, config=config, progress=progress)
    finally:
        bar.close()
    card = {key: base_card[key] for key in ("problem", "tau_max", "domain")} | {
        "value_baseline": base_card.get("value_baseline", "none"),
        "base_model": {"file": base.name, "sha256": file_sha256(base), "steps": base_card.get("steps")},
        "belief_tuning": jsonable(config.to_dict()),
        "seed": config.seed,
        "converged": result.converged,
        "episodes": result.episodes,
        "decisions": result.decisions,
        "final_change": result.history["change"][-1],
        "wall_time_s": result.wall_time,
    }
    save_checkpoint(network, result.approximator, card, overwrite=True)
    print(f"wrote {network} and {network.with_suffix('.json')}")
    print(json.dumps({k: card[k] for k in ("converged", "episodes", "decisions", "final_change", "wall_time_s")}, indent=2))
    return 0
