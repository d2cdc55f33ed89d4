"""The dynamic state of N missions at once, as padded numpy arrays.

CONTRACT (the simulator writes it, observations/safety/learner/nodes read it): one mission is
``N = 1``. Missions in a batch may have different numbers of UAVs and devices; arrays are padded to
the largest and ``uav_mask`` / ``device_mask`` say which entries exist. Cells follow
``uav_harvest.sim.types`` (x east, y north). A UAV is *active* (phi = 1) when it exists and is
FLYING; landed and crashed UAVs keep their cell but do not block it.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from uav_harvest.sim.types import UavStatus

#: UavStatus.FLYING as a plain int: numpy compares an IntEnum member through a slow generic conversion.
_FLYING = int(UavStatus.FLYING)


@dataclass
class MissionBatch:
    uav_cell: np.ndarray  # int32 [N, I, 2]
    flight_time_left: np.ndarray  # int32 [N, I], steps of flight time left (b_i in the paper)
    uav_status: np.ndarray  # int8 [N, I], UavStatus
    uav_mask: np.ndarray  # bool [N, I], the UAV exists in this mission
    device_cell: np.ndarray  # int32 [N, K, 2]
    device_data_initial: np.ndarray  # float64 [N, K]
    device_data_left: np.ndarray  # float64 [N, K], D_k(t)
    device_mask: np.ndarray  # bool [N, K], the device exists in this mission
    step: np.ndarray  # int32 [N], mission time step t

    @property
    def num_missions(self) -> int:
        return int(self.uav_cell.shape[0])

    @property
    def uav_active(self) -> np.ndarray:
        """phi_i(t): exists and is flying, bool [N, I]."""
        return self.uav_mask & (self.uav_status == _FLYING)

    @property
    def done(self) -> np.ndarray:
        """A mission is over when no UAV is active, bool [N]."""
        return np.asarray(~self.uav_active.any(axis=1))

    def copy(self) -> MissionBatch:
        return MissionBatch(**{f.name: getattr(self, f.name).copy() for f in fields(self)})

    def select(self, index: np.ndarray | slice | int) -> MissionBatch:
        """The missions at ``index`` (kept as a batch: an int gives N = 1)."""
        if isinstance(index, (int, np.integer)):
            index = slice(int(index), int(index) + 1)
        return MissionBatch(**{f.name: getattr(self, f.name)[index].copy() for f in fields(self)})

    @staticmethod
    def concatenate(batches: list[MissionBatch]) -> MissionBatch:
        """The missions of ``batches`` (same UAV and device widths) one after another."""
        return MissionBatch(
            **{f.name: np.concatenate([getattr(b, f.name) for b in batches]) for f in fields(MissionBatch)}
        )
