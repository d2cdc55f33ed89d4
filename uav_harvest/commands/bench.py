"""``uav-harvest bench NAME``: benchmarks that print numbers and ratios (never timed tests).

Each benchmark is a module under ``uav_harvest.bench`` with ``register(subparsers)``.
"""
from __future__ import annotations

import argparse
import importlib

BENCHMARKS = ("sim", "train", "policy", "mission")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "bench",
        help="measure speed (simulator, training, policy latency, mission graph)",
        description="Benchmarks: each prints its numbers (and ratios measured in the same run); --json for machines.",
    )
    bench_subparsers = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name in BENCHMARKS:
        try:
            module = importlib.import_module(f"uav_harvest.bench.{name}")
        except ModuleNotFoundError as error:
            if error.name == f"uav_harvest.bench.{name}":
                continue
            raise
        module.register(bench_subparsers)
