"""Wait, at most a while, until DDS has matched the readers or writers a node needs before it goes on.

DDS discovery between processes takes up to seconds on a loaded machine or across hosts. A policy that
matches /world_state after step 0 went out answers late, and the safety controller makes its UAV hover: the
same seed then flies another mission. Transient-local history does not help there, since the step's
wait is over by the time the late reader gets it. So three nodes hold a start on a :class:`MatchGate`:

* world_sim and telemetry_bridge hold step 0 (:func:`world_start_gate`) until ``readers`` /world_state
  readers and a /safety_decisions writer have matched, or ``wait_s``; off with ``readers`` 0;
* a policy reads /world_state once its action_request has its readers (``request_readers``);
* step_probe is up once the writers it times have matched.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

#: How often a node polls its gate (a steady timer): DDS matches show up within milliseconds of discovery.
MATCH_POLL_S = 0.01


class MatchGate:
    """Open once ``missing()`` is '' (everything matched), or once ``wait_s`` is over; then
    ``late`` (a format of ``missing`` and ``wait_s``) is logged once as a warning."""

    def __init__(self, missing: Callable[[], str], wait_s: float, late: str) -> None:
        self.missing = missing
        self.wait_s = wait_s
        self.late = late
        self.deadline = time.monotonic() + wait_s

    def open(self, log_warning: Callable[[str], Any]) -> bool:
        """Poll it (from a steady timer): True once matched or late."""
        missing = self.missing()
        if not missing:
            return True
        if time.monotonic() < self.deadline:
            return False
        log_warning(self.late.format(missing=missing, wait_s=self.wait_s))
        return True


def world_start_gate(state_publisher: Any, decisions_subscription: Any, readers: int, wait_s: float) -> MatchGate:
    """The hold of step 0: ``readers`` /world_state readers and one safety_controller (0: no hold)."""

    def missing() -> str:
        if not readers:
            return ""
        matched = state_publisher.get_subscription_count()
        safety = decisions_subscription.get_publisher_count()
        if matched >= readers and safety >= 1:
            return ""
        return f"{matched} of {readers} /world_state readers and {safety} safety_controller(s) matched"

    return MatchGate(missing, wait_s, late="starting after {wait_s:g} s with {missing}")
