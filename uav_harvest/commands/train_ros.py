"""``uav-harvest train --ros``: the same training through the ROS 2 node graph, as separate processes.

The learner node and ``--sims`` simulator graphs (world_sim repeating missions, safety_controller, one
dqn policy node per UAV flying the learner's weights) start in a DDS domain of their own; the learner
pools their transitions and trains. Its progress comes from the ``learner.json`` it rewrites atomically
(:func:`~uav_harvest.training.run_folder.learner_progress`: updates, ``finished``), never from its log
text. The options are declared with the others in :mod:`uav_harvest.commands.train`.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from tqdm import tqdm

from uav_harvest.commands.train_settings import CLI_WORDING, INTERRUPTED_EXIT_CODE
from uav_harvest.errors import UserInputError, restore_sigterm, sigterm_as_interrupt
from uav_harvest.learning.config import load_learning_config
from uav_harvest.network import dds_notice
from uav_harvest.policy import RETURN_OFF
from uav_harvest.progress import bars_shown
from uav_harvest.ros.composition import COMPOSED_EXECUTABLE, UP_PATTERN, GraphNode, graph_arguments
from uav_harvest.ros.graph import NODE_DIED_EXIT_CODE, NodeDied, exit_code_text, mission_domain
from uav_harvest.ros.params_file import bundled_config_path
from uav_harvest.ros.processes import ProcessGroup, start_node
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import derived_seed
from uav_harvest.training.run_folder import (
    BAGS_DIR,
    LEARNER_STATS,
    NODE_LOGS_DIR,
    check_run_folder,
    learner_progress,
    stored_return_reserve,
)

#: Seconds a node may take to come up (torch imports on a loaded machine).
NODE_START_TIMEOUT_S = 120.0
#: Seconds the learner gets to write its final checkpoint after SIGTERM.
LEARNER_STOP_TIMEOUT_S = 60.0


def sim_scenario_seed(run_seed: int, sim: int) -> int:
    """world_sim's seed of simulator ``sim`` (1..MAX_SEED; its repeats derive their seeds from it)."""

    return derived_seed(run_seed, sim, low=1)


def _wait_up(process, pattern: str, timeout: float) -> None:
    """Wait for a node's start-up line; a node that refused its input (exit 2) is a UserInputError."""
    try:
        process.wait_for(pattern, timeout)
    except RuntimeError:
        if process.returncode == UserInputError.exit_code:
            errors = [line for line in process.lines() if "error:" in line] or process.lines()[-1:]
            raise UserInputError(
                errors[-1].split("error: ", 1)[-1] if errors else f"{process.name} refused to start"
            ) from None
        raise NodeDied(process.name, process.wait(timeout=5.0), None, starting=True) from None


