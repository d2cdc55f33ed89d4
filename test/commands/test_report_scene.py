"""`uav-harvest report scene BAG --out PNG`: the Foxglove-style 3-D picture of a recorded mission, from its bag."""
from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest
from support.bags import sample_bag
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels: the bag's descriptions need them)

from uav_harvest.report.scene_render import BACKGROUND, LAYER_RGBA, UAV_COLOURS

PIL = pytest.importorskip("PIL.Image")
CLI = [sys.executable, "-m", "uav_harvest.cli"]


def _share_near(pixels: np.ndarray, rgb: tuple[float, float, float], tolerance: int = 24) -> float:
    target = np.round(np.asarray(rgb[:3]) * 255)
    return float((np.abs(pixels - target).max(axis=-1) <= tolerance).mean())


def _hex(colour: str) -> tuple[float, float, float]:
    return tuple(int(colour[i:i + 2], 16) / 255 for i in (1, 3, 5))


def test_the_sample_bag_renders_its_scene(tmp_path):
    out = tmp_path / "scene" / "mission-3d.png"
    result = subprocess.run([*CLI, "report", "scene", str(sample_bag()), "--out", str(out)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    uavs = int(re.search(r"\d+ steps, (\d+) UAVs, \d+ devices", result.stderr).group(1))
    assert 1 <= uavs < len(UAV_COLOURS)
    assert out.stat().st_size < 300_000  # small enough to commit (docs/images/)
    with PIL.open(out) as image:
        assert image.mode == "P" and image.size[0] > 800  # a 256-colour palette PNG
        pixels = np.asarray(image.convert("RGB")).astype(int)
    # A dark panel, with the map drawn on it: buildings, the landing zones and both UAVs' trajectories.
    assert _share_near(pixels, _hex(BACKGROUND), 6) > 0.3
    assert _share_near(pixels, LAYER_RGBA["landing"], 30) > 0.002
    assert _share_near(pixels, LAYER_RGBA["small"], 40) > 0.002
    for colour in UAV_COLOURS[:uavs]:
        assert _share_near(pixels, _hex(colour), 30) > 0.0005, colour
    assert _share_near(pixels, _hex(UAV_COLOURS[uavs]), 10) < 0.0005  # no further UAV flew


@pytest.mark.parametrize("args, says", [
    (["--out", "x.jpg"], "is a PNG file"),
    (["--mission", "nope", "--out", "x.png"], "no mission 'nope'"),
])
def test_bad_input_is_one_line_and_exit_code_2(tmp_path, args, says):
    result = subprocess.run([*CLI, "report", "scene", str(sample_bag()), *args], capture_output=True, text=True,
                            timeout=120, cwd=tmp_path)
    assert result.returncode == 2 and says in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not list(tmp_path.iterdir())
