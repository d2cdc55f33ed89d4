"""``uav-harvest bench train --ros``: the in-process trainer's loop against ``train --ros``, from one run.

Three measurements on the same map, learning config, seed, pre-fill and torch thread count, one after the
other:

* ``in_process``: :meth:`~uav_harvest.training.trainer.Trainer.train_step` as ``uav-harvest train`` runs it
  (main thread), with ``parallel_missions`` = ``--sims``: S missions step together and each batched step
  gets S x ``updates_per_step`` updates, i.e. the config's updates per mission step (1: the paper's);
  its ``--transitions`` mission steps split into segments before, between and after the graph runs (one
  Trainer, continued), and each graph run is set against the segments just before and after it, so that
  a drift in the machine's load weighs on both sides of its ratio alike;
* ``processes``: ``uav-harvest train --ros --sims S`` (a subprocess: the real command, its learner node and
  S simulator graphs, one process per node, in a DDS domain of its own) with ``--updates-per-transition``
  = the config's ``updates_per_step``: each pooled mission step (one Transition message, every flying
  UAV's row) gets the same updates as one mission step of the in-process loop;
* ``composed``: the same with ``--composed`` (each simulator graph's nodes in one process).

So both sides are S concurrent missions, one replay row per flying UAV per mission step and the same
updates per mission step; what differs is where the simulation runs (in the trainer's loop, serially with
the updates, or in the simulator processes beside the learner) and what the graph adds (DDS, the
messages' conversions, weight publishing). The rates: mission steps per second of the in-process loop
(after ``--warmup`` untimed steps, total steps over total wall time) against the learner's pooled
transitions per second (``learner.json``: first to last transition received; node start-up and discovery
are outside it), updates per second of each, and ``update_ms``, the time of one update with its
minibatch (sample and observations + the DDQN update: the Trainer's ``timings``, the same count on both
sides). ``ratio`` = graph transitions/s / in-process mission steps/s (issue target >= 0.9 composed).
The learner's transitions/s includes the head start the simulators get before the learner's backlog
holds them (``--backlog-limit`` 8 updates per simulator), so ``updates_ratio`` is given too.
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

from uav_harvest.errors import UserInputError, restore_sigterm, sigterm_as_interrupt
from uav_harvest.learning.config import load_learning_config
from uav_harvest.progress import bars_shown
from uav_harvest.sim.maps import load_map
from uav_harvest.training.pool import STATS_FILE
from uav_harvest.training.trainer import Trainer

#: The issue's target: the composed graph's transitions/s over the in-process loop's mission steps/s.
TARGET_RATIO = 0.9
MODES = ("processes", "composed")
SIMS, TRANSITIONS = 2, 200
#: The options of --ros alone (argparse dest).
ROS_OPTIONS = ("sims", "transitions", "modes", "config")
#: Seconds a ``train --ros`` run may take beyond its updates at 0.5/s (start-up of every node, checkpoint).
RUN_TIMEOUT_S = 600.0
#: Seconds ``train --ros`` gets to stop its nodes and checkpoint after SIGTERM (its learner gets 60 s).
STOP_TIMEOUT_S = 100.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        "in-process loop vs train --ros (--ros)",
        "With --ros: the in-process trainer's loop (parallel missions = --sims) for --transitions mission steps, "
        "then `uav-harvest train --ros --sims S` for as many pooled transitions, with one process per node "
        "(processes) and composed (--modes), all on the same map, --config, --seed, --prefill and --threads, "
        "with the config's updates per mission step on both sides (--updates-per-transition = updates_per_step). "
        "Reports transitions (mission steps)/s, updates/s and ms per update of each, and the ratios graph / "
        f"in-process (target composed >= {TARGET_RATIO}). --iterations, --batch-size and --parallel-missions are "
        "not used with it (batch size and the rest come from --config). --threads is 1 by default here: the learner "
        "shares the cores with the simulator processes, and torch's threads in the in-process loop's main thread "
        "spin-wait on a loaded machine (see update_cpu_ms of the plain bench). A few minutes with the defaults.",
    )
    group.add_argument("--ros", action="store_true", help="compare the in-process loop with train --ros (see above)")
    group.add_argument("--sims", type=int, default=None,
                       help=f"with --ros: simulator graphs, and missions stepped together in-process (default: {SIMS})")
    group.add_argument("--transitions", type=int, default=None,
                       help="with --ros: timed mission steps in-process, and the learner's updates in each graph "
                       f"run (default: {TRANSITIONS})")
    group.add_argument("--modes", default=None,
                       help=f"with --ros: graph modes to run, of processes, composed (default: {','.join(MODES)})")
    group.add_argument("--config", type=Path,
                       help="with --ros: learning config YAML of both sides (default: the bundled "
                       "config/learning.yaml)")


def parse_modes(text: str) -> list[str]:
    modes = [part.strip() for part in text.split(",") if part.strip()]
    if not modes or len(set(modes)) != len(modes) or not set(modes) <= set(MODES):
        raise UserInputError(f"--modes: give each of {', '.join(MODES)} at most once, got {text!r}")
    return modes


def check_arguments(args: argparse.Namespace) -> list[str]:
    """The graph modes to run; UserInputError for an option that does not go with ``--ros``."""
    ignored = [option for option, name in (("--iterations", "iterations"), ("--batch-size", "batch_size"),
                                           ("--parallel-missions", "parallel_missions"))
               if getattr(args, name) is not None]
    if ignored:
        raise UserInputError(f"{', '.join(ignored)}: not used with --ros (--transitions sets the length, "
                             "--sims the missions stepped together, --config the batch size)")
    for name, default in (("sims", SIMS), ("transitions", TRANSITIONS), ("modes", ",".join(MODES))):
        if getattr(args, name) is None:
            setattr(args, name, default)
    for name in ("sims", "transitions", "prefill", "threads"):
        if getattr(args, name) < 1:
            raise UserInputError(f"--{name} must be at least 1, got {getattr(args, name)}")
    if args.warmup < 0:
        raise UserInputError(f"--warmup must be >= 0, got {args.warmup}")
    return parse_modes(args.modes)


def run(args: argparse.Namespace) -> int:
    modes = check_arguments(args)
    grid_map = load_map(args.map)
    config = load_learning_config(args.config)
    if config.balance_uav_counts:
        raise UserInputError(f"{args.config}: balance_uav_counts is true, which train --ros refuses; set it false")
    if config.updates_per_step < 1:
        raise UserInputError(f"{args.config}: updates_per_step is 0: neither side would learn, nothing to compare")
    report = {
        "map": grid_map.name, "sims": args.sims, "threads": args.threads, "seed": args.seed, "prefill": args.prefill,
        "batch_size": config.batch_size, "updates_per_mission_step": config.updates_per_step,
        "transitions": args.transitions, "config": str(args.config) if args.config else "bundled",
        "in_process": None,
    }
    # The in-process loop in len(modes) + 1 segments around the graph runs, one Trainer continued, and each
    # graph run against the segments just before and after it: a drift of the machine's load over the run
    # weighs on both sides of each ratio alike.
    loop = InProcessLoop(grid_map, config, args)
    count = len(modes) + 1
    steps = [args.transitions // count + (1 if k < args.transitions % count else 0) for k in range(count)]
    segments = [loop.measure(steps[0], f"in-process loop (1/{count})")]
    with tempfile.TemporaryDirectory(prefix="uav_harvest_bench_train_ros_") as folder:
        for index, mode in enumerate(modes, start=1):
            try:
                report[mode] = ros_run(args, config, mode, Path(folder) / mode)
            except (RuntimeError, subprocess.TimeoutExpired) as error:
                print(f"uav-harvest bench train --ros: {error}", file=sys.stderr)
                return 1
            segments.append(loop.measure(steps[index], f"in-process loop ({index + 1}/{count})"))
    report["in_process"] = in_process_numbers(segments)
    for index, mode in enumerate(modes):
        numbers, around = report[mode], in_process_numbers(segments[index:index + 2])
        numbers["in_process_mission_steps_per_s"] = around["mission_steps_per_s"]
        numbers["ratio"] = numbers["transitions_per_s"] / around["mission_steps_per_s"]
        numbers["updates_ratio"] = numbers["updates_per_s"] / around["updates_per_s"]
    report["target_ratio"] = TARGET_RATIO
    if "composed" in modes:
        report["target_met"] = report["composed"]["ratio"] >= TARGET_RATIO
    print(json.dumps(report) if args.json else format_report(report, modes))
    return 0


class InProcessLoop:
    """The Trainer's loop with ``--sims`` parallel missions, pre-filled and warmed up; :meth:`measure` times it."""

    def __init__(self, grid_map, config, args: argparse.Namespace) -> None:
        import torch  # deferred: torch

        torch.set_num_threads(args.threads)
        self.missions, self.quiet = args.sims, args.json
        self.trainer = Trainer(grid_map, config.replace(replay_prefill=args.prefill, parallel_missions=args.sims,
                                                        eval_every=0), seed=args.seed, progress=False)
        self.trainer.prefill()
        for _ in range(args.warmup):
            self.trainer.train_step()

    def measure(self, mission_steps: int, label: str) -> dict:
        """Mission steps/s, updates/s and ms per update over about ``mission_steps`` (whole batched steps)."""
        trainer, missions = self.trainer, self.missions
        for name in trainer.timings:
            trainer.timings[name] = 0.0
        steps = max(1, math.ceil(mission_steps / missions))
        updates_before = trainer.agent.updates
        started, cpu = time.perf_counter(), time.process_time()
        with tqdm(total=steps * missions, desc=label, unit="step", disable=not bars_shown(not self.quiet),
                  leave=False) as bar:
            for _ in range(steps):
                trainer.train_step()  # M mission steps, M x updates_per_step updates
                bar.update(missions)
        return {"mission_steps": steps * missions, "updates": trainer.agent.updates - updates_before,
                "wall_s": time.perf_counter() - started, "cpu_s": time.process_time() - cpu,
                "timings_s": dict(trainer.timings)}


