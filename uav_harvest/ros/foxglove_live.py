"""Live view without ROS tooling: every topic of a mission's DDS domain, served over the Foxglove WebSocket protocol.

:class:`FoxgloveLive` is one rclpy node (in a context of its own, spun in a background thread) in the
mission's DDS domain and one ``foxglove-sdk`` WebSocket server. Every ``poll_s`` it looks at the
domain's topics and forwards each new one generically (whatever the mission publishes: the scene
MarkerArrays, the world state, the metrics, ``/tf`` and ``/clock`` when the graph has them, ...):
a raw subscription hands over the CDR bytes DDS delivered, nothing is deserialized, and a Foxglove
channel carries them with message encoding ``cdr`` and a ``ros2msg`` schema (the full concatenated
definition, as MCAP bags carry it), so the Foxglove app decodes the live stream like a bag.

QoS follows the publishers: a best-effort publisher gets a best-effort reader, and a topic whose
publishers are all transient-local (the latched mission description, map and metrics, the viewer
markers) is read transient-local, so the bridge gets them even if it joins late. The Foxglove protocol
has no latching: the last message of every transient-local topic is kept and sent to each client when
it subscribes, so a Foxglove app that connects mid-mission draws the map at once.

Messages carry their receive time (wall clock, ns) as log time, the protocol's "receive timestamp";
header stamps inside the messages are the mission's own. The server binds 127.0.0.1 unless told
otherwise (``host``): serving another interface is a network opt-in, like ``UAV_HARVEST_NETWORK=1``
for DDS. Used by ``uav-harvest mission --live`` and ``uav-harvest replay --live``.
"""
from __future__ import annotations

import importlib
import ipaddress
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from uav_harvest.errors import UserInputError
from uav_harvest.network import check_listener
from uav_harvest.ros.foxglove_front import SubprotocolFront

#: Foxglove's own default port.
DEFAULT_PORT = 8765
#: Topics never forwarded: ROS internals, and the learner's weights (megabytes a viewer cannot show).
SKIPPED_TOPICS = frozenset({"/parameter_events"})
SKIPPED_TYPES = frozenset({"uav_harvest_msgs/msg/PolicyWeights"})
#: Reader depth of a forwarded topic (a transient-local one replays up to this many on joining).
READER_DEPTH = 100
#: Messages of a transient-local topic kept for clients that subscribe later (default 1: the latest).
KEPT_FOR_LATE_CLIENTS = {"/tf_static": 16}


def check_live_address(host: str, port: int) -> None:
    """UserInputError unless ``port`` is 0..65535 and ``host`` is an IP address or a host name, on loopback
    unless the user opted in to the network (``UAV_HARVEST_NETWORK=1``, :func:`uav_harvest.network.check_listener`)."""
    if not 0 <= port <= 65535:
        raise UserInputError(f"--live: the port must be 0..65535 (0: any free port), got {port}")
    try:
        ipaddress.ip_address(host)
    except ValueError:
        labels = host.rstrip(".").split(".")
        if not host or not all(label and len(label) <= 63 and label.replace("-", "").isalnum() for label in labels):
            raise UserInputError(f"--live-host must be an IP address or a host name, got {host!r}") from None
    check_listener(f"--live-host {host}: the live view", host)


def websocket_url(host: str, port: int) -> str:
    """``ws://host:port`` (IPv6 in brackets); a wildcard bind address is shown as the loopback one."""
    shown = {"0.0.0.0": "127.0.0.1", "::": "::1"}.get(host, host)
    if ":" in shown:
        shown = f"[{shown}]"
    return f"ws://{shown}:{port}"


@dataclass
class LiveOptions:
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT  # 0: any free port (see FoxgloveLive.port)
    domain_id: int | None = None  # the mission's ROS_DOMAIN_ID; None: this process's (ROS_DOMAIN_ID or 0)
    poll_s: float = 0.5  # how often the domain's topics are looked at
    name: str = "uav_harvest"  # the server's name, shown by the Foxglove app


@dataclass
class _Forwarded:
    topic: str
    type_name: str
    channel: Any  # foxglove.Channel
    transient_local: bool
    kept: deque = field(default_factory=deque)  # (log time ns, CDR bytes) for late clients
    messages: int = 0


