"""Training cost: steps, updates, wall and CPU time of the run folders given with ``--training-cost``, beside
the paper's (paper §VI-A)."""
from __future__ import annotations

from pathlib import Path

from uav_harvest.report.context import ReportInputs
from uav_harvest.report.markdown import duration, table
from uav_harvest.report.run_readers import training_cost

#: The paper's training cost (paper §VI-A).
PAPER_TRAINING_COST = "about 40 h for 3,000,000 steps on manhattan32 on a 2017 Nvidia Titan Xp GPU"


def _session_commands(commands: list[str]) -> list[str]:
    """The distinct command lines of a run's sessions, their ``--out`` (a folder of the machine that
    trained, not in the repository) written as RUN_DIR."""
    distinct: dict[str, None] = {}
    for command in commands:
        words = command.split()
        for index, word in enumerate(words[:-1]):
            if word == "--out":
                words[index + 1] = "RUN_DIR"
        distinct[" ".join(words)] = None
    return list(distinct)


def section(report: ReportInputs) -> list[str]:
    runs = [Path(run) for run in report.settings.training_cost]
    lines = [
        "## Training cost",
        "",
        f"The paper: {PAPER_TRAINING_COST}. Ours, per run folder given with `--training-cost` (wall and CPU "
        "time summed over the run's training sessions; CPU time is the training process's, all threads):",
        "",
    ]
    if not runs:
        return lines + ["Not in this report: no run folders were given (`--training-cost RUN_DIR ...`).", ""]
    rows, notes = [], []
    for run in runs:
        cost = training_cost(run)
        wall = duration(cost["wall_s"]) if cost["wall_s"] is not None else "not recorded"
        cpu = duration(cost["cpu_s"]) if cost["cpu_s"] is not None else "not recorded"
        # Only where counts and times end at the same moment (run_log.jsonl sessions).
        rate = (
            f"{cost['updates'] / cost['wall_s']:.1f}"
            if cost.get("consistent") and cost["wall_s"] and cost["updates"]
            else "—"
        )
        rows.append(
            [
                f"`{run}`",
                cost["map"] or "?",
                cost["kind"] or "?",
                cost["demonstrations"] or "?",
                f"{cost['steps']:,}" if cost["steps"] is not None else "?",
                f"{cost['updates']:,}" if cost["updates"] is not None else "?",
                wall,
                cpu,
                rate,
                str(cost["sessions"]),
                ", ".join(map(str, cost["threads"])) or "?",
            ]
        )
        notes.append(
            f"- `{run}`: times from {cost['source'] or 'nothing (no run_log.jsonl, no TensorBoard events)'}"
            + ("" if cost.get("consistent") else "; steps and updates from its last checkpoint")
            + (f"; {cost['note']}" if cost.get("note") else "")
            + ("; its sessions ran " + "; ".join(f"`{c}`" for c in _session_commands(cost["commands"]))
               + " (RUN_DIR: the run folder of the training machine)" if cost["commands"] else "")
        )
    lines += table(
        [
            "run",
            "map",
            "observation",
            "demonstrations",
            "steps",
            "updates",
            "wall time",
            "CPU time",
            "updates/s (wall)",
            "sessions",
            "torch threads",
        ],
        rows,
    )
    return lines + notes + [""]

