"""Monte Carlo evaluation of a policy over random scenarios (paper §VI), with 95 % intervals.

Episode ``e`` of an evaluation with seed ``S`` flies the scenario ``sample_scenario(map, spec, S + e)``,
so two policies evaluated with the same seed meet the same scenarios (and the same fading noise,
which the scenario seed keys). Many episodes run at once in the batched
:class:`~uav_harvest.sim.world.World`, in chunks of ``missions_per_batch``.

The metrics and their 95 % intervals are those of :class:`~uav_harvest.evaluation.results.EvaluationResult`.
A :class:`ResultCache` (:class:`~uav_harvest.evaluation.cache.EvaluationCache`) returns a stored identical
evaluation instead of flying it.

Sweeps (paper Fig. 8) vary one scenario parameter and keep the others sampled from the map's
ranges (or fixed by the caller); every point uses the same seeds.
"""
from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.results import EvaluationResult
from uav_harvest.files import atomic_write
from uav_harvest.policy.base import Policy
from uav_harvest.progress import bars_shown
from uav_harvest.sim.maps import GridMap, check_capacity
from uav_harvest.sim.scenario import MAX_SEED, ScenarioSpec, batch_from_scenarios, sample_scenario
from uav_harvest.sim.types import Action
from uav_harvest.sim.world import World, WorldConfig, mission_metrics


class ResultCache(Protocol):
    """Where :func:`evaluate_policy` looks up and stores evaluations (the module docstring of
    :mod:`~uav_harvest.evaluation.cache` says what the key covers)."""

    def key(self, grid_map: GridMap, policy: Policy, episodes: int, seed: int, spec: ScenarioSpec,
            world_config: WorldConfig, missions_per_batch: int) -> str | None:
        """The entry's name, or None when the policy's evaluations are not cacheable."""
        ...

    def load(self, key: str | None) -> EvaluationResult | None: ...

    def store(self, key: str | None, result: EvaluationResult) -> None: ...


#: Scenario parameters that ``--set`` / ``--sweep`` accept: name -> (ScenarioSpec field, integer?, meaning).
SCENARIO_PARAMETERS: dict[str, tuple[str, bool, str]] = {
    "uavs": ("num_uavs", True, "number of UAVs I"),
    "devices": ("num_devices", True, "number of IoT devices K"),
    "data": ("device_data", False, "initial data per device D_k,init (data units)"),
    "flight_time": ("flight_time", True, "maximum flying time b0 (steps)"),
}
#: The paper's Fig. 8 parameter ranges (paper §VI-C, Fig. 8), as default sweep points.
DEFAULT_SWEEP_VALUES: dict[str, tuple[float, ...]] = {
    "uavs": (1, 2, 3, 4),
    "devices": (3, 4, 6, 8, 10, 12, 14),
    "data": (5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0, 22.5, 25.0),
    "flight_time": (50, 75, 100, 125, 150, 175, 200),
}
_RANGE_OF = {"uavs": "uavs", "devices": "devices", "data": "data", "flight_time": "flight_time"}


# --- scenario settings ----------------------------------------------------------------------------


def parse_parameter_value(name: str, text: str | float, where: str = "--set") -> float | int:
    """A scenario parameter's value from text, checked (integers >= 1, data > 0)."""
    if name not in SCENARIO_PARAMETERS:
        raise UserInputError(f"{where}: unknown scenario parameter '{name}' (valid: {', '.join(SCENARIO_PARAMETERS)})")
    _, integer, _ = SCENARIO_PARAMETERS[name]
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise UserInputError(f"{where}: {name}={text!r} is not a number") from None
    if not math.isfinite(value):
        raise UserInputError(f"{where}: {name}={text!r} is not a finite number")
    if integer:
        if value != int(value) or value < 1:
            raise UserInputError(f"{where}: {name} must be a whole number >= 1, got {text}")
        return int(value)
    if value <= 0:
        raise UserInputError(f"{where}: {name} must be > 0, got {text}")
    return value


def parse_settings(assignments: Sequence[str] | None) -> dict[str, float | int]:
    """``["uavs=2", "flight_time=75"]`` -> ``{"uavs": 2, "flight_time": 75}`` (names and values checked)."""
    settings: dict[str, float | int] = {}
    for assignment in assignments or ():
        name, sep, text = assignment.partition("=")
        name = name.strip()
        if not sep or not name:
            raise UserInputError(f"--set {assignment!r}: expected NAME=VALUE with NAME one of "
                                 f"{', '.join(SCENARIO_PARAMETERS)}")
        if name in settings:
            raise UserInputError(f"--set: {name} is given twice")
        settings[name] = parse_parameter_value(name, text.strip())
    return settings


