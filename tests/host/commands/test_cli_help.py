"""Every subcommand's ``--help`` in cantools' manner: argparse prints each option's default
(:class:`host.commands.HelpFormatter`), once, and never a default that is None."""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator

import pytest

from host.commands import COMMANDS, HelpFormatter
from host.commands.cli import build_parser, main

DEFAULT_WORD = re.compile(r"\bdefault\b", re.I)


def _parsers(
    parser: argparse.ArgumentParser, name: str = "pneubench"
) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub, child in action.choices.items():
                yield f"{name} {sub}", child
                yield from _parsers(child, f"{name} {sub}")


PARSERS = dict(_parsers(build_parser()))


def _helps(parser: argparse.ArgumentParser) -> Iterator[tuple[argparse.Action, str]]:
    """Each option's help as ``--help`` prints it (before line wrapping)."""
    formatter = parser._get_formatter()
    for action in parser._actions:
        if action.help in (None, argparse.SUPPRESS):
            continue
        if isinstance(action, argparse._SubParsersAction):
            continue
        yield action, formatter._expand_help(action)


def test_every_command_is_walked() -> None:
    assert {name.split()[1] for name in PARSERS} == set(COMMANDS)
    assert "pneubench gains set" in PARSERS and "pneubench plant characterize" in PARSERS


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_every_subcommand_prints_its_defaults_with_the_one_formatter(name: str) -> None:
    assert PARSERS[name].formatter_class is HelpFormatter


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_no_option_says_its_default_twice_or_says_none(name: str) -> None:
    wrong = []
    for action, text in _helps(PARSERS[name]):
        option = "/".join(action.option_strings) or action.dest
        if "(default: None)" in text or len(DEFAULT_WORD.findall(text)) > 1:
            wrong.append(f"{option}: {text}")
        shown = action.nargs != 0 and action.default not in (None, [], argparse.SUPPRESS)
        if shown and "(default: " not in text:
            wrong.append(f"{option} (default {action.default!r} not shown): {text}")
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("command", COMMANDS)
def test_help_as_printed_shows_no_none_default(
    command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exited:
        main([command, "--help"])
    assert exited.value.code == 0
    out = capsys.readouterr().out
    assert "(default: None)" not in out and "(default: [])" not in out
    assert "(default: False)" not in out and "(default: True)" not in out
    assert f"usage: pneubench {command}" in out


def test_defaults_read_as_they_are_typed(capsys: pytest.CaptureFixture[str]) -> None:
    helps = {a.dest: text for a, text in _helps(PARSERS["pneubench identify"])}
    assert helps["amplitudes"].endswith("(default: 1,3)")  # a list as --amplitudes takes it
    assert helps["out"].endswith("(default: runs/identify)")
    tune = {a.dest: text for a, text in _helps(PARSERS["pneubench tune"])}
    assert tune["out"] == "output directory (default runs/tune-SCENARIO-CONTROLLER)"
    assert tune["budget"] == "evaluations at most (default: 600)"
    assert tune["overshoot_limit"].endswith("[%] (default: 5.0)")
