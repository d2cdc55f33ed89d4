"""UAV-to-ground link model (paper §II-B): LoS/NLoS log-distance path loss with shadow fading.

SNR = K * d^-alpha * 10^(eta/10), eta ~ N(0, sigma_e) dB, rate = log2(1 + SNR) per communication slot.
K is calibrated from the map's cell-edge SNR: with the LoS exponent, the SNR at d0 (half the map
diagonal, sqrt(2) * 0.5 * M * cell_size on the square benchmark maps) equals the cell-edge SNR.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from uav_harvest.sim.maps import GridMap


@dataclass(frozen=True)
class ChannelConfig:
    """Channel constants (paper §II-B); defaults are the reference implementation's values."""

    uav_altitude_m: float = 10.0
    path_loss_exponent_los: float = 2.27
    path_loss_exponent_nlos: float = 3.64
    shadow_fading_std_los_db: float = math.sqrt(2.0)
    shadow_fading_std_nlos_db: float = math.sqrt(5.0)
    comm_slots_per_step: int = 4  # lambda
    fading: bool = True  # False: eta = 0 (deterministic rates, for tests and hand checks)

    def __post_init__(self) -> None:
        if self.comm_slots_per_step < 1:
            raise ValueError("comm_slots_per_step must be at least 1")


def reference_distance_m(grid_map: GridMap) -> float:
    """d0, where the LoS SNR equals the cell-edge SNR: half the map diagonal in metres.

    The reference uses sqrt(2) * 0.5 * M * cell_size for its square M x M maps; half the diagonal is
    the same number there and extends it to rectangular maps.
    """
    return 0.5 * math.hypot(grid_map.width, grid_map.height) * grid_map.cell_size


def snr_constant_db(grid_map: GridMap, config: ChannelConfig) -> float:
    """10 log10 K (P / sigma^2 in dB) from the map's cell-edge SNR."""
    d0 = reference_distance_m(grid_map)
    return grid_map.cell_edge_snr_db + 10.0 * config.path_loss_exponent_los * math.log10(d0)


def mean_snr_db(distance_m: np.ndarray, los: np.ndarray | bool, k_db: float, config: ChannelConfig) -> np.ndarray:
    """SNR in dB without shadow fading at 3D distance ``distance_m``; ``los`` selects the exponent."""
    alpha = np.where(los, config.path_loss_exponent_los, config.path_loss_exponent_nlos)
    return k_db - 10.0 * alpha * np.log10(distance_m)


def rate_from_snr_db(snr_db: np.ndarray) -> np.ndarray:
    """Maximum achievable rate log2(1 + SNR): data units per communication slot."""
    return np.log2(1.0 + np.power(10.0, np.asarray(snr_db) / 10.0))


def los_lookup_cells(position_units: np.ndarray, slots: int, height: int) -> np.ndarray:
    """Cells int64 [..., 2] whose LoS state serves positions given in 1/``slots``-cell units [..., 2].

    Rounds half to even as the reference does, x as a column and y as a row counted from the north
    edge (row = H - 1 - y), so a vertical half-step picks the reference's cell on maps of any height.
    """
    x_cell = np.round(position_units[..., 0] / slots)
    row_units = (height - 1) * slots - position_units[..., 1]
    y_cell = (height - 1) - np.round(row_units / slots)
    return np.stack([x_cell, y_cell], axis=-1).astype(np.int64)


class ChannelTables:
    """Per-map precomputation: mean SNR for every (LoS, |dx|, |dy|) at 1/lambda-cell resolution.

    Inside a move the UAV is at ``cell + delta * (s + 1) / lambda``, so every UAV-device offset is a
    whole number of 1/lambda cells; the table replaces distance, power and logarithm in the hot path.
    """

    def __init__(self, grid_map: GridMap, los_table: np.ndarray, config: ChannelConfig) -> None:
        expected = (grid_map.width, grid_map.height, grid_map.width, grid_map.height)
        if los_table.shape != expected:
            raise ValueError(f"LoS table has shape {los_table.shape}, expected {expected}")
        self.grid_map = grid_map
        self.config = config
        self.los_table = np.ascontiguousarray(los_table, dtype=bool)
        self.k_db = snr_constant_db(grid_map, config)
        slots = config.comm_slots_per_step
        # Offsets in units of 1/slots cell: |dx| in 0..slots*(W-1), |dy| in 0..slots*(H-1).
        dx = np.arange(slots * (grid_map.width - 1) + 1) * (grid_map.cell_size / slots)
        dy = np.arange(slots * (grid_map.height - 1) + 1) * (grid_map.cell_size / slots)
        distance = np.sqrt(dx[:, None] ** 2 + dy[None, :] ** 2 + config.uav_altitude_m**2)
        # Index 0 = NLoS, 1 = LoS, so a boolean LoS lookup indexes it directly.
        self.mean_snr_db = np.stack(
            [mean_snr_db(distance, False, self.k_db, config), mean_snr_db(distance, True, self.k_db, config)]
        )
        self.fading_std_db = np.array([config.shadow_fading_std_nlos_db, config.shadow_fading_std_los_db])

    @cached_property
    def mean_rate(self) -> np.ndarray:
        """Rates without fading, same indexing as ``mean_snr_db``."""
        return rate_from_snr_db(self.mean_snr_db)

    def slot_rates(
        self,
        uav_cell: np.ndarray,
        move_delta: np.ndarray,
        device_cell: np.ndarray,
        normals: np.ndarray | None,
    ) -> np.ndarray:
        """Rates for every UAV, communication slot and device: float64 [N, I, S, K].

        ``uav_cell`` [N, I, 2] and ``move_delta`` [N, I, 2] describe each UAV's move in this step,
        ``device_cell`` [N, K, 2]; ``normals`` [N, I, S, K] are standard normal fading samples, or None
        for no fading. Slot s samples the position at fraction (s + 1) / S of the move; its LoS state is
        looked up at that position rounded half to even (numpy's round, as the reference does) in the
        reference's own coordinates: x is the column, and the row counts from the map's first text row
        (the north edge), so y = H - 1 - row is rounded as a row. Rounding y itself would pick the
        other cell at every vertical half-step whenever H - 1 is odd.
        """
        slots = self.config.comm_slots_per_step
        steps = np.arange(1, slots + 1, dtype=np.int64)
        # Sub-positions in 1/slots-cell units, [N, I, S, 2].
        position_units = (
            uav_cell[:, :, None, :].astype(np.int64) * slots + move_delta[:, :, None, :] * steps[None, None, :, None]
        )
        los_cell = los_lookup_cells(position_units, slots, self.grid_map.height)
        device_units = device_cell.astype(np.int64) * slots  # [N, K, 2]
        offset = np.abs(device_units[:, None, None, :, :] - position_units[:, :, :, None, :])  # [N, I, S, K, 2]
        los = self.los_table[
            device_cell[:, None, None, :, 0],
            device_cell[:, None, None, :, 1],
            los_cell[:, :, :, None, 0],
            los_cell[:, :, :, None, 1],
        ]
        if normals is None:
            return self.mean_rate[los.astype(np.intp), offset[..., 0], offset[..., 1]]
        los_index = los.astype(np.intp)
        snr_db = self.mean_snr_db[los_index, offset[..., 0], offset[..., 1]] + self.fading_std_db[los_index] * normals
        return rate_from_snr_db(snr_db)
