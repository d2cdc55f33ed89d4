"""Real telemetry in place of the simulator's physics: the ROS-free core of the telemetry_bridge node.

The bridge keeps the mission's bookkeeping (flight time, device data, rewards, terminal UAVs) in the
same :class:`~uav_harvest.sim.world.World` as world_sim, but the UAVs' cells come from their poses:

* **snapping** (:func:`snap_cell`): a pose belongs to the cell whose centre is nearest, with
  hysteresis: the UAV leaves its current cell only once it is at most ``0.5 - hysteresis`` cells
  (Chebyshev) from the centre of the new one, so noise at a cell border does not flicker;
* **validation** (:class:`PoseMonitor`): a pose that is not finite, lies off the map or jumps further
  than the UAV can fly since the last valid one is rejected, and a UAV without a fresh valid pose for
  ``stale_after_s`` is stale; either makes the UAV unhealthy until valid poses have come in again for
  ``recover_after_s``. Each change of health is one :class:`HealthEvent` with its reason;
* **battery** (:class:`BatteryConversion`): a battery fraction becomes flight time in mission steps;
  the state's flight time is the smaller of the mission's own count-down and the battery's;
* **steps** (:func:`step_complete`): a step ends once every active, healthy UAV is within
  ``arrival_tolerance_m`` of its target cell centre and within ``altitude_tolerance_m`` of the
  mission altitude (a UAV still on the ground has not arrived anywhere), and ``min_step_s`` has
  passed, or at ``step_timeout_s``;
* **take-off** (:class:`TakeoffBook`): a vehicle counts as landed only after the mission has seen it
  airborne at the mission altitude and then on the ground, or after the mission's own LAND; a vehicle
  that reports itself on the ground before that is not ready, never landed. An on-ground report while
  airborne without a LAND is an unplanned landing, reported once;
* **data** (:class:`TelemetryMission`): a device's own report of its remaining data is used where
  there is one; otherwise the data collected is an *estimate*: the simulator's channel model (same
  LoS table, path loss and counter-based fading keyed by the mission seed and step) evaluated along
  the move the telemetry shows. So a fault-free flight that reaches every target collects exactly
  what world_sim computes for the same scenario and actions.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from uav_harvest.sim.health import Level, Status, uav_statuses
from uav_harvest.sim.health import values as status_values
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.rewards import step_rewards
from uav_harvest.sim.safety import rejected_by_rules
from uav_harvest.sim.scenario import Scenario
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import ACTION_DELTAS, Action
from uav_harvest.sim.world import StepResult, World

#: The action whose cell displacement a UAV showed in one step (land is decided apart).
DISPLACEMENT_ACTIONS: dict[tuple[int, int], Action] = {
    (int(ACTION_DELTAS[a][0]), int(ACTION_DELTAS[a][1])): a
    for a in (Action.HOVER, Action.EAST, Action.NORTH, Action.WEST, Action.SOUTH)
}


class HealthReason(str, Enum):  # noqa: UP042  (str() and logs keep the Enum form)
    """Why a UAV's telemetry is not trusted; the values are logged and documented."""

    NON_FINITE = "non_finite"  # NaN or infinite coordinates
    OFF_MAP = "off_map"  # outside the map's cells
    JUMP = "jump"  # further from the last valid pose than max_speed_mps allows
    STALE = "stale"  # no fresh valid pose for stale_after_s (a repeated stamp is not fresh)


@dataclass(frozen=True)
class TelemetryConfig:
    """Validation and stepping settings of the bridge (parameters of the telemetry_bridge node)."""

    max_speed_mps: float = 15.0  # faster apparent motion between two poses is a jump
    jump_slack_m: float = 2.0  # added to max_speed * dt: position noise of the flight controller
    stale_after_s: float = 1.0
    recover_after_s: float = 0.5  # valid poses needed for this long before an unhealthy UAV is healthy again
    snap_hysteresis: float = 0.2  # fraction of a cell (0 = plain nearest cell)
    arrival_tolerance_m: float = 2.0  # horizontal distance to the target centre that counts as arrived
    altitude_tolerance_m: float = 1.0  # vertical distance to the mission altitude that counts as airborne at it
    min_step_s: float = 0.0  # a step lasts at least this long (real drones: the step duration)
    step_timeout_s: float = 5.0  # a step ends at the latest after this long

    def check(self, cell_size: float) -> None:
        """ValueError naming the setting if the values cannot work together on cells of ``cell_size`` m."""
        if not 0.0 <= self.snap_hysteresis < 0.5:
            raise ValueError(f"snap_hysteresis must be in [0, 0.5), got {self.snap_hysteresis}")
        snap_radius = (0.5 - self.snap_hysteresis) * cell_size
        if not 0.0 < self.arrival_tolerance_m < snap_radius:
            # An arrived UAV must also snap to its target, or a completed step would not move it.
            raise ValueError(f"arrival_tolerance_m must be > 0 and < (0.5 - snap_hysteresis) * cell_size = "
                             f"{snap_radius:g} m, got {self.arrival_tolerance_m:g}")
        if not self.altitude_tolerance_m > 0.0:
            raise ValueError(f"altitude_tolerance_m must be > 0, got {self.altitude_tolerance_m:g}")
        if self.step_timeout_s < self.min_step_s:
            raise ValueError(f"step_timeout_s ({self.step_timeout_s:g}) must be >= min_step_s ({self.min_step_s:g})")


