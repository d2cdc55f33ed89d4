"""The learner's bookkeeping, ROS-free: the transitions of several simulators pooled into one Trainer.

The learner node (``uav_harvest.nodes.learner``) receives every simulator's Transition messages, turns
each into :class:`ReplayRows` and hands them to a :class:`TransitionPool`, which does the rest:

* duplicates are dropped (key: mission id, step: a late reader gets the writer's history);
* a worker thread (:meth:`TransitionPool.run`) owns the :class:`~uav_harvest.training.trainer.Trainer`: it
  pre-fills the replay memory with random actions in-process (``replay_prefill``, as the paper), stores
  the received rows (one replay transition per UAV flying at the start of the step; n-step streams
  follow one UAV of one mission of one simulator and restart where a step is missing) and runs
  ``updates_per_transition`` gradient updates per stored mission step, paid oldest simulator first (each
  simulator's backlog of owed updates is sent back to it: fair backpressure);
* every ``publish_every`` updates the online network goes out as the next weights version (the node
  publishes it); every ``checkpoint_every`` updates, after ``max_updates``, when asked (a simulator was
  lost) and at shutdown it checkpoints (``checkpoint_last.pt``), exports ``policy_last.safetensors``
  and writes :data:`STATS_FILE` (counts and rates).

Faults: the checkpoint holds the replay memory, and :data:`JOURNAL_FILE` beside it lists every
transition stored after it (:class:`ReplayJournal`), so a learner killed with ``kill -9`` and started
again with ``resume`` continues from the checkpoint and logs how many transitions it lost (those a
simulator still holds in its transient-local history are pooled again; the ones the checkpoint has are
dropped as duplicates).
"""
from __future__ import annotations

import json
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from uav_harvest.files import atomic_write
from uav_harvest.learning.config import load_learning_config
from uav_harvest.sim.health import Level, Status, values
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.state import MissionBatch
from uav_harvest.training.run_folder import (
    CHECKPOINT_LAST,
    LEARNER_JOURNAL,
    LEARNER_STATS,
    POLICY_LAST,
    RunWording,
    open_run,
)
from uav_harvest.training.trainer import Trainer

#: The learner's own record in the run folder (counts per sim, versions, rates, ``finished``), rewritten
#: at every status line and checkpoint; ``train --ros`` follows its progress there.
STATS_FILE = LEARNER_STATS
#: (mission id, step) keys remembered to drop duplicates (a few missions of history per sim).
SEEN_KEYS = 100_000
#: Transitions stored after the last checkpoint (and the newest keys the checkpoint holds), one per line.
JOURNAL_FILE = LEARNER_JOURNAL
#: Keys of the newest stored transitions written with each checkpoint (more than the simulators'
#: transient-local history of 100 per writer), to drop the history they replay after a restart.
JOURNAL_KEYS = 2000
#: (sim, mission id) pairs whose last stored step is remembered (n-step streams restart on a gap).
LAST_STEPS = 1000
#: Diagnostics: WARN once the learner owes more updates than this to the transitions it received (it
#: falls behind its simulators; a world_sim's ``learner_backlog_limit`` bounds this).
BACKLOG_WARN_UPDATES = 1000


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
        self.stream: IO[str] | None = None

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
    state: MissionBatch  # N = 1
    agents: np.ndarray  # int64 [A, 2] of (0, uav)
    actions: np.ndarray  # int8 [A], requested (flown where the low-battery return flew the UAV)
    rewards: np.ndarray  # float64 [A]
    next_state: MissionBatch  # N = 1
    terminal: np.ndarray  # bool [A]


@dataclass
class OpenedRun:
    """A learner's trainer, new or resumed, with what a resumed run left behind."""

    trainer: Trainer
    previous_stats: dict  # the run's STATS_FILE ({} for a new run)
    journal: JournalRecord | None  # the run's journal (None: new run, or none readable)


#: How the learner's refusals name its parameters.
LEARNER_WORDING = RunWording(prefix="learner: resume", where="learner: ",
                             continue_hint="set resume:=true to continue it or choose another out",
                             out_label="parameter 'out' (the run folder)")


