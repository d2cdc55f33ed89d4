"""n-step returns (Sutton & Barto, Sec. 7.1; DQfD uses them too), not in the paper.

Each agent's transition is stored at once as a 1-step transition and then extended in place by the
agent's next ``n - 1`` steps: r_t + gamma r_{t+1} + ... + gamma^(k-1) r_{t+k-1}, s' = s_{t+k}, until
k = n or the agent's episode ends. A transition sampled before it is complete is a valid k-step one
(the target bootstraps with gamma^k), so nothing waits in a side buffer and combined experience
replay still learns from the newest step at once. With n = 1 (the paper's learner) this is a plain
``memory.add``.

An *agent key* names one UAV's stream of steps across calls (the trainer's (mission slot, UAV), the
learner node's (simulator, mission id, UAV)); a stream ends at the agent's terminal step, or when
the caller ends it (:meth:`NStepReturns.end`, e.g. on a mission reset).
"""
from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable, Sequence

import numpy as np

from uav_harvest.learning.replay import ReplayMemory
from uav_harvest.sim.state import MissionBatch

#: Agent streams kept at most (streams of missions that never finish, e.g. a simulator that was
#: killed, would otherwise pile up); the oldest is dropped first.
MAX_STREAMS = 10_000


class NStepReturns:
    """Writes an agent's transitions into ``memory`` and extends its last ``n - 1`` ones by each new step."""

    def __init__(self, memory: ReplayMemory, steps: int, discount: float) -> None:
        if steps < 1:
            raise ValueError(f"n-step returns need n >= 1, got {steps}")
        self.memory, self.steps, self.discount = memory, int(steps), float(discount)
        # key -> [(serial, rewards summed so far)], oldest first; only transitions still below n steps.
        self.pending: OrderedDict[Hashable, list[tuple[int, int]]] = OrderedDict()

    def add(self, state: MissionBatch, agents: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
            next_state: MissionBatch, terminal: np.ndarray, keys: Sequence[Hashable] | None = None,
            equal_actions: np.ndarray | None = None) -> None:
        """``memory.add`` of one transition per agent row (``equal_actions``: see it), then the extension
        of each agent's pending ones by this step (``keys``: one agent key per row; None stores 1-step
        transitions only)."""
        serials = self.memory.add(state, agents, actions, rewards, next_state, terminal, equal_actions)
        if self.steps == 1 or keys is None:
            return
        agents = np.asarray(agents, dtype=np.int64).reshape(-1, 2)
        rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
        terminal = np.asarray(terminal, dtype=bool).reshape(-1)
        extended, extra, rows = [], [], []
        for row, key in enumerate(keys):
            stream = self.pending.pop(key, [])
            for serial, summed in stream:
                extended.append(serial)
                extra.append(self.discount ** summed * rewards[row])
                rows.append(row)
            if terminal[row]:
                continue  # the agent's episode ended: every pending transition of it is complete
            stream = [(serial, summed + 1) for serial, summed in stream if summed + 1 < self.steps]
            stream.append((int(serials[row]), 1))
            self.pending[key] = stream
        if extended:
            completed = np.asarray(rows, dtype=np.int64)
            self.memory.extend(np.asarray(extended, dtype=np.int64), np.asarray(extra), next_state,
                               agents[completed, 0], terminal[completed])
        while len(self.pending) > MAX_STREAMS:
            self.pending.popitem(last=False)

    def end(self, keep=lambda key: False) -> None:
        """End the streams whose key ``keep`` rejects (all of them by default); their transitions stay as they are."""
        for key in [key for key in self.pending if not keep(key)]:
            del self.pending[key]

    def state_dict(self) -> dict:
        """The pending streams, for an exact resume (lists of ints: ``weights_only`` safe)."""
        return {"steps": self.steps, "pending": [[list(key) if isinstance(key, tuple) else key,
                                                  [list(entry) for entry in stream]]
                                                 for key, stream in self.pending.items()]}

    def load_state_dict(self, state: dict) -> None:
        self.pending = OrderedDict(
            (tuple(key) if isinstance(key, list) else key, [(int(serial), int(summed)) for serial, summed in stream])
            for key, stream in state.get("pending", []))
