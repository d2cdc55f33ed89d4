"""The DDQN training loop (paper §V), ROS-free: used by ``uav-harvest train`` and the learner node.

Longer than the package's ~600 lines per file, for a reason: it is one class, whose acting, learning,
memory filling, held evaluation and checkpoints all read and write the same run state (networks,
memories, missions in progress, counters). What does not need that state lives beside it: the run
folder's files and how a run is opened (``run_files.py``, ``run_folder.py``), a session's bookkeeping
(``session.py``), what a checkpoint keeps of the trainer (``trainer_state.py``) and the minibatch mix
(``minibatch.py``).

What one run does (paper §V-B and §V-D, Table "DDQN Hyperparameters"; the reference implementation's values):

0. **Demonstrations** (optional, DQfD; ``demonstrations.policy`` not ``none``): the greedy planner
   flies missions until the demonstration memory holds ``demonstrations.transitions``
   transitions (scenarios from their own seed stream), then ``demonstrations.pretrain_updates``
   updates learn from them alone. From then on every minibatch mixes ``batch_fraction`` of
   demonstrations into the agent's experience, with the large-margin loss on those rows
   (:meth:`~uav_harvest.learning.ddqn.DDQNAgent.loss`). Bags can fill the same memory
   (``uav-harvest train --from-bags DIR --demonstrations``).
1. **Pre-fill** the replay memory to ``replay_prefill`` transitions with uniformly random actions.
   Every flying UAV of every pre-fill mission gets its own random action, and its transition is
   stored with *that* action (the reference code applies most pre-fill actions to the wrong UAV;
   a bug of the reference code, not the method). Pre-fill steps do not count as training steps.
2. **Train**: ``parallel_missions`` (M) missions are stepped together in the batched
   :class:`~uav_harvest.sim.world.World`. Each flying UAV acts on its own observation with the one
   shared Q-network, by softmax exploration at temperature ``softmax_temperature`` (paper §V-D, Eq. (45));
   every UAV's transition goes into the one shared replay memory; a finished mission restarts at
   once with a scenario sampled anew from the map's ranges. A batched step is M *mission steps*
   and is followed by M x ``updates_per_step`` gradient updates on minibatches with combined
   experience replay, so there is one update per mission step (as in the reference) whatever M is.
   The step counter counts mission steps.
3. Every ``eval_every`` steps (and at the end) the greedy policy flies the held evaluation scenarios
   (fixed seeds ``HELD_EVAL_SEED ..``, the same for every run); the best one by collection ratio
   and landed is kept as ``checkpoint_best.pt`` and exported as ``policy_best.safetensors``.
4. Every ``checkpoint_every`` steps, at the end and on Ctrl-C, ``checkpoint_last.pt`` is written
   atomically with everything needed to continue bit-identically (:meth:`Trainer.resume`): the
   networks, the optimizer, the replay memory, the step and episode counters, the RNG states and
   the missions in progress (continued mid-episode, not restarted).

Training scenarios are keyed by (run seed, episode index) through ``numpy.random.SeedSequence``, so
they do not depend on M or on the order in which missions finish. Exploration and minibatch
sampling draw from one numpy Generator seeded with the run seed; evaluation draws from nothing, so
it cannot disturb the training stream.

Output folder: ``checkpoint_last.pt``, ``checkpoint_best.pt``, ``policy_best.safetensors``,
``policy_last.safetensors``, ``evaluations.jsonl`` (one line per evaluation), ``run_log.jsonl`` (one
line per :meth:`Trainer.train` session: start and end time, wall and process CPU seconds, steps and
updates before and after, the command line; what ``uav-harvest report`` states as training cost)
and ``tensorboard/``.
"""
from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.montecarlo import evaluate_policy
from uav_harvest.learning.config import LearningConfig
from uav_harvest.learning.fit import state_dict_mismatch
from uav_harvest.learning.nstep import NStepReturns
from uav_harvest.learning.observation import map_global_pool, map_local_size, observation_encoder
from uav_harvest.learning.replay import ReplayMemory, ReplaySample
from uav_harvest.learning.run_files import (
    CHECKPOINT_BEST,
    CHECKPOINT_LAST,
    EVALUATION_LOG,
    POLICY_BEST,
    POLICY_HISTORY_DIR,
    POLICY_LAST,
    TENSORBOARD_DIR,
    refuse_unresumable,
)
from uav_harvest.policy import BaselinePolicy, DqnPolicy, baseline_policy, dqn_policy_from_network, load_policy_spec
from uav_harvest.progress import bars_shown
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.safety import SafetyReason
from uav_harvest.sim.scenario import (
    MAX_SEED,
    Scenario,
    ScenarioSpec,
    batch_from_scenarios,
    derived_seed,
    sample_scenario,
)
from uav_harvest.sim.shadowing import los_table as compute_los_table
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import NUM_ACTIONS, Action, action_bits
from uav_harvest.sim.world import World, WorldConfig, mission_metrics
from uav_harvest.training.minibatch import MarginWeights, mixed_minibatch
from uav_harvest.training.session import (
    InterruptFlag,
    Session,
    UpdateWindow,
    progress_postfix,
    small_batch_convolutions,
)
from uav_harvest.training.trainer_state import (
    EpisodeReport,
    read_resumable,
    restore_trainer_state,
    trainer_state,
)

