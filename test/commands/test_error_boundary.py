"""Every ``uav-harvest`` command behind one error boundary: a user's mistake is one line on stderr and exit 2."""
from __future__ import annotations

import subprocess
import sys

import pytest

from uav_harvest.cli import main


@pytest.mark.parametrize("argv", [
    ["train", "--map", "manhattan32", "--out", "/proc/uav-harvest-test/run", "--steps", "10"],
    ["train", "--map", "manhattan32", "--recipe", "shipped", "--out", "/proc/uav-harvest-test/run"],
    ["map", "render", "manhattan32", "/proc/uav-harvest-test/map.png"],
])
def test_a_path_the_system_refuses_is_one_line_and_exit_2(argv):
    result = subprocess.run([sys.executable, "-m", "uav_harvest.cli", *argv], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 2, result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("uav-harvest: error:")]
    assert len(errors) == 1 and "/proc/uav-harvest-test" in errors[0]
    assert "Traceback" not in result.stderr


def test_an_os_error_without_a_path_is_a_bug_and_keeps_its_traceback(monkeypatch):
    import uav_harvest.commands.map as map_command

    def broken(args):
        raise OSError("something internal")

    monkeypatch.setattr(map_command, "run_info", broken)
    with pytest.raises(OSError, match="something internal"):
        main(["map", "info", "manhattan32"])
