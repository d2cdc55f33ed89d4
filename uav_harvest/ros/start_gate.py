"""Hold a mission's step 0 until the graph has matched its world node (world_sim, telemetry_bridge).

DDS discovery between processes takes up to seconds on a loaded machine or across hosts. A policy that
matches /world_state after step 0 went out answers late, and the safety controller makes its UAV hover: the
same seed then flies another mission. Transient-local history does not help there, since the step's
wait is over by the time the late reader gets it. The gate opens once ``readers`` /world_state readers
and a /safety_decisions writer have matched, or at ``wait_s``. It is off with ``readers`` 0.
"""
from __future__ import annotations

import time
from typing import Any


class StartGate:
    def __init__(self, state_publisher: Any, decisions_subscription: Any, readers: int, wait_s: float) -> None:
        self.state_publisher = state_publisher
        self.decisions_subscription = decisions_subscription
        self.readers = readers
        self.wait_s = wait_s
        self.deadline = time.monotonic() + wait_s

    def missing(self) -> str:
        """What has not matched yet ('' once everything has)."""
        if not self.readers:
            return ""
        readers = self.state_publisher.get_subscription_count()
        safety = self.decisions_subscription.get_publisher_count()
        if readers >= self.readers and safety >= 1:
            return ""
        return f"{readers} of {self.readers} /world_state readers and {safety} safety_controller(s) matched"

    def open(self, log_warning: Any) -> bool:
        """True once the graph has matched or the wait is over (then ``log_warning`` says what was missing)."""
        missing = self.missing()
        if not missing:
            return True
        if time.monotonic() < self.deadline:
            return False
        log_warning(f"starting after {self.wait_s:g} s with {missing}")
        return True
