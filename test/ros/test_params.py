"""Parameter tables, params-file validation, and a node refusing an unknown parameter (real process)."""
from __future__ import annotations

from pathlib import Path

import pytest

from uav_harvest.errors import UserInputError
from uav_harvest.ros import params, params_file
from uav_harvest.ros.node_parameters import NODE_PARAMETERS, ParamSpec
from uav_harvest.ros.params_file import load_params_file, node_parameters_from_file

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["manhattan32", "urban50"])
def test_bundled_params_files_are_valid_and_name_their_map(name):
    path = params_file.config_path(name)
    assert path == REPO / "config" / f"{name}.yaml" or path.name == f"{name}.yaml"
    sections = load_params_file(path)
    assert {params_file.section_node(key) for key in sections} == {
        "world_sim", "safety_controller", "policy", "recorder", "telemetry_bridge", "fake_vehicle"}
    world = node_parameters_from_file(path, "world_sim")
    assert world["map"] == name
    # Every parameter of the tables appears in the file with a value of the right type.
    for node in ("world_sim", "safety_controller", "policy", "recorder"):
        given = node_parameters_from_file(path, node)
        assert set(given) == {spec.name for spec in NODE_PARAMETERS[node]}


def test_unknown_config_is_refused_with_the_bundled_list():
    with pytest.raises(UserInputError, match="manhattan32"):
        params_file.config_path("atlantis")


@pytest.mark.parametrize("key, node", [("/**/world_sim", "world_sim"), ("world_sim", "world_sim"),
                                       ("/uav3/policy", "policy"), ("/**", None), ("/a/**/b", "b"),
                                       ("/bad name", ""), ("/uav-1/policy", "")])
def test_section_keys(key, node):
    assert params_file.section_node(key) == node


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


@pytest.mark.parametrize("text, value", [("1.0e12", 1.0e12), ("1e12", 1.0e12), ("2.5E-3", 2.5e-3), ("1.0e+12", 1.0e12),
                                         ("64", 64), ("64.5", 64.5)])
def test_numbers_are_read_as_yaml_1_2_like_ros_reads_them(tmp_path, text, value):
    """rcl reads parameter files as YAML 1.2: ``1.0e12`` is a double there, not the string YAML 1.1 makes of it."""
    path = tmp_path / "p.yaml"
    path.write_text(f"/**/recorder:\n  ros__parameters:\n    min_free_mb: {text}\n")
    assert node_parameters_from_file(path, "recorder")["min_free_mb"] == value


def test_unknown_node_section_and_shape_errors(tmp_path):
    with pytest.raises(UserInputError, match="names no node"):
        load_params_file(write(tmp_path, "/**/navigator:\n  ros__parameters: {a: 1}\n"))
    with pytest.raises(UserInputError, match="ros__parameters"):
        load_params_file(write(tmp_path, "/**/policy:\n  kind: random\n"))
    with pytest.raises(UserInputError, match="invalid YAML"):
        load_params_file(write(tmp_path, "/**/policy: [\n"))
    with pytest.raises(UserInputError, match="not found"):
        load_params_file(tmp_path / "missing.yaml")


def test_a_wildcard_section_is_for_the_nodes_that_know_its_names(tmp_path):
    # The shared-file idiom: `/**` addresses every node, each ignoring what it does not know (as ROS 2 nodes do).
    load_params_file(write(tmp_path, "/**:\n  ros__parameters:\n    use_sim_time: true\n    timeout_s: 2.0\n"))
    with pytest.raises(UserInputError, match="parameter 'timeout_s' of safety_controller: must be > 0"):
        load_params_file(write(tmp_path, "/**:\n  ros__parameters:\n    timeout_s: -1.0\n"))
    with pytest.raises(UserInputError, match="unknown parameter 'timeout_s' for node world_sim"):
        load_params_file(write(tmp_path, "/**/world_sim:\n  ros__parameters:\n    timeout_s: 2.0\n"))


