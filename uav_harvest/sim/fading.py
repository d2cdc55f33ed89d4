"""Counter-based shadow-fading noise: a standard normal for every (mission seed, step, UAV, slot, device).

A stateful generator would make the noise depend on how missions are batched and on how many values
were drawn before. Hashing the coordinates of each sample instead (splitmix64 finalizer, then
Box-Muller) gives the same value whether a mission is stepped alone or inside a batch, and lets a later
re-simulation (e.g. from a recorded bag) reproduce the exact fading from the mission seed alone.
"""
from __future__ import annotations

import numpy as np

_GOLDEN_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_MIX_1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX_2 = np.uint64(0x94D049BB133111EB)
#: Separates the fading stream from any other use of the same mission seed.
_FADING_DOMAIN = np.uint64(0x5AD0F11E5EED0001)

# Bit layout of the per-sample counter: step (32 bits) | uav (8) | slot (8) | device (16).
MAX_UAVS = 1 << 8
MAX_SLOTS = 1 << 8
MAX_DEVICES = 1 << 16
MAX_STEPS = 1 << 32


def _mix64(values: np.ndarray) -> np.ndarray:
    """splitmix64's output function: a bijective avalanche of uint64 values (wraps modulo 2**64)."""
    z = values.copy()
    z ^= z >> np.uint64(30)
    z *= _MIX_1
    z ^= z >> np.uint64(27)
    z *= _MIX_2
    z ^= z >> np.uint64(31)
    return z


def seed_keys(mission_seeds: np.ndarray) -> np.ndarray:
    """One well-mixed 64-bit key per mission seed (nearby seeds give unrelated streams), uint64 [N]."""
    seeds = np.asarray(mission_seeds).astype(np.uint64)
    return _mix64(seeds ^ _FADING_DOMAIN)


def standard_normals(
    mission_keys: np.ndarray, steps: np.ndarray, num_uavs: int, num_slots: int, num_devices: int
) -> np.ndarray:
    """N(0, 1) samples of shape [N, num_uavs, num_slots, num_devices] for each mission's current step.

    ``mission_keys`` comes from :func:`seed_keys`; ``steps`` is the mission time step t of each mission.
    Entry [n, i, s, k] depends only on (key[n], steps[n], i, s, k).
    """
    if num_uavs > MAX_UAVS or num_slots > MAX_SLOTS or num_devices > MAX_DEVICES:
        raise ValueError(
            f"fading counter supports at most {MAX_UAVS} UAVs, {MAX_SLOTS} slots and {MAX_DEVICES} devices"
        )
    steps64 = np.asarray(steps).astype(np.uint64)
    uav = np.arange(num_uavs, dtype=np.uint64)[:, None, None] << np.uint64(24)
    slot = np.arange(num_slots, dtype=np.uint64)[None, :, None] << np.uint64(16)
    device = np.arange(num_devices, dtype=np.uint64)[None, None, :]
    counter = (steps64[:, None, None, None] << np.uint64(32)) | (uav | slot | device)[None]
    # splitmix64: state = key + (counter + 1) * gamma, output = mix(state).
    bits = _mix64(
        np.asarray(mission_keys, dtype=np.uint64)[:, None, None, None] + (counter + np.uint64(1)) * _GOLDEN_GAMMA
    )
    # Two 32-bit uniforms per sample; u1 in (0, 1] so the logarithm stays finite (tails up to ~6.7 sigma).
    u1 = ((bits >> np.uint64(32)).astype(np.float64) + 1.0) * (1.0 / 4294967296.0)
    u2 = (bits & np.uint64(0xFFFFFFFF)).astype(np.float64) * (1.0 / 4294967296.0)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)
