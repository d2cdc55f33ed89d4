"""Node parameters: one table per node (name, type, default, description, choices, bounds, settable).

The tables are plain Python (no rclpy), so the CLI can validate a params file before it starts any
process (:mod:`uav_harvest.ros.params_file`); a node declares its table with
:func:`uav_harvest.ros.params.declare_node_parameters`. :meth:`ParamSpec.coerce` is the one check of a
value, wherever it comes from (params file, ``-p``, ``ros2 param set``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from uav_harvest.errors import UserInputError

ParamValue = bool | int | float | str


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its type is the type of ``default``."""

    name: str
    default: ParamValue
    description: str
    choices: tuple[str, ...] = ()
    minimum: float | None = None
    #: True: the minimum itself is not allowed.
    exclusive_minimum: bool = False
    maximum: float | None = None
    #: True: the maximum itself is not allowed.
    exclusive_maximum: bool = False
    #: True: a change at run time (``ros2 param set``) is honoured; False: read-only, taken at start.
    dynamic: bool = False

    @property
    def kind(self) -> str:
        return {bool: "bool", int: "integer", float: "double", str: "string"}[type(self.default)]

    def coerce(self, value: Any, node: str) -> ParamValue:
        """``value`` as this parameter's type, or UserInputError naming the node and the parameter."""
        where = f"parameter '{self.name}' of {node}"
        expected = type(self.default)
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)  # `-p rate_hz:=5` arrives as an integer
        if type(value) is not expected:
            raise UserInputError(f"{where}: expected a {self.kind}, got {value!r} ({type(value).__name__})")
        if isinstance(value, float) and not math.isfinite(value):
            raise UserInputError(f"{where}: expected a finite number, got {value!r}")
        if self.choices and value not in self.choices:
            raise UserInputError(f"{where}: {value!r} is not one of {', '.join(self.choices)}")
        if self.minimum is not None and (value < self.minimum or (self.exclusive_minimum and value == self.minimum)):
            relation = ">" if self.exclusive_minimum else ">="
            raise UserInputError(f"{where}: must be {relation} {self.minimum:g}, got {value!r}")
        if self.maximum is not None and (value > self.maximum or (self.exclusive_maximum and value == self.maximum)):
            relation = "<" if self.exclusive_maximum else "<="
            raise UserInputError(f"{where}: must be {relation} {self.maximum:g}, got {value!r}")
        return value

    def constraints(self) -> str:
        """The constraints in words (``ros2 param describe`` shows them): choices, bounds, read-only."""
        parts = []
        if self.choices:
            parts.append(f"one of {', '.join(self.choices)}")
        if self.minimum is not None:
            parts.append(f"{'>' if self.exclusive_minimum else '>='} {self.minimum:g}")
        if self.maximum is not None:
            parts.append(f"{'<' if self.exclusive_maximum else '<='} {self.maximum:g}")
        parts.append("can be changed at run time" if self.dynamic else "read-only: taken at start (restart to change)")
        return "; ".join(parts)


