"""Malformed command-line input ends in one error line naming the value, exit 2, nothing written."""

from __future__ import annotations

import pytest

from selftrig_ros.cli import main


@pytest.mark.parametrize("argv, named", [
    (["decide", "1e308", "1", "0", "--ref", "1", "1"], "X1 = 1e+308"),
    (["decide", "0.1", "-500", "0", "--ref", "1", "1"], "X2 = -500.0"),
])  # non-finite input is refused while parsing (tests/test_cli_arguments.py)
def test_decide_refuses_states_outside_the_domain_naming_the_value(argv, named, capsys):
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and named in lines[0], captured.err
    assert captured.out == ""


def test_train_checks_its_output_directory_before_training(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert main(["train", "--quick", "--out", str(blocker / "models")]) == 2
    captured = capsys.readouterr()
    assert "value iteration" not in captured.err  # refused before the first step (tqdm writes to stderr)
    assert len(captured.err.strip().splitlines()) == 1 and "a_file" in captured.err


def test_optimum_refuses_an_initial_error_outside_its_grid_before_solving(capsys):
    assert main(["optimum", "--box", "2", "--initial-error", "3,0,0", "--episodes", "2"]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "--initial-error 3,0,0" in lines[0] and "2 m" in lines[0], captured.err
    assert "backups" not in captured.err  # refused before the solve's progress bar
