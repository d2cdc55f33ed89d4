"""Hyper-parameters of the DDQN learner and of the observation, loaded from YAML.

Defaults are the paper's / reference implementation's values (paper §V; §V-D, Table "DDQN Hyperparameters"); the
bundled ``config/learning.yaml`` repeats them so users can see and edit them. Unknown keys and bad
values raise :class:`~uav_harvest.errors.UserInputError` naming the file and the key.
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from uav_harvest.errors import UserInputError
from uav_harvest.files import read_yaml
from uav_harvest.resources import share_path

#: Training length of the paper (paper §V-D, Table "DDQN Hyperparameters"), used when ``training_steps`` is null.
PAPER_TRAINING_STEPS = {"manhattan32": 3_000_000, "urban50": 4_000_000}


@dataclass(frozen=True)
class ObservationConfig:
    """How a state becomes an agent's observation (paper §IV).

    The paper and the reference implementation feed raw values (flight time in steps, up to 200;
    data in units, up to 20). Raw inputs of that size dominate the first dense layer, so by default
    the flight-time channel and the scalar flight time are divided by ``flight_time_divisor`` and
    the device-data channel by ``data_divisor``; set both to 1 for the reference's raw inputs.
    """

    local_size: int | None = None  # l: side of the central crop; null = the map's own (17)
    global_pool: int | None = None  # g: average-pooling cell; null = the map's own (3 / 5)
    flight_time_divisor: float = 100.0
    data_divisor: float = 20.0
    # Which UAVs appear in the flight-time channel B(t). The paper's Eq. maps b_i(t) of every UAV
    # (as does the reference code); "active" keeps only flying ones (landed UAVs then vanish).
    flight_time_map: Literal["all", "active"] = "all"
    # What the network sees: "maps" (the paper's centred global-local maps, above) or "scalar", the
    # concatenated values of the paper's map-vs-scalar comparison (paper §VI-B, Fig. 4, Eq. (46)):
    # ego cell and flight time, every UAV slot's cell, flight time and status, every device slot's
    # cell and data, fixed to the map's largest scenario, into a dense-only network. Only
    # ``flight_time_divisor`` and ``data_divisor`` apply to it besides the two keys below.
    kind: Literal["maps", "scalar"] = "maps"
    scalar_positions: Literal["absolute", "relative"] = "absolute"  # cells, or offsets from the ego UAV
    scalar_hidden: int = 256  # width of the scalar network's dense layers (paper "small": as the map agent's)
    scalar_hidden_layers: int = 3
    # Not in the paper: beside the flight time, the network's scalar input also gets the agent's spare
    # steps (flight time - steps home - 1) and its steps home (shortest flyable path to the landing zone,
    # sim.safety.ReturnPlanner.landing_distance), both divided by ``flight_time_divisor``: the deadline as
    # a number instead of something to infer from the pooled landing layer (maps kind only).
    battery_inputs: bool = False

    def __post_init__(self) -> None:
        _require(self.scalar_hidden >= 1, "scalar_hidden", "an integer >= 1", self.scalar_hidden)
        _require(self.scalar_hidden_layers >= 1, "scalar_hidden_layers", "an integer >= 1", self.scalar_hidden_layers)
        _require(self.local_size is None or (self.local_size >= 1 and self.local_size % 2 == 1), "local_size",
                 "an odd integer >= 1 or null", self.local_size)
        _require(self.global_pool is None or self.global_pool >= 1, "global_pool", "an integer >= 1 or null",
                 self.global_pool)
        _require(self.flight_time_divisor > 0, "flight_time_divisor", "a number > 0", self.flight_time_divisor)
        _require(self.data_divisor > 0, "data_divisor", "a number > 0", self.data_divisor)


@dataclass(frozen=True)
class DemonstrationConfig:
    """Learning from demonstrations as in DQfD (Hester et al. 2018), not in the paper.

    A second, permanent replay memory holds transitions of a planner's missions (or of recorded
    bags). Every minibatch mixes ``batch_fraction`` of demonstrations into the agent's own
    experience, and on the demonstrated transitions a large-margin loss
    ``max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E)`` (l = ``margin`` for a != a_E, 0 for a_E) makes the
    demonstrated action the greedy one by at least the margin. ``pretrain_updates`` updates on the
    demonstrations alone come before the agent acts (DQfD's pre-training phase).

    ``balance`` re-weights the margin loss per demonstrated action by ``(share of that action)^-balance``
    (0: every row counts the same, 1: every action counts the same). A planner lands once per mission
    and hovers only at a device, so without it the rare actions that decide landing and collection are
    the ones imitation gets wrong.

    ``equal_moves`` makes the margin loss set-valued: the greedy planner reports every move as short as
    the one it took (a diagonal goal is as near by either street; about a third of its moves), and
    the loss ``max_a [Q(s, a) + l(a)] - max_{a in E} Q(s, a)`` (l = 0 on that set E) accepts any of
    them instead of teaching the planner's tie-break.
    """

    policy: Literal["none", "greedy", "greedy-los"] = "none"  # planner flying the demonstration missions
    transitions: int = 50_000  # size of the demonstration memory
    batch_fraction: float = 0.25  # share of each minibatch drawn from the demonstrations
    margin: float = 0.8  # l(a_E, a) for a != a_E
    margin_weight: float = 1.0  # lambda of the margin loss
    pretrain_updates: int = 0  # updates on the demonstrations alone before acting
    balance: float = 0.0  # margin-loss weight of a row: (share of its action in the memory)^-balance
    equal_moves: bool = False  # the margin accepts every move the planner rates as good as its own

    def __post_init__(self) -> None:
        _require(self.transitions >= 1, "transitions", "an integer >= 1", self.transitions)
        _require(0 <= self.batch_fraction <= 1, "batch_fraction", "a number in [0, 1]", self.batch_fraction)
        _require(self.margin >= 0, "margin", "a number >= 0", self.margin)
        _require(self.margin_weight >= 0, "margin_weight", "a number >= 0", self.margin_weight)
        _require(self.pretrain_updates >= 0, "pretrain_updates", "an integer >= 0", self.pretrain_updates)
        _require(0 <= self.balance <= 1, "balance", "a number in [0, 1]", self.balance)


@dataclass(frozen=True)
class GreedyLabelConfig:
    """Greedy's labels on the agent's own states (DAgger-style; Ross et al. 2011), not in the paper.

    Every transition the agent flies also stores the actions the greedy planner would take in its state
    (the planner's choice and the moves it rates as good, ``act_with_equals``). The large-margin loss of
    DQfD then also applies to those online rows, towards greedy's set, at ``weight``, decaying linearly
    to 0 over ``decay_steps`` mission steps of the run (0: constant).
    """

    weight: float = 0.0  # margin-loss weight of an online row at step 0 (0: off)
    decay_steps: int = 0  # mission steps over which the weight falls to 0 (0: it stays)

    def __post_init__(self) -> None:
        _require(self.weight >= 0, "weight", "a number >= 0", self.weight)
        _require(self.decay_steps >= 0, "decay_steps", "an integer >= 0", self.decay_steps)

    def weight_at(self, step: int) -> float:
        if self.decay_steps == 0:
            return self.weight
        return self.weight * max(0.0, 1.0 - step / self.decay_steps)


@dataclass(frozen=True)
class LearningConfig:
    """DDQN training hyper-parameters (paper §V-D, Table "DDQN Hyperparameters"; the reference
    implementation's values)."""

    double_dqn: bool = True  # False: the DQN target with max over the target network
    loss: Literal["mse", "huber"] = "mse"
    learning_rate: float = 3e-5
    amsgrad: bool = True
    batch_size: int = 128  # m
    target_update_tau: float = 0.005  # tau of the soft update, applied after every update
    discount: float = 0.95  # gamma
    n_step: int = 1  # rewards per stored transition before bootstrapping (1: the paper; uav_harvest.learning.nstep)
    softmax_temperature: float = 0.1  # beta of the softmax exploration policy
    replay_capacity: int = 50_000  # |D|
    replay_prefill: int = 25_000  # transitions from random actions before learning starts
    combined_experience_replay: bool = True  # newest transition always in the minibatch
    updates_per_step: int = 1  # gradient updates per mission step
    training_steps: int | None = None  # null: PAPER_TRAINING_STEPS of the map
    # Training loop (uav_harvest.training.trainer). M missions are stepped together in the batched
    # World; each batched step is M mission steps and gets M * updates_per_step updates, so updates
    # per mission step stay as above whatever M is.
    parallel_missions: int = 1
    checkpoint_every: int = 25_000  # mission steps between checkpoints (one is also written at the end)
    eval_every: int = 25_000  # mission steps between greedy evaluations on the held seeds (0: only at the end)
    eval_episodes: int = 100  # held evaluation scenarios per evaluation
    # Also write OUT/policies/policy_<step>.safetensors at every checkpoint, e.g. to average the last
    # ones (uav-harvest model average; stochastic weight averaging).
    keep_policies: bool = False
    # Not in the paper: draw the UAV count of each training mission with probability 1 / I instead of
    # uniformly, so one-UAV missions give as many transitions as three-UAV ones (uniform: 1 : 2 : 3).
    # Held evaluations keep the map's uniform counts. May be turned on when resuming.
    balance_uav_counts: bool = False
    # Not in the paper: train (and hold out) with the safety controller's low-battery return with this
    # many spare steps (sim.safety.low_battery_overrides); null: off, the UAVs learn to turn back.
    return_reserve: int | None = None
    # Not in the paper: what a transition stores where the low-battery return flew the UAV.
    # "executed": the return's action (it is learned as the agent's own; no crash is ever seen again).
    # "requested": the policy's own request, with ``return_penalty`` added where the return changed it:
    # a blocker that teaches (Saunders et al., "Trial without Error", 2018), as a safety rule's hover does.
    return_transitions: Literal["executed", "requested"] = "executed"
    return_penalty: float = -1.0
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    demonstrations: DemonstrationConfig = field(default_factory=DemonstrationConfig)
    greedy_labels: GreedyLabelConfig = field(default_factory=GreedyLabelConfig)

    def __post_init__(self) -> None:
        _require(self.learning_rate > 0, "learning_rate", "a number > 0", self.learning_rate)
        _require(self.batch_size >= 1, "batch_size", "an integer >= 1", self.batch_size)
        _require(0 < self.target_update_tau <= 1, "target_update_tau", "a number in (0, 1]", self.target_update_tau)
        _require(0 <= self.discount <= 1, "discount", "a number in [0, 1]", self.discount)
        _require(self.n_step >= 1, "n_step", "an integer >= 1", self.n_step)
        _require(self.softmax_temperature > 0, "softmax_temperature", "a number > 0", self.softmax_temperature)
        _require(self.replay_capacity >= 1, "replay_capacity", "an integer >= 1", self.replay_capacity)
        _require(
            0 <= self.replay_prefill <= self.replay_capacity,
            "replay_prefill",
            f"an integer in [0, replay_capacity = {self.replay_capacity}]",
            self.replay_prefill,
        )
        _require(self.updates_per_step >= 0, "updates_per_step", "an integer >= 0", self.updates_per_step)
        _require(
            self.training_steps is None or self.training_steps >= 1,
            "training_steps",
            "an integer >= 1 or null",
            self.training_steps,
        )
        _require(self.parallel_missions >= 1, "parallel_missions", "an integer >= 1", self.parallel_missions)
        _require(self.checkpoint_every >= 1, "checkpoint_every", "an integer >= 1", self.checkpoint_every)
        _require(self.eval_every >= 0, "eval_every", "an integer >= 0", self.eval_every)
        _require(self.eval_episodes >= 1, "eval_episodes", "an integer >= 1", self.eval_episodes)
        _require(
            self.return_reserve is None or self.return_reserve >= 0,
            "return_reserve",
            "an integer >= 0 or null",
            self.return_reserve,
        )

    def training_steps_for(self, map_name: str) -> int:
        """``training_steps`` or, when null, the paper's length for ``map_name``."""
        if self.training_steps is not None:
            return self.training_steps
        if map_name not in PAPER_TRAINING_STEPS:
            raise UserInputError(
                f"learning config: training_steps is null and map '{map_name}' has no paper default "
                f"(known: {', '.join(PAPER_TRAINING_STEPS)}); set training_steps"
            )
        return PAPER_TRAINING_STEPS[map_name]

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (YAML / checkpoint friendly)."""
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> LearningConfig:
        return dataclasses.replace(self, **changes)


class _InvalidValue(ValueError):
    """A bad value, raised inside the dataclasses; turned into a UserInputError naming the source."""

    def __init__(self, key: str, expected: str, value: Any) -> None:
        super().__init__(f"key '{key}': expected {expected}, got {value!r}")
        self.key, self.expected, self.value = key, expected, value


class _UnknownKey(ValueError):
    def __init__(self, key: str, valid: list[str]) -> None:
        super().__init__(f"unknown key '{key}' (valid keys: {', '.join(valid)})")


def _require(ok: bool, key: str, expected: str, value: Any) -> None:
    if not ok:
        raise _InvalidValue(key, expected, value)


def default_config_path() -> Path:
    return share_path("config", "learning.yaml")


def load_learning_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> LearningConfig:
    """Read a YAML file (default: the bundled ``config/learning.yaml``); ``overrides`` win over it.

    Keys missing from the file keep their defaults. ``overrides`` uses the same nesting as the file
    (e.g. ``{"observation": {"data_divisor": 1}}``).
    """

    path = Path(path) if path is not None else default_config_path()
    data = _read_with_base(path, seen=())
    if overrides:
        data = _merge(data, overrides) if isinstance(data, dict) else data
    return learning_config_from_dict(data, source=str(path))


def _read_with_base(path: Path, seen: tuple[Path, ...]) -> Any:
    """The file's mapping; with a top-level ``base: OTHER.yaml`` (relative to the file), OTHER's keys
    first and this file's over them (nested keys merge), so a variant names only what it changes."""
    data = read_yaml(path, "learning config")
    if data is None:
        return {}
    if not isinstance(data, dict) or "base" not in data:
        return data
    base = data.pop("base")
    if not isinstance(base, str) or not base:
        raise UserInputError(f"{path}: key 'base': expected the path of another learning config, got {base!r}")
    base_path = (path.parent / base).resolve()
    if base_path in seen or base_path == path.resolve():
        raise UserInputError(f"{path}: key 'base': {base} includes itself")
    if not base_path.is_file():
        raise UserInputError(f"{path}: key 'base': no such file {base_path}")
    inherited = _read_with_base(base_path, (*seen, path.resolve()))
    if not isinstance(inherited, dict):
        raise UserInputError(f"{base_path}: a learning config must be a mapping of keys to values")
    return _merge(inherited, data)


def learning_config_from_dict(data: Any, source: str = "learning config") -> LearningConfig:
    """Build and validate a :class:`LearningConfig` from a nested dict (a parsed YAML file, a checkpoint)."""
    try:
        return _build(LearningConfig, data, prefix="")
    except (_InvalidValue, _UnknownKey) as error:
        raise UserInputError(f"{source}: {error}") from None


def _merge(base: dict, overrides: dict) -> dict:
    merged = dict(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def _build(cls: type, data: Any, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise _InvalidValue(prefix.rstrip(".") or "<top level>", "a mapping of keys to values", data)
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = [key for key in data if key not in names]
    if unknown:
        raise _UnknownKey(f"{prefix}{unknown[0]}", [prefix + n for n in names])
    values = {}
    for name in names:
        if name in data:
            values[name] = _coerce(hints[name], data[name], f"{prefix}{name}")
    try:
        return cls(**values)
    except _InvalidValue as error:  # raised by __post_init__ with the bare field name
        raise _InvalidValue(f"{prefix}{error.key}", error.expected, error.value) from None


def _coerce(hint: Any, value: Any, key: str) -> Any:
    """Check ``value`` against the annotation ``hint`` (bool, int, float, str Literal, Optional, dataclass)."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _build(hint, value, prefix=f"{key}.")
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        if value is None:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _coerce(inner, value, key)
    if origin is Literal:
        if value not in args:
            raise _InvalidValue(key, f"one of {', '.join(map(str, args))}", value)
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise _InvalidValue(key, "true or false", value)
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _InvalidValue(key, "an integer", value)
        return value
    if hint is float:
        # PyYAML reads "3e-5" (no dot) as a string; accept numeric strings for float keys.
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise _InvalidValue(key, "a number", value) from None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise _InvalidValue(key, "a finite number", value)
        return float(value)
    raise TypeError(f"unsupported config annotation {hint!r} for {key}")  # a bug in this module
