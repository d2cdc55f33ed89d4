"""Core objects <-> uav_harvest_msgs messages. No logic beyond the translation itself.

Conventions (shared with the viewer topics): positions are in the ``map`` frame, REP-103 ENU metres,
a cell's centre at ``cell * cell_size`` (so cell (0, 0) is centred on the origin); flying UAVs are at
the channel model's altitude (10 m), landed and crashed ones on the ground (z = 0). Map cells travel
row-major with index ``y * width + x`` as ``MissionDescription.CELL_*`` codes.
"""
from __future__ import annotations

import secrets
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.report.trajectory_plot import served_device
from uav_harvest.ros.cdr import view_of_message
from uav_harvest.ros.topics import FRAME_ID
from uav_harvest.sim.maps import GridMap, ScenarioRanges
from uav_harvest.sim.safety import SafetyReason
from uav_harvest.sim.scenario import MAX_SEED, Scenario, ScenarioSpec
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import NUM_ACTIONS, UavStatus
from uav_harvest.sim.world import StepResult, mission_metrics
from uav_harvest.training.trainer import taken_actions
from uav_harvest_msgs.msg import (  # noqa: E402  (ROS side only)
    DeviceState,
    MissionDescription,
    MissionMetrics,
    SafetyDecision,
    SafetyDecisions,
    Transition,
    UavState,
    WorldState,
)
from uav_harvest_msgs.msg import Scenario as ScenarioMsg  # noqa: E402

#: Flying altitude (m) of the channel model (paper §II-A: 10 m); ChannelConfig.uav_altitude_m.
DEFAULT_ALTITUDE = 10.0

CELL_FREE = MissionDescription.CELL_FREE
CELL_LANDING = MissionDescription.CELL_LANDING
CELL_NFZ = MissionDescription.CELL_NFZ
CELL_TALL = MissionDescription.CELL_TALL
CELL_SMALL = MissionDescription.CELL_SMALL


def _stamp_into(header, stamp) -> None:
    header.frame_id = FRAME_ID
    if stamp is not None:
        header.stamp = stamp


# --- world state ---------------------------------------------------------------------------------

def world_state_to_msg(
    state: MissionBatch,
    mission: int,
    mission_id: str,
    cell_size: float,
    *,
    altitude: float | Sequence[float] = DEFAULT_ALTITUDE,
    done: bool | None = None,
    healthy: Sequence[bool] | None = None,
    stamp=None,
) -> WorldState:
    """Row ``mission`` of ``state`` (only the UAVs/devices that exist) as a WorldState; ``altitude``: of every
    flying UAV, or one per UAV (the telemetry bridge: what each UAV's telemetry shows)."""
    message = WorldState(mission_id=mission_id, step=int(state.step[mission]))
    _stamp_into(message.header, stamp)
    message.done = bool(state.done[mission]) if done is None else bool(done)
    # Whole rows as Python numbers at once (indexing numpy element by element costs more than the message).
    cells, statuses = state.uav_cell[mission].tolist(), state.uav_status[mission].tolist()
    time_left = state.flight_time_left[mission].tolist()
    uavs = []
    for position, uav in enumerate(np.flatnonzero(state.uav_mask[mission]).tolist()):
        (x, y), status = cells[uav], statuses[uav]
        uav_msg = UavState(id=uav, cell_x=x, cell_y=y, flight_time_left=time_left[uav], status=status,
                           healthy=True if healthy is None else bool(healthy[position]))
        uav_msg.position.x = float(x) * cell_size
        uav_msg.position.y = float(y) * cell_size
        flying_at = altitude if isinstance(altitude, (int, float)) else altitude[position]
        uav_msg.position.z = float(flying_at) if status == UavStatus.FLYING else 0.0
        uavs.append(uav_msg)
    message.uavs = uavs
    cells, data_initial = state.device_cell[mission].tolist(), state.device_data_initial[mission].tolist()
    data_left = state.device_data_left[mission].tolist()
    devices = []
    for device in np.flatnonzero(state.device_mask[mission]).tolist():
        x, y = cells[device]
        device_msg = DeviceState(id=device, cell_x=x, cell_y=y, data_initial=data_initial[device],
                                 data_remaining=data_left[device])
        device_msg.position.x = float(x) * cell_size
        device_msg.position.y = float(y) * cell_size
        devices.append(device_msg)
    message.devices = devices
    return message


