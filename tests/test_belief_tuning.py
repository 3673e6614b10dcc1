"""Belief-space fine-tuning: seeded, moves the network toward cloud-averaged Bellman targets."""

import dataclasses
import json
import subprocess
import sys

import torch

from selftrig_ros.core.artifacts import save_checkpoint
from selftrig_ros.core.dp.belief_tuning import BeliefTuningConfig, fine_tune_belief
from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.estimation.particle_filter import FilterSettings
from selftrig_ros.core.stability.taumax import ConstantTauMax
from selftrig_ros.core.dp.value_iteration import TrainingConfig, model_card, train_value_function

PROBLEM = ProblemConfig()
TAU_MAX = ConstantTauMax(problem=PROBLEM, value=0.5)
BASE = TrainingConfig(seed=0, batch_size=32, max_steps=10, probe_states=32, properties_every=5)


def tiny_config(**overrides):
    config = BeliefTuningConfig(max_episodes=3, particles_per_target=4, probe_states=40)
    episode = dataclasses.replace(config.episode, horizon=2.0, filter=FilterSettings(n_particles=100))
    return dataclasses.replace(config, episode=episode, **overrides)


def base_network():
    return train_value_function(problem=PROBLEM, tau_max=TAU_MAX, config=BASE)


def test_fine_tuning_is_seeded_and_changes_the_network():
    base = base_network().approximator
    first = fine_tune_belief(problem=PROBLEM, tau_max=TAU_MAX, value=base.clone(), config=tiny_config())
    second = fine_tune_belief(problem=PROBLEM, tau_max=TAU_MAX, value=base.clone(), config=tiny_config())
    state_a, state_b = first.approximator.state_dict(), second.approximator.state_dict()
    assert all(torch.equal(state_a[k], state_b[k]) for k in state_a)
    assert first.history == second.history and first.episodes == 3 and first.decisions > 3
    assert not all(torch.equal(state_a[k], base.state_dict()[k]) for k in state_a)


def test_stopping_rule_counts_consecutive_simulations():
    base = base_network().approximator
    result = fine_tune_belief(problem=PROBLEM, tau_max=TAU_MAX, value=base.clone(),
                              config=tiny_config(epsilon=1e9, patience=2))
    assert result.converged and result.episodes == 2


def test_cli_finetune_quick_writes_a_second_artifact_with_its_card(tmp_path):
    trained = base_network()
    # The card records the problem with the tau_max it was trained with (constant:0.5).
    card = model_card(problem=dataclasses.replace(PROBLEM, tau_max="constant:0.5"), tau_max=TAU_MAX, config=BASE,
                      result=trained)
    save_checkpoint(tmp_path / "value_net.pt", trained.approximator, card)
    run = subprocess.run([sys.executable, "-m", "selftrig_ros.cli", "finetune", "--quick", "--base",
                          str(tmp_path / "value_net.pt"), "--out", str(tmp_path), "--tau-max", "constant:0.5"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    belief = json.loads((tmp_path / "value_net_belief.json").read_text())
    assert belief["episodes"] == 3 and belief["base_model"]["file"] == "value_net.pt"
    assert belief["tau_max"] == card["tau_max"] and len(belief["base_model"]["sha256"]) == 64


def test_shipped_belief_network_was_tuned_from_the_shipped_value_network():
    """A retrained models/value_net.pt must be followed by `selftrig finetune`, or the pair is stale."""
    import hashlib

    from selftrig_ros.core.paths import default_models_dir

    models = default_models_dir()
    belief = json.loads((models / "value_net_belief.json").read_text())
    base = json.loads((models / "value_net.json").read_text())
    assert belief["base_model"]["sha256"] == hashlib.sha256((models / "value_net.pt").read_bytes()).hexdigest()
    assert belief["base_model"]["steps"] == base["steps"]
