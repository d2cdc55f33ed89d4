"""``uav-harvest bench train``: the DDQN update rate and the full training loop's rate.

* pure update rate: ``DDQNAgent.update`` on minibatches already turned into network inputs
  (forward of online and target on o', forward and backward on o, Adam, soft target update);
* loop rate: :meth:`~uav_harvest.training.trainer.Trainer.train_step` as ``uav-harvest train`` runs
  it: observations and softmax actions of the flying UAVs, a simulator step, the replay insert, and
  per mission step one minibatch drawn from the replay memory, its observations rebuilt, and one
  update.

The loop is bounded by the update, so ``loop_ratio = loop_steps_per_s / updates_per_s`` says what
the rest costs (target >= 0.85). The two are timed alternately, one update then one loop step
(one batched step of M missions, i.e. M mission steps), and the rates come from the medians, so
that bursts of load from other processes on the machine hit both alike and do not skew the ratio
(the means are reported too). The replay memory is pre-filled with random actions first
(``--prefill``, not timed). ``loop_ms_per_step`` breaks the loop's mean time down. Last, the Adam step
alone, the fused implementation the agent uses against torch's per-tensor loop, alternately on the
same gradients (``adam_speedup``).

``update_cpu_ms`` is the process's CPU time (all threads) of one pure update. With as many of torch's
OpenMP threads as cores (libgomp spins in full while it manages no more threads than cores) and the
machine busy with other processes, the threads spin-wait at every parallel region, and an update in the
main thread takes several times its single-thread time, its CPU time alike (measured in
docs/benchmarks.md, "train --ros against the in-process trainer"). A learner node's update runs in a
worker thread, where libgomp manages more threads than cores and throttles the spinning, so it does not
show this: that was why the two were once measured 5-6x apart.

``--ros`` runs :mod:`uav_harvest.bench.train_ros` instead: the in-process loop against ``train --ros``.
"""
from __future__ import annotations

import argparse
import copy
import json
import time

import numpy as np
from tqdm import tqdm

from uav_harvest.bench import train_ros
from uav_harvest.errors import UserInputError
from uav_harvest.learning.config import LearningConfig
from uav_harvest.progress import bars_shown
from uav_harvest.sim.maps import load_map
from uav_harvest.training.trainer import Trainer

