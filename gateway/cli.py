"""`dbw-gateway` front door. Each subcommand lives in its own module exposing

    add_parser(subparsers) -> argparse.ArgumentParser   (sets defaults(func=run))
    run(args) -> int

Why a name → module table imported lazily: `dbw-gateway run` on the vehicle loads the daemon's
modules and nothing else (no simulator, learning, evaluation or telemetry-tool code; a test checks
`sys.modules`). Only `--help` and an unknown command import every module, to list them all. A
command module that fails to import is an error (one line, non-zero exit), never a command that
silently disappears.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from pathlib import Path
from types import ModuleType
from typing import NoReturn

from . import __version__
from .errors import UserError

# subcommand name -> module that implements it (order = order in --help)
COMMANDS: dict[str, str] = {
    "run": "dbw_gateway.daemon",
    "check": "dbw_gateway.check",
    "cangw": "dbw_gateway.cangw",
    "sim": "dbw_gateway.sim.cli",
    "record": "dbw_gateway.learn.record",
    "dataset": "dbw_gateway.learn.dataset",
    "replay": "dbw_gateway.replay",
    "analyze": "dbw_gateway.learn.analyze",
    "train": "dbw_gateway.learn.train",
    "calibrate": "dbw_gateway.learn.calibrate",
    "evaluate": "dbw_gateway.evaluate.cli",
    "demo": "dbw_gateway.evaluate.demo",
    "telemetry": "dbw_gateway.tools.cli",
}

# python-can imports asammdf (and with it pandas and sympy) for its MF4 log format whenever it is
# installed, as it is with the learning extras: 1-2.5 s of start-up for every command, for a format
# most never touch. CAN logs only ever come in and go out as paths on the command line (a log to
# read, `record`'s or `sim --log`'s output), so asammdf is imported only when one of them names an
# .mf4 file; the daemon never does. Without it python-can's MF4 reader and writer say so
# (NotImplementedError), as on an install without asammdf.
_MF4_PACKAGES = ("asammdf",)

# Options of the top-level parser that take no value (so the first other word is the command).
_TOP_FLAGS = frozenset({"-v", "--verbose", "-vv", "-vvv", "-h", "--help", "--version"})


class CommandUnavailable(Exception):
    """A subcommand's module does not import: the install is broken or incomplete."""

    def __init__(self, command: str, module: str, cause: BaseException):
        self.command = command
        if isinstance(cause, ModuleNotFoundError):
            detail = _missing_package(cause)
        else:
            first = str(cause).splitlines()[0] if str(cause) else ""
            detail = f"cannot load {module} ({type(cause).__name__}: {first})"
        super().__init__(detail)


def _missing_package(exc: ModuleNotFoundError) -> str:
    return f"needs the Python package '{exc.name}', which is not installed (pip install 'dbw-gateway[all]')"


def _command_module(name: str) -> ModuleType:
    module = COMMANDS[name]
    try:
        return importlib.import_module(module)
    except Exception as exc:  # ImportError, or any error while the module body runs
        raise CommandUnavailable(name, module, exc) from exc


class OneLineErrorParser(argparse.ArgumentParser):
    """A usage mistake is one line on stderr naming the option and what is wrong, exit 2 (the usage
    text is one `--help` away). Sub-command parsers are of the same class (argparse's default)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """argparse's ArgumentDefaultsHelpFormatter rule, minus the noise: an option's help ends with
    "(default: X)" unless it already says its default, or it has none to show (a flag off by
    default, None, an empty list)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("default" in text.lower() or default in (None, False, argparse.SUPPRESS) or default == []
                or isinstance(action, (argparse._HelpAction, argparse._VersionAction))
                or (not action.option_strings and action.nargs not in (argparse.OPTIONAL, argparse.ZERO_OR_MORE))):
            return text
        return f"{text} (default: %(default)s)"


def all_parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """`parser` and every sub-command parser below it."""
    found = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):
                found.extend(all_parsers(child))
    return found


def build_parser(commands: tuple[str, ...] | None = None) -> argparse.ArgumentParser:
    """The parser with the given subcommands (default: all of them, which imports every module)."""
    parser = OneLineErrorParser(
        prog="dbw-gateway",
        description="Drive-by-wire steering gateway: decode, predict, compensate, re-emit, publish.")
    parser.add_argument("--version", action="version", version=f"dbw-gateway {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in commands if commands is not None else tuple(COMMANDS):
        _command_module(name).add_parser(sub)
    for each in all_parsers(parser):      # every --help shows the defaults (one rule for all commands)
        each.formatter_class = DefaultsHelpFormatter
    return parser


def requested_command(argv: list[str]) -> str | None:
    """The subcommand named on the command line, if it is a known one (the first non-option word)."""
    for word in argv:
        if word in _TOP_FLAGS or (word.startswith("-v") and set(word[1:]) == {"v"}):
            continue
        return word if word in COMMANDS else None
    return None


def names_an_mf4_log(argv: list[str]) -> bool:
    """Whether a command-line word (or an `--option=value`'s value) is a path with an .mf4 suffix."""
    for word in argv:
        value = word.split("=", 1)[1] if word.startswith("-") and "=" in word else word
        if ".mf4" in (suffix.lower() for suffix in Path(value).suffixes):
            return True
    return False


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = requested_command(argv)
    if command == "run" or not names_an_mf4_log(argv):
        for name in _MF4_PACKAGES:
            # `import asammdf` then raises ImportError, which python-can expects (None in sys.modules is
            # the documented way to block an import; typeshed types the values as modules only)
            sys.modules.setdefault(name, None)  # type: ignore[arg-type]
    try:
        parser = build_parser((command,) if command is not None else None)
    except CommandUnavailable as exc:
        print(f"dbw-gateway {exc.command}: error: {exc}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    level = max(logging.DEBUG, logging.WARNING - 10 * min(args.verbose, 2))
    if getattr(args, "command", None) == "run":
        # a service: its start, reload and stop lines (INFO) belong in the journal without -v
        # (the unit's `-v run` stays INFO; -vv is debug)
        level = min(level, logging.INFO)
    # under systemd (JOURNAL_STREAM set) the journal stamps each line itself
    stamp = "" if os.environ.get("JOURNAL_STREAM") else "%(asctime)s "
    logging.basicConfig(level=level, format=f"{stamp}%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"dbw-gateway {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except ModuleNotFoundError as exc:
        print(f"dbw-gateway {args.command}: error: {_missing_package(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # the reader went away (`dbw-gateway check ... | head`): stop quietly, as Unix tools do
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
