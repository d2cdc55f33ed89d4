"""How the shipped policies were trained: the recipe's phases, sessions, CPU hours and held-evaluation curve,
read from its exported logs in the repository (:mod:`uav_harvest.report.recipe_logs`)."""
from __future__ import annotations

from uav_harvest.report.context import ReportInputs
from uav_harvest.report.recipe_logs import recipe_section
from uav_harvest.report.sections.table3 import PAPER_TABLE3


def section(report: ReportInputs) -> list[str]:
    figures = report.figures
    return recipe_section(report.settings.recipe_logs, figures.path, figures.link, PAPER_TABLE3)
