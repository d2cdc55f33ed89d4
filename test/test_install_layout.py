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
NODES = ("world_sim", "policy", "safety_controller", "learner", "recorder", "telemetry_bridge", "fake_vehicle",
         "mavlink_vehicle")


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


@pytest.mark.parametrize("executable", ("composed_mission", "step_probe"))
def test_composed_graph_executables_are_installed_beside_the_nodes(executable):
    # composed_mission runs a whole graph in one process; step_probe is bench mission's wall clock.
    test_node_executable_is_where_ros2_run_looks_and_prints_help(executable)


def start_and_wait_until_up(node: str) -> tuple[subprocess.Popen, list[str]]:
    """Start the node's executable and read its output until it says it is up (at most 30 s)."""
    executable = Path(get_package_prefix("uav_harvest")) / "lib" / "uav_harvest" / node
    process = subprocess.Popen([str(executable)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 30
    lines = []
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line:
            break
        lines.append(line)
        if f"[{node}]" in line and "is up" in line:
            return process, lines
    process.kill()
    process.wait()
    raise AssertionError(f"{node} did not come up:\n" + "".join(lines))


def stop(process: subprocess.Popen, lines: list[str], *signals: int) -> None:
    """Send the signals (in order), then assert a clean exit within 15 s."""
    try:
        for number in signals:
            process.send_signal(number)
        returncode = process.wait(timeout=15)
        assert returncode == 0, "".join(lines) + process.stdout.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


@pytest.mark.parametrize("node", NODES)
def test_node_joins_the_graph_and_stops_cleanly_on_sigterm(node):
    stop(*start_and_wait_until_up(node), signal.SIGTERM)


@pytest.mark.parametrize("node", ("telemetry_bridge", "world_sim"))
def test_a_stop_signal_right_after_start_up_is_a_clean_stop(node):
    # "is up" is logged before the executor registers the node's entities; a stop in between once
    # made the events executor abort (about 1 start in 30, so this tries several times).
    for attempt in range(6):
        process, lines = start_and_wait_until_up(node)
        time.sleep(0.002 * attempt)
        stop(process, lines, signal.SIGTERM if attempt % 2 else signal.SIGINT)


def test_a_second_sigterm_during_the_teardown_is_not_a_kill():
    # What launchers do: one SIGTERM to the whole group, then one to each process still running.
    process, lines = start_and_wait_until_up("policy")
    stop(process, lines, signal.SIGTERM, signal.SIGTERM)
    process, lines = start_and_wait_until_up("policy")
    process.send_signal(signal.SIGTERM)
    time.sleep(0.3)
    stop(process, lines, signal.SIGTERM)


def test_cli_entry_point_is_installed():
    result = subprocess.run([str(Path(sys.prefix) / "bin" / "uav-harvest"), "--help"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "uav-harvest" in result.stdout


#: A colcon workspace's discovery of both packages (docs/install.md): colcon's recursive crawl, like rosdep's
#: (catkin_pkg's find_package_paths), stops at the first folder that is a package, and the repository root is
#: the ament_python package, so the message package below it is named as a second base path.
WORKSPACE_BASE_PATHS = ("src", "src/uav_harvest/uav_harvest_msgs")


def colcon_list(workspace: Path, *arguments: str) -> dict[str, str]:
    colcon = shutil.which("colcon", path=str(Path(sys.prefix) / "bin")) or shutil.which("colcon")
    if colcon is None:
        pytest.skip("colcon not installed")
    result = subprocess.run([colcon, "list", *arguments], cwd=workspace, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    return {line.split()[0]: line.split()[-1] for line in result.stdout.splitlines() if line.strip()}


def test_colcon_sees_both_packages_from_the_workspace_root(tmp_path):
    workspace = tmp_path / "ws"
    (workspace / "src").mkdir(parents=True)
    (workspace / "src" / "uav_harvest").symlink_to(REPO)  # as cloned into ws/src
    assert colcon_list(workspace) == {"uav_harvest": "(ros.ament_python)"}, "colcon now crawls into packages"
    packages = colcon_list(workspace, "--base-paths", *WORKSPACE_BASE_PATHS)
    assert packages == {"uav_harvest": "(ros.ament_python)", "uav_harvest_msgs": "(ros.ament_cmake)"}


def test_the_install_guide_gives_the_workspace_base_paths():
    guide = (REPO / "docs" / "install.md").read_text()
    assert f"colcon build --base-paths {' '.join(WORKSPACE_BASE_PATHS)}" in guide
    assert f"rosdep install --from-paths {' '.join(WORKSPACE_BASE_PATHS)}" in guide


@pytest.mark.slow
def test_colcon_build_installs_the_ros2_run_layout(tmp_path):
    """The Jazzy route: the repository in ws/src, `colcon build` in ws, the executables run from ws/install/."""
    colcon = Path(sys.prefix) / "bin" / "colcon"
    if not colcon.exists():
        pytest.skip("colcon not installed")
    workspace = tmp_path / "ws"
    shutil.copytree(REPO, workspace / "src" / "uav_harvest",
                    ignore=shutil.ignore_patterns(".venv", "build", "install", "log", ".git", "__pycache__", "*.mcap",
                                                  "runs"))
    env = {**os.environ, "CMAKE_PREFIX_PATH": sys.prefix, "AMENT_PREFIX_PATH": sys.prefix,
           "PATH": f"{Path(sys.prefix) / 'bin'}{os.pathsep}{os.environ['PATH']}"}
    result = subprocess.run([str(colcon), "build", "--base-paths", *WORKSPACE_BASE_PATHS, "--cmake-args",
                             "-DBUILD_TESTING=OFF", f"-DPython3_EXECUTABLE={sys.executable}"],
                            cwd=workspace, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert (workspace / "build" / "uav_harvest_msgs").is_dir()
    assert not (workspace / "src" / "uav_harvest" / "build").exists(), "the build stays out of the repository"
    install = workspace / "install"
    for node in (*NODES, "uav-harvest"):
        assert (install / "uav_harvest" / "lib" / "uav_harvest" / node).is_file(), node
    share = install / "uav_harvest" / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "uav_harvest").exists()
    for name in ("package.xml", "launch/mission.launch.py", "config/manhattan32.yaml", "maps/manhattan32.txt"):
        assert (share / "uav_harvest" / name).is_file(), name
    walked = [root for root, _dirs, files in os.walk(share / "uav_harvest") if "mission.launch.py" in files]
    assert len(walked) == 1  # what `ros2 launch uav_harvest mission.launch.py` finds
    assert (install / "uav_harvest_msgs" / "share" / "uav_harvest_msgs" / "msg" / "WorldState.msg").is_file()
    # `ros2 run uav_harvest world_sim` = <prefix>/lib/uav_harvest/world_sim with the workspace sourced.
    sourced = (f"set +u; source {install / 'setup.bash'}; "
               f"{install / 'uav_harvest' / 'lib' / 'uav_harvest' / 'world_sim'} --help")
    result = subprocess.run(["bash", "-c", sourced], env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and "ros2 run uav_harvest world_sim" in result.stdout, result.stderr


def launch_files_found_as_ros2launch_does(package: str, file_name: str) -> list[Path]:
    """`ros2 launch PACKAGE FILE`: ros2launch's get_share_file_path_from_package walks the package's share
    folder (found through the ament index) with os.walk, which does not follow folder links."""
    share = get_package_share_directory(package)
    return [Path(root) / name for root, _dirs, files in os.walk(share) for name in files if name == file_name]


def test_ros2_launch_by_package_finds_the_launch_file():
    found = launch_files_found_as_ros2launch_does("uav_harvest", "mission.launch.py")
    assert len(found) == 1, f"ros2launch would find {found} in the share folder (a folder link hides files)"
    assert found[0].resolve() == REPO / "launch" / "mission.launch.py"


def test_the_share_folder_links_files_not_folders():
    share = Path(get_package_share_directory("uav_harvest"))
    folder_links = [path for path in share.rglob("*") if path.is_symlink() and path.is_dir()]
    assert folder_links == [], "os.walk (ros2launch) does not descend into these folder links"
    for name in ("config/manhattan32.yaml", "config/recipes/shipped.yaml", "maps/urban50.txt"):
        assert (share / name).is_symlink() and (share / name).resolve() == REPO / name


def test_install_layout_replaces_an_older_folder_link_layout(tmp_path):
    prefix = tmp_path / "prefix"
    for name in ("uav-harvest", *NODES, "composed_mission", "step_probe"):
        (prefix / "bin").mkdir(parents=True, exist_ok=True)
        (prefix / "bin" / name).write_text("#!/bin/sh\n")
    share = prefix / "share" / "uav_harvest"
    share.mkdir(parents=True)
    (share / "launch").symlink_to(REPO / "launch")  # what install_layout.py made before
    (share / "gone.yaml").symlink_to(tmp_path / "removed-from-the-repository.yaml")
    result = subprocess.run([sys.executable, str(REPO / "scripts" / "install_layout.py"), str(prefix)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert not (share / "launch").is_symlink() and (share / "launch").is_dir()
    assert not (share / "gone.yaml").is_symlink()
    walked = [Path(root) / name for root, _dirs, files in os.walk(share) for name in files]
    assert share / "launch" / "mission.launch.py" in walked
    assert all(path.is_symlink() for path in walked)
