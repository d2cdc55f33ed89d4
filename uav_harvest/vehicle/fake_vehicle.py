"""A simulated vehicle behind a flight-controller bridge: the ROS-free core of the fake_vehicle node.

It follows position setpoints the way a multicopter in position mode does, simply: the commanded
velocity points at the setpoint with at most ``speed_mps`` (never overshooting), the actual velocity
follows it as a first-order lag with time constant ``lag_s``, a land request descends at
``descent_mps`` to the ground, where it is landed. The battery drains by ``drain_per_s`` (fraction of
a full charge per second) while airborne. A vehicle may also start on the ground (altitude 0): it
reports itself on the ground, like a flight controller's landed state, and takes off towards its
first setpoint; the telemetry bridge books it landed only after it has flown (never at its start).
What it *reports* may differ from what it does: Gaussian
position noise (``noise_m``, seeded) and scheduled telemetry faults (:class:`Fault`):

* ``dropout``: nothing is published;
* ``nan``: the pose is NaN;
* ``freeze``: the last pose is repeated unchanged, stamp included (a hung bridge);
* ``jump``: the pose is displaced by ``jump_m`` east (a glitching position estimate);
* ``off_map``: the pose is far outside any map (1 km west and south of the origin).

A fault schedule is written ``kind@start+duration`` (seconds after the first setpoint), several
separated by commas, e.g. ``dropout@3+2,nan@8+0.5``.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from uav_harvest.errors import UserInputError

FAULT_KINDS = ("dropout", "nan", "freeze", "jump", "off_map")
#: Where an ``off_map`` fault reports the vehicle (ENU metres).
OFF_MAP_POSITION = (-1000.0, -1000.0)
LANDED_BELOW_M = 0.05


@dataclass(frozen=True)
class Fault:
    kind: str
    start_s: float
    duration_s: float

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


def parse_faults(text: str, where: str = "faults", kinds: tuple[str, ...] = FAULT_KINDS,
                 start: str = "") -> tuple[Fault, ...]:
    """``kind@start+duration[,...]`` -> faults of ``kinds``; UserInputError naming the bad entry
    (``start`` says what the start time counts from, e.g. the emulator's first arming)."""
    faults = []
    for entry in (part.strip() for part in text.split(",")):
        if not entry:
            continue
        kind, at, timing = entry.partition("@")
        begin, plus, duration = timing.partition("+")
        try:
            fault = Fault(kind.strip(), float(begin), float(duration))
        except ValueError:
            fault = None
        if (fault is None or not at or not plus or fault.kind not in kinds
                or not (math.isfinite(fault.start_s) and math.isfinite(fault.duration_s))
                or fault.start_s < 0 or fault.duration_s <= 0):
            raise UserInputError(f"{where}: bad fault {entry!r}; write kind@start+duration{start} with kind one of "
                                 f"{', '.join(kinds)}, start >= 0 and duration > 0 seconds")
        faults.append(fault)
    return tuple(faults)


@dataclass(frozen=True)
class VehicleConfig:
    speed_mps: float = 5.0
    lag_s: float = 0.0  # 0 = the velocity follows the command at once
    descent_mps: float = 2.0
    noise_m: float = 0.0  # standard deviation of the reported position, each axis
    drain_per_s: float = 1.0 / 1200.0  # battery fraction per second airborne
    jump_m: float = 50.0
    faults: tuple[Fault, ...] = ()
    seed: int = 0  # position noise

    def __post_init__(self) -> None:
        for name in ("speed_mps", "descent_mps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("lag_s", "noise_m", "drain_per_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


@dataclass
class Telemetry:
    """What the vehicle reports at one instant; ``position`` None: nothing is published (dropout)."""

    position: tuple[float, float, float] | None
    stamp_s: float
    battery: float  # charge fraction 0..1
    landed: bool


@dataclass
class FakeVehicle:
    """The vehicle's true state and its telemetry (module docstring)."""

    config: VehicleConfig
    position: np.ndarray  # ENU metres, true
    battery: float = 1.0
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    setpoint: np.ndarray | None = None
    landing: bool = False
    landed: bool = False
    started_s: float | None = None  # time of the first setpoint: faults count from here
    _last_report: Telemetry | None = None

    def __post_init__(self) -> None:
        self.position = np.asarray(self.position, dtype=np.float64).reshape(3).copy()
        self._rng = np.random.default_rng(self.config.seed)

    @classmethod
    def at(cls, config: VehicleConfig, x: float, y: float, altitude: float) -> FakeVehicle:
        """A vehicle hovering at (x, y) at ``altitude`` (a mission starts airborne)."""
        return cls(config=config, position=np.array([x, y, altitude]))

    def command(self, setpoint: Sequence[float], now_s: float) -> None:
        """A position setpoint (ENU metres); ignored once landing."""
        if self.landing:
            return
        target = np.asarray(setpoint, dtype=np.float64).reshape(3)
        if not np.isfinite(target).all():
            return  # a flight controller rejects such setpoints
        self.setpoint = target
        if self.started_s is None:
            self.started_s = now_s

    def land(self, now_s: float) -> None:
        self.landing = True
        if self.started_s is None:
            self.started_s = now_s

    def step(self, dt: float) -> None:
        """Advance the true state by ``dt`` seconds."""
        if dt <= 0 or self.landed:
            return
        config = self.config
        if self.landing:
            target = np.array([self.position[0], self.position[1], 0.0])
            speed = config.descent_mps
        elif self.setpoint is not None:
            target, speed = self.setpoint, config.speed_mps
        else:
            target, speed = self.position, config.speed_mps
        offset = target - self.position
        distance = float(np.linalg.norm(offset))
        # Never overshoot: at most the speed, and no more than the distance left in this step.
        commanded = offset / distance * min(speed, distance / dt) if distance > 1e-12 else np.zeros(3)
        blend = 1.0 if config.lag_s == 0 else 1.0 - math.exp(-dt / config.lag_s)
        self.velocity = self.velocity + (commanded - self.velocity) * blend
        self.position = self.position + self.velocity * dt
        self.battery = max(0.0, self.battery - config.drain_per_s * dt)
        if self.landing and self.position[2] <= LANDED_BELOW_M:
            self.position[2] = 0.0
            self.velocity = np.zeros(3)
            self.landed = True

    @property
    def on_ground(self) -> bool:
        """What its landed state reports: landed, or still on the ground before its take-off."""
        return self.landed or float(self.position[2]) <= LANDED_BELOW_M

    def active_fault(self, now_s: float) -> str | None:
        if self.started_s is None:
            return None
        t = now_s - self.started_s
        for fault in self.config.faults:
            if fault.active(t):
                return fault.kind
        return None

    def report(self, now_s: float) -> Telemetry:
        """The telemetry published at ``now_s`` (stamped with it)."""
        fault = self.active_fault(now_s)
        if fault == "freeze" and self._last_report is not None:
            return self._last_report
        position = self.position.copy()
        if self.config.noise_m > 0 and not self.landed:
            position[:2] += self._rng.normal(0.0, self.config.noise_m, size=2)
        if fault == "dropout":
            reported = None
        elif fault == "nan":
            reported = (math.nan, math.nan, math.nan)
        elif fault == "jump":
            reported = (float(position[0]) + self.config.jump_m, float(position[1]), float(position[2]))
        elif fault == "off_map":
            reported = (*OFF_MAP_POSITION, float(position[2]))
        else:
            reported = (float(position[0]), float(position[1]), float(position[2]))
        telemetry = Telemetry(position=reported, stamp_s=now_s, battery=self.battery, landed=self.on_ground)
        if reported is not None:
            self._last_report = telemetry
        return telemetry


@dataclass(frozen=True)
class RecordedTrack:
    """One UAV's recorded trajectory, one entry per mission step (a bag's world states).

    Replayed paced by the live mission: while the mission is at step t the vehicle heads for the
    recorded position of step t + 1, and lands where the record shows it landed.
    """

    positions: np.ndarray  # float64 [S, 3], ENU metres at the start of each recorded step
    landed: np.ndarray  # bool [S]

    def __post_init__(self) -> None:
        if len(self.positions) == 0 or len(self.positions) != len(self.landed):
            raise ValueError("a recorded track needs one position and one landed flag per step, at least one")

    def target(self, step: int) -> tuple[np.ndarray, bool]:
        """(position to head for, land) while the live mission is at ``step``."""
        index = min(max(step + 1, 0), len(self.positions) - 1)
        return self.positions[index], bool(self.landed[index])