def _check_ros_options(args: argparse.Namespace):
    """(map, learning config, learner updates, low-battery return, most UAVs) of ``train --ros``, or the
    first option that does not go with it."""
    not_here = [
        option
        for option, value in (
            ("--parallel-missions", args.parallel_missions),
            ("--eval-every", args.eval_every),
            ("--eval-episodes", args.eval_episodes),
        )
        if value is not None
    ]
    for option, value, key in (
        ("--learning-rate", args.learning_rate, "learning_rate"),
        ("--keep-policies", args.keep_policies or None, "keep_policies"),
        ("--balance-uav-counts", args.balance_uav_counts or None, "balance_uav_counts"),
    ):
        if value is not None:
            raise UserInputError(f"{option}: not used with --ros (the learner node reads {key} from --config)")
    if not_here:
        raise UserInputError(
            f"{', '.join(not_here)}: not used with --ros (the learner does no held evaluations "
            "and each simulator flies one mission at a time)"
        )
    if not (args.sim_rate >= 0.0 and args.sim_rate < float("inf")):
        raise UserInputError(f"--sim-rate {args.sim_rate}: expected a number of steps per second >= 0")
    grid_map = load_map(args.map)
    config = load_learning_config(args.config)
    if config.balance_uav_counts:
        raise UserInputError(
            f"{args.config}: balance_uav_counts is true, but under --ros each world_sim draws its "
            "own missions (--uavs fixes their UAV count); set it false, or train without --ros"
        )
    if config.return_transitions != "executed":
        raise UserInputError(
            f"{args.config}: return_transitions is {config.return_transitions}, but under --ros world_sim's "
            "/transition stores the moves the low-battery return flew; set it to executed, or train without --ros"
        )
    out: Path = args.out
    check_run_folder(out, resume=args.resume, wording=CLI_WORDING)
    # The simulators fly with the low-battery return the learner trains with: on --resume the run's own.
    return_reserve = stored_return_reserve(out, grid_map) if args.resume else config.return_reserve
    total = args.steps if args.steps is not None else config.training_steps_for(grid_map.name)
    if total < 1:
        raise UserInputError("--steps must be at least 1 with --ros (the learner's updates)")
    if args.from_bags is not None:
        raise UserInputError(
            "--from-bags pools bags in the in-process trainer; with --ros, replay the bags to "
            "the learner instead (uav-harvest replay BAG --topics /transition)"
        )
    max_uavs = int(grid_map.scenario_ranges.uavs[1])
    if args.uavs > max_uavs:
        raise UserInputError(
            f"--uavs {args.uavs}: map '{grid_map.name}' missions have at most {max_uavs} UAVs "
            "(the replay memory holds that many)"
        )
    return grid_map, config, total, return_reserve, max_uavs


def _simulator_nodes(args: argparse.Namespace, sim: str, k: int, config, return_reserve: int | None,
                     uavs: int) -> list[GraphNode]:
    """Simulator ``sim``'s nodes: safety_controller, one policy per UAV (and recorder), world_sim last."""
    seed = args.seed or 0
    nodes = [GraphNode("safety_controller", sim,
                       {"return_reserve": RETURN_OFF if return_reserve is None else int(return_reserve)})]
    for uav in range(uavs):
        nodes.append(GraphNode("policy", f"{sim}/uav{uav}", {
            "kind": "dqn",
            "uav_id": uav,
            "map": str(args.map),
            "checkpoint": "",
            "wait_for_weights": True,
            "softmax_temperature": float(config.softmax_temperature),
            "seed": seed,
        }))
    if args.record:
        nodes.append(GraphNode("recorder", sim, {"path": str(Path(args.out) / BAGS_DIR / sim.strip("/"))}))
    nodes.append(GraphNode("world_sim", sim, {
        "map": str(args.map),
        "seed": sim_scenario_seed(seed, k),
        "uavs": args.uavs,
        "devices": 0,
        "data": 0.0,
        "flight_time": 0,
        "mode": "realtime" if args.sim_rate > 0 else "lockstep",
        "rate_hz": float(args.sim_rate) if args.sim_rate > 0 else 2.0,
        "autostart": True,
        "repeat": True,
        "learner_backlog_limit": int(args.backlog_limit),
        "publish_viewer": False,
        "policy": f"dqn (learner, softmax {config.softmax_temperature:g})",
    }))
    return nodes


def _start_simulators(sim_group, args: argparse.Namespace, sims: list[str], config, return_reserve: int | None,
                      uavs: int, params_file) -> None:
    """Every simulator graph's safety_controller, policy nodes (and recorder), then its world_sim; with
    ``--composed`` each simulator's nodes in one composed_mission process (world_sim built last)."""
    graphs = [_simulator_nodes(args, sim, k, config, return_reserve, uavs) for k, sim in enumerate(sims)]
    if getattr(args, "composed", False):
        started = [sim_group.start(COMPOSED_EXECUTABLE, params_file=params_file, extra_args=graph_arguments(nodes),
                                   name=f"{sim.strip('/')}/{COMPOSED_EXECUTABLE}")
                   for sim, nodes in zip(sims, graphs)]
        for process in started:
            _wait_up(process, UP_PATTERN, NODE_START_TIMEOUT_S)
        return
    started = [sim_group.start(node.executable, params_file=params_file, namespace=node.namespace,
                               parameters=node.parameters) for nodes in graphs for node in nodes[:-1]]
    for process in started:
        _wait_up(process, r"is up", NODE_START_TIMEOUT_S)
    for nodes in graphs:
        world = nodes[-1]
        sim_group.start(world.executable, params_file=params_file, namespace=world.namespace,
                        parameters=world.parameters)


