"""Republish a bag on DDS with its recorded timing and QoS, so a past mission looks live to its consumers.

The recorded CDR bytes are published as they are (rclpy's ``Publisher.publish`` takes serialized
``bytes``), one publisher per recorded topic with the QoS the topic was recorded with (the channel's
``offered_qos_profiles``: depth, reliability, durability), so a viewer, the safety controller or the
learner reads a replayed mission exactly as a live one. Message ``i`` goes out at
``start + (t_i - t_0) / rate`` (``t``: the recorded receive times). ``loop`` starts over after the
last message; ``start_paused`` waits for Enter on stdin or a call of the ``/replay/resume`` service
(``std_srvs/srv/Trigger``), which also resumes a replay paused with ``/replay/pause``.
"""
from __future__ import annotations

import importlib
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uav_harvest.bags.layout import locate_bag
from uav_harvest.bags.reader import open_reader
from uav_harvest.bags.schema import is_installed
from uav_harvest.errors import UserInputError

RESUME_SERVICE = "/replay/resume"
PAUSE_SERVICE = "/replay/pause"
#: Longest wait between two looks at the services / stdin while waiting for a message's time.
POLL_S = 0.05


@dataclass
class ReplayOptions:
    rate: float = 1.0
    loop: bool = False
    topics: list[str] | None = None  # None: every recorded topic
    start_paused: bool = False
    linger_s: float = 1.0  # keep the publishers after the last message (transient-local late joiners)
    max_loops: int | None = None  # with loop: stop after this many passes (None: until interrupted)
    read_stdin: bool = True  # Enter resumes a paused replay


@dataclass
class RecordedTopic:
    topic: str
    type_name: str
    qos: Any  # rosbags Qos (first offered profile) or None
    count: int = 0


@dataclass
class ReplayReport:
    messages: int = 0
    loops: int = 0
    topics: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    recorded_s: float = 0.0
    lateness_ms_p50: float = 0.0  # publish time behind schedule (while not paused)
    lateness_ms_p99: float = 0.0
    lateness_ms_max: float = 0.0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def load_bag_messages(path: str | Path,
                      topics: list[str] | None) -> tuple[dict[str, RecordedTopic], list[tuple[int, str, bytes]]]:
    """Recorded topics and every (log time, topic, CDR bytes) in log-time order."""
    layout = locate_bag(path)
    recorded: dict[str, RecordedTopic] = {}
    messages: list[tuple[int, str, bytes]] = []
    try:
        with open_reader(layout) as reader:  # older ros2 bag bags without definitions: the installed ones
            for connection in reader.connections:
                profiles = getattr(connection.ext, "offered_qos_profiles", None) or []
                recorded.setdefault(connection.topic, RecordedTopic(connection.topic, connection.msgtype,
                                                                    profiles[0] if profiles else None))
            if topics is not None:
                unknown = [t for t in topics if t not in recorded]
                if unknown:
                    raise UserInputError(f"{path}: no topic {', '.join(unknown)} in the bag; it holds "
                                         f"{', '.join(sorted(recorded))}")
                recorded = {t: recorded[t] for t in topics}
            uninstalled = [t.type_name for t in recorded.values() if not is_installed(t.type_name)]
            if uninstalled:
                raise UserInputError(f"{path}: message type(s) {', '.join(sorted(set(uninstalled)))} are not installed "
                                     "here, so they cannot be published (choose other --topics)")
            connections = [c for c in reader.connections if c.topic in recorded]
            for connection, timestamp, raw in reader.messages(connections=connections):
                messages.append((int(timestamp), connection.topic, bytes(raw)))
                recorded[connection.topic].count += 1
    except UserInputError:
        raise
    except Exception as error:
        raise UserInputError(f"{path}: cannot read this bag ({type(error).__name__}: {error})") from None
    messages.sort(key=lambda item: item[0])
    if not messages:
        raise UserInputError(f"{path}: no messages to replay")
    return recorded, messages


