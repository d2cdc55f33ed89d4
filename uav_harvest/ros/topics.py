"""Every topic and service of the node graph, with its message type and QoS: the one place to look.

Durability choices (why):

* ``LATCHED`` (reliable, transient-local, depth 1): state that a late joiner needs at once, e.g. the
  mission description, the final metrics and the static map for viewers.
* ``STREAM`` (reliable, transient-local, depth 100): the lockstep pipeline (world state -> action
  requests -> safety decisions -> transitions). Transient-local makes the first message of a mission
  reach a node whose reader matched a moment after it was published (start-up races between
  processes); the depth lets a recorder that lags a few steps behind lose nothing. Consumers ignore
  messages whose mission id / step are not current, so replayed history is harmless. Readers choose
  their own depth (:meth:`TopicSpec.qos`): the pipeline nodes only need the newest messages.
* ``VIEWER`` (reliable, transient-local, depth 10): per-step markers for RViz / Foxglove; a viewer
  that joins late draws the current mission at once (volatile viewers match it too), and the recorder
  gets the first steps' markers although it discovers world_sim a moment after they went out.

Simulator namespaces: one mission graph may run under a namespace (``/sim0``, ``/sim1``, ...) so a
learner can pool several simulators. Names below are given for the root graph (``/world_state``);
:meth:`TopicSpec.topic` prefixes the graph's namespace. world_sim, safety_controller and recorder use
their own node namespace; a policy node in ``<sim>/uav<i>`` uses its parent (:func:`sim_namespace_of`).
The learner's weights (:data:`POLICY_WEIGHTS`, ``/learner/policy_weights``) are one root-level topic that
the policies of every simulator read (``root_level``: :meth:`TopicSpec.topic` ignores the namespace).
"""
from __future__ import annotations

import importlib
import re
from dataclasses import dataclass
from typing import Any

from uav_harvest.errors import UserInputError
from uav_harvest.ros import cdr

_INFINITE_DURATION = "\n    sec: 9223372036\n    nsec: 854775807"


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile described without rclpy (the CLI prints it; nodes build the rclpy profile)."""

    name: str
    depth: int
    transient_local: bool
    reliable: bool = True

    def profile(self, depth: int | None = None):
        """The rclpy ``QoSProfile``; ``depth`` overrides the history depth (readers pick their own)."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # deferred: rclpy

        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.depth if depth is None else depth,
            reliability=ReliabilityPolicy.RELIABLE if self.reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if self.transient_local else DurabilityPolicy.VOLATILE,
        )

    def describe(self) -> str:
        """e.g. ``reliable, transient-local, depth 1``."""
        return (f"{'reliable' if self.reliable else 'best-effort'}, "
                f"{'transient-local' if self.transient_local else 'volatile'}, depth {self.depth}")

    def rosbag2_yaml(self) -> str:
        """The ``offered_qos_profiles`` text rosbag2 (Jazzy style) stores per MCAP channel."""
        return (
            f"- history: keep_last\n  depth: {self.depth}\n"
            f"  reliability: {'reliable' if self.reliable else 'best_effort'}\n"
            f"  durability: {'transient_local' if self.transient_local else 'volatile'}\n"
            f"  deadline:{_INFINITE_DURATION}\n  lifespan:{_INFINITE_DURATION}\n"
            f"  liveliness: automatic\n  liveliness_lease_duration:{_INFINITE_DURATION}\n"
            "  avoid_ros_namespace_conventions: false\n"
        )


#: Stamp layouts (:attr:`TopicSpec.stamp`): the first field is a ``std_msgs/Header`` or a
#: ``builtin_interfaces/Time`` (rosgraph_msgs/Clock); or the first field is a sequence whose items begin
#: with a Header (MarkerArray, TFMessage: the first item's stamp).
STAMP_HEADER = cdr.STAMP_HEADER
STAMP_FIRST_ITEM = cdr.STAMP_FIRST_ITEM


LATCHED = QosSpec("latched", depth=1, transient_local=True)
STREAM = QosSpec("stream", depth=100, transient_local=True)
VIEWER = QosSpec("viewer", depth=10, transient_local=True)
#: Telemetry as flight-controller bridges publish it (PX4, MAVROS: best effort). A best-effort reader
#: also matches reliable writers, so the bridge reads every kind of source.
SENSOR = QosSpec("sensor", depth=10, transient_local=False, reliable=False)
#: Setpoints: a stream the flight controller follows (reliable writers match any reader).
SETPOINT_STREAM = QosSpec("setpoint", depth=10, transient_local=False)


