"""A PettingZoo ``ParallelEnv`` over one mission of the batched :class:`~uav_harvest.sim.world.World`.

Agents are ``uav_0`` .. ``uav_{I-1}``; all act at once on the state at the start of the step (the
simultaneous observation model of the ROS graph). A UAV leaves ``agents`` once it has landed or
crashed. The observation is pluggable: any object with a gymnasium ``space`` and
``__call__(state, uav_index) -> array`` for mission 0 of ``state``; the default
:class:`RawObservation` is a flat vector of the raw state.
"""
from __future__ import annotations

import functools
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from uav_harvest.learning.observation import NUM_CHANNELS
from uav_harvest.learning.observation import ObservationBuilder as MapObservationBuilder
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import NUM_ACTIONS, Action
from uav_harvest.sim.world import StepResult, World, WorldConfig, mission_metrics

AGENT_PREFIX = "uav_"


class ObservationBuilder(Protocol):
    space: spaces.Space

    def __call__(self, state: MissionBatch, uav_index: int) -> Any: ...


def _largest(fixed: Any, explicit_count: int | None, range_high: Any) -> float:
    if fixed is not None:
        return float(np.max(np.asarray(fixed, dtype=np.float64)))
    if explicit_count is not None:
        return float(explicit_count)
    return float(range_high)


class RawObservation:
    """Flat float32 vector: own [x, y, flight time], then per UAV slot [x, y, flight time, active],
    then per device slot [x, y, data left]; absent UAVs / devices are zeros."""

    def __init__(
        self, grid_map: GridMap, max_uavs: int, max_devices: int, max_flight_time: float, max_data: float
    ) -> None:
        self.max_uavs, self.max_devices = max_uavs, max_devices
        own = [grid_map.width - 1, grid_map.height - 1, max_flight_time]
        uav = [grid_map.width - 1, grid_map.height - 1, max_flight_time, 1.0]
        device = [grid_map.width - 1, grid_map.height - 1, max_data]
        high = np.array(own + uav * max_uavs + device * max_devices, dtype=np.float32)
        self.space = spaces.Box(low=np.zeros_like(high), high=high, dtype=np.float32)

    def __call__(self, state: MissionBatch, uav_index: int) -> np.ndarray:
        own = np.array([*state.uav_cell[0, uav_index], state.flight_time_left[0, uav_index]], dtype=np.float32)
        uavs = np.zeros((self.max_uavs, 4), dtype=np.float32)
        count = min(self.max_uavs, state.uav_mask.shape[1])
        mask = state.uav_mask[0, :count]
        uavs[:count, 0:2] = state.uav_cell[0, :count]
        uavs[:count, 2] = np.maximum(state.flight_time_left[0, :count], 0)
        uavs[:count, 3] = state.uav_active[0, :count]
        uavs[:count][~mask] = 0.0
        devices = np.zeros((self.max_devices, 3), dtype=np.float32)
        count = min(self.max_devices, state.device_mask.shape[1])
        devices[:count, 0:2] = state.device_cell[0, :count]
        devices[:count, 2] = state.device_data_left[0, :count]
        devices[:count][~state.device_mask[0, :count]] = 0.0
        own[2] = max(own[2], 0.0)
        return np.concatenate([own, uavs.ravel(), devices.ravel()])


class MapObservation:
    """The paper's map observation (``uav_harvest.learning.observation``) as a gymnasium Dict space:
    ``global_map`` [6, Gx, Gy], ``local_map`` [6, l, l], ``flight_time`` [1], all float32."""

    def __init__(self, grid_map: GridMap, config: Any = None) -> None:
        self.builder = MapObservationBuilder(grid_map, config)
        local = self.builder.local_size
        self.space: spaces.Space = spaces.Dict(
            {
                "global_map": spaces.Box(0.0, np.inf, (NUM_CHANNELS, *self.builder.global_shape), np.float32),
                "local_map": spaces.Box(0.0, np.inf, (NUM_CHANNELS, local, local), np.float32),
                "flight_time": spaces.Box(0.0, np.inf, (1,), np.float32),
            }
        )

    def __call__(self, state: MissionBatch, uav_index: int) -> dict[str, np.ndarray]:
        observation = self.builder.build(state, np.array([[0, uav_index]]))
        return {
            "global_map": observation.global_map[0],
            "local_map": observation.local_map[0],
            "flight_time": observation.flight_time[:1],
        }


