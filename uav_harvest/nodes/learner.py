"""`ros2 run uav_harvest learner`: Pools the transitions of all UAVs and simulators and trains the one shared Q-network.

The learning itself is the core's :class:`~uav_harvest.training.trainer.Trainer` (its replay memory,
DDQN agent, pre-fill and checkpoints); this node only feeds it from DDS and publishes its network:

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

import json
import re
import threading
import time
import traceback
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rclpy.node import Node

from uav_harvest.errors import UserInputError
from uav_harvest.files import atomic_write
from uav_harvest.learning.config import load_learning_config
from uav_harvest.nodes.runtime import run_node
from uav_harvest.ros import topics
from uav_harvest.ros.params import declare_node_parameters
from uav_harvest.ros.watch import PublisherWatch
from uav_harvest.ros.weights import weights_to_msg
from uav_harvest.sim.maps import load_map
from uav_harvest.training.trainer import CHECKPOINT_LAST, POLICY_LAST, RUN_ONLY_KEYS, Trainer

DESCRIPTION = "Pools the transitions of all UAVs and simulators and trains the one shared Q-network."

#: The learner's own record in the run folder (counts per sim, versions, rates).
STATS_FILE = "learner.json"
#: (mission id, step) keys remembered to drop duplicates (a few missions of history per sim).
SEEN_KEYS = 100_000
#: Reader depth of the transition topics: a learner busy with an update loses nothing.
READER_DEPTH = 1000
#: Seconds the shutdown waits for the worker (a pre-fill in progress cannot be interrupted).
WORKER_JOIN_S = 5.0
_NAMESPACE = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*)*")
#: Transitions stored after the last checkpoint (and the newest keys the checkpoint holds), one per line.
JOURNAL_FILE = "learner_journal.tsv"
#: Keys of the newest stored transitions written with each checkpoint (more than the simulators'
#: transient-local history of 100 per writer), to drop the history they replay after a restart.
JOURNAL_KEYS = 2000


@dataclass
class JournalRecord:
    """A journal read back: the checkpoint it belongs to, what that checkpoint holds, what came after."""

    updates: int
    step: int
    checkpointed: list[tuple[str, int]]  # (mission id, step), the newest ones in the checkpoint's replay
    lost: list[tuple[str, str, int]]  # (sim, mission id, step) stored after the checkpoint
    last_version: int = -1  # the newest weights version published (also after the checkpoint)


class ReplayJournal:
    """``<out>/learner_journal.tsv``: rewritten (atomically) with every checkpoint, then one line appended per
    stored transition, so after a crash it says exactly what the replay held beyond the checkpoint. The
    lines reach the OS at once (line buffered): a killed process loses none of them."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.stream = None

    def start(self, updates: int, step: int, checkpointed: Sequence[tuple[str, int]], last_version: int) -> None:
        self.close()
        atomic_write(self.path, f"checkpoint\t{updates}\t{step}\npublished\t{last_version}\n" + "".join(
            f"in_checkpoint\t{mission}\t{mission_step}\n" for mission, mission_step in checkpointed))
        self.stream = open(self.path, "a", buffering=1)

    def stored(self, sim: str, mission_id: str, step: int) -> None:
        if self.stream is not None:
            self.stream.write(f"stored\t{sim or '/'}\t{mission_id}\t{step}\n")

    def published(self, version: int) -> None:
        """A weights version went out: a resumed learner must not publish that number again."""
        if self.stream is not None:
            self.stream.write(f"published\t{version}\n")

    def close(self) -> None:
        if self.stream is not None:
            self.stream.close()
            self.stream = None

    @staticmethod
    def read(path: Path) -> JournalRecord | None:
        """The journal at ``path``; None if there is none or it is unreadable (a cut last line is ignored)."""
        try:
            lines = path.read_text().splitlines()
        except (OSError, UnicodeDecodeError):
            return None
        try:
            kind, updates, step = lines[0].split("\t")
            if kind != "checkpoint":
                return None
            record = JournalRecord(int(updates), int(step), [], [])
        except (IndexError, ValueError):
            return None
        for line in lines[1:]:
            fields = line.split("\t")
            try:
                if fields[0] == "in_checkpoint" and len(fields) == 3:
                    record.checkpointed.append((fields[1], int(fields[2])))
                elif fields[0] == "stored" and len(fields) == 4:
                    record.lost.append((fields[1], fields[2], int(fields[3])))
                elif fields[0] == "published" and len(fields) == 2:
                    record.last_version = max(record.last_version, int(fields[1]))
            except ValueError:
                continue  # the last line, cut by the crash
        return record


