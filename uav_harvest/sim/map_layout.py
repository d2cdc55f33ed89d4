"""Map layouts: the cells of a map from a ``.txt`` file (one character per cell) or a ``.png`` (one pixel per
cell, the reference implementation's colour code), as boolean layers (nfz, tall, small, landing) [x, y].

The formats are described in :mod:`uav_harvest.sim.maps`, which builds a :class:`~uav_harvest.sim.maps.GridMap`
from the layers (and from a ``.yaml`` file's metadata around them). Every problem with a file is one
:class:`~uav_harvest.errors.UserInputError` line naming the file and, where there is one, its row and column.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from uav_harvest.errors import UserInputError

LEGEND = {".": "free", "L": "landing", "N": "nfz", "T": "tall", "b": "small"}
LEGEND_DESCRIPTION = "'.' free, 'L' start/landing zone, 'N' no-fly zone, 'T' tall building, 'b' small building"

#: Largest supported side in cells: the LoS table grows with the fourth power of the side.
MAX_MAP_SIDE = 128


def require_file(path: Path) -> None:
    """UserInputError unless ``path`` is an existing regular file."""
    if not path.exists():
        raise UserInputError(f"map file not found: {path}")
    if not path.is_file():
        raise UserInputError(f"{path}: not a regular file")


def read_bytes(path: Path) -> bytes:
    """The bytes of a map file, or one UserInputError line saying why not."""
    require_file(path)
    try:
        return path.read_bytes()
    except OSError as error:
        raise UserInputError(f"{path}: cannot read: {error.strerror or error}") from None


def read_layout(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(nfz, tall, small, landing) [x, y] of a ``.txt`` or ``.png`` layout file."""
    if path.suffix.lower() == ".png":
        return parse_map_png(path)
    return parse_map_text(read_bytes(path), str(path))


def text_position(data: bytes, offset: int) -> tuple[int, int]:
    """1-based (row, column) of a byte offset; the column counts characters of the valid prefix."""
    row = data.count(b"\n", 0, offset) + 1
    line_start = data.rfind(b"\n", 0, offset) + 1
    column = len(data[line_start:offset].decode("utf-8", errors="replace")) + 1
    return row, column


def parse_map_text(data: bytes | str, label: str = "<map>") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(nfz, tall, small, landing) [x, y] from the text format; ``label`` names the file in errors."""
    if isinstance(data, bytes):
        nul = data.find(b"\x00")
        if nul >= 0:
            row, column = text_position(data, nul)
            raise UserInputError(
                f"{label}: row {row}, column {column}: NUL byte, this is not a text map (binary file?)")
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as error:
            row, column = text_position(data, error.start)
            raise UserInputError(f"{label}: row {row}, column {column}: not UTF-8 text (binary file?)") from None
    else:
        text = data
    if text.startswith("\ufeff"):  # a byte-order mark left by some editors
        text = text[1:]
    # (1-based line number, row text); trailing blanks are editor noise, not cells
    candidates = [
        (number, line.rstrip()) for number, line in enumerate(text.split("\n"), start=1) if not line.startswith("#")
    ]
    filled = [index for index, (_, line) in enumerate(candidates) if line]
    grid_rows = candidates[filled[0] : filled[-1] + 1] if filled else []
    for number, line in grid_rows:
        if not line:
            raise UserInputError(f"{label}: row {number}, column 1: empty line inside the grid")
    if not grid_rows:
        raise UserInputError(f"{label}: no grid rows (the file is empty or holds only comments)")
    first_number, first_row = grid_rows[0]
    width = len(first_row)
    height = len(grid_rows)
    _check_side(label, width, height)
    for number, line in grid_rows:
        for column, char in enumerate(line, start=1):
            if char not in LEGEND:
                raise UserInputError(
                    f"{label}: row {number}, column {column}: unknown character {char!r}; "
                    f"the legend is {LEGEND_DESCRIPTION}"
                )
        if len(line) != width:
            raise UserInputError(
                f"{label}: row {number}, column {min(len(line), width) + 1}: ragged rows, this row has "
                f"{len(line)} cells but row {first_number} has {width}"
            )
    chars = np.array([list(line) for _, line in grid_rows], dtype="<U1")  # [text row, column]
    cells = chars[::-1, :].T  # [x, y]: text row r is y = height - 1 - r
    return cells == "N", cells == "T", cells == "b", cells == "L"


def _check_side(label: str, width: int, height: int) -> None:
    if max(width, height) > MAX_MAP_SIDE:
        raise UserInputError(
            f"{label}: {width} x {height} cells is larger than the supported {MAX_MAP_SIDE} x {MAX_MAP_SIDE} "
            "(the LoS table grows with the fourth power of the side)"
        )


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_header_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR chunk, read before anything is decoded; None if it is not a PNG."""
    try:
        with open(path, "rb") as stream:
            head = stream.read(24)
    except OSError as error:
        raise UserInputError(f"{path}: cannot read ({error.strerror or error})") from None
    if len(head) < 24 or not head.startswith(_PNG_SIGNATURE) or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def parse_map_png(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(nfz, tall, small, landing) [x, y] from a PNG in the reference colour code (module docstring).

    The size is checked from the PNG header before the image is decoded, so a small file that claims a
    huge image (a decompression bomb) is refused in one line without PIL's warning or error."""
    from PIL import Image, UnidentifiedImageError  # deferred: PIL

    require_file(path)
    declared = _png_header_size(path)
    if declared is not None:
        _check_side(str(path), *declared)
    try:
        with warnings.catch_warnings():
            # Another image format PIL reads, of a huge size: its warning becomes the refusal below.
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(path) as image:
                _check_side(str(path), *image.size)
                image.load()
                rgba = np.asarray(image.convert("RGBA"))
    except (Image.DecompressionBombWarning, Image.DecompressionBombError) as error:
        raise UserInputError(f"{path}: the image is too large to be a map ({error.args[0].split('.')[0]}; at most "
                             f"{MAX_MAP_SIDE} x {MAX_MAP_SIDE} cells)") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as error:
        reason = (str(error).splitlines() or [type(error).__name__])[0]
        raise UserInputError(f"{path}: not a readable PNG image ({reason})") from None
    height, width = rgba.shape[:2]
    _check_side(str(path), width, height)
    opaque = rgba[:, :, 3] >= 128
    red, green, blue = ((rgba[:, :, channel] >= 128) & opaque for channel in range(3))
    white = red & green & blue
    red, green, blue = red & ~white, green & ~white, blue & ~white
    meaningless = blue & (red | green)
    if meaningless.any():
        row, column = (int(v) + 1 for v in np.argwhere(meaningless)[0])
        rgb = tuple(int(v) for v in rgba[row - 1, column - 1, :3])
        raise UserInputError(
            f"{path}: row {row}, column {column}: colour {rgb} has no meaning; use black/white free, red NFZ, "
            "yellow tall building, green small building, blue landing"
        )
    to_cells = lambda image_layer: image_layer[::-1, :].T  # noqa: E731  [row, col] -> [x, y], top row north
    nfz = red & ~green
    tall = red & green
    small = green & ~red
    return to_cells(nfz), to_cells(tall), to_cells(small), to_cells(blue)
