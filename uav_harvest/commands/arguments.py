"""argparse types shared by the subcommands (argparse turns their errors into exit code 2)."""
from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

from uav_harvest.errors import UserInputError
from uav_harvest.help_text import DefaultsHelpFormatter  # noqa: F401  (the commands import it from here)


def whole_number(minimum: int) -> Callable[[str], int]:
    """An argparse type: an int of at least ``minimum``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum}, got {value}")
        return value
    return parse


positive = whole_number(1)
non_negative = whole_number(0)


def finite_number(minimum: float | None = None, *, above: bool = False,
                  maximum: float | None = None) -> Callable[[str], float]:
    """An argparse type: a finite float (``nan`` and ``inf`` are refused: a time limit of ``nan`` would switch
    the limit off), at least ``minimum`` (greater than it with ``above``) and at most ``maximum``."""
    if minimum is None:
        rule = "a finite number"
    else:
        rule = f"a finite number {'>' if above else '>='} {minimum:g}"
    if maximum is not None:
        rule += f" and <= {maximum:g}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {rule}, got {text!r}") from None
        if (not math.isfinite(value) or (minimum is not None and (value <= minimum if above else value < minimum))
                or (maximum is not None and value > maximum)):
            raise argparse.ArgumentTypeError(f"expected {rule}, got {text}")
        return value
    return parse


#: A finite float > 0 (a learning rate, a rate, a time limit in seconds).
positive_number = finite_number(0.0, above=True)
#: A finite float >= 0 (a duration that may be 0, an amount).
non_negative_number = finite_number(0.0)
#: A finite float in [0, 1] (a battery charge).
unit_fraction = finite_number(0.0, maximum=1.0)


#: What --return-reserve STEPS does (evaluate, mission, report).
RETURN_RESERVE_RULE = ("the safety controller's low-battery return (not in the paper): a UAV whose flight time left "
                       "is at most its way home + 1 + STEPS is flown home and lands")

#: What the commands fly when --return-reserve is not given.
RETURN_RESERVE_DEFAULT = "the return a learned policy was trained with (recorded in its file), else off as in the paper"


FIGURE_SUFFIXES = (".png", ".pdf", ".svg")


def check_figure_path(flag: str, path: Path) -> None:
    """A figure the command will write (``--plot``): a .png, .pdf or .svg in a folder that exists (the command
    creates no folder a user mistyped, as ``map render`` does not). UserInputError before anything starts."""
    if path.suffix.lower() not in FIGURE_SUFFIXES:
        raise UserInputError(f"{flag} {path}: give a .png, .pdf or .svg file")
    if path.is_dir():
        raise UserInputError(f"{flag} {path}: is a directory; give a .png, .pdf or .svg file")
    if not path.parent.is_dir():
        raise UserInputError(f"{flag} {path}: cannot write: folder {path.parent} does not exist")
