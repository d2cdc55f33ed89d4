"""``uav-harvest``: the command-line entry point.

Each sub-command lives in its own module under ``uav_harvest.commands`` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` (a callable taking the parsed
arguments and returning an exit code). Modules keep heavy imports (torch, rclpy, matplotlib) inside
their functions so that ``--help`` stays fast.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from uav_harvest import __version__
from uav_harvest.errors import UserInputError, one_line
from uav_harvest.progress import PROGRESS_ENV

#: Sub-command modules in the order ``--help`` lists them. A module that is not there yet is skipped.
COMMAND_MODULES = (
    "mission",
    "map",
    "model",
    "train",
    "evaluate",
    "report",
    "replay",
    "bag",
    "bench",
    "mavlink_emulator",
)

#: The commands that draw progress bars (tqdm): only on a terminal, or with their --progress.
PROGRESS_COMMANDS = {("train",), ("evaluate",), ("report",), ("model", "ship"), ("bench", "sim"), ("bench", "train"),
                     ("bench", "policy")}


class OneLineErrorParser(argparse.ArgumentParser):
    """argparse's parser, whose usage errors are one line (argparse prints the whole usage block first):
    ``uav-harvest mission: error: argument --timeout: expected a finite number > 0, got nan (see --help)``,
    exit code 2, like every other bad input. Sub-command parsers are of this class too."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="uav-harvest",
        description=(
            "Multi-UAV IoT data harvesting with learned decentralized policies (ROS 2 Jazzy). "
            "DDS stays on loopback unless UAV_HARVEST_NETWORK=1 is set."
        ),
    )
    parser.add_argument("--version", action="version", version=f"uav-harvest {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"uav_harvest.commands.{name}")
        except ModuleNotFoundError as error:
            if error.name == f"uav_harvest.commands.{name}":
                continue
            raise
        module.register(subparsers)
    for words, command in _command_parsers(parser):
        if words in PROGRESS_COMMANDS:
            command.add_argument("--progress", action="store_true",
                                 help="progress bars also where stderr is not a terminal (a log file); "
                                      "default: only on a terminal")
    return parser


def _command_parsers(parser: argparse.ArgumentParser, words: tuple[str, ...] = ()):
    """Every command's parser below ``parser``, with the words that name it (``("bench", "sim")``)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, subparser in action.choices.items():
                yield (*words, name), subparser
                yield from _command_parsers(subparser, (*words, name))


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command behind the one error boundary: a user's mistake (a :class:`UserInputError`, or a
    file the system refuses, e.g. an output folder that cannot be created) is one line and exit 2;
    anything else is a bug and keeps its traceback. A reader of our output that went away (``| head``)
    ends the command quietly, as with any Unix tool."""
    try:
        code = _run(argv)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's own flush at exit
        return code
    except BrokenPipeError:
        # Python's exit flushes stdout once more: point it at /dev/null so that flush has nowhere to fail.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def _run(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None else 2
    if getattr(args, "progress", False):
        os.environ[PROGRESS_ENV] = "1"  # also for the processes the command starts
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:
        raise
    except UserInputError as error:
        print(f"uav-harvest: error: {one_line(str(error))}", file=sys.stderr)
        return error.exit_code
    except OSError as error:
        if error.filename is None:
            raise
        # A path the user gave that the system refuses (permissions, read-only or virtual file systems).
        where = error.filename if error.filename2 is None else f"{error.filename} -> {error.filename2}"
        print(f"uav-harvest: error: {where}: {error.strerror or error}", file=sys.stderr)
        return UserInputError.exit_code
    except KeyboardInterrupt:
        print("uav-harvest: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