@dataclass(frozen=True)
class TopicSpec:
    """A topic: absolute name (a ``{uav}`` placeholder for per-UAV ones), ROS type, QoS, what it holds."""

    name: str
    type_name: str  # pkg/msg/Type
    qos_spec: QosSpec
    description: str
    per_uav: bool = False
    #: True: one topic for every simulator graph (the learner's), never prefixed by a sim namespace.
    root_level: bool = False
    #: True: one topic per IoT device, ``{device}`` in the name.
    per_device: bool = False
    #: Where the message's own stamp is in its CDR bytes (:meth:`stamp_ns`): :data:`STAMP_HEADER`,
    #: :data:`STAMP_FIRST_ITEM` or ``""`` (none).
    stamp: str = STAMP_HEADER

    @property
    def msg_type(self) -> type:
        package, _, name = self.type_name.split("/")
        return getattr(importlib.import_module(f"{package}.msg"), name)

    def qos(self, depth: int | None = None):
        return self.qos_spec.profile(depth)

    def stamp_ns(self, data: bytes) -> int | None:
        """The stamp (ns) a serialized message of this topic carries, read from its CDR bytes; None if none.

        The recorder logs every message at its own stamp, so a bag's timeline is the graph's (mission) time.
        """
        return cdr.stamp_ns(data, self.stamp)

    def topic(self, uav_id: int | None = None, sim_namespace: str = "", device_id: int | None = None) -> str:
        """The absolute topic name in the graph under ``sim_namespace`` (``""`` or ``"/"`` = root)."""
        if self.per_device:
            if device_id is None:
                raise ValueError(f"{self.name} is a per-device topic: give the device id")
            return join_namespace(sim_namespace, self.name.format(device=int(device_id)))
        if self.per_uav:
            if uav_id is None:
                raise ValueError(f"{self.name} is a per-UAV topic: give the UAV id")
            return join_namespace(sim_namespace, self.name.format(uav=int(uav_id)))
        if self.root_level:
            return self.name
        return join_namespace(sim_namespace, self.name)


MISSION = TopicSpec("/mission", "uav_harvest_msgs/msg/MissionDescription", LATCHED,
                    "the current mission: map cells, scenario, versions (world_sim)")
WORLD_STATE = TopicSpec("/world_state", "uav_harvest_msgs/msg/WorldState", STREAM,
                        "state at the start of every step, and the final state with done=true (world_sim)")
ACTION_REQUEST = TopicSpec("/uav{uav}/action_request", "uav_harvest_msgs/msg/ActionRequest", STREAM,
                           "the action a UAV's policy asks for at one step (policy in /uav<i>)", per_uav=True)
SAFETY_DECISIONS = TopicSpec("/safety_decisions", "uav_harvest_msgs/msg/SafetyDecisions", STREAM,
                             "arbitrated actions of all UAVs for one step: all world_sim executes (safety_controller)")
TRANSITION = TopicSpec("/transition", "uav_harvest_msgs/msg/Transition", STREAM,
                       "state, actions, rewards and next state of every step (world_sim)")
MISSION_METRICS = TopicSpec("/mission_metrics", "uav_harvest_msgs/msg/MissionMetrics", LATCHED,
                            "final metrics of the last finished mission (world_sim)")
MAP_GRID = TopicSpec("/map_grid", "nav_msgs/msg/OccupancyGrid", LATCHED,
                     "the map as one occupancy grid: free 0, landing 10, small 50, NFZ 70, tall 100 (world_sim)")
MAP_MARKERS = TopicSpec("/map_markers", "visualization_msgs/msg/MarkerArray", LATCHED,
                        "static 3-D map: buildings, no-fly zones, landing zone (world_sim)", stamp=STAMP_FIRST_ITEM)
MARKERS = TopicSpec("/markers", "visualization_msgs/msg/MarkerArray", VIEWER,
                    "UAVs, devices (size/colour by data left) and trajectories: live at most markers_max_hz per "
                    "second and the first and final state of a mission (world_sim); in a bag one per step "
                    "(the recorder draws them)", stamp=STAMP_FIRST_ITEM)
CLOCK = TopicSpec("/clock", "rosgraph_msgs/msg/Clock", QosSpec("clock", depth=100, transient_local=True),
                  "mission time: step t at t * step_duration_s (lockstep) or the wall since the mission start "
                  "(realtime); nodes with use_sim_time read it (world_sim)")
TF = TopicSpec("/tf", "tf2_msgs/msg/TFMessage", STREAM,
               "map -> uav<i>/base_link of every UAV, each step (world_sim)", stamp=STAMP_FIRST_ITEM)
TF_STATIC = TopicSpec("/tf_static", "tf2_msgs/msg/TFMessage", LATCHED,
                      "map -> device<k> of every IoT device of the mission (world_sim)", stamp=STAMP_FIRST_ITEM)