def world_state_from_msg(message: WorldState) -> MissionBatch:
    """A one-mission batch (N = 1) from a WorldState; UAV and device ids must be 0.. in order."""
    return view_of_message(message).batch()  # the same batch as a raw subscription's (uav_harvest.ros.cdr)


def healthy_from_msg(message: WorldState) -> np.ndarray:
    """UavState.healthy of every UAV, bool [1, I]."""
    return np.array([[u.healthy for u in message.uavs]], dtype=bool).reshape(1, len(message.uavs))


# --- scenario ------------------------------------------------------------------------------------


def scenario_to_msg(scenario: Scenario) -> ScenarioMsg:
    return ScenarioMsg(
        seed=int(scenario.seed),
        num_uavs=scenario.num_uavs,
        num_devices=scenario.num_devices,
        start_cell_x=scenario.start_cells[:, 0].astype(np.int32),
        start_cell_y=scenario.start_cells[:, 1].astype(np.int32),
        flight_time=scenario.flight_time.astype(np.int32),
        device_cell_x=scenario.device_cells[:, 0].astype(np.int32),
        device_cell_y=scenario.device_cells[:, 1].astype(np.int32),
        device_data=scenario.device_data.astype(np.float64),
    )


def scenario_from_msg(message: ScenarioMsg) -> Scenario:
    """The Scenario; ValueError if the counts and the array lengths disagree."""
    lengths = {
        "start_cell_x": len(message.start_cell_x),
        "start_cell_y": len(message.start_cell_y),
        "flight_time": len(message.flight_time),
    }
    device_lengths = {
        "device_cell_x": len(message.device_cell_x),
        "device_cell_y": len(message.device_cell_y),
        "device_data": len(message.device_data),
    }
    if set(lengths.values()) != {message.num_uavs} or set(device_lengths.values()) != {message.num_devices}:
        raise ValueError(
            f"Scenario message: num_uavs {message.num_uavs}, num_devices {message.num_devices} "
            f"but array lengths {lengths | device_lengths}"
        )
    return Scenario(
        start_cells=np.stack([np.asarray(message.start_cell_x), np.asarray(message.start_cell_y)], axis=1),
        flight_time=np.asarray(message.flight_time),
        device_data=np.asarray(message.device_data, dtype=np.float64),
        device_cells=np.stack([np.asarray(message.device_cell_x), np.asarray(message.device_cell_y)], axis=1),
        seed=int(message.seed),
    )


# --- map / mission description -------------------------------------------------------------------


def map_cells(grid_map: GridMap) -> np.ndarray:
    """CELL_* codes, uint8 [width * height], index ``y * width + x``; ValueError if layers overlap."""
    overlap = (grid_map.nfz.astype(np.int8) + grid_map.tall + grid_map.small + grid_map.landing) > 1
    if overlap.any():
        x, y = (int(v) for v in np.argwhere(overlap)[0])
        raise ValueError(f"cell ({x}, {y}) of map '{grid_map.name}' is in several layers; a cell code holds one")
    codes = np.full((grid_map.width, grid_map.height), CELL_FREE, dtype=np.uint8)
    codes[grid_map.landing] = CELL_LANDING
    codes[grid_map.nfz] = CELL_NFZ
    codes[grid_map.tall] = CELL_TALL
    codes[grid_map.small] = CELL_SMALL
    return codes.T.reshape(-1)  # [y, x] row-major: index y * width + x


