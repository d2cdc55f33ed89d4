"""`ros2 run uav_harvest learner`: Pools the transitions of all UAVs and simulators and trains the one shared Q-network.

The learning itself is the core's :class:`~uav_harvest.training.trainer.Trainer` (its replay memory,
DDQN agent, pre-fill and checkpoints) and the bookkeeping around it is the ROS-free
:class:`~uav_harvest.training.pool.TransitionPool` (duplicates, backlogs, versions, journal, stats); this
node only feeds them from DDS and publishes what they produce:

* it subscribes to ``<sim>/transition`` of every simulator graph in ``sims`` (and, with
  ``sim_pattern``, of every namespace matching it that shows up while it runs), drops duplicates
  (key: mission id, step: a late reader gets the writer's history), rebuilds the states with
  :func:`uav_harvest.ros.convert.world_state_from_msg` and stores one replay transition per UAV that
  was flying at the start of the step, with the action its policy *requested* (as the Trainer does:
  the safety penalty belongs to the action that caused it; a step the low-battery return flew keeps
  the move it made), its reward and terminal flag;
* a worker thread owns the Trainer: it pre-fills the replay with random actions in-process
  (``prefill``, as the paper), then runs ``updates_per_transition`` gradient updates per received
  mission step, so subscriptions are served while it learns (the executor thread only converts
  messages and queues them);
* it publishes the online network on the root-level, latched ``/learner/policy_weights`` at start
  (version 0 = the initial or resumed network) and every ``publish_every`` updates (version + 1);
* it checkpoints (``checkpoint_last.pt``, atomic, exact resume with ``resume``), exports
  ``policy_last.safetensors`` and writes ``learner.json`` (counts and rates) every
  ``checkpoint_every`` updates, after ``max_updates`` and on shutdown (SIGTERM / Ctrl-C).

Updates are counted by the agent (``DDQNAgent.updates``, continued on resume); the checkpoint's step
is the number of mission steps pooled.

Faults: the checkpoint holds the replay memory, and ``learner_journal.tsv`` beside it lists every
transition stored after it (:class:`ReplayJournal`), so a learner killed with ``kill -9`` and started
again with ``resume`` continues from the checkpoint and logs how many transitions it lost (those a
simulator still holds in its transient-local history are pooled again; the ones the checkpoint has are
dropped as duplicates). A simulator whose world_sim disappears is logged once
(:class:`~uav_harvest.ros.watch.PublisherWatch`), a checkpoint is written at once, and the learner keeps
pooling the others and waits for it.
"""
from __future__ import annotations

import re
import threading
import traceback
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from rclpy.node import Node

from uav_harvest.errors import UserInputError
from uav_harvest.nodes.runtime import run_node
from uav_harvest.ros import convert, topics
from uav_harvest.ros.clock import steady_timer
from uav_harvest.ros.diagnostics import Diagnostics
from uav_harvest.ros.params import declare_node_parameters
from uav_harvest.ros.watch import PublisherWatch
from uav_harvest.ros.weights import onnx_weights_to_msg, weights_to_msg
from uav_harvest.sim.maps import load_map
from uav_harvest.training.pool import (
    JOURNAL_FILE,
    STATS_FILE,
    JournalRecord,
    ReplayJournal,
    ReplayRows,
    TransitionPool,
    open_trainer,
    sim_label,
)

# The journal and the stats file live in the ROS-free core (training.pool); named here too for the tests.
__all__ = ["DESCRIPTION", "JOURNAL_FILE", "STATS_FILE", "JournalRecord", "Learner", "ReplayJournal", "main",
           "parse_sims", "replay_rows"]

DESCRIPTION = "Pools the transitions of all UAVs and simulators and trains the one shared Q-network."

#: Reader depth of the transition topics: a learner busy with an update loses nothing.
READER_DEPTH = 1000
#: Seconds the shutdown waits for the worker (a pre-fill in progress cannot be interrupted).
WORKER_JOIN_S = 5.0
_NAMESPACE = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*)*")


def replay_rows(message) -> ReplayRows:
    """The replay rows of a Transition message; ValueError if its arrays do not fit its UAVs."""
    state = convert.world_state_from_msg(message.state)
    next_state = convert.world_state_from_msg(message.next_state)
    num_uavs = state.uav_mask.shape[1]
    lengths = {name: len(getattr(message, name)) for name in ("requested_actions", "rewards", "terminal")}
    if set(lengths.values()) != {num_uavs} or next_state.uav_mask.shape[1] != num_uavs:
        raise ValueError(f"transition {message.mission_id} step {message.step}: {num_uavs} UAVs in the state, "
                         f"{next_state.uav_mask.shape[1]} in the next state, array lengths {lengths}")
    uavs = np.flatnonzero(state.uav_active[0])
    return ReplayRows(
        mission_id=message.mission_id, step=int(message.step), state=state,
        agents=np.stack([np.zeros_like(uavs), uavs], axis=1).astype(np.int64),
        actions=convert.transition_actions(message, uavs),
        rewards=np.asarray(message.rewards, dtype=np.float64)[uavs],
        next_state=next_state,
        terminal=np.asarray(message.terminal, dtype=bool)[uavs],
    )


