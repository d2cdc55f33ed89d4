"""Example trajectories (paper §VI-B, Fig. 5): the paper's scenario (K = 10, D = 15, b0 = 60) flown with
I = 1, 2, 3 UAVs, the device cells and the first I start cells of one seeded scenario, so only I changes."""
from __future__ import annotations

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.policy.base import Policy
from uav_harvest.report.context import ReportInputs, policy_label
from uav_harvest.report.markdown import pct, safe_name, table
from uav_harvest.report.trajectory_plot import MissionTrace, plot_mission, trace_from_steps
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.scenario import Scenario, ScenarioSpec, sample_scenario
from uav_harvest.sim.world import World

#: The paper's Fig. 5 captions (manhattan32): collection ratio for I = 1, 2, 3.
PAPER_FIG5_COLLECTION = {"manhattan32": {1: 0.562, 2: 0.765, 3: 1.0}}
#: The paper's Fig. 5 scenario: K devices with D data units each, b0 steps of flight time per UAV.
FIG5_DEVICES, FIG5_DATA, FIG5_FLIGHT_TIME, FIG5_UAVS = 10, 15.0, 60, (1, 2, 3)
#: Scenario seed of the Fig. 5 scenario (device cells, start cells, fading).
FIG5_SEED = 5


def fig5_scenarios(grid_map: GridMap, seed: int = FIG5_SEED) -> dict[int, Scenario]:
    """The paper's Fig. 5 scenario for I = 1, 2, 3: one seeded scenario of 3 UAVs and K = 10 devices with
    D = 15 each and b0 = 60, and the same devices with its first I start cells for each I."""

    base = sample_scenario(
        grid_map,
        ScenarioSpec(
            num_uavs=max(FIG5_UAVS), num_devices=FIG5_DEVICES, device_data=FIG5_DATA, flight_time=FIG5_FLIGHT_TIME
        ),
        seed,
    )
    return {
        uavs: Scenario(
            start_cells=base.start_cells[:uavs],
            flight_time=np.full(uavs, FIG5_FLIGHT_TIME),
            device_cells=base.device_cells,
            device_data=base.device_data,
            seed=base.seed,
        )
        for uavs in FIG5_UAVS
    }


def fly_trace(world: World, policy: Policy, scenario: Scenario) -> MissionTrace:
    """Fly one scenario with ``policy`` and return its :class:`~uav_harvest.report.trajectory_plot.MissionTrace`."""

    initial = world.reset([scenario])
    results = []
    while not world.state.done[0]:
        results.append(world.step(policy.act(world.state)))
    return trace_from_steps(initial, results)


def section(report: ReportInputs) -> list[str]:
    contexts, figures, bar = report.contexts, report.figures, report.bar
    lines = [
        "## Example trajectories (paper Fig. 5)",
        "",
        f"The paper's scenario: K = {FIG5_DEVICES} devices with D = {FIG5_DATA:g} data units each, "
        f"b0 = {FIG5_FLIGHT_TIME} steps of flight time, I = 1, 2, 3 UAVs. Device cells and start cells come "
        f"from the scenario of seed {FIG5_SEED} with 3 UAVs; I UAVs start from its first I start cells, so only "
        "the number of UAVs changes (the paper's scenario itself is not published).",
        "",
    ]
    for context in contexts:
        name = context.grid_map.name
        flown = {label: policy for label, policy in context.policies.items() if label != "random"}
        lines += [f"### {name}", ""]
        try:
            scenarios = fig5_scenarios(context.grid_map)
        except UserInputError as error:
            lines += [f"Not drawn: {error}.", ""]
            continue
        paper = PAPER_FIG5_COLLECTION.get(name, {})
        rows, images = [], []
        for uavs, scenario in scenarios.items():
            row = [str(uavs)]
            for label, policy in flown.items():
                trace = fly_trace(context.world_for(label), policy, scenario)
                path = figures.path(f"{safe_name(name)}_fig5_I{uavs}_{label}.png")
                plot_mission(
                    context.grid_map,
                    trace,
                    path,
                    title=f"{name}, {policy_label(label)}: I = {uavs}, K = {FIG5_DEVICES}, D = {FIG5_DATA:g}, "
                    f"b0 = {FIG5_FLIGHT_TIME}",
                )
                images.append(figures.link(path, f"{name} {label} I={uavs}"))
                row += [pct(trace.collection_ratio), "yes" if trace.all_landed else "no", str(trace.steps)]
            row.append(pct(paper[uavs]) if uavs in paper else "—")
            rows.append(row)
            bar.update(1)
        header = ["I"]
        for label in flown:
            header += [f"{policy_label(label)} collection ratio", "all landed", "steps"]
        lines += table([*header, "paper collection ratio (Fig. 5)"], rows)
        lines += [*images, ""]
    return lines
