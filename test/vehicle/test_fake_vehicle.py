"""The fake vehicle's dynamics (speed, lag, landing, battery), its noise and its telemetry faults."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uav_harvest.errors import UserInputError
from uav_harvest.vehicle.fake_vehicle import (
    OFF_MAP_POSITION,
    FakeVehicle,
    RecordedTrack,
    VehicleConfig,
    parse_faults,
)


def fly(vehicle: FakeVehicle, seconds: float, dt: float = 0.01) -> None:
    for _ in range(int(round(seconds / dt))):
        vehicle.step(dt)


def test_it_flies_to_the_setpoint_at_its_speed_without_overshooting():
    vehicle = FakeVehicle.at(VehicleConfig(speed_mps=5.0), 0.0, 0.0, 10.0)
    vehicle.command((10.0, 0.0, 10.0), now_s=0.0)
    fly(vehicle, 1.0)
    assert vehicle.position[0] == pytest.approx(5.0, abs=1e-6)
    fly(vehicle, 1.5)
    assert vehicle.position.tolist() == pytest.approx([10.0, 0.0, 10.0])
    fly(vehicle, 1.0)
    assert vehicle.position.tolist() == pytest.approx([10.0, 0.0, 10.0])


def test_lag_slows_the_start():
    fast = FakeVehicle.at(VehicleConfig(speed_mps=5.0), 0.0, 0.0, 10.0)
    lagging = FakeVehicle.at(VehicleConfig(speed_mps=5.0, lag_s=0.5), 0.0, 0.0, 10.0)
    for vehicle in (fast, lagging):
        vehicle.command((20.0, 0.0, 10.0), now_s=0.0)
        fly(vehicle, 0.5)
    assert lagging.position[0] < 0.6 * fast.position[0]
    fly(lagging, 6.0)
    assert lagging.position[0] == pytest.approx(20.0, abs=0.05)


def test_landing_descends_to_the_ground_and_drain_stops_there():
    vehicle = FakeVehicle.at(VehicleConfig(descent_mps=2.0, drain_per_s=0.01), 0.0, 0.0, 10.0)
    vehicle.land(now_s=0.0)
    vehicle.command((50.0, 0.0, 10.0), now_s=0.1)  # ignored once landing
    fly(vehicle, 4.0)
    assert not vehicle.landed and vehicle.position[2] == pytest.approx(2.0, abs=1e-6)
    fly(vehicle, 2.0)
    assert vehicle.landed and vehicle.position.tolist() == [0.0, 0.0, 0.0]
    battery = vehicle.battery
    assert battery == pytest.approx(1.0 - 0.01 * 5.0, abs=1e-3)
    fly(vehicle, 10.0)
    assert vehicle.battery == battery and vehicle.report(20.0).landed


def test_noise_is_seeded_and_only_in_the_report():
    config = VehicleConfig(noise_m=0.5, seed=3)
    a, b = FakeVehicle.at(config, 10.0, 20.0, 10.0), FakeVehicle.at(config, 10.0, 20.0, 10.0)
    reports = np.array([a.report(t).position for t in range(200)])
    assert reports.tolist() == [list(b.report(t).position) for t in range(200)]
    assert np.std(reports[:, 0]) == pytest.approx(0.5, rel=0.2) and a.position.tolist() == [10.0, 20.0, 10.0]


def test_fault_schedule_counts_from_the_first_setpoint():
    faults = parse_faults("dropout@1+1, nan@3+0.5,freeze@4+1,jump@6+0.5,off_map@7+0.5")
    vehicle = FakeVehicle.at(VehicleConfig(faults=faults, jump_m=40.0), 5.0, 5.0, 10.0)
    assert vehicle.report(100.0).position is not None  # no setpoint yet: no fault
    vehicle.command((5.0, 5.0, 10.0), now_s=100.0)
    assert vehicle.report(100.5).position == (5.0, 5.0, 10.0)
    assert vehicle.report(101.2).position is None
    assert all(math.isnan(v) for v in vehicle.report(103.1).position)
    last = vehicle.report(103.9)
    assert vehicle.report(104.5) is last and vehicle.report(104.5).stamp_s == 103.9
    assert vehicle.report(106.2).position == (45.0, 5.0, 10.0)
    assert vehicle.report(107.2).position[:2] == OFF_MAP_POSITION
    assert vehicle.report(108.0).position == (5.0, 5.0, 10.0)


@pytest.mark.parametrize("text", ["dropout", "dropout@1", "warp@1+2", "nan@-1+2", "nan@1+0", "nan@x+1"])
def test_bad_fault_schedules_are_refused(text):
    with pytest.raises(UserInputError, match="kind@start\\+duration"):
        parse_faults(text)


def test_recorded_track_heads_for_the_next_step():
    track = RecordedTrack(positions=np.array([[0, 0, 10], [10, 0, 10], [10, 0, 0]], dtype=float),
                          landed=np.array([False, False, True]))
    assert track.target(0)[0].tolist() == [10, 0, 10] and not track.target(0)[1]
    assert track.target(1)[1] and track.target(7)[1]
    with pytest.raises(ValueError):
        RecordedTrack(positions=np.zeros((0, 3)), landed=np.zeros(0, dtype=bool))
