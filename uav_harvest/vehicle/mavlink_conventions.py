"""MAVLink conventions the adapter and the emulator share: frames, flight modes, connection URLs.

ROS-free and pymavlink-free (the CLI checks URLs with it before anything starts).

* **frames**: MAVLink's local frame is NED (x north, y east, z down) from the vehicle's EKF origin;
  the mission's is ENU (x east, y north, z up) in metres of the map frame, cell (x, y) centred on
  ``(x, y) * cell_size`` (REP-103). :class:`Origin` is where the vehicle's EKF origin lies in the
  map frame, so each vehicle's origin need not sit on cell (0, 0);
* **modes**: PX4 packs ``custom_mode`` as ``main_mode << 16 | sub_mode << 24`` (PX4's
  ``px4_custom_mode`` union); the mission flies in OFFBOARD (main mode 6). ArduCopter's
  ``custom_mode`` is the mode number; the mission flies in GUIDED (4). The convention is chosen
  from ``HEARTBEAT.autopilot`` (``MAV_AUTOPILOT_PX4`` = 12, ``MAV_AUTOPILOT_ARDUPILOTMEGA`` = 3);
* **URLs**: ``udpin:HOST:PORT`` (listen), ``udpout:HOST:PORT`` (send first), ``tcp:HOST:PORT``,
  ``tcpin:HOST:PORT``, ``serial:DEVICE[:BAUD]``. A host other than loopback needs
  ``UAV_HARVEST_NETWORK=1`` (the project's network policy, :mod:`uav_harvest.network`).
"""
from __future__ import annotations

import importlib.util
import ipaddress
import os
import stat
from collections.abc import Mapping
from dataclasses import dataclass

from uav_harvest.errors import UserInputError
from uav_harvest.network import OPT_IN_VARIABLE, network_opted_in

# --- frames --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Origin:
    """The vehicle's local (EKF) origin in the mission's map frame, ENU metres."""

    east_m: float = 0.0
    north_m: float = 0.0
    up_m: float = 0.0

    def enu_from_ned(self, north: float, east: float, down: float) -> tuple[float, float, float]:
        return self.east_m + east, self.north_m + north, self.up_m - down

    def ned_from_enu(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        return y - self.north_m, x - self.east_m, self.up_m - z


# --- autopilots and modes ------------------------------------------------------------------------

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12

PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                  8: "RATTITUDE"}
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
                      9: "PRECLAND"}
PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = 3, 4, 6
PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_LAND = 2, 3, 6

COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                7: "CIRCLE", 9: "LAND", 16: "POSHOLD", 17: "BRAKE", 21: "SMART_RTL"}
COPTER_GUIDED, COPTER_LOITER, COPTER_LAND = 4, 5, 9


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return (int(main_mode) & 0xFF) << 16 | (int(sub_mode) & 0xFF) << 24


