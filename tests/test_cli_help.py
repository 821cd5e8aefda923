"""Every `modar` (and `modar-viewer`) --help is written for the command line.

No Sphinx / numpydoc markup (double backticks, :func: roles, directives), no Python argument
names (``overwrite=True``), every option explained, every subcommand described.
"""

from __future__ import annotations

import argparse
import re

import pytest

from modar.cli import build_parser
from modar_viewer.cli import build_parser as build_viewer_parser

MARKUP = re.compile(
    r"``|:(func|mod|data|class|meth|attr|obj|ref|py:\w+):|^\s*\.\. [a-z-]+::|\b\w+=(True|False|None)\b",
    re.MULTILINE,
)

# modar/hardware/cli.py is being reworded in parallel (issue 15): strict, so this list must shrink
# to nothing once `lens off` and `lens status` carry their own descriptions.
UNDESCRIBED_FOR_NOW: set[str] = set()


def walk(parser: argparse.ArgumentParser, path: tuple[str, ...]):
    yield " ".join(path), parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from walk(sub, (*path, name))


PARSERS = dict(walk(build_parser(), ("modar",))) | dict(
    walk(build_viewer_parser(), ("modar-viewer",))
)


def test_the_walk_sees_the_commands():
    assert {
        "modar depth",
        "modar stack init",
        "modar stack info",
        "modar mesh",
        "modar plan",
        "modar experiment blur-cells",
        "modar bench accuracy",
        "modar-viewer",
    } <= set(PARSERS)


@pytest.mark.parametrize("command", sorted(PARSERS))
def test_help_has_no_markup_and_every_option_says_what_it_does(command):
    parser = PARSERS[command]
    text = parser.format_help()
    found = MARKUP.search(text)
    assert found is None, f"`{command} --help` shows {found.group(0)!r}"
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                assert choice.help, f"`{command}`: subcommand {choice.dest!r} has no help line"
        else:
            assert action.help, (
                f"`{command}`: {'/'.join(action.option_strings) or action.dest} has no help"
            )


@pytest.mark.parametrize(
    "command",
    [
        pytest.param(
            c,
            marks=pytest.mark.xfail(
                strict=True, reason="modar/hardware/cli.py: no description yet"
            ),
        )
        if c in UNDESCRIBED_FOR_NOW
        else c
        for c in sorted(PARSERS)
        if " " in c
    ],
)
def test_every_subcommand_is_described(command):
    assert PARSERS[command].description, f"`{command} --help` does not say what the command does"


def _commands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def test_a_command_builds_its_own_parser_alone_and_the_same_one() -> None:
    """``build_parser(command)`` (what ``main`` builds for a run) holds that command's parser (and
    its group's), option for option the one of the full parser; the table names every command."""
    from modar.cli import COMMANDS

    full = _commands(build_parser())
    assert list(full) == list(COMMANDS)
    for name in COMMANDS:
        alone = _commands(build_parser(name))
        assert name in alone and len(alone) <= 3
        assert alone[name].format_help() == full[name].format_help()
    argv = ["depth", "my_stack", "-o", "out", "--surface", "9", "--method", "fast"]
    assert vars(build_parser("depth").parse_args(argv)) == vars(build_parser().parse_args(argv))
    assert len(_commands(build_parser("no-such-command"))) == len(COMMANDS)  # the error lists all
