"""``--live [PORT]`` and ``--live-host HOST`` of ``uav-harvest mission`` and ``uav-harvest replay``.

The Foxglove WebSocket bridge (:mod:`uav_harvest.ros.foxglove_live`) runs beside the graph for the
duration of a ``with live_view(...)``; without ``--live`` that is a no-op.
"""
from __future__ import annotations

import argparse
import contextlib
from collections.abc import Callable, Iterator

from uav_harvest.bags.schema import full_definition
from uav_harvest.network import listening_notice
from uav_harvest.ros.foxglove_live import DEFAULT_PORT, FoxgloveLive, LiveOptions, check_live_address

LOOPBACK = "127.0.0.1"


def add_live_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument(
        "--live", type=int, nargs="?", const=DEFAULT_PORT, default=None, metavar="PORT",
        help=f"serve {what} live over the Foxglove WebSocket protocol on PORT (default {DEFAULT_PORT}; 0: any "
        "free port): open the printed ws:// URL in the Foxglove app (Open connection > Foxglove WebSocket); "
        "config/foxglove-layout.json is a ready layout")
    parser.add_argument(
        "--live-host", default=LOOPBACK, metavar="HOST",
        help="address the --live server binds. Network opt-in: the default serves this machine only; "
        "another address (0.0.0.0: every interface, so anyone who reaches it sees the mission) needs "
        "UAV_HARVEST_NETWORK=1")


def check_live_arguments(args: argparse.Namespace) -> None:
    """Bad --live / --live-host values: one UserInputError before anything starts."""
    if getattr(args, "live", None) is not None:
        check_live_address(args.live_host, args.live)


@contextlib.contextmanager
def live_view(args: argparse.Namespace, say: Callable[[str], None], domain_id: int | None) -> Iterator[
        FoxgloveLive | None]:
    """The bridge in DDS domain ``domain_id`` while the body runs (None without ``--live``)."""
    if getattr(args, "live", None) is None:
        yield None
        return
    bridge = FoxgloveLive(LiveOptions(host=args.live_host, port=args.live, domain_id=domain_id),
                          schema_of=full_definition, log=say)
    url = bridge.start()
    try:
        say(f"live view: open {url} in the Foxglove app (Open connection > Foxglove WebSocket; "
            "layout: config/foxglove-layout.json)")
        notice = listening_notice("the live view", args.live_host, bridge.port, "ws://")
        if notice is not None:
            say(notice)
        yield bridge
    finally:
        bridge.stop()
