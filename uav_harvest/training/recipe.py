"""Training recipes: the whole pipeline that makes a shipped policy, as one config and one command.

A recipe (``config/recipes/<name>.yaml``) is a list of phases, each a :class:`~uav_harvest.training.trainer.Trainer`
session on one run folder under OUT: the first phase of a run starts it (from random weights, or
from an earlier phase's policy with ``init_from``), later phases of the same run resume it with other
loop settings (e.g. a lower learning rate). After the last phase the final run's last snapshots are
averaged (stochastic weight averaging) and shipped (``model ship``: evaluated against greedy on seeded
scenarios, copied with its metadata).

Everything is resumable: ``OUT/recipe.json`` records the finished phases, a phase that stopped part-way
resumes from its run's ``checkpoint_last.pt``, and ``OUT/run_log.jsonl`` gets one line per phase
session (wall and CPU seconds, steps, outcome), beside each run's own ``run_log.jsonl``.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.shipping import ship_policy
from uav_harvest.files import atomic_write, read_yaml
from uav_harvest.learning.config import load_learning_config
from uav_harvest.resources import share_path
from uav_harvest.sim.maps import load_map
from uav_harvest.training.run_folder import (
    POLICY_HISTORY_DIR,
    POLICY_LAST,
    RunWording,
    export_run_logs,
    holds_run,
    open_run,
    run_steps,
)

#: Files a recipe writes into OUT.
RECIPE_STATE = "recipe.json"
RECIPE_LOG = "run_log.jsonl"
SHIP_DIR = "ship"
STATE_VERSION = 1

_PHASE_KEYS = {"name", "run", "steps", "init_from", "return_reserve", "pretrain_updates", "learning_rate",
               "keep_policies", "balance_uav_counts", "by_map"}


@dataclass(frozen=True)
class RecipePhase:
    """One training session of a recipe (values already resolved for the map)."""

    name: str
    run: str  # folder under OUT; the first phase naming it starts the run, later ones resume it
    steps: int  # train until the run has this many mission steps
    init_from: str | None = None  # a new run starts from OUT/<this> (e.g. dqfd/policy_best.safetensors)
    return_reserve: int | None = None  # new runs only: the low-battery return (None: the config's)
    pretrain_updates: int | None = None  # new runs only: DQfD pre-training updates (None: the config's)
    learning_rate: float | None = None  # None: the config's (a new run) or the run's (a resumed one)
    keep_policies: bool = False
    balance_uav_counts: bool = False


@dataclass(frozen=True)
class Recipe:
    """A resolved recipe: learning config, phases, the averaging and the shipping evaluation."""

    name: str
    source: Path
    config: Path
    phases: tuple[RecipePhase, ...]
    average_run: str
    average_last: int
    ship_episodes: int = 1000
    ship_seed: int = 0

    def total_steps(self) -> int:
        """Online mission steps over all phases (a resumed run counts only its new steps)."""
        reached: dict[str, int] = {}
        total = 0
        for phase in self.phases:
            total += max(0, phase.steps - reached.get(phase.run, 0))
            reached[phase.run] = max(phase.steps, reached.get(phase.run, 0))
        return total


def recipe_path(spec: str | Path) -> Path:
    """A bundled recipe name (``shipped``) or a YAML file."""

    path = Path(spec)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return path
    bundled = share_path("config", "recipes", f"{spec}.yaml")
    if not bundled.is_file():
        known = sorted(p.stem for p in bundled.parent.glob("*.yaml")) if bundled.parent.is_dir() else []
        raise UserInputError(
            f"--recipe {spec}: no such recipe file or bundled recipe (bundled: {', '.join(known) or 'none'})"
        )
    return bundled


def load_recipe(spec: str | Path, map_name: str) -> Recipe:
    """Read and check a recipe, with every ``by_map`` entry of ``map_name`` applied."""

    path = recipe_path(spec)
    data: Any = read_yaml(path, "recipe")
    where = str(path)
    _expect(isinstance(data, dict), where, "a mapping with config, phases, average and ship")
    unknown = sorted(set(data) - {"config", "phases", "average", "ship"})
    _expect(not unknown, where, f"known keys are config, phases, average, ship; not {', '.join(unknown)}")
    config = data.get("config")
    _expect(isinstance(config, str), f"{where}: config", "the learning config's path (relative to the recipe)")
    config_path = (path.parent / config).resolve()
    _expect(config_path.is_file(), f"{where}: config", f"an existing file, {config_path} is none")
    raw_phases = data.get("phases")
    _expect(isinstance(raw_phases, list) and bool(raw_phases), f"{where}: phases", "a non-empty list")
    phases = tuple(_phase(raw, f"{where}: phases[{index}]", map_name) for index, raw in enumerate(raw_phases))
    names = [phase.name for phase in phases]
    _expect(len(set(names)) == len(names), f"{where}: phases", f"distinct names, got {names}")
    started: dict[str, int] = {}
    for index, phase in enumerate(phases):
        label = f"{where}: phases[{index}] ({phase.name})"
        if phase.run in started:
            fixed = [
                key for key in ("init_from", "return_reserve", "pretrain_updates") if getattr(phase, key) is not None
            ]
            _expect(
                not fixed,
                label,
                f"a phase resuming run '{phase.run}' cannot set {', '.join(fixed)} (they fix a run when it starts)",
            )
            _expect(
                phase.steps > started[phase.run],
                f"{label}: steps",
                f"more than the {started[phase.run]:,} steps run '{phase.run}' already has",
            )
        elif phase.init_from is not None:
            source_run = Path(phase.init_from).parts[0]
            _expect(
                source_run in started,
                f"{label}: init_from",
                f"a file of an earlier phase's run ({', '.join(started) or 'none yet'})",
            )
        started[phase.run] = max(started.get(phase.run, 0), phase.steps)
    average = data.get("average") or {}
    _expect(isinstance(average, dict), f"{where}: average", "a mapping with run and last")
    average_run = average.get("run", phases[-1].run)
    average_last = average.get("last", 5)
    _expect(average_run in started, f"{where}: average.run", f"one of the runs {', '.join(started)}")
    _expect(isinstance(average_last, int) and average_last >= 1, f"{where}: average.last", "a whole number >= 1")
    ship = data.get("ship") or {}
    _expect(isinstance(ship, dict), f"{where}: ship", "a mapping with episodes and seed")
    episodes, seed = ship.get("episodes", 1000), ship.get("seed", 0)
    _expect(isinstance(episodes, int) and episodes >= 1, f"{where}: ship.episodes", "a whole number >= 1")
    _expect(isinstance(seed, int) and seed >= 0, f"{where}: ship.seed", "a whole number >= 0")
    return Recipe(
        name=path.stem,
        source=path,
        config=config_path,
        phases=phases,
        average_run=average_run,
        average_last=average_last,
        ship_episodes=episodes,
        ship_seed=seed,
    )


def _expect(ok: bool, where: str, expected: str) -> None:
    if not ok:
        raise UserInputError(f"{where}: expected {expected}")


def _phase(raw: Any, where: str, map_name: str) -> RecipePhase:
    _expect(isinstance(raw, dict), where, "a mapping")
    unknown = sorted(set(raw) - _PHASE_KEYS)
    _expect(not unknown, where, f"known keys are {', '.join(sorted(_PHASE_KEYS))}; not {', '.join(unknown)}")
    by_map = raw.get("by_map") or {}
    _expect(isinstance(by_map, dict), f"{where}: by_map", "a mapping of map name to settings")
    values = {key: value for key, value in raw.items() if key != "by_map"}
    override = by_map.get(map_name) or {}
    _expect(
        isinstance(override, dict) and "by_map" not in override and not set(override) - _PHASE_KEYS,
        f"{where}: by_map.{map_name}",
        "phase settings",
    )
    values.update(override)
    for key in ("name", "run"):
        _expect(
            isinstance(values.get(key), str) and values[key].strip() and "/" not in values[key],
            f"{where}: {key}",
            "a name without '/'",
        )
    _expect(isinstance(values.get("steps"), int) and values["steps"] >= 1, f"{where}: steps", "a whole number >= 1")
    for key in ("return_reserve", "pretrain_updates"):
        if values.get(key) is not None:
            _expect(isinstance(values[key], int) and values[key] >= 0, f"{where}: {key}", "a whole number >= 0")
    if values.get("learning_rate") is not None:
        _expect(
            isinstance(values["learning_rate"], (int, float)) and values["learning_rate"] > 0,
            f"{where}: learning_rate",
            "a number > 0",
        )
        values["learning_rate"] = float(values["learning_rate"])
    for key in ("keep_policies", "balance_uav_counts"):
        _expect(isinstance(values.get(key, False), bool), f"{where}: {key}", "true or false")
    if values.get("init_from") is not None:
        _expect(isinstance(values["init_from"], str), f"{where}: init_from", "RUN/FILE of an earlier phase")
    return RecipePhase(**values)


# --- running a recipe ---------------------------------------------------------------------------------


@dataclass
class RecipeOutcome:
    """What a :func:`run_recipe` call reached."""

    phases_done: list[str]
    interrupted: bool
    shipped: dict | None = None
    averaged: str | None = None
    phase_reports: list[dict] = field(default_factory=list)


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


class RecipeRun:
    """One recipe on one map in one OUT folder: the state file, the phase log and the phases themselves."""

    def __init__(
        self,
        recipe: Recipe,
        map_spec: str,
        out: Path,
        *,
        seed: int = 0,
        device: str = "cpu",
        progress: bool = True,
        tensorboard: bool = True,
        ship_dest: Path | None = None,
        logs_dest: Path | None = None,
        say: Callable[[str], None] | None = None,
    ) -> None:
        self.recipe = recipe
        self.map_spec = map_spec
        self.grid_map = load_map(map_spec)
        self.out = Path(out)
        self.seed = seed
        self.device = device
        self.progress = progress
        self.tensorboard = tensorboard
        self.ship_dest = Path(ship_dest) if ship_dest is not None else self.out / SHIP_DIR
        self.logs_dest = Path(logs_dest) if logs_dest is not None else None
        self.say = say or (lambda line: print(line, file=sys.stderr))
        self.state: dict[str, Any] = {}

    # --- state ---

    def start(self, resume: bool) -> None:
        """Create OUT (a new recipe) or read its state (``resume``); refuses the wrong one of the two."""
        path = self.out / RECIPE_STATE
        if self.out.exists() and not self.out.is_dir():
            raise UserInputError(f"{self.out}: exists and is not a folder")
        if resume:
            if not path.is_file():
                raise UserInputError(f"{self.out}: no {RECIPE_STATE} to resume (start the recipe without --resume)")
            try:
                self.state = json.loads(path.read_text())
            except (OSError, ValueError) as error:
                raise UserInputError(f"{path}: not a readable recipe state ({error})") from None
            if not isinstance(self.state, dict) or self.state.get("version") != STATE_VERSION:
                raise UserInputError(
                    f"{path}: recipe state version {_state_version(self.state)!r} "
                    f"is not {STATE_VERSION}"
                )
            if self.state.get("map_hash") != self.grid_map.content_hash:
                raise UserInputError(
                    f"{path}: the recipe in {self.out} trains map '{self.state.get('map')}' "
                    f"(another layout than --map {self.map_spec})"
                )
            if self.state.get("recipe_name") != self.recipe.name:
                raise UserInputError(
                    f"{path}: the folder holds recipe '{self.state.get('recipe_name')}', not '{self.recipe.name}'"
                )
            if self.state.get("seed") != self.seed:
                raise UserInputError(
                    f"{path}: the recipe was started with seed {self.state.get('seed')}, not {self.seed}"
                )
            return
        if path.is_file() or any(holds_run(self.out / phase.run) for phase in self.recipe.phases):
            raise UserInputError(
                f"{self.out}: already holds a recipe run; add --resume to continue it or choose another --out"
            )
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise UserInputError(f"--out {self.out}: cannot create the folder ({error.strerror or error})") from None
        self.state = {
            "version": STATE_VERSION,
            "recipe_name": self.recipe.name,
            "recipe": str(self.recipe.source),
            "map": self.grid_map.name,
            "map_hash": self.grid_map.content_hash,
            "seed": self.seed,
            "started": _now(),
            "phases_done": [],
            "averaged": None,
            "shipped": None,
        }
        self._save_state()

    def _save_state(self) -> None:
        atomic_write(self.out / RECIPE_STATE, json.dumps(self.state, indent=1) + "\n")

    def _log(self, line: dict) -> None:
        with open(self.out / RECIPE_LOG, "a") as log:
            log.write(json.dumps({"recipe": self.recipe.name, "map": self.grid_map.name, **line}) + "\n")

    def phase_sessions(self) -> list[dict]:
        """The phase lines of OUT/run_log.jsonl (a line that does not parse, e.g. cut by a crash, is skipped)."""
        log = self.out / RECIPE_LOG
        sessions = []
        for text in log.read_text().splitlines() if log.is_file() else []:
            try:
                line = json.loads(text)
            except ValueError:
                continue
            if line.get("event") == "phase":
                sessions.append(line)
        return sessions

    def measured_steps_per_s(self) -> float | None:
        """Online mission steps per wall second over the recipe's phase sessions so far (for the ETA)."""
        online = [line for line in self.phase_sessions() if line.get("steps_end", 0) > line.get("steps_start", 0)]
        steps = sum(line["steps_end"] - line["steps_start"] for line in online)
        wall = sum(line.get("wall_s", 0.0) for line in online)
        return steps / wall if steps and wall > 0 else None

    def steps_left(self) -> int:
        """Online steps the unfinished phases still need, counting each run's checkpoint."""
        reached: dict[str, int] = {}
        left = 0
        for phase in self.recipe.phases:
            if phase.run not in reached:
                reached[phase.run] = run_steps(self.out / phase.run)
            if phase.name not in self.state["phases_done"]:
                left += max(0, phase.steps - reached[phase.run])
            reached[phase.run] = max(reached[phase.run], phase.steps)
        return left

    # --- phases ---

    def run(self, threads: int | None = None) -> RecipeOutcome:
        """Every unfinished phase, then averaging and shipping; stops cleanly on Ctrl-C / SIGTERM."""
        import torch  # deferred: torch

        if threads is not None:
            torch.set_num_threads(threads)
        outcome = RecipeOutcome(phases_done=list(self.state["phases_done"]), interrupted=False)
        count = len(self.recipe.phases)
        for index, phase in enumerate(self.recipe.phases, start=1):
            if phase.name in self.state["phases_done"]:
                self.say(f"phase {index}/{count} {phase.name}: done")
                continue
            self._announce(index, count, phase)
            report = self._run_phase(phase)
            outcome.phase_reports.append(report)
            self._export_logs()
            if report["interrupted"]:
                outcome.interrupted = True
                return outcome
            self.state["phases_done"].append(phase.name)
            self._save_state()
            outcome.phases_done.append(phase.name)
        outcome.averaged = self._average()
        outcome.shipped = self._ship(outcome.averaged)
        self._export_logs()
        return outcome

    def _announce(self, index: int, count: int, phase: RecipePhase) -> None:
        rate = self.measured_steps_per_s()
        left = self.steps_left()
        eta = (
            f"; recipe ETA about {left / rate / 3600:.1f} h ({left:,} steps at the {rate:.1f} steps/s measured so far)"
            if rate
            else f"; {left:,} online steps left in the recipe"
        )
        settings = ", ".join(
            f"{key} {getattr(phase, key)}"
            for key in ("init_from", "return_reserve", "pretrain_updates", "learning_rate")
            if getattr(phase, key) is not None
        )
        self.say(
            f"phase {index}/{count} {phase.name}: run {phase.run} until step {phase.steps:,}"
            + (f" ({settings})" if settings else "")
            + eta
        )

    def _trainer(self, phase: RecipePhase):
        """The phase's Trainer: its run started (the first phase naming it, or one that never wrote a
        checkpoint) or resumed, through :func:`~uav_harvest.training.run_folder.open_run`."""
        run_dir = self.out / phase.run
        resume = holds_run(run_dir)
        settings: dict[str, Any] = {"keep_policies": phase.keep_policies,
                                    "balance_uav_counts": phase.balance_uav_counts}
        if phase.learning_rate is not None:
            settings["learning_rate"] = phase.learning_rate
        new_run: dict[str, Any] = {}  # settings that fix a run when it starts
        if phase.return_reserve is not None:
            new_run["return_reserve"] = phase.return_reserve
        if phase.pretrain_updates is not None:
            new_run["demonstrations.pretrain_updates"] = phase.pretrain_updates
        source = self.out / phase.init_from if phase.init_from is not None else None
        if not resume and source is not None and not source.exists():
            raise UserInputError(
                f"{self.recipe.source}: phase {phase.name}: init_from {source} does not exist "
                "(the earlier phase did not write it)"
            )
        return open_run(run_dir, self.grid_map, load_learning_config(self.recipe.config), resume=resume,
                        settings=settings, new_run=new_run, seed=None if resume else self.seed,
                        init_from=None if resume else source,
                        wording=RunWording(prefix=f"{self.recipe.source}: phase {phase.name}: resume"),
                        device=self.device, progress=self.progress, tensorboard=self.tensorboard)

    def _run_phase(self, phase: RecipePhase) -> dict:
        trainer = self._trainer(phase)
        wall, cpu = time.monotonic(), time.process_time()
        steps_start, updates_start = trainer.step, trainer.agent.updates
        started = _now()
        try:
            result = trainer.train(phase.steps)
        finally:
            trainer.close()
        report = {
            "event": "phase",
            "phase": phase.name,
            "run": phase.run,
            "started": started,
            "ended": _now(),
            "wall_s": round(time.monotonic() - wall, 3),
            "cpu_s": round(time.process_time() - cpu, 3),
            "steps_start": steps_start,
            "steps_end": result.steps,
            "steps_target": phase.steps,
            "updates_start": updates_start,
            "updates_end": result.updates,
            "learning_rate": trainer.config.learning_rate,
            "return_reserve": trainer.config.return_reserve,
            "interrupted": result.interrupted,
            "last_evaluation": result.last_evaluation,
            "torch_threads": _torch_threads(),
            "cpu_count": os.cpu_count(),
            "device": self.device,
        }
        self._log(report)
        return report

    def _average(self) -> str:
        from uav_harvest.learning.averaging import (  # deferred: torch
            average_policies,
            scheduled_snapshots,
            snapshot_files,
        )
        from uav_harvest.learning.checkpoint import save_policy  # deferred: torch

        if self.state.get("averaged") and Path(self.state["averaged"]).is_file():
            return self.state["averaged"]
        folder = self.out / self.recipe.average_run / POLICY_HISTORY_DIR
        final_step = max(phase.steps for phase in self.recipe.phases if phase.run == self.recipe.average_run)
        every = load_learning_config(self.recipe.config).checkpoint_every
        snapshots = scheduled_snapshots(snapshot_files(folder) if folder.is_dir() else [], every, final_step)
        chosen = snapshots[-self.recipe.average_last :]
        target = self.out / f"{self.grid_map.name}_averaged.safetensors"
        if len(chosen) >= 2:
            network, info = average_policies(chosen, self.grid_map)
            save_policy(
                target,
                network,
                self.grid_map,
                info.observation,
                info.return_reserve,
                averaged_from=tuple(str(path) for path in chosen),
            )
            self.say(
                f"averaged {len(chosen)} snapshots of run {self.recipe.average_run} "
                f"({chosen[0].name} ... {chosen[-1].name}) -> {target}"
            )
        else:  # fewer than two snapshots (a short recipe): its last policy ships as it is
            shutil.copyfile(self.out / self.recipe.average_run / POLICY_LAST, target)
            self.say(f"run {self.recipe.average_run} kept {len(chosen)} snapshot(s): its last policy -> {target}")
        self.state["averaged"] = str(target)
        self._save_state()
        self._log({"event": "average", "ended": _now(), "sources": [str(path) for path in chosen], "out": str(target)})
        return str(target)

    def _ship(self, averaged: str) -> dict:
        wall, cpu = time.monotonic(), time.process_time()
        self.say(
            f"shipping: {self.recipe.ship_episodes} scenarios (seed {self.recipe.ship_seed}) of the policy and of "
            f"greedy -> {self.ship_dest}"
        )
        metadata = ship_policy(
            averaged,
            self.map_spec,
            episodes=self.recipe.ship_episodes,
            seed=self.recipe.ship_seed,
            dest=self.ship_dest,
            progress=self.progress,
            command="uav-harvest " + " ".join(sys.argv[1:]) if sys.argv else "",
            recipe=self._recipe_record(),
        )
        self.state["shipped"] = metadata["file"]
        self._save_state()
        self._log(
            {
                "event": "ship",
                "ended": _now(),
                "wall_s": round(time.monotonic() - wall, 3),
                "cpu_s": round(time.process_time() - cpu, 3),
                "file": metadata["file"],
                "evaluation": metadata["evaluation"],
                "greedy_evaluation": metadata["greedy_evaluation"],
            }
        )
        return metadata

    # --- the logs that go in the repository ---

    def _export_logs(self) -> None:
        if self.logs_dest is not None:
            written = self.export_logs(self.logs_dest)
            self.say(f"logs: {len(written)} files -> {self.logs_dest}")

    def export_logs(self, dest: Path) -> list[Path]:
        """Copy the recipe's small logs into ``dest``, e.g. ``docs/experiments/logs/<map>``: the phase log,
        the recipe's state without machine paths, and per run its run_log.jsonl, evaluations.jsonl and
        run.json (map, counters and learning config from its checkpoint). Kilobytes, no weights: what
        ``uav-harvest report --recipe-logs`` draws the learning curves and the CPU hours from."""
        dest = Path(dest)
        written: list[Path] = []
        if (self.out / RECIPE_LOG).is_file():
            written.append(atomic_write(dest / RECIPE_LOG, (self.out / RECIPE_LOG).read_bytes(), parents=True))
        state = {key: self.state.get(key) for key in ("recipe_name", "map", "map_hash", "seed", "started",
                                                      "phases_done")}
        state["phases"] = [dict(phase.__dict__) for phase in self.recipe.phases]
        written.append(atomic_write(dest / RECIPE_STATE, (json.dumps(state, indent=1) + "\n").encode(), parents=True))
        for run in dict.fromkeys(phase.run for phase in self.recipe.phases):
            written += export_run_logs(self.out / run, dest / run)
        return written

    def _recipe_record(self) -> dict:
        """What the shipped metadata says of the recipe: its phases and their cost from the phase log."""
        sessions = self.phase_sessions()
        cpu_s = sum(line.get("cpu_s", 0.0) for line in sessions)
        wall_s = sum(line.get("wall_s", 0.0) for line in sessions)
        return {
            "name": self.recipe.name,
            "phases": [phase.__dict__ for phase in self.recipe.phases],
            "average": {"run": self.recipe.average_run, "last": self.recipe.average_last},
            "seed": self.seed,
            "training_wall_h": round(wall_s / 3600, 3),
            "training_cpu_h": round(cpu_s / 3600, 3),
        }


def _state_version(state: Any) -> Any:
    return state.get("version") if isinstance(state, dict) else None


def _torch_threads() -> int:
    import torch  # deferred: torch

    return torch.get_num_threads()
