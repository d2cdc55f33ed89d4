"""What the world of a mission graph publishes, shared by world_sim and telemetry_bridge.

Both own a mission and publish the same topics in the same way: the latched MissionDescription (and
the static viewer topics), a WorldState per step (with the viewer markers and trajectories, and with
``publish_tf`` the UAVs' TF frames), a Transition per step, the final MissionMetrics and one summary
log line, which
:class:`uav_harvest.ros.graph.MissionGraph` waits for (and, at most once a second while steps come,
a progress line its watchdog follows). So policy, safety_controller, learner and
recorder cannot tell which of the two runs the mission. Stamps: the ``stamp`` a caller gives (world_sim:
mission time, :mod:`uav_harvest.ros.clock`), else the node's clock.
"""
from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from uav_harvest.ros import convert, topics, viewer

#: Default most /markers messages per second (wall clock): a lockstep mission steps a few hundred times a
#: second, far more than a viewer draws, and each MarkerArray (with every trajectory) costs the world
#: node's time on the mission's critical path. A bag holds one frame per step all the same: the recorder
#: draws them itself.
MARKERS_MAX_HZ = 10.0
#: A progress line (``mission <id> at step <n>``) goes out at most this often (wall clock, s), on a step:
#: what ``MissionGraph.wait_done``'s watchdog and the CLI's "interrupted at step N" follow.
PROGRESS_PERIOD_S = 1.0


class MissionOutput:
    """The publishers of one mission graph's world node (``viewer``: also map_grid, map_markers, markers;
    ``publish_tf``: /tf and /tf_static).

    ``markers_max_hz`` limits /markers by wall clock (0 = every state); the first and the final state of a
    mission always go out, so a viewer ends on the true picture.
    """

    def __init__(self, node: Any, sim_namespace: str, viewer_enabled: bool,
                 markers_max_hz: float = MARKERS_MAX_HZ, publish_tf: bool = False) -> None:
        self.node = node
        self.viewer_enabled = viewer_enabled
        self.markers_period_s = 1.0 / markers_max_hz if markers_max_hz > 0 else 0.0
        self.markers_sent = -float("inf")  # monotonic time of the last /markers
        self.static_viewer: dict[str, tuple[Any, Any]] = {}  # map hash -> (OccupancyGrid, MarkerArray)

        def publisher(spec):
            return node.create_publisher(spec.msg_type, spec.topic(sim_namespace=sim_namespace), spec.qos())

        self.mission_pub = publisher(topics.MISSION)
        self.state_pub = publisher(topics.WORLD_STATE)
        self.transition_pub = publisher(topics.TRANSITION)
        self.metrics_pub = publisher(topics.MISSION_METRICS)
        if viewer_enabled:
            self.grid_pub = publisher(topics.MAP_GRID)
            self.map_markers_pub = publisher(topics.MAP_MARKERS)
            self.markers_pub = publisher(topics.MARKERS)
        self.publish_tf = publish_tf
        if publish_tf:
            self.tf_pub = publisher(topics.TF)
            self.tf_static_pub = publisher(topics.TF_STATIC)
        self.track = viewer.MarkerTrack(1.0)
        self.progress_logged = -float("inf")  # monotonic time of the last progress line

    def _now(self, stamp=None):
        return self.node.get_clock().now().to_msg() if stamp is None else stamp

    def publish_mission(self, grid_map, mission_id: str, scenario, *, altitude: float, policy: str,
                        package_version: str, stamp=None) -> None:
        """The mission description (and the static viewer topics and device frames); starts new trajectories."""
        now = self._now(stamp)
        self.mission_pub.publish(convert.mission_description_to_msg(
            grid_map, mission_id, scenario, altitude=altitude, policy=policy, package_version=package_version,
            stamp=now))
        if self.viewer_enabled:
            # The static map is built once per map (a repeating simulator flies it again and again) and
            # re-sent with each mission's stamp, so every mission's bag holds it.
            if grid_map.content_hash not in self.static_viewer:
                self.static_viewer[grid_map.content_hash] = (
                    viewer.occupancy_grid(grid_map),
                    viewer.map_markers(grid_map),
                )
            grid, map_markers = self.static_viewer[grid_map.content_hash]
            grid.header.stamp = grid.info.map_load_time = now
            for marker in map_markers.markers:
                marker.header.stamp = now
            self.grid_pub.publish(grid)
            self.map_markers_pub.publish(map_markers)
            self.markers_pub.publish(viewer.delete_all(now))
        if self.publish_tf:
            self.tf_static_pub.publish(viewer.device_transforms(scenario.device_cells, grid_map.cell_size, now))
        self.track = viewer.MarkerTrack(grid_map.cell_size)
        self.markers_sent = -float("inf")
        self.progress_logged = -float("inf")

    def publish_state(
        self,
        state,
        mission_id: str,
        cell_size: float,
        *,
        altitude: float | Sequence[float],
        done: bool | None = None,
        healthy: Sequence[bool] | None = None,
        stamp=None,
    ):
        """The WorldState of mission 0 of ``state`` (and the TF frames and markers); returns the message."""
        stamp = self._now(stamp)
        message = convert.world_state_to_msg(
            state, 0, mission_id, cell_size, altitude=altitude, done=done, healthy=healthy, stamp=stamp
        )
        self.track.add(message)
        self.state_pub.publish(message)
        if self.publish_tf:
            self.tf_pub.publish(viewer.uav_transforms(message, stamp))
        now = time.monotonic()
        if now - self.progress_logged >= PROGRESS_PERIOD_S:
            self.progress_logged = now
            self.node.get_logger().info(f"mission {mission_id} at step {message.step}")
        if self.viewer_enabled:
            if message.done or now - self.markers_sent >= self.markers_period_s:
                self.markers_sent = now
                self.markers_pub.publish(self.track.frame(message, stamp))
        return message

    def publish_transition(self, result, mission_id: str, before, after) -> None:
        """The Transition from WorldState ``before`` to ``after`` (stamped like ``after``)."""
        self.transition_pub.publish(
            convert.transition_to_msg(result, 0, mission_id, before.step, before, after, after.header.stamp)
        )

    def publish_metrics(self, state, mission_id: str, data_per_uav, replacements, stamp=None):
        """The final MissionMetrics; returns the message."""
        metrics = convert.metrics_to_msg(state, 0, mission_id, data_per_uav, replacements, self._now(stamp))
        self.metrics_pub.publish(metrics)
        return metrics


def mission_summary(mission_id: str, metrics, elapsed_s: float, first_step_s: float, aborted: bool) -> str:
    """The line a finished mission logs (``MissionGraph.wait_done`` parses it)."""
    # The first step also waits for DDS discovery of late-started nodes: reported apart.
    later = (elapsed_s - first_step_s) / max(int(metrics.steps) - 1, 1)
    return (
        f"mission {mission_id} {'aborted' if aborted else 'done'}: {metrics.steps} steps in "
        f"{elapsed_s:.3f} s (first step {1000.0 * first_step_s:.1f} ms, then {1000.0 * later:.2f} ms/step), "
        "collection ratio "
        f"{metrics.collection_ratio:.3f}, all landed {metrics.all_landed}, cral {metrics.cral:.3f}"
    )