#: First scenario seed of the held evaluation set (far from the small seeds ``evaluate`` uses by default).
HELD_EVAL_SEED = 1 << 40
#: Missions stepped together while pre-filling the replay memory with random actions.
PREFILL_MISSIONS = 64
#: Up to this many acting agents, the forward pass runs without oneDNN (faster for tiny batches).
SMALL_BATCH = 16
#: Mission steps between TensorBoard scalars of the loss, Q and update rate.
LOG_EVERY = 100
#: Streams of SeedSequence-derived scenario seeds.
_TRAIN_STREAM, _PREFILL_STREAM, _DEMONSTRATION_STREAM = 1, 2, 3
#: Second entropy word of the generator of :func:`balanced_uav_count` (apart from the scenario's own draws).
_BALANCED_COUNT_STREAM = 1


def balanced_uav_count(uav_range: tuple[int, int], scenario_seed: int) -> int:
    """A UAV count in ``uav_range`` (inclusive) drawn with probability proportional to 1 / count.

    A mission with I UAVs gives I transitions per step, so uniform counts fill a replay memory with
    1 : 2 : 3 transitions of one-, two- and three-UAV missions; these weights make the shares equal.
    Reproducible per scenario seed, and independent of what ``sample_scenario`` draws from it.
    """
    low, high = int(uav_range[0]), int(uav_range[1])
    if not 1 <= low <= high:
        raise UserInputError(f"UAV count range ({low}, {high}): expected 1 <= low <= high")
    counts = np.arange(low, high + 1)
    weights = 1.0 / counts
    rng = np.random.default_rng([int(scenario_seed), _BALANCED_COUNT_STREAM])
    return int(rng.choice(counts, p=weights / weights.sum()))


def episode_scenario_seed(run_seed: int, stream: int, index: int) -> int:
    """Scenario seed of episode ``index`` of a run (independent of how many missions run in parallel)."""
    return derived_seed(run_seed, stream, index)


@dataclass
class TrainingOutcome:
    steps: int
    episodes: int
    updates: int
    interrupted: bool
    best_score: float | None  # best held-evaluation cral
    best_step: int | None
    last_evaluation: dict | None
    out_dir: str | None


def taken_actions(requested: np.ndarray, executed: np.ndarray, reasons: np.ndarray) -> np.ndarray:
    """The actions to learn from (same shape, int8): the requested ones (the paper: a safety rule's hover
    still teaches the requested action, with its penalty), except where the low-battery return flew the
    UAV home (reason LOW_BATTERY): those learn the action they took. The Trainer and the learner node
    both store their transitions with it."""
    flown_home = np.asarray(reasons) == SafetyReason.LOW_BATTERY
    return np.where(flown_home, executed, requested).astype(np.int8)