# --- cells and positions -------------------------------------------------------------------------

def cell_centre(cell: Sequence[int], cell_size: float) -> tuple[float, float]:
    """ENU metres of a cell's centre (REP-103: cell (x, y) is centred on (x, y) * cell_size)."""
    return float(cell[0]) * cell_size, float(cell[1]) * cell_size


def nearest_cell(x: float, y: float, cell_size: float) -> tuple[int, int]:
    return int(math.floor(x / cell_size + 0.5)), int(math.floor(y / cell_size + 0.5))


def snap_cell(x: float, y: float, previous: tuple[int, int] | None, cell_size: float,
              hysteresis: float) -> tuple[int, int]:
    """The cell of a pose at (x, y) metres, given the UAV's ``previous`` cell (module docstring)."""
    nearest = nearest_cell(x, y, cell_size)
    if previous is None or nearest == tuple(previous):
        return nearest
    offset = max(abs(x / cell_size - nearest[0]), abs(y / cell_size - nearest[1]))
    return nearest if offset <= 0.5 - hysteresis else (int(previous[0]), int(previous[1]))


def on_map(x: float, y: float, grid_map: GridMap) -> bool:
    """The point lies inside one of the map's cells (cell (0, 0) spans -cs/2..cs/2)."""
    half = 0.5 * grid_map.cell_size
    return (-half <= x < grid_map.width * grid_map.cell_size - half
            and -half <= y < grid_map.height * grid_map.cell_size - half)


# --- validation ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class PoseSample:
    """One pose as the bridge received it."""

    x: float
    y: float
    z: float
    stamp_s: float  # header stamp (the flight controller's clock); 0 = none
    received_s: float  # the bridge's monotonic clock


@dataclass(frozen=True)
class HealthEvent:
    """A UAV became unhealthy (with the reason) or healthy again."""

    uav: int
    healthy: bool
    reason: HealthReason | None
    detail: str

    def describe(self) -> str:
        if self.healthy:
            return f"UAV {self.uav} telemetry healthy ({self.detail})"
        return f"UAV {self.uav} telemetry unhealthy: {self.reason.value} ({self.detail})"


