"""Generalization sweeps (paper §VI-C, Fig. 8): one scenario parameter at a time over the paper's values,
every policy on one axis, solid inside the training range and dashed outside."""
from __future__ import annotations

from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.montecarlo import SCENARIO_PARAMETERS, plot_sweeps, sweep, training_range
from uav_harvest.report.context import ReportInputs, policy_label
from uav_harvest.report.markdown import ci, pct, safe_name, table


def section(report: ReportInputs) -> list[str]:
    contexts, settings, figures, bar = report.contexts, report.settings, report.figures, report.bar
    lines = [
        "## Generalization sweeps (paper Fig. 8)",
        "",
        f"One scenario parameter at a time takes the paper's values; the others are sampled from the map's "
        f"ranges. {settings.sweep_episodes:,} scenarios per point (seeds {settings.seed}.."
        f"{settings.seed + settings.sweep_episodes - 1}, the same at every point). The plots show collection "
        "ratio and landed with its 95 % band, solid inside the training range and dashed outside it "
        "(open markers: outside); the tables give the same numbers.",
        "",
    ]
    for context in contexts:
        name = context.grid_map.name
        lines += [f"### {name}", ""]
        for parameter in SCENARIO_PARAMETERS:
            low, high = training_range(context.grid_map, parameter)
            series, problems = {}, []
            for label, policy in context.policies.items():
                try:
                    series[policy_label(label)] = sweep(
                        context.grid_map,
                        policy,
                        parameter,
                        None,
                        settings.sweep_episodes,
                        seed=settings.seed,
                        world=context.world_for(label),
                        progress=settings.progress,
                        cache=settings.evaluation_cache,
                    )
                except UserInputError as error:
                    problems.append(f"{policy_label(label)}: {error}")
                bar.update(1)
            meaning = SCENARIO_PARAMETERS[parameter][2]
            lines += [f"#### {meaning} (training range {low:g}..{high:g})", ""]
            if problems:
                lines += [f"Not swept: {'; '.join(problems)}.", ""]
            if not series:
                continue
            path = figures.path(f"{safe_name(name)}_sweep_{parameter}.png")
            plot_sweeps(context.grid_map, parameter, series, path, title=f"sweep of {parameter}")
            lines += [figures.link(path, f"{name}: sweep of {parameter}"), ""]
            values = [point.value for point in next(iter(series.values()))]
            header = [parameter, *[f"{label} cral" for label in series]]
            rows = []
            for index, value in enumerate(values):
                inside = low <= value <= high
                rows.append(
                    [
                        f"{value:g}" + ("" if inside else " (outside)"),
                        *[
                            f"{pct(points[index].result.mean('cral'))} {ci(points[index].result.ci95('cral'))}"
                            for points in series.values()
                        ],
                    ]
                )
            lines += table(header, rows)
    return lines