WORLD_SIM = (
    ParamSpec("map", "manhattan32", "bundled map name or path of a .yaml/.txt/.png map file"),
    ParamSpec(
        "seed", 1, "scenario seed of the autostart mission (keys the fading too); 0 = a fresh random seed", minimum=0
    ),
    ParamSpec("uavs", 0, "number of UAVs; 0 = sampled from the map's range", minimum=0),
    ParamSpec("devices", 0, "number of IoT devices; 0 = sampled from the map's range", minimum=0),
    ParamSpec("data", 0.0, "initial data per device; 0 = sampled per device from the map's range", minimum=0.0),
    ParamSpec("flight_time", 0, "flight time per UAV in steps; 0 = sampled per UAV from the map's range", minimum=0),
    ParamSpec(
        "mode",
        "lockstep",
        "lockstep: step as soon as the safety decisions arrive; realtime: one step per 1/rate_hz",
        choices=("lockstep", "realtime"),
    ),
    ParamSpec("rate_hz", 2.0, "steps per second in realtime mode", minimum=0.0, exclusive_minimum=True),
    ParamSpec(
        "step_duration_s",
        2.0,
        "mission time of one step (the paper's time slot): lockstep stamps step t and /clock at t * this; "
        "realtime mission time follows the wall clock instead",
        minimum=0.0,
        exclusive_minimum=True,
    ),
    ParamSpec("autostart", True, "start a mission (from the parameters above) when the node starts"),
    ParamSpec(
        "start_after_readers",
        0,
        "step 0 of the first mission waits until /world_state has this many matched readers and "
        "/safety_decisions a writer (DDS discovery between processes takes up to seconds: a reader that "
        "matches late meets a mission already under way); 0 = start at once. The mission graph sets it to "
        "every reader it starts",
        minimum=0,
    ),
    ParamSpec(
        "start_wait_s", 30.0, "the longest start_after_readers holds the first mission; then it starts anyway, "
        "with a warning naming what is missing", minimum=0.0,
    ),
    ParamSpec(
        "mission_timeout_s", 0.0, "end a mission that runs longer than this (wall clock); 0 = never", minimum=0.0
    ),
    ParamSpec("policy", "", "label of the policy flying the mission, stored in the MissionDescription and bags"),
    ParamSpec("publish_viewer", True, "publish the RViz/Foxglove topics (map_grid, map_markers, markers)"),
    ParamSpec(
        "markers_max_hz",
        10.0,
        "most /markers per second (wall clock; the first and final state of a mission always); 0 = every state",
        minimum=0.0,
        dynamic=True,
    ),
    ParamSpec(
        "learner_backlog_limit",
        0,
        "training: hold each step while the learner owes more than this many "
        "updates to this simulator's transitions (<sim>/learner_backlog); 0 = never wait",
        minimum=0,
    ),
    ParamSpec(
        "repeat",
        False,
        "start the next mission as soon as one ends (training): the same parameters, "
        "the scenario seed derived from seed and the mission count (fresh if seed is 0)",
        dynamic=True,
    ),
)

SAFETY_CONTROLLER = (
    ParamSpec(
        "timeout_s",
        1.0,
        "how long to wait for a UAV's action request before it hovers (reason timeout)",
        minimum=0.0,
        exclusive_minimum=True,
        dynamic=True,
    ),
    ParamSpec(
        "first_step_timeout_s",
        30.0,
        "the same wait for step 0 of a mission, 0 = timeout_s: the policy nodes build their networks and "
        "find the graph when a mission starts, which takes seconds on a loaded machine (a short wait "
        "there makes the first step hover and the mission unrepeatable)",
        minimum=0.0,
        dynamic=True,
    ),
    ParamSpec(
        "return_reserve",
        -1,
        "low-battery return (not in the paper): a UAV whose flight time left is at most "
        "its way home + 1 + return_reserve steps is flown home and lands (reason "
        "low_battery); -1 = off, as in the paper",
        minimum=-1,
        dynamic=True,
    ),
)