def _follow_learner(learner, sim_group, total: int, out: Path, logs: Path, quiet: bool) -> str | None:
    """Show the learner's progress, read from its ``learner.json`` (a record of this learner process:
    a resumed run's file of an earlier session has another pid), until it says ``finished``; the
    failure, if a process stopped first."""
    failure = None
    bar = tqdm(
        total=total,
        desc="train --ros",
        unit="update",
        disable=not bars_shown(not quiet),
        dynamic_ncols=True,
        leave=False,
    )
    updates = 0
    while True:
        progress = learner_progress(out)
        if progress is not None and progress.pid == learner.pid:
            updates = progress.updates
            bar.update(max(0, min(updates, total) - bar.n))
            if progress.finished:
                bar.update(total - bar.n)
                break
        stopped = [p for p in [learner, *sim_group.processes] if not p.running()]
        if stopped:
            failure = (
                f"node {stopped[0].name} exited ({exit_code_text(stopped[0].returncode)}) at {updates:,} updates; "
                f"its log: {logs / (stopped[0].name.replace('/', '_') + '.log')}"
            )
            break
        time.sleep(0.25)
    bar.close()
    return failure


def _ros_report(grid_map, sims: list[str], out: Path, interrupted: bool, failure: str | None, codes: dict) -> dict:
    """What ``train --ros`` reached, from the learner's stats file."""
    stats_path = out / LEARNER_STATS
    stats = json.loads(stats_path.read_text()) if stats_path.is_file() else {}
    report = {
        "map": grid_map.name,
        "sims": {sim: stats.get("sims", {}).get(sim, {}).get("transitions", 0) for sim in sims},
        "transitions": stats.get("transitions", 0),
        "updates": stats.get("updates", 0),
        "versions": stats.get("version", -1) + 1,
        "transitions_per_s": stats.get("transitions_per_s"),
        "updates_per_s": stats.get("updates_per_s"),
        "update_ms": stats.get("update_ms"),
        "backlog_updates": stats.get("backlog_updates", 0),
        "interrupted": interrupted,
        "failure": failure,
        "exit_codes": codes,
        "out": str(out),
    }
    return report


def run_ros(args: argparse.Namespace) -> int:
    """``train --ros`` in a DDS domain of its own (or ``--domain-id``): two runs on one machine never meet."""
    if args.return_reserve is not None:
        raise UserInputError(
            "--return-reserve: with --ros set return_reserve in --config (the learner node "
            "reads it, and train gives it to every simulator's safety_controller)"
        )
    grid_map, config, total, return_reserve, max_uavs = _check_ros_options(args)
    with mission_domain(getattr(args, "domain_id", None)) as domain:
        return _run_ros(args, domain, grid_map, config, total, return_reserve, max_uavs)


