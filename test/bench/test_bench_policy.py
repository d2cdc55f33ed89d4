"""``uav-harvest bench policy`` runs and reports its keys (no timing assertions)."""
from __future__ import annotations

import json

from uav_harvest.cli import main
from uav_harvest.policy.onnx_runtime import (
    DEFAULT_PRECISION,
    MIN_ACTION_AGREEMENT,
    PRECISIONS,
    cpu_features,
    int8_reduce_range,
)


def test_policy_bench_json_keys(capsys):
    code = main(["bench", "policy", "--json", "--iterations", "20", "--warmup", "2", "--footprint-decisions", "0",
                 "--swap-versions", "0"])
    out = capsys.readouterr().out
    assert code == 0
    report = json.loads(out)
    for key in ("p50_ms", "p99_ms", "observation_p50_ms", "total_p99_ms", "eager_p50_ms", "fp32_p99_ms",
                "int8_p99_ms", "int8_first_p50_ms", "int8_first_p99_ms", "int8_block_p99_ms",
                "fp32_speedup_vs_eager_p50", "int8_speedup_vs_eager_p99", "int8_first_speedup_vs_eager_p50",
                "int8_first_speedup_vs_fp32_p99"):
        assert report[key] > 0
    assert report["p99_ms"] >= report["p50_ms"] and report["torch_threads"] == 1 and report["threads"] == 1
    # Loaded as a policy node loads it: checked, the headline in the precision that is in use.
    assert report["precision"] == DEFAULT_PRECISION == "int8_block" and report["precision_in_use"] in PRECISIONS
    assert report["p99_ms"] == report[f"{report['precision_in_use']}_p99_ms"]
    assert 0.0 <= report["probe_agreement"] <= 1.0 and report["probe_decisions"] > 0
    assert report["min_action_agreement"] == MIN_ACTION_AGREEMENT
    assert (report["precision_in_use"] == "int8_block") == (report["probe_agreement"] >= MIN_ACTION_AGREEMENT)
    features = cpu_features()
    isa = (report["cpu_avx2"], report["cpu_avx512"], report["cpu_vnni"])
    assert isa == (features.avx2, features.avx512, features.vnni)
    assert report["cpu_features"] == features.describe() and report["int8_reduce_range"] == int8_reduce_range()
    assert report["runtime"] == "onnxruntime"
    assert report["fp32_action_agreement"] >= 0.99  # float32 rounding flips at most an exact tie
    assert 0.9 <= report["int8_action_agreement"] <= 1.0
    # Float32 later layers: few flips. On an AVX2 CPU without VNNI (7-bit weights) the shipped manhattan32 policy
    # can stay under the node's bar; the probe then keeps the node in float32 (precision_in_use, as printed here).
    assert 0.95 <= report["int8_first_action_agreement"] <= 1.0
    assert 0.95 <= report["int8_block_action_agreement"] <= 1.0
    assert "node_rss_mb" not in report and "swap_rss_growth_mb" not in report  # both skipped (0)
    assert report["drone_install_mb"] > 0 and report["torch_install_mb"] > report["drone_install_mb"]
    assert "torch" not in report["drone_distributions"] and "onnxruntime" in report["drone_distributions"]


def test_policy_bench_measures_the_torch_free_policy_against_the_torch_path(capsys):
    """The footprint keys: a torch-free policy process (torch refused in it) and today's torch path, both deciding
    with the shipped policy, and one policy swapping versions in (no thresholds: sizes and times of this machine)."""
    code = main(["bench", "policy", "--json", "--iterations", "5", "--warmup", "0", "--footprint-decisions", "30",
                 "--swap-versions", "12"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0
    assert report["node_torch_loaded"] is False and report["torch_node_torch_loaded"] is True
    for prefix in ("node", "torch_node"):
        assert report[f"{prefix}_rss_mb"] > 0 and report[f"{prefix}_peak_rss_mb"] >= report[f"{prefix}_rss_mb"]
        assert report[f"{prefix}_first_decision_s"] > 0
        assert 0 < report[f"{prefix}_decision_p50_ms"] <= report[f"{prefix}_decision_p99_ms"]
        assert report[f"{prefix}_precision_in_use"] in PRECISIONS
    assert report["node_decisions"] == 30 and report["target_node_rss_mb"] == 150
    assert report["swap_versions"] == 12 and report["swap_warmup_versions"] == 6
    assert report["swap_rss_final_mb"] > 0 and report["swap_seconds_per_version"] > 0
    assert report["meets_swap_growth_target"] == (report["swap_rss_growth_mb"] <= 5)


def test_policy_bench_headline_follows_the_precision(capsys):
    code = main(["bench", "policy", "--json", "--iterations", "5", "--warmup", "0", "--precision", "fp32",
                 "--footprint-decisions", "0", "--swap-versions", "0"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["precision"] == "fp32" and report["p99_ms"] == report["fp32_p99_ms"]
    assert report["precision_in_use"] == "fp32" and report["probe_agreement"] is None  # the reference: no check


def test_policy_bench_text_names_the_cpu_and_the_precision_in_use(capsys):
    assert main(["bench", "policy", "--iterations", "5", "--warmup", "0", "--footprint-decisions", "0",
                 "--swap-versions", "0"]) == 0
    out = capsys.readouterr().out
    assert f"CPU: {cpu_features().describe()}" in out
    assert "loaded as a policy node: precision " in out and "probe decisions" in out


def test_policy_bench_refuses_zero_iterations(capsys):
    assert main(["bench", "policy", "--iterations", "0"]) == 2
    assert "--iterations" in capsys.readouterr().err
