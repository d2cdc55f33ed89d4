"""Recorded message types are matched with the installed ones by RIHS01 hash, not by schema text: another
writer's spelling of the same definition is accepted, a changed definition is refused naming the type."""
from __future__ import annotations

from pathlib import Path

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.bags.reader import MissionBag, check_current_schemas
from uav_harvest.bags.schema import definition_hash, full_definition, installed_hash, schema_difference, type_hash
from uav_harvest.errors import UserInputError
from uav_harvest.ros import topics

DESCRIPTION = "uav_harvest_msgs/msg/MissionDescription"
APPLICATION_TYPES = sorted({spec.type_name for spec in topics.RECORDED
                            if spec.type_name.startswith("uav_harvest_msgs/")})


def as_rosbags_writes_it(text: str) -> str:
    """The definition as rosbags-convert writes it: nested types with their package, no comments, no blank lines."""
    lines = [line.split("#", 1)[0].rstrip() for line in text.splitlines()]
    lines = [line for line in lines if line]
    return "\n".join(line.replace("Scenario scenario", "uav_harvest_msgs/Scenario scenario") for line in lines) + "\n"


@pytest.mark.parametrize("type_name", APPLICATION_TYPES)
def test_the_installed_hash_is_the_interface_packages_and_the_recomputed_one(type_name):
    assert installed_hash(type_name) == type_hash(type_name) != ""
    assert definition_hash(type_name, full_definition(type_name)) == type_hash(type_name)


def test_a_definition_spelling_nested_types_with_their_package_is_accepted():
    ours = full_definition(DESCRIPTION)
    theirs = as_rosbags_writes_it(ours)
    assert "\nScenario scenario" in ours and "uav_harvest_msgs/Scenario scenario" in theirs and theirs != ours
    assert definition_hash(DESCRIPTION, theirs) == installed_hash(DESCRIPTION)
    assert schema_difference(DESCRIPTION, theirs) is None


@pytest.mark.parametrize(
    "change, named, field",
    [
        (lambda t: t.replace("\nstring policy\n", "\nstring policy\nint32 extra_field\n"), DESCRIPTION, "extra_field"),
        (lambda t: t.replace("uint16 num_uavs", "uint16 num_uavs\nfloat32 bonus"), "uav_harvest_msgs/msg/Scenario",
         "bonus"),
        (lambda t: t.replace("\nstring policy\n", "\n"), DESCRIPTION, "lacks policy"),
        (lambda t: t.replace("uint16 num_uavs", "uint32 num_uavs"), "uav_harvest_msgs/msg/Scenario",
         "num_uavs (uint32 in the bag, uint16 installed)"),
    ],
)
def test_a_really_different_definition_is_refused_naming_the_type(change, named, field):
    text = change(as_rosbags_writes_it(full_definition(DESCRIPTION)))
    difference = schema_difference(DESCRIPTION, text)
    assert difference is not None and difference.startswith(f"{named}: ") and field in difference, difference

    bag = MissionBag(path=Path("changed"), types={"/mission": DESCRIPTION}, schemas={DESCRIPTION: text})
    with pytest.raises(UserInputError) as refused:
        check_current_schemas(bag)
    message = str(refused.value)
    assert DESCRIPTION in message and field in message and "\n" not in message, message


def test_an_incomplete_or_unparsable_definition_is_refused_in_one_line():
    without_nested = full_definition(DESCRIPTION).split("=" * 80)[0]
    assert "lacks the nested type std_msgs/msg/Header" in schema_difference(DESCRIPTION, without_nested)
    garbage = schema_difference(DESCRIPTION, "not ; a\ndefinition ;")
    assert "cannot be parsed" in garbage and DESCRIPTION in garbage and "\n" not in garbage


def test_without_a_definition_the_recorded_hash_decides():
    def bag(hashes):
        return MissionBag(path=Path("b"), types={"/mission": DESCRIPTION}, type_hashes=hashes)

    check_current_schemas(bag({DESCRIPTION: installed_hash(DESCRIPTION)}))
    with pytest.raises(UserInputError, match="recorded type hash RIHS01_0123"):
        check_current_schemas(bag({DESCRIPTION: "RIHS01_0123"}))
    with pytest.raises(UserInputError, match=f"neither a definition nor a type hash of {DESCRIPTION}"):
        check_current_schemas(bag({}))
