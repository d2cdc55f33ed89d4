"""The landing ablations (docs/experiments/2026-12-landing-ablations.md): what each arm of
``config/ablations/`` measured on the held scenarios, from the ``held.json`` files ``scripts/ablations.py``
writes per arm (``--ablation-logs DIR``)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from uav_harvest.errors import UserInputError
from uav_harvest.report.context import ReportInputs
from uav_harvest.report.markdown import table

HELD_FILE = "held.json"
EXPERIMENT_LOG = "docs/experiments/2026-12-landing-ablations.md"
#: The reference rows (no training) come first, in this order.
REFERENCES = ("greedy", "start")


def read_ablations(folder: Path) -> list[dict[str, Any]]:
    """Every arm's ``held.json`` under ``folder`` (one folder per arm), references first, then by name;
    a file that is not an arm's measurement is refused with one line."""
    if not folder.is_dir():
        raise UserInputError(f"--ablation-logs {folder}: no such folder")
    arms = []
    for path in sorted(folder.glob(f"*/{HELD_FILE}")):
        try:
            held = json.loads(path.read_text())
            for setting in ("paper", "return", "agreement"):
                if not isinstance(held.get(setting), dict):
                    raise ValueError(f"no '{setting}' measurement")
        except (OSError, ValueError) as error:
            raise UserInputError(f"--ablation-logs: {path}: not an ablation arm's measurement ({error})") from None
        arms.append({"arm": path.parent.name, **held})
    order = {name: index for index, name in enumerate(REFERENCES)}
    return sorted(arms, key=lambda arm: (order.get(arm["arm"], len(order)), arm["arm"]))


def _percent(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.1f} %"


def section(report: ReportInputs) -> list[str]:
    return ablation_lines(report.settings.ablation_logs)


def ablation_lines(folder: Path | None) -> list[str]:
    """The section's Markdown from the arms' logs in ``folder`` (None: not in this report)."""
    lines = ["## Landing ablations", ""]
    if folder is None:
        return lines + ["Not in this report: no ablation logs were given (`--ablation-logs DIR`).", ""]
    arms = read_ablations(Path(folder))
    if not arms:
        return lines + [f"No arm has measured yet (no `*/{HELD_FILE}` in `{folder}`).", ""]
    rows = []
    for arm in arms:
        paper, homed, agreement = arm["paper"], arm["return"], arm["agreement"]
        steps = "—" if arm["arm"] in REFERENCES else f"{arm.get('steps', 0):,}"
        rows.append([f"`{arm['arm']}`", steps, _percent(paper.get("successful_landing")), _percent(paper.get("cral")),
                     _percent(homed.get("cral")),
                     _percent(agreement.get("agreement_with_equal_moves") or agreement.get("agreement"))])
    first = arms[0]
    lines += [
        f"Each arm of `config/ablations/` fine-tunes the same start for the same steps from the same seed; its last "
        f"weights fly {first.get('episodes', '?')} held scenarios (evaluation seed {first.get('held_seed', '?')}) "
        "without the low-battery return (the paper's setting) and with it (1 spare step), and greedy's agreement "
        "scenarios. `start` is the starting policy itself, `greedy` the baseline. Logs, commands and what "
        f"each arm changes: [{EXPERIMENT_LOG}]({EXPERIMENT_LOG}).",
        "",
        *table(["arm", "steps", "landing, no return", "cral, no return", "cral, return", "agreement with greedy"],
               rows),
    ]
    return lines
