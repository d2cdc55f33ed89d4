"""EVALUATION.md's "how the shipped policies were trained": a recipe's exported logs as a table and a curve.

A recipe run (``uav-harvest train --recipe shipped --logs-dest DIR``) leaves in DIR its phase log
(``run_log.jsonl``: one line per phase session, with wall and CPU seconds), and per training run
its own ``run_log.jsonl``, ``evaluations.jsonl`` (the held evaluations) and ``run.json``: kilobytes
that live in the repository (``docs/experiments/logs/<map>``), so the section regenerates on any
clone. Nothing here reads a checkpoint or a policy.
"""
from __future__ import annotations

import io
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uav_harvest.errors import UserInputError
from uav_harvest.files import atomic_write
from uav_harvest.report.markdown import table
from uav_harvest.training.recipe import RECIPE_LOG, RECIPE_STATE
from uav_harvest.training.run_folder import EVALUATION_LOG, read_json_lines

#: Landing the CI bar asks of a shipped policy (the paper's Table 3 lands 99.4 % / 98.8 %).
LANDING_BAR = 0.98
#: Training steps of the paper's agents (§V-D, its hyperparameter table): 3 M on manhattan32, 4 M on urban50.
PAPER_STEPS = {"manhattan32": 3_000_000, "urban50": 4_000_000}


@dataclass
class PhaseCost:
    """One recipe phase, its sessions summed."""

    name: str
    run: str
    sessions: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    steps_end: int = 0
    steps_target: int = 0
    updates_end: int = 0
    learning_rate: float | None = None
    return_reserve: int | None = None
    finished: bool = False


@dataclass
class HeldEvaluation:
    run: str
    step: int  # mission steps of its run
    recipe_step: int  # online steps of the recipe (the runs one after the other)
    cral: float
    landing: float
    updates: int = 0  # gradient updates of its run when it was flown
    episodes: int = 0


@dataclass
class PhaseSession:
    """One line of the phase log: a phase trained for one session."""

    run: str
    updates_start: int
    updates_end: int
    cpu_s: float


@dataclass
class BarCrossing:
    """The first held evaluation that met a bar, and the recipe's CPU time until it was flown."""

    evaluation: HeldEvaluation
    cpu_h: float


@dataclass
class RecipeLogs:
    """A folder of exported recipe logs, read."""

    folder: Path
    map_name: str
    recipe_name: str
    phases: list[PhaseCost]
    evaluations: list[HeldEvaluation] = field(default_factory=list)
    run_offsets: dict[str, int] = field(default_factory=dict)  # run -> recipe step at which it starts
    shipped: dict[str, Any] | None = None  # the phase log's ship line
    sessions: list[PhaseSession] = field(default_factory=list)  # in the order they ran

    @property
    def cpu_h(self) -> float:
        return sum(phase.cpu_s for phase in self.phases) / 3600.0

    @property
    def wall_h(self) -> float:
        return sum(phase.wall_s for phase in self.phases) / 3600.0

    def cpu_s_until(self, run: str, updates: int) -> float:
        """CPU seconds of the recipe until ``run`` had made ``updates`` updates: every earlier session
        whole, the session that made them in proportion to its updates."""
        spent = 0.0
        for session in self.sessions:
            if session.run == run and session.updates_start < updates <= session.updates_end:
                share = (updates - session.updates_start) / (session.updates_end - session.updates_start)
                return spent + share * session.cpu_s
            spent += session.cpu_s
        return spent

    def first_reaching(self, cral: float, landing: float) -> BarCrossing | None:
        """The first held evaluation, in recipe order, with at least ``cral`` and ``landing``."""
        for evaluation in sorted(self.evaluations, key=lambda e: e.recipe_step):
            if evaluation.cral >= cral and evaluation.landing >= landing:
                return BarCrossing(evaluation, self.cpu_s_until(evaluation.run, evaluation.updates) / 3600.0)
        return None


