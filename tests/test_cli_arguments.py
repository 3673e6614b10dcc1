"""Every numeric argument of every ``selftrig`` subcommand is typed (cli.options.Bounded, or a
comma-separated cli.options.NumberList of them) and refuses non-numeric, non-finite and
out-of-range values at parse time: one error line naming the argument and the value (no usage
block), exit 2, before any work starts."""

from __future__ import annotations

import argparse

import pytest

from selftrig_ros.cli import SUBCOMMANDS, build_parser, main
from selftrig_ros.cli.options import Bounded, NumberList

# Valid values of the required positionals (the swept argument replaces its own).
POSITIONALS = {"decide": {"state": ["0.1", "0.2", "0.0"]}, "record": {"bag": ["new_bag"]},
               "report": {"bag": ["some_bag"]}, "echo": {"topic": ["robot/pose"]}}
REQUIRED_OPTIONS = {"decide": ["--ref", "1", "1"]}


def _subparser(command: str) -> argparse.ArgumentParser:
    parser = build_parser(only=command)
    subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return subparsers.choices[command]


def _arguments():
    for command in SUBCOMMANDS:
        for action in _subparser(command)._actions:
            if isinstance(action.type, Bounded):
                yield command, action


def _list_arguments():
    for command in SUBCOMMANDS:
        for action in _subparser(command)._actions:
            if isinstance(action.type, NumberList):
                yield command, action


def _count(action: argparse.Action) -> int:
    return action.nargs if isinstance(action.nargs, int) else 1


def _argv(command: str, action: argparse.Action, value: str) -> list[str]:
    argv = [command]
    for name, values in POSITIONALS.get(command, {}).items():
        argv += [value] * _count(action) if name == action.dest else values
    options = list(REQUIRED_OPTIONS.get(command, []))
    if action.option_strings:
        if action.option_strings[0] in options:  # replace the required option's values
            start = options.index(action.option_strings[0])
            del options[start:start + 1 + _count(action)]
        if _count(action) == 1:  # the = form: argparse would read "-inf" as an option
            options.append(f"{action.option_strings[0]}={value}")
        else:
            options += [action.option_strings[0]] + [value] * _count(action)
    return argv + options


def _bad_values(bounded: Bounded) -> list[str]:
    values = ["abc", "nan", "inf", "-inf"]
    if bounded.kind is int:
        values.append("1.5")
    if bounded.low is not None:
        values.append(repr(bounded.low if bounded.strict else bounded.low - 1))
    if bounded.high is not None:
        values.append(repr(bounded.high * 10 + 1))
    return values


def test_no_numeric_argument_is_parsed_with_a_bare_int_or_float():
    bare = [(command, action.dest) for command in SUBCOMMANDS for action in _subparser(command)._actions
            if action.type in (int, float)]
    assert not bare, f"use cli.options.Bounded for {bare}"


@pytest.mark.parametrize("command, action", list(_arguments()),
                         ids=[f"{c}:{a.option_strings[0] if a.option_strings else a.dest}" for c, a in _arguments()])
def test_each_numeric_argument_refuses_bad_values_in_one_line(command, action, capsys):
    name = action.option_strings[0] if action.option_strings else (action.metavar or action.dest)
    for bad in _bad_values(action.type):
        if bad == "-inf" and (_count(action) > 1 or not action.option_strings):
            continue  # argparse takes "-inf" for an option there; "-1" and "inf" cover the range
        assert main(_argv(command, action, bad)) == 2, (command, name, bad)
        errors = capsys.readouterr().err.splitlines()
        assert len(errors) == 1 and "error:" in errors[0] and name in errors[0] and repr(bad) in errors[0], (bad, errors)


def test_a_missing_coordinate_is_one_line_not_a_traceback(capsys):
    assert main(["decide", "1", "1", "--ref", "1", "1"]) == 2
    errors = capsys.readouterr().err.splitlines()
    assert len(errors) == 1 and "error:" in errors[0] and "X" in errors[0], errors


def _bad_lists(numbers: NumberList) -> list[str]:
    item = numbers.item
    good = str(item.kind(item.low + 1 if item.low is not None else 1))
    size = numbers.count or 2
    values = ["abc", ",".join([good] * (size - 1) + ["nan"]), ",".join([good] * (size - 1) + [""])]
    if numbers.count is not None:
        values.append(",".join([good] * (size + 1)))
    if numbers.distinct:
        values.append(",".join([good] * size))
    return values


@pytest.mark.parametrize("command, action", list(_list_arguments()),
                         ids=[f"{c}:{a.option_strings[0]}" for c, a in _list_arguments()])
def test_each_list_argument_refuses_bad_entries_in_one_line(command, action, capsys):
    name = action.option_strings[0]
    for bad in _bad_lists(action.type):
        assert main(_argv(command, action, bad)) == 2, (command, name, bad)
        errors = capsys.readouterr().err.splitlines()
        assert len(errors) == 1 and "error:" in errors[0] and name in errors[0], (bad, errors)