class PoseMonitor:
    """Validation state of one UAV's pose stream (module docstring); feed it every pose and a clock."""

    def __init__(self, uav: int, grid_map: GridMap, config: TelemetryConfig) -> None:
        self.uav = uav
        self.grid_map = grid_map
        self.config = config
        self.last_valid: PoseSample | None = None
        self.healthy = False
        self.reason: HealthReason | None = HealthReason.STALE  # no pose yet
        self._valid_since: float | None = None  # first valid pose after the last invalid one
        self._was_healthy = False

    def _unhealthy(self, reason: HealthReason, detail: str) -> HealthEvent | None:
        self._valid_since = None
        if not self.healthy:
            return None  # already unhealthy: the event was reported when it began
        self.healthy, self.reason = False, reason
        return HealthEvent(self.uav, False, reason, detail)

    def on_pose(self, sample: PoseSample) -> HealthEvent | None:
        """Validate one pose; returns the health change it causes, if any."""
        values = (sample.x, sample.y, sample.z)
        if not all(math.isfinite(v) for v in values):
            return self._unhealthy(HealthReason.NON_FINITE, f"pose {values}")
        if not on_map(sample.x, sample.y, self.grid_map):
            return self._unhealthy(HealthReason.OFF_MAP, f"pose ({sample.x:.1f}, {sample.y:.1f}) m is outside the "
                                                         f"{self.grid_map.width} x {self.grid_map.height} map")
        last = self.last_valid
        if last is not None:
            if sample.stamp_s > 0.0 and last.stamp_s > 0.0:
                if sample.stamp_s <= last.stamp_s:
                    return None  # a repeated (frozen) or reordered message is not fresh telemetry
                elapsed = sample.stamp_s - last.stamp_s
            else:
                elapsed = max(sample.received_s - last.received_s, 0.0)
            distance = math.dist(values, (last.x, last.y, last.z))
            allowed = self.config.max_speed_mps * elapsed + self.config.jump_slack_m
            if distance > allowed:
                limit = f"at most {allowed:.1f} m at {self.config.max_speed_mps:g} m/s"
                return self._unhealthy(HealthReason.JUMP, f"moved {distance:.1f} m in {elapsed:.2f} s ({limit})")
        self.last_valid = sample
        if self._valid_since is None:
            self._valid_since = sample.received_s
        if self.healthy:
            return None
        if self._was_healthy and sample.received_s - self._valid_since < self.config.recover_after_s:
            return None  # recovering: valid poses must hold for a while
        cell = nearest_cell(sample.x, sample.y, self.grid_map.cell_size)
        detail = f"{'recovered: valid poses again' if self._was_healthy else 'first valid pose'} in cell {cell}"
        self.healthy, self.reason, self._was_healthy = True, None, True
        return HealthEvent(self.uav, True, None, detail)

    def check_stale(self, now_s: float) -> HealthEvent | None:
        """Staleness at ``now_s`` (the monotonic clock of ``received_s``)."""
        last = self.last_valid
        if last is None or now_s - last.received_s <= self.config.stale_after_s:
            return None
        return self._unhealthy(
            HealthReason.STALE,
            f"no fresh valid pose for {now_s - last.received_s:.1f} s (limit {self.config.stale_after_s:g} s)",
        )

    def health_values(self, now_s: float) -> dict[str, str]:
        """Key/values of the UAV's telemetry for its diagnostics."""
        last = self.last_valid
        return status_values(telemetry="healthy" if self.healthy else f"unhealthy: {self.reason.value}",
                      pose_age_s="-" if last is None else max(now_s - last.received_s, 0.0))


def telemetry_statuses(monitors: Sequence[PoseMonitor], state: MissionBatch | None, now_s: float) -> list[Status]:
    """The bridge's per-UAV statuses: before the mission (``state`` None) WARN while a UAV has no valid
    pose yet, else :func:`uav_harvest.sim.health.uav_statuses` with the telemetry's reason and pose age."""
    extra = [monitor.health_values(now_s) for monitor in monitors]
    if state is not None:
        why = ["" if m.healthy or m.reason is None else m.reason.value for m in monitors]
        return uav_statuses(state, [m.healthy for m in monitors], extra, why)
    return [Status(f"uav{m.uav}", Level.OK if m.healthy else Level.WARN,
                   "telemetry healthy, waiting for the mission" if m.healthy
                   else "waiting for its first valid pose" if m.last_valid is None
                   else f"telemetry unhealthy ({m.reason.value}), waiting for the mission", extra[m.uav], f"uav{m.uav}")
            for m in monitors]


# --- battery -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BatteryConversion:
    """Battery charge -> remaining flight time in mission steps.

    ``steps = floor(max(fraction - reserve_fraction, 0) * full_flight_time_s / step_duration_s)``:
    ``full_flight_time_s`` is the endurance on a full battery, ``reserve_fraction`` is kept back for
    landing and is never offered to the mission, ``step_duration_s`` is the wall time one mission step
    takes on the vehicle.
    """

    full_flight_time_s: float = 1200.0
    reserve_fraction: float = 0.15
    step_duration_s: float = 2.0

    def __post_init__(self) -> None:
        if not (self.full_flight_time_s > 0 and self.step_duration_s > 0 and 0.0 <= self.reserve_fraction < 1.0):
            raise ValueError(f"invalid battery conversion {self}: times must be > 0, reserve in [0, 1)")

    def flight_time_steps(self, fraction: float) -> int | None:
        """Steps the battery still allows, or None if ``fraction`` is unknown (NaN, out of [0, 1])."""
        if not math.isfinite(fraction) or not 0.0 <= fraction <= 1.0:
            return None
        usable = max(fraction - self.reserve_fraction, 0.0)
        return int(math.floor(usable * self.full_flight_time_s / self.step_duration_s + 1e-9))


def battery_fraction(percentage: float, charge: float = math.nan, capacity: float = math.nan) -> float:
    """Charge fraction from sensor_msgs/BatteryState fields: ``percentage`` (0..1), else charge / capacity."""
    if math.isfinite(percentage) and 0.0 <= percentage <= 1.0:
        return float(percentage)
    if math.isfinite(charge) and math.isfinite(capacity) and capacity > 0:
        return float(min(max(charge / capacity, 0.0), 1.0))
    return math.nan