def scenario_spec(grid_map: GridMap, settings: Mapping[str, float | int] | None = None) -> ScenarioSpec:
    """A ScenarioSpec fixing ``settings`` (uavs, devices, data, flight_time); the rest from the map's ranges."""

    settings = dict(settings or {})
    fields: dict[str, Any] = {}  # ScenarioSpec field -> value
    for name, value in settings.items():
        if name not in SCENARIO_PARAMETERS:
            raise UserInputError(f"unknown scenario parameter '{name}' (valid: {', '.join(SCENARIO_PARAMETERS)})")
        fields[SCENARIO_PARAMETERS[name][0]] = value
    ranges = grid_map.scenario_ranges
    check_capacity(grid_map, int(settings.get("uavs", ranges.uavs[1])), int(settings.get("devices", ranges.devices[1])))
    return ScenarioSpec(**fields)


def training_range(grid_map: GridMap, parameter: str) -> tuple[float, float]:
    """The map's scenario range (inclusive) of a scenario parameter: the training distribution."""
    low, high = getattr(grid_map.scenario_ranges, _RANGE_OF[parameter])
    return low, high


# --- running --------------------------------------------------------------------------------------


def evaluation_seeds(seed: int, episodes: int) -> np.ndarray:
    if episodes < 1:
        raise UserInputError(f"episodes must be at least 1, got {episodes}")
    if not 0 <= seed <= MAX_SEED - episodes + 1:
        raise UserInputError(f"seed must be in 0..{MAX_SEED - episodes + 1} for {episodes} episodes, got {seed}")
    return np.arange(seed, seed + episodes, dtype=np.int64)


def evaluate_policy(grid_map: GridMap, policy: Policy, episodes: int, *, seed: int = 0,
                    spec: ScenarioSpec | None = None, world: World | None = None, los_table: np.ndarray | None = None,
                    world_config: WorldConfig | None = None, missions_per_batch: int = 250,
                    progress: bool = False, description: str = "evaluate",
                    cache: ResultCache | None = None) -> EvaluationResult:
    """Fly ``episodes`` random scenarios with ``policy``, greedy.

    ``world`` is reused when given (its state is replaced); otherwise one is built from ``los_table``
    (computed or read from the cache when omitted) and ``world_config``. With a ``cache`` (a
    :class:`ResultCache` such as :class:`~uav_harvest.evaluation.cache.EvaluationCache`) a stored identical
    evaluation is returned instead of flown, and a flown one is stored.
    """

    spec = spec if spec is not None else ScenarioSpec()
    seeds = evaluation_seeds(int(seed), int(episodes))
    if world is None:
        world = World(grid_map, world_config, los_table)
    key = None if cache is None else cache.key(grid_map, policy, episodes, seed, spec, world.config,
                                               max(1, missions_per_batch))
    stored = None if cache is None or key is None else cache.load(key)
    if stored is not None:
        return stored
    outcome: dict[str, list[np.ndarray]] = {
        name: [] for name in ("num_uavs", "landed", "ratio", "cral", "return", "steps")
    }
    with tqdm(total=len(seeds), desc=description, unit="episode", disable=not bars_shown(progress), leave=False) as bar:
        for start in range(0, len(seeds), max(1, missions_per_batch)):
            chunk = seeds[start:start + max(1, missions_per_batch)]
            scenarios = [sample_scenario(grid_map, spec, int(s)) for s in chunk]
            world.set_state(batch_from_scenarios(scenarios), chunk.astype(np.uint64))
            returns = np.zeros(world.state.uav_mask.shape)
            finished = 0
            while not world.state.done.all():
                result = world.step(policy.act(world.state))
                returns += result.rewards
                now_finished = int(result.done.sum())
                bar.update(now_finished - finished)
                finished = now_finished
            bar.update(len(chunk) - finished)
            state = world.state
            metrics = mission_metrics(state)
            num_uavs = state.uav_mask.sum(axis=1)
            outcome["num_uavs"].append(num_uavs)
            outcome["landed"].append(metrics.successful_landing)
            outcome["ratio"].append(metrics.collection_ratio)
            outcome["cral"].append(metrics.collection_ratio_and_landed)
            outcome["return"].append(returns.sum(axis=1) / np.maximum(num_uavs, 1))
            outcome["steps"].append(state.step.astype(np.int64))
    joined = {name: np.concatenate(parts) for name, parts in outcome.items()}
    evaluation = EvaluationResult(
        seeds=seeds, num_uavs=joined["num_uavs"], successful_landing=joined["landed"].astype(bool),
        collection_ratio=joined["ratio"], cral=joined["cral"], episode_return=joined["return"],
        steps=joined["steps"],
        info={"map": grid_map.name, "policy": getattr(policy, "name", type(policy).__name__), "seed": int(seed)},
    )
    if cache is not None and key is not None:
        cache.store(key, evaluation)
    return evaluation


