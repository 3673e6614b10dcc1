"""Fault injection: bad model files for the trigger controller's adp policy.

A tiny but valid checkpoint is trained here (core.dp.value_iteration, a few steps) and corrupted:
missing, truncated, wrong tensor shapes, trained for another cost (S = 20 instead of 15), and two
malicious pickles (plain pickle and torch zip) that run code when unpickled without
``weights_only``. The controller must refuse each with a message naming the file and the reason,
never run file content (a marker file proves the payload would run), and with
``fallback:=tau_max`` run the tau_max policy and say so on /diagnostics (level WARN).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rosutil import executable, private_context, ros_env, wait_for

DOMAIN_ID = 73
TAU_MAX = 0.3


def _train(directory: Path, cost=None) -> Path:
    import torch

    from selftrig_ros.core.artifacts import save_checkpoint
    from selftrig_ros.core.config import ProblemConfig
    from selftrig_ros.core.stability.taumax import make_tau_max
    from selftrig_ros.core.dp.value_iteration import TrainingConfig, model_card, train_value_function

    torch.set_num_threads(1)
    spec = f"constant:{TAU_MAX}"  # the tau_max bound is part of the problem (and of the card)
    problem = ProblemConfig(tau_max=spec) if cost is None else ProblemConfig(cost=cost, tau_max=spec)
    tau_max = make_tau_max({"name": "constant", "value": TAU_MAX}, problem)
    config = TrainingConfig(batch_size=8, max_steps=2, probe_states=8, properties_every=1000, checkpoint_every=1000,
                            approximator={"kind": "mlp", "hidden": 8, "output_offset": 1000.0, "output_scale": 500.0})
    result = train_value_function(problem=problem, tau_max=tau_max, config=config)
    path = directory / "value_net.pt"
    save_checkpoint(path, result.approximator, model_card(problem=problem, tau_max=tau_max, config=config,
                                                          result=result))
    return path


class _Payload:
    """Unpickles into a call of exec: creates the marker file (what an attacker's code would do)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return exec, (f"open({str(self.marker)!r}, 'w').close()",)


def _copy(valid: Path, directory: Path, name: str) -> Path:
    """A copy of the valid checkpoint and its card under ``directory/name/``."""
    target = directory / name
    target.mkdir()
    shutil.copy(valid, target / valid.name)
    shutil.copy(valid.with_suffix(".json"), target / valid.with_suffix(".json").name)
    return target / valid.name


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """name -> (path, marker or None) of every bad model file, plus 'valid'."""
    import pickle

    import torch

    from selftrig_ros.core.config import CostParams

    root = tmp_path_factory.mktemp("models")
    (root / "valid").mkdir()
    valid = _train(root / "valid")
    (root / "wrong_cost").mkdir()
    files = {"valid": (valid, None), "wrong_cost": (_train(root / "wrong_cost", CostParams(sampling_cost=20.0)), None)}
    files["missing"] = (root / "nowhere" / "value_net.pt", None)
    truncated = _copy(valid, root, "truncated")
    truncated.write_bytes(valid.read_bytes()[: valid.stat().st_size // 2])
    files["truncated"] = (truncated, None)
    shapes = _copy(valid, root, "wrong_shapes")
    payload = torch.load(valid, weights_only=True)
    payload["state_dict"] = {k: torch.zeros(tuple(d + 1 for d in v.shape)) for k, v in payload["state_dict"].items()}
    torch.save(payload, shapes)
    files["wrong_shapes"] = (shapes, None)
    plain = _copy(valid, root, "malicious_pickle")
    plain.write_bytes(pickle.dumps({"format": "x", "config": {}, "state_dict": _Payload(root / "marker_pickle")}))
    files["malicious_pickle"] = (plain, root / "marker_pickle")
    zipped = _copy(valid, root, "malicious_torch")
    payload = torch.load(valid, weights_only=True)
    payload["config"] = _Payload(root / "marker_torch")
    torch.save(payload, zipped)
    files["malicious_torch"] = (zipped, root / "marker_torch")
    return files


REASONS = {
    "missing": "does not exist",
    "truncated": "not a loadable selftrig_ros checkpoint",
    "wrong_shapes": "shape",
    "wrong_cost": "problem.cost.sampling_cost: card 20.0, expected 15.0",
    "malicious_pickle": "weights_only",
    "malicious_torch": "weights_only",
}


def _config(path: Path, **kwargs):
    from selftrig_ros.nodes.trigger_controller import ControllerParams

    return ControllerParams(policy="adp", model_path=str(path), problem_set=f"tau_max=constant:{TAU_MAX}", **kwargs)


@pytest.mark.parametrize("name", ["malicious_pickle", "malicious_torch"])
def test_the_malicious_files_would_run_code_under_plain_unpickling(models, name):
    path, marker = models[name]
    # Deliberately unsafe loaders, in a throwaway subprocess: they prove the crafted files really
    # carry a payload, so the controller's refusal (weights_only=True) is what keeps it from running.
    loader = ("import pickle, sys; pickle.load(open(sys.argv[1], 'rb'))" if name == "malicious_pickle" else
              "import torch, sys; torch.load(sys.argv[1], weights_only=False)")
    subprocess.run([sys.executable, "-c", loader, str(path)], check=False, capture_output=True, timeout=120)
    assert marker.exists(), "the payload did not run: the test file proves nothing"
    marker.unlink()


def test_the_valid_checkpoint_loads_as_adp(models):
    from selftrig_ros.nodes.trigger_controller import build_policy

    cfg = _config(models["valid"][0])
    policy, reason = build_policy(cfg, cfg.problem_config())
    assert policy.name == "adp" and reason is None


@pytest.mark.parametrize("name", sorted(REASONS))
def test_the_controller_refuses_each_bad_model_with_a_clear_reason(models, name):
    from selftrig_ros.core.errors import ModelFileError
    from selftrig_ros.nodes.trigger_controller import build_policy

    path, marker = models[name]
    cfg = _config(path)
    with pytest.raises(ModelFileError) as info:
        build_policy(cfg, cfg.problem_config())
    message = str(info.value)
    assert str(path) in message and REASONS[name] in message and "fallback:=tau_max" in message, message
    assert marker is None or not marker.exists(), "file content was executed"
    policy, reason = build_policy(_config(path, fallback="tau_max"), cfg.problem_config())
    assert policy.name == "tau_max" and REASONS[name] in reason


@pytest.mark.graph
def test_controller_process_exits_1_on_a_malicious_model_and_never_runs_it(models, tmp_path):
    path, marker = models["malicious_torch"]
    log = tmp_path / "controller.log"
    with open(log, "wb") as out:
        process = subprocess.run([str(executable("trigger_controller")), "--ros-args", "-p", f"model_path:={path}",
                                  "-p", "problem_set:=tau_max=constant:0.3"], env=ros_env(DOMAIN_ID), stdout=out,
                                 stderr=subprocess.STDOUT, timeout=120)
    text = log.read_text()
    assert process.returncode == 1, text
    assert "Traceback" not in text and "weights_only" in text and str(path) in text
    assert not marker.exists()


def test_fallback_mode_runs_without_a_network_and_says_so_on_diagnostics(models):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from selftrig_ros.nodes.trigger_controller import TriggerController

    path, marker = models["malicious_torch"]
    with private_context(DOMAIN_ID) as ctx:
        controller = TriggerController(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True),
            Parameter("model_path", value=str(path)), Parameter("fallback", value="tau_max"),
            Parameter("problem_set", value=f"tau_max=constant:{TAU_MAX}")])
        probe = rclpy.create_node("diagnostics_probe", context=ctx)
        statuses = []
        probe.create_subscription(DiagnosticArray, "/diagnostics",
                                  lambda m: statuses.extend(s for s in m.status if "trigger_controller" in s.name), 10)
        executor = SingleThreadedExecutor(context=ctx)
        for node in (controller, probe):
            executor.add_node(node)
        try:
            wait_for(lambda: statuses, 10.0, step=lambda: executor.spin_once(timeout_sec=0.05), what="/diagnostics")
        finally:
            executor.shutdown()
            controller.destroy_node()
            probe.destroy_node()
    status = statuses[0]
    values = {kv.key: kv.value for kv in status.values}
    assert status.level == DiagnosticStatus.WARN
    assert values["status/policy"] == "tau_max"
    assert "running tau_max" in values["status/fallback_reason"] and "weights_only" in values["status/fallback_reason"]
    assert status.message == values["status/fallback_reason"]
    assert not marker.exists()
