"""`selftrig train`: regenerate the pretrained value network in models/ by value iteration."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from selftrig_ros.cli.options import COUNT, SEED, add_problem_arguments, problem_from_args
from selftrig_ros.core.paths import VALUE_NET_FILE

DEFAULT_NAME = Path(VALUE_NET_FILE).stem

QUICK_BUDGET = {"batch_size": 64, "max_steps": 30, "probe_states": 200, "properties_every": 10, "checkpoint_every": 10}


def register(subparsers) -> None:
    parser = subparsers.add_parser("train", help="train the value network (approximate value iteration)",
                                   description=f"Regenerate models/{VALUE_NET_FILE} and its JSON card from scratch, "
                                               "for the problem of --config/--set (the card records it).")
    parser.add_argument("--out", type=Path, default=None, help="output directory (default: the models directory)")
    parser.add_argument("--name", default=DEFAULT_NAME, help=f"file stem of the network and card (default: {DEFAULT_NAME})")
    parser.add_argument("--seed", type=SEED, default=None, help="seed (default: the training preset's, 0)")
    parser.add_argument("--approximator", choices=("mlp", "rbf", "grid", "quadratic_residual", "polynomial"), default=None,
                        help="approximator kind (default: the training preset's)")
    parser.add_argument("--max-steps", type=COUNT, default=None)
    parser.add_argument("--batch-size", type=COUNT, default=None)
    parser.add_argument("--quick", action="store_true", help="tiny budget for smoke tests (not converged)")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/NAME.training.pt")
    parser.add_argument("--force", action="store_true", help="overwrite an existing network")
    parser.add_argument("--training", default=None, metavar="NAME_OR_FILE",
                        help="training preset (config/training/NAME.yaml) or YAML file of TrainingConfig fields "
                             "(default: the preset named like --config, else paper)")
    parser.add_argument("--train-set", dest="train_set", action="append", default=[], metavar="KEY=VALUE",
                        help="override one training field, e.g. --train-set max_steps=400, "
                             "--train-set approximator.output_scale=5 (repeatable; VALUE is YAML)")
    add_problem_arguments(parser)
    parser.set_defaults(func=run)


def load_training_preset(source: str) -> dict:
    """The mapping of a training preset name (config/training/NAME.yaml) or of a YAML file."""
    import yaml

    from selftrig_ros.core.errors import ConfigError
    from selftrig_ros.core.paths import default_training_dir

    named = default_training_dir() / f"{source}.yaml"
    path = named if named.is_file() else Path(source)
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in default_training_dir().glob("*.yaml")))
        raise ConfigError(f"--training {source!r} is neither a training preset ({known}) nor a file")
    try:
        mapping = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"training file {str(path)!r} is unreadable or not YAML: {' '.join(str(exc).split())}") from exc
    if not isinstance(mapping, dict):
        raise ConfigError(f"training file {str(path)!r} must hold a mapping of TrainingConfig fields")
    return mapping


def output_network(out: Path | None, name: str, *, overwrite: bool) -> Path:
    """Where a command writes its network: ``out`` (default: the models directory) / ``name``.pt,
    refused if it exists unless ``overwrite`` (FileExistsError naming --force), the directory
    proven writable first (OSError), before minutes of work."""
    from selftrig_ros.core.paths import default_models_dir

    directory = out or default_models_dir()
    network = directory / f"{name}.pt"
    if network.exists() and not overwrite:
        raise FileExistsError(f"{network} exists; pass --force to overwrite it")
    check_writable(directory)
    return network


def check_writable(directory: Path) -> None:
    """Create ``directory`` and prove a file can be written there, before minutes of training (OSError if not)."""
    import tempfile

    directory.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=directory, prefix=".selftrig-write-check-"):
        pass


def default_training_preset(problem_source: str | None) -> str:
    """The training preset named like the problem preset, else ``paper``."""
    from selftrig_ros.core.paths import default_training_dir

    if problem_source and (default_training_dir() / f"{problem_source}.yaml").is_file():
        return problem_source
    return "paper"


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from selftrig_ros.core.artifacts import save_checkpoint
    from selftrig_ros.core.models import limit_torch_threads
    from selftrig_ros.core.problem import build_tau_max
    from selftrig_ros.core.dp.value_iteration import model_card, train_value_function, training_config

    problem = problem_from_args(args)
    limit_torch_threads()
    network = output_network(args.out, args.name, overwrite=args.force or args.resume)
    out = network.parent
    tau_max = build_tau_max(problem)
    mapping = load_training_preset(args.training or default_training_preset(args.config))
    overrides = [f"{key}={value}" for key, value in QUICK_BUDGET.items()] if args.quick else []
    for key in ("max_steps", "batch_size", "seed"):
        if getattr(args, key) is not None:
            overrides.append(f"{key}={getattr(args, key)}")
    if args.approximator is not None:
        mapping["approximator"] = {"kind": args.approximator}
    config = training_config(mapping, overrides + list(args.train_set))
    bar = tqdm(total=config.max_steps, desc="policy iteration" if config.method == "lspi" else "value iteration",
               unit="step")

    def progress(step: int, change: float, loss: float) -> None:
        bar.update(step - bar.n)
        bar.set_postfix(change=f"{change:.3g}", loss=f"{loss:.3g}")

    try:
        result = train_value_function(problem=problem, tau_max=tau_max, config=config,
                                      checkpoint=out / f"{args.name}.training.pt", resume=args.resume,
                                      progress=progress)
    finally:
        bar.close()
    card = model_card(problem=problem, tau_max=tau_max, config=config, result=result)
    save_checkpoint(network, result.approximator, card, overwrite=True)
    (out / f"{args.name}.training.pt").unlink(missing_ok=True)
    summary = {k: card[k] for k in ("converged", "steps", "final_change", "wall_time_s")}
    summary["bellman_residual_sup"] = card["bellman_residual"]["sup"]
    print(f"wrote {network} and {network.with_suffix('.json')}")
    print(json.dumps(summary, indent=2))
    return 0