class UavHarvestParallelEnv(ParallelEnv):
    """One mission at a time; scenarios are sampled from ``spec`` (seeded by ``reset(seed=...)``)."""

    metadata = {"name": "uav_harvest_v0", "render_modes": []}

    def __init__(
        self,
        grid_map: GridMap,
        spec: ScenarioSpec | None = None,
        config: WorldConfig | None = None,
        los_table: np.ndarray | None = None,
        observation: ObservationBuilder | None = None,
    ) -> None:
        self.grid_map = grid_map
        self.spec = spec or ScenarioSpec()
        self.world = World(grid_map, config, los_table)
        ranges = self.spec.ranges if self.spec.ranges is not None else getattr(grid_map, "scenario_ranges", None)

        def high(key: str) -> Any:
            return None if ranges is None else getattr(ranges, key)[1]

        self.max_uavs = int(
            _largest(
                self.spec.num_uavs, None if self.spec.start_cells is None else len(self.spec.start_cells), high("uavs")
            )
        )
        max_devices = int(
            _largest(
                self.spec.num_devices,
                None if self.spec.device_cells is None else len(self.spec.device_cells),
                high("devices"),
            )
        )
        max_flight_time = _largest(self.spec.flight_time, None, high("flight_time"))
        max_data = _largest(self.spec.device_data, None, high("data"))
        self.observation_builder = observation or RawObservation(
            grid_map, self.max_uavs, max_devices, max_flight_time, max_data
        )
        self.possible_agents = [f"{AGENT_PREFIX}{i}" for i in range(self.max_uavs)]
        self.agents: list[str] = []
        self._action_space = spaces.Discrete(NUM_ACTIONS)
        self._episode_rng = np.random.default_rng()
        self.last_step: StepResult | None = None

    @functools.cache  # noqa: B019  (PettingZoo's documented idiom: one space object per agent)
    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_builder.space

    @functools.cache  # noqa: B019  (PettingZoo's documented idiom: one space object per agent)
    def action_space(self, agent: str) -> spaces.Space:
        return self._action_space

    @staticmethod
    def uav_index(agent: str) -> int:
        return int(agent[len(AGENT_PREFIX) :])

    def _observations(self, agents: list[str]) -> dict[str, Any]:
        state = self.world.state
        return {agent: self.observation_builder(state, self.uav_index(agent)) for agent in agents}

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict[str, Any], dict[str, dict]]:
        if seed is not None:
            self._episode_rng = np.random.default_rng(seed)
            scenario_seed = int(seed)
        else:
            scenario_seed = int(self._episode_rng.integers(0, 2**63 - 1))
        scenario = sample_scenario(self.grid_map, self.spec, scenario_seed)
        if scenario.num_uavs > self.max_uavs:
            raise ValueError(f"scenario has {scenario.num_uavs} UAVs, the env was built for {self.max_uavs}")
        self.world.reset([scenario])
        self.agents = [f"{AGENT_PREFIX}{i}" for i in range(scenario.num_uavs)]
        self.last_step = None
        return self._observations(self.agents), {agent: {} for agent in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        acting = list(self.agents)
        requested = np.full((1, self.world.state.uav_mask.shape[1]), Action.HOVER, dtype=np.int8)
        for agent, action in actions.items():
            if agent in acting:
                requested[0, self.uav_index(agent)] = int(action)
        result = self.world.step(requested)
        self.last_step = result
        observations = self._observations(acting)
        rewards = {agent: float(result.rewards[0, self.uav_index(agent)]) for agent in acting}
        terminations = {agent: bool(result.terminal[0, self.uav_index(agent)]) for agent in acting}
        truncations = {agent: False for agent in acting}
        infos = {
            agent: {
                "executed_action": int(result.executed_actions[0, self.uav_index(agent)]),
                "safety_reason": int(result.reasons[0, self.uav_index(agent)]),
                "collected": float(result.collected[0, self.uav_index(agent)]),
            }
            for agent in acting
        }
        if result.done[0]:
            metrics = mission_metrics(result.state)
            for info in infos.values():
                info["successful_landing"] = bool(metrics.successful_landing[0])
                info["collection_ratio"] = float(metrics.collection_ratio[0])
        self.agents = [agent for agent in acting if not terminations[agent]]
        return observations, rewards, terminations, truncations, infos

    @property
    def mission_state(self) -> MissionBatch:
        """The mission's current state (N = 1)."""
        return self.world.state

    def render(self) -> None:  # no rendering; see the CLI's plotting commands
        return None

    def close(self) -> None:
        return None