def in_process_numbers(segments: list[dict]) -> dict:
    """The loop's rates over ``segments`` together (total over total), and each segment's mission steps/s."""
    steps, updates, wall, cpu = (sum(part[key] for part in segments)
                                 for key in ("mission_steps", "updates", "wall_s", "cpu_s"))
    timings = {name: sum(part["timings_s"][name] for part in segments) for name in segments[0]["timings_s"]}
    busy = timings["sample"] + timings["update"]
    return {
        "mission_steps": steps, "updates": updates, "wall_s": wall,
        "mission_steps_per_s": steps / wall, "updates_per_s": updates / wall,
        "update_ms": 1e3 * busy / updates if updates else None,
        "cpu_ms_per_mission_step": 1e3 * cpu / steps, "cpu_share": cpu / wall,
        "ms_per_mission_step": {name: 1e3 * value / steps for name, value in timings.items()},
        "segments_mission_steps_per_s": [part["mission_steps"] / part["wall_s"] for part in segments],
    }


def ros_command(args: argparse.Namespace, config, mode: str, out: Path) -> list[str]:
    """``uav-harvest train --ros`` as this comparison runs it."""
    command = [sys.executable, "-m", "uav_harvest.cli", "train", "--ros", "--map", str(args.map), "--sims",
               str(args.sims), "--steps", str(args.transitions * config.updates_per_step),
               "--updates-per-transition", str(config.updates_per_step), "--prefill", str(args.prefill),
               "--threads", str(args.threads), "--seed", str(args.seed), "--out", str(out)]
    if args.config is not None:
        command += ["--config", str(args.config)]
    if mode == "composed":
        command.append("--composed")
    if args.json:
        command.append("--quiet")
    return command


