"""MAVLink's doors a user opens first: ``serial:`` URLs and the emulator's UDP port.

A ``serial:`` URL needs pyserial (a pinned dependency) and a device that exists: the CLI checks both before
any node starts (one line, exit code 2), and the mavlink_vehicle node refuses a missing device the same way.
A pseudo-terminal is a real character device: pymavlink opens it through pyserial. ``mavlink-emulator``
refuses a UDP port that another process holds, instead of sharing it.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from uav_harvest.errors import UserInputError
from uav_harvest.vehicle.mavlink_conventions import check_serial_device, parse_mavlink_url

CLI = [sys.executable, "-m", "uav_harvest.cli"]
REQUIREMENTS = os.path.join(os.path.dirname(__file__), "..", "..", "requirements")


def run_cli_process(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout)


def test_pyserial_is_a_pinned_dependency_and_installed():
    import serial  # noqa: F401  (pymavlink opens serial: URLs with it)

    for name in ("python.txt", "ros-system.txt"):  # the make setup venv and the Jazzy system's venv
        pins = [line.strip() for line in open(os.path.join(REQUIREMENTS, name)) if line.startswith("pyserial")]
        assert len(pins) == 1 and re.fullmatch(r"pyserial==[0-9.]+", pins[0]), (name, pins)


def test_a_missing_or_non_serial_device_is_one_line_before_any_node_starts(tmp_path):
    plain = tmp_path / "not-a-tty"
    plain.write_text("")
    cases = {
        "serial:/dev/uav-harvest-no-such-radio:57600": "serial device /dev/uav-harvest-no-such-radio: No such file",
        f"serial:{plain}": f"{plain} is not a serial device",
    }
    for url, message in cases.items():
        result = run_cli_process("mission", "--uavs", "1", "--devices", "2", "--policy", "greedy", "--telemetry",
                         f"mavlink:{url}", "--bag", str(tmp_path / "bags"))
        assert result.returncode == 2, (url, result.stderr[-2000:])
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and "--telemetry mavlink: URL 1" in lines[0] and message in lines[0], (url, lines)
        assert "started" not in result.stdout and "Traceback" not in result.stderr
        assert not (tmp_path / "bags").exists() or not any((tmp_path / "bags").iterdir())


def test_a_pseudo_terminal_is_a_serial_device_pymavlink_opens():
    pytest.importorskip("pymavlink")
    from uav_harvest.vehicle.mavlink_wire import connect

    primary, secondary = os.openpty()
    try:
        url = parse_mavlink_url(f"serial:{os.ttyname(secondary)}:115200")
        check_serial_device(url)  # a character device: passes
        connection = connect(url, 255, 190)
        try:
            assert connection.port.is_open and connection.port.baudrate == 115200
        finally:
            connection.close()
    finally:
        os.close(primary)
        os.close(secondary)
    with pytest.raises(UserInputError, match="serial device /nonexistent/tty: No such file"):
        connect(parse_mavlink_url("serial:/nonexistent/tty"), 255, 190)


@pytest.mark.ros
def test_the_mavlink_vehicle_node_refuses_a_missing_serial_device_in_one_line():
    from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

    from uav_harvest.ros.processes import ProcessGroup

    with ProcessGroup() as group:
        node = group.start("mavlink_vehicle", parameters={"uav_id": 0, "url": "serial:/dev/uav-harvest-no-such-radio"})
        code = node.wait(timeout=60)
    assert code == 2, node.output()[-2000:]
    assert "serial device /dev/uav-harvest-no-such-radio: No such file" in node.output()
    assert "Traceback" not in node.output()


def test_the_emulator_refuses_a_udp_port_in_use_in_one_line():
    pytest.importorskip("pymavlink")
    first = subprocess.Popen([*CLI, "mavlink-emulator", "--port", "0", "--quiet"], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    try:
        up = first.stdout.readline()
        port = int(re.search(r"udpin:127\.0\.0\.1:(\d+)", up).group(1))
        second = run_cli_process("mavlink-emulator", "--port", str(port), "--quiet", timeout=60)
        assert second.returncode == 2, second.stdout + second.stderr
        assert "is up" not in second.stdout and "Traceback" not in second.stderr
        assert second.stderr.strip().splitlines() == [
            f"uav-harvest: error: --port {port}: UDP port {port} of 127.0.0.1 is already in use (Address already in "
            "use); choose another, or 0 for a free one"]
        assert first.poll() is None  # the first one keeps its port
    finally:
        first.terminate()
        first.wait(timeout=30)
