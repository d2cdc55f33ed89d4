"""Where bags go: refuse an unwritable or (nearly) full destination up front, pick a fresh bag name."""
from __future__ import annotations

import re
import shutil
from pathlib import Path

from uav_harvest.errors import UserInputError


def free_megabytes(directory: Path) -> float:
    return shutil.disk_usage(directory).free / 1e6


def check_destination(directory: str | Path, min_free_mb: float, what: str = "bag directory") -> Path:
    """Create ``directory`` if needed and check that a file can be written there and that at least
    ``min_free_mb`` MB are free; UserInputError (one line) otherwise. Returns the directory."""
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        probe = directory / ".uav_harvest-write-test"
        probe.write_bytes(b"probe")
        probe.unlink()
    except OSError as error:
        raise UserInputError(f"{what} {directory}: cannot write there ({error.strerror or error})") from None
    free = free_megabytes(directory)
    if free < min_free_mb:
        raise UserInputError(f"{what} {directory}: only {free:.0f} MB free, need at least {min_free_mb:g} MB "
                             "(parameter min_free_mb)")
    return directory


def safe_bag_name(mission_id: str) -> str:
    """A portable directory / file name for a mission id (map names are free text): never ``.``, ``..`` or a
    hidden name (leading dots are dropped)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", mission_id).lstrip(".") or "mission"


def fresh_bag_path(directory: Path, name: str) -> Path:
    """``directory/name``, or ``name-1``, ``name-2`` ... if taken (a bag is never overwritten)."""
    candidate = directory / name
    counter = 0
    while candidate.exists():
        counter += 1
        candidate = directory / f"{name}-{counter}"
    return candidate