POLICY = (
    ParamSpec("uav_id", -1, "the UAV this policy flies; -1 = from the namespace /uav<i>", minimum=-1),
    ParamSpec(
        "kind",
        "random",
        "policy: dqn (learned Q-network), greedy (shortest-path baseline), random or "
        "adversarial (deliberately unsafe requests, for safety tests)",
        choices=("dqn", "greedy", "random", "adversarial"),
    ),
    ParamSpec(
        "checkpoint",
        "",
        "kind dqn: a .safetensors policy file, a .pt training checkpoint or a training "
        "run folder; '' = the policy shipped for the map (unless wait_for_weights)",
    ),
    ParamSpec(
        "seed",
        0,
        "seed of the random policy and of the dqn softmax exploration (mixed with the mission "
        "seed, the UAV id and the step)",
        minimum=0,
    ),
    ParamSpec(
        "map",
        "manhattan32",
        "kind dqn: the map the policy flies (bundled name or map file); a checkpoint "
        "or weights for another map are refused",
    ),
    ParamSpec(
        "wait_for_weights",
        False,
        "kind dqn: take the weights from the learner "
        "(/learner/policy_weights); without a checkpoint, answer nothing "
        "until the first version arrives",
    ),
    ParamSpec(
        "softmax_temperature",
        0.0,
        "kind dqn: 0 = greedy (evaluation); > 0 = softmax exploration at this temperature (training, the paper's 0.1)",
        minimum=0.0,
        dynamic=True,
    ),
    ParamSpec(
        "precision",
        "int8_block",
        "kind dqn with a checkpoint or the shipped policy: int8_block (int8 "
        "weights and activations of the first dense layer in blocks of 128 inputs: "
        "twice as fast as fp32), int8_first (int8 weights of the first dense layer "
        "per output, activations per call), fp32 (as trained) or int8 (every dense "
        "layer: flips more greedy actions of trained weights); checked at loading "
        "on probe decisions, fp32 below 99.5 % agreement; uav-harvest bench "
        "policy; learner weights always run in float32",
        choices=("fp32", "int8", "int8_first", "int8_block"),
    ),
    ParamSpec(
        "request_readers",
        0,
        "read /world_state only once /uav<i>/action_request has this many matched readers (the safety "
        "controller, a recorder, a step probe): world_sim's held start counts this node's /world_state "
        "reader, so step 0 waits for them, and a late match cannot lose the first requests; 0 = at once. "
        "The mission graph sets it",
        minimum=0,
    ),
    ParamSpec(
        "request_wait_s", 30.0, "the longest request_readers holds; then the node reads /world_state anyway, "
        "with a warning", minimum=0.0,
    ),
)

RECORDER = (
    ParamSpec(
        "path",
        "bags",
        "directory of the bags (one rosbag2 directory <mission_id>/ with metadata.yaml and an MCAP file per mission)",
    ),
    ParamSpec("chunk_size", 65536, "bytes of messages per MCAP chunk; a full chunk is written at once", minimum=1024),
    ParamSpec(
        "flush_period_s",
        1.0,
        "write the open chunk and flush the bag this often (bounds what a crash loses)",
        minimum=0.0,
        exclusive_minimum=True,
    ),
    ParamSpec(
        "min_free_mb", 64.0, "refuse to start (and to open a bag) with less free space than this (MB)", minimum=0.0
    ),
    ParamSpec("fsync", False, "also fsync after each flush (survives power loss, not only a crashed process)"),
    ParamSpec(
        "viewer_frames",
        True,
        "draw /markers into the bag from every world state (one viewer frame per step, whatever the live "
        "markers_max_hz); false: record the live /markers as they come",
    ),
    ParamSpec(
        "record_logs",
        True,
        "also record /diagnostics and /rosout (every node's health and log lines); false: the mission's topics "
        "only",
    ),
)