@dataclass
class ReplayRows:
    """One mission step as replay rows: one per UAV flying at its start (the core's ReplayMemory.add)."""

    mission_id: str
    step: int
    state: object  # MissionBatch, N = 1
    agents: np.ndarray  # int64 [A, 2] of (0, uav)
    actions: np.ndarray  # int8 [A], requested (flown where the low-battery return flew the UAV)
    rewards: np.ndarray  # float64 [A]
    next_state: object  # MissionBatch, N = 1
    terminal: np.ndarray  # bool [A]


def replay_rows(message) -> ReplayRows:
    """The replay rows of a Transition message; ValueError if its arrays do not fit its UAVs."""
    from uav_harvest.ros import convert  # deferred: uav_harvest_msgs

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


class Learner(Node):
    def __init__(self) -> None:
        super().__init__("learner")
        self.params = p = declare_node_parameters(self, "learner")
        import torch  # deferred: torch

        if p["threads"] > 0:
            torch.set_num_threads(int(p["threads"]))
        try:
            device = torch.device(str(p["device"]))
        except RuntimeError as error:
            raise UserInputError(f"learner: parameter 'device' {p['device']!r}: {error}") from None
        if device.type == "cuda" and not torch.cuda.is_available():
            raise UserInputError(f"learner: device {p['device']}: CUDA is not available on this machine")
        pattern = str(p["sim_pattern"])
        try:
            self.sim_regex = re.compile(pattern) if pattern else None
        except re.error as error:
            raise UserInputError(f"learner: parameter 'sim_pattern' {pattern!r} is not a regex: {error}") from None
        sims = parse_sims(str(p["sims"]), pattern)
        self.grid_map = load_map(str(p["map"]))
        self.out = Path(str(p["out"])) if p["out"] else None
        options = dict(device=str(device), progress=False, tensorboard=False)
        config = load_learning_config(str(p["config"]) or None)
        self.previous_stats: dict = {}
        self.journal = ReplayJournal(self.out / JOURNAL_FILE) if self.out is not None else None
        resumed_journal: JournalRecord | None = None
        if p["resume"]:
            if self.out is None:
                raise UserInputError("learner: resume needs parameter 'out' (the run folder)")
            # A config given on resume sets the loop settings (keep_policies, ...); nothing else may differ.
            loop = {key: getattr(config, key) for key in RUN_ONLY_KEYS} if p["config"] else {}
            self.trainer = Trainer.resume(self.out, self.grid_map, run_overrides=loop, **options)
            if p["config"]:
                stored = self.trainer.config.to_dict()
                differing = [key for key, value in config.to_dict().items()
                             if key not in RUN_ONLY_KEYS and stored.get(key) != value]
                if differing:
                    raise UserInputError(f"learner: resume: {p['config']} differs from the run's stored config "
                                         f"in {', '.join(differing)}; a resumed run keeps its config")
            stats_path = self.out / STATS_FILE
            if stats_path.is_file():
                self.previous_stats = json.loads(stats_path.read_text())
            resumed_journal = ReplayJournal.read(self.out / JOURNAL_FILE)
        else:
            if self.out is not None and (self.out / CHECKPOINT_LAST).exists():
                raise UserInputError(f"learner: {self.out} already holds a run ({CHECKPOINT_LAST}); set "
                                     "resume:=true to continue it or choose another out")
            if p["prefill"] >= 0:
                config = config.replace(replay_prefill=int(p["prefill"]))
            self.trainer = Trainer(self.grid_map, config, seed=int(p["seed"]), out_dir=self.out, **options)
        self.checkpoint_every = int(p["checkpoint_every"]) or int(self.trainer.config.checkpoint_every)
        self.publish_every = int(p["publish_every"])
        self.max_updates = int(p["max_updates"])
        self.updates_per_transition = int(p["updates_per_transition"])

        # Shared between the executor thread (callbacks) and the worker: guarded by `lock`.
        self.lock = threading.Condition()
        self.inbox: deque[tuple[str, ReplayRows]] = deque()
        self.seen: set[tuple[str, int]] = set()
        self.seen_order: deque[tuple[str, int]] = deque()
        previous = self.previous_stats.get("sims", {})
        self.sim_counts = {sim: self._new_counts(previous.get(self._label(sim), {})) for sim in sims}
        self.version = int(self.previous_stats.get("version", -1)) + 1 if self.previous_stats else 0
        self.published_updates = -1
        # (updates, mission steps) of the last checkpoint: a new one only when either changed.
        self.checkpointed = (self.trainer.agent.updates, self.trainer.step) if p["resume"] else None
        self.checkpoint_requested = False
        self.stored_keys: deque[tuple[str, int]] = deque(maxlen=JOURNAL_KEYS)  # the oldest drop out
        self.lost_at_resume: set[tuple[str, int]] = set()
        self.recovered = 0
        self.debt = 0  # updates owed to the transitions received
        self.finished = False
        self.stopping = threading.Event()
        self.worker_error: str | None = None
        self.started = time.monotonic()
        self.first_transition = self.last_transition = None
        self.first_update = self.last_update = None
        self.session_updates = 0
        self.session_transitions = 0
        self.start_updates = self.trainer.agent.updates
        self.skipped_missions: set[str] = set()
        self.last_step: dict[tuple[str, str], int] = {}  # (sim, mission id) -> its last stored step
        if p["resume"]:
            self._resume_journal(resumed_journal)

        self.weights_pub = self.create_publisher(topics.POLICY_WEIGHTS.msg_type, topics.POLICY_WEIGHTS.topic(),
                                                 topics.POLICY_WEIGHTS.qos())
        # Per simulator: updates owed to its transitions, paid oldest first (fair backpressure).
        self.owed: deque[str] = deque()
        self.owed_by_sim: dict[str, int] = {}
        self.backlog_pubs: dict[str, object] = {}
        self.published_backlog: dict[str, int] = {}
        self.subscriptions_by_sim: dict[str, object] = {}
        self.listed_sims = list(sims)
        self.wait_for_sims = bool(p["wait_for_sims"]) and bool(sims) and not p["resume"]
        self.said_waiting = False
        self.world_watches: dict[str, PublisherWatch] = {}
        for sim in sims:
            self._subscribe(sim)
        if self.sim_regex is not None:
            self.create_timer(1.0, self._discover)
            self._discover()
        self.create_timer(float(p["log_every_s"]), self._log_status)
        self.create_timer(0.5, self._check_worker)
        self._publish_weights()  # version 0 (or the resumed network): policies can start at once
        self.worker = threading.Thread(target=self._work, name="learner-worker", daemon=True)
        self.worker.start()
        where = ", ".join(self._label(sim) for sim in sims) or "(none yet)"
        self.get_logger().info(
            f"learner is up: map {self.grid_map.name}, pooling {where}"
            + (f" and namespaces matching /{pattern}/" if pattern else "")
            + f", {'resumed at' if p['resume'] else 'starting at'} {self.trainer.agent.updates} updates, "
            f"{self.updates_per_transition} update(s) per transition, batch {self.trainer.config.batch_size}, "
            f"weights every {self.publish_every} updates on {topics.POLICY_WEIGHTS.topic()}"
            + (f", out {self.out}" if self.out else ""))

    @staticmethod
    def _label(sim: str) -> str:
        return sim or "/"

    def _resume_journal(self, record: JournalRecord | None) -> None:
        """Log what the resumed checkpoint lacks; drop what it holds if a simulator replays it."""
        trainer = self.trainer
        where = self.out / CHECKPOINT_LAST
        head = (f"resumed from {where}: {trainer.agent.updates} updates, {trainer.step} transitions pooled, "
                f"{len(trainer.replay)} replay rows")
        if record is None or (record.updates, record.step) != (trainer.agent.updates, trainer.step):
            self.get_logger().warning(f"{head}; no journal of this checkpoint ({JOURNAL_FILE}): how many "
                                      "transitions since the checkpoint were lost is unknown")
            checkpointed: list[tuple[str, int]] = []
        else:
            lost = {(mission, step) for _, mission, step in record.lost}
            self.lost_at_resume = lost
            per_sim = ", ".join(f"{sim} {sum(1 for s, _, _ in record.lost if s == sim)}"
                                for sim in sorted({s for s, _, _ in record.lost}))
            self.get_logger().info(f"{head}; {len(lost)} transitions since the checkpoint lost"
                                   + (f" ({per_sim}); those still in a simulator's history are pooled again"
                                      if lost else ""))
            checkpointed = record.checkpointed
            for key in checkpointed:  # history replayed by a simulator: already in the replay
                self.seen.add(key)
                self.seen_order.append(key)
        if record is not None:
            # Versions published after the checkpoint were other networks: never reuse their numbers.
            self.version = max(self.version, record.last_version + 1)
        self.stored_keys.extend(checkpointed)
        self.journal.start(trainer.agent.updates, trainer.step, list(self.stored_keys), self.version - 1)

    @staticmethod
    def _new_counts(previous: dict) -> dict:
        """Per sim: transitions stored in the replay (continued on resume), received, duplicates dropped."""
        return {"transitions": int(previous.get("transitions", 0)), "received": 0, "duplicates": 0}

    # --- inputs (executor thread) ----------------------------------------------------------
    def _subscribe(self, sim: str) -> None:
        if sim in self.subscriptions_by_sim:
            return
        with self.lock:
            self.sim_counts.setdefault(sim, self._new_counts({}))
        self.backlog_pubs[sim] = self.create_publisher(
            topics.LEARNER_BACKLOG.msg_type, topics.LEARNER_BACKLOG.topic(sim_namespace=sim),
            topics.LEARNER_BACKLOG.qos())
        self.owed_by_sim.setdefault(sim, 0)
        self.world_watches[sim] = PublisherWatch(
            self, topics.TRANSITION.topic(sim_namespace=sim), f"world_sim of {self._label(sim)}",
            while_lost="checkpointing, pooling the others and waiting for it", on_lost=self._request_checkpoint)
        self.subscriptions_by_sim[sim] = self.create_subscription(
            topics.TRANSITION.msg_type, topics.TRANSITION.topic(sim_namespace=sim),
            lambda message, sim=sim: self._on_transition(sim, message), topics.TRANSITION.qos(depth=READER_DEPTH))

    def _request_checkpoint(self) -> None:
        with self.lock:
            self.checkpoint_requested = True
            self.lock.notify_all()

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if not name.endswith(topics.TRANSITION.name) or topics.TRANSITION.type_name not in types:
                continue
            sim = name[: -len(topics.TRANSITION.name)]
            if sim not in self.subscriptions_by_sim and self.sim_regex.fullmatch(sim):
                self._subscribe(sim)
                self.get_logger().info(f"pooling {self._label(sim)} (discovered)")

    def _on_transition(self, sim: str, message) -> None:
        self.world_watches[sim].heard()
        key = (message.mission_id, int(message.step))
        with self.lock:
            if self.finished:
                return
            if key in self.seen:
                self.sim_counts[sim]["duplicates"] += 1
                return
            if key in self.lost_at_resume:
                self.lost_at_resume.discard(key)
                self.recovered += 1
        try:
            rows = replay_rows(message)
        except ValueError as error:
            self.get_logger().error(f"{self._label(sim)}: malformed transition ignored: {error}")
            return
        now = time.monotonic()
        with self.lock:
            self.seen.add(key)
            self.seen_order.append(key)
            if len(self.seen_order) > SEEN_KEYS:
                self.seen.discard(self.seen_order.popleft())
            counts = self.sim_counts[sim]
            if counts["received"] == 0:
                self.get_logger().info(f"{self._label(sim)}: first transition (mission {message.mission_id})")
            counts["received"] += 1
            self.session_transitions += 1
            self.first_transition = self.first_transition or now
            self.last_transition = now
            self.inbox.append((sim, rows))
            self.owed.extend([sim] * self.updates_per_transition)
            self.owed_by_sim[sim] = self.owed_by_sim.get(sim, 0) + self.updates_per_transition
            self.lock.notify_all()
        self._publish_backlog()  # at once: a simulator must not run ahead on a stale backlog

    # --- learning (worker thread: the only one touching the Trainer) ----------------------
    def _work(self) -> None:
        try:
            trainer = self.trainer
            if not trainer.prefilled:
                target = trainer.config.replay_prefill
                if target:
                    self.get_logger().info(f"pre-filling the replay memory with {target} random-action "
                                           "transitions (in-process)")
                started = time.monotonic()
                trainer.prefill()
                if target:
                    self.get_logger().info(f"pre-fill done in {time.monotonic() - started:.1f} s")
            self._finish_if_done()  # a resumed run may be there already
            while not self.stopping.is_set():
                with self.lock:
                    if not self.inbox and not self.checkpoint_requested and (
                            self.finished or self.debt <= 0 or not len(trainer.replay) or self._waiting_for_sims()):
                        self.lock.wait(timeout=0.2)
                    arrived, self.inbox = list(self.inbox), deque()
                    checkpoint_now, self.checkpoint_requested = self.checkpoint_requested, False
                for sim, rows in arrived:
                    self._store(sim, rows)
                self._publish_backlog()
                if checkpoint_now and self.out is not None:
                    self._checkpoint()
                if self.finished or self.debt <= 0 or not len(trainer.replay) or self._waiting_for_sims():
                    continue
                trainer.learn(1)
                self.debt -= 1
                with self.lock:
                    if self.owed:
                        paid = self.owed.popleft()
                        self.owed_by_sim[paid] -= 1
                self._publish_backlog()
                now = time.monotonic()
                self.first_update = self.first_update or now
                self.last_update = now
                self.session_updates += 1
                self._after_update()
        except Exception:
            # A SIGTERM shuts the context down under the worker (its next publish raises): that is a
            # clean stop, and destroy_node still writes the checkpoint. Anything else is a failure.
            if self.context.ok():
                self.worker_error = traceback.format_exc()

    def _waiting_for_sims(self) -> bool:
        """True while a listed simulator has sent nothing yet (parameter wait_for_sims)."""
        if not self.wait_for_sims:
            return False
        with self.lock:
            silent = [sim for sim in self.listed_sims if self.sim_counts[sim]["received"] == 0]
        if silent and not self.said_waiting:
            self.get_logger().info(f"waiting for the first transition of {', '.join(map(self._label, silent))}")
            self.said_waiting = True
        if not silent:
            self.wait_for_sims = False  # once all have spoken, never wait again
        return bool(silent)

    def _publish_backlog(self) -> None:
        """Each simulator's backlog (updates owed to its transitions, queued or stored), when it changed."""
        with self.lock:
            for sim, publisher in self.backlog_pubs.items():
                backlog = 0 if self.finished else max(int(self.owed_by_sim.get(sim, 0)), 0)
                if backlog != self.published_backlog.get(sim):
                    publisher.publish(topics.LEARNER_BACKLOG.msg_type(data=backlog))
                    self.published_backlog[sim] = backlog

    def _store(self, sim: str, rows: ReplayRows) -> None:
        if self.finished:
            return
        # n-step streams follow one UAV through consecutive steps of one mission of one simulator.
        mission = (sim, rows.mission_id)
        if self.last_step.get(mission, rows.step - 1) != rows.step - 1:  # a step is missing: restart them
            self.trainer.nstep.end(keep=lambda key: key[:2] != mission)
        self.last_step[mission] = rows.step
        while len(self.last_step) > 1000:
            self.last_step.pop(next(iter(self.last_step)))
        try:
            self.trainer.add_transitions(rows.state, rows.agents, rows.actions, rows.rewards, rows.next_state,
                                         rows.terminal, keys=[(*mission, int(uav)) for uav in rows.agents[:, 1]])
        except ValueError as error:  # e.g. more UAVs than the map's range, which the replay holds
            if rows.mission_id not in self.skipped_missions:
                self.skipped_missions.add(rows.mission_id)
                self.get_logger().warning(f"{self._label(sim)}: mission {rows.mission_id} not stored: {error}")
            return
        self.trainer.step += 1  # the checkpoint's step: mission steps pooled
        self.debt += self.updates_per_transition
        self.stored_keys.append((rows.mission_id, rows.step))
        if self.journal is not None:
            self.journal.stored(sim, rows.mission_id, rows.step)
        with self.lock:
            self.sim_counts[sim]["transitions"] += 1

    def _after_update(self) -> None:
        updates = self.trainer.agent.updates
        if updates % self.publish_every == 0:
            self._publish_weights()
        if self.out is not None and updates % self.checkpoint_every == 0:
            self._checkpoint()
        self._finish_if_done()

    def _finish_if_done(self) -> None:
        updates = self.trainer.agent.updates
        if self.max_updates and updates >= self.max_updates and not self.finished:
            with self.lock:
                self.finished = True
                self.inbox.clear()
            if self.published_updates != updates:
                self._publish_weights()
            if self.out is not None:
                self._checkpoint()
            self.get_logger().info(f"reached max_updates {self.max_updates}: learning stopped at {updates} "
                                   f"updates, version {self.version - 1}; {self._counts_text()}")

    # --- outputs ---------------------------------------------------------------------------
    def _publish_weights(self) -> None:
        trainer = self.trainer
        updates = trainer.agent.updates
        message = weights_to_msg(trainer.agent.online, self.grid_map, trainer.config.observation,
                                 version=self.version, updates=updates, stamp=self.get_clock().now().to_msg(),
                                 return_reserve=trainer.config.return_reserve)
        self.weights_pub.publish(message)
        if self.journal is not None:
            self.journal.published(self.version)
        self.get_logger().info(f"published policy version {self.version} ({updates} updates)")
        self.version += 1
        self.published_updates = updates

    def _checkpoint(self) -> None:
        trainer = self.trainer
        if self.checkpointed == (trainer.agent.updates, trainer.step):
            return
        started = time.monotonic()
        path = trainer.save_checkpoint()
        self.journal.start(trainer.agent.updates, trainer.step, list(self.stored_keys), self.version - 1)
        trainer.export_policy(self.out / POLICY_LAST)
        self.checkpointed = (trainer.agent.updates, trainer.step)
        self._write_stats()
        self.get_logger().info(f"checkpoint {path} written at {trainer.agent.updates} updates "
                               f"({time.monotonic() - started:.2f} s)")

    def stats(self) -> dict:
        trainer = self.trainer
        with self.lock:
            sims = {self._label(sim): dict(c) for sim, c in self.sim_counts.items()}
        spans = {"transitions": (self.first_transition, self.last_transition, self.session_transitions),
                 "updates": (self.first_update, self.last_update, self.session_updates)}
        rates = {}
        for name, (first, last, count) in spans.items():
            rates[f"{name}_per_s"] = (count - 1) / (last - first) if first and last and last > first else None
        busy = trainer.timings["sample"] + trainer.timings["update"]
        return {
            "map": self.grid_map.name, "map_hash": self.grid_map.content_hash,
            "updates": trainer.agent.updates, "updates_this_run": self.session_updates,
            "version": self.version - 1, "transitions": sum(s["transitions"] for s in sims.values()),
            "received_this_run": self.session_transitions, "sims": sims, "replay": len(trainer.replay),
            "replay_added": trainer.replay.added, "backlog_updates": self.debt, **rates,
            "recovered_after_resume": self.recovered,
            "update_ms": 1000.0 * busy / self.session_updates if self.session_updates else None,
            "wall_s": time.monotonic() - self.started, "finished": self.finished,
        }

    def _write_stats(self) -> None:
        if self.out is None:
            return
        atomic_write(self.out / STATS_FILE, json.dumps(self.stats(), indent=2) + "\n", parents=True)

    def _counts_text(self) -> str:
        with self.lock:
            per_sim = ", ".join(f"{self._label(sim)} {c['transitions']}" for sim, c in self.sim_counts.items())
        return f"transitions pooled: {per_sim or 'none'}"

    def _log_status(self) -> None:
        stats = self.stats()
        rate = lambda value: f"{value:.1f}" if value is not None else "-"  # noqa: E731
        self.get_logger().info(
            f"status: {stats['updates']} updates, {stats['transitions']} transitions "
            f"({self._counts_text().split(': ', 1)[1]}), version {stats['version']}, replay {stats['replay']}, "
            f"backlog {stats['backlog_updates']}, {rate(stats['transitions_per_s'])} transitions/s, "
            f"{rate(stats['updates_per_s'])} updates/s")

    def _check_worker(self) -> None:
        if self.worker_error is not None:
            raise RuntimeError(f"learner worker failed:\n{self.worker_error}")

    def destroy_node(self) -> None:
        self.stopping.set()
        with self.lock:
            self.lock.notify_all()
        self.worker.join(timeout=WORKER_JOIN_S)
        if self.worker.is_alive():
            self.get_logger().warning("shutdown while the worker is busy (pre-fill): no checkpoint written")
        elif self.out is not None and self.worker_error is None:
            if self.trainer.prefilled:
                self._checkpoint()
            self._write_stats()
            self.get_logger().info(f"learner stopped: {self.trainer.agent.updates} updates, version "
                                   f"{self.version - 1}; {self._counts_text()}")
        if self.journal is not None:
            self.journal.close()
        super().destroy_node()


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("learner", DESCRIPTION, Learner, argv)


if __name__ == "__main__":
    raise SystemExit(main())