class FoxgloveLive:
    """The bridge (see the module docstring). ``schema_of(type_name)`` gives the full ros2msg definition
    of ``pkg/msg/Type`` (FileNotFoundError: not installed; the topic is then left out and said once).

    Use as a context manager, or :meth:`start` / :meth:`stop`; :attr:`url` is what the Foxglove app opens.
    """

    def __init__(self, options: LiveOptions, schema_of: Callable[[str], str],
                 log: Callable[[str], None] = print) -> None:
        check_live_address(options.host, options.port)
        self.options = options
        self.schema_of = schema_of
        self.log = log
        self.forwarded: dict[str, _Forwarded] = {}
        self.skipped: dict[str, str] = {}  # topic -> why it is not forwarded
        self._lock = threading.Lock()
        self._server: Any = None
        self._front: SubprotocolFront | None = None
        self._context: Any = None
        self._ros_context: Any = None
        self._node: Any = None
        self._executor: Any = None
        self._thread: threading.Thread | None = None

    # --- life cycle ---------------------------------------------------------------------------------------
    @property
    def port(self) -> int:
        """The port clients connect to (the subprotocol front's; the SDK's own server is internal)."""
        return self._front.port if self._front is not None else self.options.port

    @property
    def url(self) -> str:
        return websocket_url(self.options.host, self.port)

    def start(self) -> str:
        """Bind the WebSocket server, join the DDS domain and start forwarding; returns :attr:`url`.

        UserInputError when the address cannot be served (port in use, an address not of this machine).
        """
        import foxglove  # deferred: foxglove

        self._context = foxglove.Context()
        where = f"{self.options.host}:{self.options.port}"
        # The SDK's server listens on loopback only; clients reach it through the front, which speaks both
        # names of the protocol (uav_harvest.ros.foxglove_front).
        try:
            self._server = foxglove.start_server(name=self.options.name, host="127.0.0.1", port=0,
                                                 server_listener=_Listener(self), context=self._context)
        except RuntimeError as error:
            detail = str(error).removeprefix("FoxgloveError: ")
            raise UserInputError(f"--live: cannot start the Foxglove server: {detail}") from None
        self._front = SubprotocolFront(self.options.host, self.options.port, int(self._server.port))
        try:
            self._front.start()
        except OSError as error:
            self._front = None
            self.stop()
            raise UserInputError(f"--live: cannot serve on {where}: {error.strerror or error}".rstrip()) from None
        try:
            self._start_ros()
        except BaseException:
            self.stop()
            raise
        return self.url

    def _start_ros(self) -> None:
        import rclpy  # deferred: rclpy
        from rclpy.context import Context  # deferred: rclpy
        from rclpy.executors import SingleThreadedExecutor  # deferred: rclpy
        from rclpy.signals import SignalHandlerOptions  # deferred: rclpy

        self._ros_context = Context()
        # The command that runs the bridge owns SIGINT/SIGTERM (it stops the mission's nodes).
        rclpy.init(context=self._ros_context, domain_id=self.options.domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self._node = rclpy.create_node("foxglove_live", context=self._ros_context, enable_rosout=False,
                                       start_parameter_services=False)
        self._executor = SingleThreadedExecutor(context=self._ros_context)
        self._executor.add_node(self._node)
        self._node.create_timer(self.options.poll_s, self.discover)
        self._thread = threading.Thread(target=self._spin, name="foxglove-live", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except Exception:  # the context was shut down under it (stop): nothing left to forward
            pass

    def stop(self) -> None:
        """Stop forwarding, leave the DDS domain and close the server (idempotent)."""
        import rclpy  # deferred: rclpy

        if self._executor is not None:
            self._executor.shutdown(timeout_sec=2.0)
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._node is not None:
            self._node.destroy_node()
        if self._ros_context is not None:
            rclpy.try_shutdown(context=self._ros_context)
        if self._front is not None:
            self._front.stop()
        if self._server is not None:
            self._server.stop()
        self._executor = self._thread = self._node = self._ros_context = self._server = self._front = None

    def __enter__(self) -> FoxgloveLive:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- forwarding ---------------------------------------------------------------------------------------
    def discover(self) -> None:
        """Forward every topic of the domain not forwarded yet (called every ``poll_s``)."""
        for topic, types in self._node.get_topic_names_and_types():
            if topic in self.forwarded or topic in self.skipped or topic in SKIPPED_TOPICS or not types:
                continue
            publishers = [info for info in self._node.get_publishers_info_by_topic(topic)]
            if not publishers:
                continue  # only readers so far: its QoS is the writers' to say
            why = self._forward(topic, types[0], publishers)
            if why:
                self.skipped[topic] = why
                self.log(f"live view: {topic} is not forwarded: {why}")

    def _forward(self, topic: str, type_name: str, publishers: list) -> str:
        """Subscribe to ``topic`` and open its channel; '' on success, else why not."""
        import foxglove  # deferred: foxglove
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # deferred: rclpy

        if type_name in SKIPPED_TYPES:
            return f"{type_name} is not for viewers"
        package, _, name = type_name.partition("/msg/")
        try:
            message_type = getattr(importlib.import_module(f"{package}.msg"), name)
            definition = self.schema_of(type_name)
        except (ImportError, AttributeError, FileNotFoundError, ValueError):
            return f"its type {type_name} is not installed here"
        best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in publishers)
        transient_local = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=READER_DEPTH,
            reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE)
        channel = foxglove.Channel(
            topic, message_encoding="cdr", context=self._context,
            schema=foxglove.Schema(name=type_name, encoding="ros2msg", data=definition.encode()))
        forwarded = _Forwarded(topic, type_name, channel, transient_local,
                               deque(maxlen=KEPT_FOR_LATE_CLIENTS.get(topic, 1)))
        with self._lock:
            self.forwarded[topic] = forwarded
        self._node.create_subscription(message_type, topic, lambda data, f=forwarded: self._on_message(f, data),
                                       qos, raw=True)
        return ""

    def _on_message(self, forwarded: _Forwarded, data: bytes) -> None:
        log_time = time.time_ns()
        with self._lock:
            forwarded.messages += 1
            if forwarded.transient_local:
                forwarded.kept.append((log_time, data))
        forwarded.channel.log(data, log_time=log_time)

    def on_subscribe(self, client_id: int, topic: str) -> None:
        """A client subscribed to ``topic``: send it what a latched topic already said."""
        with self._lock:
            forwarded = self.forwarded.get(topic)
            kept = list(forwarded.kept) if forwarded is not None else []
        for log_time, data in kept:
            forwarded.channel.log(data, log_time=log_time, sink_id=client_id)

    def counts(self) -> dict[str, int]:
        """Messages forwarded so far, per topic."""
        with self._lock:
            return {topic: f.messages for topic, f in self.forwarded.items()}


class _Listener:
    """foxglove ServerListener: latched messages for a new subscriber (the server calls only these two:
    no capability that would make clients publish, set parameters or call services is offered)."""

    def __init__(self, bridge: FoxgloveLive) -> None:
        self.bridge = bridge

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.bridge.on_subscribe(int(client.id), str(channel.topic))

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None