def parse_sims(text: str, pattern: str) -> list[str]:
    """``sims`` as namespaces (``''`` = root); UserInputError naming a malformed one."""

    names = [part.strip() for part in re.split(r"[,\s]+", text) if part.strip()]
    if not names:
        return [] if pattern else [""]
    sims = []
    for name in names:
        namespace = "" if name == "/" else name.rstrip("/")
        if not _NAMESPACE.fullmatch(namespace):
            raise UserInputError(f"learner: parameter 'sims': {name!r} is not a namespace like /sim0")
        if namespace not in sims:
            sims.append(namespace)
    return sims


def torch_device(requested: str, threads: int) -> str:
    """Parameters ``device`` and ``threads`` applied to torch; UserInputError for a device that is not there."""
    import torch  # deferred: torch

    if threads > 0:
        torch.set_num_threads(int(threads))
    try:
        device = torch.device(str(requested))
    except RuntimeError as error:
        raise UserInputError(f"learner: parameter 'device' {requested!r}: {error}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise UserInputError(f"learner: device {requested}: CUDA is not available on this machine")
    return str(device)


class Learner(Node):
    """The DDS side of a :class:`~uav_harvest.training.pool.TransitionPool`: subscriptions per simulator
    (listed and discovered), the weights and backlog publishers, the worker thread and the timers."""

    def __init__(self) -> None:
        super().__init__("learner")
        self.params = p = declare_node_parameters(self, "learner", on_change=self._on_parameters)
        device = torch_device(str(p["device"]), int(p["threads"]))
        pattern = str(p["sim_pattern"])
        try:
            self.sim_regex = re.compile(pattern) if pattern else None
        except re.error as error:
            raise UserInputError(f"learner: parameter 'sim_pattern' {pattern!r} is not a regex: {error}") from None
        sims = parse_sims(str(p["sims"]), pattern)
        self.grid_map = load_map(str(p["map"]))
        self.out = Path(str(p["out"])) if p["out"] else None
        run = open_trainer(self.grid_map, self.out, config=str(p["config"]), resume=bool(p["resume"]),
                           seed=int(p["seed"]), prefill=int(p["prefill"]), device=device)
        self.trainer = run.trainer
        self.pool = TransitionPool(
            run, self.grid_map, self.out, sims=sims, resumed=bool(p["resume"]), wait_for_sims=bool(p["wait_for_sims"]),
            checkpoint_every=int(p["checkpoint_every"]), publish_every=int(p["publish_every"]),
            max_updates=int(p["max_updates"]), updates_per_transition=int(p["updates_per_transition"]),
            send_weights=self._send_weights, send_backlog=self._send_backlog, log=self.get_logger())
        self.worker_error: str | None = None
        self.weights_pub = self.create_publisher(topics.POLICY_WEIGHTS.msg_type, topics.POLICY_WEIGHTS.topic(),
                                                 topics.POLICY_WEIGHTS.qos())
        # The same versions as ONNX policy files: what the (torch-free) policy nodes fly.
        onnx_spec = topics.POLICY_WEIGHTS_ONNX
        self.onnx_weights_pub = self.create_publisher(onnx_spec.msg_type, onnx_spec.topic(), onnx_spec.qos())
        self.backlog_pubs: dict[str, object] = {}
        self.subscriptions_by_sim: dict[str, object] = {}
        self.world_watches: dict[str, PublisherWatch] = {}
        for sim in sims:
            self._subscribe(sim)
        if self.sim_regex is not None:
            steady_timer(self, 1.0, self._discover)
            self._discover()
        self.log_timer = steady_timer(self, float(p["log_every_s"]), self._log_status)  # wall clock, as every timer
        steady_timer(self, 0.5, self._check_worker)
        self.pool.publish_weights()  # version 0 (or the resumed network): policies can start at once
        self.worker = threading.Thread(target=self._work, name="learner-worker", daemon=True)
        self.worker.start()
        self.diagnostics = Diagnostics(self)  # /diagnostics: the backlog
        self.diagnostics.add(self.pool.backlog_status)
        self._log_up(sims, pattern)

    def _on_parameters(self, changed: dict) -> None:
        """``ros2 param set`` of log_every_s: the next status line comes that much later."""
        if "log_every_s" in changed:
            self.log_timer.timer_period_ns = int(float(changed["log_every_s"]) * 1e9)
            self.log_timer.reset()

    def _log_up(self, sims: list[str], pattern: str) -> None:
        p, pool = self.params, self.pool
        where = ", ".join(sim_label(sim) for sim in sims) or "(none yet)"
        self.get_logger().info(
            f"learner is up: map {self.grid_map.name}, pooling {where}"
            + (f" and namespaces matching /{pattern}/" if pattern else "")
            + f", {'resumed at' if p['resume'] else 'starting at'} {self.trainer.agent.updates} updates, "
            f"{pool.updates_per_transition} update(s) per transition, batch {self.trainer.config.batch_size}, "
            f"weights every {pool.publish_every} updates on {topics.POLICY_WEIGHTS.topic()} (and as ONNX on "
            f"{topics.POLICY_WEIGHTS_ONNX.topic()})"
            + (f", out {self.out}" if self.out else ""))

    # --- inputs (executor thread) ----------------------------------------------------------------
    def _subscribe(self, sim: str) -> None:
        if sim in self.subscriptions_by_sim:
            return
        # The backlog publisher first: the worker may send the new simulator's backlog at once.
        self.backlog_pubs[sim] = self.create_publisher(
            topics.LEARNER_BACKLOG.msg_type, topics.LEARNER_BACKLOG.topic(sim_namespace=sim),
            topics.LEARNER_BACKLOG.qos())
        self.pool.add_sim(sim)
        self.world_watches[sim] = PublisherWatch(
            self, topics.TRANSITION.topic(sim_namespace=sim), f"world_sim of {sim_label(sim)}",
            while_lost="checkpointing, pooling the others and waiting for it", on_lost=self.pool.request_checkpoint)
        self.subscriptions_by_sim[sim] = self.create_subscription(
            topics.TRANSITION.msg_type, topics.TRANSITION.topic(sim_namespace=sim),
            lambda message, sim=sim: self._on_transition(sim, message), topics.TRANSITION.qos(depth=READER_DEPTH))

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if not name.endswith(topics.TRANSITION.name) or topics.TRANSITION.type_name not in types:
                continue
            sim = name[: -len(topics.TRANSITION.name)]
            if sim not in self.subscriptions_by_sim and self.sim_regex.fullmatch(sim):
                self._subscribe(sim)
                self.get_logger().info(f"pooling {sim_label(sim)} (discovered)")

    def _on_transition(self, sim: str, message) -> None:
        self.world_watches[sim].heard()
        if not self.pool.admit(sim, (message.mission_id, int(message.step))):
            return
        try:
            rows = replay_rows(message)
        except ValueError as error:
            self.get_logger().error(f"{sim_label(sim)}: malformed transition ignored: {error}")
            return
        self.pool.receive(sim, rows)

    # --- outputs (called by the pool) ------------------------------------------------------------
    def _send_weights(self, version: int, updates: int) -> None:
        trainer = self.trainer
        message = weights_to_msg(trainer.agent.online, self.grid_map, trainer.config.observation,
                                 version=version, updates=updates, stamp=self.get_clock().now().to_msg(),
                                 return_reserve=trainer.config.return_reserve)
        self.weights_pub.publish(message)
        self.onnx_weights_pub.publish(onnx_weights_to_msg(message))

    def _send_backlog(self, sim: str, backlog: int) -> None:
        self.backlog_pubs[sim].publish(topics.LEARNER_BACKLOG.msg_type(data=backlog))

    # --- the worker and the timers ---------------------------------------------------------------
    def _work(self) -> None:
        try:
            self.pool.run()
        except Exception:
            # A SIGTERM shuts the context down under the worker (its next publish raises): that is a
            # clean stop, and destroy_node still writes the checkpoint. Anything else is a failure.
            if self.context.ok():
                self.worker_error = traceback.format_exc()

    def _log_status(self) -> None:
        self.pool.write_stats()  # learner.json: the structured progress train --ros follows
        self.get_logger().info(self.pool.status_text())

    def _check_worker(self) -> None:
        if self.worker_error is not None:
            raise RuntimeError(f"learner worker failed:\n{self.worker_error}")

    def destroy_node(self) -> None:
        self.pool.stop()
        self.worker.join(timeout=WORKER_JOIN_S)
        if self.worker.is_alive():
            self.get_logger().warning("shutdown while the worker is busy (pre-fill): no checkpoint written")
        elif self.worker_error is None:
            self.pool.shutdown()
        self.pool.close()
        super().destroy_node()


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("learner", DESCRIPTION, Learner, argv)


if __name__ == "__main__":
    raise SystemExit(main())
