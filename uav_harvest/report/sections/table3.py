"""Monte Carlo performance beside the paper's Table 3 (paper §VI-C, Table 3): per map, every policy over the
same ``--episodes`` scenarios, with 95 % intervals (:mod:`uav_harvest.evaluation.montecarlo`)."""
from __future__ import annotations

from uav_harvest.evaluation.montecarlo import evaluate_policy
from uav_harvest.evaluation.results import METRICS
from uav_harvest.report.context import ReportInputs, other_return, policy_label, return_label
from uav_harvest.report.markdown import ci, pct, table
from uav_harvest.sim.world import World, WorldConfig

#: The paper's Table 3 (paper §VI-C/D, Table 3): 1000 Monte Carlo scenarios, greedy DDQN.
PAPER_TABLE3 = {
    "manhattan32": {"successful_landing": 0.994, "collection_ratio": 0.880, "cral": 0.875},
    "urban50": {"successful_landing": 0.988, "collection_ratio": 0.821, "cral": 0.811},
}
METRIC_LABELS = {"successful_landing": "successful landing", "collection_ratio": "collection ratio",
                 "cral": "collection ratio and landed"}


def section(report: ReportInputs) -> list[str]:
    contexts, settings, bar = report.contexts, report.settings, report.bar
    lines = ["## Monte Carlo performance (paper Table 3)", "",
             f"{settings.episodes:,} scenarios per map, sampled from the map's ranges with scenario seeds "
             f"{settings.seed}..{settings.seed + settings.episodes - 1} (the same scenarios and fading for every "
             "policy); greedy decisions. Each cell: mean and 95 % interval (Wilson for landing, normal "
             "approximation for the ratios). The *paper* column quotes the paper's Table 3 (its DDQN, 1000 "
             "scenarios); greedy is this package's battery-aware shortest-path planner, random draws uniform "
             "actions.", ""]
    for context in contexts:
        name = context.grid_map.name
        lines += [f"### {name}", "", f"Learned policy: {context.learned_note}", ""]
        results = {}
        for label, policy in context.policies.items():
            results[label] = evaluate_policy(context.grid_map, policy, settings.episodes, seed=settings.seed,
                                             world=context.world_for(label), progress=settings.progress,
                                             description=f"{name} {label}", cache=settings.evaluation_cache)
            bar.update(1)
        guarded, other_reserve = other_return(context, settings)
        if guarded:
            world = World(context.grid_map, WorldConfig(return_reserve=other_reserve), context.los_table)
            results["ours_return"] = evaluate_policy(context.grid_map, context.policies["ours"], settings.episodes,
                                                     seed=settings.seed, world=world, progress=settings.progress,
                                                     description=f"{name} ours, other return",
                                                     cache=settings.evaluation_cache)
            bar.update(1)
        paper = PAPER_TABLE3.get(name)
        ours = [label for label in ("ours", "ours_return") if label in results]
        trained_reserve = getattr(context.policies.get("ours"), "return_reserve", None)
        ours_label = policy_label("ours")
        if trained_reserve is not None:
            ours_label += f" + low-battery return ({trained_reserve})"
        header = [
            "metric",
            *[ours_label] * ("ours" in results),
            *[return_label(other_reserve)] * guarded,
            "paper (Table 3)",
            "greedy",
            "random",
        ]
        rows = []
        for metric in METRICS:
            row = [METRIC_LABELS[metric]]
            row += [f"{pct(results[label].mean(metric))} {ci(results[label].ci95(metric))}" for label in ours]
            row.append(pct(paper[metric]) if paper else "—")
            for label in ("greedy", "random"):
                row.append(f"{pct(results[label].mean(metric))} {ci(results[label].ci95(metric))}")
            rows.append(row)
        rows.append(
            [
                "mean return per UAV",
                *[f"{results[label].mean('episode_return'):.1f}" for label in ours],
                "—",
                f"{results['greedy'].mean('episode_return'):.1f}",
                f"{results['random'].mean('episode_return'):.1f}",
            ]
        )
        lines += table(header, rows)
        returns = sorted(
            {reserve for reserve in (trained_reserve, other_reserve if guarded else None) if reserve is not None}
        )
        for reserve in returns:
            lines += [
                f"*low-battery return ({reserve})*: the safety controller's optional return (not in the "
                f"paper; `--return-reserve {reserve}`): a UAV whose flight time left is at most its way home "
                f"+ 1 + {reserve} steps is flown home on a shortest path and lands.",
                "",
            ]
        if trained_reserve is not None:
            lines += [
                f"This policy was trained with the return ({trained_reserve}) and flies with it by default "
                "(its file records it); greedy and random fly without it, as in the paper.",
                "",
            ]
        if paper is None:
            lines += [f"The paper has no results for map `{name}`.", ""]
    return lines