def grid_map_from_cells(
    cells: Sequence[int] | np.ndarray, width: int, height: int, name: str, cell_size: float, cell_edge_snr_db: float
) -> GridMap:
    codes = np.asarray(cells, dtype=np.uint8)
    if codes.shape != (width * height,):
        raise ValueError(f"{codes.size} cell codes for a {width} x {height} map")
    if codes.size and codes.max() > CELL_SMALL:
        raise ValueError(f"unknown cell code {int(codes.max())} (known: 0..{CELL_SMALL})")
    layers = codes.reshape(height, width).T  # [x, y]
    return GridMap(
        name=name,
        cell_size=float(cell_size),
        cell_edge_snr_db=float(cell_edge_snr_db),
        nfz=layers == CELL_NFZ,
        tall=layers == CELL_TALL,
        small=layers == CELL_SMALL,
        landing=layers == CELL_LANDING,
    )


def mission_description_to_msg(
    grid_map: GridMap,
    mission_id: str,
    scenario: Scenario,
    *,
    altitude: float = DEFAULT_ALTITUDE,
    policy: str = "",
    policy_version: int = 0,
    package_version: str = "",
    stamp=None,
) -> MissionDescription:
    message = MissionDescription(
        mission_id=mission_id,
        map_name=grid_map.name,
        map_hash=grid_map.content_hash,
        width=grid_map.width,
        height=grid_map.height,
        cell_size=float(grid_map.cell_size),
        altitude=float(altitude),
        cell_edge_snr_db=float(grid_map.cell_edge_snr_db),
        cells=map_cells(grid_map),
        scenario=scenario_to_msg(scenario),
        package_version=package_version,
        policy=policy,
        policy_version=int(policy_version),
    )
    _stamp_into(message.header, stamp)
    if stamp is not None:
        message.started = stamp
    return message


def grid_map_from_description(message: MissionDescription) -> GridMap:
    """The mission's GridMap rebuilt from the cell codes; ValueError if its hash is not ``map_hash``.

    Only the layers and physical parameters travel: scenario ranges and observation sizes of the
    rebuilt map are the defaults for its size.
    """
    grid_map = grid_map_from_cells(
        message.cells, message.width, message.height, message.map_name, message.cell_size, message.cell_edge_snr_db
    )
    if message.map_hash and grid_map.content_hash != message.map_hash:
        raise ValueError(
            f"map '{message.map_name}' rebuilt from the mission description has hash "
            f"{grid_map.content_hash[:12]}, the description says {message.map_hash[:12]}"
        )
    return grid_map


# --- StartMission request -> scenario spec -----------------------------------------------------------


@dataclass(frozen=True)
class MissionRequest:
    """The fields of StartMission.Request (also filled from world_sim's parameters); 0 = sampled."""

    seed: int = 0
    num_uavs: int = 0
    num_devices: int = 0
    data_min: float = 0.0
    data_max: float = 0.0
    flight_time_min: int = 0
    flight_time_max: int = 0
    start_cells: tuple[tuple[int, int], ...] = ()
    device_cells: tuple[tuple[int, int], ...] = ()

    @classmethod
    def from_msg(cls, request) -> MissionRequest:
        def cells(xs, ys, what: str) -> tuple[tuple[int, int], ...]:
            if len(xs) != len(ys):
                raise UserInputError(f"StartMission: {len(xs)} {what}_cell_x but {len(ys)} {what}_cell_y values")
            return tuple((int(x), int(y)) for x, y in zip(xs, ys))

        return cls(
            seed=int(request.seed),
            num_uavs=int(request.num_uavs),
            num_devices=int(request.num_devices),
            data_min=float(request.data_min),
            data_max=float(request.data_max),
            flight_time_min=int(request.flight_time_min),
            flight_time_max=int(request.flight_time_max),
            start_cells=cells(request.start_cell_x, request.start_cell_y, "start"),
            device_cells=cells(request.device_cell_x, request.device_cell_y, "device"),
        )


