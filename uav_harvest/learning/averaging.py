"""Weight averaging of policy files: one Q-network whose weights are the mean of several.

Snapshots of one run taken along its trajectory (``train --keep-policies``) wander around a region
of good weights; their mean lies nearer its centre than any one of them (stochastic weight
averaging, Izmailov et al. 2018; for DQN, Nikishin et al. 2018). The inputs must share map, network
shape, observation settings and the low-battery return they were trained with: averaging only makes
sense for snapshots of one lineage (one run, or a run and the runs started from its weights).
"""
from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from uav_harvest.errors import UserInputError
from uav_harvest.learning.checkpoint import PolicyInfo, load_policy
from uav_harvest.sim.maps import GridMap

#: What ``train --keep-policies`` names its snapshots (``policies/policy_<step>.safetensors``).
SNAPSHOT_NAME = re.compile(r"policy_(\d+)\.safetensors")
#: PolicyInfo fields that must agree for weights to be averaged.
_MUST_AGREE = ("map_hash", "global_shape", "local_size", "observation", "max_uavs", "max_devices", "return_reserve")


def averaged_description(averaged_from: Sequence[str]) -> str:
    """"the mean weights of 5 policies (policy_150000 ... policy_190000)" for a policy's ``averaged_from``
    (:class:`PolicyInfo`), or "" for a policy that is not a mean."""
    if not averaged_from:
        return ""
    names = [Path(name).stem for name in averaged_from]
    return f"the mean weights of {len(names)} policies ({names[0]} ... {names[-1]})"


def snapshot_files(folder: Path) -> list[Path]:
    """The ``policy_<step>.safetensors`` files of ``folder``, by step."""
    found = [(int(match.group(1)), path) for path in folder.iterdir()
             if (match := SNAPSHOT_NAME.fullmatch(path.name)) is not None]
    return [path for _, path in sorted(found)]


def scheduled_snapshots(snapshots: Sequence[Path], every: int, final_step: int) -> list[Path]:
    """The snapshots taken on a run's checkpoint schedule (steps that are multiples of ``every``) or at
    its end (``final_step``): without those an interruption wrote before the trainer stopped keeping them,
    which would weight the mean by how often a run was stopped."""
    kept = []
    for path in snapshots:
        match = SNAPSHOT_NAME.fullmatch(Path(path).name)
        if match is not None and (int(match.group(1)) % every == 0 or int(match.group(1)) == final_step):
            kept.append(path)
    return kept


def expand_policy_sources(sources: Sequence[str | Path]) -> list[Path]:
    """Policy files as given, a folder standing for its snapshots by step (e.g. ``RUN/policies``)."""
    paths: list[Path] = []
    for source in map(Path, sources):
        if source.is_dir():
            snapshots = snapshot_files(source)
            if not snapshots:
                raise UserInputError(f"{source}: a folder without policy_<step>.safetensors snapshots "
                                     "(train --keep-policies writes them into RUN/policies)")
            paths += snapshots
        else:
            paths.append(source)
    return paths


def average_policies(paths: Sequence[str | Path], grid_map: GridMap):
    """``(network, PolicyInfo)`` of the element-wise mean of the policies' weights (computed in float64)."""
    import torch  # deferred: torch

    if len(paths) < 2:
        raise UserInputError(f"averaging needs at least two policy files, got {len(paths)}")
    network, info = load_policy(paths[0], grid_map)
    totals = {name: tensor.double().clone() for name, tensor in network.state_dict().items()}
    for path in paths[1:]:
        other, other_info = load_policy(path, grid_map)
        differing = _differing(info, other_info)
        if differing:
            raise UserInputError(f"{path}: differs from {paths[0]} in {', '.join(differing)}; only policies of one "
                                 "map, network and low-battery return can be averaged")
        for name, tensor in other.state_dict().items():
            totals[name] += tensor.double()
    dtypes = {name: tensor.dtype for name, tensor in network.state_dict().items()}
    with torch.no_grad():
        network.load_state_dict({name: (total / len(paths)).to(dtypes[name]) for name, total in totals.items()})
    return network, info


def _differing(first: PolicyInfo, other: PolicyInfo) -> list[str]:
    return [name for name in _MUST_AGREE if getattr(first, name) != getattr(other, name)]