def open_trainer(grid_map: GridMap, out: Path | None, *, config: str, resume: bool, seed: int, prefill: int,
                 device: str) -> OpenedRun:
    """The learner's Trainer (:func:`~uav_harvest.training.run_folder.open_run`): a new run (``prefill`` >= 0
    overrides the config's ``replay_prefill``) or, with ``resume``, the run in ``out`` (a ``config`` then sets
    only the loop settings and may differ from the stored one in nothing else). UserInputError for what
    cannot be."""
    learning = load_learning_config(config or None)
    trainer = open_run(out, grid_map, learning, resume=resume, seed=None if resume else seed,
                       new_run={"replay_prefill": int(prefill)} if prefill >= 0 else None,
                       config_file=(config or None) if resume else None, wording=LEARNER_WORDING,
                       device=device, progress=False, tensorboard=False)
    if not resume:
        return OpenedRun(trainer, {}, None)
    assert out is not None  # open_run refuses a resume without out
    stats_path = out / STATS_FILE
    previous_stats = json.loads(stats_path.read_text()) if stats_path.is_file() else {}
    return OpenedRun(trainer, previous_stats, ReplayJournal.read(out / JOURNAL_FILE))


def sim_label(sim: str) -> str:
    """A simulator's namespace as logged ('/' for the root one)."""
    return sim or "/"


def new_counts(previous: dict) -> dict:
    """Per sim: transitions stored in the replay (continued on resume), received, duplicates dropped."""
    return {"transitions": int(previous.get("transitions", 0)), "received": 0, "duplicates": 0}


class _SilentLog:
    def info(self, text: str) -> None:
        pass

    warning = error = info


