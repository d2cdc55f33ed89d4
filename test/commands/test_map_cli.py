"""``uav-harvest map info|render`` and the composable ``draw_map``."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support.cli import assert_one_line_error, run_cli

from uav_harvest.sim.maps import load_map

REPO_ROOT = Path(__file__).resolve().parents[2]


def test_info_table(capsys):
    code, out, _ = run_cli(capsys, "map", "info", "manhattan32")
    assert code == 0
    rows = dict(re.match(r"(.+?)\s{2,}(.*)$", line).groups() for line in out.strip().splitlines())
    assert rows["size"].startswith("32 x 32 cells of 10 m")
    assert rows["tall buildings"] == "149" and rows["landing zone"] == "18"
    assert rows["device-eligible"] == "752" and rows["flyable"] == "805"
    assert rows["NLoS share"].startswith("76.")
    assert rows["content hash"] == load_map("manhattan32").content_hash


def test_info_json_is_one_object(capsys):
    code, out, _ = run_cli(capsys, "map", "info", "urban50", "--json")
    assert code == 0
    stats = json.loads(out)
    assert stats["size"] == [50, 50]
    assert stats["counts"] == {"free": 1764, "tall": 433, "small": 203, "nfz": 60, "landing": 40}
    assert stats["device_cells"] == 1824 and stats["flyable_cells"] == 2007
    assert abs(stats["nlos_share"] - 0.802) < 0.005
    assert {"name", "content_hash"} <= set(stats)


def test_info_json_via_subprocess(isolated_cache):
    environment = dict(os.environ, PYTHONPATH=str(REPO_ROOT), UAV_HARVEST_CACHE=str(isolated_cache))
    result = subprocess.run([sys.executable, "-m", "uav_harvest.cli", "map", "info", "manhattan32", "--json"],
                            cwd=REPO_ROOT, env=environment, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    stats = json.loads(result.stdout)
    assert stats["counts"]["nfz"] == 70 and abs(stats["nlos_share"] - 0.761) < 0.005


@pytest.mark.parametrize("argv, fragments", [
    (["map", "info", "gotham"], ["unknown map 'gotham'", "manhattan32"]),
    (["map", "info", "missing.txt"], ["not found", "missing.txt"]),
    (["map", "render", "gotham", "out.png"], ["unknown map 'gotham'"]),
])
def test_bad_map_exit_2(capsys, tmp_path, monkeypatch, argv, fragments):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(capsys, *argv)
    assert_one_line_error(code, err, *fragments)
    assert out == ""


def test_bad_map_file_names_row_and_column(capsys, tmp_path):
    path = tmp_path / "city.txt"
    path.write_text("# header\n.L.\n.Q.\n")
    code, _, err = run_cli(capsys, "map", "info", str(path))
    assert_one_line_error(code, err, "city.txt: row 3, column 2", "'Q'")


def test_render_png(capsys, tmp_path):
    from PIL import Image

    for options in ([], ["--shadow"]):
        out = tmp_path / f"map{len(options)}.png"
        code, stdout, _ = run_cli(capsys, "map", "render", "manhattan32", str(out), *options, "--dpi", "40")
        assert code == 0 and str(out) in stdout
        with Image.open(out) as image:
            assert image.format == "PNG" and min(image.size) > 100


def test_render_unwritable_output(capsys, tmp_path):
    code, _, err = run_cli(capsys, "map", "render", "manhattan32", str(tmp_path / "no" / "such" / "dir.png"))
    assert_one_line_error(code, err, "cannot write")
    code, _, err = run_cli(capsys, "map", "render", "manhattan32", str(tmp_path))
    assert_one_line_error(code, err)
    code, _, err = run_cli(capsys, "map", "render", "manhattan32", str(tmp_path / "map.bmpx"))
    assert_one_line_error(code, err, "unsupported image type")


def test_draw_map_is_north_up_and_composable():
    from matplotlib.figure import Figure

    from uav_harvest.report.map_render import LAYER_COLORS, draw_map

    grid_map = load_map("manhattan32")
    figure = Figure()
    ax = figure.add_subplot()
    handles = draw_map(ax, grid_map, shadow=np.array([[10, 10], [20, 5]]), legend=False)
    image = ax.images[0]
    assert image.origin == "lower"
    pixels = np.asarray(image.get_array())
    # Text row 1, column 2 of manhattan32.txt is landing: cell (2, 30), drawn at data (2, 30).
    assert grid_map.landing[2, 30]
    np.testing.assert_allclose(pixels[30, 2], LAYER_COLORS["landing"])
    assert tuple(image.get_extent()) == (-0.5, 31.5, -0.5, 31.5)
    assert len(ax.images) == 2  # layers + shadow overlay
    assert [handle.get_label() for handle in handles][-1] == "Summation of building shadows"
    # A later plot (trajectories) draws in the same cell coordinates on top.
    ax.plot([2, 3, 4], [30, 30, 29])
    ax.legend(handles=handles + ax.get_lines())
    assert ax.get_legend() is not None
