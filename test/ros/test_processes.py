"""The process launcher: ROS argument text, waiting for a log line, SIGTERM then SIGKILL, no orphans."""
from __future__ import annotations

import os
import sys

import pytest
import yaml

from uav_harvest.errors import UserInputError
from uav_harvest.ros.processes import NodeProcess, ProcessGroup, _param_text, node_executable, ros_arguments


@pytest.mark.parametrize("value", [True, False, 0, -3, 2.0, 1e-7, 0.5, "manhattan32", "", "true", "12",
                                   "maps/my map.yaml", "it's", "a:b"])
def test_parameter_text_reads_back_as_the_same_value(value):
    assert yaml.safe_load(_param_text(value)) == value
    assert type(yaml.safe_load(_param_text(value))) is type(value)


def test_ros_arguments_order_params_file_before_overrides():
    args = ros_arguments(params_file="config/x.yaml", parameters={"seed": 3}, namespace="/uav1")
    assert args == ["--ros-args", "--params-file", "config/x.yaml", "-p", "seed:=3", "-r", "__ns:=/uav1"]


def test_missing_executable_is_a_user_error():
    with pytest.raises(UserInputError, match="not found"):
        node_executable("no_such_node")


def python(code: str, name: str) -> NodeProcess:
    return NodeProcess(sys.executable, ["-u", "-c", code], name=name)


def test_wait_for_a_line_then_terminate_cleanly():
    code = ("import signal, sys, time\n"
            "signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))\n"
            "print('starting'); print('node is up', flush=True)\n"
            "while True: time.sleep(0.05)\n")
    process = python(code, "polite")
    assert process.wait_for(r"is up", timeout=20) == "node is up"
    assert process.terminate(timeout=10) == 0
    assert not process.running() and "starting" in process.output()


def test_a_process_that_ignores_sigterm_is_killed():
    code = ("import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
            "print('ready', flush=True)\nwhile True: time.sleep(0.05)\n")
    process = python(code, "stubborn")
    process.wait_for("ready", timeout=20)
    assert process.terminate(timeout=0.5) == -9
    with pytest.raises(ProcessLookupError):
        os.kill(process.pid, 0)


def test_a_stuck_node_is_asked_for_its_tracebacks_before_it_is_killed():
    """As a node does (nodes.runtime registers faulthandler on SIGUSR1): the log says where it hung."""
    code = ("import faulthandler, signal, time\nfaulthandler.register(signal.SIGUSR1, all_threads=True)\n"
            "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
            "def stuck_in_teardown():\n    while True: time.sleep(0.05)\n"
            "print('ready', flush=True)\nstuck_in_teardown()\n")
    process = python(code, "stuck")
    process.wait_for("ready", timeout=20)
    assert process.terminate(timeout=0.5) == -9
    assert "most recent call first" in process.output() and "stuck_in_teardown" in process.output()


def test_wait_for_reports_early_exit_and_timeout():
    process = python("print('bye')", "short")
    with pytest.raises(RuntimeError, match="exited"):
        process.wait_for("never", timeout=20)
    process = python("import time\nprint('x', flush=True)\ntime.sleep(30)", "slow")
    try:
        with pytest.raises(TimeoutError, match="x"):
            process.wait_for("never", timeout=0.3)
    finally:
        process.terminate()


def test_group_stops_everything():
    code = "import time\nprint('up', flush=True)\ntime.sleep(60)"
    with ProcessGroup() as group:
        first = NodeProcess(sys.executable, ["-c", code], name="a")
        second = NodeProcess(sys.executable, ["-c", code], name="b")
        group.processes += [first, second]
        first.wait_for("up", 20)
        second.wait_for("up", 20)
    assert not first.running() and not second.running()


def test_an_interpreter_without_the_executables_finds_them_through_the_ament_index(tmp_path):
    # The Jazzy route: a venv holds the Python dependencies, the colcon workspace's install/ the executables.
    import subprocess

    install = tmp_path / "install" / "uav_harvest"
    (install / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (install / "share" / "ament_index" / "resource_index" / "packages" / "uav_harvest").touch()
    (install / "lib" / "uav_harvest").mkdir(parents=True)
    (install / "lib" / "uav_harvest" / "world_sim").write_text("#!/bin/sh\n")
    venv = tmp_path / "venv"  # an interpreter prefix without lib/uav_harvest/
    code = ("import sys; sys.prefix = sys.argv[1]\n"
            "from uav_harvest.ros.processes import node_executable\n"
            "print(node_executable('world_sim'))\n")
    env = {**os.environ, "AMENT_PREFIX_PATH": str(install)}
    result = subprocess.run([sys.executable, "-c", code, str(venv)], env=env, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == str(install / "lib" / "uav_harvest" / "world_sim")
    env["AMENT_PREFIX_PATH"] = str(tmp_path / "elsewhere")
    result = subprocess.run([sys.executable, "-c", code, str(venv)], env=env, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode != 0 and "source the colcon workspace's install/setup.bash" in result.stderr
