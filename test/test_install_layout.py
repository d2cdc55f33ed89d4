"""The install has the layout `ros2 run` and colcon expect, and every node executable starts and stops."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ament_index_python", reason="ROS 2 Jazzy wheels not installed (run `make setup`)")
from ament_index_python.packages import get_package_prefix, get_package_share_directory  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
NODES = ("world_sim", "policy", "safety_controller", "learner", "recorder", "telemetry_bridge", "fake_vehicle")


def test_ament_index_finds_the_package_and_its_share():
    prefix = Path(get_package_prefix("uav_harvest"))
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "uav_harvest").exists()
    share = Path(get_package_share_directory("uav_harvest"))
    assert (share / "package.xml").is_file()
    assert Path(get_package_prefix("uav_harvest_msgs")).is_dir()


@pytest.mark.parametrize("node", NODES)
def test_node_executable_is_where_ros2_run_looks_and_prints_help(node):
    executable = Path(get_package_prefix("uav_harvest")) / "lib" / "uav_harvest" / node
    assert executable.exists() and os.access(executable, os.X_OK), executable
    result = subprocess.run([str(executable), "--help"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert f"ros2 run uav_harvest {node}" in result.stdout


@pytest.mark.parametrize("node", NODES)
def test_node_joins_the_graph_and_stops_cleanly_on_sigterm(node):
    executable = Path(get_package_prefix("uav_harvest")) / "lib" / "uav_harvest" / node
    process = subprocess.Popen([str(executable)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        started = False
        lines = []
        while time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line:
                break
            lines.append(line)
            if f"[{node}]" in line and "is up" in line:
                started = True
                break
        assert started, "".join(lines)
        process.send_signal(signal.SIGTERM)
        returncode = process.wait(timeout=15)
        assert returncode == 0, "".join(lines) + process.stdout.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def test_cli_entry_point_is_installed():
    result = subprocess.run([str(Path(sys.prefix) / "bin" / "uav-harvest"), "--help"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "uav-harvest" in result.stdout


def test_colcon_sees_both_packages():
    colcon = shutil.which("colcon", path=str(Path(sys.prefix) / "bin")) or shutil.which("colcon")
    if colcon is None:
        pytest.skip("colcon not installed")
    result = subprocess.run([colcon, "list", "--base-paths", ".", "uav_harvest_msgs"], cwd=REPO,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    packages = {line.split()[0]: line.split()[-1] for line in result.stdout.splitlines() if line.strip()}
    assert packages == {"uav_harvest": "(ros.ament_python)", "uav_harvest_msgs": "(ros.ament_cmake)"}


@pytest.mark.slow
def test_colcon_build_installs_the_ros2_run_layout(tmp_path):
    """The Jazzy route: `colcon build --base-paths . uav_harvest_msgs`, then the executables run from install/."""
    colcon = Path(sys.prefix) / "bin" / "colcon"
    if not colcon.exists():
        pytest.skip("colcon not installed")
    workspace = tmp_path / "ws"
    shutil.copytree(REPO, workspace, ignore=shutil.ignore_patterns(".venv", "build", "install", "log", ".git",
                                                                   "__pycache__", "*.mcap", "runs"))
    env = {**os.environ, "CMAKE_PREFIX_PATH": sys.prefix, "AMENT_PREFIX_PATH": sys.prefix,
           "PATH": f"{Path(sys.prefix) / 'bin'}{os.pathsep}{os.environ['PATH']}"}
    result = subprocess.run([str(colcon), "build", "--base-paths", ".", "uav_harvest_msgs", "--cmake-args",
                             "-DBUILD_TESTING=OFF", f"-DPython3_EXECUTABLE={sys.executable}"],
                            cwd=workspace, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    install = workspace / "install"
    for node in (*NODES, "uav-harvest"):
        assert (install / "uav_harvest" / "lib" / "uav_harvest" / node).is_file(), node
    share = install / "uav_harvest" / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "uav_harvest").exists()
    for name in ("package.xml", "launch/mission.launch.py", "config/manhattan32.yaml", "maps/manhattan32.txt"):
        assert (share / "uav_harvest" / name).is_file(), name
    assert (install / "uav_harvest_msgs" / "share" / "uav_harvest_msgs" / "msg" / "WorldState.msg").is_file()
    # `ros2 run uav_harvest world_sim` = <prefix>/lib/uav_harvest/world_sim with the workspace sourced.
    sourced = (f"set +u; source {install / 'setup.bash'}; "
               f"{install / 'uav_harvest' / 'lib' / 'uav_harvest' / 'world_sim'} --help")
    result = subprocess.run(["bash", "-c", sourced], env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and "ros2 run uav_harvest world_sim" in result.stdout, result.stderr
