"""Fly the MAVLink bar mission N times beside a CPU load and count how often it gives the simulator's result.

    .venv/bin/python scripts/mavlink_repeatability.py --runs 20 --load 2

The bar mission is ``uav-harvest mission --map manhattan32 --uavs 2 --devices 4 --seed 5 --flight-time 60
--policy greedy`` (docs/real-drones.md). It is flown once with ``--telemetry sim`` (the reference), then
``--runs`` times with ``--telemetry mavlink:emulated``, one after the other, while ``--load`` processes
spin on the CPU beside them (plain busy loops, started before the first MAVLink run and stopped after the
last). A run *matches* when it has the simulator's steps, final statuses and all-landed flag, and its
collection ratio is within ``--tolerance`` of the simulator's (never bitwise float equality). One line
per run, then a summary line ``M/N runs gave the simulator's result``; ``--json PATH`` writes every run.
Exit code 0 when every run matched, 1 otherwise.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

BAR_MISSION = ("--map", "manhattan32", "--uavs", "2", "--devices", "4", "--seed", "5", "--flight-time", "60",
               "--policy", "greedy")
COMPARED_EXACTLY = ("steps", "final_status", "all_landed")


@dataclass(frozen=True)
class Run:
    index: int
    wall_s: float
    exit_code: int
    steps: int | None
    collection_ratio: float | None
    all_landed: bool | None
    final_status: list[str] | None
    matches: bool
    why: str  # what differs from the simulator's result ('' when it matches)
    stderr_tail: str  # the mission's last lines on stderr when it differs ('' when it matches)


def fly(telemetry: str, bag_dir: Path, timeout_s: float) -> tuple[int, dict | None, float, str]:
    """(exit code, the mission's --json report or None, wall seconds, its stderr) of one bar mission."""
    command = [sys.executable, "-m", "uav_harvest.cli", "mission", *BAR_MISSION, "--telemetry", telemetry,
               "--bag", str(bag_dir), "--json"]
    started = time.monotonic()
    try:
        result = subprocess.run(command, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired as error:
        stderr = error.stderr.decode(errors="replace") if isinstance(error.stderr, bytes) else (error.stderr or "")
        return 124, None, time.monotonic() - started, stderr
    wall_s = time.monotonic() - started
    try:
        report = json.loads(result.stdout) if result.returncode == 0 else None
    except json.JSONDecodeError:
        report = None
    return result.returncode, report, wall_s, result.stderr


def difference(report: dict | None, reference: dict, tolerance: float) -> str:
    if report is None:
        return "no report"
    for key in COMPARED_EXACTLY:
        if report[key] != reference[key]:
            return f"{key} {report[key]!r} != {reference[key]!r}"
    if abs(float(report["collection_ratio"]) - float(reference["collection_ratio"])) > tolerance:
        return f"collection_ratio {report['collection_ratio']:.6f} != {reference['collection_ratio']:.6f}"
    return ""


def spin(stop_at: float) -> None:
    """One CPU load process: a busy loop until ``stop_at`` (time.time()) or until it is terminated."""
    value = 0
    while time.time() < stop_at:
        value = (value * 1103515245 + 12345) % 2147483648


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=20, help="MAVLink missions to fly")
    parser.add_argument("--load", type=int, default=2, help="busy-loop processes beside the missions (0: none)")
    parser.add_argument("--tolerance", type=float, default=1e-6, help="allowed collection-ratio difference")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds one mission may take")
    parser.add_argument("--json", type=Path, default=None, help="write every run's result here")
    args = parser.parse_args(argv)
    if args.runs < 1 or args.load < 0:
        parser.error("--runs must be >= 1 and --load >= 0")

    with tempfile.TemporaryDirectory(prefix="mavlink-repeatability-") as scratch:
        code, reference, _, _ = fly("sim", Path(scratch) / "sim", args.timeout)
        if reference is None:
            print(f"the simulated bar mission failed (exit code {code})", file=sys.stderr)
            return 2
        print(f"simulator: steps {reference['steps']}, collection ratio {reference['collection_ratio']:.6f}, "
              f"all landed {reference['all_landed']}", flush=True)
        load = [multiprocessing.Process(target=spin, args=(time.time() + 24 * 3600.0,), daemon=True)
                for _ in range(args.load)]
        for process in load:
            process.start()
        runs: list[Run] = []
        try:
            for index in range(args.runs):
                code, report, wall_s, stderr = fly("mavlink:emulated", Path(scratch) / f"run{index}", args.timeout)
                why = difference(report, reference, args.tolerance) if code == 0 else f"exit code {code}"
                run = Run(index, round(wall_s, 1), code, None if report is None else report["steps"],
                          None if report is None else report["collection_ratio"],
                          None if report is None else report["all_landed"],
                          None if report is None else report["final_status"], why == "", why,
                          "" if why == "" else "\n".join(stderr.strip().splitlines()[-40:]))
                runs.append(run)
                print(f"run {index + 1:2d}/{args.runs}: {'matches' if run.matches else 'DIFFERS: ' + why} "
                      f"(steps {run.steps}, collection ratio {run.collection_ratio}, {run.wall_s:.0f} s)", flush=True)
                if not run.matches:
                    print("    " + run.stderr_tail.replace("\n", "\n    "), flush=True)
        finally:
            for process in load:
                process.terminate()
            for process in load:
                process.join(timeout=5.0)
    matched = sum(run.matches for run in runs)
    print(f"{matched}/{len(runs)} runs gave the simulator's result beside {args.load} busy-loop process(es)")
    if args.json is not None:
        args.json.write_text(json.dumps({"reference": {k: reference[k] for k in (*COMPARED_EXACTLY,
                                                                                 "collection_ratio")},
                                         "load_processes": args.load, "runs": [asdict(run) for run in runs]},
                                        indent=2))
    return 0 if matched == len(runs) else 1


if __name__ == "__main__":
    raise SystemExit(main())