def qos_profile(recorded_qos: Any):
    """The rclpy QoSProfile of a recorded (rosbags) QoS; reliable, volatile, depth 10 if none was recorded."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # deferred: rclpy

    if recorded_qos is None:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    history = HistoryPolicy.KEEP_ALL if recorded_qos.history.name == "KEEP_ALL" else HistoryPolicy.KEEP_LAST
    reliability = (ReliabilityPolicy.BEST_EFFORT if recorded_qos.reliability.name == "BEST_EFFORT"
                   else ReliabilityPolicy.RELIABLE)
    durability = (DurabilityPolicy.TRANSIENT_LOCAL if recorded_qos.durability.name == "TRANSIENT_LOCAL"
                  else DurabilityPolicy.VOLATILE)
    return QoSProfile(history=history, depth=max(1, int(recorded_qos.depth)), reliability=reliability,
                      durability=durability)


def message_class(type_name: str) -> type:
    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


class BagReplayer:
    """Publishes one bag (see the module docstring). :meth:`run` blocks until done (or Ctrl-C)."""

    def __init__(self, path: str | Path, options: ReplayOptions | None = None, log=print) -> None:
        if options is None:
            options = ReplayOptions()
        if not options.rate > 0:
            raise UserInputError(f"--rate must be > 0, got {options.rate}")
        self.path = Path(path)
        self.options = options
        self.log = log
        self.recorded, self.messages = load_bag_messages(self.path, options.topics)
        self._resume = threading.Event()
        self._paused = options.start_paused

    # --- services -----------------------------------------------------------------------------------
    def _on_resume(self, request, response):
        response.success = True
        response.message = "resumed" if self._paused else "was not paused"
        self._resume.set()
        return response

    def _on_pause(self, request, response):
        response.success = True
        response.message = "paused" if not self._paused else "already paused"
        self._resume.clear()
        self._paused = True
        return response

    def _read_stdin(self) -> None:
        while True:
            line = sys.stdin.readline()
            if not line:  # EOF (no terminal): only the service resumes
                return
            self._resume.set()

    def run(self) -> ReplayReport:
        import rclpy  # deferred: rclpy
        from rclpy.context import Context  # deferred: rclpy
        from rclpy.executors import SingleThreadedExecutor  # deferred: rclpy
        from std_srvs.srv import Trigger  # deferred: std_srvs

        context = Context()
        rclpy.init(context=context)
        node = rclpy.create_node("replay", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        report = ReplayReport(topics={t: 0 for t in self.recorded})
        lateness: list[float] = []
        try:
            publishers = {topic: node.create_publisher(message_class(spec.type_name), topic, qos_profile(spec.qos))
                          for topic, spec in self.recorded.items()}
            node.create_service(Trigger, RESUME_SERVICE, self._on_resume)
            node.create_service(Trigger, PAUSE_SERVICE, self._on_pause)
            if self.options.read_stdin and self.options.start_paused:
                threading.Thread(target=self._read_stdin, name="replay-stdin", daemon=True).start()
            first, last = self.messages[0][0], self.messages[-1][0]
            report.recorded_s = (last - first) / 1e9
            if self._paused:
                self.log(f"replay paused: press Enter or call {RESUME_SERVICE} (std_srvs/srv/Trigger) to start")
                self._wait_resumed(executor)
            started = time.monotonic()
            paused_s = 0.0
            while True:
                origin = time.monotonic()
                for log_time, topic, data in self.messages:
                    due = origin + (log_time - first) / 1e9 / self.options.rate
                    while True:
                        if self._paused:
                            pause_started = time.monotonic()
                            self._wait_resumed(executor)
                            pause = time.monotonic() - pause_started
                            origin, due, paused_s = origin + pause, due + pause, paused_s + pause
                        left = due - time.monotonic()
                        if left <= 0:
                            break
                        executor.spin_once(timeout_sec=min(left, POLL_S))
                    publishers[topic].publish(data)
                    lateness.append(max(0.0, time.monotonic() - due))
                    report.messages += 1
                    report.topics[topic] += 1
                report.loops += 1
                max_loops = self.options.max_loops
                if not self.options.loop or (max_loops is not None and report.loops >= max_loops):
                    break
            report.wall_s = time.monotonic() - started - paused_s  # playing time, pauses excluded
            linger_until = time.monotonic() + self.options.linger_s
            while time.monotonic() < linger_until:
                executor.spin_once(timeout_sec=POLL_S)
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=context)
        if lateness:
            values = np.asarray(lateness) * 1000.0
            report.lateness_ms_p50 = float(np.percentile(values, 50))
            report.lateness_ms_p99 = float(np.percentile(values, 99))
            report.lateness_ms_max = float(values.max())
        return report

    def _wait_resumed(self, executor) -> None:
        while not self._resume.is_set():
            executor.spin_once(timeout_sec=POLL_S)
        self._resume.clear()
        self._paused = False
