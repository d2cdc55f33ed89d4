"""argparse types shared by the subcommands (argparse turns their errors into exit code 2)."""
from __future__ import annotations

import argparse
from collections.abc import Callable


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


def positive_number(text: str) -> float:
    """An argparse type: a finite float > 0 (a learning rate, a rate)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not 0.0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text}")
    return value


#: What --return-reserve STEPS does (evaluate, mission, report).
RETURN_RESERVE_RULE = ("the safety controller's low-battery return (not in the paper): a UAV whose flight time left "
                       "is at most its way home + 1 + STEPS is flown home and lands")

#: What the commands fly when --return-reserve is not given.
RETURN_RESERVE_DEFAULT = "the return a learned policy was trained with (recorded in its file), else off as in the paper"


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's defaults formatter, without its noise: no "(default: None)" for an option that has no
    default value, and nothing added to a help text that already says what the default is."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if action.default is None or action.default is argparse.SUPPRESS or "default" in text:
            return action.help
        return super()._get_help_string(action)
