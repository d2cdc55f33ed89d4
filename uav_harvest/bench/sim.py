"""``uav-harvest bench sim``: throughput of the batched simulator (UAV-steps per second).

Random actions on a batch of missions (3 UAVs, 10 devices by default, the rest sampled from the
map's ranges); finished missions are restarted with fresh scenarios, as in training. A UAV-step is one
active UAV advancing one mission step (arbitration, motion, communication, rewards). When
``uav_harvest.learning.observation`` is available the run is repeated with the agents' observations built
every step (``uav_steps_per_s_with_obs``). Finally the learner's view: the cost of one step of a single
mission with its observations, beside one batch-128 gradient update of the map's Q-network measured
in the same run (``learner_step_ms``, ``update_ms``, ``learner_step_to_update``).
"""
from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np
from tqdm import tqdm

from uav_harvest.errors import UserInputError
from uav_harvest.learning.observation import ObservationBuilder
from uav_harvest.progress import bars_shown
from uav_harvest.sim.channel import ChannelConfig
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario, sample_scenarios
from uav_harvest.sim.shadowing import los_table
from uav_harvest.sim.world import World, WorldConfig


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
    rng = np.random.default_rng(args.seed)
    next_seed = args.seed * 1_000_003
    world.reset(sample_scenarios(grid_map, spec, range(next_seed, next_seed + args.missions)))
    next_seed += args.missions
    uav_steps = 0
    started = time.perf_counter()
    for _ in tqdm(range(args.steps), desc=label, disable=not bars_shown(not args.json), leave=False):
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


def _update_ms(grid_map: Any, builder: Any, repeats: int = 5) -> float:
    """Median wall time of one DDQN update (batch 128) of the map's network, on random inputs."""
    import torch  # deferred: torch

    from uav_harvest.learning.model import q_network_for_map  # deferred: torch

    network = q_network_for_map((grid_map.width, grid_map.height), builder.global_pool, builder.local_size)
    optimizer = torch.optim.Adam(network.parameters(), lr=3e-5, amsgrad=True)
    inputs = [torch.rand_like(tensor) for tensor in network.example_inputs(128)]
    times = []
    for _ in range(repeats + 1):
        started = time.perf_counter()
        q = network(*inputs)
        with torch.no_grad():
            target = network(*inputs).max(dim=1).values
        loss = torch.nn.functional.mse_loss(q[:, 0], target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        times.append(time.perf_counter() - started)
    return 1000.0 * float(np.median(times[1:]))


def run(args: argparse.Namespace) -> int:
    for name in ("missions", "steps", "uavs", "devices"):
        if getattr(args, name) < 1:
            raise UserInputError(f"--{name} must be at least 1, got {getattr(args, name)}")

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

    builder = ObservationBuilder(grid_map)
    with_obs = _measure(world, grid_map, spec, args, builder.build_active, "sim+obs")
    report["uav_steps_per_s_with_obs"] = with_obs["uav_steps_per_s"]
    report["seconds_with_obs"] = with_obs["seconds"]

    single_args = argparse.Namespace(**{**vars(args), "missions": 1})
    single_world = World(grid_map, world.config, los_table=table)
    single = _measure(single_world, grid_map, spec, single_args, builder.build_active, "1 mission+obs")
    report["learner_step_ms"] = 1000.0 * single["seconds"] / args.steps
    report["update_ms"] = _update_ms(grid_map, builder)
    report["learner_step_to_update"] = report["learner_step_ms"] / report["update_ms"]

    if args.json:
        print(json.dumps(report))
    else:
        print(f"map {report['map']}: {args.missions} missions x {args.steps} steps, {args.uavs} UAVs, "
              f"{args.devices} devices")
        print(
            f"  simulator:            {report['uav_steps_per_s']:>12,.0f} UAV-steps/s "
            f"({report['uav_steps']} in {report['seconds']:.2f} s)"
        )
        if "uav_steps_per_s_with_obs" in report:
            print(f"  with observations:    {report['uav_steps_per_s_with_obs']:>12,.0f} UAV-steps/s")
        print(f"  one mission step + observations (the learner's view): {report['learner_step_ms']:.3f} ms")
        print(f"  one batch-128 gradient update (same run):              {report['update_ms']:.1f} ms")
        print(f"  ratio step / update:                                   {report['learner_step_to_update']:.3f}")
    return 0
