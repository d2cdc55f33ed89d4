"""The shipped policies (the CI bar): on 100 seeded scenarios each, flying the product's defaults (the
low-battery return it was trained with), reaches the paper's Table 3 collection ratio and landed
(87.5 % manhattan32, 81.1 % urban50) and lands at least 98 % of the time; its metadata describes the
file. Skipped, saying so, while no policy ships for a map."""
from __future__ import annotations

import pytest

from uav_harvest.evaluation.montecarlo import evaluate_policy
from uav_harvest.policy import (
    MAX_SHIPPED_BYTES,
    flown_return_reserve,
    load_policy_spec,
    shipped_policy_metadata,
    shipped_policy_path,
)
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.world import WorldConfig

EPISODES, SEED = 100, 12_345
#: The paper's Table 3: collection ratio and landed of its DDQN on 1000 scenarios.
PAPER_CRAL = {"manhattan32": 0.875, "urban50": 0.811}


@pytest.mark.parametrize("map_name", ["manhattan32", "urban50"])
def test_the_shipped_policy_reaches_the_papers_table_3_and_lands(map_name):
    grid_map = load_map(map_name)
    path = shipped_policy_path(grid_map)
    if path is None:
        pytest.skip(f"no policy is shipped for {map_name} yet (missions fly greedy, and say so)")
    assert path.stat().st_size <= MAX_SHIPPED_BYTES
    metadata = shipped_policy_metadata(grid_map)
    assert metadata is not None and metadata["map_hash"] == grid_map.content_hash
    assert metadata["size_bytes"] == path.stat().st_size
    policy = load_policy_spec(str(path), grid_map)
    reserve = flown_return_reserve(policy, None)
    assert metadata.get("return_reserve") == reserve
    ours = evaluate_policy(grid_map, policy, EPISODES, seed=SEED,
                           world_config=WorldConfig(return_reserve=reserve)).summary()
    assert ours["successful_landing"] >= 0.98, ours
    assert ours["cral"] >= PAPER_CRAL[map_name], ours


def test_the_commands_name_the_shipped_file_and_its_evaluated_numbers(monkeypatch, tmp_path):
    import json

    from uav_harvest.evaluation.shipping import shipped_summary
    from uav_harvest.policy import shipped

    grid_map = load_map("manhattan32")
    monkeypatch.setattr(shipped, "shipped_policies_folder", lambda: tmp_path)
    assert shipped_summary(grid_map) is None
    (tmp_path / "manhattan32.safetensors").write_bytes(b"weights")
    evaluation = {"episodes": 1000, "seed": 0, "cral": 0.9012, "successful_landing": 0.998, "return_reserve": 1}
    (tmp_path / "manhattan32.json").write_text(json.dumps({"evaluation": evaluation,
                                                           "greedy_evaluation": {"cral": 0.945}}))
    line = shipped_summary(grid_map)
    assert str(tmp_path / "manhattan32.safetensors") in line
    assert "90.1 %" in line and "99.8 %" in line and "1000 scenarios" in line and "greedy 94.5 %" in line
    assert "low-battery return (1)" in line
