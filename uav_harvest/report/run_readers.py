"""What the report reads from training run folders: its held-evaluation learning curve (``evaluations.jsonl``)
and its training cost (``run_log.jsonl`` sessions, else the span of its TensorBoard event files). A run's facts
(config and counters, from its checkpoint or the ``run.json`` of exported logs) come from
:func:`uav_harvest.training.run_folder.run_facts`."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.training.run_folder import EVALUATION_LOG, RUN_LOG, TENSORBOARD_DIR, RunFacts, run_facts


@dataclass
class LearningCurve:
    label: str
    run: Path
    updates: np.ndarray
    steps: np.ndarray
    metrics: dict[str, np.ndarray]  # cral, collection_ratio, successful_landing, mean_return
    episodes: int  # held scenarios per evaluation
    facts: RunFacts | None

    def until(self, budget: int) -> LearningCurve:
        keep = self.updates <= budget
        return LearningCurve(self.label, self.run, self.updates[keep], self.steps[keep],
                             {k: v[keep] for k, v in self.metrics.items()}, self.episodes, self.facts)


def read_learning_curve(run: Path, label: str) -> tuple[LearningCurve | None, str | None]:
    """The held evaluations of a run (``evaluations.jsonl``) over updates, or None and why not."""

    if not run.is_dir():
        return None, f"run folder `{run}` does not exist"
    log = run / EVALUATION_LOG
    if not log.is_file():
        return None, f"run folder `{run}` holds no {EVALUATION_LOG}"
    try:
        lines = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    except json.JSONDecodeError as error:
        raise UserInputError(f"{log}: not valid JSON lines ({error})") from None
    if not lines:
        return None, f"`{log}` is empty"
    facts = run_facts(run)
    updates = []
    for line in lines:
        if "updates" in line:
            updates.append(int(line["updates"]))
        elif facts is not None:  # written before evaluations logged their update count
            config = facts.config
            pretrain = config.demonstrations.pretrain_updates if config.demonstrations.policy != "none" else 0
            updates.append(pretrain + int(line["step"]) * config.updates_per_step)
        else:
            return None, f"`{log}` does not log update counts and `{run}` holds no checkpoint to derive them"
    order = np.argsort(np.asarray(updates), kind="stable")
    metrics = {name: np.asarray([lines[i][name] for i in order], dtype=np.float64)
               for name in ("cral", "collection_ratio", "successful_landing", "mean_return")}
    return LearningCurve(label, run, np.asarray(updates)[order], np.asarray([lines[i]["step"] for i in order]),
                         metrics, int(lines[-1].get("episodes", 0)), facts), None



def training_cost(run: Path) -> dict[str, Any]:
    """Steps, updates, wall and CPU time of a run folder: its ``run_log.jsonl`` sessions, or else the
    wall time spanned by its TensorBoard event files (CPU time then unknown)."""

    if not run.is_dir():
        raise UserInputError(f"--training-cost {run}: no such run folder")
    facts = run_facts(run)
    cost: dict[str, Any] = {"run": str(run), "steps": facts.steps if facts else None,
                            "updates": facts.updates if facts else None,
                            "kind": facts.config.observation.kind if facts else None,
                            "demonstrations": facts.config.demonstrations.policy if facts else None,
                            "map": facts.map_name if facts else None}
    log = run / RUN_LOG
    if log.is_file():
        sessions = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
        cost.update(source=RUN_LOG, sessions=len(sessions), wall_s=sum(s["wall_s"] for s in sessions),
                    cpu_s=sum(s["cpu_s"] for s in sessions),
                    threads=sorted({s.get("torch_threads") for s in sessions if s.get("torch_threads")}),
                    cpu_count=max((s.get("cpu_count") or 0) for s in sessions) or None,
                    commands=[" ".join(s.get("command", [])) for s in sessions])
        if sessions:
            # Counts of the moment the logged time ends; a newer checkpoint is a session still running.
            if facts is not None and facts.updates > sessions[-1]["updates_end"]:
                cost["note"] = (f"a session is still running or was killed: the checkpoint is at {facts.updates:,} "
                                "updates, the times cover the finished sessions")
            cost["steps"], cost["updates"] = sessions[-1]["steps_end"], sessions[-1]["updates_end"]
            cost["consistent"] = True
        return cost
    events = sorted((run / TENSORBOARD_DIR).glob("events.out.tfevents.*")) if (run / TENSORBOARD_DIR).is_dir() else []
    if events:
        from tensorboard.backend.event_processing.event_file_loader import EventFileLoader  # deferred: tensorboard

        wall = 0.0
        for path in events:
            times = [event.wall_time for event in EventFileLoader(str(path)).Load()]
            if times:
                wall += max(times) - min(times)
        cost.update(source="TensorBoard event timestamps (no run_log.jsonl: CPU time was not recorded)",
                    sessions=len(events), wall_s=wall, cpu_s=None, threads=[], cpu_count=None, commands=[])
        return cost
    cost.update(source=None, sessions=0, wall_s=None, cpu_s=None, threads=[], cpu_count=None, commands=[])
    return cost