LEARNER = (
    ParamSpec("map", "manhattan32", "bundled map name or map file the shared Q-network is trained on"),
    ParamSpec(
        "sims",
        "",
        "simulator namespaces whose /transition it pools, comma-separated (e.g. /sim0,/sim1); "
        "'' = the root graph, or none when sim_pattern is set",
    ),
    ParamSpec(
        "wait_for_sims",
        True,
        "start learning only once every simulator listed in 'sims' has sent a "
        "transition (with backpressure the others wait; DDS discovery of a "
        "late simulator can take seconds)",
    ),
    ParamSpec(
        "sim_pattern",
        "",
        "also pool every namespace (regex, e.g. /sim[0-9]+) that has a /transition "
        "topic, discovered while running; '' = off",
    ),
    ParamSpec("config", "", "learning config YAML; '' = the bundled config/learning.yaml"),
    ParamSpec("out", "", "run folder: checkpoint_last.pt, policy_last.safetensors, learner.json; '' = none"),
    ParamSpec("resume", False, "continue the run in out from its checkpoint_last.pt"),
    ParamSpec("seed", 0, "run seed: initial weights, minibatch sampling, pre-fill scenarios", minimum=0),
    ParamSpec(
        "prefill",
        -1,
        "random-action transitions pre-filled in-process before learning; -1 = the config's replay_prefill",
        minimum=-1,
    ),
    ParamSpec("updates_per_transition", 1, "gradient updates per received mission step (1 = the paper)", minimum=0),
    ParamSpec("publish_every", 100, "updates between two weight versions on /learner/policy_weights", minimum=1),
    ParamSpec(
        "checkpoint_every",
        0,
        "updates between checkpoints (also on shutdown); 0 = the config's checkpoint_every",
        minimum=0,
    ),
    ParamSpec(
        "max_updates",
        0,
        "stop learning after this many updates in total (checkpoint, final version); 0 = never",
        minimum=0,
    ),
    ParamSpec("device", "cpu", "torch device of the networks (cpu, cuda, cuda:1, ...)"),
    ParamSpec("threads", 0, "torch CPU threads; 0 = torch's choice", minimum=0),
    ParamSpec(
        "log_every_s",
        5.0,
        "seconds between status lines (updates, transitions per sim, rates)",
        minimum=0.0,
        exclusive_minimum=True,
        dynamic=True,
    ),
)


def _world_sim_spec(name: str) -> ParamSpec:
    return next(spec for spec in WORLD_SIM if spec.name == name)


# Topic parameters of the vehicle side (telemetry_bridge and fake_vehicle share the defaults).
_VEHICLE_TOPICS = (
    ParamSpec(
        "pose_topic",
        "pose",
        "geometry_msgs/PoseStamped of the UAV, ENU metres in the map frame; relative "
        "names live under uav<i>/, absolute ones may contain {uav}",
    ),
    ParamSpec("battery_topic", "battery", "sensor_msgs/BatteryState of the UAV (same naming)"),
    ParamSpec("landed_topic", "landed", "std_msgs/Bool, true on the ground (same naming; '' = none)"),
    ParamSpec("setpoint_topic", "setpoint", "geometry_msgs/PoseStamped position setpoints (same naming)"),
    ParamSpec("land_topic", "land", "std_msgs/Empty land requests (same naming)"),
)