# --- steps ---------------------------------------------------------------------------------------


def at_altitude(z: float, altitude_m: float, tolerance_m: float) -> bool:
    """Within ``tolerance_m`` of the mission altitude ``altitude_m`` (airborne where the mission flies)."""
    return math.isfinite(z) and abs(z - altitude_m) <= tolerance_m


def arrived(
    position: Sequence[float] | None, target_cell: Sequence[int], cell_size: float, tolerance_m: float,
    altitude_m: float, altitude_tolerance_m: float,
) -> bool:
    """``position`` (x, y, z) is within ``tolerance_m`` of the target cell's centre horizontally and within
    ``altitude_tolerance_m`` of the mission altitude (a UAV on the ground has not arrived; None: no valid pose)."""
    if position is None:
        return False
    cx, cy = cell_centre(target_cell, cell_size)
    return (math.hypot(position[0] - cx, position[1] - cy) <= tolerance_m
            and at_altitude(position[2], altitude_m, altitude_tolerance_m))


def step_complete(elapsed_s: float, arrivals: Sequence[bool], config: TelemetryConfig) -> str | None:
    """``"arrived"`` or ``"timeout"`` when the step ends, else None. ``arrivals``: one per UAV waited for."""
    if elapsed_s >= config.step_timeout_s:
        return "timeout"
    if elapsed_s >= config.min_step_s and all(arrivals):
        return "arrived"
    return None


# --- take-off and landing -----------------------------------------------------------------------

class TakeoffBook:
    """Which UAVs the mission has seen airborne at its altitude, so which on-ground reports it books.

    A vehicle counts as landed only after the mission has seen it airborne (a valid pose within
    ``tolerance_m`` of ``altitude_m``) and then on the ground, or after the mission's own LAND. Until
    it has been airborne a UAV is not *ready*: the bridge holds the start for it and flags it, and
    its on-ground reports are not landings. An on-ground report after airborne without a LAND is an
    *unplanned* landing, each reported once (:meth:`unplanned`).
    """

    def __init__(self, num_uavs: int, altitude_m: float, tolerance_m: float) -> None:
        self.altitude_m = float(altitude_m)
        self.tolerance_m = float(tolerance_m)
        self.airborne = np.zeros(num_uavs, dtype=bool)
        self.unplanned_reported = np.zeros(num_uavs, dtype=bool)

    def on_pose(self, uav: int, z: float) -> bool:
        """A valid pose of ``uav`` at altitude ``z`` m; True the first time it shows the UAV airborne."""
        if self.airborne[uav] or not at_altitude(z, self.altitude_m, self.tolerance_m):
            return False
        self.airborne[uav] = True
        return True

    def not_ready(self) -> list[int]:
        """UAVs never seen airborne at the mission altitude."""
        return np.flatnonzero(~self.airborne).tolist()

    def booked_landed(self, on_ground: np.ndarray, land_sent: np.ndarray) -> np.ndarray:
        """bool [I]: the on-ground reports the mission books as landed (after airborne, or after its LAND)."""
        return np.asarray(on_ground, dtype=bool) & (self.airborne | np.asarray(land_sent, dtype=bool))

    def unplanned(self, uav: int, on_ground: bool, land_sent: bool) -> bool:
        """True once for a UAV that reports the ground after it was airborne, with no LAND from the mission."""
        if not on_ground or land_sent or not self.airborne[uav] or self.unplanned_reported[uav]:
            return False
        self.unplanned_reported[uav] = True
        return True


def unplanned_landing_reason(monitor: PoseMonitor) -> str:
    """Why a UAV came down unplanned, as far as its telemetry tells (the vehicle's own log says more)."""
    if not monitor.healthy and monitor.reason == HealthReason.STALE:
        return "link (its telemetry is stale)"
    if not monitor.healthy and monitor.reason is not None:
        return f"telemetry {monitor.reason.value}"
    return "failsafe or pilot (the vehicle reports it is on the ground)"


# --- mission bookkeeping --------------------------------------------------------------------------


