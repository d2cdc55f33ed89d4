"""Weight averaging of policy files: the mean of the weights, of one lineage only."""
from __future__ import annotations

import pytest
import torch

from uav_harvest.errors import UserInputError
from uav_harvest.learning.averaging import average_policies, averaged_description, expand_policy_sources
from uav_harvest.learning.checkpoint import load_policy, save_policy
from uav_harvest.learning.config import ObservationConfig
from uav_harvest.learning.observation import observation_encoder
from uav_harvest.sim.maps import load_map


@pytest.fixture(scope="module")
def grid_map():
    return load_map("manhattan32")


def write_policies(folder, grid_map, seeds, return_reserve=None, observation=ObservationConfig()):
    paths = []
    for index, seed in enumerate(seeds):
        torch.manual_seed(seed)
        network = observation_encoder(grid_map, observation).network()
        path = folder / f"policy_{(index + 1) * 1000}.safetensors"
        save_policy(path, network, grid_map, observation, return_reserve)
        paths.append(path)
    return paths


def test_the_average_holds_the_mean_of_every_weight_and_the_inputs_facts(tmp_path, grid_map):
    paths = write_policies(tmp_path, grid_map, seeds=(1, 2, 3), return_reserve=1)
    network, info = average_policies(paths, grid_map)
    inputs = [load_policy(path, grid_map)[0].state_dict() for path in paths]
    for name, tensor in network.state_dict().items():
        expected = sum(weights[name].double() for weights in inputs) / 3
        torch.testing.assert_close(tensor.double(), expected, rtol=0, atol=1e-7)
        assert not torch.equal(tensor, inputs[0][name])  # it is not one of the inputs
    assert info.return_reserve == 1 and info.map_name == "manhattan32"


def test_a_folder_stands_for_its_snapshots_in_step_order(tmp_path, grid_map):
    paths = write_policies(tmp_path, grid_map, seeds=range(11))  # policy_1000 ... policy_11000
    (tmp_path / "notes.txt").write_text("not a snapshot")
    assert expand_policy_sources([tmp_path]) == paths  # 11000 after 9000: by step, not by name
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserInputError, match="empty: a folder without policy_<step>.safetensors snapshots"):
        expand_policy_sources([tmp_path / "empty"])


def test_policies_of_other_returns_maps_or_kinds_are_refused(tmp_path, grid_map):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "c").mkdir()
    plain = write_policies(tmp_path / "a", grid_map, seeds=(1,))
    returning = write_policies(tmp_path / "b", grid_map, seeds=(2,), return_reserve=1)
    with pytest.raises(UserInputError, match="differs from .* in return_reserve"):
        average_policies(plain + returning, grid_map)
    scalar = write_policies(tmp_path / "c", grid_map, seeds=(3,), observation=ObservationConfig(kind="scalar"))
    with pytest.raises(UserInputError, match="differs from .* in global_shape, local_size, observation, max_uavs"):
        average_policies(plain + scalar, grid_map)
    with pytest.raises(UserInputError, match="belongs to map 'manhattan32'|manhattan32"):
        average_policies(plain + plain, load_map("urban50"))
    with pytest.raises(UserInputError, match="at least two policy files, got 1"):
        average_policies(plain, grid_map)


def test_an_averaged_file_says_what_it_is_the_mean_of(tmp_path, grid_map):
    paths = write_policies(tmp_path, grid_map, seeds=(1, 2, 3))
    network, info = average_policies(paths, grid_map)
    assert averaged_description(info.averaged_from) == ""  # the inputs are plain policies
    save_policy(tmp_path / "mean.safetensors", network, grid_map, info.observation,
                averaged_from=tuple(str(path) for path in paths))
    _, averaged = load_policy(tmp_path / "mean.safetensors", grid_map)
    assert averaged.averaged_from == tuple(str(path) for path in paths)
    assert (
        averaged_description(averaged.averaged_from) == "the mean weights of 3 policies (policy_1000 ... policy_3000)"
    )