TELEMETRY_BRIDGE = (
    *(_world_sim_spec(name) for name in ("map", "seed", "uavs", "devices", "data", "flight_time")),
    ParamSpec(
        "scenario_file",
        "",
        "JSON or YAML scenario (start_cells, flight_time, device_cells, device_data, seed) "
        "to fly instead of sampling one; '' = sampled from the parameters above",
    ),
    *(_world_sim_spec(name) for name in ("policy", "publish_viewer", "mission_timeout_s")),
    *_VEHICLE_TOPICS,
    ParamSpec(
        "device_report_topic",
        "device{device}/report",
        "uav_harvest_msgs/DeviceReport of each device ({device} = id; '' = no device reports: estimate)",
    ),
    ParamSpec(
        "max_speed_mps",
        15.0,
        "a pose further from the last valid one than this speed allows is a jump (unhealthy)",
        minimum=0.0,
        exclusive_minimum=True,
    ),
    ParamSpec("jump_slack_m", 2.0, "distance always allowed between two poses (position noise)", minimum=0.0),
    ParamSpec(
        "stale_after_s",
        1.0,
        "no fresh valid pose for this long: unhealthy (a repeated stamp is not fresh)",
        minimum=0.0,
        exclusive_minimum=True,
    ),
    ParamSpec(
        "recover_after_s", 0.5, "valid poses needed for this long before an unhealthy UAV is healthy again", minimum=0.0
    ),
    ParamSpec(
        "snap_hysteresis",
        0.2,
        "fraction of a cell: a UAV changes cell once within 0.5 - this of the new cell's centre (Chebyshev)",
        minimum=0.0,
        maximum=0.5,
        exclusive_maximum=True,
    ),
    ParamSpec(
        "arrival_tolerance_m",
        2.0,
        "horizontal distance to the target centre that counts as arrived",
        minimum=0.0,
        exclusive_minimum=True,
    ),
    ParamSpec(
        "altitude_tolerance_m",
        1.0,
        "vertical distance to the mission altitude that counts as airborne at it: a UAV below has not arrived, "
        "and one never seen there is not ready (held, never booked landed)",
        minimum=0.0,
        exclusive_minimum=True,
    ),
    ParamSpec(
        "min_step_s",
        2.0,
        "a step lasts at least this long (on real drones the time the channel model "
        "gives one step); 0 = as soon as every UAV arrived",
        minimum=0.0,
    ),
    ParamSpec(
        "step_timeout_s",
        10.0,
        "a step ends after this long even if a UAV has not arrived",
        minimum=0.0,
        exclusive_minimum=True,
    ),
    ParamSpec(
        "start_timeout_s",
        30.0,
        "wait this long for every UAV's first valid pose; UAVs still without one "
        "start unhealthy at their scenario start cell",
        minimum=0.0,
    ),
    *(_world_sim_spec(name) for name in ("start_after_readers", "start_wait_s")),
    ParamSpec(
        "setpoint_rate_hz",
        10.0,
        "setpoints are re-sent this often while a UAV flies (offboard modes need a stream)",
        minimum=0.0,
        exclusive_minimum=True,
    ),
    ParamSpec(
        "full_flight_time_s",
        1200.0,
        "battery conversion: flight time on a full battery",
        minimum=0.0,
        exclusive_minimum=True,
    ),
    ParamSpec(
        "battery_reserve",
        0.15,
        "battery conversion: fraction kept back for landing, never offered to the mission",
        minimum=0.0,
        maximum=1.0,
        exclusive_maximum=True,
    ),
    ParamSpec(
        "step_duration_s",
        2.0,
        "battery conversion: seconds one mission step takes on the vehicle",
        minimum=0.0,
        exclusive_minimum=True,
    ),
)

FAKE_VEHICLE = (
    ParamSpec("uav_id", -1, "the UAV this vehicle is; -1 = from the namespace /uav<i>", minimum=-1),
    ParamSpec("start_x", 0.0, "start position east (m, map frame); the vehicle starts hovering there"),
    ParamSpec("start_y", 0.0, "start position north (m, map frame)"),
    ParamSpec("altitude", 10.0, "start altitude (m); 0 = on the ground, it takes off for the mission", minimum=0.0),
    ParamSpec("speed_mps", 5.0, "horizontal and climb speed towards the setpoint", minimum=0.0, exclusive_minimum=True),
    ParamSpec("lag_s", 0.0, "time constant of the first-order lag of the velocity (0 = none)", minimum=0.0),
    ParamSpec("descent_mps", 2.0, "landing descent speed", minimum=0.0, exclusive_minimum=True),
    ParamSpec("noise_m", 0.0, "standard deviation of the reported position, east and north (m)", minimum=0.0),
    ParamSpec("drain_per_s", 1.0 / 1200.0, "battery fraction used per second airborne", minimum=0.0),
    ParamSpec(
        "faults",
        "",
        "telemetry faults kind@start+duration[,...] in seconds after the first setpoint; kinds "
        "dropout, nan, freeze, jump, off_map",
    ),
    ParamSpec("jump_m", 50.0, "displacement east of a jump fault (m)"),
    ParamSpec("seed", 0, "seed of the position noise", minimum=0),
    ParamSpec("rate_hz", 20.0, "pose, battery and landed publishing rate", minimum=0.0, exclusive_minimum=True),
    ParamSpec(
        "replay_bag",
        "",
        "fly a recorded mission instead of the setpoints: the UAV's positions from this "
        "bag's world states, one recorded step per live mission step ('' = setpoints)",
    ),
    *_VEHICLE_TOPICS,
)