def px4_modes(custom_mode: int) -> tuple[int, int]:
    """(main mode, sub mode) of a PX4 ``custom_mode``."""
    return (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF


@dataclass(frozen=True)
class ModeConvention:
    """One autopilot's flight-mode convention."""

    name: str  # "px4" | "ardupilot"
    mission_mode: int  # custom_mode of the mode the mission flies in (OFFBOARD / GUIDED)
    mission_mode_name: str
    #: MAV_CMD_DO_SET_MODE parameters 2 and 3 that select the mission mode (param1: custom mode enabled).
    set_mode_params: tuple[float, float]
    needs_takeoff_command: bool  # ArduCopter ignores position targets on the ground: MAV_CMD_NAV_TAKEOFF

    def in_mission_mode(self, custom_mode: int) -> bool:
        if self.name == "px4":
            return px4_modes(custom_mode)[0] == PX4_MAIN_OFFBOARD
        return int(custom_mode) == self.mission_mode

    def landing(self, custom_mode: int) -> bool:
        if self.name == "px4":
            return px4_modes(custom_mode) == (PX4_MAIN_AUTO, PX4_AUTO_LAND)
        return int(custom_mode) == COPTER_LAND

    def describe(self, custom_mode: int) -> str:
        if self.name == "px4":
            main, sub = px4_modes(custom_mode)
            name = PX4_MAIN_MODES.get(main, f"main {main}")
            return f"{name}.{PX4_AUTO_SUB_MODES.get(sub, sub)}" if main == PX4_MAIN_AUTO else name
        return COPTER_MODES.get(int(custom_mode), f"mode {custom_mode}")


PX4 = ModeConvention("px4", px4_custom_mode(PX4_MAIN_OFFBOARD), "OFFBOARD", (float(PX4_MAIN_OFFBOARD), 0.0), False)
ARDUPILOT = ModeConvention("ardupilot", COPTER_GUIDED, "GUIDED", (float(COPTER_GUIDED), 0.0), True)
CONVENTIONS: Mapping[int, ModeConvention] = {MAV_AUTOPILOT_PX4: PX4, MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT}
AUTOPILOT_NAMES = {"px4": MAV_AUTOPILOT_PX4, "ardupilot": MAV_AUTOPILOT_ARDUPILOTMEGA}


def convention_for(autopilot: int) -> ModeConvention | None:
    """The mode convention of ``HEARTBEAT.autopilot``; None for an autopilot we do not fly."""
    return CONVENTIONS.get(int(autopilot))


# --- connection URLs -----------------------------------------------------------------------------

URL_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or serial:DEVICE[:BAUD]"
NETWORK_SCHEMES = ("udpin", "udpout", "tcp", "tcpin")


@dataclass(frozen=True)
class MavlinkUrl:
    scheme: str  # udpin | udpout | tcp | tcpin | serial
    host: str = ""
    port: int = 0
    device_path: str = ""
    baud: int = 57600

    @property
    def device(self) -> str:
        """The device string of ``pymavlink.mavutil.mavlink_connection``."""
        if self.scheme == "serial":
            return self.device_path
        return f"{self.scheme}:{self.host}:{self.port}"

    def __str__(self) -> str:
        return f"serial:{self.device_path}:{self.baud}" if self.scheme == "serial" else self.device

    def loopback(self) -> bool:
        if self.scheme == "serial":
            return True  # a cable: no network
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


def parse_mavlink_url(text: str, where: str = "MAVLink URL", environ: Mapping[str, str] | None = None,
                      allow_port_zero: bool = False) -> MavlinkUrl:
    """A connection URL (module docstring) -> :class:`MavlinkUrl`; UserInputError naming what is wrong."""
    text = text.strip()
    scheme, colon, rest = text.partition(":")
    if not colon or scheme not in (*NETWORK_SCHEMES, "serial") or not rest:
        raise UserInputError(f"{where}: bad MAVLink URL {text!r}; write {URL_FORMS}")
    if scheme == "serial":
        device, _, baud_text = rest.partition(":")
        if not device or (baud_text and not (baud_text.isdigit() and int(baud_text) > 0)):
            raise UserInputError(f"{where}: bad serial URL {text!r}; write serial:DEVICE[:BAUD], "
                                 "e.g. serial:/dev/ttyACM0:57600")
        return MavlinkUrl("serial", device_path=device, baud=int(baud_text) if baud_text else 57600)
    host, colon, port_text = rest.rpartition(":")
    low = 0 if allow_port_zero else 1
    if not colon or not host or not port_text.isdigit() or not low <= int(port_text) <= 65535:
        raise UserInputError(f"{where}: bad MAVLink URL {text!r}: needs HOST:PORT with a port {low}..65535, "
                             f"e.g. udpin:127.0.0.1:14540")
    url = MavlinkUrl(scheme, host=host, port=int(port_text))
    if not url.loopback() and not network_opted_in(dict(environ) if environ is not None else None):
        raise UserInputError(f"{where}: {text} leaves this machine (host {host}); MAVLink stays on loopback "
                             f"unless {OPT_IN_VARIABLE}=1 is set")
    return url


def check_serial_device(url: MavlinkUrl, where: str = "MAVLink URL") -> None:
    """For a ``serial:`` URL: UserInputError (one line) unless pyserial is installed and the device exists and is
    a character device (a radio, a USB autopilot); other URLs pass. Called before any node starts."""
    if url.scheme != "serial":
        return
    if importlib.util.find_spec("serial") is None:
        raise UserInputError(f"{where}: {url} needs pyserial, which is not installed (pip install -r "
                             "requirements/python.txt)")
    try:
        mode = os.stat(url.device_path).st_mode
    except OSError as error:
        raise UserInputError(f"{where}: serial device {url.device_path}: {error.strerror or error}") from None
    if not stat.S_ISCHR(mode):
        raise UserInputError(f"{where}: {url.device_path} is not a serial device (not a character device)")


def parse_mavlink_urls(text: str, where: str = "--telemetry mavlink:", environ: Mapping[str, str] | None = None,
                       ) -> tuple[MavlinkUrl, ...]:
    """Comma-separated URLs, one per UAV."""
    parts = [part.strip() for part in text.split(",")]
    if not text.strip() or any(not part for part in parts):
        raise UserInputError(f"{where} needs 'emulated' or one MAVLink URL per UAV, comma-separated "
                             f"({URL_FORMS}), got {text!r}")
    return tuple(parse_mavlink_url(part, f"{where} URL {n + 1}", environ) for n, part in enumerate(parts))
