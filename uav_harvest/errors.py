"""Errors caused by user input (maps, YAML, bags, checkpoints, telemetry, CLI arguments).

The CLI turns a :class:`UserInputError` into one line on stderr and exit code 2; nodes log it as a
rejection. Anything else that escapes is a bug and keeps its traceback.
"""
from __future__ import annotations


class UserInputError(Exception):
    """Bad input from a user: the message names what is wrong and where (file, row, column, key)."""

    exit_code = 2