def read_recipe_logs(folder: Path) -> RecipeLogs:
    """Read DIR of ``--recipe-logs MAP=DIR``; a folder that is not one is bad input."""
    folder = Path(folder)
    state_path, log_path = folder / RECIPE_STATE, folder / RECIPE_LOG
    if not state_path.is_file() or not log_path.is_file():
        raise UserInputError(
            f"--recipe-logs {folder}: expected the logs of a recipe ({RECIPE_STATE} and {RECIPE_LOG}, as "
            "`uav-harvest train --recipe ... --logs-dest DIR` writes them)"
        )
    try:
        state = json.loads(state_path.read_text())
        declared = [(str(phase["name"]), str(phase["run"]), int(phase["steps"])) for phase in state["phases"]]
        phases = {str(phase["name"]): PhaseCost(str(phase["name"]), str(phase["run"]), steps_target=int(phase["steps"]),
                                                learning_rate=phase.get("learning_rate"),
                                                return_reserve=phase.get("return_reserve"))
                  for phase in state["phases"]}
    except (ValueError, KeyError, TypeError, AttributeError) as error:
        raise UserInputError(f"{state_path}: not an exported recipe state ({error})") from None
    shipped = None
    sessions: list[PhaseSession] = []
    for line in read_json_lines(log_path):
        if line.get("event") == "ship":
            shipped = line
        if line.get("event") != "phase" or line.get("phase") not in phases:
            continue
        phase = phases[line["phase"]]
        sessions.append(PhaseSession(phase.run, int(line.get("updates_start", 0)), int(line.get("updates_end", 0)),
                                     float(line.get("cpu_s", 0.0))))
        phase.sessions += 1
        phase.wall_s += float(line.get("wall_s", 0.0))
        phase.cpu_s += float(line.get("cpu_s", 0.0))
        phase.steps_end = max(phase.steps_end, int(line.get("steps_end", 0)))
        phase.updates_end = max(phase.updates_end, int(line.get("updates_end", 0)))
        phase.learning_rate = line.get("learning_rate", phase.learning_rate)
        phase.return_reserve = line.get("return_reserve", phase.return_reserve)
        phase.finished = phase.finished or not line.get("interrupted", True)
    logs = RecipeLogs(folder, str(state.get("map")), str(state.get("recipe_name")), list(phases.values()),
                      shipped=shipped, sessions=sessions)
    offset = 0
    for run in dict.fromkeys(run for _, run, _ in declared):
        logs.run_offsets[run] = offset
        path = folder / run / EVALUATION_LOG
        held = read_json_lines(path) if path.is_file() else []
        for line in held:
            logs.evaluations.append(HeldEvaluation(run, int(line["step"]), offset + int(line["step"]),
                                                   float(line["cral"]), float(line["successful_landing"]),
                                                   int(line.get("updates", 0)), int(line.get("episodes", 0))))
        offset += max((phase.steps_end for phase in logs.phases if phase.run == run), default=0)
    return logs


def plot_recipe_curve(logs: RecipeLogs, path: Path, paper_cral: float | None = None) -> None:
    """Held evaluations over the recipe's online steps, one colour per run, the phase starts marked,
    and the paper's Table 3 (``paper_cral``) as a line."""
    import matplotlib  # deferred: matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # deferred: matplotlib

    figure, axes = plt.subplots(figsize=(6.4, 3.6), dpi=130)
    for number, run in enumerate(logs.run_offsets):
        points = [e for e in logs.evaluations if e.run == run]
        if points:
            axes.plot([e.recipe_step for e in points], [100 * e.cral for e in points], "-o", markersize=2.5,
                      color=f"C{number}", label=f"run {run}: collection ratio and landed")
            axes.plot([e.recipe_step for e in points], [100 * e.landing for e in points], ":^", markersize=2.5,
                      color=f"C{number}", label=f"run {run}: landing")
    reached: dict[str, int] = {}  # run -> where its next phase starts (its steps)
    for phase in logs.phases:
        if phase.sessions:  # a phase not started yet has no start to mark
            start = logs.run_offsets[phase.run] + reached.get(phase.run, 0)
            axes.axvline(start, color="0.6", linewidth=0.8)
            axes.text(start, 2, f" {phase.name}", fontsize=7, rotation=90, va="bottom", color="0.35")
        reached[phase.run] = phase.steps_target if phase.finished else phase.steps_end
    if paper_cral is not None:
        axes.axhline(100 * paper_cral, color="0.2", linestyle="--", linewidth=0.8,
                     label=f"paper, Table 3: {100 * paper_cral:.1f} %")
    axes.set_xlabel("online mission steps of the recipe")
    axes.set_ylabel("held evaluation (%)")
    axes.set_ylim(0, 103)
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7, loc="best")
    axes.set_title(f"{logs.map_name}: recipe '{logs.recipe_name}'", fontsize=9)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    plt.close(figure)
    atomic_write(path, buffer.getvalue())


