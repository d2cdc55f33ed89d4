"""``model ship``: make a trained policy its map's default, with its and greedy's evaluated numbers.
"""
from __future__ import annotations

import datetime
import json
from pathlib import Path

import uav_harvest
from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.montecarlo import evaluate_policy
from uav_harvest.files import atomic_write
from uav_harvest.learning.run_files import CHECKPOINT_BEST, CHECKPOINT_LAST
from uav_harvest.policy import (
    MAX_SHIPPED_BYTES,
    DqnPolicy,
    Policy,
    baseline_policy,
    load_policy_file,
    load_policy_spec,
    shipped_policies_folder,
    shipped_policy_metadata,
    shipped_policy_path,
)
from uav_harvest.policy.onnx_file import export_onnx_policy
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.world import WorldConfig


def ship_policy(source: str | Path, map_name: str, *, episodes: int = 1000, seed: int = 0, dest: Path | None = None,
                progress: bool = False, command: str = "", recipe: dict | None = None) -> dict:
    """Copy a trained policy to ``<dest>/<map>.safetensors`` with a ``<map>.json`` of what it is and how it
    flies (its and greedy's Monte Carlo results on the same seeded scenarios) and its float32 ONNX export
    ``<map>.onnx`` (SHA-256 in the record's ``onnx``); returns the metadata.

    A policy trained with the low-battery return (its file, else its run's checkpoint, says so) is shipped
    with that reserve recorded and evaluated flying with it; greedy flies as in the paper's Table 3."""

    from uav_harvest.learning.checkpoint import load_checkpoint, save_policy  # deferred: torch

    grid_map = load_map(map_name)
    source = Path(source)
    policy = load_policy_spec(str(source), grid_map)
    if not isinstance(policy, DqnPolicy):
        raise UserInputError(f"{source}: a baseline cannot be shipped, only a trained policy")
    training: dict = {}
    averaged_from = policy.info.averaged_from if policy.info is not None else ()
    run = source if source.is_dir() else source.parent
    # The checkpoint saved with the shipped weights: the source itself, or its best / last sibling. Mean
    # weights (model average) have none: they record the files they are the mean of instead.
    names = (() if averaged_from else (source.name,) if source.suffix == ".pt" else
             (CHECKPOINT_LAST, CHECKPOINT_BEST) if "last" in source.name else
             (CHECKPOINT_BEST, CHECKPOINT_LAST))
    if averaged_from:
        training = {"averaged_from": list(averaged_from)}
        # The run the snapshots came from, as it stood when the last of them was taken or later.
        last_run = Path(averaged_from[-1]).parent.parent
        if (last_run / CHECKPOINT_LAST).is_file():
            checkpoint = load_checkpoint(last_run / CHECKPOINT_LAST, grid_map)
            training |= {"run": str(last_run), "checkpoint": CHECKPOINT_LAST, "steps": checkpoint.step,
                         "updates": int(checkpoint.agent["updates"]), "config": checkpoint.config.to_dict()}
    for name in names:
        if (run / name).is_file():
            checkpoint = load_checkpoint(run / name, grid_map)
            training = {"checkpoint": name, "steps": checkpoint.step, "updates": int(checkpoint.agent["updates"]),
                        "config": checkpoint.config.to_dict()}
            break
    # Policy files written before they recorded the return: the run's learning config says it.
    return_reserve = policy.return_reserve
    if return_reserve is None:
        return_reserve = (training.get("config") or {}).get("return_reserve")
    dest = Path(dest) if dest is not None else shipped_policies_folder()
    target = dest / f"{grid_map.name}.safetensors"
    dest.mkdir(parents=True, exist_ok=True)
    save_policy(target, policy.network, grid_map, policy.builder.config, return_reserve, averaged_from)
    size = target.stat().st_size
    if size > MAX_SHIPPED_BYTES:
        target.unlink()
        raise UserInputError(
            f"{source}: the policy file is {size / 1e6:.1f} MB, over the {MAX_SHIPPED_BYTES / 1e6:.0f} MB "
            "a shipped policy may take"
        )
    results = {}
    flown: tuple[tuple[Policy, int | None], ...] = (
        (load_policy_file(target, grid_map), return_reserve), (baseline_policy("greedy", grid_map), None)
    )
    for label, (candidate, reserve) in zip(("evaluation", "greedy_evaluation"), flown):
        summary = evaluate_policy(
            grid_map,
            candidate,
            episodes,
            seed=seed,
            progress=progress,
            world_config=WorldConfig(return_reserve=reserve),
            description=f"{label.split('_')[0]} ({episodes} scenarios)",
        ).summary()
        results[label] = {
            key: summary[key] for key in ("episodes", "successful_landing", "collection_ratio", "cral", "ci95")
        } | {"seed": seed, "return_reserve": reserve}
    metadata = {
        "map": grid_map.name,
        "map_hash": grid_map.content_hash,
        "file": str(target),
        "size_bytes": size,
        "source": str(source),
        "training": training,
        "return_reserve": return_reserve,
        **results,
        "package_version": uav_harvest.__version__,
        "shipped_at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": command,
    }
    if recipe is not None:
        metadata["recipe"] = recipe
    text = json.dumps(metadata, indent=2, sort_keys=True) + "\n"
    atomic_write(dest / f"{grid_map.name}.json", text)
    # The float32 ONNX export beside it (what a torch-free policy node flies), its hash in the record.
    export_onnx_policy(target)
    return json.loads((dest / f"{grid_map.name}.json").read_text())


def shipped_summary(grid_map) -> str | None:
    """One line naming the map's shipped policy file and its evaluated numbers (from its ``<map>.json``),
    e.g. for the output of ``mission`` and ``evaluate``; None when no policy ships for the map."""
    path = shipped_policy_path(grid_map)
    if path is None:
        return None
    metadata = shipped_policy_metadata(grid_map) or {}
    ours, greedy = metadata.get("evaluation"), metadata.get("greedy_evaluation")
    if not ours:
        return f"shipped policy {path}"
    line = (f"shipped policy {path}: collection ratio and landed {100 * ours['cral']:.1f} %, landing "
            f"{100 * ours['successful_landing']:.1f} % on {ours['episodes']} scenarios from seed {ours['seed']}")
    if ours.get("return_reserve") is not None:
        line += f" with the low-battery return ({ours['return_reserve']})"
    if greedy:
        line += f"; greedy {100 * greedy['cral']:.1f} %"
    return line