def autostart_request(parameters) -> MissionRequest:
    """The mission a world node starts from its parameters (seed, uavs, devices, data, flight_time; 0 = sampled)."""
    return MissionRequest(
        seed=int(parameters["seed"]),
        num_uavs=int(parameters["uavs"]),
        num_devices=int(parameters["devices"]),
        data_min=float(parameters["data"]),
        data_max=float(parameters["data"]),
        flight_time_min=int(parameters["flight_time"]),
        flight_time_max=int(parameters["flight_time"]),
    )


def _fixed_or_range(low, high, what: str):
    """None (sample from the map), a fixed value, or a (low, high) range; UserInputError if invalid."""
    if low == 0 and high == 0:
        return None
    if not (np.isfinite(low) and np.isfinite(high)) or low <= 0 or high < low:
        raise UserInputError(
            f"StartMission: {what} range [{low}, {high}] is invalid: both 0 (sampled), or 0 < min <= max"
        )
    return low if low == high else (low, high)


def scenario_spec_from_request(request: MissionRequest, grid_map: GridMap) -> ScenarioSpec:
    """The ScenarioSpec of a StartMission request (the seed is handled by the caller)."""
    data = _fixed_or_range(request.data_min, request.data_max, "data")
    flight_time = _fixed_or_range(request.flight_time_min, request.flight_time_max, "flight_time")
    ranges = None
    if isinstance(data, tuple) or isinstance(flight_time, tuple):
        base = grid_map.scenario_ranges
        ranges = ScenarioRanges(
            uavs=base.uavs,
            devices=base.devices,
            data=tuple(float(v) for v in data) if isinstance(data, tuple) else base.data,
            flight_time=tuple(int(v) for v in flight_time) if isinstance(flight_time, tuple) else base.flight_time,
        )
    return ScenarioSpec(
        num_uavs=request.num_uavs or None,
        num_devices=request.num_devices or None,
        device_data=float(data) if data is not None and not isinstance(data, tuple) else None,
        flight_time=int(flight_time) if flight_time is not None and not isinstance(flight_time, tuple) else None,
        start_cells=[list(c) for c in request.start_cells] or None,
        device_cells=[list(c) for c in request.device_cells] or None,
        ranges=ranges,
    )


def fresh_seed() -> int:
    """A random scenario seed in 1..MAX_SEED (for requests with seed 0)."""

    return secrets.randbelow(MAX_SEED) + 1


# --- safety decisions ----------------------------------------------------------------------------


def safety_decisions_to_msg(
    mission_id: str, step: int, requested: np.ndarray, executed: np.ndarray, reasons: np.ndarray, stamp=None
) -> SafetyDecisions:
    """One decision per UAV from int arrays [I] (reasons as SafetyReason values)."""
    message = SafetyDecisions(mission_id=mission_id, step=int(step))
    _stamp_into(message.header, stamp)
    message.decisions = [
        SafetyDecision(
            uav_id=uav,
            requested_action=int(requested[uav]),
            executed_action=int(executed[uav]),
            reason=SafetyReason(int(reasons[uav])).label,
        )
        for uav in range(len(executed))
    ]
    return message