MAVLINK_VEHICLE = (
    ParamSpec("uav_id", -1, "the UAV this vehicle is; -1 = from the namespace /uav<i>", minimum=-1),
    ParamSpec("url", "udpin:127.0.0.1:14540",
              "MAVLink connection: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or "
              "serial:DEVICE[:BAUD]; a host off this machine needs UAV_HARVEST_NETWORK=1"),
    ParamSpec("target_system", 0, "system id of the autopilot; 0 = the first autopilot heartbeat's", minimum=0,
              maximum=255),
    ParamSpec("target_component", 0, "component id of the autopilot; 0 = that heartbeat's", minimum=0, maximum=255),
    ParamSpec("source_system", 255, "our own system id (a ground station's)", minimum=1, maximum=255),
    ParamSpec("source_component", 190, "our own component id (190 = MAV_COMP_ID_MISSIONPLANNER)", minimum=1,
              maximum=255),
    ParamSpec("origin_east", 0.0, "where the vehicle's local NED origin (EKF origin) lies in the map frame: east (m)"),
    ParamSpec("origin_north", 0.0, "the same, north (m)"),
    ParamSpec("origin_up", 0.0, "the same, up (m)"),
    ParamSpec("setpoint_rate_hz", 10.0, "SET_POSITION_TARGET_LOCAL_NED stream rate (>= 2 Hz)", minimum=2.0),
    ParamSpec("stream_before_s", 1.0, "setpoints streamed this long before the switch to OFFBOARD / GUIDED",
              minimum=0.0),
    ParamSpec("link_timeout_s", 3.0, "no autopilot heartbeat for this long: link lost (the UAV leaves the mission)",
              minimum=0.0, exclusive_minimum=True),
    ParamSpec("command_timeout_s", 1.0, "a command without COMMAND_ACK for this long is sent again", minimum=0.0,
              exclusive_minimum=True),
    ParamSpec("command_retries", 3, "resends of an unanswered command before it counts as refused", minimum=0),
    ParamSpec("low_battery", 0.2, "leaving OFFBOARD / GUIDED at or below this charge is the low-battery failsafe",
              minimum=0.0),
    ParamSpec("mission_silence_s", 5.0, "no setpoint from the bridge for this long while flying: land", minimum=0.0,
              exclusive_minimum=True),
    ParamSpec("rate_hz", 50.0, "how often the MAVLink connection is read and the pose published", minimum=0.0,
              exclusive_minimum=True),
    *_VEHICLE_TOPICS,
)

NODE_PARAMETERS: dict[str, tuple[ParamSpec, ...]] = {
    "world_sim": WORLD_SIM,
    "safety_controller": SAFETY_CONTROLLER,
    "policy": POLICY,
    "recorder": RECORDER,
    "learner": LEARNER,
    "telemetry_bridge": TELEMETRY_BRIDGE,
    "fake_vehicle": FAKE_VEHICLE,
    "mavlink_vehicle": MAVLINK_VEHICLE,
}

#: Declared by rclpy itself on every node, or handled by rcl (QoS overrides): never "unknown".
_BUILTIN = ("use_sim_time", "start_type_description_service")
_BUILTIN_PREFIXES = ("qos_overrides.",)


def is_builtin(name: str) -> bool:
    return name in _BUILTIN or name.startswith(_BUILTIN_PREFIXES)


def unknown_parameter_error(node: str, unknown: list[str], where: str = "") -> UserInputError:
    specs = NODE_PARAMETERS[node]
    valid = ", ".join(spec.name for spec in specs) or "(none)"
    names = ", ".join(repr(name) for name in sorted(unknown))
    prefix = f"{where}: " if where else ""
    plural = "s" if len(unknown) > 1 else ""
    return UserInputError(f"{prefix}unknown parameter{plural} {names} for node {node}; valid: {valid}")

