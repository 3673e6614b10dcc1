"""Checkpoints and model cards: round trip, and every refusal load_checkpoint promises."""

import json
import os
import pickle

import numpy as np
import pytest
import torch

from selftrig_ros.core.dp.approximators import make_approximator
from selftrig_ros.core.artifacts import FORMAT, card_path, load_checkpoint, save_checkpoint
from selftrig_ros.core.config import Domain, ProblemConfig
from selftrig_ros.core.errors import InvalidInputError, ModelFileError

torch.set_num_threads(1)
DOMAIN = Domain()
TAU_MAX = {"kind": "lmi", "table_sha256": "ab" * 32}


def trained(kind="mlp"):
    config = {"mlp": {"kind": "mlp", "hidden": 16}, "rbf": {"kind": "rbf", "centres_per_axis": [5, 5, 3, 3, 3]},
              "grid": {"kind": "grid", "points_per_axis": [5, 5, 3, 2, 2]}}[kind]
    approximator = make_approximator(config, domain=DOMAIN, rng=np.random.default_rng(0))
    rng = np.random.default_rng(1)
    features = rng.uniform([-100, -100, -np.pi, 0.2, -0.2], [100, 100, np.pi, 2.4, 2.4], (64, 5))
    approximator.fit_step(features, 200.0 + 0.05 * features[:, 0] ** 2)
    return approximator


def card():
    return {"problem": ProblemConfig().to_dict(), "tau_max": TAU_MAX, "seed": 3, "steps_to_convergence": 12,
            "final_bellman_residual": 0.5, "training_wall_time_s": 1.25}


@pytest.fixture
def saved(tmp_path):
    path = tmp_path / "value_net.pt"
    approximator = trained()
    save_checkpoint(path, approximator, card())
    return path, approximator


@pytest.mark.parametrize("kind", ["mlp", "rbf", "grid"])
def test_round_trip_is_bit_exact_and_plain_data(tmp_path, kind):
    path = tmp_path / "value_net.pt"
    approximator = trained(kind)
    save_checkpoint(path, approximator, card())
    loaded, loaded_card = load_checkpoint(path, expected={"problem": ProblemConfig().to_dict(), "tau_max": TAU_MAX,
                                                          "approximator": {"kind": kind}})
    probe = np.random.default_rng(2).uniform([-100, -100, -np.pi, 0.2, -0.2], [100, 100, np.pi, 2.4, 2.4], (500, 5))
    np.testing.assert_array_equal(loaded.predict(probe), approximator.predict(probe))
    assert loaded.config() == approximator.config()
    assert loaded_card["seed"] == 3 and loaded_card["format"] == FORMAT
    assert loaded_card["approximator"] == approximator.config()
    payload = torch.load(path, weights_only=True)
    assert set(payload) == {"format", "config", "state_dict"}
    assert json.loads(card_path(path).read_text()) == loaded_card


def test_refuses_to_overwrite(saved):
    path, approximator = saved
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="overwrite=True"):
        save_checkpoint(path, approximator, card())
    assert path.read_bytes() == before
    card_path(path).unlink()  # the card alone existing blocks too, and vice versa
    with pytest.raises(FileExistsError):
        save_checkpoint(path, approximator, card())
    save_checkpoint(path, approximator, {**card(), "seed": 4}, overwrite=True)
    assert load_checkpoint(path)[1]["seed"] == 4


def test_rejects_bad_card_and_suffix(tmp_path):
    approximator = trained("grid")
    with pytest.raises(InvalidInputError, match="suffix|\\.pt"):
        save_checkpoint(tmp_path / "value_net.json", approximator, card())
    with pytest.raises(InvalidInputError, match="JSON"):
        save_checkpoint(tmp_path / "a.pt", approximator, {"residual": float("nan")})
    with pytest.raises(InvalidInputError, match="approximator"):
        save_checkpoint(tmp_path / "b.pt", approximator, {"approximator": {"kind": "mlp"}})
    assert not any(tmp_path.iterdir())


def test_missing_file(tmp_path):
    with pytest.raises(ModelFileError, match="not found"):
        load_checkpoint(tmp_path / "absent.pt")


