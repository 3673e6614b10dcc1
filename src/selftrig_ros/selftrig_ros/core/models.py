"""Loading trained value networks for a problem: the one helper every CLI command and node uses.

:func:`load_value_network` limits torch to one intra-op thread (the batches are small and the
machine is shared), builds the tau_max provider the problem names unless one is given, and
refuses a network whose model card records another problem or tau_max, naming the first
differing field (core.artifacts.load_checkpoint).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ConfigError, ModelFileError
from selftrig_ros.core.paths import VALUE_NET_FILE, default_models_dir, default_value_net_path

SAMPLING_COST_PATH = "problem.cost.sampling_cost"
#: What a bank member's record keeps of its training: where its states were drawn (a far field
#: needs them, core.dp.far_field.add_far_field).
_TRAINING_DOMAIN = ("sampling_boxes", "reference_points", "reference_spread")

__all__ = ["VALUE_NET_FILE", "default_value_net_path", "limit_torch_threads", "load_value_network",
           "load_value_network_if_present", "find_value_network", "assemble_cost_bank", "trained_references"]


def limit_torch_threads() -> None:
    """One intra-op torch thread: decisions evaluate one state, and the machine is shared."""
    import torch

    torch.set_num_threads(1)


def load_value_network(path: Path | None, problem: ProblemConfig, tau_max=None, *,
                       ignore: Iterable[str] = ()):
    """A trained value network checked against ``problem`` and ``tau_max``.

    Parameters
    ----------
    path : the ``.pt`` checkpoint; None = the shipped network whose card matches the problem
        (:func:`find_value_network`).
    problem : the problem the network must have been trained for (the card's ``problem`` entry).
    tau_max : provider the card's ``tau_max`` entry must describe; None = the one
        ``problem.tau_max`` names (core.problem.build_tau_max).
    ignore : dotted card paths not compared (see core.artifacts.load_checkpoint), e.g.
        ``{"problem.cost.sampling_cost"}``.

    Returns
    -------
    (approximator, card): ``approximator.predict(features (N, 5)) -> (N,)`` with the card's value
    baseline applied, and the model card. A network conditioned on the sampling cost (its card's
    training section holds ``sampling_cost_range``) is returned as a
    ``SamplingCostConditionedValue`` bound to ``problem.cost.sampling_cost``, which must lie in
    that range; any other network must have been trained for exactly that sampling cost.

    Raises
    ------
    ModelFileError
        Missing, unreadable or unsafe file, or a card made for another problem / tau_max.
    """
    from selftrig_ros.core.artifacts import load_checkpoint
    from selftrig_ros.core.dp.bellman import BellmanOperator
    from selftrig_ros.core.dp.value_iteration import expected_card, with_baseline

    limit_torch_threads()
    if tau_max is None:
        from selftrig_ros.core.problem import build_tau_max

        tau_max = build_tau_max(problem)
    if path is None:
        path = find_value_network(problem, tau_max)
        if path is None:
            raise ModelFileError(f"no value network in {default_models_dir()} was trained for this problem "
                                 "(train one with `selftrig train --config ...` or pass a model path)")
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"model file {path} does not exist")
    # The sampling cost is compared below, once the card says whether the network is
    # conditioned on it (then the card holds a range, checked by SamplingCostConditionedValue).
    caller_ignores_cost = SAMPLING_COST_PATH in set(ignore)
    inner, card = load_checkpoint(path, expected=expected_card(problem, tau_max),
                                  ignore=set(ignore) | {SAMPLING_COST_PATH})
    trained_range = (card.get("training") or {}).get("sampling_cost_range") or []
    if not trained_range and not caller_ignores_cost:
        stated = ((card.get("problem") or {}).get("cost") or {}).get("sampling_cost")
        if stated != problem.cost.sampling_cost:
            raise ModelFileError(f"{path} was made for another configuration: {SAMPLING_COST_PATH}: "
                                 f"card {stated!r}, expected {problem.cost.sampling_cost!r}")
    operator = BellmanOperator(problem=problem, tau_max=tau_max)
    try:
        return with_baseline(inner, card.get("value_baseline", "none"), operator), card
    except ConfigError as exc:  # a conditioned network asked for an S outside its range
        raise ModelFileError(f"{path}: {exc}") from exc


def find_value_network(problem: ProblemConfig, tau_max) -> Path | None:
    """The shipped network for ``problem``: the first ``*.pt`` in the models directory whose card matches.

    Networks trained for exactly this problem come first (``value_net.pt`` before the others,
    then by name), networks conditioned on the sampling cost (whose range holds the problem's S)
    after them. None when no card matches.
    """

    candidates = []
    for network in default_models_dir().glob("*.pt"):
        card = network.with_suffix(".json")
        if network.name.endswith(".training.pt") or not card.is_file():
            continue
        try:
            conditioned = bool((json.loads(card.read_text()).get("training") or {}).get("sampling_cost_range"))
        except (OSError, ValueError, AttributeError):
            continue
        candidates.append((conditioned, network.name != VALUE_NET_FILE, network.name, network))
    for *_, network in sorted(candidates):
        try:
            load_value_network(network, problem, tau_max)
        except ModelFileError:
            continue
        return network
    return None


def load_value_network_if_present(path: Path | None, problem: ProblemConfig, tau_max=None):
    """(approximator, path text), or (None, note) when ``path`` is None and no shipped network matches.

    An explicit ``path`` that is missing or bad is an error, like :func:`load_value_network`;
    only the *default* network may be absent (commands then run without it and say so).
    """
    if tau_max is None:
        from selftrig_ros.core.problem import build_tau_max

        tau_max = build_tau_max(problem)
    if path is None:
        path = find_value_network(problem, tau_max)
        if path is None:
            return None, (f"no value network in {default_models_dir()} was trained for this problem "
                          "(train one with `selftrig train --config ...` or pass --model PATH)")
    approximator, _card = load_value_network(path, problem, tau_max)
    return approximator, str(path)


def assemble_cost_bank(paths: Iterable[Path]):
    """One value network for a range of sampling costs from networks trained at one S each.

    Parameters
    ----------
    paths : ``.pt`` checkpoints whose cards name the same problem (every field but
        ``cost.sampling_cost``, which must differ between them) and tau_max, each trained for a
        single S with the ``sampling_lower_bound`` baseline, or a bank, whose members join (a
        bank is extended by new members without retraining the others); two members at least.

    Returns
    -------
    (bank, card): a ``cost_bank`` approximator (core.dp.approximators.cost_bank) with the members
    ordered by S, and its model card: the members' problem and tau_max, the range
    ``training.sampling_cost_range`` = (lowest S, highest S) that marks it as conditioned, and per
    member its file, S, steps, convergence and wall time.

    Raises
    ------
    ModelFileError
        Fewer than two members, a file that does not load, a member conditioned on S itself (but
        a bank) or with another baseline, members of different problems (the first differing
        field named) or two members at the same S.
    """
    import torch

    from selftrig_ros.core.dp.approximators import CostBankApproximator, CostBankSettings
    from selftrig_ros.core.artifacts import load_checkpoint
    from selftrig_ros.core.config import Domain, from_mapping

    members = []  # (S, where it comes from, approximator, card with its problem and tau_max, record)
    for path in (Path(path) for path in paths):
        approximator, card = load_checkpoint(path)
        training = card.get("training") or {}
        if isinstance(approximator, CostBankApproximator) and approximator.has_far_field:
            raise ModelFileError(f"{path} has a far field; join the banks without it, then add one to the result")
        if isinstance(approximator, CostBankApproximator):  # a bank already: its members join, each at its own S
            for knot, member, record in zip(approximator.settings.knots, approximator.members, training["bank"]):
                problem = json.loads(json.dumps(card["problem"]))
                problem["cost"]["sampling_cost"] = knot
                members.append((float(knot), f"{path} ({record['network']})", member,
                                {"problem": problem, "tau_max": card["tau_max"], "domain": card.get("domain")}, dict(record)))
            continue
        if training.get("sampling_cost_range"):
            raise ModelFileError(f"{path} is conditioned on the sampling cost already; a bank member is a network for one "
                                 "S (or a bank, whose members join)")
        if card.get("value_baseline") != "sampling_lower_bound":
            raise ModelFileError(f"{path} has value baseline {card.get('value_baseline')!r}; bank members need "
                                 "'sampling_lower_bound' (their excess over S V_lb1 is what the bank blends)")
        cost = float(card["problem"]["cost"]["sampling_cost"])
        members.append((cost, str(path), approximator, card,
                        {"sampling_cost": cost, "network": path.name, "steps": card.get("steps"),
                         "converged": card.get("converged"), "wall_time_s": card.get("wall_time_s"),
                         **{key: training.get(key) for key in _TRAINING_DOMAIN}}))
    if len(members) < 2:
        raise ModelFileError(f"a cost bank needs at least two member networks, got {len(members)}")
    members.sort(key=lambda member: member[0])
    first_cost, first_path, _, first, _ = members[0]
    for (cost, source, _, card, _), (previous_cost, previous_source, *_rest) in zip(members[1:], members):
        if cost == previous_cost:
            raise ModelFileError(f"{previous_source} and {source} are both trained for sampling_cost {cost:g}")
        for section in ("problem", "tau_max"):
            ours = json.loads(json.dumps(card[section]))
            theirs = json.loads(json.dumps(first[section]))
            if section == "problem":
                ours["cost"].pop("sampling_cost")
                theirs["cost"].pop("sampling_cost")
            if ours != theirs:
                key = next((k for k in sorted(set(ours) | set(theirs)) if ours.get(k) != theirs.get(k)), section)
                raise ModelFileError(f"{source} was trained for another {section} than {first_path}: {section}.{key} "
                                     f"{ours.get(key)!r} against {theirs.get(key)!r}")
    knots = [cost for cost, *_ in members]
    settings = CostBankSettings(knots=tuple(knots), members=tuple(member[2].config() for member in members))
    domain = from_mapping(Domain, members[0][2].config()["domain"])
    bank = CostBankApproximator(settings, domain, [member[2] for member in members])
    records = [member[4] for member in members]
    card = {
        "problem": first["problem"],
        "tau_max": first["tau_max"],
        "value_baseline": "sampling_lower_bound",
        "domain": first.get("domain"),
        "training": {"sampling_cost_range": [knots[0], knots[-1]], "bank": records},
        "converged": all(bool(record.get("converged")) for record in records),
        "steps": sum(int(record.get("steps") or 0) for record in records),
        "wall_time_s": sum(float(record.get("wall_time_s") or 0.0) for record in records),
        "torch_version": torch.__version__,
    }
    return bank, card



def trained_references(card: dict):
    """The transmitted references a network's card says it was trained on
    (core.policies.TrainedReferences), or None when the card does not restrict them (references
    drawn over the whole domain): ``training.reference_points`` and ``reference_spread``; for a
    cost bank those of its members, all of which must name them."""
    import numpy as np

    from selftrig_ros.core.policies import TrainedReferences

    training = card.get("training") or {}
    records = training.get("bank") or [training]
    if any(not record.get("reference_points") or record.get("reference_spread") is None for record in records):
        return None
    points = np.concatenate([np.asarray(record["reference_points"], dtype=np.float64).reshape(-1, 2)
                             for record in records])
    return TrainedReferences(points=points, half_width=max(float(record["reference_spread"]) for record in records))
