"""Where the learned policy loses to greedy: per-UAV behaviour of both (:mod:`uav_harvest.evaluation.diagnostics`)
on one-UAV missions and on Table 3's scenario distribution."""
from __future__ import annotations

from uav_harvest.evaluation.diagnostics import DISCOUNTS, EARLY_MARGIN_STEPS, IDLE_STEPS, FlightDiagnostics, diagnose
from uav_harvest.evaluation.montecarlo import evaluation_seeds, scenario_spec
from uav_harvest.report.context import ReportInputs, policy_label
from uav_harvest.report.markdown import pct, table
from uav_harvest.sim.scenario import sample_scenario


def _shortfall(ours: FlightDiagnostics, greedy: FlightDiagnostics, discount: float) -> float:
    """How much more greedy's discounted return is than ours, relative to ours (inf if ours is 0)."""
    mine, theirs = ours.discounted_return[discount], greedy.discounted_return[discount]
    return float("inf") if mine == 0 else (theirs - mine) / abs(mine)


def _relative_gap(ours: FlightDiagnostics, greedy: FlightDiagnostics, discount: float) -> str:
    gap = _shortfall(ours, greedy, discount)
    return "—" if gap == float("inf") else f"{100 * gap:+.1f} %"


def section(report: ReportInputs) -> list[str]:
    """Per-UAV behaviour of the learned policy and greedy (evaluation.diagnostics), on one-UAV missions
    (where the sweeps show the largest gap) and on Table 3's scenario distribution."""
    contexts, settings, bar = report.contexts, report.settings, report.bar

    count = settings.sweep_episodes
    seeds = evaluation_seeds(settings.seed, count)
    lines = [
        "## Where the learned policy loses to greedy",
        "",
        f"Each policy flies {count:,} scenarios with one UAV and {count:,} of Table 3's (seeds "
        f"{int(seeds[0])}..{int(seeds[-1])}); the numbers are means per UAV "
        "(`uav_harvest.evaluation.diagnostics`). *G(γ)* is a UAV's return discounted with γ; the paper "
        f"trains on G(0.95). *Early landing*: landed by its own choice with at least {EARLY_MARGIN_STEPS} "
        "steps to spare beyond its way home while more than 1 % of the mission's data was left. *Idle*: "
        f"{IDLE_STEPS} or more steps in a row airborne without moving, collecting less data per step than "
        "the step's movement penalty is worth. *Flown home*: the low-battery return took over.",
        "",
    ]
    header = [
        "map",
        "scenarios",
        "policy",
        "collection ratio",
        *[f"G({d:g})" for d in DISCOUNTS],
        "early landing",
        "idle",
        "flown home",
        "steps airborne",
    ]
    rows, notes, compressed = [], [], []
    for context in contexts:
        grid_map = context.grid_map
        flown = {label: policy for label, policy in context.policies.items() if label in ("ours", "greedy")}
        for title, settings_ in (("one UAV", {"uavs": 1}), ("Table 3's", {})):
            spec = scenario_spec(grid_map, settings_)
            scenarios = [sample_scenario(grid_map, spec, int(seed)) for seed in seeds]
            found = {
                label: diagnose(context.world_for(label), policy, scenarios, progress=settings.progress)
                for label, policy in flown.items()
            }
            for label, result in found.items():
                rows.append(
                    [
                        grid_map.name,
                        title,
                        policy_label(label),
                        pct(result.collection_ratio),
                        *[f"{result.discounted_return[d]:.2f}" for d in DISCOUNTS],
                        pct(result.early_landing),
                        pct(result.idle_stretch),
                        pct(result.flown_home),
                        f"{result.steps_airborne:.1f}",
                    ]
                )
            bar.update(1)
            if set(found) == {"ours", "greedy"}:
                ours, greedy = found["ours"], found["greedy"]
                compressed.append(0 <= _shortfall(ours, greedy, DISCOUNTS[0]) < _shortfall(ours, greedy, 1.0))
                gaps = ", ".join(f"G({d:g}) {_relative_gap(ours, greedy, d)}" for d in DISCOUNTS)
                notes.append(
                    f"- {grid_map.name}, {title} scenarios: greedy's collection ratio minus ours "
                    f"{100 * (greedy.collection_ratio - ours.collection_ratio):+.1f} points; its returns "
                    f"against ours: {gaps}."
                )
    lines += table(header, rows)
    if notes:
        lines += notes + [""]
        if all(compressed):
            lines += [
                "In every row greedy's lead is smaller in G(0.95) than in G(1): data many steps away weighs "
                "little in G(0.95), the objective the paper's policy is trained on, so that objective "
                "rewards closing the gap less than the gap in collected data would suggest.",
                "",
            ]
    return lines
