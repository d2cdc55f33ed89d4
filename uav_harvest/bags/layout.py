"""Find a bag's files: a rosbag2 directory (metadata.yaml + MCAP or sqlite3) or a bare ``.mcap``; refuse broken ones.

Every command that takes a bag goes through :func:`locate_bag`, so a missing path, a directory
without a bag, a file that is not MCAP, or a truncated file (a recorder that died) each get one
clear message. Truncated files are refused unless the caller can handle them (``bag info``,
``bag repair``), with the command that recovers them.

Our recorder writes MCAP; a bag directory that ``ros2 bag`` or ``rosbags-convert`` wrote may hold
sqlite3 (``.db3``) files or file-compressed MCAP (``.mcap.zstd``) instead. Those are read through
rosbags only (:attr:`BagLayout.plain_mcap` is false); the MCAP tools here (scan, repair) need plain MCAP.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from uav_harvest.errors import UserInputError

MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
#: rosbag2 storage plugins whose bags are read (through rosbags).
STORAGES = ("mcap", "sqlite3")
_FOOTER_BYTES = 1 + 8 + 8 + 8 + 4  # opcode, length, summary start, summary offset start, crc


@dataclass
class BagLayout:
    path: Path  # as given
    directory: Path | None  # the rosbag2 bag directory (None for a bare .mcap)
    files: list[Path]
    information: dict[str, Any] | None = None  # metadata.yaml's rosbag2_bagfile_information
    incomplete: list[Path] = field(default_factory=list)  # files without a valid footer
    storage: str = "mcap"  # metadata.yaml's storage_identifier: "mcap" or "sqlite3"
    compression_mode: str = ""  # metadata.yaml's compression_mode, lower case ("", "file", "message")

    @property
    def kind(self) -> str:
        return "rosbag2" if self.directory is not None else "mcap"

    @property
    def plain_mcap(self) -> bool:
        """Whether the files are MCAP files as they are (not sqlite3, not compressed file by file or per message)."""
        return self.storage == "mcap" and self.compression_mode in ("", "none", "storage")


def file_state(path: Path) -> str:
    """``complete``, ``truncated`` (MCAP start, no valid end), ``empty`` or ``not_mcap``."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as stream:
            head = stream.read(len(MAGIC))
            if size == 0:
                return "empty"
            if head != MAGIC:
                return "not_mcap"
            if size < len(MAGIC) * 2 + _FOOTER_BYTES:
                return "truncated"
            stream.seek(size - len(MAGIC) - _FOOTER_BYTES)
            tail = stream.read()
    except OSError as error:
        raise UserInputError(f"{path}: cannot read ({error.strerror or error})") from None
    opcode, length = tail[0], struct.unpack_from("<Q", tail, 1)[0]
    if tail[-len(MAGIC):] != MAGIC or opcode != 0x02 or length != 20:
        return "truncated"
    return "complete"


def _read_information(directory: Path) -> dict[str, Any]:
    path = directory / "metadata.yaml"
    try:
        document = yaml.safe_load(path.read_text())
        information = document["rosbag2_bagfile_information"]
        if not isinstance(information, dict):
            raise TypeError("rosbag2_bagfile_information is not a mapping")
        return information
    except OSError as error:
        raise UserInputError(f"{path}: cannot read ({error.strerror or error})") from None
    except UnicodeDecodeError as error:
        raise UserInputError(f"{path}: not a rosbag2 metadata file (not UTF-8 text: byte {error.start}; "
                             f"`uav-harvest bag repair {directory}` rebuilds it from the MCAP file)") from None
    except yaml.YAMLError as error:
        # PyYAML's own text runs over several lines (context, marks, the line quoted): one line, with the place.
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = " ".join(str(getattr(error, "problem", None) or type(error).__name__).split())
        raise UserInputError(f"{path}: not a rosbag2 metadata file (invalid YAML{where}: {problem}; "
                             f"`uav-harvest bag repair {directory}` rebuilds it from the MCAP file)") from None
    except (KeyError, TypeError) as error:
        raise UserInputError(f"{path}: not a rosbag2 metadata file ({type(error).__name__}: {error}; "
                             f"`uav-harvest bag repair {directory}` rebuilds it from the MCAP file)") from None


def _check_other_storage(layout: BagLayout) -> None:
    """The files of a sqlite3 or compressed bag: present and not empty (sqlite3: the SQLite header)."""
    for file in layout.files:
        try:
            with open(file, "rb") as stream:
                head = stream.read(len(SQLITE_MAGIC))
        except OSError as error:
            raise UserInputError(f"{file}: cannot read ({error.strerror or error})") from None
        if not head:
            raise UserInputError(f"{file}: empty file, not a bag")
        if layout.storage == "sqlite3" and layout.compression_mode != "file" and head != SQLITE_MAGIC:
            raise UserInputError(f"{file}: not an SQLite database (metadata.yaml says storage sqlite3)")


def locate_bag(path: str | Path, allow_incomplete: bool = False) -> BagLayout:
    """The bag at ``path``: a rosbag2 directory, its metadata.yaml, or a bare .mcap file."""
    path = Path(path)
    if path.is_file() and path.name == "metadata.yaml":
        path = path.parent
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            information = _read_information(path)
            storage = information.get("storage_identifier")
            if storage not in STORAGES:
                raise UserInputError(f"{path}: storage '{storage}' is not supported (a rosbag2 bag of "
                                     f"{' or '.join(STORAGES)} files is)")
            names = information.get("relative_file_paths") or []
            files = [path / Path(str(name)).name for name in names]
            missing = [str(f) for f in files if not f.is_file()]
            if missing or not files:
                raise UserInputError(f"{path}: metadata.yaml names storage files that are missing: "
                                     f"{', '.join(missing) or '(none listed)'}")
            mode = str(information.get("compression_mode") or "").lower()
            layout = BagLayout(path, path, files, information, storage=storage, compression_mode=mode)
        else:
            files = sorted(path.glob("*.mcap"))
            if not files:
                raise UserInputError(f"{path}: not a bag (no metadata.yaml and no .mcap file in this directory)")
            if len(files) > 1:
                raise UserInputError(f"{path}: holds {len(files)} .mcap files and no metadata.yaml; give one of them")
            layout = BagLayout(path, None, files)
    elif path.is_file():
        if path.suffix == ".db3":
            raise UserInputError(f"{path}: a sqlite3 bag file; give its bag directory (with metadata.yaml)")
        layout = BagLayout(path, None, [path])
    else:
        raise UserInputError(f"{path}: no such bag (give a rosbag2 bag directory or a .mcap file)")
    if not layout.plain_mcap:
        _check_other_storage(layout)
        return layout
    for file in layout.files:
        state = file_state(file)
        if state == "empty":
            raise UserInputError(f"{file}: empty file, not a bag")
        if state == "not_mcap":
            raise UserInputError(f"{file}: not an MCAP file (no MCAP magic at the start)")
        if state == "truncated":
            layout.incomplete.append(file)
    if layout.incomplete and not allow_incomplete:
        raise UserInputError(
            f"{path}: the bag is truncated (its recorder stopped without closing it, e.g. killed); "
            f"`uav-harvest bag repair {path}` recovers every complete chunk")
    return layout
