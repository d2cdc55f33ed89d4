"""Maps: bundled benchmark maps, text/YAML/PNG loading, validation messages, statistics."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uav_harvest.errors import UserInputError
from uav_harvest.sim.map_layout import parse_map_text
from uav_harvest.sim.maps import (
    GridMap,
    ScenarioRanges,
    bundled_map_names,
    check_capacity,
    default_global_pool,
    load_map,
    save_map_png,
    save_map_text,
)
from uav_harvest.sim.statistics import map_statistics

REFERENCE_MAPS = Path(__file__).resolve().parents[3] / "shared" / "reference" / "maps"

# The reference implementation's benchmark maps (paper §VI-C/D): free/tall/small/nfz/landing, device-eligible,
# flyable, NLoS share.
BENCHMARK_FACTS = {
    "manhattan32": dict(
        size=[32, 32],
        counts=dict(free=682, tall=149, small=105, nfz=70, landing=18),
        device_cells=752,
        flyable_cells=805,
        nlos_share=0.761,
        snr=-25.0,
        pool=3,
        ranges=ScenarioRanges(uavs=(1, 3), devices=(3, 10), data=(5.0, 20.0), flight_time=(50, 150)),
    ),
    "urban50": dict(
        size=[50, 50],
        counts=dict(free=1764, tall=433, small=203, nfz=60, landing=40),
        device_cells=1824,
        flyable_cells=2007,
        nlos_share=0.802,
        snr=-30.0,
        pool=5,
        ranges=ScenarioRanges(uavs=(1, 3), devices=(5, 10), data=(5.0, 20.0), flight_time=(100, 200)),
    ),
}

SMALL_MAP = """# a comment
.L..b
.TNN.
....T
"""


def write(tmp_path: Path, name: str, content: str | bytes) -> Path:
    path = tmp_path / name
    if isinstance(content, str):
        path.write_text(content, encoding="utf-8")
    else:
        path.write_bytes(content)
    return path


def error_of(load, *args) -> str:
    with pytest.raises(UserInputError) as caught:
        load(*args)
    message = str(caught.value)
    assert "\n" not in message
    return message


# Bundled maps -------------------------------------------------------------------------------------


def test_bundled_names():
    assert {"manhattan32", "urban50"} <= set(bundled_map_names())


@pytest.mark.parametrize("name", sorted(BENCHMARK_FACTS))
def test_benchmark_statistics_match_facts(name):
    facts = BENCHMARK_FACTS[name]
    grid_map = load_map(name)
    stats = map_statistics(grid_map)
    assert stats["name"] == name
    assert stats["size"] == facts["size"]
    assert stats["counts"] == facts["counts"]
    assert stats["device_cells"] == facts["device_cells"]
    assert stats["flyable_cells"] == facts["flyable_cells"]
    assert abs(stats["nlos_share"] - facts["nlos_share"]) < 0.005
    assert stats["content_hash"] == grid_map.content_hash


@pytest.mark.parametrize("name", sorted(BENCHMARK_FACTS))
def test_benchmark_metadata(name):
    facts = BENCHMARK_FACTS[name]
    grid_map = load_map(name)
    assert grid_map.cell_size == 10.0
    assert grid_map.cell_edge_snr_db == facts["snr"]
    assert grid_map.scenario_ranges == facts["ranges"]
    assert grid_map.global_pool == facts["pool"]
    assert grid_map.local_size == 17
    assert grid_map.source is not None and grid_map.source.suffix == ".yaml"


@pytest.mark.skipif(not REFERENCE_MAPS.is_dir(), reason="reference maps not beside the repository")
@pytest.mark.parametrize("name", sorted(BENCHMARK_FACTS))
def test_benchmark_maps_equal_reference_cell_for_cell(name):
    reference = parse_map_text((REFERENCE_MAPS / f"{name}.txt").read_bytes())
    ours = load_map(name)
    for layer, expected in zip((ours.nfz, ours.tall, ours.small, ours.landing), reference):
        np.testing.assert_array_equal(layer, expected)


def test_text_orientation_north_row_first():
    grid_map = parse_map_text(SMALL_MAP)
    nfz, tall, small, landing = grid_map
    assert landing.shape == (5, 3)  # (width, height)
    # Text row 0 is the north edge: 'L' at text row 0, column 1 -> cell (1, 2).
    assert landing[1, 2] and landing.sum() == 1
    assert small[4, 2] and tall[1, 1] and tall[4, 0]
    assert nfz[2, 1] and nfz[3, 1] and nfz.sum() == 2


def test_txt_defaults(tmp_path):
    grid_map = load_map(write(tmp_path, "town.txt", SMALL_MAP))
    assert grid_map.name == "town"
    assert grid_map.cell_size == 10.0 and grid_map.cell_edge_snr_db == -25.0
    assert grid_map.scenario_ranges.uavs == (1, 1)  # one landing cell
    assert grid_map.scenario_ranges.data == (5.0, 20.0)
    assert grid_map.local_size == 9  # 2 * 5 - 1: smaller than 17
    bundled = load_map("manhattan32")
    direct = load_map(bundled.source.parent / "manhattan32.txt")
    assert direct.scenario_ranges == bundled.scenario_ranges  # the defaults are manhattan32's ranges
    assert direct.global_pool == 3


def test_default_global_pool_keeps_global_map_near_21():
    assert default_global_pool(32, 32) == 3
    assert default_global_pool(50, 50) == 5
    for side in range(1, 129):
        centered = 2 * side - 1
        chosen = abs(centered // default_global_pool(side, side) - 21)
        assert all(chosen <= abs(centered // pool - 21) for pool in range(1, centered + 1))


def test_gridmap_built_in_memory_gets_defaults_and_read_only_layers():
    layers = parse_map_text(SMALL_MAP)
    grid_map = GridMap("mem", 10.0, -25.0, *layers)
    assert grid_map.source is None and grid_map.global_pool >= 1
    assert grid_map.device_cells.sum() == 15 - 3 - 1  # not building, not landing
    with pytest.raises(ValueError):
        grid_map.nfz[0, 0] = True


# Round trips -------------------------------------------------------------------------------------

CELL_CHARS = st.sampled_from(".....LNTb")


@st.composite
def text_maps(draw):
    width = draw(st.integers(1, 9))
    height = draw(st.integers(1, 9))
    rows = [draw(st.text(CELL_CHARS, min_size=width, max_size=width)) for _ in range(height)]
    cells = list("".join(rows))
    cells[draw(st.integers(0, width * height - 1))] = "L"
    if "." not in cells and "N" not in cells:
        cells[(cells.index("L") + 1) % len(cells)] = "."
    if "L" not in cells:
        cells[0] = "L"
    return "\n".join("".join(cells[r * width : (r + 1) * width]) for r in range(height)) + "\n"


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=text_maps())
def test_text_and_png_round_trip(tmp_path, text):
    try:
        original = load_map(write(tmp_path, "random.txt", text))
    except UserInputError:  # the edits above may leave no device cell on a 1-cell map
        return
    save_map_text(original, tmp_path / "copy.txt")
    save_map_png(original, tmp_path / "copy.png")
    for copy in (load_map(tmp_path / "copy.txt"), load_map(tmp_path / "copy.png")):
        for name in ("nfz", "tall", "small", "landing"):
            np.testing.assert_array_equal(getattr(copy, name), getattr(original, name))
        assert copy.content_hash == original.content_hash


def test_bundled_text_round_trip(tmp_path):
    original = load_map("urban50")
    save_map_text(original, tmp_path / "u.txt")
    assert (tmp_path / "u.txt").read_text().splitlines()[-50:] == original.text_rows()
    copy = load_map(tmp_path / "u.txt")  # gets the .txt defaults (-25 dB), so compare layers, not hashes
    for name in ("nfz", "tall", "small", "landing"):
        np.testing.assert_array_equal(getattr(copy, name), getattr(original, name))


def test_png_colour_code(tmp_path):
    from PIL import Image

    colours = {  # (row, column) -> RGB; row 0 is the top (north)
        (0, 0): (255, 0, 0),
        (0, 1): (255, 255, 0),
        (0, 2): (0, 255, 0),
        (1, 0): (0, 0, 255),
        (1, 1): (255, 255, 255),
        (1, 2): (0, 0, 0),
    }
    pixels = np.zeros((2, 3, 3), dtype=np.uint8)
    for (row, column), rgb in colours.items():
        pixels[row, column] = rgb
    path = tmp_path / "drawn.png"
    Image.fromarray(pixels, mode="RGB").save(path)
    grid_map = load_map(path)
    assert (grid_map.width, grid_map.height) == (3, 2)
    assert grid_map.nfz[0, 1] and grid_map.nfz.sum() == 1
    assert grid_map.tall[1, 1] and grid_map.tall.sum() == 1
    assert grid_map.small[2, 1] and grid_map.small.sum() == 1
    assert grid_map.landing[0, 0] and grid_map.landing.sum() == 1
    assert grid_map.free[1, 0] and grid_map.free[2, 0] and grid_map.free.sum() == 2

    pixels[1, 2] = (0, 255, 255)  # cyan has no meaning
    Image.fromarray(pixels, mode="RGB").save(path)
    message = error_of(load_map, path)
    assert "drawn.png" in message and "row 2, column 3" in message


# Validation --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "content, fragments",
    [
        (".L..\n.X..\n", ["row 2, column 2", "unknown character 'X'", "legend"]),
        ("# c\n.L..\n...\n", ["row 3", "ragged", "row 2 has 4"]),
        ("....\n.TT.\n", ["no landing cell"]),
        ("", ["no grid rows"]),
        ("# only\n# comments\n", ["no grid rows"]),
        (".L..\n\n....\n", ["row 2, column 1", "empty line"]),
        (b".L..\n..\x00.\n", ["row 2, column 3", "NUL"]),
        (b".L..\n.\xff\xfe.\n", ["row 2, column 2", "UTF-8"]),
        ("LT\nTT\n", ["no cell where a device"]),
    ],
)
def test_text_errors_name_file_row_column(tmp_path, content, fragments):
    message = error_of(load_map, write(tmp_path, "bad.txt", content))
    assert "bad.txt" in message
    for fragment in fragments:
        assert fragment in message


def test_missing_file_and_unknown_name(tmp_path):
    assert "not found" in error_of(load_map, tmp_path / "absent.txt")
    assert "not found" in error_of(load_map, tmp_path / "absent.yaml")
    message = error_of(load_map, "gotham")
    assert "gotham" in message and "manhattan32" in message and "urban50" in message
    assert "unsupported map file type" in error_of(load_map, write(tmp_path, "m.csv", ".L\n"))


def test_oversized_map(tmp_path):
    message = error_of(load_map, write(tmp_path, "huge.txt", "L" + "." * 200 + "\n"))
    assert "larger than the supported" in message


def png_claiming(path, width: int, height: int):
    """A PNG of a few dozen bytes whose header claims ``width`` x ``height`` pixels (a decompression bomb's shape)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\x00" + b"\xff" * 3 * 16)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", idat) + chunk(b"IEND", b""))
    return path


@pytest.mark.parametrize("side", [14000, 12000, 129])
def test_a_png_claiming_a_huge_size_is_refused_from_its_header(tmp_path, side):
    import warnings

    path = png_claiming(tmp_path / "bomb.png", side, side)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # PIL's DecompressionBombWarning would be an error here
        message = error_of(load_map, path)
    assert f"bomb.png: {side} x {side} cells is larger than the supported" in message and "\n" not in message


VALID_YAML = """\
name: town
cell_size: 10.0
cell_edge_snr_db: -20
layout: town.txt
scenario:
  uavs: [1, 1]
  devices: [2, 4]
  data: [1.5, 2.5]
  flight_time: [10, 20]
observation:
  global_pool: 1
  local_size: 5
"""


def test_yaml_map(tmp_path):
    write(tmp_path, "town.txt", SMALL_MAP)
    grid_map = load_map(write(tmp_path, "town.yaml", VALID_YAML))
    assert grid_map.name == "town" and grid_map.cell_edge_snr_db == -20.0
    assert grid_map.scenario_ranges == ScenarioRanges((1, 1), (2, 4), (1.5, 2.5), (10, 20))
    assert (grid_map.global_pool, grid_map.local_size) == (1, 5)


@pytest.mark.parametrize(
    "old, new, fragments",
    [
        ("cell_size: 10.0", "cell_sise: 10.0", ["line 2", "key 'cell_sise'", "unknown key"]),
        ("cell_size: 10.0", "cell_size: -3", ["key 'cell_size'", "positive"]),
        ("cell_edge_snr_db: -20", "cell_edge_snr_db: loud", ["key 'cell_edge_snr_db'"]),
        ("  uavs: [1, 1]", "  uavs: [2, 1]", ["line 6", "key 'scenario.uavs'", "[2, 1]"]),
        ("  uavs: [1, 1]", "  uavs: [1, 2]", ["key 'scenario.uavs'", "1 landing cells"]),
        ("  devices: [2, 4]", "  devices: [2, 40]", ["key 'scenario.devices'", "11 device-eligible"]),
        ("  data: [1.5, 2.5]", "  data: [0, 2.5]", ["key 'scenario.data'"]),
        ("  flight_time: [10, 20]", "  flight_time: [10.5, 20]", ["key 'scenario.flight_time'", "integers"]),
        ("  flight_time: [10, 20]", "  flight_times: [10, 20]", ["key 'scenario.flight_times'", "unknown key"]),
        ("  global_pool: 1", "  global_pool: 0", ["key 'observation.global_pool'"]),
        ("  local_size: 5", "  local_size: 4", ["key 'observation.local_size'", "odd"]),
        ("layout: town.txt", "layout: town.csv", ["key 'layout'"]),
        ("layout: town.txt", "layout: gone.txt", ["key 'layout'", "not found"]),
        ("layout: town.txt", "", ["missing key 'layout'"]),
        ("name: town", "name: [town", ["invalid YAML", "row"]),
    ],
)
def test_yaml_errors_name_key(tmp_path, old, new, fragments):
    write(tmp_path, "town.txt", SMALL_MAP)
    path = write(tmp_path, "town.yaml", VALID_YAML.replace(old, new))
    message = error_of(load_map, path)
    assert "town.yaml" in message
    for fragment in fragments:
        assert fragment in message


def test_yaml_layout_error_names_layout_file(tmp_path):
    write(tmp_path, "town.txt", ".L.\n.?.\n")
    message = error_of(load_map, write(tmp_path, "town.yaml", "layout: town.txt\n"))
    assert "town.txt: row 2, column 2" in message


def test_yaml_not_a_mapping(tmp_path):
    assert "expected a mapping" in error_of(load_map, write(tmp_path, "list.yaml", "- a\n- b\n"))


def test_check_capacity():
    grid_map = load_map("manhattan32")
    check_capacity(grid_map, 18, 752)
    assert "18 landing cells" in error_of(check_capacity, grid_map, 19, 3)
    assert "752 device-eligible cells" in error_of(check_capacity, grid_map, 3, 753)


def test_save_to_unwritable_path(tmp_path):
    grid_map = load_map("manhattan32")
    assert "cannot write" in error_of(save_map_text, grid_map, tmp_path / "missing" / "m.txt")


@pytest.mark.parametrize("file_name, text", [
    ("..txt", None),
    ("evil.yaml", 'name: "../../evil"\nlayout: evil.txt\n'),
    ("hidden.yaml", "name: .hidden\nlayout: evil.txt\n"),
    ("slash.yaml", "name: a\\\\b\nlayout: evil.txt\n"),
])
def test_a_map_name_that_would_leave_its_folder_is_refused(tmp_path, file_name, text):
    (tmp_path / "evil.txt").write_text("L.\n..\n")
    path = tmp_path / file_name
    path.write_text(text if text is not None else "L.\n..\n")
    message = error_of(load_map, path)
    assert file_name in message and "a map name is used in file names" in message and "\n" not in message


def test_a_map_name_with_dots_inside_is_kept_whole(tmp_path):
    (tmp_path / "city.v2.txt").write_text("L.\n..\n")
    assert load_map(tmp_path / "city.v2.txt").name == "city.v2"