@dataclass
class ActionAgreement:
    """How often ``policy`` takes ``reference``'s action in the states ``reference`` flies into
    (imitation quality, e.g. of a policy learned from greedy demonstrations)."""

    confusion: np.ndarray  # int64 [6, 6]: rows the reference's action, columns the policy's
    # decisions where the policy took an action the reference rates as good as its own (None: the
    # reference reports no equally good actions)
    agreed_with_equals: int | None = None
    tied: int | None = None  # decisions where the reference rates another action as good as its own

    @property
    def overall(self) -> float:
        return float(np.trace(self.confusion) / max(1, self.confusion.sum()))

    def per_action(self) -> dict[str, float | None]:
        """Per reference action (by name), the share the policy agreed on; None where it never occurred."""
        shown = self.confusion.sum(axis=1)
        return {Action(a).name.lower(): (float(self.confusion[a, a] / shown[a]) if shown[a] else None)
                for a in range(len(Action))}

    @property
    def overall_with_equals(self) -> float | None:
        """Share of decisions the policy took the reference's action or one it rates the same."""
        if self.agreed_with_equals is None:
            return None
        return float(self.agreed_with_equals / max(1, self.confusion.sum()))

    def summary(self) -> dict[str, Any]:
        return {"agreement": self.overall, "agreement_with_equal_moves": self.overall_with_equals,
                "tied_decisions": self.tied,
                "agreement_per_action": self.per_action(),
                "decisions": int(self.confusion.sum()), "confusion": self.confusion.tolist()}


def action_agreement(grid_map: GridMap, policy: Policy, reference: Policy, episodes: int, *, seed: int = 0,
                     spec: ScenarioSpec | None = None, world: World | None = None) -> ActionAgreement:
    """Fly ``episodes`` scenarios (the evaluation seeds of ``seed``) with ``reference`` and compare,
    for every flying UAV at every step, its action with the one ``policy`` would take there (and, for a
    reference with ``act_with_equals`` such as greedy, with the actions it rates the same)."""
    spec = spec if spec is not None else ScenarioSpec()
    seeds = evaluation_seeds(int(seed), int(episodes))
    world = world if world is not None else World(grid_map)
    world.set_state(batch_from_scenarios([sample_scenario(grid_map, spec, int(s)) for s in seeds]),
                    seeds.astype(np.uint64))
    confusion = np.zeros((len(Action), len(Action)), dtype=np.int64)
    act_with_equals = getattr(reference, "act_with_equals", None)  # greedy's: its action and the ones as good
    with_equals = act_with_equals is not None
    agreed_with_equals = tied = 0
    while not world.state.done.all():
        state = world.state
        shown, equals = act_with_equals(state) if act_with_equals is not None else (reference.act(state), None)
        taken = policy.act(state)
        flying = state.uav_active
        np.add.at(confusion, (shown[flying].astype(np.int64), taken[flying].astype(np.int64)), 1)
        if equals is not None:
            agreed_with_equals += int(((equals[flying] >> taken[flying].astype(np.uint8)) & 1).sum())
            tied += int((np.bitwise_count(equals[flying]) > 1).sum())
        world.step(shown)
    return ActionAgreement(confusion, agreed_with_equals if with_equals else None, tied if with_equals else None)


@dataclass
class SweepPoint:
    value: float | int
    in_training_range: bool
    result: EvaluationResult

    def summary(self) -> dict[str, Any]:
        return {"value": self.value, "in_training_range": self.in_training_range, **self.result.summary()}


