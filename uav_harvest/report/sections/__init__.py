"""The sections of EVALUATION.md, in their order: each a function of the evaluated contexts
(:class:`uav_harvest.report.context.ReportInputs`) to Markdown lines.

* **Table 3** (:mod:`.table3`): Monte Carlo over ``--episodes`` scenarios per map, every policy, 95 % intervals.
* **Fig. 8** (:mod:`.sweeps`): one sweep per scenario parameter and map, ``--sweep-episodes`` per point.
* **Fig. 5** (:mod:`.fig5`): the paper's example scenario for I = 1, 2, 3 UAVs.
* **Diagnostics** (:mod:`.diagnostics`): where the learned policy loses to greedy.
* **Fig. 4 and demonstrations** (:mod:`.curves`): learning curves of compared runs at an equal update budget.
* **Recipe** (:mod:`.recipe`): how the shipped policies were trained, from their committed logs.
* **Landing ablations** (:mod:`.ablations`): the arms of config/ablations/ on held scenarios, from their logs.
* **Training cost** (:mod:`.cost`) and **inference cost** (:mod:`.inference`).
"""
from __future__ import annotations

from collections.abc import Callable

from uav_harvest.report.context import ReportInputs
from uav_harvest.report.sections import ablations, cost, curves, diagnostics, fig5, inference, recipe, sweeps, table3

Section = Callable[[ReportInputs], list[str]]

SECTIONS: tuple[Section, ...] = (
    table3.section,
    sweeps.section,
    fig5.section,
    diagnostics.section,
    curves.fig4_section,
    curves.demonstrations_section,
    recipe.section,
    ablations.section,
    cost.section,
    inference.section,
)
