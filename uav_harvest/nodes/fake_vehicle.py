"""`ros2 run uav_harvest fake_vehicle`: A simulated multicopter behind a flight-controller bridge, for the
telemetry_bridge.

One process per UAV (namespace ``/uav<i>``). It follows the position setpoints and land requests of
the telemetry_bridge with the dynamics of :mod:`uav_harvest.vehicle.fake_vehicle` (speed, first-order
lag, descent, battery drain) and publishes what a PX4/MAVROS bridge would: a PoseStamped (ENU, frame
``map``), a BatteryState and a landed Bool, at ``rate_hz``, with optional position noise and
scheduled telemetry faults (dropout, nan, freeze, jump, off_map) for tests. With ``replay_bag`` it
flies a recorded mission instead: the UAV's positions from the bag's world states, one recorded step
per step of the live mission (read from ``world_state``), landing where the record landed.
"""
from __future__ import annotations

from collections.abc import Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import BatteryState
from std_msgs.msg import Bool, Empty

from uav_harvest.bags.tracks import recorded_mission
from uav_harvest.errors import UserInputError
from uav_harvest.nodes.runtime import run_node, uav_id_from_namespace
from uav_harvest.ros import topics
from uav_harvest.ros.params import declare_node_parameters
from uav_harvest.vehicle.fake_vehicle import FakeVehicle, VehicleConfig, parse_faults

DESCRIPTION = ("A simulated multicopter for the telemetry_bridge: follows setpoints (speed, lag, noise, battery "
               "drain), publishes pose, battery and landed state, injects telemetry faults.")


class FakeVehicleNode(Node):
    def __init__(self) -> None:
        super().__init__("fake_vehicle")
        self.params = params = declare_node_parameters(self, "fake_vehicle")
        from_namespace = uav_id_from_namespace(self.get_namespace())
        uav_id = int(params["uav_id"])
        if uav_id < 0:
            uav_id = from_namespace or 0
        elif from_namespace is not None and from_namespace != uav_id:
            raise UserInputError(f"fake_vehicle: uav_id {uav_id} contradicts the namespace {self.get_namespace()}")
        self.uav_id = uav_id
        try:
            config = VehicleConfig(
                speed_mps=float(params["speed_mps"]), lag_s=float(params["lag_s"]),
                descent_mps=float(params["descent_mps"]), noise_m=float(params["noise_m"]),
                drain_per_s=float(params["drain_per_s"]), jump_m=float(params["jump_m"]),
                faults=parse_faults(str(params["faults"]), "parameter 'faults' of fake_vehicle"),
                seed=int(params["seed"]))
        except ValueError as error:
            raise UserInputError(f"fake_vehicle parameters: {error}") from None
        self.track = None
        if params["replay_bag"]:
            recorded = recorded_mission(str(params["replay_bag"]))
            if uav_id >= len(recorded.tracks):
                raise UserInputError(f"fake_vehicle: {params['replay_bag']} holds {len(recorded.tracks)} UAVs, "
                                     f"not UAV {uav_id}")
            self.track = recorded.tracks[uav_id]
            x, y, z = (float(v) for v in self.track.positions[0])
        else:
            x, y, z = float(params["start_x"]), float(params["start_y"]), float(params["altitude"])
        self.vehicle = FakeVehicle.at(config, x, y, z)

        def topic(name: str) -> str:
            # Relative names resolve in this node's namespace (/uav<i>), like the bridge's uav<i>/<name>.
            return str(params[name]).format(uav=uav_id)

        try:
            self._wire(topic)
        except Exception as error:
            refusal = topics.topic_parameter_error("fake_vehicle", error)
            if refusal is None:
                raise
            raise refusal from None
        self.last_s = self._now()
        self.create_timer(1.0 / float(params["rate_hz"]), self._on_tick)
        source = f"replaying {params['replay_bag']}" if self.track is not None else "following setpoints"
        self.get_logger().info(f"fake_vehicle is up: UAV {uav_id} at ({x:.1f}, {y:.1f}, {z:.1f}) m, {source}, "
                               f"speed {config.speed_mps:g} m/s, noise {config.noise_m:g} m, "
                               f"faults {params['faults'] or 'none'}")

    def _wire(self, topic) -> None:
        """Telemetry publishers; setpoint and land subscriptions, or the world state when replaying."""
        self.pose_pub = self.create_publisher(PoseStamped, topic("pose_topic"), topics.POSE.qos())
        self.battery_pub = self.create_publisher(BatteryState, topic("battery_topic"), topics.BATTERY.qos())
        self.landed_pub = (self.create_publisher(Bool, topic("landed_topic"), topics.LANDED.qos())
                           if self.params["landed_topic"] else None)
        if self.track is None:
            self.create_subscription(PoseStamped, topic("setpoint_topic"), self._on_setpoint, topics.SETPOINT.qos())
            self.create_subscription(Empty, topic("land_topic"), self._on_land, topics.LAND_REQUEST.qos())
        else:
            sim_ns = topics.sim_namespace_of(self.get_namespace(), policy=True)
            self.create_subscription(topics.WORLD_STATE.msg_type, topics.WORLD_STATE.topic(sim_namespace=sim_ns),
                                     self._on_state, topics.WORLD_STATE.qos(depth=1))

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_setpoint(self, message) -> None:
        position = message.pose.position
        self.vehicle.command((position.x, position.y, position.z), self._now())

    def _on_land(self, _message) -> None:
        if not self.vehicle.landing:
            self.get_logger().info(f"UAV {self.uav_id}: landing")
        self.vehicle.land(self._now())

    def _on_state(self, message) -> None:
        if message.done:
            return
        target, land = self.track.target(int(message.step))
        if land:
            self.vehicle.land(self._now())
        else:
            self.vehicle.command(target, self._now())

    def _on_tick(self) -> None:
        now = self._now()
        self.vehicle.step(now - self.last_s)
        self.last_s = now
        report = self.vehicle.report(now)
        stamp = self._stamp(report.stamp_s)
        if report.position is not None:
            pose = PoseStamped()
            pose.header.frame_id = topics.FRAME_ID
            pose.header.stamp = stamp
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = report.position
            pose.pose.orientation.w = 1.0
            self.pose_pub.publish(pose)
            battery = BatteryState(percentage=float(report.battery), present=True)
            battery.header.stamp = stamp
            battery.power_supply_status = BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
            self.battery_pub.publish(battery)
            if self.landed_pub is not None:
                self.landed_pub.publish(Bool(data=report.landed))

    @staticmethod
    def _stamp(seconds: float):
        whole = int(seconds)
        return Time(sec=whole, nanosec=int(round((seconds - whole) * 1e9)) % 1_000_000_000)


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("fake_vehicle", DESCRIPTION, FakeVehicleNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