def stored_transitions(config: LearningConfig, requested: np.ndarray, executed: np.ndarray, reasons: np.ndarray,
                       rewards: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(actions int8, rewards) that the agent's own transitions store, by ``config.return_transitions``:
    "executed" stores :func:`taken_actions` with the step's rewards; "requested" stores the policy's
    request everywhere and adds ``return_penalty`` where the low-battery return replaced it (a blocker
    that teaches, Saunders et al. 2018; the next state is the one the return flew to)."""
    if config.return_transitions == "executed":
        return taken_actions(requested, executed, reasons), rewards
    overridden = (np.asarray(reasons) == SafetyReason.LOW_BATTERY) & (np.asarray(executed) != np.asarray(requested))
    return np.asarray(requested).astype(np.int8), rewards + config.return_penalty * overridden


def _with_battery_inputs(weights: dict, widened: dict) -> dict:
    """``weights`` of a Q-network with one scalar input made to fit ``widened`` (the state dict of the same
    network with the battery inputs): the first dense layer gets zero columns for the two new scalars,
    the last columns of its input (so the network computes the same Q-values)."""
    import torch  # deferred: torch

    weights = dict(weights)
    name = "head.0.weight"
    old, new = weights[name], widened[name]
    if old.shape[0] == new.shape[0] and new.shape[1] == old.shape[1] + 2:
        weights[name] = torch.cat([old, torch.zeros(old.shape[0], 2, dtype=old.dtype)], dim=1)
    return weights


def _agent_keys(agents: np.ndarray) -> list[tuple[int, int]]:
    """The n-step stream key of each (mission slot, UAV) row."""
    return [(int(mission), int(uav)) for mission, uav in agents]


def _crossed(before: int, after: int, every: int) -> bool:
    return every > 0 and after // every > before // every


class Trainer:
    """One DDQN training run on one map (see the module docstring).

    ``out_dir`` None keeps everything in memory (no checkpoints, no TensorBoard). ``los_table``
    defaults to the map's (cached on disk). ``device`` is where the networks live.
    """

    def __init__(self, grid_map: GridMap, config: LearningConfig | None = None, *, seed: int = 0,
                 out_dir: str | Path | None = None, los_table: np.ndarray | None = None,
                 world_config: WorldConfig | None = None, device: str = "cpu", progress: bool = True,
                 tensorboard: bool = True) -> None:
        import torch  # deferred: torch

        from uav_harvest.learning.ddqn import DDQNAgent  # deferred: torch

        if not 0 <= int(seed) <= MAX_SEED:
            raise UserInputError(f"seed must be in 0..{MAX_SEED}, got {seed}")
        self.grid_map = grid_map
        self.config = config if config is not None else LearningConfig()
        self.seed = int(seed)
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.device = device
        self.progress = progress
        self.tensorboard = tensorboard and self.out_dir is not None
        if los_table is None:
            los_table = compute_los_table(grid_map)
        self.los_table = los_table
        self.world_config = world_config or WorldConfig(return_reserve=self.config.return_reserve)
        ranges = grid_map.scenario_ranges
        self.max_uavs, self.max_devices = int(ranges.uavs[1]), int(ranges.devices[1])
        # Maps (the paper's agent) or scalars (its Fig. 4 comparison), by observation.kind.
        self.builder = observation_encoder(grid_map, self.config.observation, self.max_uavs, self.max_devices)
        self.spec = ScenarioSpec()

        # The initial weights come from the run seed without touching the caller's torch RNG.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            network = self.builder.network()
        self.agent = DDQNAgent(network, self.config, device)
        self.replay = ReplayMemory(self.config.replay_capacity, self.max_uavs, self.max_devices)
        # Kept apart and never overwritten by the agent's own experience (np.zeros costs nothing until used).
        self.demonstrations = ReplayMemory(self.config.demonstrations.transitions, self.max_uavs, self.max_devices)
        # n-step returns (n_step: 1 = the paper's 1-step transitions), one writer per memory.
        self.nstep = NStepReturns(self.replay, self.config.n_step, self.config.discount)
        self.demonstration_nstep = NStepReturns(self.demonstrations, self.config.n_step, self.config.discount)
        self._margin_weights = MarginWeights()  # recounted when the demonstrations change
        self._label_planner: BaselinePolicy | None = None  # greedy, for greedy_labels (built on first use)
        self.pretrain_updates_done = 0
        self.initialized_from: str | None = None
        self.rng = np.random.default_rng(self.seed)  # exploration, minibatches, pre-fill actions

        self.step = 0  # training mission steps
        self.episodes = 0  # finished training episodes
        self.episodes_started = 0
        self.prefilled = False
        self.best_score: float | None = None
        self.best_step: int | None = None
        self.last_eval_step: int | None = None
        self.last_evaluation: dict | None = None
        self.recent_episodes: deque[EpisodeReport] = deque(maxlen=100)
        self.timings = {name: 0.0 for name in ("act", "env", "replay", "sample", "update")}
        self._writer: Any = None  # torch's SummaryWriter once opened (torch deferred)
        self._eval_world: World | None = None

        self.world = World(grid_map, self.world_config, los_table)
        missions = self.config.parallel_missions
        self._mission_seed = np.zeros(missions, dtype=np.int64)
        self._start_missions(np.arange(missions), first=True)
        self.episode_return = np.zeros((missions, self.max_uavs))
        self.episode_length = np.zeros(missions, dtype=np.int64)

    # --- missions -------------------------------------------------------------------------------

    def _next_scenarios(self, count: int):
        seeds = [episode_scenario_seed(self.seed, _TRAIN_STREAM, self.episodes_started + j) for j in range(count)]
        self.episodes_started += count
        return [self._training_scenario(seed) for seed in seeds], np.array(seeds, dtype=np.int64)

    def _training_scenario(self, seed: int) -> Scenario:
        """The scenario of one of the run's own missions (training, pre-fill, demonstrations; not held)."""
        spec = self.spec
        if self.config.balance_uav_counts:
            spec = replace(spec, num_uavs=balanced_uav_count(self.grid_map.scenario_ranges.uavs, seed))
        return sample_scenario(self.grid_map, spec, seed)

    def initialize_from(self, source: str | Path) -> None:
        """Start from the weights of a policy (file, checkpoint or run folder of this map) instead of
        random ones: online and target network both, e.g. to continue a shipped policy in a new run.
        The optimizer, replay memory and counters stay fresh; the observation config must match."""

        policy = load_policy_spec(str(source), self.grid_map, kind=self.config.observation.kind)
        if not isinstance(policy, DqnPolicy):
            raise UserInputError(f"--init-from {source}: a baseline has no weights to start from")

        def resolved(config):  # null sizes are the map's own; policy files store them resolved
            return replace(config, local_size=map_local_size(self.grid_map, config),
                           global_pool=map_global_pool(self.grid_map, config))

        theirs, ours = resolved(policy.builder.config), resolved(self.config.observation)
        # A policy without the battery inputs can start one with them: its weights, zero on the new inputs.
        widen = ours.battery_inputs and not theirs.battery_inputs
        if widen:
            theirs = replace(theirs, battery_inputs=True)
        if theirs != ours:
            raise UserInputError(f"--init-from {source}: its observation config {asdict(theirs)} differs from this "
                                 f"run's {asdict(ours)}")
        weights = policy.network.state_dict()
        if widen:
            weights = _with_battery_inputs(weights, self.agent.online.state_dict())
        try:
            self.agent.online.load_state_dict(weights)
            self.agent.target.load_state_dict(weights)
        except RuntimeError as error:
            raise UserInputError(f"--init-from {source}: its network does not fit this run's "
                                 f"({state_dict_mismatch(error)})") from None
        self.initialized_from = str(source)

    def _start_missions(self, indices: np.ndarray, first: bool = False) -> None:
        scenarios, seeds = self._next_scenarios(len(indices))
        if first:
            # Fixed widths (the map's largest scenario) keep every later batch the same shape.
            batch = batch_from_scenarios(scenarios, self.max_uavs, self.max_devices)
            self.world.set_state(batch, seeds.astype(np.uint64))
        else:
            self.world.reset_missions(indices, scenarios)
            restarted = {int(index) for index in indices}
            self.nstep.end(keep=lambda key: key[0] not in restarted)  # a new mission is a new stream
        self._mission_seed[indices] = seeds

    # --- acting and learning ----------------------------------------------------------------------

    def act(self, state: MissionBatch, greedy: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Actions int8 [N, I] (HOVER where not flying) and the flying agents int [A, 2]; softmax unless ``greedy``."""
        agents = np.argwhere(state.uav_active)
        requested = np.full(state.uav_mask.shape, Action.HOVER, dtype=np.int8)
        if len(agents):
            observation = self.builder.build(state, agents)
            with small_batch_convolutions(len(agents) <= SMALL_BATCH and self.agent.device.type == "cpu"):
                requested[agents[:, 0], agents[:, 1]] = self.agent.act(observation, greedy=greedy, rng=self.rng)
        return requested, agents

    def learn(self, updates: int = 1, demonstrations_only: bool = False) -> list[dict[str, float]]:
        """``updates`` gradient updates on minibatches from the replay memory (also for the learner node)
        mixed with demonstrations when there are any; ``demonstrations_only`` for pre-training."""
        from uav_harvest.learning.ddqn import TrainingBatch  # deferred: torch

        reports = []
        clock = time.perf_counter
        for _ in range(updates):
            started = clock()
            sample, demonstrated = self._minibatch(demonstrations_only)
            batch = TrainingBatch.from_sample(
                sample,
                self.builder,
                self.device,
                demonstrations=demonstrated,
                action_weights=self._demonstration_action_weights(),
                discount=self.config.discount,
            )
            self._label_with_greedy(batch, sample, own_rows=len(sample) - demonstrated)
            sampled = clock()
            reports.append(self.agent.update(batch))
            self.timings["sample"] += sampled - started
            self.timings["update"] += clock() - sampled
        return reports

    def _label_with_greedy(self, batch, sample: ReplaySample, own_rows: int) -> None:
        """Greedy's labels for the agent's own rows of ``batch`` (``greedy_labels``; DAgger-style): the
        planner's action and the moves it rates as good, computed from each row's stored mission state."""
        weight = self.config.greedy_labels.weight_at(self.step)
        if weight <= 0 or own_rows <= 0:
            return
        import torch  # deferred: torch

        if self._label_planner is None:
            self._label_planner = baseline_policy("greedy", self.grid_map, los_table=self.los_table)
        own = slice(0, own_rows)
        _, equals = self._label_planner.act_with_equals(sample.state.select(own))
        bits = equals[np.arange(own_rows), sample.uav_index[own]]
        labels = np.zeros((len(sample), NUM_ACTIONS), dtype=bool)
        labels[own] = ((bits[:, None] >> np.arange(NUM_ACTIONS, dtype=np.uint8)) & 1).astype(bool)
        batch.guide_actions = torch.as_tensor(labels, device=self.device)
        batch.guide_weight = weight

    def _minibatch(self, demonstrations_only: bool = False) -> tuple[ReplaySample, int]:
        """A minibatch and how many of its rows (the last ones) are demonstrations (:func:`mixed_minibatch`)."""
        return mixed_minibatch(self.replay, self.demonstrations, self.config, self.rng, demonstrations_only)

    def _demonstration_action_weights(self) -> np.ndarray | None:
        """The margin loss's weight per action (:class:`MarginWeights`); None when not balanced."""
        return self._margin_weights.of(self.demonstrations, self.config.demonstrations.balance)

    def add_demonstrations(
        self,
        state: MissionBatch,
        agents: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_state: MissionBatch,
        terminal: np.ndarray,
        keys=None,
        equal_actions: np.ndarray | None = None,
    ) -> None:
        """Store demonstrated transitions (a planner's or recorded missions'), one per agent row;
        ``keys`` (one agent key per row, see :mod:`~uav_harvest.learning.nstep`) chains them into n-step ones;
        ``equal_actions``: per row, the bit mask of the actions as good as the one shown."""
        self.demonstration_nstep.add(state, agents, actions, rewards, next_state, terminal, keys, equal_actions)

    def collect_demonstrations(self) -> None:
        """Fill the demonstration memory with missions of ``demonstrations.policy`` (once; no-op for ``none``)."""
        settings = self.config.demonstrations
        target = settings.transitions
        if settings.policy == "none" or len(self.demonstrations) >= target:
            return

        planner = baseline_policy(settings.policy, self.grid_map, los_table=self.los_table)
        self._fly_into(
            self.demonstrations,
            target,
            _DEMONSTRATION_STREAM,
            planner.act_with_equals if settings.equal_moves else planner.act,
            f"{settings.policy} demonstrations",
        )

    def _fly_into(
        self, memory, target: int, stream: int, choose_actions: Callable[[MissionBatch], Any], description: str
    ) -> None:
        """Fly ``PREFILL_MISSIONS`` missions at a time (scenarios of seed ``stream``) with ``choose_actions``
        until ``memory`` holds ``target`` transitions, each UAV's stored with its own requested action.
        ``choose_actions`` returns the actions, or (actions, bit masks of the equally good ones)."""
        world = World(self.grid_map, self.world_config, self.los_table)
        writer = NStepReturns(memory, self.config.n_step, self.config.discount)
        index = 0

        def scenarios(count: int):
            nonlocal index
            seeds = [episode_scenario_seed(self.seed, stream, index + j) for j in range(count)]
            index += count
            return [self._training_scenario(s) for s in seeds], seeds

        chosen, seeds = scenarios(PREFILL_MISSIONS)
        world.set_state(batch_from_scenarios(chosen, self.max_uavs, self.max_devices), seeds)
        bar = self._bar(total=target, initial=len(memory), desc=description, unit="transition")
        while len(memory) < target:
            state = world.state
            agents = np.argwhere(state.uav_active)[: target - len(memory)]
            chosen = choose_actions(state)
            requested, equals = chosen if isinstance(chosen, tuple) else (chosen, None)
            result = world.step(requested)
            rows, uavs = agents[:, 0], agents[:, 1]
            taken = taken_actions(requested, result.executed_actions, result.reasons)
            if equals is not None:  # a UAV flown home had one action: the one it took
                equals = np.where(taken != requested, action_bits(taken), equals)
            before = len(memory)
            writer.add(
                state,
                agents,
                taken[rows, uavs],
                result.rewards[rows, uavs],
                result.state,
                result.terminal[rows, uavs],
                keys=_agent_keys(agents),
                equal_actions=None if equals is None else equals[rows, uavs],
            )
            bar.update(len(memory) - before)
            finished = np.flatnonzero(result.done)
            if len(finished):
                world.reset_missions(finished, scenarios(len(finished))[0])
        bar.close()

    def pretrain(self, should_stop: Callable[[], bool] | None = None) -> bool:
        """``demonstrations.pretrain_updates`` updates on the demonstrations alone (resumable, once);
        checks ``should_stop`` every 100 updates; True when pre-training is complete."""
        remaining = self.config.demonstrations.pretrain_updates - self.pretrain_updates_done
        if remaining <= 0 or not len(self.demonstrations):
            return True
        bar = self._bar(
            total=self.config.demonstrations.pretrain_updates,
            initial=self.pretrain_updates_done,
            desc="pre-train on demonstrations",
            unit="update",
        )
        try:
            while remaining > 0:
                if should_stop is not None and should_stop():
                    return False
                chunk = min(100, remaining)
                reports = self.learn(chunk, demonstrations_only=True)
                before = self.pretrain_updates_done
                self.pretrain_updates_done += chunk
                remaining -= chunk
                bar.update(chunk)
                bar.set_postfix(
                    loss=f"{reports[-1]['loss']:.3g}", margin=f"{reports[-1].get('margin_loss', 0):.3g}", refresh=False
                )
                if self._writer is not None:
                    self._writer.add_scalar("pretrain/loss", reports[-1]["loss"], self.pretrain_updates_done)
                    self._writer.add_scalar(
                        "pretrain/margin_loss", reports[-1].get("margin_loss", 0.0), self.pretrain_updates_done
                    )
                if self.out_dir is not None and _crossed(
                    before, self.pretrain_updates_done, self.config.checkpoint_every
                ):
                    self.save_checkpoint()
        finally:
            bar.close()
        self._evaluate_and_keep_best()  # what imitation alone reached (step 0 in evaluations.jsonl)
        return True

    def add_transitions(
        self,
        state: MissionBatch,
        agents: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_state: MissionBatch,
        terminal: np.ndarray,
        keys=None,
    ) -> None:
        """Store one transition per agent row (the learner node feeds transitions from DDS here);
        ``keys`` (one agent key per row, see :mod:`~uav_harvest.learning.nstep`) chains them into n-step ones."""
        self.nstep.add(state, agents, actions, rewards, next_state, terminal, keys)

    def prefill(self) -> None:
        """Fill the replay memory to ``replay_prefill`` transitions with uniformly random actions (once)."""
        if self.prefilled:
            return
        target = self.config.replay_prefill
        if len(self.replay) < target:
            # One random action per UAV, stored with that same UAV's transition.
            self._fly_into(
                self.replay,
                target,
                _PREFILL_STREAM,
                lambda state: self.rng.integers(0, NUM_ACTIONS, size=state.uav_mask.shape).astype(np.int8),
                "pre-fill",
            )
        self.prefilled = True

    def train_step(self) -> list[dict[str, float]]:
        """One batched step of the M missions (M mission steps), then M x ``updates_per_step`` updates."""
        self.collect_demonstrations()
        self.pretrain()
        self.prefill()
        clock = time.perf_counter
        started = clock()
        state = self.world.state
        requested, agents = self.act(state)
        acted = clock()
        result = self.world.step(requested)
        stepped = clock()
        rows, uavs = agents[:, 0], agents[:, 1]
        taken, rewards = stored_transitions(self.config, requested, result.executed_actions, result.reasons,
                                            result.rewards)
        self.nstep.add(
            state,
            agents,
            taken[rows, uavs],
            rewards[rows, uavs],
            result.state,
            result.terminal[rows, uavs],
            keys=_agent_keys(agents),
        )
        missions = self.config.parallel_missions
        self.episode_return += result.rewards
        self.episode_length += 1
        finished = np.flatnonzero(result.done)
        if len(finished):
            self._finish_episodes(finished, result.state, self.step + missions)
        self.timings["act"] += acted - started
        self.timings["env"] += stepped - acted
        self.timings["replay"] += clock() - stepped
        reports = self.learn(missions * self.config.updates_per_step)
        self.step += missions
        return reports

    def _finish_episodes(self, finished: np.ndarray, final_state: MissionBatch, step: int) -> None:
        metrics = mission_metrics(final_state)
        num_uavs = final_state.uav_mask.sum(axis=1)
        for mission in finished.tolist():
            report = EpisodeReport(
                step=step,
                episode=self.episodes,
                seed=int(self._mission_seed[mission]),
                num_uavs=int(num_uavs[mission]),
                length=int(self.episode_length[mission]),
                episode_return=float(self.episode_return[mission].sum() / max(1, num_uavs[mission])),
                successful_landing=bool(metrics.successful_landing[mission]),
                collection_ratio=float(metrics.collection_ratio[mission]),
                cral=float(metrics.collection_ratio_and_landed[mission]),
            )
            self.episodes += 1
            self.recent_episodes.append(report)
            if self._writer is not None:
                for name in ("episode_return", "successful_landing", "collection_ratio", "cral", "length"):
                    self._writer.add_scalar(f"train/{name}", float(getattr(report, name)), step)
        self.episode_return[finished] = 0.0
        self.episode_length[finished] = 0
        self._start_missions(finished)

    # --- evaluation -------------------------------------------------------------------------------

    def greedy_policy(self):
        """The online network as a greedy :class:`~uav_harvest.policy.DqnPolicy` (shared weights)."""

        return dqn_policy_from_network(
            self.agent.online, self.grid_map, self.config.observation, f"DDQN at step {self.step}", self.device
        )

    def evaluate(self, episodes: int | None = None, progress: bool = False):
        """Greedy Monte Carlo evaluation on the held seeds
        (:class:`~uav_harvest.evaluation.montecarlo.EvaluationResult`)."""

        if self._eval_world is None:
            self._eval_world = World(self.grid_map, self.world_config, self.los_table)
        episodes = episodes if episodes is not None else self.config.eval_episodes
        result = evaluate_policy(
            self.grid_map,
            self.greedy_policy(),
            episodes,
            seed=HELD_EVAL_SEED,
            world=self._eval_world,
            progress=progress,
            description="held evaluation",
        )
        result.info["step"] = self.step
        result.info["updates"] = self.agent.updates  # pre-training included (learning curves at equal updates)
        return result

    def _evaluate_and_keep_best(self) -> dict:
        result = self.evaluate(progress=self.progress)
        summary = result.summary()
        self.last_eval_step, self.last_evaluation = self.step, summary
        score = summary["cral"]
        improved = self.best_score is None or score > self.best_score
        if improved:
            self.best_score, self.best_step = float(score), self.step
        summary["best"] = improved
        if self._writer is not None:
            for name in ("successful_landing", "collection_ratio", "cral", "mean_return"):
                self._writer.add_scalar(f"eval/{name}", summary[name], self.step)
        if self.out_dir is not None:
            if improved:
                self.save_checkpoint(self.out_dir / CHECKPOINT_BEST, with_replay=False)
                self.export_policy(self.out_dir / POLICY_BEST)
            with open(self.out_dir / EVALUATION_LOG, "a") as log:
                log.write(json.dumps(summary) + "\n")
        return summary

    # --- files ------------------------------------------------------------------------------------

    def export_policy(self, path: str | Path) -> None:
        from uav_harvest.learning.checkpoint import save_policy  # deferred: torch

        save_policy(path, self.agent.online, self.grid_map, self.config.observation, self.config.return_reserve)

    def save_checkpoint(self, path: str | Path | None = None, with_replay: bool = True, snapshot: bool = True) -> Path:
        """Write a checkpoint atomically (default ``<out_dir>/checkpoint_last.pt``); with ``keep_policies``
        and ``snapshot`` also its policy as ``policies/policy_<step>.safetensors``."""
        from uav_harvest.learning.checkpoint import save_checkpoint  # deferred: torch

        if path is None:
            if self.out_dir is None:
                raise ValueError("no out_dir: give the checkpoint path")
            path = self.out_dir / CHECKPOINT_LAST
        path = Path(path)
        extra = {"trainer": trainer_state(self)}
        if with_replay:
            extra["demonstrations"] = self.demonstrations.state_dict()
        save_checkpoint(
            path,
            agent=self.agent,
            config=self.config,
            grid_map=self.grid_map,
            step=self.step,
            numpy_rng=self.rng,
            replay=self.replay if with_replay else None,
            extra=extra,
        )
        if snapshot and self.config.keep_policies and self.out_dir is not None:
            self.export_policy(self.out_dir / POLICY_HISTORY_DIR / f"policy_{self.step}.safetensors")
        return path

    @classmethod
    def resume(
        cls, out_dir: str | Path, grid_map: GridMap, *, run_overrides: dict[str, Any] | None = None, **kwargs: Any
    ) -> Trainer:
        """Continue the run in ``out_dir`` exactly where its ``checkpoint_last.pt`` left it.

        The stored config is used; ``run_overrides`` may change only
        :data:`~uav_harvest.training.run_folder.RESUMABLE_KEYS`. Callers open runs with
        :func:`~uav_harvest.training.run_folder.open_run`, which also checks what a user asked for.
        A changed ``learning_rate`` applies from the next update on and is stored in the checkpoints
        (``run_log.jsonl`` records the rate of every session).
        """
        out_dir = Path(out_dir)
        path = out_dir / CHECKPOINT_LAST
        if not path.is_file():
            raise UserInputError(f"{out_dir}: no {CHECKPOINT_LAST} to resume from")
        checkpoint, saved = read_resumable(path, grid_map)
        overrides = dict(run_overrides or {})
        refuse_unresumable(overrides, checkpoint.config.to_dict())
        trainer = cls(grid_map, checkpoint.config.replace(**overrides), seed=int(saved["seed"]), out_dir=out_dir,
                      **kwargs)
        restore_trainer_state(trainer, checkpoint, path)
        return trainer

    # --- the loop ---------------------------------------------------------------------------------

    def _bar(self, **kwargs):
        return tqdm(disable=not bars_shown(self.progress), dynamic_ncols=True, leave=False, **kwargs)

    def _open_writer(self) -> None:
        if self.tensorboard and self._writer is None:
            from torch.utils.tensorboard import SummaryWriter  # deferred: torch

            # purge_step drops events an interrupted run logged after its last checkpoint.
            assert self.out_dir is not None  # tensorboard is on only with an out_dir
            self._writer = SummaryWriter(log_dir=str(self.out_dir / TENSORBOARD_DIR), purge_step=self.step or None)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def train(
        self,
        total_steps: int,
        *,
        on_step: Callable[[Trainer, list[dict[str, float]]], None] | None = None,
        handle_interrupt: bool = True,
    ) -> TrainingOutcome:
        """Train until ``total_steps`` mission steps (counted from the run's start, so resuming continues).

        ``on_step(trainer, update_reports)`` is called after every batched step. With
        ``handle_interrupt`` (main thread only) Ctrl-C stops at the next step boundary and writes
        the checkpoint; a second Ctrl-C aborts at once.
        """
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        self._open_writer()
        interrupted = False
        session = Session(steps=self.step, updates=self.agent.updates)
        outcome = "error"
        try:
            with InterruptFlag(handle_interrupt) as interrupt:
                self.collect_demonstrations()
                if self.pretrain(lambda: interrupt.requested):
                    self.prefill()
                bar = self._bar(total=total_steps, initial=min(self.step, total_steps), desc="train", unit="step")
                window = UpdateWindow()
                while self.step < total_steps and not interrupt.requested:
                    before = self.step
                    reports = self.train_step()
                    if on_step is not None:
                        on_step(self, reports)
                    window.add(reports)
                    bar.update(self.step - before)
                    if _crossed(before, self.step, LOG_EVERY) or self.step >= total_steps:
                        logged = window.updates
                        loss, q_mean, updates_per_s = window.close()
                        if self._writer is not None and logged:
                            self._writer.add_scalar("train/loss", loss, self.step)
                            self._writer.add_scalar("train/q_mean", q_mean, self.step)
                            self._writer.add_scalar("train/updates_per_s", updates_per_s, self.step)
                            self._writer.add_scalar("train/learning_rate", self.config.learning_rate, self.step)
                        bar.set_postfix(progress_postfix(loss, q_mean, updates_per_s, self.recent_episodes,
                                                         self.best_score), refresh=False)
                    if _crossed(before, self.step, self.config.eval_every):
                        self._evaluate_and_keep_best()
                    if self.out_dir is not None and _crossed(before, self.step, self.config.checkpoint_every):
                        self.save_checkpoint()
                interrupted = interrupt.requested
                bar.close()
                if not interrupted and self.last_eval_step != self.step:
                    self._evaluate_and_keep_best()
                if self.out_dir is not None:
                    self.save_checkpoint(snapshot=not interrupted)
                    self.export_policy(self.out_dir / POLICY_LAST)
            outcome = "interrupted" if interrupted else "finished"
        finally:
            if self._writer is not None:
                self._writer.flush()
            if self.out_dir is not None:  # what this session cost: the training cost of the report
                session.log_line(self.out_dir, steps=self.step, updates=self.agent.updates,
                                 pretrain_updates=self.pretrain_updates_done, episodes=self.episodes,
                                 outcome=outcome, observation_kind=self.config.observation.kind,
                                 learning_rate=self.config.learning_rate,
                                 balance_uav_counts=self.config.balance_uav_counts, device=str(self.device))
        return TrainingOutcome(
            steps=self.step,
            episodes=self.episodes,
            updates=self.agent.updates,
            interrupted=interrupted,
            best_score=self.best_score,
            best_step=self.best_step,
            last_evaluation=self.last_evaluation,
            out_dir=str(self.out_dir) if self.out_dir is not None else None,
        )
