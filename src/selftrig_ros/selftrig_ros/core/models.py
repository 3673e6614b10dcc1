"""Loading trained value networks for a problem: the one helper every CLI command and node uses.

:func:`load_value_network` limits torch to one intra-op thread (the batches are small and the
machine is shared), builds the tau_max provider the problem names unless one is given, and
refuses a network whose model card records another problem or tau_max, naming the first
differing field (core.artifacts.load_checkpoint).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ModelFileError
from selftrig_ros.core.paths import VALUE_NET_FILE, default_value_net_path

__all__ = ["VALUE_NET_FILE", "default_value_net_path", "limit_torch_threads", "load_value_network",
           "load_value_network_if_present"]


def limit_torch_threads() -> None:
    """One intra-op torch thread: decisions evaluate one state, and the machine is shared."""
    import torch

    torch.set_num_threads(1)


def load_value_network(path: Path | None, problem: ProblemConfig, tau_max=None, *,
                       ignore: Iterable[str] = ()):
    """A trained value network checked against ``problem`` and ``tau_max``.

    Parameters
    ----------
    path : the ``.pt`` checkpoint; None = <models dir>/value_net.pt (:func:`default_value_net_path`).
    problem : the problem the network must have been trained for (the card's ``problem`` entry).
    tau_max : provider the card's ``tau_max`` entry must describe; None = the one
        ``problem.tau_max`` names (core.problem.build_tau_max).
    ignore : dotted card paths not compared (see core.artifacts.load_checkpoint), e.g.
        ``{"problem.cost.sampling_cost"}``.

    Returns
    -------
    (approximator, card): ``approximator.predict(features (N, 5)) -> (N,)`` with the card's value
    baseline applied, and the model card.

    Raises
    ------
    ModelFileError
        Missing, unreadable or unsafe file, or a card made for another problem / tau_max.
    """
    from selftrig_ros.core.artifacts import load_checkpoint
    from selftrig_ros.core.bellman import BellmanOperator
    from selftrig_ros.core.value_iteration import expected_card, with_baseline

    limit_torch_threads()
    path = default_value_net_path() if path is None else Path(path)
    if not path.is_file():
        raise ModelFileError(f"model file {path} does not exist")
    if tau_max is None:
        from selftrig_ros.core.problem import build_tau_max

        tau_max = build_tau_max(problem)
    inner, card = load_checkpoint(path, expected=expected_card(problem, tau_max), ignore=ignore)
    operator = BellmanOperator(problem=problem, tau_max=tau_max)
    return with_baseline(inner, card.get("value_baseline", "none"), operator), card


def load_value_network_if_present(path: Path | None, problem: ProblemConfig, tau_max=None):
    """(approximator, path text), or (None, note) when ``path`` is None and the default file is absent.

    An explicit ``path`` that is missing or bad is an error, like :func:`load_value_network`;
    only the *default* network may be absent (commands then run without it and say so).
    """
    if path is None and not default_value_net_path().is_file():
        return None, f"no value function at {default_value_net_path()} (train one or pass --model PATH)"
    approximator, _card = load_value_network(path, problem, tau_max)
    return approximator, str(default_value_net_path() if path is None else path)
