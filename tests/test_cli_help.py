"""Every option of every command has help text and shows its default in --help."""

from __future__ import annotations

import argparse
import re

import pytest

from dbw_gateway.cli import COMMANDS, all_parsers, build_parser

# the evaluation's commands are the lead's (gateway/evaluate/**): checked for help text there
NOT_HERE = ("evaluate", "demo")


def _options():
    parser = build_parser(tuple(c for c in COMMANDS if c not in NOT_HERE))
    for each in all_parsers(parser):
        for action in each._actions:
            if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction, argparse._VersionAction)):
                continue
            yield each, action


def test_every_option_has_help():
    missing = [f"{p.prog} {'/'.join(a.option_strings) or a.dest}" for p, a in _options() if not (a.help or "").strip()]
    assert missing == []


def option_help(parser: argparse.ArgumentParser, flag: str) -> str:
    """The help paragraph of `flag` in `parser`'s --help (after the usage), on one line."""
    text = parser.format_help()
    match = re.search(rf"\n  (?:-\w(?: \S+)?, )?{re.escape(flag)}(?=[ \n])", text)
    assert match is not None, f"{parser.prog}: {flag} not in --help"
    end = text.find("\n  -", match.end())
    return " ".join(text[match.start():end if end > 0 else len(text)].split())


def test_every_default_is_shown_in_help():
    hidden = []
    for parser, action in _options():
        if action.default in (None, False, argparse.SUPPRESS, []) or not action.option_strings:
            continue
        if "default" not in option_help(parser, action.option_strings[-1]).lower():
            hidden.append(f"{parser.prog} {action.option_strings[-1]}")
    assert hidden == []


@pytest.mark.parametrize(("command", "option", "shown"), [
    (["dataset"], "--period", "(default: 0.05)"),
    (["train"], "--taps", "(default:"),
    (["calibrate"], "--starts", "(default 10"),
])
def test_the_issue_s_examples_show_their_defaults(command, option, shown):
    parser = build_parser(tuple(command))
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command[0]]
    assert shown in option_help(sub, option)
