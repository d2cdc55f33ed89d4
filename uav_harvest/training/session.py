"""One :meth:`~uav_harvest.training.trainer.Trainer.train` session around the loop, ROS-free: stopping on
Ctrl-C or SIGTERM at a step boundary, the loss / Q / update-rate window shown on the progress bar and in
TensorBoard, and the session's line in ``run_log.jsonl`` (the training cost the report states)."""
from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from collections.abc import Iterable
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from uav_harvest.learning.run_files import RUN_LOG


class InterruptFlag:
    """Turns the first Ctrl-C (or SIGTERM, e.g. from a supervisor) into a request to stop at the next
    step boundary (then checkpoint); a second one raises KeyboardInterrupt at once. Only installable
    from the main thread."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.requested = False
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> InterruptFlag:
        if self.enabled:
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous = {}


@contextmanager
def small_batch_convolutions(enabled: bool):
    """Switch oneDNN off around a forward pass of a few agents: PyTorch's plain convolution is about
    twice as fast for these tiny 5 x 5 convolutions at batch 1..3 (see ``CpuPolicy``), oneDNN is
    faster for the training batches. The flag is process-wide; the loop is single-threaded."""
    if not enabled:
        yield
        return
    import torch  # deferred: torch

    previous = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = False  # type: ignore[assignment]  # torch types the flag as its descriptor
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = previous


@dataclass
class UpdateWindow:
    """The updates since the last progress line: their mean loss and Q, and their rate."""

    loss: float = 0.0
    q: float = 0.0
    updates: int = 0
    started: float = field(default_factory=time.perf_counter)

    def add(self, reports: Iterable[dict[str, float]]) -> None:
        for report in reports:
            self.loss += report["loss"]
            self.q += report["q_mean"]
            self.updates += 1

    def close(self) -> tuple[float, float, float]:
        """(mean loss, mean Q, updates per second) of the window; the next one starts now."""
        elapsed = time.perf_counter() - self.started
        summary = (self.loss / max(1, self.updates), self.q / max(1, self.updates),
                   self.updates / elapsed if elapsed > 0 else 0.0)
        self.loss, self.q, self.updates, self.started = 0.0, 0.0, 0, time.perf_counter()
        return summary


def progress_postfix(loss: float, q_mean: float, updates_per_s: float, recent_episodes: Iterable[Any],
                     best_score: float | None) -> dict[str, str]:
    """What the progress bar shows: the window's loss, Q and rate, the last 20 episodes, the best held cral."""
    recent = list(recent_episodes)[-20:]
    postfix = {"loss": f"{loss:.3g}", "Q": f"{q_mean:.3g}", "upd/s": f"{updates_per_s:.1f}"}
    if recent:
        postfix.update(
            {
                "return": f"{np.mean([r.episode_return for r in recent]):.1f}",
                "cr": f"{np.mean([r.collection_ratio for r in recent]):.2f}",
                "landed": f"{np.mean([r.successful_landing for r in recent]):.2f}",
            }
        )
    if best_score is not None:
        postfix["best_cral"] = f"{best_score:.3f}"
    return postfix


@dataclass
class Session:
    """Where a session started: its clocks and the run's counters."""

    steps: int
    updates: int
    started: str = field(default_factory=lambda: datetime.now(UTC).isoformat(timespec="seconds"))
    wall: float = field(default_factory=time.monotonic)
    cpu: float = field(default_factory=time.process_time)

    def log_line(self, out_dir: Path, *, steps: int, updates: int, pretrain_updates: int, episodes: int,
                 outcome: str, observation_kind: str, learning_rate: float, balance_uav_counts: bool,
                 device: str) -> None:
        """Append the session's line to ``out_dir/run_log.jsonl``: what it cost (all threads of this
        process, torch's included; pre-fill, demonstrations and evaluations too) and how the run was set."""
        import torch  # deferred: torch

        line = {
            "started": self.started,
            "ended": datetime.now(UTC).isoformat(timespec="seconds"),
            "wall_s": round(time.monotonic() - self.wall, 3),
            "cpu_s": round(time.process_time() - self.cpu, 3),
            "steps_start": self.steps,
            "steps_end": steps,
            "updates_start": self.updates,
            "updates_end": updates,
            "pretrain_updates": pretrain_updates,
            "episodes": episodes,
            "outcome": outcome,
            "observation_kind": observation_kind,
            "learning_rate": learning_rate,
            "balance_uav_counts": balance_uav_counts,
            "device": str(device),
            "torch_threads": torch.get_num_threads(),
            "cpu_count": os.cpu_count(),
            "command": [Path(sys.argv[0]).name, *sys.argv[1:]] if sys.argv else [],
        }
        with open(Path(out_dir) / RUN_LOG, "a") as log:
            log.write(json.dumps(line) + "\n")