def ros_run(args: argparse.Namespace, config, mode: str, out: Path) -> dict:
    """One ``train --ros`` run (its own progress bar unless --json) and its learner's rates."""
    if not args.json:
        print(f"train --ros, {mode}: learner + {args.sims} simulator graph(s), {args.transitions} transitions",
              file=sys.stderr)
    started = time.perf_counter()
    # Its own process group (a Ctrl-C at the terminal reaches it once, from here, and it stops its nodes
    # itself), in this session: the kernel's per-session CPU share (autogroup) is the in-process loop's.
    child = subprocess.Popen(ros_command(args, config, mode, out), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE if args.json else None, text=True, process_group=0)
    previous = sigterm_as_interrupt()
    try:
        output, errors = child.communicate(timeout=RUN_TIMEOUT_S + 2.0 * args.transitions)
    finally:
        restore_sigterm(previous)
        _stop(child)
    if child.returncode != 0:
        tail = "\n".join((errors or "").strip().splitlines()[-5:])
        raise RuntimeError(f"train --ros ({mode}) exited with code {child.returncode}"
                           + (f":\n{tail}" if tail else "") + f"\n(command: {' '.join(child.args)})")
    stats = json.loads((out / STATS_FILE).read_text())
    if not stats.get("transitions_per_s") or not stats.get("updates_per_s"):
        raise RuntimeError(f"train --ros ({mode}): the learner measured no rate ({out / STATS_FILE}: {stats})")
    return {
        "transitions": stats["transitions"], "updates": stats["updates"],
        "per_sim": {sim: counts["transitions"] for sim, counts in stats["sims"].items()},
        "transitions_per_s": stats["transitions_per_s"], "updates_per_s": stats["updates_per_s"],
        "update_ms": stats["update_ms"], "learner_wall_s": stats["wall_s"],
        "run_wall_s": time.perf_counter() - started,
    }


