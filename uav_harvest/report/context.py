"""What every section of the report reads: the settings of ``uav-harvest report``, and per map the
evaluated context (the map, its LoS table, the worlds and the policies flown: the learned one, greedy and
random). A section is a function of :class:`ReportInputs` to Markdown lines (:mod:`uav_harvest.report.sections`).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.cache import EvaluationCache
from uav_harvest.policy import (
    DqnPolicy,
    baseline_policy,
    flown_return_reserve,
    load_policy_file,
    load_policy_spec,
    shipped_policy_path,
)
from uav_harvest.policy.base import Policy
from uav_harvest.report.markdown import Figures
from uav_harvest.report.run_readers import LearningCurve
from uav_harvest.sim.maps import GridMap, load_map
from uav_harvest.sim.shadowing import los_table
from uav_harvest.sim.world import World, WorldConfig

#: Episode counts and timing repetitions of ``--quick`` (smoke tests and CI, not results).
QUICK_EPISODES, QUICK_SWEEP_EPISODES, QUICK_LATENCY_ITERATIONS = 20, 2, 50
LATENCY_ITERATIONS, LATENCY_WARMUP = 2000, 200
LATENCY_PRECISION = "int8_block"  # the policy node's default (uav_harvest.policy.onnx_runtime.DEFAULT_PRECISION)


@dataclass
class ReportSettings:
    out: Path
    figures: Path
    maps: list[str]
    policies: dict[str, str] = field(default_factory=dict)  # map (as in --maps, or its name) -> policy spec
    episodes: int = 1000
    sweep_episodes: int = 500
    seed: int = 0
    fig4: dict[str, Path] = field(default_factory=dict)  # "map" / "scalar" -> run folder
    demo_curves: dict[str, Path] = field(default_factory=dict)  # "with" / "without" -> run folder
    training_cost: list[Path] = field(default_factory=list)
    recipe_logs: dict[str, Path] = field(default_factory=dict)  # map -> exported recipe logs (recipe_logs.py)
    ablation_logs: Path | None = None  # the landing ablations' logs, one folder per arm (sections/ablations.py)
    return_reserve: int | None = None  # also evaluate the learned policy with this low-battery return (-1: none)
    cache: Path | None = None  # evaluation cache folder (evaluation.cache); None: fly every evaluation
    quick: bool = False
    command: str = "uav-harvest report"
    progress: bool = True
    latency_iterations: int = LATENCY_ITERATIONS
    latency_warmup: int = LATENCY_WARMUP

    def __post_init__(self) -> None:
        self.evaluation_cache = EvaluationCache(self.cache) if self.cache is not None else None


@dataclass
class MapContext:
    entry: str
    grid_map: GridMap
    los_table: np.ndarray
    world: World  # the baselines' world: no low-battery return, as in the paper
    policies: dict[str, Policy]  # label -> policy, "ours" first when there is a learned one
    learned_source: str | None
    learned_note: str
    learned_world: World | None = None  # ours: with the low-battery return it was trained with, if any
    learned: DqnPolicy | None = None  # ours (also policies["ours"]), None without a learned policy

    def world_for(self, label: str) -> World:
        return self.learned_world if label == "ours" and self.learned_world is not None else self.world


def learned_policy(
    entry: str, grid_map: GridMap, policies: dict[str, str]
) -> tuple[DqnPolicy | None, str | None, str]:
    """(policy or None, source, note) for a map: --policy MAP=PATH, else the shipped policy."""
    from uav_harvest.learning.averaging import averaged_description  # deferred: torch

    spec = policies.get(entry, policies.get(grid_map.name))
    if spec is not None:
        policy = load_policy_spec(spec, grid_map)
        if not isinstance(policy, DqnPolicy):
            raise UserInputError(f"--policy {entry}={spec}: a baseline is not a learned policy (greedy and random "
                                 "are in every table anyway)")
        return policy, spec, f"`{spec}` (given with --policy): {policy.description}"
    shipped = shipped_policy_path(grid_map)
    if shipped is not None:
        policy = load_policy_file(shipped, grid_map)
        note = f"the policy shipped with the package, `{_package_relative(shipped)}`"
        info = shipped.with_suffix(".json")
        if info.is_file():
            training = json.loads(info.read_text()).get("training") or {}
            if training.get("averaged_from"):
                note += f" ({averaged_description(training['averaged_from'])}, from its `{info.name}`)"
            elif training:
                note += (f" (trained {training.get('steps', 0):,} steps, {training.get('updates', 0):,} updates, "
                         f"from its `{info.name}`)")
        return policy, str(shipped), note
    return None, None, (f"**No learned policy** for {grid_map.name}: none is shipped "
                        f"(`uav_harvest/policy/shipped/{grid_map.name}.safetensors`) and none was given with "
                        f"`--policy {grid_map.name}=PATH`, so this report shows the paper's numbers beside greedy "
                        "and random only.")


def _package_relative(path: Path) -> str:
    parts = Path(path).resolve().parts
    return "/".join(parts[parts.index("uav_harvest"):]) if "uav_harvest" in parts else str(path)


def map_context(entry: str, settings: ReportSettings) -> MapContext:
    """Load a map of ``--maps`` with its policies and worlds."""
    grid_map = load_map(entry)
    table = los_table(grid_map)
    learned, source, note = learned_policy(entry, grid_map, settings.policies)
    policies: dict[str, Policy] = {"ours": learned} if learned is not None else {}
    policies["greedy"] = baseline_policy("greedy", grid_map)
    policies["random"] = baseline_policy("random", grid_map, seed=settings.seed)
    trained_reserve = getattr(learned, "return_reserve", None)
    learned_world = (World(grid_map, WorldConfig(return_reserve=trained_reserve), table)
                     if trained_reserve is not None else None)
    return MapContext(entry, grid_map, table, World(grid_map, None, table), policies, source, note, learned_world,
                      learned)


def policy_label(name: str) -> str:
    """A policy's label in tables and legends."""
    return {"ours": "ours (DDQN)", "greedy": "greedy", "random": "random"}.get(name, name)


def return_label(reserve: int | None) -> str:
    """The column of ours flown with ``--return-reserve``."""
    return "ours without the low-battery return" if reserve is None else f"ours + low-battery return ({reserve})"


def other_return(context: MapContext, settings: ReportSettings) -> tuple[bool, int | None]:
    """(whether Table 3 also flies ours with ``--return-reserve``, that reserve): only when it differs
    from the return the policy flies with anyway."""

    learned = context.policies.get("ours")
    if learned is None or settings.return_reserve is None:
        return False, None
    other = flown_return_reserve(learned, settings.return_reserve)
    return other != getattr(learned, "return_reserve", None), other


class Progress(Protocol):
    """The report's progress bar (tqdm): one part per evaluation or figure set."""

    def update(self, n: float | None = 1) -> bool | None: ...


#: Learning curves of compared runs and why any is missing
#: (:func:`uav_harvest.report.sections.curves.read_compared_curves`).
ComparedCurves = tuple[list[LearningCurve], list[str]]


@dataclass
class ReportInputs:
    """What a section is a function of: the settings, the evaluated maps, where its figures go, the
    progress bar, and the compared runs' learning curves (read and checked before the long evaluations)."""

    settings: ReportSettings
    contexts: list[MapContext]
    figures: Figures
    bar: Progress
    fig4: ComparedCurves
    demonstrations: ComparedCurves