def test_wildcard_only_names_are_those_no_section_of_the_node_and_no_p_gives(tmp_path):
    shared = write(tmp_path, "/**:\n  ros__parameters: {timeout_s: 2.0, seed: 1, rate_hz: 3.0}\n"
                             "/**/world_sim:\n  ros__parameters: {seed: 4}\n")
    argv = ["world_sim", "--ros-args", "--params-file", str(shared), "-p", "rate_hz:=5.0"]
    assert params_file.wildcard_only_names(argv, "world_sim") == {"timeout_s"}
    assert params_file.wildcard_only_names(argv, "policy") == {"timeout_s", "seed"}


@pytest.mark.ros
def test_a_node_ignores_unknown_wildcard_parameters_in_one_line_and_refuses_its_own(tmp_path):
    pytest.importorskip("rclpy", reason="ROS 2 Jazzy wheels not installed (run `make setup`)")
    from uav_harvest.ros.processes import ProcessGroup

    shared = write(tmp_path, "/**:\n  ros__parameters:\n    use_sim_time: true\n    timeout_s: 2.0\n")
    own = tmp_path / "own.yaml"
    own.write_text("/**/world_sim:\n  ros__parameters:\n    timeout_s: 2.0\n")
    with ProcessGroup() as group:
        ignoring = group.start("world_sim", params_file=shared, name="world_sim shared")
        refusing = group.start("world_sim", params_file=own, name="world_sim own")
        assert refusing.wait(timeout=120) == 2, refusing.output()[-1500:]
        ignoring.wait_for("is up", timeout=120)
        lines = [line for line in ignoring.lines() if "timeout_s" in line]
        assert len(lines) == 1 and "ignored /** parameter 'timeout_s'" in lines[0], ignoring.output()[-1500:]
        assert ignoring.running()
    refused = [line for line in refusing.output().splitlines() if "error" in line.lower()]
    assert len(refused) == 1 and "unknown parameter 'timeout_s' for node world_sim" in refused[0]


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


def _spec(node: str, name: str) -> ParamSpec:
    return next(spec for spec in NODE_PARAMETERS[node] if spec.name == name)


def test_descriptors_are_typed_ranged_and_read_only_unless_honoured_at_run_time():
    from rcl_interfaces.msg import ParameterType

    timeout = params.parameter_descriptor(_spec("safety_controller", "timeout_s"))
    assert timeout.type == ParameterType.PARAMETER_DOUBLE and not timeout.read_only
    assert timeout.floating_point_range[0].from_value == 0.0 and not timeout.integer_range
    assert "> 0" in timeout.additional_constraints and "run time" in timeout.additional_constraints
    uavs = params.parameter_descriptor(_spec("world_sim", "uavs"))
    assert uavs.type == ParameterType.PARAMETER_INTEGER and uavs.read_only
    assert (uavs.integer_range[0].from_value, uavs.integer_range[0].to_value) == (0, 2**63 - 1)
    assert "read-only" in uavs.additional_constraints
    mode = params.parameter_descriptor(_spec("world_sim", "mode"))
    assert mode.type == ParameterType.PARAMETER_STRING and "one of lockstep, realtime" in mode.additional_constraints
    hysteresis = params.parameter_descriptor(_spec("telemetry_bridge", "snap_hysteresis"))
    assert hysteresis.floating_point_range[0].to_value == 0.5
    dynamic = {(node, spec.name) for node, specs in NODE_PARAMETERS.items() for spec in specs if spec.dynamic}
    assert dynamic == {("world_sim", "markers_max_hz"), ("world_sim", "repeat"), ("safety_controller", "timeout_s"),
                       ("safety_controller", "first_step_timeout_s"),
                       ("safety_controller", "return_reserve"), ("policy", "softmax_temperature"),
                       ("learner", "log_every_s")}


def test_maximum_bounds_and_help_marks_the_settable_parameters():
    with pytest.raises(UserInputError, match="must be < 0.5"):
        _spec("telemetry_bridge", "snap_hysteresis").coerce(0.5, "telemetry_bridge")
    assert _spec("telemetry_bridge", "snap_hysteresis").coerce(0.49, "telemetry_bridge") == 0.49
    text = params.help_text("safety_controller", "Arbitrates.")
    text = " ".join(text.split())  # the column width follows the longest name
    assert "timeout_s double, default 1.0, > 0, settable at run time:" in text
    assert "return_reserve integer, default -1, >= -1, settable at run time:" in text