class TelemetryMission:
    """One mission (N = 1) advanced with the moves the telemetry shows (module docstring)."""

    def __init__(self, grid_map: GridMap, world: World | None = None) -> None:
        self.grid_map = grid_map
        self.world = world or World(grid_map)

    @property
    def state(self) -> MissionBatch:
        return self.world.state

    def reset(self, scenario: Scenario) -> MissionBatch:
        return self.world.reset([scenario])

    def limit_flight_time(self, battery_steps: Sequence[int | None]) -> None:
        """Flight time = min(the mission's count-down, what each UAV's battery allows), before a step."""
        state = self.world.state
        limited = state.flight_time_left.copy()
        for uav, steps in enumerate(battery_steps):
            if steps is not None and uav < limited.shape[1]:
                limited[0, uav] = min(int(limited[0, uav]), int(steps))
        if not np.array_equal(limited, state.flight_time_left):
            updated = state.copy()
            updated.flight_time_left = limited
            self.world.set_state(updated, self.world.seeds)

    def observed_actions(
        self, executed: np.ndarray, observed_cells: np.ndarray, landed: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(the action each UAV's telemetry shows int8 [I], bool [I] where no action moves it there).

        A UAV that was told to land, or reports that it landed, lands; otherwise its displacement
        names the move (none: hover). A displacement no action makes (two cells, diagonal) is
        estimated as hovering before the cell is set to the observed one.
        """
        state = self.world.state
        active = state.uav_active[0]
        displacement = np.asarray(observed_cells, dtype=np.int64) - state.uav_cell[0].astype(np.int64)
        effective = np.full(active.shape, Action.HOVER, dtype=np.int8)
        displaced = np.zeros(active.shape, dtype=bool)
        for uav in np.flatnonzero(active):
            moved = (int(displacement[uav, 0]), int(displacement[uav, 1]))
            if int(executed[uav]) == Action.LAND or bool(landed[uav]):
                effective[uav] = Action.LAND
                displaced[uav] = moved != (0, 0)
            elif moved in DISPLACEMENT_ACTIONS:
                effective[uav] = DISPLACEMENT_ACTIONS[moved]
            else:
                displaced[uav] = True
        return effective, displaced

    def advance(
        self,
        requested: np.ndarray,
        executed: np.ndarray,
        reasons: np.ndarray,
        observed_cells: np.ndarray,
        landed: np.ndarray | None = None,
        device_reports: Mapping[int, float] | None = None,
    ) -> StepResult:
        """Advance one step: ``requested``/``executed``/``reasons`` [I] from the safety decisions,
        ``observed_cells`` [I, 2] where each UAV is now, ``landed`` [I] what the vehicles report,
        ``device_reports`` {device id: remaining data} from devices that report.

        The result's ``executed_actions`` are the observed actions (what the UAVs did).
        """
        before = self.world.state
        num_uavs = before.uav_mask.shape[1]
        landed = np.zeros(num_uavs, dtype=bool) if landed is None else np.asarray(landed, dtype=bool)
        observed_cells = np.asarray(observed_cells, dtype=np.int32).reshape(num_uavs, 2)
        effective, displaced = self.observed_actions(np.asarray(executed), observed_cells, landed)
        # observe, not apply(): the observed move happened whether or not the rules would allow it.
        result = self.world.observe(
            np.asarray(requested, dtype=np.int8)[None], effective[None], np.asarray(reasons, dtype=np.int8)[None]
        )
        if displaced.any():
            result.state.uav_cell[0, displaced] = observed_cells[displaced]
        if device_reports:
            self._apply_reports(before, result, device_reports)
        return result

    def _apply_reports(self, before: MissionBatch, result: StepResult, reports: Mapping[int, float]) -> None:
        """Reported remaining data replaces the estimate; the estimate only splits the drop between UAVs."""
        left_before = before.device_data_left[0]
        num_devices = left_before.shape[0]
        for device, value in reports.items():
            if not 0 <= device < num_devices or not math.isfinite(value):
                continue
            reported = min(max(float(value), 0.0), float(left_before[device]))
            drop = float(left_before[device]) - reported
            estimate = result.collected_from[0, :, device]
            if estimate.sum() > 0.0:
                result.collected_from[0, :, device] = estimate * (drop / estimate.sum())
            else:
                result.collected_from[0, :, device] = 0.0
                acted = np.flatnonzero(result.acted[0])
                if drop > 0.0 and acted.size:  # credited to the nearest UAV that flew the step
                    offsets = before.uav_cell[0, acted] - before.device_cell[0, device]
                    result.collected_from[0, acted[np.argmin((offsets**2).sum(axis=1))], device] = drop
            result.state.device_data_left[0, device] = reported
        result.collected = result.collected_from.sum(axis=2)
        rejected = result.acted & rejected_by_rules(result.reasons)
        result.rewards = step_rewards(
            self.world.config.rewards,
            result.collected.sum(axis=1),
            result.acted,
            rejected,
            result.crashed,
            result.landed,
        )