def _stop(child: subprocess.Popen) -> None:
    """A ``train --ros`` still running (interrupted, timed out): SIGTERM once, its clean stop, then SIGKILL."""
    if child.poll() is not None:
        return
    child.send_signal(signal.SIGTERM)
    try:
        child.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        child.kill()
        child.wait()



def format_report(report: dict, modes: list[str]) -> str:
    own = report["in_process"]
    lines = [
        f"map {report['map']}: {report['sims']} missions / simulators, {report['threads']} torch thread(s), batch "
        f"{report['batch_size']}, {report['updates_per_mission_step']} update(s) per mission step on both sides, "
        f"{report['transitions']} mission steps each, pre-fill {report['prefill']}",
        f"  in-process loop:    {own['mission_steps_per_s']:6.2f} mission steps/s, {own['updates_per_s']:6.2f} "
        f"updates/s ({own['update_ms']:.1f} ms per update, CPU {own['cpu_ms_per_mission_step']:.1f} ms per mission "
        f"step: {own['cpu_share']:.2f} of a core); segments around the graph runs "
        + " / ".join(f"{rate:.2f}" for rate in own["segments_mission_steps_per_s"]),
    ]
    for mode in modes:
        numbers = report[mode]
        lines.append(
            f"  train --ros {mode + ':':10s} {numbers['transitions_per_s']:6.2f} transitions/s,   "
            f"{numbers['updates_per_s']:6.2f} updates/s ({numbers['update_ms']:.1f} ms per update); ratio "
            f"{numbers['ratio']:.3f} to the in-process {numbers['in_process_mission_steps_per_s']:.2f} around it "
            f"(updates {numbers['updates_ratio']:.3f}); run {numbers['run_wall_s']:.0f} s with start-up")
    if "target_met" in report:
        lines.append(f"  composed ratio {report['composed']['ratio']:.3f}: target >= {TARGET_RATIO} "
                     f"{'met' if report['target_met'] else 'not met'}")
    return "\n".join(lines)

