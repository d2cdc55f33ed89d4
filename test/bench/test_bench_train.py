"""``uav-harvest bench train`` runs tiny and reports its keys (no timing assertions)."""
from __future__ import annotations

import json

import torch

from uav_harvest.cli import main


def test_bench_train_json_keys(capsys):
    threads = torch.get_num_threads()
    try:
        code = main(["bench", "train", "--json", "--iterations", "2", "--warmup", "1", "--prefill", "200",
                     "--batch-size", "8", "--threads", "1"])
    finally:
        torch.set_num_threads(threads)
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    for key in ("updates_per_s", "loop_steps_per_s", "loop_ratio", "update_cpu_ms"):
        assert report[key] > 0
    assert report["loop_ratio"] == report["loop_steps_per_s"] / report["updates_per_s"]
    assert report["prefill_transitions"] == 200 and report["map"] == "manhattan32"
    assert set(report["loop_ms_per_step"]) >= {"act", "env", "replay", "sample", "update"}
    assert report["adam_fused_ms"] > 0 and report["adam_loop_ms"] > 0
    assert report["adam_speedup"] == report["adam_loop_ms"] / report["adam_fused_ms"]


def test_bench_train_refuses_bad_sizes(capsys):
    assert main(["bench", "train", "--iterations", "0"]) == 2
    assert "--iterations must be at least 1" in capsys.readouterr().err
