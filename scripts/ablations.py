#!/usr/bin/env python3
"""Run the landing ablations (docs/experiments/2026-12-landing-ablations.md): every arm of
config/ablations/ fine-tunes the same starting policy for the same number of mission steps from the
same seed, then its last weights fly held scenarios that training never saw, three ways:

* the paper's setting: no low-battery return (landing and cral),
* the product's default: the return with 1 spare step (cral),
* agreement with greedy, on the states greedy flies into.

Each arm's run folder is RUNS/<arm> (resumed with --resume when it exists); its small logs go to
LOGS/<arm>/ (run_log.jsonl, evaluations.jsonl, run.json from ``train --logs-dest``, held.json from
here); `uav-harvest report --ablation-logs LOGS` makes the table. Usage:

    scripts/ablations.py --runs runs/ablations --logs docs/experiments/logs/ablations [--arms a,b] [--steps N]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ARMS_DIR = ROOT / "config" / "ablations"
DEFAULT_ARMS = ("control", "no-return", "teaching-blocker", "battery-inputs", "greedy-labels", "discount-099")
#: Rows without training: the starting policy itself, and the greedy baseline.
REFERENCES = ("start", "greedy")
HELD_SEED = 100_000  # the held scenarios: evaluation seeds 100,000 + e (training draws SeedSequence seeds)


def uav_harvest(*args: str) -> subprocess.CompletedProcess:
    command = [str(Path(sys.executable).parent / "uav-harvest"), *args]
    print("+", " ".join(command), flush=True)
    return subprocess.run(command, check=True, text=True, stdout=subprocess.PIPE)


def train_arm(arm: str, args: argparse.Namespace) -> Path:
    out = Path(args.runs) / arm
    logs = Path(args.logs) / arm
    common = ["--steps", str(args.steps), "--threads", str(args.threads), "--quiet", "--no-tensorboard",
              "--logs-dest", str(logs)]
    if (out / "checkpoint_last.pt").exists():
        uav_harvest("train", "--map", args.map, "--out", str(out), "--resume", *common)
    else:
        uav_harvest("train", "--map", args.map, "--out", str(out), "--config", str(ARMS_DIR / f"{arm}.yaml"),
                    "--seed", str(args.seed), "--init-from", args.init_from, *common)
    return out


def held_results(policy: str, args: argparse.Namespace) -> dict:
    evaluate = ["evaluate", "--map", args.map, "--policy", policy, "--episodes", str(args.episodes),
                "--seed", str(HELD_SEED), "--json", "--quiet", "--threads", str(args.threads)]
    results = {}
    for setting, reserve in (("paper", "-1"), ("return", "1")):
        results[setting] = json.loads(uav_harvest(*evaluate, "--return-reserve", reserve).stdout)
    agreement = ["evaluate", "--map", args.map, "--policy", policy, "--agreement-with", "greedy",
                 "--episodes", str(args.agreement_episodes), "--seed", str(HELD_SEED), "--json", "--quiet"]
    results["agreement"] = json.loads(uav_harvest(*agreement).stdout)
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", default="runs/ablations", help="folder of the arms' run folders")
    parser.add_argument("--logs", default="docs/experiments/logs/ablations", help="folder of the small logs")
    parser.add_argument("--arms", default=",".join(DEFAULT_ARMS),
                        help="comma-separated arms (config/ablations/), or start / greedy for the reference rows")
    parser.add_argument("--map", default="manhattan32")
    parser.add_argument("--init-from", default="uav_harvest/policy/shipped/manhattan32.safetensors",
                        help="the starting weights of every arm")
    parser.add_argument("--steps", type=int, default=20_000, help="mission steps per arm (the same budget)")
    parser.add_argument("--seed", type=int, default=1, help="run seed of every arm")
    parser.add_argument("--episodes", type=int, default=300, help="held scenarios per setting")
    parser.add_argument("--agreement-episodes", type=int, default=60)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    for arm in [a for a in args.arms.split(",") if a]:
        if arm in REFERENCES:  # no training: the starting weights themselves, or greedy
            policy = args.init_from if arm == "start" else arm
        else:
            policy = str(train_arm(arm, args) / "policy_last.safetensors")
        held = held_results(policy, args)
        held.update({"arm": arm, "steps": args.steps, "seed": args.seed, "init_from": args.init_from,
                     "held_seed": HELD_SEED, "episodes": args.episodes})
        logs = Path(args.logs) / arm
        logs.mkdir(parents=True, exist_ok=True)
        (logs / "held.json").write_text(json.dumps(held, indent=1) + "\n")
        paper, homed = held["paper"], held["return"]
        print(f"{arm}: landing {paper['successful_landing']:.1%} and cral {paper['cral']:.1%} without the return, "
              f"cral {homed['cral']:.1%} with it", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
