"""`ros2 run uav_harvest step_probe`: Notes when each step's world state, action requests and safety decisions
arrive (monotonic clock) and writes them to a file when it stops: what `uav-harvest bench mission` measures.

The graph's stamps are mission time (``uav_harvest.ros.clock``), so the wall time of a step is taken
here: every message is received raw (nothing is deserialized; the step is read from its CDR bytes) and
noted with ``time.monotonic_ns()`` (one clock for every process of the machine). In a composed graph the
probe is one more node of the process; in the per-process graph a process of its own. On shutdown it
writes ``path``: one JSON object ``{"rows": [[kind, step, uav, monotonic_ns, cpu_ns], ...]}`` with kind
``state``, ``request`` or ``decisions`` (uav -1 but for requests) and ``cpu_ns`` the CPU time this process
had used by then (``time.process_time_ns()``: in a composed graph, the whole graph's). With ``uavs`` it says
it is up only once the safety controller's and those UAVs' policies' writers have matched (at most 30 s).
"""
from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path

from rclpy.node import Node

from uav_harvest.files import atomic_write
from uav_harvest.nodes.runtime import run_node
from uav_harvest.ros import topics
from uav_harvest.ros.cdr import cdr_step
from uav_harvest.ros.clock import steady_timer
from uav_harvest.ros.start_gate import MATCH_POLL_S, MatchGate

DESCRIPTION = ("Notes when each step's world state, action requests and safety decisions arrive (monotonic clock) "
               "and writes them to the file 'path' on shutdown (uav-harvest bench mission).")
READER_DEPTH = 1000
#: The longest the probe waits for its writers before it says it is up anyway.
MATCH_WAIT_S = 30.0


class StepProbe(Node):
    def __init__(self) -> None:
        super().__init__("step_probe")
        self.path = Path(str(self.declare_parameter("path", "").value))
        uavs = int(self.declare_parameter("uavs", 0).value)
        sim_ns = topics.sim_namespace_of(self.get_namespace())
        self.rows: list[tuple[str, int, int, int, int]] = []
        self._subscribe(topics.WORLD_STATE, topics.WORLD_STATE.topic(sim_namespace=sim_ns), "state", -1)
        # Up once the writers that exist before world_sim (safety decisions, the requests of ``uavs`` UAVs)
        # have matched: DDS discovery between processes takes up to seconds, and a short mission can end,
        # its writers with it, before a late match.
        self.awaited = {topics.SAFETY_DECISIONS.topic(sim_namespace=sim_ns): self._subscribe(
            topics.SAFETY_DECISIONS, topics.SAFETY_DECISIONS.topic(sim_namespace=sim_ns), "decisions", -1)}
        for uav in range(topics.PRESUBSCRIBED_UAVS):
            topic = topics.action_request_topic(uav, sim_ns)
            subscription = self._subscribe(topics.ACTION_REQUEST, topic, "request", uav)
            if uav < uavs:
                self.awaited[topic] = subscription
        self.up_gate = MatchGate(lambda: ", ".join(topic for topic, subscription in self.awaited.items()
                                                   if subscription.get_publisher_count() < 1),
                                 MATCH_WAIT_S, late="no writer matched on {missing} after {wait_s:g} s")
        # On the steady clock: under use_sim_time the ROS clock stands still until world_sim's first /clock.
        self.up_timer = steady_timer(self, MATCH_POLL_S, self._up_when_matched)

    def _up_when_matched(self) -> None:
        if not self.up_gate.open(self.get_logger().warning):
            return
        self.up_timer.cancel()
        self.get_logger().info(f"step_probe is up: writing {self.path} on shutdown")

    def _subscribe(self, spec, topic: str, kind: str, uav: int):
        return self.create_subscription(
            spec.msg_type, topic,
            lambda data: self.rows.append((kind, cdr_step(data), uav, time.monotonic_ns(), time.process_time_ns())),
            spec.qos(depth=READER_DEPTH), raw=True)

    def destroy_node(self) -> None:
        if str(self.path) not in ("", "."):
            atomic_write(self.path, json.dumps({"rows": self.rows}))
        super().destroy_node()


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("step_probe", DESCRIPTION, StepProbe, argv)


if __name__ == "__main__":
    raise SystemExit(main())