# Telemetry of real (or fake) vehicles around the telemetry_bridge, which replaces world_sim. The
# names are the bridge's and fake_vehicle's default topic parameters, relative to /uav<i>
# (``pose`` -> /uav<i>/pose), so a flight-controller bridge's own names are one parameter away.
POSE = TopicSpec("/uav{uav}/pose", "geometry_msgs/msg/PoseStamped", SENSOR,
                 "the UAV's pose, ENU metres in frame map (flight-controller bridge or fake_vehicle; read by "
                 "telemetry_bridge)", per_uav=True)
BATTERY = TopicSpec("/uav{uav}/battery", "sensor_msgs/msg/BatteryState", SENSOR,
                    "battery state, percentage 0..1 (flight-controller bridge or fake_vehicle; telemetry_bridge "
                    "turns it into flight time)", per_uav=True)
LANDED = TopicSpec("/uav{uav}/landed", "std_msgs/msg/Bool", SENSOR,
                   "optional: true once the vehicle is on the ground (fake_vehicle, or a relay of the flight "
                   "controller's land detector)", per_uav=True, stamp="")
SETPOINT = TopicSpec("/uav{uav}/setpoint", "geometry_msgs/msg/PoseStamped", SETPOINT_STREAM,
                     "position setpoint: the target cell's centre at the flying altitude, streamed while the UAV "
                     "flies (telemetry_bridge)", per_uav=True)
LAND_REQUEST = TopicSpec("/uav{uav}/land", "std_msgs/msg/Empty", LATCHED,
                         "land where you are: the executed land action, or the end of the UAV's mission "
                         "(telemetry_bridge)", per_uav=True, stamp="")
DEVICE_REPORT = TopicSpec("/device{device}/report", "uav_harvest_msgs/msg/DeviceReport", SENSOR,
                          "optional: an IoT device's own report of its remaining data (read by telemetry_bridge; "
                          "without reports it estimates)", per_device=True)
#: Topics between telemetry_bridge and the vehicles (in a telemetry graph's bag; a simulated mission has none).
TELEMETRY_TOPICS: tuple[TopicSpec, ...] = (POSE, BATTERY, LANDED, SETPOINT, LAND_REQUEST, DEVICE_REPORT)

# What the nodes report on the way, for every node of the domain (not per simulator namespace). Recorded at
# their arrival on the recorder's clock (stamp ""): rcl stamps /rosout with the wall clock, and a node that is
# not on the simulated clock stamps its diagnostics so too, which would stretch a simulated bag's timeline.
DIAGNOSTICS = TopicSpec("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", QosSpec("diagnostics", depth=10,
                                                                                      transient_local=False),
                        "every node's health (diagnostic_msgs), at least once a second", root_level=True, stamp="")
ROSOUT = TopicSpec("/rosout", "rcl_interfaces/msg/Log", QosSpec("rosout", depth=1000, transient_local=True),
                   "every node's log lines (rcl)", root_level=True, stamp="")
#: The recorder's log topics (recorder parameter ``record_logs``).
LOG_TOPICS: tuple[TopicSpec, ...] = (DIAGNOSTICS, ROSOUT)

#: Every topic, in the order of the mission pipeline, then mission time and TF, then the viewer topics.
TOPICS: tuple[TopicSpec, ...] = (MISSION, WORLD_STATE, ACTION_REQUEST, SAFETY_DECISIONS, TRANSITION,
                                 MISSION_METRICS, CLOCK, TF, TF_STATIC, MAP_GRID, MAP_MARKERS, MARKERS)
#: What the recorder subscribes to and writes as it comes: all of them but /markers, which it draws itself
#: from every world state (one viewer frame per step, whatever the live rate limit; recorder parameter
#: ``viewer_frames``).
RECORDED: tuple[TopicSpec, ...] = tuple(spec for spec in TOPICS if spec is not MARKERS)

# The learner serves every simulator graph at once, so its weights live at the root, whatever the
# sim namespace of a reader. Latched: a policy node that starts late gets the current version at
# once. Not recorded (a few MB per version; the run folder keeps the checkpoints).
POLICY_WEIGHTS = TopicSpec("/learner/policy_weights", "uav_harvest_msgs/msg/PolicyWeights", LATCHED,
                           "the shared Q-network as safetensors bytes, a new version every publish_every "
                           "updates (learner; for readers that train)", root_level=True)
#: The same versions as ONNX policy files (``PolicyWeights.format`` ``onnx``: float32, with the policy file's
#: metadata), what a dqn policy node flies without torch; the safetensors topic stays for readers that train.
POLICY_WEIGHTS_ONNX = TopicSpec("/learner/policy_weights_onnx", "uav_harvest_msgs/msg/PolicyWeights", LATCHED,
                                "the same versions as ONNX policy files (format onnx), what every dqn policy "
                                "node flies, without torch (learner)", root_level=True)
