"""``uav-harvest bag info|repair``: inspect a mission bag, or recover one whose recorder died."""
from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path

from uav_harvest.commands.arguments import DefaultsHelpFormatter

#: Exit code of ``bag repair`` when it wrote the repaired bag but data was lost (a damaged or cut-off chunk):
#: the report says what was kept and what was lost. Nothing lost: 0; nothing written (bad input): 2.
REPAIR_LOST_DATA_EXIT = 3


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "bag", help="inspect (info) or recover (repair) a mission bag",
        description=("Mission bags are rosbag2 directories (metadata.yaml + one MCAP file) or bare .mcap files; "
                     "bag directories that ros2 bag or rosbags-convert wrote (MCAP or sqlite3) are read too."))
    actions = parser.add_subparsers(dest="bag_command", metavar="ACTION")

    info = actions.add_parser(
        "info", help="topics, counts, duration, missions and metadata of a bag",
        description=("Describe a bag: layout, files, topics with types and message counts, time span, the missions "
                     "it holds (scenario, policy, final metrics) and the recorder's mission metadata. Works on a "
                     "truncated bag (the file ends early: a recorder that died) and on a damaged one (a chunk fails "
                     "its CRC) too, says which, and changes nothing."),
        formatter_class=DefaultsHelpFormatter)
    info.add_argument("bag", type=Path, help="bag directory (with metadata.yaml) or .mcap file")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=run_info)

    repair = actions.add_parser(
        "repair", help="rewrite a truncated or damaged bag (every intact chunk) with summary and index",
        description=("Rewrite a bag whose recorder was killed (no summary/footer) or whose file was damaged: every "
                     "message of every complete, CRC-valid chunk is kept (a damaged chunk is skipped, the scan goes "
                     "on after it), with the recorded schemas, QoS and metadata, and a proper summary, indexes and "
                     "(for a bag directory) metadata.yaml are written, so rosbags, ros2 bag and replay read it. "
                     "The repaired bag is written beside the original (BAG.repaired, or NAME.repaired.mcap) unless "
                     "-o names another place; --in-place replaces the original after copying it to BAG.orig. "
                     "The report says what was kept and what was lost (chunks, messages, bytes). Exit code 0: "
                     f"nothing lost; {REPAIR_LOST_DATA_EXIT}: written, but data was lost; 2: nothing written (not "
                     "a bag, nothing intact to keep, the output exists)."),
        formatter_class=DefaultsHelpFormatter)
    repair.add_argument("bag", type=Path, help="bag directory (with metadata.yaml) or .mcap file")
    repair.add_argument("-o", "--output", type=Path, default=None,
                        help="write the repaired bag here (a new directory for a bag directory, else a new .mcap); "
                             "default: beside the bag, .repaired added")
    repair.add_argument("--in-place", action="store_true",
                        help="replace the bag itself, after copying the original to BAG.orig")
    repair.add_argument("--json", action="store_true", help="print one JSON object")
    repair.set_defaults(func=run_repair)

    parser.set_defaults(func=lambda args: parser.print_help() or 2)


#: Stamps below this (ten years after 1970) are a simulated mission's mission time (from 0 s), not dates.
_MISSION_TIME_BELOW_NS = 10 * 365 * 86400 * 10**9


def _time_text(ns: int | None) -> str:
    if ns is None:
        return "-"
    if ns < _MISSION_TIME_BELOW_NS:
        return f"{ns / 1e9:.3f} s of mission time"
    return datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.UTC).isoformat(timespec="milliseconds")


def run_info(args: argparse.Namespace) -> int:
    from uav_harvest.bags.info import bag_info  # deferred: mcap

    info = bag_info(args.bag)
    if args.json:
        print(json.dumps(info))
        return 0
    size = sum(f["bytes"] for f in info["files"])
    state = "complete" if info["complete"] else f"{info['state'].upper()} (run `uav-harvest bag repair`)"
    storage = "" if info.get("storage", "mcap") == "mcap" else f", {info['storage']}"
    print(f"bag        {info['path']} ({info['layout']}{storage}, {size / 1e3:.1f} kB, {state})")
    print(f"messages   {info['messages']} over {info['duration_s']:.3f} s, from {_time_text(info['start_ns'])}")
    for file in info["files"]:
        if file["state"] != "complete":
            lost = file["messages_lost"]
            lost_text = "an unknown number of messages" if lost is None else f"{lost} messages"
            print(f"  {Path(file['path']).name}: {file['state']}: {file['problem']}")
            print(f"  {file['chunks']} intact chunks; {file['damaged_chunks']} damaged; "
                  f"{file['unreadable_bytes']} bytes unreadable ({file['unreadable_tail_bytes']} of them at the end), "
                  f"{lost_text} lost")
    print("topics")
    width = max((len(t) for t in info["topics"]), default=0)
    for topic, entry in info["topics"].items():
        print(f"  {topic:<{width}}  {entry['count']:6d}  {entry['type']}")
    print("missions")
    for mission in info["missions"]:
        result = (f", {mission['steps']} steps, collection ratio {mission['collection_ratio']:.3f}, all landed "
                  f"{mission['all_landed']}" if "steps" in mission else ", no final metrics")
        print(
            f"  {mission['mission_id']}: {mission['map_name']}, {mission['uavs']} UAVs, {mission['devices']} devices, "
            f"seed {mission['seed']}, policy {mission['policy'] or '?'}{result}"
        )
    if info["metadata"]:
        print("metadata")
        for key, value in info["metadata"].items():
            text = value if len(value) <= 90 else value[:87] + "..."
            print(f"  {key}: {text}")
    return 0


def run_repair(args: argparse.Namespace) -> int:
    from uav_harvest.bags.repair import repair_bag  # deferred: mcap

    report = repair_bag(args.bag, args.output, in_place=args.in_place)
    code = REPAIR_LOST_DATA_EXIT if report.lost_data else 0
    if args.json:
        print(json.dumps(report.as_dict()))
        return code
    print(f"{report.source}: {report.state}" + (f": {report.problem}" if report.problem else ""))
    total = "?" if report.chunks_total is None else str(report.chunks_total)
    print(f"kept   {report.messages} messages from {report.chunks_read} of {total} chunks")
    if report.lost_data or report.dropped_bytes:
        lost = "an unknown number of" if report.messages_lost is None else str(report.messages_lost)
        what = "data" if report.lost_data else "index and summary records only (rebuilt), no data"
        print(f"lost   {report.chunks_damaged} damaged chunks, {lost} messages, {report.dropped_bytes} bytes: {what}")
        for region in report.damaged:
            count = "" if region["messages"] is None else f", {region['messages']} messages"
            print(f"  at byte {region['offset']}: {region['length']} bytes, {region['what']}{count} "
                  f"({region['reason']})")
    else:
        print("lost   nothing")
    kept = f"the original kept as {report.backup}" if report.backup else "the original is unchanged"
    print(f"wrote  {report.output} ({kept})")
    return code
