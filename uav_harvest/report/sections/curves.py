"""Learning curves of compared runs at an equal update budget: the map-based against the scalar-input agent
(paper §VI-A, Fig. 4) and a run with DQfD demonstrations against one without (not in the paper)."""
from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path

from uav_harvest.errors import UserInputError
from uav_harvest.files import atomic_write
from uav_harvest.report.context import ComparedCurves, ReportInputs, ReportSettings
from uav_harvest.report.markdown import Figures, pct, table
from uav_harvest.report.run_readers import LearningCurve, read_learning_curve

FIG4_ROLES = {"map": "map-based (global-local maps)", "scalar": "scalar input"}
DEMONSTRATION_ROLES = {"with": "with demonstrations (DQfD)", "without": "without demonstrations"}


def plot_learning_curves(curves: list[LearningCurve], budget: int, path: Path, title: str) -> None:
    import matplotlib  # deferred: matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # deferred: matplotlib

    figure, (top, bottom) = plt.subplots(2, 1, figsize=(6.0, 6.0), dpi=130, sharex=True)
    for number, curve in enumerate(curves):
        color = f"C{number}"
        top.plot(curve.updates, 100 * curve.metrics["cral"], "-o", color=color, markersize=3, label=curve.label)
        bottom.plot(curve.updates, curve.metrics["mean_return"], "-o", color=color, markersize=3, label=curve.label)
    top.set_ylabel("collection ratio and landed (%)")
    top.set_ylim(0, 103)
    bottom.set_ylabel("return per UAV (held evaluation)")
    bottom.set_xlabel(f"gradient updates (budget {budget:,})")
    for axes in (top, bottom):
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7, loc="best")
    top.set_title(title, fontsize=9)
    figure.tight_layout()

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    plt.close(figure)
    atomic_write(path, buffer.getvalue())


def read_compared_curves(runs: dict[str, Path], roles: dict[str, str], option: str,
                         check: Callable[[str, LearningCurve], str | None]) -> tuple[list[LearningCurve], list[str]]:
    """The learning curves of ``runs`` (role -> folder) and why any is missing; a run of the wrong kind
    (``check``) is bad input."""
    curves, missing = [], []
    for role, label in roles.items():
        if role not in runs:
            missing.append(f"no `{role}=` run was given")
            continue
        curve, why = read_learning_curve(runs[role], label)
        if curve is None:
            missing.append(str(why))  # why a run has no curve
            continue
        problem = check(role, curve)
        if problem:
            raise UserInputError(f"{option} {role}={runs[role]}: {problem}")
        curves.append(curve)
    return curves, missing


def curve_section(heading: str, runs: dict[str, Path], compared: ComparedCurves,
                   roles: dict[str, str], option: str, intro: str, figures: Figures, figure_name: str) -> list[str]:
    """A learning-curve comparison at an equal update budget (``compared``: :func:`read_compared_curves`)."""
    lines = [f"## {heading}", "", intro, ""]
    if not runs:
        example = ",".join(f"{role}=RUN_DIR" for role in roles)
        return lines + [f"Not in this report: no runs were given (`{option} {example}`).", ""]
    curves, missing = compared
    if missing:
        return lines + ["Not in this report: " + "; ".join(missing) + ".", ""]
    budget = int(min(curve.updates.max() for curve in curves))
    clipped = [curve.until(budget) for curve in curves]
    late = [curve for curve in clipped if not len(curve.updates)]
    if late:
        # e.g. a run whose pre-training is longer than the whole other run: no common budget yet.
        path = figures.path(figure_name)
        plot_learning_curves(curves, budget, path, heading)
        firsts = "; ".join(f"{curve.label} (`{curve.run}`) first evaluated at "
                           f"{int(next(c for c in curves if c.run == curve.run).updates.min()):,} updates"
                           for curve in late)
        return lines + [f"No equal update budget yet: the shorter run ends at {budget:,} updates, and {firsts}. "
                        "The figure shows every evaluation of both runs as they are; train the shorter run on "
                        "for a comparison.", "", figures.link(path, heading), ""]
    lines.append(f"Update budget: **{budget:,} gradient updates** per run (the last evaluation of the shorter "
                 "run); evaluations beyond it are not shown. Each point is a greedy held evaluation of "
                 f"{clipped[0].episodes} scenarios (the trainer's fixed held seeds).")
    lines.append("")
    rows = []
    for curve in clipped:
        last = -1
        rows.append([curve.label, f"`{curve.run}`", f"{int(curve.updates[last]):,}", f"{int(curve.steps[last]):,}",
                     pct(curve.metrics["successful_landing"][last]), pct(curve.metrics["collection_ratio"][last]),
                     pct(curve.metrics["cral"][last]), f"{100 * curve.metrics['cral'].max():.1f} %",
                     f"{curve.metrics['mean_return'][last]:.1f}"])
    lines += table(["run", "folder", "updates", "steps", "landing", "collection ratio", "cral", "best cral",
                     "return per UAV"], rows)
    path = figures.path(figure_name)
    plot_learning_curves(clipped, budget, path, heading)
    lines += [figures.link(path, heading), ""]
    return lines


def _check_fig4(role: str, curve: LearningCurve) -> str | None:
    if curve.facts is None:
        return None
    kind = curve.facts.config.observation.kind
    wanted = "maps" if role == "map" else "scalar"
    if kind != wanted:
        return f"the run's observation.kind is {kind}, expected {wanted}"
    return None


def _check_demonstrations(role: str, curve: LearningCurve) -> str | None:
    if curve.facts is None:
        return None
    policy = curve.facts.config.demonstrations.policy
    if role == "with" and policy == "none":
        return "the run was trained without demonstrations (demonstrations.policy none)"
    if role == "without" and policy != "none":
        return f"the run was trained with {policy} demonstrations"
    return None


def read_fig4(settings: ReportSettings) -> ComparedCurves:
    """The ``--fig4`` runs' curves (read and checked before the long evaluations)."""
    return read_compared_curves(settings.fig4, FIG4_ROLES, "--fig4", _check_fig4)


def read_demonstrations(settings: ReportSettings) -> ComparedCurves:
    """The ``--demo-curves`` runs' curves (read and checked before the long evaluations)."""
    return read_compared_curves(settings.demo_curves, DEMONSTRATION_ROLES, "--demo-curves", _check_demonstrations)


def fig4_section(report: ReportInputs) -> list[str]:
    return curve_section(
        "Map-based vs scalar-input agent (paper Fig. 4)",
        report.settings.fig4,
        report.fig4,
        FIG4_ROLES,
        "--fig4",
        "The paper trains its map-based agent beside agents that see only concatenated scalars (ego and "
        "UAV positions, flight times, status, device positions and data; `config/scalar.yaml`) and finds "
        "that the scalar agents do not learn the task. Here: held-evaluation learning curves of the two "
        "runs at an equal number of gradient updates.",
        report.figures,
        "fig4_map_vs_scalar.png",
    )


def demonstrations_section(report: ReportInputs) -> list[str]:
    return curve_section(
        "Learning with and without demonstrations",
        report.settings.demo_curves,
        report.demonstrations,
        DEMONSTRATION_ROLES,
        "--demo-curves",
        "Not in the paper: DQfD (Hester et al. 2018) demonstrations of the greedy planner (`config/dqfd.yaml`) "
        "against a run without them, at an equal number of gradient updates (pre-training updates count).",
        report.figures,
        "demonstrations_learning_curves.png",
    )
