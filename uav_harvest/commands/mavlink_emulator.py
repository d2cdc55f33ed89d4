"""``uav-harvest mavlink-emulator``: one emulated PX4 or ArduCopter autopilot on a local UDP port.

The vehicle end of a MAVLink connection for tests and rehearsals of the mavlink_vehicle node (the
rules it keeps: :mod:`uav_harvest.vehicle.autopilot_emulator`). It listens on 127.0.0.1 only.
"""
from __future__ import annotations

import argparse
import signal
import socket
import sys

from uav_harvest.commands.arguments import DefaultsHelpFormatter, non_negative_number, positive_number, unit_fraction
from uav_harvest.errors import UserInputError
from uav_harvest.vehicle.mavlink_conventions import parse_mavlink_url

DESCRIPTION = (
    "Emulate one PX4 or ArduCopter autopilot over MAVLink 2 on a UDP port of 127.0.0.1, for tests and rehearsals "
    "of `ros2 run uav_harvest mavlink_vehicle` (connect it with url udpout:127.0.0.1:PORT). It keeps the documented "
    "rules an adapter can get wrong: PX4 refuses OFFBOARD without a prior SET_POSITION_TARGET_LOCAL_NED stream and "
    "leaves it (hold, then land) when setpoints stop for 0.5 s; ArduCopter takes off only with MAV_CMD_NAV_TAKEOFF "
    "in GUIDED; both need arming before a take-off, fly with a first-order velocity lag, drain the battery (the "
    "low-battery failsafe lands), report the landed state in EXTENDED_SYS_STATE and answer every COMMAND_LONG with "
    "a COMMAND_ACK. Faults on request: link loss, NACK of every command, a pilot taking over, a slow take-off. "
    "The local NED origin "
    "is where it boots, on the ground, disarmed. Stops cleanly on SIGINT / SIGTERM.")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("mavlink-emulator", help="emulate a PX4 or ArduPilot autopilot over MAVLink (UDP)",
                                   description=DESCRIPTION, formatter_class=DefaultsHelpFormatter)
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                        help="whose conventions: PX4 (OFFBOARD, custom main/sub modes) or ArduCopter (GUIDED)")
    parser.add_argument("--port", type=int, default=14540,
                        help="UDP port on 127.0.0.1 to listen on (0: a free one, printed in the 'is up' line)")
    parser.add_argument("--system-id", type=int, default=1, help="MAVLink system id of the autopilot")
    parser.add_argument("--speed", type=positive_number, default=8.0, help="horizontal speed limit (m/s)")
    parser.add_argument("--climb", type=positive_number, default=3.0, help="climb speed limit (m/s)")
    parser.add_argument("--descent", type=positive_number, default=1.5, help="descent speed limit (m/s)")
    parser.add_argument("--lag", type=non_negative_number, default=0.3, help="time constant of the velocity lag (s)")
    parser.add_argument("--gain", type=positive_number, default=2.0,
                        help="position controller gain (m/s per m of error)")
    parser.add_argument("--battery", type=unit_fraction, default=1.0, help="charge at boot (fraction 0..1)")
    parser.add_argument("--drain", type=non_negative_number, default=1.0 / 1200.0,
                        help="battery fraction used per second armed")
    parser.add_argument("--low-battery", type=unit_fraction, default=0.15,
                        help="the low-battery failsafe lands at this charge")
    parser.add_argument("--faults", default="",
                        help="kind@start+duration[,...] in seconds after the first arming; kinds link_loss "
                             "(nothing in or out), nack (every command denied), pilot (POSCTL/LOITER hold, then land); "
                             "slow_takeoff counts from the first take-off request: the take-off is refused for now "
                             "(MAV_RESULT_TEMPORARILY_REJECTED) with a flickering land detector, then climbs slowly")
    parser.add_argument("--quiet", action="store_true", help="print only the 'is up' line and errors")
    parser.set_defaults(func=run)


def _config(args: argparse.Namespace):
    from uav_harvest.vehicle.autopilot_emulator import EmulatorConfig, parse_emulator_faults  # deferred: pymavlink

    if not 0 <= args.port <= 65535:
        raise UserInputError(f"--port must be 0..65535, got {args.port}")
    try:
        return EmulatorConfig(autopilot=args.autopilot, system_id=args.system_id, speed_mps=args.speed,
                              climb_mps=args.climb, descent_mps=args.descent, lag_s=args.lag,
                              position_gain=args.gain, battery=args.battery, drain_per_s=args.drain,
                              low_battery=args.low_battery, faults=parse_emulator_faults(args.faults))
    except ValueError as error:
        raise UserInputError(f"mavlink-emulator: {error}") from None


def check_port_free(port: int) -> None:
    """UserInputError (one line) when UDP ``port`` of 127.0.0.1 is taken. pymavlink binds with SO_REUSEADDR, so
    a second emulator on the port would bind it too and the two would share (and garble) the link: a probe
    socket without it is refused by the kernel while any other socket holds the port."""
    if port == 0:
        return
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind(("127.0.0.1", port))
    except OSError as error:
        raise UserInputError(f"--port {port}: UDP port {port} of 127.0.0.1 is already in use "
                             f"({error.strerror or error}); choose another, or 0 for a free one") from None
    finally:
        probe.close()


def run(args: argparse.Namespace) -> int:
    config = _config(args)
    from uav_harvest.vehicle.autopilot_emulator import AutopilotEmulator, run_emulator  # deferred: pymavlink
    from uav_harvest.vehicle.mavlink_wire import connect  # deferred: pymavlink

    url = parse_mavlink_url(f"udpin:127.0.0.1:{args.port}", "--port", allow_port_zero=True)
    check_port_free(args.port)
    try:
        connection = connect(url, config.system_id, config.component_id)
    except OSError as error:
        raise UserInputError(f"--port {args.port}: cannot listen on 127.0.0.1: {error.strerror or error}") from None
    port = connection.port.getsockname()[1]
    stop = {"signal": None}

    def on_signal(signum, frame) -> None:
        stop["signal"] = signum
        for other in (signal.SIGINT, signal.SIGTERM):
            # A launcher's second signal while this one stops must not kill it (exit code 0, not -15).
            signal.signal(other, signal.SIG_IGN)

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, on_signal)

    def log(text: str) -> None:
        if not args.quiet:
            print(f"[{config.autopilot} {config.system_id}] {text}", flush=True)

    emulator = AutopilotEmulator(config, connection, log=log)
    print(f"mavlink_emulator is up: {config.autopilot} autopilot, system {config.system_id}, listening on "
          f"udpin:127.0.0.1:{port} (connect with udpout:127.0.0.1:{port})", flush=True)
    try:
        run_emulator(emulator, lambda: stop["signal"] is not None)
    finally:
        connection.close()
    print(f"mavlink_emulator stopped ({signal.Signals(stop['signal']).name}); answered "
          f"{emulator.commands_answered} commands", file=sys.stderr, flush=True)
    return 0