#: Topics of the learner, beside the mission graphs.
#: Updates the learner still owes to the transitions of one simulator (published per simulator
#: namespace, on every change); a world_sim with ``learner_backlog_limit`` > 0 holds its next step while
#: its own backlog is above the limit. Backpressure per simulator keeps the paper's one update per
#: mission step however fast the simulators are, and shares the learner fairly between them.
LEARNER_BACKLOG = TopicSpec(
    "/learner_backlog",
    "std_msgs/msg/UInt32",
    QosSpec("backlog", depth=1, transient_local=True),
    "updates the learner owes to this simulator's transitions (learner; world_sim with "
    "learner_backlog_limit waits on it)",
    stamp="",
)
LEARNER_TOPICS: tuple[TopicSpec, ...] = (POLICY_WEIGHTS, POLICY_WEIGHTS_ONNX, LEARNER_BACKLOG)


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    type_name: str  # pkg/srv/Type
    description: str

    def topic(self, sim_namespace: str = "") -> str:
        return join_namespace(sim_namespace, self.name)

    @property
    def srv_type(self) -> type:
        package, _, name = self.type_name.split("/")
        return getattr(importlib.import_module(f"{package}.srv"), name)


START_MISSION = ServiceSpec(
    "/start_mission", "uav_harvest_msgs/srv/StartMission", "start a new mission, fixed or sampled (world_sim)"
)
SERVICES: tuple[ServiceSpec, ...] = (START_MISSION,)

#: Frame of every pose and marker (REP-103 ENU, metres).
FRAME_ID = "map"


def uav_frame(uav_id: int) -> str:
    """TF frame of UAV ``uav_id`` (child of :data:`FRAME_ID` on /tf): ``uav<i>/base_link``."""
    return f"uav{int(uav_id)}/base_link"


def device_frame(device_id: int) -> str:
    """TF frame of IoT device ``device_id`` (a static child of :data:`FRAME_ID` on /tf_static): ``device<k>``."""
    return f"device{int(device_id)}"


#: Per-UAV topics the safety controller and the recorder subscribe to at start-up, so DDS discovery is
#: done before the first mission (later UAV ids are subscribed to when a mission needs them).
PRESUBSCRIBED_UAVS = 8


def join_namespace(namespace: str, name: str) -> str:
    """``join_namespace('/sim0', '/world_state') == '/sim0/world_state'``; root namespace = unchanged."""
    namespace = namespace.rstrip("/")
    return f"{namespace}{name}" if namespace else name


def sim_namespace_of(node_namespace: str, policy: bool = False) -> str:
    """The mission graph's namespace seen from a node: its own, or for a policy in ``.../uav<i>`` the parent."""
    namespace = node_namespace.rstrip("/")
    if policy:
        match = re.fullmatch(r"(.*)/uav\d+", namespace)
        if match:
            namespace = match.group(1)
    return namespace


def action_request_topic(uav_id: int, sim_namespace: str = "") -> str:
    return ACTION_REQUEST.topic(uav_id, sim_namespace)


def vehicle_topic(name: str, uav_id: int) -> str:
    """A telemetry topic parameter as the bridge subscribes to it: relative names live under
    ``uav<i>/`` (resolved in the bridge's namespace), absolute ones may hold ``{uav}``."""
    if name.startswith("/"):
        return name.format(uav=int(uav_id))
    return f"uav{int(uav_id)}/{name}"


def topic_parameter_error(node: str, error: Exception):
    """The UserInputError for a malformed topic parameter (rclpy's Invalid*NameException, a bad
    ``{placeholder}``), or None if ``error`` is something else."""

    if "Invalid" not in type(error).__name__ and not isinstance(error, (KeyError, ValueError, IndexError)):
        return None
    first_line = (str(error).splitlines() or [""])[0]
    return UserInputError(f"{node}: bad topic parameter ({type(error).__name__}): {first_line}")


def default_vehicle_topic(spec: TopicSpec) -> str:
    """``/uav{uav}/pose`` -> ``pose``: the default of a topic parameter."""
    return spec.name.split("/", 2)[2]


def topic_table() -> list[dict[str, Any]]:
    """Rows (name, type, qos, namespace, description) for docs and ``--help`` texts."""
    rows = [
        {
            "name": t.name.replace("{uav}", "<i>").replace("{device}", "<k>"),
            "type": t.type_name,
            "qos": t.qos_spec.describe(),
            "namespace": "/uav<i>" if t.per_uav else "/device<k>" if t.per_device else "/",
            "description": t.description,
        }
        for t in (*TOPICS, *TELEMETRY_TOPICS)
    ]
    rows += [
        {
            "name": t.name,
            "type": t.type_name,
            "qos": t.qos_spec.describe(),
            "namespace": "(root only)",
            "description": t.description,
        }
        for t in LEARNER_TOPICS
    ]
    rows += [
        {"name": s.name, "type": s.type_name, "qos": "service", "namespace": "/", "description": s.description}
        for s in SERVICES
    ]
    return rows
