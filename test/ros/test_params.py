"""Parameter tables, params-file validation, and a node refusing an unknown parameter (real process)."""
from __future__ import annotations

from pathlib import Path

import pytest

from uav_harvest.errors import UserInputError
from uav_harvest.ros import params
from uav_harvest.ros.params import NODE_PARAMETERS, ParamSpec, load_params_file, node_parameters_from_file

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["manhattan32", "urban50"])
def test_bundled_params_files_are_valid_and_name_their_map(name):
    path = params.config_path(name)
    assert path == REPO / "config" / f"{name}.yaml" or path.name == f"{name}.yaml"
    sections = load_params_file(path)
    assert {params.section_node(key) for key in sections} == {"world_sim", "safety_controller", "policy", "recorder",
                                                              "telemetry_bridge", "fake_vehicle"}
    world = node_parameters_from_file(path, "world_sim")
    assert world["map"] == name
    # Every parameter of the tables appears in the file with a value of the right type.
    for node in ("world_sim", "safety_controller", "policy", "recorder"):
        given = node_parameters_from_file(path, node)
        assert set(given) == {spec.name for spec in NODE_PARAMETERS[node]}


def test_unknown_config_is_refused_with_the_bundled_list():
    with pytest.raises(UserInputError, match="manhattan32"):
        params.config_path("atlantis")


@pytest.mark.parametrize("key, node", [("/**/world_sim", "world_sim"), ("world_sim", "world_sim"),
                                       ("/uav3/policy", "policy"), ("/**", None), ("/a/**/b", "b"),
                                       ("/bad name", ""), ("/uav-1/policy", "")])
def test_section_keys(key, node):
    assert params.section_node(key) == node


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "params.yaml"
    path.write_text(text)
    return path


def test_unknown_parameter_lists_the_valid_ones(tmp_path):
    path = write(tmp_path, "/**/world_sim:\n  ros__parameters:\n    sede: 3\n")
    with pytest.raises(UserInputError) as error:
        load_params_file(path)
    message = str(error.value)
    assert "'sede'" in message and "world_sim" in message and str(path) in message
    for spec in NODE_PARAMETERS["world_sim"]:
        assert spec.name in message


def test_wrong_type_and_choice_and_bound_are_refused(tmp_path):
    cases = {"rate_hz: fast": "expected a double", "mode: sometimes": "not one of lockstep, realtime",
             "rate_hz: 0": "must be > 0", "uavs: -2": "must be >= 0", "autostart: 1": "expected a bool"}
    for line, message in cases.items():
        path = write(tmp_path, f"/**/world_sim:\n  ros__parameters:\n    {line}\n")
        with pytest.raises(UserInputError, match=message):
            load_params_file(path)


def test_unknown_node_section_and_shape_errors(tmp_path):
    with pytest.raises(UserInputError, match="names no node"):
        load_params_file(write(tmp_path, "/**/navigator:\n  ros__parameters: {a: 1}\n"))
    with pytest.raises(UserInputError, match="ros__parameters"):
        load_params_file(write(tmp_path, "/**/policy:\n  kind: random\n"))
    with pytest.raises(UserInputError, match="invalid YAML"):
        load_params_file(write(tmp_path, "/**/policy: [\n"))
    with pytest.raises(UserInputError, match="not found"):
        load_params_file(tmp_path / "missing.yaml")


def test_wildcard_section_must_suit_every_node(tmp_path):
    with pytest.raises(UserInputError, match="unknown parameter 'timeout_s' for node world_sim"):
        load_params_file(write(tmp_path, "/**:\n  ros__parameters:\n    timeout_s: 2.0\n"))
    load_params_file(write(tmp_path, "/**:\n  ros__parameters:\n    use_sim_time: false\n"))


def test_later_sections_win(tmp_path):
    path = write(tmp_path, "/**/policy:\n  ros__parameters: {kind: greedy}\n"
                           "/uav1/policy:\n  ros__parameters: {kind: random}\n")
    assert node_parameters_from_file(path, "policy") == {"kind": "random"}


def test_coerce_accepts_integers_for_doubles_only():
    spec = ParamSpec("rate", 1.0, "")
    assert spec.coerce(5, "n") == 5.0 and isinstance(spec.coerce(5, "n"), float)
    with pytest.raises(UserInputError):
        ParamSpec("count", 1, "").coerce(2.5, "n")
    with pytest.raises(UserInputError):
        ParamSpec("count", 1, "").coerce(True, "n")
    with pytest.raises(UserInputError, match="finite"):
        spec.coerce(float("nan"), "n")