def safety_decisions_from_msg(
    message: SafetyDecisions, num_uavs: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(requested, executed, reasons, decided) int8 [1, I] and bool [1, I]; ValueError if malformed."""
    requested = np.zeros((1, num_uavs), dtype=np.int8)
    executed = np.zeros((1, num_uavs), dtype=np.int8)
    reasons = np.full((1, num_uavs), SafetyReason.INACTIVE, dtype=np.int8)
    decided = np.zeros((1, num_uavs), dtype=bool)
    for decision in message.decisions:
        uav = int(decision.uav_id)
        if uav >= num_uavs:
            raise ValueError(f"decision for UAV {uav} but the mission has {num_uavs} UAVs")
        if decided[0, uav]:
            raise ValueError(f"two decisions for UAV {uav}")
        for action in (decision.requested_action, decision.executed_action):
            if action >= NUM_ACTIONS:
                raise ValueError(f"UAV {uav}: action {action} is not one of 0..{NUM_ACTIONS - 1}")
        requested[0, uav] = decision.requested_action
        executed[0, uav] = decision.executed_action
        reasons[0, uav] = SafetyReason.from_label(decision.reason)
        decided[0, uav] = True
    return requested, executed, reasons, decided


# --- transitions and metrics ---------------------------------------------------------------------


def transition_actions(message, uavs: np.ndarray) -> np.ndarray:
    """The actions to learn from of a Transition's ``uavs`` (int8): the requested ones, or where the
    low-battery return flew a UAV home, the move it made (core ``taken_actions``). A message without
    ``reasons`` (a bag recorded before the field) gives the requested ones; ValueError if the executed
    actions do not match the requested ones in number."""

    requested = np.asarray(message.requested_actions, dtype=np.int8)
    reasons = np.asarray(getattr(message, "reasons", ()), dtype=np.int8)
    if len(reasons) != len(requested):
        return requested[uavs]
    executed = np.asarray(message.executed_actions, dtype=np.int8)
    if len(executed) != len(requested):
        raise ValueError(
            f"transition {message.mission_id} step {message.step}: {len(executed)} executed actions "
            f"for {len(requested)} requested ones"
        )
    return taken_actions(requested, executed, reasons)[uavs]


def transition_to_msg(
    result: StepResult, mission: int, mission_id: str, step: int, state: WorldState, next_state: WorldState, stamp=None
) -> Transition:
    """Mission ``mission`` of a step: ``state``/``next_state`` are the WorldStates before and after."""
    uavs = np.flatnonzero(result.state.uav_mask[mission])
    message = Transition(
        mission_id=mission_id,
        step=int(step),
        state=state,
        next_state=next_state,
        requested_actions=result.requested_actions[mission, uavs].astype(np.uint8),
        executed_actions=result.executed_actions[mission, uavs].astype(np.uint8),
        reasons=result.reasons[mission, uavs].astype(np.uint8),
        rewards=result.rewards[mission, uavs].astype(np.float32),
        data_collected=result.collected[mission, uavs].astype(np.float32),
        served_device=served_device(result.collected_from[mission, uavs]).astype(np.int16),
        terminal=[bool(v) for v in result.terminal[mission, uavs]],
        done=bool(result.done[mission]),
    )
    _stamp_into(message.header, stamp)
    return message


def metrics_to_msg(
    state: MissionBatch,
    mission: int,
    mission_id: str,
    data_per_uav: Sequence[float] | np.ndarray,
    safety_replacements: Sequence[int] | np.ndarray,
    stamp=None,
) -> MissionMetrics:
    """Final metrics of one mission; the per-UAV sums are kept by the caller over the steps."""
    metrics = mission_metrics(state.select(mission))
    uavs = np.flatnonzero(state.uav_mask[mission])
    initial = float(np.where(state.device_mask[mission], state.device_data_initial[mission], 0.0).sum())
    left = float(np.where(state.device_mask[mission], state.device_data_left[mission], 0.0).sum())
    message = MissionMetrics(
        mission_id=mission_id,
        steps=int(state.step[mission]),
        collection_ratio=float(metrics.collection_ratio[0]),
        all_landed=bool(metrics.successful_landing[0]),
        cral=float(metrics.collection_ratio_and_landed[0]),
        data_initial=initial,
        data_collected=initial - left,
        data_per_uav=np.asarray(data_per_uav, dtype=np.float64),
        safety_replacements=np.asarray(safety_replacements, dtype=np.uint32),
        final_status=state.uav_status[mission, uavs].astype(np.uint8),
    )
    _stamp_into(message.header, stamp)
    return message


def serialize(message) -> bytes:
    """CDR bytes of an rclpy message, as a recorder writes them (no ROS context needed)."""
    from rclpy.serialization import serialize_message  # deferred: rclpy (a C extension; CLI --help stays light)

    return serialize_message(message)
