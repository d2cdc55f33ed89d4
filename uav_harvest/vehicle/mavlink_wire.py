"""pymavlink, set up once for the adapter and the emulator: MAVLink 2 framing, the ardupilotmega dialect.

pymavlink picks its wire protocol when ``mavutil`` is imported: MAVLink 2 only if ``MAVLINK20`` is in
the environment. Both PX4 and ArduPilot speak MAVLink 2 on their SITL and telemetry ports, and some
fields used here are MAVLink 2 extensions (``BATTERY_STATUS.charge_state``), so this module sets it
before the import; the MAVLink 2 parser also reads MAVLink 1 frames from an older radio. The
ardupilotmega dialect includes the common message set (PX4's messages are common ones).
"""
from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported (module docstring)

from pymavlink import mavutil  # noqa: E402  (needs MAVLINK20 first)

from uav_harvest.vehicle.mavlink_conventions import MavlinkUrl, check_serial_device  # noqa: E402

mavutil.set_dialect("ardupilotmega")
mavlink = mavutil.mavlink

#: POSITION_TARGET_TYPEMASK: use x, y, z only (velocities, accelerations, yaw and yaw rate ignored).
POSITION_ONLY_TYPEMASK = 0b0000_1101_1111_1000


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(int(result))
    return entry.name if entry is not None else f"MAV_RESULT {result}"


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(int(command))
    return entry.name if entry is not None else f"MAV_CMD {command}"


def connect(url: MavlinkUrl, source_system: int, source_component: int):
    """An open pymavlink connection (non-blocking reads with ``recv_match(blocking=False)``)."""
    if url.scheme == "serial":
        check_serial_device(url)  # pyserial and the device: one line instead of pymavlink's traceback
        return mavutil.mavlink_connection(url.device, baud=url.baud, source_system=source_system,
                                          source_component=source_component)
    return mavutil.mavlink_connection(url.device, source_system=source_system, source_component=source_component)
