"""When a progress bar (tqdm) is drawn: only on a terminal, as command-line tools do, unless asked for.

A bar redraws itself with carriage returns: on a terminal that is one line that moves, in a log file or a CI
transcript it is hundreds of lines. ``--progress`` (or ``UAV_HARVEST_PROGRESS=1``, which it sets, so the
processes a command starts follow it) draws bars whatever stderr is.
"""
from __future__ import annotations

import os
import sys
from typing import TextIO

#: Set to 1: draw progress bars even where stderr is not a terminal.
PROGRESS_ENV = "UAV_HARVEST_PROGRESS"


def bars_shown(wanted: bool = True, stream: TextIO | None = None) -> bool:
    """Whether a bar the caller ``wanted`` is drawn on ``stream`` (default: stderr, where tqdm writes)."""
    if not wanted:
        return False
    if os.environ.get(PROGRESS_ENV) == "1":
        return True
    stream = sys.stderr if stream is None else stream
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False
