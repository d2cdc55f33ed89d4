"""``uav-harvest bench sim``: throughput of the batched simulator (UAV-steps per second).

Random actions on a batch of missions (3 UAVs, 10 devices by default, the rest sampled from the
map's ranges); finished missions are restarted with fresh scenarios, as in training. A UAV-step is one
active UAV advancing one mission step (arbitration, motion, communication, rewards). When
``uav_harvest.core.observation`` is available the run is repeated with the agents' observations built
every step (``uav_steps_per_s_with_obs``).
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import time
from typing import Any

from uav_harvest.errors import UserInputError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sim",
        help="batched simulator throughput (UAV-steps/s)",
        description=(
            "Step a batch of missions with random actions and report active UAV-steps per second, "
            "without and (if available) with observation building. Single process; numpy decides threads."
        ),
    )
    parser.add_argument("--map", default="manhattan32", help="bundled map name or map file (default: %(default)s)")
    parser.add_argument("--missions", type=int, default=256, help="missions stepped together (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=300, help="batched steps per measurement (default: %(default)s)")
    parser.add_argument("--uavs", type=int, default=3, help="UAVs per mission (default: %(default)s)")
    parser.add_argument("--devices", type=int, default=10, help="devices per mission (default: %(default)s)")
    parser.add_argument("--no-fading", action="store_true", help="turn shadow fading off")
    parser.add_argument("--seed", type=int, default=0, help="seed of scenarios and actions (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.set_defaults(func=run)


def _measure(world: Any, grid_map: Any, spec: Any, args: argparse.Namespace, observe: Any, label: str) -> dict:
    import numpy as np
    from tqdm import tqdm

    from uav_harvest.core.scenario import sample_scenario, sample_scenarios

    rng = np.random.default_rng(args.seed)
    next_seed = args.seed * 1_000_003
    world.reset(sample_scenarios(grid_map, spec, range(next_seed, next_seed + args.missions)))
    next_seed += args.missions
    uav_steps = 0
    started = time.perf_counter()
    for _ in tqdm(range(args.steps), desc=label, disable=args.json, leave=False):
        state = world.state
        if observe is not None:
            observe(state)
        result = world.step(rng.integers(0, 6, size=state.uav_mask.shape))
        uav_steps += int(result.acted.sum())
        finished = np.flatnonzero(result.done)
        if len(finished):
            fresh = [sample_scenario(grid_map, spec, next_seed + j) for j in range(len(finished))]
            next_seed += len(finished)
            world.reset_missions(finished, fresh)
    seconds = time.perf_counter() - started
    return {"uav_steps": uav_steps, "seconds": seconds, "uav_steps_per_s": uav_steps / seconds if seconds > 0 else 0.0}


def run(args: argparse.Namespace) -> int:
    for name in ("missions", "steps", "uavs", "devices"):
        if getattr(args, name) < 1:
            raise UserInputError(f"--{name} must be at least 1, got {getattr(args, name)}")
    from uav_harvest.core.channel import ChannelConfig
    from uav_harvest.core.maps import load_map
    from uav_harvest.core.scenario import ScenarioSpec
    from uav_harvest.core.shadowing import los_table
    from uav_harvest.core.world import World, WorldConfig

    grid_map = load_map(args.map)
    started = time.perf_counter()
    table = los_table(grid_map)
    setup_seconds = time.perf_counter() - started
    world = World(grid_map, WorldConfig(channel=ChannelConfig(fading=not args.no_fading)), los_table=table)
    spec = ScenarioSpec(num_uavs=args.uavs, num_devices=args.devices)

    report: dict[str, Any] = {
        "map": grid_map.name,
        "missions": args.missions,
        "steps": args.steps,
        "uavs": args.uavs,
        "devices": args.devices,
        "fading": not args.no_fading,
        "los_table_s": setup_seconds,
    }
    plain = _measure(world, grid_map, spec, args, None, "sim")
    report.update(plain)
    if importlib.util.find_spec("uav_harvest.core.observation") is not None:
        from uav_harvest.core.observation import ObservationBuilder

        builder = ObservationBuilder(grid_map)
        with_obs = _measure(world, grid_map, spec, args, builder.build_active, "sim+obs")
        report["uav_steps_per_s_with_obs"] = with_obs["uav_steps_per_s"]
        report["seconds_with_obs"] = with_obs["seconds"]

    if args.json:
        print(json.dumps(report))
    else:
        print(f"map {report['map']}: {args.missions} missions x {args.steps} steps, {args.uavs} UAVs, {args.devices} devices")
        print(f"  simulator:            {report['uav_steps_per_s']:>12,.0f} UAV-steps/s ({report['uav_steps']} in {report['seconds']:.2f} s)")
        if "uav_steps_per_s_with_obs" in report:
            print(f"  with observations:    {report['uav_steps_per_s_with_obs']:>12,.0f} UAV-steps/s")
    return 0