TARGET_LOOP_RATIO = 0.85
ITERATIONS, BATCH_SIZE, THREADS = 100, 128, 2
#: Torch threads of --ros (in-process loop and learner): 2 cores shared with the simulator processes.
ROS_THREADS = 1


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train",
        help="DDQN update rate vs. full training-loop rate (updates/s, mission steps/s, ratio)",
        description=(
            "Measure the pure DDQN update rate (one update of a batch on pre-built network inputs) and "
            "the full training loop's rate (mission steps/s with simulator, observations, replay and one "
            f"update per step) on the map's network, and their ratio (target >= {TARGET_LOOP_RATIO}). "
            "Both are timed alternately (medians); the replay memory is pre-filled with random actions first. "
            "With --ros instead: the in-process trainer's loop against `uav-harvest train --ros`, per-process and "
            "composed, from one run (see below). The CPU time per update (update_cpu_ms) shows torch's OpenMP "
            "threads spin-waiting: on a loaded machine, more threads than free cores in the main thread make "
            "an update several times slower, and its CPU time several times its single-thread CPU time."
        ),
    )
    parser.add_argument("--map", default="manhattan32", help="bundled map name or map file (default: %(default)s)")
    parser.add_argument("--iterations", type=int, default=None,
                        help=f"timed pure updates and timed loop steps, alternating (default: {ITERATIONS})")
    parser.add_argument(
        "--warmup", type=int, default=3, help="untimed updates and loop steps first (default: %(default)s)"
    )
    parser.add_argument(
        "--prefill",
        type=int,
        default=2000,
        help="replay transitions pre-filled with random actions (default: %(default)s)",
    )
    parser.add_argument("--batch-size", type=int, default=None, help=f"minibatch size (default: {BATCH_SIZE})")
    parser.add_argument(
        "--parallel-missions", type=int, default=None, help="missions stepped together in the loop (default: 1)"
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help=f"torch CPU threads (default: {THREADS}; {ROS_THREADS} with --ros, for the learner node too)",
    )
    parser.add_argument("--seed", type=int, default=0, help="run seed (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    train_ros.add_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.threads is None:
        args.threads = ROS_THREADS if args.ros else THREADS
    if args.ros:
        return train_ros.run(args)
    given = [f"--{name}" for name in train_ros.ROS_OPTIONS if getattr(args, name) is not None]
    if given:
        raise UserInputError(f"{', '.join(given)}: only with --ros")
    for name, default in (("iterations", ITERATIONS), ("batch_size", BATCH_SIZE), ("parallel_missions", 1)):
        if getattr(args, name) is None:
            setattr(args, name, default)
    for name in ("iterations", "prefill", "batch_size", "parallel_missions", "threads"):
        if getattr(args, name) < 1:
            raise UserInputError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    if args.warmup < 0:
        raise UserInputError(f"--warmup must be >= 0, got {args.warmup}")
    import torch  # deferred: torch

    from uav_harvest.learning.ddqn import TrainingBatch  # deferred: torch

    torch.set_num_threads(args.threads)
    grid_map = load_map(args.map)
    config = LearningConfig(
        batch_size=args.batch_size,
        replay_capacity=max(args.prefill, 50_000),
        replay_prefill=args.prefill,
        parallel_missions=args.parallel_missions,
        eval_every=0,
    )
    trainer = Trainer(grid_map, config, seed=args.seed, progress=False)
    prefill_started = time.perf_counter()
    trainer.prefill()
    prefill_seconds = time.perf_counter() - prefill_started
    prefilled = len(trainer.replay)
    rng = np.random.default_rng(args.seed + 1)
    batches = [
        TrainingBatch.from_sample(trainer.replay.sample(args.batch_size, rng), trainer.builder) for _ in range(4)
    ]

    clock = time.perf_counter
    missions = args.parallel_missions

    update_cpu_seconds: list[float] = []

    def pure_update(index: int) -> float:
        started, cpu = clock(), time.process_time()
        trainer.agent.update(batches[index % len(batches)])
        update_cpu_seconds.append(time.process_time() - cpu)  # every thread of the process
        return clock() - started

    def loop_step() -> float:
        started = clock()
        trainer.train_step()  # M mission steps, M updates
        return clock() - started

    for index in range(args.warmup):
        pure_update(index)
        loop_step()
    for name in trainer.timings:
        trainer.timings[name] = 0.0
    update_cpu_seconds.clear()
    update_seconds, loop_seconds = [], []
    for index in tqdm(range(args.iterations), desc="bench train", unit="pair", disable=not bars_shown(not args.json),
                      leave=False):
        update_seconds.append(pure_update(index))
        loop_seconds.append(loop_step())

    update_median, loop_median = float(np.median(update_seconds)), float(np.median(loop_seconds))
    updates_per_s = 1.0 / update_median
    loop_steps_per_s = missions / loop_median
    mission_steps = missions * len(loop_seconds)
    breakdown = {name: 1e3 * value / mission_steps for name, value in trainer.timings.items()}
    breakdown["other"] = 1e3 * sum(loop_seconds) / mission_steps - sum(breakdown.values())
    report = {
        "map": grid_map.name,
        "threads": args.threads,
        "batch_size": args.batch_size,
        "parallel_missions": missions,
        "iterations": args.iterations,
        "prefill_transitions": prefilled,
        "prefill_s": prefill_seconds,
        "updates_per_s": updates_per_s,
        "update_ms": 1e3 * update_median,
        "update_cpu_ms": 1e3 * float(np.median(update_cpu_seconds)),
        "loop_steps_per_s": loop_steps_per_s,
        "loop_ms_per_mission_step": 1e3 * loop_median / missions,
        "loop_ratio": loop_steps_per_s / updates_per_s,
        "updates_per_s_mean": len(update_seconds) / sum(update_seconds),
        "loop_steps_per_s_mean": mission_steps / sum(loop_seconds),
        "target_loop_ratio": TARGET_LOOP_RATIO,
        "loop_ms_per_step": breakdown,
    }
    report["loop_ratio_mean"] = report["loop_steps_per_s_mean"] / report["updates_per_s_mean"]
    report.update(_adam_step_times(trainer.agent.online, config, args.iterations))
    if args.json:
        print(json.dumps(report))
    else:
        print(
            f"map {report['map']}: batch {args.batch_size}, {args.threads} torch threads, "
            f"{missions} parallel mission(s), {args.iterations} alternating iterations (medians)"
        )
        print(f"  pure update:    {updates_per_s:8.1f} updates/s ({report['update_ms']:.1f} ms, "
              f"CPU {report['update_cpu_ms']:.1f} ms in all threads)")
        print(
            f"  training loop:  {loop_steps_per_s:8.1f} mission steps/s, 1 update each "
            f"({report['loop_ms_per_mission_step']:.1f} ms)"
        )
        print(
            f"  ratio:          {report['loop_ratio']:8.3f} (target >= {TARGET_LOOP_RATIO}; "
            f"{report['loop_ratio_mean']:.3f} from the means)"
        )
        print(
            "  loop time per mission step (means): "
            + ", ".join(f"{name} {value:.2f} ms" for name, value in breakdown.items())
        )
        print(
            f"  Adam step:      fused {report['adam_fused_ms']:.2f} ms, "
            f"per-tensor loop {report['adam_loop_ms']:.2f} ms "
            f"(speed-up {report['adam_speedup']:.2f}x; the agent uses fused)"
        )
    return 0


def _adam_step_times(network, config, iterations: int) -> dict:
    """Median ms of one Adam step, fused vs per-tensor loop, alternating on copies of ``network``."""

    import torch  # deferred: torch

    from uav_harvest.learning.ddqn import adam_optimizer  # deferred: torch

    optimizers = {}
    for fused in (True, False):
        model = copy.deepcopy(network)
        for parameter in model.parameters():
            parameter.grad = torch.randn_like(parameter)
        optimizers[fused] = adam_optimizer(model.parameters(), config, fused=fused)
    times: dict[bool, list[float]] = {True: [], False: []}
    for index in range(iterations + 3):
        for fused, optimizer in optimizers.items():
            started = time.perf_counter()
            optimizer.step()
            if index >= 3:  # the first steps allocate the moments
                times[fused].append(time.perf_counter() - started)
    fused_ms, loop_ms = (1e3 * float(np.median(times[fused])) for fused in (True, False))
    return {"adam_fused_ms": fused_ms, "adam_loop_ms": loop_ms, "adam_speedup": loop_ms / fused_ms}
