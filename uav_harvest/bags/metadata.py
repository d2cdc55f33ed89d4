"""The project's own metadata record of a mission bag (MCAP metadata ``uav_harvest`` and metadata.yaml's
``custom_data``): the recorder writes it, in-process bags write the same.
"""
from __future__ import annotations

import json

import uav_harvest
from uav_harvest.bags.schema import type_hash
from uav_harvest.ros import topics

METADATA_NAME = "uav_harvest"


#: Version of what a uav_harvest bag holds (layout + metadata keys), stored in its metadata.
BAG_FORMAT = "2"


def mission_metadata(description, sim_namespace: str = "") -> dict[str, str]:
    """The ``uav_harvest`` metadata of a MissionDescription (all values strings)."""
    from uav_harvest.ros.convert import scenario_from_msg  # deferred: uav_harvest_msgs

    scenario = scenario_from_msg(description.scenario)
    started = description.started.sec * 1_000_000_000 + description.started.nanosec
    message_types = sorted(
        {spec.type_name for spec in topics.RECORDED if spec.type_name.startswith("uav_harvest_msgs/")}
    )
    return {
        "bag_format": BAG_FORMAT,
        "mission_id": description.mission_id,
        "map_name": description.map_name,
        "map_hash": description.map_hash,
        "map_size": f"{description.width}x{description.height}",
        "cell_size": repr(float(description.cell_size)),
        "altitude": repr(float(description.altitude)),
        "cell_edge_snr_db": repr(float(description.cell_edge_snr_db)),
        "scenario": json.dumps(scenario.to_dict()),
        "scenario_seed": str(scenario.seed),
        # World.reset keys the shadow fading with the scenario seed (counter-based, so re-simulation
        # from the scenario and the executed actions is exact).
        "fading_seed": str(scenario.seed),
        "num_uavs": str(scenario.num_uavs),
        "num_devices": str(scenario.num_devices),
        "policy": description.policy,
        "policy_version": str(description.policy_version),
        "package_version": description.package_version,
        "recorder_package_version": uav_harvest.__version__,
        "started_ns": str(started),
        "sim_namespace": sim_namespace or "/",
        "message_type_hashes": json.dumps({name: type_hash(name) for name in message_types}),
    }
