"""Policies: one protocol (a batch of mission states in, requested actions out) with its adapters for the
planners and the learned Q-network, the ONNX Runtime path of the per-UAV node, and the shipped policy files.
The same adapters decide for one UAV (``decide``); :mod:`uav_harvest.policy.per_uav` flies them per UAV by
kind (random, greedy, adversarial, dqn with the learner's weights), as the policy node does.

Public API: :class:`Policy`, :class:`BaselinePolicy`, :class:`DqnPolicy`, :func:`load_policy_spec` (what a
user types: ``greedy``, ``random``, a policy file, ...), :func:`baseline_policy`, :func:`load_policy_file`,
:func:`flown_return_reserve` and the shipped files (:func:`shipped_policy_path`). torch and ONNX Runtime
load only when a learned policy does.
"""
from __future__ import annotations

from uav_harvest.policy.base import (
    BASELINE_POLICIES,
    RETURN_OFF,
    BaselinePolicy,
    Policy,
    baseline_policy,
    check_return_reserve,
    flown_return_reserve,
)
from uav_harvest.policy.dqn import DqnPolicy, dqn_policy_from_network, load_policy_file, probe_inputs
from uav_harvest.policy.shipped import (
    MAX_SHIPPED_BYTES,
    shipped_policies_folder,
    shipped_policy_metadata,
    shipped_policy_path,
)
from uav_harvest.policy.spec import RUN_FOLDER_POLICIES, load_policy_spec

__all__ = [
    "BASELINE_POLICIES", "MAX_SHIPPED_BYTES", "RETURN_OFF", "RUN_FOLDER_POLICIES", "BaselinePolicy", "DqnPolicy",
    "Policy", "baseline_policy", "check_return_reserve", "dqn_policy_from_network", "flown_return_reserve",
    "load_policy_file", "load_policy_spec", "probe_inputs", "shipped_policies_folder", "shipped_policy_metadata",
    "shipped_policy_path",
]
