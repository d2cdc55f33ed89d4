"""Errors caused by user input (maps, YAML, bags, checkpoints, telemetry, CLI arguments).

The CLI turns a :class:`UserInputError` into one line on stderr and exit code 2; nodes log it as a
rejection. Anything else that escapes is a bug and keeps its traceback. A command that supervises
child processes takes SIGTERM the way it takes Ctrl-C (:func:`sigterm_as_interrupt`), so a supervisor's
``kill`` stops its children cleanly instead of orphaning them.
"""
from __future__ import annotations

import signal
import threading
from typing import Any


def sigterm_as_interrupt() -> Any:
    """From now on SIGTERM raises KeyboardInterrupt (Ctrl-C's clean path); returns the handler it replaced,
    for :func:`restore_sigterm`. Only the main thread may install a handler: elsewhere nothing changes (None)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, interrupt)


def restore_sigterm(previous: Any) -> None:
    """Put back the SIGTERM handler :func:`sigterm_as_interrupt` replaced (None: it replaced none)."""
    if previous is not None:
        signal.signal(signal.SIGTERM, previous)


class UserInputError(Exception):
    """Bad input from a user: the message names what is wrong and where (file, row, column, key)."""

    exit_code = 2


def one_line(text: str) -> str:
    """``text`` as one line: a library's multi-line message (PyYAML's context and marks, torch's list of
    mismatched tensors) folded at the error boundary, so a bad input is always one line on stderr."""
    lines = [" ".join(line.split()) for line in str(text).splitlines()]
    return "; ".join(line for line in lines if line)
