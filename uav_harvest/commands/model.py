"""``uav-harvest model``: facts about the Q-network (parameters, inference FLOPs of the paper's Table 2),
``model ship``: make a trained policy the package's default for its map, ``model onnx``: its float32 ONNX
export (what a torch-free policy node flies), and ``model average``: one policy from the mean weights of
several."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from uav_harvest.commands.arguments import positive
from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.shipping import ship_policy
from uav_harvest.learning.facts import FLOP_NOTE, VARIANT_LABELS, model_info
from uav_harvest.policy.onnx_file import export_onnx_policy, file_sha256
from uav_harvest.sim.maps import load_map

MAP_HELP = "a bundled map name (manhattan32, urban50) or a .yaml, .txt or .png map file"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "model",
        help="Q-network facts, shipping a trained policy, averaging policies",
        description="Facts about the DDQN Q-network of a map (info), making a trained policy the default of its "
                    "map (ship), and averaging the weights of policy snapshots (average).",
    )
    model_subparsers = parser.add_subparsers(dest="model_command", metavar="ACTION", required=True)
    info = model_subparsers.add_parser(
        "info",
        help="trainable parameters and inference MFLOPs of the three map-processing variants",
        description=(
            "Print the Q-network's trainable parameters for MAP and the MFLOPs of one inference for the "
            "paper's three map-processing variants (Table 2): no processing, centering only, and centering "
            "with global-local maps (the network used). The paper's numbers are shown beside ours. "
            + FLOP_NOTE
        ),
    )
    info.add_argument("--map", default="manhattan32", help=MAP_HELP + " (default: %(default)s)")
    info.add_argument("--json", action="store_true", help="print exactly one JSON object")
    info.set_defaults(func=run_info)

    ship = model_subparsers.add_parser(
        "ship",
        help="make a trained policy the default of its map (uav_harvest/policy/shipped/<map>.safetensors + .json)",
        description=(
            "Evaluate the policy of a training run (its policy_best.safetensors, or a given policy file) and "
            "the greedy baseline on the same --episodes seeded scenarios, then copy the policy to "
            "uav_harvest/policy/shipped/<map>.safetensors with a <map>.json beside it: map hash, training steps and "
            "updates, learning config, both evaluations, file size, command. `uav-harvest mission`, "
            "`uav-harvest evaluate` and the policy node then fly it by default. A policy trained with the "
            "low-battery return (its file, else its run's learning config, says so) is shipped with that "
            "return_reserve recorded, evaluated flying with it and flown with it by default; greedy flies "
            "without it, as in the paper. Files over 10 MB are refused."
        ),
    )
    ship.add_argument("source", help="training run folder or policy file (.safetensors / .pt)")
    ship.add_argument("--map", required=True, help=MAP_HELP)
    ship.add_argument("--episodes", type=int, default=1000, help="evaluation scenarios (default: %(default)s)")
    ship.add_argument("--seed", type=int, default=0, help="first scenario seed (default: %(default)s)")
    ship.add_argument("--dest", help="folder to ship into (default: the package's uav_harvest/policy/shipped)")
    ship.add_argument("--json", action="store_true", help="print the metadata as one JSON object")
    ship.set_defaults(func=run_ship)

    onnx = model_subparsers.add_parser(
        "onnx",
        help="export a policy file to ONNX (float32), what a torch-free policy node flies",
        description=(
            "Write the float32 ONNX export of a .safetensors policy file, by default beside it as <stem>.onnx, "
            "with the policy file's metadata (map hash, observation config, low-battery return) and its SHA-256 "
            "in the model's metadata: the policy node (kind dqn) loads it with ONNX Runtime and never imports "
            "torch, and refuses an ONNX file exported from other weights than the .safetensors beside it. A "
            "shipping record <stem>.json beside the file (model ship) gets the ONNX file's SHA-256 (key onnx)."
        ),
    )
    onnx.add_argument("source", help="policy file (.safetensors)")
    onnx.add_argument("--out", help="ONNX file to write (default: beside the source, <stem>.onnx)")
    onnx.add_argument("--json", action="store_true", help="print one JSON object (source, out, sha256, bytes)")
    onnx.set_defaults(func=run_onnx)

    average = model_subparsers.add_parser(
        "average",
        help="one policy file whose weights are the mean of several (stochastic weight averaging)",
        description=(
            "Average the weights of policy files of one lineage (the snapshots of a run trained with "
            "--keep-policies, or a run and the runs started from its weights) into one policy file: stochastic "
            "weight averaging (Izmailov et al. 2018). The mean of snapshots taken along a run lies nearer the "
            "centre of the weights they wander among; evaluate it against the last one before using it "
            "(`uav-harvest evaluate --policy OUT --seed 500000`). The files must share map, network, "
            "observation settings and low-battery return; the result records the same."
        ),
    )
    average.add_argument("sources", nargs="+", metavar="POLICY",
                         help="policy files (.safetensors), or a folder standing for its policy_<step>.safetensors "
                              "snapshots in step order (e.g. RUN/policies)")
    average.add_argument("--map", required=True, help=MAP_HELP)
    average.add_argument("--out", required=True, help="policy file to write (.safetensors)")
    average.add_argument("--last", type=positive, metavar="K",
                         help="average only the last K of the files (after folders are expanded), e.g. the last "
                              "snapshots of a run")
    average.add_argument("--json", action="store_true", help="print one JSON object (inputs, output)")
    average.set_defaults(func=run_average)


def format_info(info: dict) -> str:
    lines = [
        f"map            {info['map']} (global pool {info['global_pool']} -> {info['global_shape'][0]} x "
        f"{info['global_shape'][1]}, local {info['local_size']} x {info['local_size']})",
        f"parameters     {info['parameters']:,} (trainable, centering + global-local)",
        "",
        f"{'inference MFLOPs':<40}{'ours':>10}{'paper':>10}{'parameters':>14}",
    ]
    paper = info["paper_mflops"] or {}
    for name, label in VARIANT_LABELS.items():
        paper_value = f"{paper[name]:g}" if name in paper else "-"
        lines.append(f"{label:<40}{info['mflops'][name]:>10.2f}{paper_value:>10}"
                     f"{info['parameters_by_variant'][name]:>14,}")
    lines += ["", info["flop_convention"]]
    return "\n".join(lines)


def run_info(args: argparse.Namespace) -> int:
    info = model_info(args.map)
    print(json.dumps(info, sort_keys=True) if args.json else format_info(info))
    return 0


def run_ship(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise UserInputError(f"--episodes must be >= 1, got {args.episodes}")

    metadata = ship_policy(args.source, args.map, episodes=args.episodes, seed=args.seed,
                           dest=Path(args.dest) if args.dest else None, progress=not args.json,
                           command="uav-harvest " + " ".join(sys.argv[1:]))
    if args.json:
        print(json.dumps(metadata, sort_keys=True))
    else:
        ours, greedy = metadata["evaluation"], metadata["greedy_evaluation"]
        print(f"shipped {metadata['file']} ({metadata['size_bytes'] / 1e6:.1f} MB) for {metadata['map']}")
        for label, result in (("policy", ours), ("greedy", greedy)):
            flown = "" if result["return_reserve"] is None else f", low-battery return {result['return_reserve']}"
            print(f"  {label:<7} landing {100 * result['successful_landing']:.1f} %  collection ratio "
                  f"{100 * result['collection_ratio']:.1f} %  and landed {100 * result['cral']:.1f} % "
                  f"({result['episodes']} scenarios, seed {result['seed']}{flown})")
    return 0


def run_onnx(args: argparse.Namespace) -> int:
    out = export_onnx_policy(args.source, args.out)
    result = {"source": str(args.source), "out": str(out), "sha256": file_sha256(out), "bytes": out.stat().st_size}
    if args.json:
        print(json.dumps(result, sort_keys=True))
    else:
        print(f"wrote {out} ({result['bytes'] / 1e6:.1f} MB, float32, SHA-256 {result['sha256'][:12]}) "
              f"from {args.source}")
    return 0


def run_average(args: argparse.Namespace) -> int:
    from uav_harvest.learning.averaging import average_policies, expand_policy_sources  # deferred: torch
    from uav_harvest.learning.checkpoint import save_policy  # deferred: torch

    grid_map = load_map(args.map)
    paths = expand_policy_sources(args.sources)
    if args.last is not None:
        paths = paths[-args.last:]
    out = Path(args.out)
    if out.suffix != ".safetensors":
        raise UserInputError(f"--out {out}: a policy file ends in .safetensors")
    if any(out.resolve() == path.resolve() for path in paths):
        raise UserInputError(f"--out {out}: is one of the averaged files; write the mean elsewhere")
    network, info = average_policies(paths, grid_map)
    save_policy(out, network, grid_map, info.observation, info.return_reserve,
                averaged_from=tuple(str(path) for path in paths))
    if args.json:
        print(json.dumps({"map": grid_map.name, "averaged": [str(path) for path in paths], "out": str(out),
                          "return_reserve": info.return_reserve}))
    else:
        print(f"averaged {len(paths)} policies of {grid_map.name} ({paths[0].name} ... {paths[-1].name}) -> {out}")
    return 0