def test_missing_card(saved):
    path, _ = saved
    card_path(path).unlink()
    with pytest.raises(ModelFileError, match="model card not found"):
        load_checkpoint(path)


def test_corrupt_card(saved):
    path, _ = saved
    card_path(path).write_text("{not json")
    with pytest.raises(ModelFileError, match="not valid JSON"):
        load_checkpoint(path)


def test_truncated_file(saved):
    path, _ = saved
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match="not a loadable"):
        load_checkpoint(path)


def test_random_bytes(saved):
    path, _ = saved
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ModelFileError, match="not a loadable"):
        load_checkpoint(path)


def test_foreign_torch_file(saved):
    path, _ = saved
    torch.save({"weights": torch.zeros(3)}, path)
    with pytest.raises(ModelFileError, match="is not a selftrig_ros.value_approximator"):
        load_checkpoint(path)


class _Exploit:
    """Unpickling this would run a shell command creating ``marker``."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.mark.parametrize("container", ["torch_zip", "raw_pickle"])
def test_malicious_pickle_does_not_execute(saved, tmp_path, container):
    path, approximator = saved
    marker = tmp_path / "pwned"
    payload = {"format": FORMAT, "config": approximator.config(), "state_dict": _Exploit(marker)}
    if container == "torch_zip":
        torch.save(payload, path)
    else:
        path.write_bytes(pickle.dumps(payload, protocol=2))
    # Sanity check that the exploit is real: plain pickle would run it.
    probe = tmp_path / "probe"
    pickle.loads(pickle.dumps(_Exploit(probe)))
    assert probe.exists()
    with pytest.raises(ModelFileError):
        load_checkpoint(path)
    assert not marker.exists()


def test_wrong_shapes(saved):
    path, approximator = saved
    state = approximator.state_dict()
    state["hidden.weight"] = torch.zeros(17, 5, dtype=torch.float64)
    torch.save({"format": FORMAT, "config": approximator.config(), "state_dict": state}, path)
    with pytest.raises(ModelFileError, match=r"hidden\.weight.*\(17, 5\).*\(16, 5\)"):
        load_checkpoint(path)


def test_wrong_cost_parameters(saved):
    path, _ = saved
    problem = ProblemConfig().to_dict()
    problem["cost"]["sampling_cost"] = 20.0
    with pytest.raises(ModelFileError, match=r"problem\.cost\.sampling_cost: card 15\.0, expected 20\.0"):
        load_checkpoint(path, expected={"problem": problem})


def test_wrong_provider_checksum(saved):
    path, _ = saved
    with pytest.raises(ModelFileError, match=r"tau_max\.table_sha256: card 'abab.*expected 'cdcd"):
        load_checkpoint(path, expected={"tau_max": {"kind": "lmi", "table_sha256": "cd" * 32}})


def test_wrong_approximator_config_and_missing_key(saved):
    path, _ = saved
    with pytest.raises(ModelFileError, match=r"approximator\.hidden: card 16, expected 100"):
        load_checkpoint(path, expected={"approximator": {"kind": "mlp", "hidden": 100}})
    with pytest.raises(ModelFileError, match=r"git_commit: card <missing>, expected 'abc'"):
        load_checkpoint(path, expected={"git_commit": "abc"})


def test_ignored_card_paths_are_not_compared(saved):
    path, _ = saved
    problem = ProblemConfig().to_dict()
    problem["cost"]["sampling_cost"] = 0.01
    load_checkpoint(path, expected={"problem": problem}, ignore={"problem.cost.sampling_cost"})
    with pytest.raises(ModelFileError, match=r"problem\.cost\.sampling_cost: card 15\.0, expected 0\.01"):
        load_checkpoint(path, expected={"problem": problem}, ignore={"problem.cost.gamma"})
    # A card that lacks the key (e.g. holds a range instead) passes as well.
    load_checkpoint(path, expected={"problem": {"cost": {"sampling_cost_x": 1.0}}},
                    ignore={"problem.cost.sampling_cost_x"})


def test_card_and_checkpoint_must_agree(saved):
    path, _ = saved
    document = json.loads(card_path(path).read_text())
    document["approximator"]["hidden"] = 32
    card_path(path).write_text(json.dumps(document))
    with pytest.raises(ModelFileError, match="describes approximator"):
        load_checkpoint(path)