def _sample_efficiency(logs: RecipeLogs, bar: dict[str, float]) -> list[str]:
    """When the held evaluations first met the paper's Table 3 (``bar``), and at what CPU cost."""
    wanted = f"collection ratio and landed ≥ {100 * bar['cral']:.1f} %, landing ≥ {100 * LANDING_BAR:.0f} %"
    crossing = logs.first_reaching(bar["cral"], LANDING_BAR)
    if crossing is None:
        return [f"Sample efficiency: no held evaluation has met the paper's Table 3 yet ({wanted}).", ""]
    held = crossing.evaluation
    paper = ""
    if logs.map_name in PAPER_STEPS:
        paper = (f" The paper trains {PAPER_STEPS[logs.map_name]:,} steps on this map (§V-D) and gives one time: "
                 "about 40 hours on a 2017 GPU for manhattan32's 3,000,000 (§VI-B).")
    return [
        f"Sample efficiency: the first held evaluation to meet the paper's Table 3 ({wanted}) flew at step "
        f"{held.step:,} of run `{held.run}` ({held.recipe_step:,} online steps into the recipe): "
        f"{100 * held.cral:.1f} %, landing {100 * held.landing:.0f} %, after **{crossing.cpu_h:.1f} CPU hours** "
        f"of the recipe.{paper} A held evaluation flies {held.episodes or 100} scenarios, so one crossing is a "
        "noisy mark; the shipping evaluation is the number to quote.",
        "",
    ]


def recipe_section(folders: dict[str, Path], figure_path: Callable[[str], Path],
                   link: Callable[[Path, str], str], bars: dict[str, dict[str, float]] | None = None) -> list[str]:
    """The Markdown of the section (``folders``: map -> exported logs; ``bars``: map -> the paper's Table 3)."""
    lines = ["## How the shipped policies were trained", ""]
    if not folders:
        return lines + ["Not in this report: no recipe logs were given (`--recipe-logs MAP=DIR`).", ""]
    lines += [
        "Each shipped policy is the output of one command, `uav-harvest train --map MAP --recipe shipped` "
        "(`config/recipes/shipped.yaml`, docs/training.md). Its logs are committed, so this section is read "
        "from the repository: per phase, the sessions it took, where it stopped, and its wall and CPU time "
        "(the training process, all threads, summed over sessions).",
        "",
    ]
    for folder in folders.values():
        logs = read_recipe_logs(folder)
        lines += [f"### {logs.map_name}", "", f"Logs: `{folder}`.", ""]
        rows = []
        for phase in logs.phases:
            rows.append([
                phase.name, phase.run, f"{phase.steps_end:,} / {phase.steps_target:,}", f"{phase.updates_end:,}",
                "—" if phase.learning_rate is None else f"{phase.learning_rate:g}",
                "off" if phase.return_reserve is None else str(phase.return_reserve),
                str(phase.sessions), f"{phase.wall_s / 3600:.2f} h", f"{phase.cpu_s / 3600:.2f} h",
                "done" if phase.finished else ("in progress" if phase.sessions else "not started"),
            ])
        header = ["phase", "run", "steps / target", "updates", "learning rate", "low-battery return", "sessions",
                  "wall", "CPU", "state"]
        lines += table(header, rows)
        lines += [f"CPU time of the recipe on {logs.map_name}: **{logs.cpu_h:.1f} CPU hours** "
                  f"({logs.wall_h:.1f} h wall)" + ("" if all(p.finished for p in logs.phases)
                                                   else ", so far: the recipe has not finished") + ".", ""]
        if logs.shipped:
            ours, greedy = logs.shipped["evaluation"], logs.shipped["greedy_evaluation"]
            lines += [f"Shipping evaluation ({ours['episodes']} scenarios from seed {ours['seed']}): collection "
                      f"ratio and landed {100 * ours['cral']:.1f} %, landing {100 * ours['successful_landing']:.1f} "
                      f"%; greedy {100 * greedy['cral']:.1f} %.", ""]
        if bars and logs.map_name in bars:
            lines += _sample_efficiency(logs, bars[logs.map_name])
        if logs.evaluations:
            path = figure_path(f"{logs.map_name}_recipe_curve.png")
            plot_recipe_curve(logs, path, (bars or {}).get(logs.map_name, {}).get("cral"))
            lines += [link(path, f"{logs.map_name}: held evaluations through the recipe"), ""]
    return lines