class TransitionPool:
    """The learner between the simulators and its Trainer (see the module docstring).

    Thread use: :meth:`admit`, :meth:`receive`, :meth:`add_sim` and :meth:`request_checkpoint` come from
    the node's callbacks; :meth:`run` is the worker thread, the only one touching the Trainer; what both
    share is guarded by ``lock``. ``log`` has info/warning/error (the node's logger); ``send_weights(version,
    updates)`` publishes ``trainer.agent.online`` as that version; ``send_backlog(sim, updates)`` tells a
    simulator its backlog (called with ``lock`` held, when it changed).
    """

    def __init__(self, run: OpenedRun, grid_map: GridMap, out: Path | None, *, sims: Sequence[str], resumed: bool,
                 wait_for_sims: bool, checkpoint_every: int, publish_every: int, max_updates: int,
                 updates_per_transition: int, send_weights: Callable[[int, int], None],
                 send_backlog: Callable[[str, int], None], log: Any = None) -> None:
        self.trainer = trainer = run.trainer
        self.grid_map = grid_map
        self.out = out
        self.log = log if log is not None else _SilentLog()
        self.send_weights, self.send_backlog = send_weights, send_backlog
        self.previous_stats = run.previous_stats
        self.journal = ReplayJournal(out / JOURNAL_FILE) if out is not None else None
        self.checkpoint_every = int(checkpoint_every) or int(trainer.config.checkpoint_every)
        self.publish_every = int(publish_every)
        self.max_updates = int(max_updates)
        self.updates_per_transition = int(updates_per_transition)

        # Shared between the node's callbacks and the worker: guarded by `lock`.
        self.lock = threading.Condition()
        self.inbox: deque[tuple[str, ReplayRows]] = deque()
        self.seen: set[tuple[str, int]] = set()
        self.seen_order: deque[tuple[str, int]] = deque()
        # The counts of the checkpoint resumed (learner.json is rewritten after it too: its live counts
        # include transitions a crash lost; a file from before that record has only the checkpoint's).
        previous = self.previous_stats.get("checkpointed_sims", self.previous_stats.get("sims", {}))
        self.sim_counts = {sim: new_counts(previous.get(sim_label(sim), {})) for sim in sims}
        self.checkpointed_sims = {sim_label(sim): {"transitions": counts["transitions"]}
                                  for sim, counts in self.sim_counts.items()}
        self.version = int(self.previous_stats.get("version", -1)) + 1 if self.previous_stats else 0
        self.published_updates = -1
        # (updates, mission steps) of the last checkpoint: a new one only when either changed.
        self.checkpointed = (trainer.agent.updates, trainer.step) if resumed else None
        self.checkpoint_requested = False
        self.stored_keys: deque[tuple[str, int]] = deque(maxlen=JOURNAL_KEYS)  # the oldest drop out
        self.lost_at_resume: set[tuple[str, int]] = set()
        self.recovered = 0
        self.debt = 0  # updates owed to the transitions received
        self.finished = False
        self.stopping = threading.Event()
        self.started = time.monotonic()
        self.first_transition: float | None = None
        self.last_transition: float | None = None
        self.first_update: float | None = None
        self.last_update: float | None = None
        self.session_updates = 0
        self.session_transitions = 0
        self.start_updates = trainer.agent.updates
        self.skipped_missions: set[str] = set()
        self.last_step: dict[tuple[str, str], int] = {}  # (sim, mission id) -> its last stored step
        if resumed:
            self._resume_journal(run.journal)
        # Per simulator: updates owed to its transitions, paid oldest first (fair backpressure).
        self.owed: deque[str] = deque()
        self.owed_by_sim: dict[str, int] = {}
        self.published_backlog: dict[str, int] = {}
        self.listed_sims = list(sims)
        self.wait_for_sims = bool(wait_for_sims) and bool(sims) and not resumed
        self.said_waiting = False

    def _resume_journal(self, record: JournalRecord | None) -> None:
        """Log what the resumed checkpoint lacks; drop what it holds if a simulator replays it."""
        trainer = self.trainer
        assert self.out is not None and self.journal is not None  # a resumed run has its folder
        where = self.out / CHECKPOINT_LAST
        head = (f"resumed from {where}: {trainer.agent.updates} updates, {trainer.step} transitions pooled, "
                f"{len(trainer.replay)} replay rows")
        if record is None or (record.updates, record.step) != (trainer.agent.updates, trainer.step):
            self.log.warning(f"{head}; no journal of this checkpoint ({JOURNAL_FILE}): how many "
                             "transitions since the checkpoint were lost is unknown")
            checkpointed: list[tuple[str, int]] = []
        else:
            lost = {(mission, step) for _, mission, step in record.lost}
            self.lost_at_resume = lost
            per_sim = ", ".join(f"{sim} {sum(1 for s, _, _ in record.lost if s == sim)}"
                                for sim in sorted({s for s, _, _ in record.lost}))
            self.log.info(f"{head}; {len(lost)} transitions since the checkpoint lost"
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

    # --- inputs (the node's callbacks) -----------------------------------------------------------
    def add_sim(self, sim: str) -> None:
        """A simulator the node now listens to (listed or discovered): it gets counts and a backlog."""
        with self.lock:
            self.sim_counts.setdefault(sim, new_counts({}))
            self.owed_by_sim.setdefault(sim, 0)

    def request_checkpoint(self) -> None:
        """Checkpoint at the worker's next turn (a simulator was lost)."""
        with self.lock:
            self.checkpoint_requested = True
            self.lock.notify_all()

    def admit(self, sim: str, key: tuple[str, int]) -> bool:
        """False for a transition to drop unread: learning finished, or a duplicate of ``key`` (mission id, step)."""
        with self.lock:
            if self.finished:
                return False
            if key in self.seen:
                self.sim_counts[sim]["duplicates"] += 1
                return False
            if key in self.lost_at_resume:
                self.lost_at_resume.discard(key)
                self.recovered += 1
        return True

    def receive(self, sim: str, rows: ReplayRows) -> None:
        """An admitted transition of ``sim``: queued for the worker, its updates owed to ``sim``."""
        key = (rows.mission_id, rows.step)
        now = time.monotonic()
        with self.lock:
            self.seen.add(key)
            self.seen_order.append(key)
            if len(self.seen_order) > SEEN_KEYS:
                self.seen.discard(self.seen_order.popleft())
            counts = self.sim_counts[sim]
            if counts["received"] == 0:
                self.log.info(f"{sim_label(sim)}: first transition (mission {rows.mission_id})")
            counts["received"] += 1
            self.session_transitions += 1
            self.first_transition = self.first_transition or now
            self.last_transition = now
            self.inbox.append((sim, rows))
            self.owed.extend([sim] * self.updates_per_transition)
            self.owed_by_sim[sim] = self.owed_by_sim.get(sim, 0) + self.updates_per_transition
            self.lock.notify_all()
        self.publish_backlog()  # at once: a simulator must not run ahead on a stale backlog

    def publish_backlog(self) -> None:
        """Each simulator's backlog (updates owed to its transitions, queued or stored), when it changed."""
        with self.lock:
            for sim in list(self.owed_by_sim):
                backlog = 0 if self.finished else max(int(self.owed_by_sim.get(sim, 0)), 0)
                if backlog != self.published_backlog.get(sim):
                    self.send_backlog(sim, backlog)
                    self.published_backlog[sim] = backlog

    # --- learning (the worker thread: the only one touching the Trainer) -------------------------
    def run(self) -> None:
        """The worker: pre-fill, then store what arrives and learn what is owed, until :meth:`stop`."""
        trainer = self.trainer
        if not trainer.prefilled:
            target = trainer.config.replay_prefill
            if target:
                self.log.info(f"pre-filling the replay memory with {target} random-action transitions (in-process)")
            started = time.monotonic()
            trainer.prefill()
            if target:
                self.log.info(f"pre-fill done in {time.monotonic() - started:.1f} s")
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
            self.publish_backlog()
            if checkpoint_now and self.out is not None:
                self.checkpoint()
            if self.finished or self.debt <= 0 or not len(trainer.replay) or self._waiting_for_sims():
                continue
            trainer.learn(1)
            self.debt -= 1
            with self.lock:
                if self.owed:
                    paid = self.owed.popleft()
                    self.owed_by_sim[paid] -= 1
            self.publish_backlog()
            now = time.monotonic()
            self.first_update = self.first_update or now
            self.last_update = now
            self.session_updates += 1
            self._after_update()

    def stop(self) -> None:
        """Ask :meth:`run` to return (at its next turn)."""
        self.stopping.set()
        with self.lock:
            self.lock.notify_all()

    def _waiting_for_sims(self) -> bool:
        """True while a listed simulator has sent nothing yet (``wait_for_sims``)."""
        if not self.wait_for_sims:
            return False
        with self.lock:
            silent = [sim for sim in self.listed_sims if self.sim_counts[sim]["received"] == 0]
        if silent and not self.said_waiting:
            self.log.info(f"waiting for the first transition of {', '.join(map(sim_label, silent))}")
            self.said_waiting = True
        if not silent:
            self.wait_for_sims = False  # once all have spoken, never wait again
        return bool(silent)

    def _store(self, sim: str, rows: ReplayRows) -> None:
        if self.finished:
            return
        # n-step streams follow one UAV through consecutive steps of one mission of one simulator.
        mission = (sim, rows.mission_id)
        if self.last_step.get(mission, rows.step - 1) != rows.step - 1:  # a step is missing: restart them
            self.trainer.nstep.end(keep=lambda key: key[:2] != mission)
        self.last_step[mission] = rows.step
        while len(self.last_step) > LAST_STEPS:
            self.last_step.pop(next(iter(self.last_step)))
        try:
            self.trainer.add_transitions(rows.state, rows.agents, rows.actions, rows.rewards, rows.next_state,
                                         rows.terminal, keys=[(*mission, int(uav)) for uav in rows.agents[:, 1]])
        except ValueError as error:  # e.g. more UAVs than the map's range, which the replay holds
            if rows.mission_id not in self.skipped_missions:
                self.skipped_missions.add(rows.mission_id)
                self.log.warning(f"{sim_label(sim)}: mission {rows.mission_id} not stored: {error}")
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
            self.publish_weights()
        if self.out is not None and updates % self.checkpoint_every == 0:
            self.checkpoint()
        self._finish_if_done()

    def _finish_if_done(self) -> None:
        updates = self.trainer.agent.updates
        if self.max_updates and updates >= self.max_updates and not self.finished:
            with self.lock:
                self.finished = True
                self.inbox.clear()
            if self.published_updates != updates:
                self.publish_weights()
            if self.out is not None:
                self.checkpoint()
                self.write_stats()  # ``finished`` for train --ros, also when the checkpoint had nothing new
            self.log.info(f"reached max_updates {self.max_updates}: learning stopped at {updates} "
                          f"updates, version {self.version - 1}; {self.counts_text()}")

    # --- outputs -----------------------------------------------------------------------------------
    def publish_weights(self) -> None:
        """The online network goes out as the next version."""
        updates = self.trainer.agent.updates
        self.send_weights(self.version, updates)
        if self.journal is not None:
            self.journal.published(self.version)
        self.log.info(f"published policy version {self.version} ({updates} updates)")
        self.version += 1
        self.published_updates = updates

    def checkpoint(self) -> None:
        """Checkpoint, policy_last, a fresh journal and the stats (only when updates or steps changed)."""
        trainer = self.trainer
        if self.checkpointed == (trainer.agent.updates, trainer.step):
            return
        started = time.monotonic()
        assert self.out is not None and self.journal is not None  # checkpoints go to the run folder
        path = trainer.save_checkpoint()
        self.journal.start(trainer.agent.updates, trainer.step, list(self.stored_keys), self.version - 1)
        trainer.export_policy(self.out / POLICY_LAST)
        self.checkpointed = (trainer.agent.updates, trainer.step)
        with self.lock:
            self.checkpointed_sims = {sim_label(sim): {"transitions": counts["transitions"]}
                                      for sim, counts in self.sim_counts.items()}
        self.write_stats()
        self.log.info(f"checkpoint {path} written at {trainer.agent.updates} updates "
                      f"({time.monotonic() - started:.2f} s)")

    def stats(self) -> dict:
        trainer = self.trainer
        with self.lock:
            sims = {sim_label(sim): dict(c) for sim, c in self.sim_counts.items()}
        spans = {"transitions": (self.first_transition, self.last_transition, self.session_transitions),
                 "updates": (self.first_update, self.last_update, self.session_updates)}
        rates: dict[str, float | None] = {}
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
            "max_updates": self.max_updates, "pid": os.getpid(), "checkpointed_sims": self.checkpointed_sims,
        }

    def write_stats(self) -> None:
        if self.out is None:
            return
        atomic_write(self.out / STATS_FILE, json.dumps(self.stats(), indent=2) + "\n", parents=True)

    def counts_text(self) -> str:
        with self.lock:
            per_sim = ", ".join(f"{sim_label(sim)} {c['transitions']}" for sim, c in self.sim_counts.items())
        return f"transitions pooled: {per_sim or 'none'}"

    def status_text(self) -> str:
        """The periodic status line."""
        stats = self.stats()
        rate = lambda value: f"{value:.1f}" if value is not None else "-"
        return (f"status: {stats['updates']} updates, {stats['transitions']} transitions "
                f"({self.counts_text().split(': ', 1)[1]}), version {stats['version']}, replay {stats['replay']}, "
                f"backlog {stats['backlog_updates']}, {rate(stats['transitions_per_s'])} transitions/s, "
                f"{rate(stats['updates_per_s'])} updates/s")

    def backlog_status(self) -> Status:
        """The learner's ``backlog`` diagnostic: updates owed (total and per simulator), versions, phase.

        OK while pre-filling, waiting for the simulators, finished, or owing at most
        :data:`BACKLOG_WARN_UPDATES` updates; WARN above that.
        """
        trainer = self.trainer
        with self.lock:
            owed = {sim_label(sim): max(int(count), 0) for sim, count in self.owed_by_sim.items()}
            queued = len(self.inbox)
            received = sum(c["received"] for c in self.sim_counts.values())
        backlog = sum(owed.values())
        items = values(backlog_updates=backlog, queued_transitions=queued, updates=trainer.agent.updates,
                       version=self.version - 1, transitions_received=received, replay=len(trainer.replay),
                       **{f"backlog {sim}": count for sim, count in sorted(owed.items())})
        if self.finished:
            return Status("backlog", Level.OK, f"finished at max_updates {self.max_updates}", items)
        if not trainer.prefilled:
            return Status("backlog", Level.OK, "pre-filling the replay memory", items)
        if backlog > BACKLOG_WARN_UPDATES:
            return Status("backlog", Level.WARN, f"{backlog} updates behind the simulators "
                                                 f"(more than {BACKLOG_WARN_UPDATES})", items)
        if not received:
            return Status("backlog", Level.OK, "waiting for transitions", items)
        return Status("backlog", Level.OK, f"{backlog} updates owed", items)

    def shutdown(self) -> None:
        """After the worker stopped cleanly: the last checkpoint (once pre-filled), the stats, one line."""
        if self.out is not None:
            if self.trainer.prefilled:
                self.checkpoint()
            self.write_stats()
            self.log.info(f"learner stopped: {self.trainer.agent.updates} updates, version "
                          f"{self.version - 1}; {self.counts_text()}")

    def close(self) -> None:
        if self.journal is not None:
            self.journal.close()
