"""The report's Markdown: numbers as percentages and intervals, tables, durations, and the figures
a section writes and links (relative to the Markdown file)."""
from __future__ import annotations

import os
import re
from pathlib import Path


def pct(value: float) -> str:
    """``0.8812`` -> ``"88.1 %"``."""
    return f"{100 * value:.1f} %"


def ci(interval: tuple[float, float]) -> str:
    """A 95 % interval of fractions as ``"[87.0, 89.2]"`` (percent)."""
    low, high = interval
    return f"[{100 * low:.1f}, {100 * high:.1f}]"


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table and the blank line after it."""
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines + [""]


def safe_name(name: str) -> str:
    """A map name as a part of a figure's file name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def duration(seconds: float) -> str:
    """``5430`` -> ``"1 h 30.5 min"``; under an hour in minutes, under a minute in seconds."""
    hours, rest = divmod(float(seconds), 3600.0)
    if hours:
        return f"{int(hours)} h {rest / 60.0:04.1f} min"
    return f"{rest / 60.0:.1f} min" if rest >= 60 else f"{rest:.1f} s"


class Figures:
    """Where figures go and how the Markdown file links them."""

    def __init__(self, folder: Path, markdown: Path) -> None:
        self.folder, self.markdown = folder, markdown
        self.written: list[Path] = []

    def path(self, name: str) -> Path:
        self.folder.mkdir(parents=True, exist_ok=True)
        return self.folder / name

    def link(self, path: Path, alt: str) -> str:
        self.written.append(path)
        relative = os.path.relpath(path.resolve(), self.markdown.resolve().parent)
        return f"![{alt}]({Path(relative).as_posix()})"