def sweep(grid_map: GridMap, policy: Policy, parameter: str, values: Sequence[float | int] | None, episodes: int, *,
          seed: int = 0, settings: dict[str, float | int] | None = None, world: World | None = None,
          los_table: np.ndarray | None = None, missions_per_batch: int = 250,
          progress: bool = False, cache: ResultCache | None = None) -> list[SweepPoint]:
    """Evaluate at each value of one scenario parameter (paper Fig. 8); the same seeds for every point."""
    if parameter not in SCENARIO_PARAMETERS:
        valid = ", ".join(SCENARIO_PARAMETERS)
        raise UserInputError(f"--sweep: unknown scenario parameter '{parameter}' (valid: {valid})")
    settings = dict(settings or {})
    if parameter in settings:
        raise UserInputError(f"--sweep {parameter}: the parameter is also fixed with --set")
    values = list(values) if values else list(DEFAULT_SWEEP_VALUES[parameter])
    values = [parse_parameter_value(parameter, value, where="--values") for value in values]
    low, high = training_range(grid_map, parameter)
    if world is None:
        world = World(grid_map, None, los_table)
    points = []
    for value in values:
        spec = scenario_spec(grid_map, {**settings, parameter: value})
        result = evaluate_policy(
            grid_map,
            policy,
            episodes,
            seed=seed,
            spec=spec,
            world=world,
            missions_per_batch=missions_per_batch,
            progress=progress,
            description=f"{parameter}={value:g}",
            cache=cache,
        )
        result.info[parameter] = value
        points.append(SweepPoint(value, bool(low <= value <= high), result))
    return points


def plot_sweep(
    grid_map: GridMap, parameter: str, points: Sequence[SweepPoint], path: str | Path, policy_label: str
) -> None:
    """Paper Fig. 8: cral (with its 95 % band) over the parameter; solid inside the training range, dashed outside."""
    plot_sweeps(grid_map, parameter, {policy_label: points}, path, title=policy_label)


def plot_sweeps(
    grid_map: GridMap,
    parameter: str,
    series: Mapping[str, Sequence[SweepPoint]],
    path: str | Path,
    title: str | None = None,
) -> None:
    """Paper Fig. 8 for several policies on one axis: per policy (label -> its sweep points) the cral
    with its 95 % band, solid between points inside the training range, dashed where a segment
    leaves it, filled markers inside and open markers outside."""
    import matplotlib  # deferred: matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # deferred: matplotlib
    from matplotlib.artist import Artist  # deferred: matplotlib
    from matplotlib.lines import Line2D  # deferred: matplotlib
    from matplotlib.patches import Patch  # deferred: matplotlib

    figure, axes = plt.subplots(figsize=(5.0, 3.6), dpi=150)
    episodes = 0
    handles: list[Artist] = []
    for number, (label, points) in enumerate(series.items()):
        color = f"C{number}"
        x = np.array([p.value for p in points], dtype=np.float64)
        y = np.array([100.0 * p.result.mean("cral") for p in points])
        band = np.array([[100.0 * v for v in p.result.ci95("cral")] for p in points]).reshape(-1, 2)
        inside = np.array([p.in_training_range for p in points], dtype=bool)
        episodes = max([episodes, *(p.result.episodes for p in points)])
        axes.fill_between(x, band[:, 0], band[:, 1], color=color, alpha=0.15, linewidth=0)
        for index in range(len(x) - 1):
            both_inside = inside[index] and inside[index + 1]
            axes.plot(x[index : index + 2], y[index : index + 2], color=color, linestyle="-" if both_inside else "--")
        axes.plot(x[inside], y[inside], "o", color=color)
        axes.plot(x[~inside], y[~inside], "o", color=color, markerfacecolor="white")
        handles.append(Line2D([], [], color=color, marker="o", label=label))
    handles += [
        Line2D([], [], color="0.3", linestyle="-", label="training range"),
        Line2D(
            [], [], color="0.3", linestyle="--", marker="o", markerfacecolor="white", label="outside training range"
        ),
        Patch(color="0.3", alpha=0.15, label="95 % interval"),
    ]
    low, high = training_range(grid_map, parameter)
    axes.set_xlabel(SCENARIO_PARAMETERS[parameter][2])
    axes.set_ylabel("collection ratio and landed (%)")
    axes.set_ylim(0, 103)  # room for markers at 100 %
    heading = f"{grid_map.name}: {title}" if title else grid_map.name
    axes.set_title(f"{heading}\n{episodes} episodes per point, training range {low:g}..{high:g}", fontsize=8, wrap=True)
    if SCENARIO_PARAMETERS[parameter][1]:
        from matplotlib.ticker import MaxNLocator  # deferred: matplotlib

        axes.xaxis.set_major_locator(MaxNLocator(integer=True))
    axes.grid(alpha=0.3)
    axes.legend(handles=handles, fontsize=7, loc="best")
    figure.tight_layout()

    buffer = io.BytesIO()
    suffix = Path(path).suffix.lower().lstrip(".") or "png"
    try:
        figure.savefig(buffer, format=suffix)
    except ValueError as error:
        raise UserInputError(f"{path}: cannot write a plot of this type ({error})") from None
    finally:
        plt.close(figure)
    atomic_write(path, buffer.getvalue())