def _run_ros(args: argparse.Namespace, domain: int, grid_map, config, total: int, return_reserve: int | None,
             max_uavs: int) -> int:
    out: Path = args.out
    params_file = bundled_config_path(args.map)  # None for a map file of the user's: node defaults
    seed = args.seed or 0
    sims = [f"/sim{k}" for k in range(args.sims)]
    out.mkdir(parents=True, exist_ok=True)
    logs = out / NODE_LOGS_DIR
    logs.mkdir(exist_ok=True)
    learner_parameters = {
        "map": str(args.map),
        "sims": ",".join(sims),
        "config": str(args.config or ""),
        "out": str(out),
        "resume": bool(args.resume),
        "seed": seed,
        "prefill": -1 if args.prefill is None else args.prefill,
        "updates_per_transition": args.updates_per_transition,
        "publish_every": args.publish_every,
        "checkpoint_every": args.checkpoint_every or 0,
        "max_updates": total,
        "device": args.device,
        "threads": args.threads or 0,
        "log_every_s": 1.0,
    }
    if not args.json:
        print(
            f"train --ros {grid_map.name}: learner + {args.sims} simulator graph(s), until {total:,} updates; "
            f"output in {out}; ROS domain {domain}",
            file=sys.stderr,
        )
    notice = dds_notice()  # with UAV_HARVEST_NETWORK=1: the learner and the simulators reach the network
    if notice is not None:
        print(notice, file=sys.stderr)
    environment = {"ROS_DOMAIN_ID": str(domain)}
    sim_group = ProcessGroup(env=environment)
    learner = None
    interrupted = False
    failure: str | None = None
    failure_code = 1  # a node that never came up in time; one that died: NODE_DIED_EXIT_CODE
    # SIGTERM (a supervisor, `kill`) takes the same clean path as Ctrl-C: every node stops, the learner
    # checkpoints. Only the main thread may install it (the CLI runs there).
    previous_sigterm = sigterm_as_interrupt()
    try:
        learner = start_node("learner", parameters=learner_parameters, env={**os.environ, **environment})
        _wait_up(learner, r"learner is up", NODE_START_TIMEOUT_S)
        _start_simulators(sim_group, args, sims, config, return_reserve, args.uavs or max_uavs, params_file)
        failure = _follow_learner(learner, sim_group, total, out, logs, args.quiet or args.json)
        failure_code = NODE_DIED_EXIT_CODE
    except KeyboardInterrupt:
        interrupted = True
    except NodeDied as error:  # a node that died while the graph started
        failure, failure_code = f"{error}; its log: {logs / (error.name.replace('/', '_') + '.log')}", \
            NODE_DIED_EXIT_CODE
    except (TimeoutError, RuntimeError) as error:  # a node that never came up (its output is in the logs)
        failure = str(error).splitlines()[0]
    finally:
        restore_sigterm(previous_sigterm)
        codes = sim_group.terminate_all()
        if learner is not None:
            codes["learner"] = learner.terminate(timeout=LEARNER_STOP_TIMEOUT_S)
        for process in [*sim_group.processes, *([learner] if learner is not None else [])]:
            (logs / f"{process.name.replace('/', '_')}.log").write_text(process.output() + "\n")
    report = _ros_report(grid_map, sims, out, interrupted, failure, codes)
    report["domain_id"] = domain
    if args.json:
        print(json.dumps(report))
    else:
        print(format_ros_outcome(report))
    if failure is not None:
        print(f"uav-harvest train --ros: {failure}; every other node was stopped", file=sys.stderr)
        return failure_code
    if interrupted:
        print(
            f"uav-harvest train --ros: interrupted at {report['updates']:,} updates; checkpoint written, continue "
            "with --resume",
            file=sys.stderr,
        )
        return INTERRUPTED_EXIT_CODE
    return 0


def format_ros_outcome(report: dict) -> str:
    rate = lambda value, unit: f"{value:.1f} {unit}/s" if value is not None else f"- {unit}/s"  # noqa: E731
    per_sim = ", ".join(f"{sim} {count:,}" for sim, count in report["sims"].items())
    return (
        f"{report['map']}: {report['updates']:,} updates, {report['versions']:,} weight versions published; "
        f"transitions pooled: {per_sim} ({report['transitions']:,} in all, "
        f"{rate(report['transitions_per_s'], 'transitions')}); learner {rate(report['updates_per_s'], 'updates')}"
        + (f" ({report['update_ms']:.1f} ms per update)" if report["update_ms"] is not None else "")
        + (
            f"; {report['backlog_updates']:,} updates owed to the last pooled steps were left when the run "
            "stopped (at most about --backlog-limit per simulator)"
            if report["backlog_updates"] > 0
            else ""
        )
        + f"; output in {report['out']}"
    )
